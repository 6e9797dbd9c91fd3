#!/bin/bash
# tools/uml-vcan/run.sh CMD [ARGS...]: runs CMD inside a fresh User-Mode-Linux guest whose
# kernel has SocketCAN, with vcan0 up (MTU 72, so CAN FD works too).
#
# CMD is a host binary: the guest sees the host's file system, working directory and
# environment. CMD's stdout and stderr stream back; stdin is not passed in (it is /dev/null).
# Works as a cargo runner: CARGO_TARGET_X86_64_UNKNOWN_LINUX_GNU_RUNNER=tools/uml-vcan/run.sh
#
# Exit status: CMD's own; 124 when UML_TIMEOUT ran out; 125 when the VM itself failed (the
# message says what failed), or when setup.sh has not been run.
#
# Env: UMLVCAN_DIR (default /var/tmp/umlvcan), UML_MEM (guest memory, default 1G),
#      UML_TIMEOUT (seconds, default 900), VCAN_IFACES (comma list, default vcan0),
#      UML_SECCOMP (on/auto/off, default on: the guest's system calls trap through seccomp
#      instead of ptrace, about 3x faster here; see README.md),
#      VCAN_TMPFS (comma list of folders that get a guest-private tmpfs, default /tmp/hil;
#      empty for none)
set -uo pipefail

D=${UMLVCAN_DIR:-/var/tmp/umlvcan}
T=${UML_TIMEOUT:-900}
me="uml-vcan run"

[ $# -ge 1 ] || {
  echo "usage: $0 CMD [ARGS...]" >&2
  exit 125
}
if [ ! -f "$D/.installed" ] || [ ! -x "$D/linux.uml" ] || [ ! -x "$D/init" ]; then
  echo "$me: no UML kernel in $D: run $(dirname "${BASH_SOURCE[0]}")/setup.sh first (tools/vcan-run does that itself)" >&2
  exit 125
fi
[[ ${VCAN_IFACES:-vcan0} =~ ^[A-Za-z0-9_,-]+$ ]] || {
  echo "$me: VCAN_IFACES='$VCAN_IFACES' must be a comma-separated list of interface names" >&2
  exit 125
}
TMPFS=${VCAN_TMPFS-/tmp/hil}
[[ -z $TMPFS || $TMPFS =~ ^/[A-Za-z0-9_./,-]+$ ]] || {
  echo "$me: VCAN_TMPFS='$TMPFS' must be a comma-separated list of absolute folders" >&2
  exit 125
}
SECCOMP=${UML_SECCOMP:-on}
[[ $SECCOMP =~ ^(on|auto|off)$ ]] || {
  echo "$me: UML_SECCOMP='$SECCOMP' must be on, auto or off" >&2
  exit 125
}
[[ $T =~ ^[0-9]+$ ]] || {
  echo "$me: UML_TIMEOUT='$T' must be whole seconds" >&2
  exit 125
}

JOB=$(mktemp -d "/tmp/umljob.XXXXXX") || {
  echo "$me: mktemp in /tmp failed" >&2
  exit 125
}
uml_pid=
# shellcheck disable=SC2317 # called by the EXIT trap
cleanup() {
  if [ -n "$uml_pid" ] && kill -0 "$uml_pid" 2>/dev/null; then
    kill "$uml_pid" 2>/dev/null
    wait "$uml_pid" 2>/dev/null
  fi
  rm -rf "$JOB"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# The guest's script: guest-private folders, the caller's environment and directory, then CMD.
# The guest's processes have their own PIDs, so files of host processes in a shared folder
# (iceoryx2's /tmp/hil) would look dead to them and be "cleaned up": VCAN_TMPFS hides them.
{
  IFS=, read -r -a tmpfs_dirs <<<"$TMPFS"
  for t in "${tmpfs_dirs[@]}"; do
    # mode=0700: a tmpfs is 1777 by default, which the bench refuses as its root (owner only).
    printf '%q mkdir -p %q && %q mount -t tmpfs -o mode=0700 tmpfs %q || { echo "uml-vcan guest: cannot mount a tmpfs on %q" >&2; exit 125; }\n' \
      "$D/busybox" "$t" "$D/busybox" "$t" "$t"
  done
  export -p
  printf 'cd %q || exit 126\n' "$PWD"
  printf 'exec'
  printf ' %q' "$@"
  echo
} >"$JOB/run.sh"
: >"$JOB/out"
: >"$JOB/err"

# TMPDIR: UML backs guest memory with a file there; /dev/shm keeps it in RAM.
(cd "$JOB" && exec timeout -k 5 "$T" env -u LD_PRELOAD LD_LIBRARY_PATH="$D/lib" TMPDIR=/dev/shm \
  "$D/linux.uml" mem="${UML_MEM:-1G}" root=/dev/root rootfstype=hostfs rootflags=/ rw quiet seccomp="$SECCOMP" \
  con=null con0=null,fd:1 uml_dir="$JOB" init="$D/init" VCAN_JOB="$JOB" \
  VCAN_IFACES="${VCAN_IFACES:-vcan0}") >"$JOB/console" 2>&1 </dev/null &
uml_pid=$!
tail -s 0.05 --pid=$uml_pid -n +1 -f "$JOB/out" &
t_out=$!
tail -s 0.05 --pid=$uml_pid -n +1 -f "$JOB/err" >&2 &
t_err=$!
wait $uml_pid
urc=$?
uml_pid=
wait $t_out $t_err 2>/dev/null

if [ -s "$JOB/vmerr" ]; then
  echo "$me: the guest could not start the job:" >&2
  cat "$JOB/vmerr" >&2
  exit 125
fi
rc=$(cat "$JOB/rc" 2>/dev/null)
if [[ $rc =~ ^[0-9]+$ ]]; then
  exit "$rc"
fi
if [ $urc = 124 ]; then
  echo "$me: timed out after ${T} s (UML_TIMEOUT), killed the VM" >&2
  exit 124
fi
echo "$me: VM failed (linux.uml exit status $urc) before the command finished; last console lines:" >&2
tail -n 40 "$JOB/console" >&2
exit 125
