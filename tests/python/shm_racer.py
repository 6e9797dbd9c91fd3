"""Another local user racing for a run's shared memory (issue 27, item 1).

Watches /dev/shm with inotify and, on every creation or mode change of a file whose name starts
with PREFIX, tries to open it read-write at once, and again for RETRY_S after a creation. Each
handle it gets is kept open (as an attacker would) and printed as `GOT <name> <mode>`. Prints
`ready` once the watch is set, `done <events>` on stdin's EOF. Run as the other user (setpriv).
Standard library only: the other user cannot read the project's venv.
"""

import ctypes
import os
import select
import struct
import sys
import time

IN_ATTRIB, IN_CREATE = 0x4, 0x100
SHM = "/dev/shm"
PREFIX = sys.argv[1] if len(sys.argv) > 1 else "hil_"
RETRY_S = 0.05

libc = ctypes.CDLL("libc.so.6", use_errno=True)
fd = libc.inotify_init1(os.O_NONBLOCK)
if fd < 0 or libc.inotify_add_watch(fd, SHM.encode(), IN_CREATE | IN_ATTRIB) < 0:
    sys.exit(f"inotify on {SHM}: errno {ctypes.get_errno()}")
print("ready", flush=True)

held, events, pending = [], 0, {}


def try_open(name):
    try:
        h = os.open(os.path.join(SHM, name), os.O_RDWR | os.O_NOFOLLOW)
    except OSError:
        return False
    mode = os.fstat(h).st_mode & 0o777
    held.append(h)
    print(f"GOT {name} {mode:o}", flush=True)
    return True


while True:
    ready, _, _ = select.select([fd, sys.stdin], [], [], 0 if pending else 1.0)
    if sys.stdin in ready and not sys.stdin.readline():
        break
    if fd in ready:
        buf = os.read(fd, 65536)
        i = 0
        while i < len(buf):
            _, mask, _, n = struct.unpack_from("iIII", buf, i)
            name = buf[i + 16 : i + 16 + n].rstrip(b"\0").decode(errors="replace")
            i += 16 + n
            if not name.startswith(PREFIX):
                continue
            events += 1
            if not try_open(name) and mask & IN_CREATE:
                pending[name] = time.monotonic() + RETRY_S
    now = time.monotonic()
    for name, until in list(pending.items()):
        if try_open(name) or now > until:
            del pending[name]
print(f"done {events}", flush=True)
