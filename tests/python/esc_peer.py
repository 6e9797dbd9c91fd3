"""A third-party ESC on a DroneCAN bus, written with pydronecan (none of the bench's code), that
behaves as firmware others wrote does:

--style sapog     Sapog / Kotleta20: asks for any node ID by dynamic allocation, reports
                  temperature NaN (no sensor), Status at 10 Hz while running and 1 Hz idle, and
                  does not start below a start duty (it stays stopped at smaller commands).
--style periph    ArduPilot AP_Periph with a safety switch: asks for --node-id by dynamic
                  allocation, and drives its motor only while SafetyState says SAFETY_OFF (255);
                  Status at 50 Hz with a temperature.

Both take RawCommand and RPMCommand (a speed the ESC holds itself). The motor is first
order: RPM → command × --rpm-at-full (or the commanded RPM) with a 50-ms time constant. It prints
`node N` once allocated, `safety off at T` and `spinning at T` (T: seconds since start) the
first time each happens (and `rpm command at T` for the first RPMCommand), and runs until
--timeout or SIGTERM.

usage: esc_peer.py --style sapog|periph [--uri mcast:0:lo] [--esc-index 0] [--node-id 50]
                   [--rpm-at-full 10000] [--timeout 120] [--uid HEX32]

--uri is `mcast:N[:IFACE]` or a SocketCAN interface (vcan0). On `mcast:` run it only inside a
network namespace with a `224.0.0.0/4 dev lo` route.
"""
import argparse
import math
import os
import random
import signal
import sys
import time

import dronecan
from dronecan import transport

ALLOCATION = dronecan.uavcan.protocol.dynamic_node_id.Allocation


class Allocator:
    """The client side of dynamic node ID allocation (DroneCAN spec, v0): the unique ID in
    parts of at most 6 bytes, each request anonymous, each answer from the server checked
    against what was sent so far."""

    def __init__(self, node, uid, preferred):
        self.node, self.uid, self.preferred = node, uid, preferred
        self.sent = 0  # bytes of the unique ID the server has confirmed
        self.next_at = time.monotonic() + random.uniform(0.1, 0.4)
        self.tid = 0
        self.node_id = None
        node.add_handler(ALLOCATION, self.on_answer)

    def request(self):
        first = self.sent == 0
        part = self.uid[self.sent : self.sent + 6]
        msg = ALLOCATION(node_id=self.preferred, first_part_of_unique_id=first, unique_id=list(part))
        t = transport.Transfer(
            payload=msg,
            source_node_id=0,
            transfer_id=self.tid,
            transfer_priority=30,
            discriminator=random.getrandbits(14),
        )
        self.tid = (self.tid + 1) % 32
        for f in t.to_frames():
            self.node.can_driver.send(f.message_id, f.bytes, extended=True)

    def on_answer(self, e):
        if self.node_id is not None:
            return
        got = bytes(e.message.unique_id)
        if not self.uid.startswith(got):
            self.sent = 0  # someone else's allocation: start over, as the spec says
            return
        if len(got) == 16 and e.message.node_id:
            self.node_id = e.message.node_id
            return
        self.sent = len(got)
        self.next_at = time.monotonic() + random.uniform(0.0, 0.4)

    def poll(self):
        if self.node_id is None and time.monotonic() >= self.next_at:
            self.request()
            self.next_at = time.monotonic() + random.uniform(0.6, 1.0)
        return self.node_id


def make_node(uri):
    """mcast: through make_node; a SocketCAN interface through pydronecan's own SocketCAN
    driver (make_node would pick python-can, whose 4.6 fails on send)."""
    if uri.startswith("mcast:"):
        return dronecan.make_node(uri, node_id=None, node_status_interval=1.0)
    from dronecan.driver.socketcan import SocketCAN

    return dronecan.node.Node(SocketCAN(uri), node_id=None, node_status_interval=1.0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--style", choices=["sapog", "periph"], required=True)
    ap.add_argument("--uri", default="mcast:0:lo")
    ap.add_argument("--esc-index", type=int, default=0)
    ap.add_argument("--node-id", type=int, default=50, help="preferred ID (periph)")
    ap.add_argument("--rpm-at-full", type=float, default=10000.0)
    ap.add_argument("--start-duty", type=float, default=0.05)
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--uid", help="unique ID, 32 hex digits (default: random)")
    args = ap.parse_args()
    sapog = args.style == "sapog"
    node = make_node(args.uri)
    uid = bytes.fromhex(args.uid) if args.uid else os.urandom(16)
    # What GetNodeInfo answers (pydronecan's node serves it): as a real ESC names itself.
    node.node_info.name = "org.hil.esc_peer." + args.style
    node.node_info.hardware_version.unique_id = list(uid)
    dna = Allocator(node, uid, 0 if sapog else args.node_id)
    start = time.monotonic()
    state = {"cmd": 0.0, "cmd_at": 0.0, "safety_off": False, "rpm": 0.0, "spun": False}

    def on_raw(e):
        c = list(e.message.cmd)
        if len(c) > args.esc_index:
            state["cmd"] = max(0, c[args.esc_index]) / 8191.0
            state["cmd_at"] = time.monotonic()

    def on_rpm(e):
        # RPMCommand: the ESC closes the speed loop; here the target RPM directly.
        r = list(e.message.rpm)
        if len(r) > args.esc_index:
            state["cmd"] = max(0, r[args.esc_index]) / args.rpm_at_full
            state["cmd_at"] = time.monotonic()
            state["rpm_commands"] = state.get("rpm_commands", 0) + 1
            if state["rpm_commands"] == 1:
                print("rpm command at %.3f" % (time.monotonic() - start), flush=True)

    def on_safety(e):
        off = e.message.status == 255
        if off and not state["safety_off"]:
            print("safety off at %.3f" % (time.monotonic() - start), flush=True)
        state["safety_off"] = off

    node.add_handler(dronecan.uavcan.equipment.esc.RawCommand, on_raw)
    node.add_handler(dronecan.uavcan.equipment.esc.RPMCommand, on_rpm)
    node.add_handler(dronecan.ardupilot.indication.SafetyState, on_safety)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    last_step = last_status = time.monotonic()
    while not stop and time.monotonic() - start < args.timeout:
        try:
            node.spin(0.005)
        except transport.TransferError as e:
            # A frame lost (a slow guest's socket overflowed): drop that transfer, as firmware
            # does; pydronecan raises it out of spin().
            print("dropped a transfer:", e, file=sys.stderr, flush=True)
        now = time.monotonic()
        if node.node_id is None:
            got = dna.poll()
            if got:
                node.node_id = got
                print("node", got, flush=True)
            continue
        # Commands older than 0.25 s stop the motor, as the firmware's command time-out does.
        cmd = state["cmd"] if now - state["cmd_at"] < 0.25 else 0.0
        if not sapog and not state["safety_off"]:
            cmd = 0.0
        if sapog and state["rpm"] < 1.0 and cmd < args.start_duty:
            cmd = 0.0
        dt, last_step = now - last_step, now
        target = cmd * args.rpm_at_full
        state["rpm"] += (target - state["rpm"]) * min(1.0, dt / 0.05)
        if state["rpm"] > 100.0 and not state["spun"]:
            state["spun"] = True
            print("spinning at %.3f" % (now - start), flush=True)
        running = cmd > 0.0 or state["rpm"] > 1.0
        period = (0.1 if running else 1.0) if sapog else 0.02
        if now - last_status >= period:
            last_status = now
            frac = state["rpm"] / args.rpm_at_full
            node.broadcast(
                dronecan.uavcan.equipment.esc.Status(
                    error_count=0,
                    voltage=16.0 - 0.5 * frac,
                    current=0.5 + 20.0 * frac ** 3,
                    temperature=math.nan if sapog else 300.0,
                    rpm=int(state["rpm"]),
                    power_rating_pct=int(100 * frac),
                    esc_index=args.esc_index,
                )
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
