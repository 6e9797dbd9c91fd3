"""Decodes every Cyphal/CAN transfer in a candump -L capture with pycyphal's own code (none of the
bench's): pycyphal's candump line parser, its CAN tracer (frame parsing, transfer reassembly
with the transfer CRC and the toggle/transfer-ID checks) and pycyphal.dsdl deserialization.

usage: cyphal_decode.py CAPTURE [--types JSON|FILE]

CAPTURE: lines `(SECONDS.MICROS) IFACE ID#DATA` (or `ID##FDATA` for CAN FD) as `candump -L`
writes them; empty lines and lines starting with `#` are skipped; 11-bit, remote and non-Cyphal
frames are counted in `ignored_frames`. Each interface is reassembled on its own.

--types: a JSON object (inline, or the name of a file holding one) mapping "subject:N" or
"service:N" to a full type name, e.g.
{"subject:1100": "reg.udral.service.actuator.common.sp.Vector31.0.1"}. Ports with a fixed ID in
the `uavcan` namespace are known without it (Heartbeat 7509, GetInfo 430, register.Access 384,
List 385, ExecuteCommand 435, NodeIDAllocationData.1.0 8166, .2.0 8165, ...; for a port with
several versions the lowest major version with its highest minor: ExecuteCommand.1.3).
--types overrides them.

stdout: one JSON line per transfer, in capture order:
  {"t": capture time of its last frame (s), "iface": ..., "kind": "message"|"request"|"response",
   "port": N, "source": N|null (anonymous), "destination": N|null, "priority": 0..7,
   "transfer_id": N, "repeated_tid": false|true, "type": "uavcan.node.Heartbeat.1.0"|null,
   "value": {...}|null, "error": null|"..."}
value is pycyphal.dsdl.to_builtin of the object (variable-length byte arrays that are UTF-8
become strings). Floats that JSON cannot hold are the strings "NaN", "Infinity", "-Infinity".
A transfer on a port with no known type has type and value null and no error (counted in
`untyped`). error is "reassembly: <pycyphal's TransferReassemblyErrorID>" for a frame that did
not fit a transfer (then type and value are null and transfer_id is the frame's),
"incomplete: ..." for a multi-frame transfer whose sender began the next one before sending its
last frame (pycyphal drops it silently; a sender losing frames), or "deserialize: ..." when the
payload is not a valid instance of the type.
repeated_tid is true for a transfer whose transfer ID equals the last one of its session within
the transfer-ID time-out (2 x the session's mean interval, at most 2 s): a node that restarted
(its transfer IDs begin again at 0) or a repeated frame. pycyphal's reassembler rejects it as a
duplicate; this script decodes it with a fresh reassembler, and counts it, not as an error.
Last line: {"transfers": N (the lines above), "errors": M (lines with an error), "untyped": U,
"frames": F, "ignored_frames": I, "cut": C, "repeated_tid": R}. Not errors, counted in `cut`:
frames of a session (source, destination, port) before its first start-of-transfer frame (the
capture began mid-transfer), and transfers still incomplete at the end of the capture.

Exit codes: 0 all transfers decoded; 1 some transfer failed to reassemble or deserialize;
2 bad usage, --types or an unreadable capture, or a line that is not a candump record
(the message names file:line).
"""
import argparse
import importlib
import json
import pathlib
import pkgutil
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import cyphal_dsdl  # noqa: E402  (compiles the DSDL and puts it on sys.path first)

import pycyphal  # noqa: E402
import pycyphal.dsdl  # noqa: E402
import pycyphal.transport.can as can  # noqa: E402
from pycyphal.transport import MessageDataSpecifier, ServiceDataSpecifier, Timestamp  # noqa: E402
from pycyphal.transport.can.media import DataFrame  # noqa: E402
from pycyphal.transport.can.media.candump._candump import DataFrameRecord, Record  # noqa: E402


class UsageError(Exception):
    pass


def type_class(name):
    """The generated class of a full DSDL name like uavcan.node.Heartbeat.1.0."""
    parts = name.split(".")
    if len(parts) < 4 or not (parts[-1].isdigit() and parts[-2].isdigit()):
        raise UsageError(f"{name!r}: not a full type name NS.Type.MAJOR.MINOR")
    try:
        module = importlib.import_module(".".join(parts[:-3]))
        return getattr(module, f"{parts[-3]}_{parts[-2]}_{parts[-1]}")
    except (ImportError, AttributeError) as e:
        raise UsageError(f"{name!r}: no such type in the compiled DSDL ({cyphal_dsdl.source_dir()})") from e


def type_name(cls):
    m = pycyphal.dsdl.get_model(cls)
    return f"{m.full_name}.{m.version.major}.{m.version.minor}"


def fixed_ports():
    """{("subject"|"service", id): class} of the `uavcan` namespace's fixed port IDs."""
    import uavcan

    best = {}
    for info in pkgutil.walk_packages(uavcan.__path__, "uavcan."):
        module = importlib.import_module(info.name)
        for attr in dir(module):
            cls = getattr(module, attr)
            if not isinstance(cls, type) or not attr[-1].isdigit():
                continue
            try:
                port = pycyphal.dsdl.get_fixed_port_id(cls)
                model = pycyphal.dsdl.get_model(cls)
            except (TypeError, AttributeError):
                continue
            if port is None:
                continue
            key = ("service" if pycyphal.dsdl.is_service_type(cls) else "subject", port)
            v = (model.version.major, -model.version.minor)
            if key not in best or v < best[key][0]:
                best[key] = (v, cls)
    return {k: c for k, (_, c) in best.items()}


def parse_types(text):
    """--types: inline JSON or a file name; returns {(kind, id): class}."""
    if text is None:
        return {}
    try:
        spec = json.loads(text)
    except ValueError:
        try:
            spec = json.loads(pathlib.Path(text).read_text())
        except (OSError, ValueError) as e:
            raise UsageError(f"--types: neither JSON nor a readable JSON file: {e}") from e
    if not isinstance(spec, dict):
        raise UsageError("--types: must be a JSON object of \"subject:N\"/\"service:N\" to type names")
    out = {}
    for key, name in spec.items():
        kind, _, num = key.partition(":")
        limit = {"subject": 8191, "service": 511}.get(kind)
        if limit is None or not num.isdigit() or int(num) > limit:
            raise UsageError(f"--types: key {key!r}: want subject:0..8191 or service:0..511")
        if not isinstance(name, str):
            raise UsageError(f"--types: {key!r}: the type name must be a string")
        cls = type_class(name)
        if pycyphal.dsdl.is_service_type(cls) != (kind == "service"):
            raise UsageError(f"--types: {key!r}: {name} is not a {'service' if kind == 'service' else 'message'} type")
        out[(kind, int(num))] = cls
    return out


class Decoder:
    def __init__(self, types):
        self.types = types
        self.tracers = {}
        self.started = set()  # sessions that have shown a start-of-transfer frame
        self.repeated = set()  # sessions whose transfer under way repeats the last transfer ID
        self.open = {}  # session -> the transfer ID of its multi-frame transfer under way, or None
        self.n = {"transfers": 0, "errors": 0, "untyped": 0, "frames": 0, "ignored_frames": 0, "cut": 0,
                  "repeated_tid": 0}

    def frame(self, rec):
        """One candump record; returns the JSON lines of the transfers (or errors) it ended."""
        self.n["frames"] += 1
        ts = Timestamp(system_ns=rec.ts.system_ns, monotonic_ns=rec.ts.system_ns)
        cap = can.CANCapture(ts, DataFrame(rec.fmt, rec.can_id, bytearray(rec.can_payload)), own=False)
        parsed = cap.parse()
        if parsed is None:
            self.n["ignored_frames"] += 1
            return []
        spec, priority, frame = parsed
        session = (rec.iface_name, spec)
        base = {"t": round(rec.ts.system_ns * 1e-9, 6), "iface": rec.iface_name}
        out = []
        if frame.start_of_transfer:
            self.started.add(session)
            if self.open.get(session) is not None:  # pycyphal's reassembler drops it silently
                out.append(self.line(base, spec, int(priority), self.open[session], False,
                                     error="incomplete: a new transfer began before its last frame"))
        elif session not in self.started:
            self.n["cut"] += 1
            return []
        self.open[session] = None if frame.end_of_transfer else frame.transfer_id
        trace = self.tracer(session).update(cap)
        if isinstance(trace, can.CANErrorTrace) and frame.start_of_transfer and \
                trace.error.name == "UNEXPECTED_TRANSFER_ID":
            # The transfer ID of the last transfer again, within the transfer-ID time-out: a node
            # that restarted (its IDs begin at 0 again) or a repeated frame. A fresh reassembler
            # takes it as the new transfer it is; the line says so.
            self.repeated.add(session)
            trace = self.tracer(session, fresh=True).update(cap)
        if trace is None:
            return out
        repeated = session in self.repeated
        self.repeated.discard(session)
        if isinstance(trace, can.CANErrorTrace):
            self.open[session] = None
            return out + [self.line(base, spec, int(priority), frame.transfer_id, repeated,
                                    error=f"reassembly: {trace.error.name}")]
        meta = trace.transfer.metadata
        return out + [self.line(base, spec, int(meta.priority), meta.transfer_id, repeated,
                                payload=trace.transfer.fragmented_payload)]

    def tracer(self, session, fresh=False):
        """pycyphal's CAN tracer, one per session so that one can be reset alone."""
        if fresh or session not in self.tracers:
            self.tracers[session] = can.CANTracer()
        return self.tracers[session]

    def line(self, base, spec, priority, transfer_id, repeated, payload=None, error=None):
        ds = spec.data_specifier
        if isinstance(ds, MessageDataSpecifier):
            kind, key = "message", ("subject", ds.subject_id)
        else:
            kind = "request" if ds.role == ServiceDataSpecifier.Role.REQUEST else "response"
            key = ("service", ds.service_id)
        out = dict(base, kind=kind, port=key[1], source=spec.source_node_id, destination=spec.destination_node_id,
                   priority=priority, transfer_id=transfer_id, repeated_tid=repeated, type=None, value=None,
                   error=error)
        cls = self.types.get(key)
        if error is None and cls is None:
            self.n["untyped"] += 1
        elif error is None:
            out["type"] = type_name(cls)
            if kind != "message":
                cls = cls.Request if kind == "request" else cls.Response
            try:
                obj = pycyphal.dsdl.deserialize(cls, payload)
            except Exception as e:  # a generated deserializer may raise on malformed input
                obj, why = None, f"{type(e).__name__}: {e}"
            else:
                why = "the payload is not a valid instance"
            if obj is None:
                out["error"] = f"deserialize: {out['type']}: {why} ({sum(map(len, payload))} bytes)"
            else:
                out["value"] = cyphal_dsdl.jsonable(pycyphal.dsdl.to_builtin(obj))
        self.n["transfers"] += 1
        self.n["errors"] += out["error"] is not None
        self.n["repeated_tid"] += repeated
        return out

    def finish(self):
        self.n["cut"] += sum(tid is not None for tid in self.open.values())
        return self.n


def read_records(path):
    """(line number, DataFrameRecord) for each frame; UsageError for a line that is no record."""
    try:
        f = open(path, encoding="utf8")
    except OSError as e:
        raise UsageError(f"{path}: cannot read the capture: {e}") from e
    with f:
        for no, text in enumerate(f, 1):
            if not text.strip() or text.lstrip().startswith("#"):
                continue
            rec = Record.parse(text)
            if rec is None:
                raise UsageError(f"{path}:{no}: not a candump -L record: {text.strip()[:80]!r}")
            yield rec


def main(argv=None):
    ap = argparse.ArgumentParser(description="Decode the Cyphal/CAN transfers of a candump -L capture (pycyphal).")
    ap.add_argument("capture")
    ap.add_argument("--types")
    args = ap.parse_args(argv)
    try:
        types = fixed_ports()
        types.update(parse_types(args.types))
        dec = Decoder(types)
        for rec in read_records(args.capture):
            if not isinstance(rec, DataFrameRecord):  # a remote frame
                dec.n["frames"] += 1
                dec.n["ignored_frames"] += 1
                continue
            for out in dec.frame(rec):
                sys.stdout.write(json.dumps(out, allow_nan=False) + "\n")
    except UsageError as e:
        sys.stdout.flush()
        print(f"cyphal_decode: {e}", file=sys.stderr, flush=True)
        return 2
    n = dec.finish()
    print(json.dumps(n), flush=True)
    return 1 if n["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
