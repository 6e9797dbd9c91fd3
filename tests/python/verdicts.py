"""A third-party client: subscribes to hil/** over Zenoh and decodes SafetyVerdict samples
with the layout bench-rig/doc/several-machines.md documents, without any of the bench's code.

usage: verdicts.py ENDPOINT COUNT   (prints COUNT JSON lines, one per verdict)
"""
import json
import struct
import sys
import threading

import zenoh

# hil/SafetyVerdict/v1: little-endian, no padding (bench-rig/doc/several-machines.md, "Keys and wire format").
HEADER = "<QQQII"  # cycle, t_sim_ns, t_pub_ns, source, flags
VERDICT = HEADER + "3d3d3d3d3dIIII"  # rho, rho_max, sigma, s, s_lower; mode, valid, reason, pad
SIZE = struct.calcsize(VERDICT)


def main():
    endpoint, count = sys.argv[1], int(sys.argv[2])
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    lines, done = [], threading.Event()

    def on_sample(sample):
        if not str(sample.key_expr).endswith("/verdict") or done.is_set():
            return
        data = bytes(sample.payload.to_bytes())
        if len(data) != SIZE:
            raise SystemExit(f"{len(data)} bytes, the layout is {SIZE}")
        f = struct.unpack(VERDICT, data)
        cycle, sigma, mode = f[0], f[11:14], f[20]
        lines.append({"key": str(sample.key_expr), "encoding": str(sample.encoding),
                      "cycle": cycle, "mode": mode, "sigma1": sigma[0]})
        if len(lines) >= count:
            done.set()

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber("hil/**", on_sample)
        if not done.wait(20):
            raise SystemExit(f"only {len(lines)} verdicts in 20 s")
        sub.undeclare()
    for line in lines[:count]:
        print(json.dumps(line))


if __name__ == "__main__":
    main()
