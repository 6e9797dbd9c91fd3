"""A third-party peer on the DroneCAN SITL bus: pydronecan's own mcast driver and node, none of
the bench's code. Node 42 broadcasts NodeStatus every 0.2 s and prints each frame it sends as
`sent ID#DATA` (ID: the 29-bit CAN ID in hex); it exits 0 once a frame equal to --expect came in
(`got ID#DATA`), 1 after --timeout seconds.

usage: mcast_peer.py --expect ID#DATA [--uri mcast:0:lo] [--node-id 42] [--timeout 30]

Run it only inside a network namespace with a `224.0.0.0/4 dev lo` route: pydronecan 1.0.27's
driver ignores the interface in the URI and joins the group on INADDR_ANY.
"""
import argparse
import sys
import time

import dronecan


def text(frame):
    return "%08X#%s" % (frame.id, bytes(frame.data).hex().upper())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--uri", default="mcast:0:lo")
    ap.add_argument("--node-id", type=int, default=42)
    ap.add_argument("--expect", required=True)
    ap.add_argument("--timeout", type=float, default=30.0)
    args = ap.parse_args()
    node = dronecan.make_node(args.uri, node_id=args.node_id, node_status_interval=0.2)
    node.vendor_specific_status_code = 0x1234
    got = []

    def hook(direction, frame):
        if direction == "tx":
            print("sent", text(frame), flush=True)
        elif frame.extended and text(frame) == args.expect.upper():
            got.append(frame)

    node.can_driver.add_io_hook(hook)
    until = time.monotonic() + args.timeout
    while not got and time.monotonic() < until:
        node.spin(0.05)
    if not got:
        print("timeout: no frame", args.expect, file=sys.stderr, flush=True)
        return 1
    print("got", text(got[0]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
