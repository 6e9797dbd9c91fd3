"""A third-party UDRAL ESC ("drive") on Cyphal/CAN, written with pycyphal alone (none of the bench's
code), acting as a Zubax Telega or RaccoonLab drive would: plug-and-play node ID, registers,
ExecuteCommand restart/store, the UDRAL readiness/setpoint/feedback service and a first-order
motor.

usage: cyphal_drive.py [--iface vcan0] --unique-id HEX32 [--store PATH] [--log PATH]
                       [--timeout 120] [--nan-temperature] [--name org.example.udral_drive]
                       [--feedback-max-rate HZ]

  --iface            SocketCAN interface; classic CAN frames (MTU 8) even on an FD-capable one.
  --unique-id        the 16-byte unique ID as 32 hex digits (GetInfo, PnP hash).
  --store            JSON file of the persistent registers: read at each (re)start if present,
                     written on STORE_PERSISTENT_STATES and after a PnP allocation. Format:
                     {"NAME": VALUE, ...} with VALUE a uavcan.register.Value.1.0 as
                     pycyphal.dsdl.to_builtin gives it, e.g.
                     {"uavcan.node.id": {"natural16": {"value": [125]}},
                      "esc.index": {"natural8": {"value": [2]}}}.
                     It holds the registers read from it plus those written over the network
                     (Access), not the defaults. Without --store the same happens in memory.
  --log              JSON lines, one per event (below), appended; default: no log.
  --timeout          exit (code 0, `exit` reason "timeout") after this many seconds.
  --nan-temperature  Status reports NaN temperatures (a drive without sensors).
  --feedback-max-rate  throttle feedback/power/dynamics sent after setpoints to this rate
                     (UDRAL allows 50 Hz on classic CAN); default 0: after every setpoint.

Registers (uavcan.register.List/Access through pycyphal's register server; all mutable and
reported persistent): uavcan.node.id (natural16; 65535 = get one by PnP), uavcan.sub.setpoint.id
(default 1100), uavcan.sub.readiness.id (1101), uavcan.pub.feedback.id (1200 + 4 * esc.index),
uavcan.pub.status.id (+1), uavcan.pub.power.id (+2), uavcan.pub.dynamics.id (+3), esc.index
(natural8, 0: the element of the setpoint array), esc.mode (natural8, 0 ratiometric voltage,
2 speed in rad/s; any other: no power and Status fault_flags.control_mode), esc.max_speed
(real32, 1000 rad/s at a full ratiometric command); pycyphal adds uavcan.node.description,
uavcan.diagnostic.*, the ports' .type strings and uavcan.node.unique_id (read-only).
esc.* apply at once; node ID and port IDs at the next (re)start. A port whose ID is 65535 is
not used. Unsaved writes are lost on RESTART (the registers are re-read from the store).

Behaviour (reg/udral/service/actuator/esc/_.0.1.dsdl): STANDBY by default; ENGAGED only while
readiness says ENGAGED and it came within CONTROL_TIMEOUT (1 s); the setpoint is ignored unless
ENGAGED, zero when not received for 1 s, non-finite -> 0, negative -> 0 (no reverse), above 1 in
mode 0 -> 1 (UDRAL's saturation). Motor: first order, tau 50 ms, towards setpoint * esc.max_speed
(mode 0) or the setpoint in rad/s (mode 2), 0 unless ENGAGED. Feedback, power (16 V; current
0.2 A engaged + 25 A * (w / max_speed)^3) and dynamics (angular velocity and acceleration;
position and torque NaN; timestamp 0 = unknown) go out after every setpoint and every 0.5 s
without one; Status (303.15 K or NaN; error_count = readiness time-outs while ENGAGED) at 1 Hz.
Node: Heartbeat 1 Hz, GetInfo (--name, --unique-id), ExecuteCommand.1.3 (a 1.1 request decodes
as well): RESTART (65535) closes the node and makes it again from the store; STORE (65530)
writes the store; any other command: STATUS_BAD_COMMAND.

Log events, each {"t": seconds since start, "event": ..., ...}; NaN is the string "NaN":
  start {node_id, esc_index, esc_mode, ports: {name: id or null}}  each (re)start as node N
  allocated {node_id}       PnP done (also stored)
  readiness {state}         each change of the received readiness: SLEEP/STANDBY/ENGAGED/INVALID1
  engaged {} / standby {reason: "readiness"|"timeout"}   the drive leaves or enters ENGAGED
  setpoint {value, raw, reason}   each change of the applied setpoint between zero and non-zero:
                            value applied, raw the received element (null if none), reason
                            "setpoint"|"timeout"|"standby"
  restart {} / store {ok, error} / register_write {name, value}
  exit {reason: "sigterm"|"sigint"|"timeout", state, readiness, setpoint}  (last drive state,
                            last received readiness or null, last applied setpoint)
stdout: `anonymous` when it starts PnP, `node N` each time it runs as node N (flushed).
Exit codes: 0 on SIGTERM, SIGINT or --timeout; 1 when it cannot start (bad --unique-id, store
file unreadable or not JSON: the message names file:line:column, interface missing, DSDL);
2 bad arguments.
"""
import argparse
import asyncio
import json
import math
import os
import pathlib
import signal
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import cyphal_dsdl  # noqa: E402  (compiles the DSDL and puts it on sys.path first)

import pycyphal  # noqa: E402
import pycyphal.application  # noqa: E402
import pycyphal.dsdl  # noqa: E402
from pycyphal.application import register  # noqa: E402
from pycyphal.application.register.backend.dynamic import DynamicBackend  # noqa: E402
from pycyphal.application.register.backend.static import StaticBackend  # noqa: E402
from pycyphal.transport.can import CANTransport  # noqa: E402
from pycyphal.transport.can.media.socketcan import SocketCANMedia  # noqa: E402
import uavcan.node  # noqa: E402
import uavcan.primitive  # noqa: E402
import reg.udral.service.common  # noqa: E402
import reg.udral.service.actuator.common  # noqa: E402
import reg.udral.service.actuator.common.sp  # noqa: E402
import reg.udral.physics.electricity  # noqa: E402
import reg.udral.physics.dynamics.rotation  # noqa: E402
import reg.udral.physics.kinematics.rotation  # noqa: E402
import uavcan.si.unit.angle  # noqa: E402
import uavcan.si.unit.angular_acceleration  # noqa: E402
import uavcan.si.unit.angular_velocity  # noqa: E402
import uavcan.si.unit.electric_current  # noqa: E402
import uavcan.si.unit.temperature  # noqa: E402
import uavcan.si.unit.torque  # noqa: E402
import uavcan.si.unit.voltage  # noqa: E402
import uavcan.time  # noqa: E402

Readiness = reg.udral.service.common.Readiness_0_1
Setpoint = reg.udral.service.actuator.common.sp.Vector31_0_1
Feedback = reg.udral.service.actuator.common.Feedback_0_1
Status = reg.udral.service.actuator.common.Status_0_1
PowerTs = reg.udral.physics.electricity.PowerTs_0_1
PlanarTs = reg.udral.physics.dynamics.rotation.PlanarTs_0_1
ExecuteCommand = uavcan.node.ExecuteCommand_1_3

CONTROL_TIMEOUT = float(reg.udral.service.actuator.common.__0_1.CONTROL_TIMEOUT)  # 1 s
TAU = 0.05  # motor time constant, s
TICK = 0.01  # model and time-out step, s
IDLE_PUBLISH = 0.5  # feedback period without setpoints (UDRAL: at least 1 Hz)
VOLTAGE = 16.0
TEMPERATURE_K = 303.15
UNSET = 0xFFFF
STATE_NAMES = {0: "SLEEP", 1: "INVALID1", 2: "STANDBY", 3: "ENGAGED"}
PORTS = (  # (kind, port name as in uavcan.KIND.NAME.id, type)
    ("sub", "setpoint", Setpoint),
    ("sub", "readiness", Readiness),
    ("pub", "feedback", Feedback),
    ("pub", "status", Status),
    ("pub", "power", PowerTs),
    ("pub", "dynamics", PlanarTs),
)


class StartError(Exception):
    pass


class Log:
    def __init__(self, path):
        self.t0 = time.monotonic()
        self.f = open(path, "a", buffering=1) if path else None

    def __call__(self, event, **fields):
        if self.f:
            rec = {"t": round(time.monotonic() - self.t0, 6), "event": event, **fields}
            self.f.write(json.dumps(cyphal_dsdl.jsonable(rec), allow_nan=False) + "\n")


def plain(value):
    """A register value for the log: a string, hex bytes, a number or a list of numbers."""
    v = register.ValueProxy(value)
    if value.string is not None:
        return str(v)
    if value.unstructured is not None:
        return bytes(value.unstructured.value).hex()
    if value.empty is not None:
        return None
    real = value.real16 is not None or value.real32 is not None or value.real64 is not None
    nums = v.floats if real else v.ints
    return nums[0] if len(nums) == 1 else nums


class Store:
    """The persistent registers: {name: builtin Value}, mirrored in a JSON file if one is given."""

    def __init__(self, path):
        self.path = pathlib.Path(path) if path else None
        self.data = {}
        self.reload()

    def reload(self):
        """Reads the file (if any); without one the registers stay as last saved in memory."""
        if not (self.path and self.path.exists()):
            return
        try:
            text = self.path.read_text()
        except OSError as e:
            raise StartError(f"{self.path}: cannot read the store: {e}") from e
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise StartError(f"{self.path}:{e.lineno}:{e.colno}: the store is not JSON: {e.msg}") from e
        if not isinstance(data, dict):
            raise StartError(f"{self.path}: the store must be a JSON object of registers")
        for name, builtin in data.items():
            try:
                self.value(builtin)
            except Exception as e:  # pycyphal raises several kinds for a bad builtin
                raise StartError(f"{self.path}: register {name!r}: not a uavcan.register.Value: {e}") from e
        self.data = data

    @staticmethod
    def value(builtin):
        return pycyphal.dsdl.update_from_builtin(register.Value(), builtin)

    def save(self, values):
        """Adds {name: Value} to the store and writes the file (atomically); OSError if it cannot."""
        self.data.update({n: pycyphal.dsdl.to_builtin(v) for n, v in values.items()})
        if self.path:
            tmp = self.path.with_name(self.path.name + ".tmp")
            tmp.write_text(json.dumps(self.data, indent=1, sort_keys=True) + "\n")
            os.replace(tmp, self.path)


class StoredBackend(StaticBackend):
    """pycyphal's in-memory register table, reported persistent: the Store keeps it on disk."""

    def __init__(self):
        super().__init__(None)

    @property
    def persistent(self):
        return True


class DriveRegistry(register.Registry):
    """A registry whose network writes are seen (logged, remembered for STORE, applied)."""

    def __init__(self, on_write):
        self._static = StoredBackend()
        self._dynamic = DynamicBackend()
        self._on_write = on_write
        super().__init__()

    @property
    def backends(self):
        return [self._static, self._dynamic]

    @property
    def environment_variables(self):
        return {}

    def _create_static(self, name, value):
        self._static[name] = value

    def _create_dynamic(self, name, getter, setter):
        self._dynamic[name] = getter if setter is None else (getter, setter)

    def __setitem__(self, name, value):
        super().__setitem__(name, value)
        # Only the register server assigns existing static registers: pycyphal's own port
        # registers are callables, and this script creates with setdefault.
        if not callable(value) and not isinstance(value, tuple):
            self._on_write(name)


def make_registry(store, on_write, unique_id):
    reg_ = DriveRegistry(on_write)
    for name, builtin in store.data.items():
        reg_.setdefault(name, Store.value(builtin))
    R = register
    reg_.setdefault("uavcan.node.id", R.Value(natural16=R.Natural16([UNSET])))
    index = int(reg_.setdefault("esc.index", R.Value(natural8=R.Natural8([0]))))
    reg_.setdefault("esc.mode", R.Value(natural8=R.Natural8([0])))
    reg_.setdefault("esc.max_speed", R.Value(real32=R.Real32([1000.0])))
    base = 1200 + 4 * index
    defaults = {"setpoint": 1100, "readiness": 1101, "feedback": base, "status": base + 1,
                "power": base + 2, "dynamics": base + 3}
    for kind, name, _t in PORTS:
        reg_.setdefault(f"uavcan.{kind}.{name}.id", R.Value(natural16=R.Natural16([defaults[name]])))
    reg_["uavcan.node.unique_id"] = lambda: R.Unstructured(unique_id)
    return reg_


class Drive:
    """The UDRAL service state and motor model of one node session."""

    def __init__(self, log, registry):
        self.log = log
        self.registry = registry
        self.state = 2  # STANDBY
        self.readiness = None  # last received value
        self.readiness_at = -math.inf
        self.raw = None  # last received element
        self.setpoint_at = -math.inf
        self.applied = 0.0
        self.omega = 0.0
        self.target = 0.0
        self.error_count = 0
        self.last_publish = -math.inf
        self.load_params()

    def load_params(self):
        r = self.registry
        self.index = int(r["esc.index"])
        self.mode = int(r["esc.mode"])
        self.max_speed = float(r["esc.max_speed"])

    def on_readiness(self, value, now):
        if value != self.readiness:
            self.log("readiness", state=STATE_NAMES.get(value, str(value)))
        self.readiness = value
        self.readiness_at = now
        if value == 3:
            if self.state != 3:
                self.state = 3
                self.log("engaged")
        else:
            self.disengage(0 if value == 0 else 2, "readiness")

    def disengage(self, state, reason):
        was = self.state
        self.state = state
        if was == 3:
            self.log("standby", reason=reason)
            self.apply("standby")

    def on_setpoint(self, values, now):
        self.raw = float(values[self.index]) if self.index < len(values) else 0.0
        self.setpoint_at = now
        self.apply("setpoint")

    def apply(self, reason):
        """The applied setpoint from the last received one, the state and the time-out."""
        raw = self.raw
        if self.state != 3:
            value, reason = 0.0, "standby"
        elif raw is None or not math.isfinite(raw) or raw < 0:
            value = 0.0
        else:
            value = min(raw, 1.0) if self.mode == 0 else raw
        if (value != 0.0) != (self.applied != 0.0):
            self.log("setpoint", value=value, raw=raw, reason=reason)
        self.applied = value
        if self.mode == 0:
            self.target = value * self.max_speed
        elif self.mode == 2:
            self.target = value
        else:
            self.target = 0.0

    def tick(self, now, dt):
        if self.state == 3 and now - self.readiness_at > CONTROL_TIMEOUT:
            self.error_count += 1
            self.disengage(2, "timeout")
        if self.raw is not None and now - self.setpoint_at > CONTROL_TIMEOUT:
            self.raw = None
            self.apply("timeout")
        self.omega += (self.target - self.omega) * (1.0 - math.exp(-dt / TAU))

    def demand_pct(self):
        ratio = self.applied if self.mode == 0 else (self.target / self.max_speed if self.max_speed else 0.0)
        return max(-128, min(127, round(100.0 * ratio)))

    def health(self):
        return uavcan.node.Health_1.WARNING if self.mode not in (0, 2) else uavcan.node.Health_1.NOMINAL

    def feedback(self):
        hb = reg.udral.service.common.Heartbeat_0_1(
            readiness=Readiness(self.state), health=uavcan.node.Health_1(self.health()))
        return Feedback(heartbeat=hb, demand_factor_pct=self.demand_pct())

    def power(self):
        ratio = self.omega / self.max_speed if self.max_speed else 0.0
        current = (0.2 if self.state == 3 else 0.0) + 25.0 * abs(ratio) ** 3
        si = uavcan.si.unit
        value = reg.udral.physics.electricity.Power_0_1(
            current=si.electric_current.Scalar_1(current), voltage=si.voltage.Scalar_1(VOLTAGE))
        return PowerTs(timestamp=uavcan.time.SynchronizedTimestamp_1(0), value=value)

    def dynamics(self):
        si = uavcan.si.unit
        kin = reg.udral.physics.kinematics.rotation.Planar_0_1(
            angular_position=si.angle.Scalar_1(math.nan),
            angular_velocity=si.angular_velocity.Scalar_1(self.omega),
            angular_acceleration=si.angular_acceleration.Scalar_1((self.target - self.omega) / TAU))
        value = reg.udral.physics.dynamics.rotation.Planar_0_1(kinematics=kin, torque=si.torque.Scalar_1(math.nan))
        return PlanarTs(timestamp=uavcan.time.SynchronizedTimestamp_1(0), value=value)

    def status(self, nan_temperature):
        t = math.nan if nan_temperature else TEMPERATURE_K
        k = uavcan.si.unit.temperature.Scalar_1
        flags = reg.udral.service.actuator.common.FaultFlags_0_1(control_mode=self.mode not in (0, 2))
        return Status(motor_temperature=k(t), controller_temperature=k(t), error_count=self.error_count,
                      fault_flags=flags)



def make_transport(iface, node_id):
    try:
        return CANTransport(SocketCANMedia(iface, mtu=8), node_id)
    except OSError as e:
        raise StartError(f"{iface}: cannot open the SocketCAN interface: {e}") from e


async def wait_or(event, seconds):
    """Sleeps `seconds` or until `event` is set; True when it was set."""
    try:
        await asyncio.wait_for(event.wait(), seconds)
        return True
    except asyncio.TimeoutError:
        return False


async def allocate(iface, unique_id, stop):
    """Plug-and-play on an anonymous transport: the node ID, or None when stopped first."""
    from pycyphal.application.plug_and_play import Allocatee

    print("anonymous", flush=True)
    transport = make_transport(iface, None)
    allocatee = Allocatee(transport, unique_id)
    try:
        while allocatee.get_result() is None:
            if await wait_or(stop, 0.05):
                return None
        return allocatee.get_result()
    finally:
        allocatee.close()
        transport.close()


class Session:
    """One life of the node, from a (re)start to RESTART or the stop."""

    def __init__(self, args, log, store, unique_id):
        self.args, self.log, self.store, self.unique_id = args, log, store, unique_id
        self.written = set()
        self.drive = None
        self.restart = asyncio.Event()
        self.registry = make_registry(store, self.on_write, unique_id)

    def on_write(self, name):
        self.written.add(name)
        self.log("register_write", name=name, value=plain(self.registry[name].value))
        if name.startswith("esc.") and self.drive is not None:
            self.drive.load_params()

    async def run(self, stop):
        """Runs until RESTART (returns None) or `stop` (returns the drive's last state)."""
        node_id = int(self.registry["uavcan.node.id"])
        if node_id > 127:  # classic CAN's range: unset
            node_id = await allocate(self.args.iface, self.unique_id, stop)
            if node_id is None:
                return {"state": None, "readiness": None, "setpoint": 0.0}
            self.log("allocated", node_id=node_id)
            try:
                self.store.save({"uavcan.node.id": register.Value(natural16=register.Natural16([node_id]))})
            except OSError as e:
                print(f"cyphal_drive: {self.store.path}: cannot store the allocated node ID: {e}",
                      file=sys.stderr, flush=True)
            self.registry = make_registry(self.store, self.on_write, self.unique_id)
        info = pycyphal.application.NodeInfo(
            name=self.args.name, unique_id=self.unique_id,
            software_version=uavcan.node.Version_1(1, 0), hardware_version=uavcan.node.Version_1(1, 0))
        node = pycyphal.application.make_node(info, self.registry, transport=make_transport(self.args.iface, node_id))
        try:
            self.drive = Drive(self.log, self.registry)
            ports = self.make_ports(node)
            self.log("start", node_id=node_id, esc_index=self.drive.index, esc_mode=self.drive.mode,
                     ports={n: (None if p is None else p.port_id) for n, p in ports.items()})
            node.get_server(ExecuteCommand).serve_in_background(self.on_command)
            node.start()
            print(f"node {node_id}", flush=True)
            await self.loop(ports, stop)
        finally:
            node.close()
        d = self.drive
        return None if self.restart.is_set() else {
            "state": STATE_NAMES[d.state], "readiness": STATE_NAMES.get(d.readiness), "setpoint": d.applied}

    def make_ports(self, node):
        ports = {}
        for kind, name, dtype in PORTS:
            try:
                ports[name] = (node.make_publisher if kind == "pub" else node.make_subscriber)(dtype, name)
            except pycyphal.application.PortNotConfiguredError:
                ports[name] = None  # ID 65535: this drive does not use the port
        drive = self.drive

        async def on_readiness(msg, _meta):
            drive.on_readiness(int(msg.value), time.monotonic())

        async def on_setpoint(msg, _meta):
            now = time.monotonic()
            drive.on_setpoint(msg.value, now)
            rate = self.args.feedback_max_rate
            if rate <= 0 or now - drive.last_publish >= 1.0 / rate:
                self.publish(ports, now)

        if ports["readiness"]:
            ports["readiness"].receive_in_background(on_readiness)
        if ports["setpoint"]:
            ports["setpoint"].receive_in_background(on_setpoint)
        return ports

    def publish(self, ports, now):
        d = self.drive
        d.last_publish = now
        for name, make in (("feedback", d.feedback), ("power", d.power), ("dynamics", d.dynamics)):
            if ports[name]:
                ports[name].publish_soon(make())

    async def loop(self, ports, stop):
        prev = last_status = time.monotonic()
        while not stop.is_set() and not self.restart.is_set():
            await asyncio.sleep(TICK)
            now = time.monotonic()
            self.drive.tick(now, now - prev)
            prev = now
            if now - self.drive.last_publish >= IDLE_PUBLISH:
                self.publish(ports, now)
            if now - last_status >= 1.0 and ports["status"]:
                last_status = now
                ports["status"].publish_soon(self.drive.status(self.args.nan_temperature))

    async def on_command(self, req, _meta):
        R = ExecuteCommand.Response
        if req.command == ExecuteCommand.Request.COMMAND_RESTART:
            self.log("restart")
            # After the response has gone out.
            asyncio.get_running_loop().call_later(0.1, self.restart.set)
            return R(status=R.STATUS_SUCCESS)
        if req.command == ExecuteCommand.Request.COMMAND_STORE_PERSISTENT_STATES:
            try:
                self.store.save({n: self.registry[n].value for n in self.written})
            except OSError as e:
                self.log("store", ok=False, error=str(e))
                return R(status=R.STATUS_FAILURE)
            self.log("store", ok=True, error=None)
            return R(status=R.STATUS_SUCCESS)
        return R(status=R.STATUS_BAD_COMMAND)


async def amain(args, unique_id, log):
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    why = []

    def stopper(reason):
        def f():
            why.append(reason)
            stop.set()
        return f

    loop.add_signal_handler(signal.SIGTERM, stopper("sigterm"))
    loop.add_signal_handler(signal.SIGINT, stopper("sigint"))
    loop.call_later(args.timeout, stopper("timeout"))
    store = Store(args.store)
    last = None
    while last is None and not stop.is_set():
        last = await Session(args, log, store, unique_id).run(stop)
        if last is None and not stop.is_set():
            store.reload()
    last = last or {"state": None, "readiness": None, "setpoint": 0.0}
    log("exit", reason=why[0] if why else "sigterm", **last)


def parse_args(argv):
    ap = argparse.ArgumentParser(description="A UDRAL drive on Cyphal/CAN (pycyphal).")
    ap.add_argument("--iface", default="vcan0")
    ap.add_argument("--unique-id", required=True)
    ap.add_argument("--store")
    ap.add_argument("--log")
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--nan-temperature", action="store_true")
    ap.add_argument("--name", default="org.example.udral_drive")
    ap.add_argument("--feedback-max-rate", type=float, default=0.0)
    return ap.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    try:
        unique_id = bytes.fromhex(args.unique_id)
        if len(unique_id) != 16:
            raise ValueError(f"{len(unique_id)} bytes")
    except ValueError as e:
        print(f"cyphal_drive: --unique-id {args.unique_id!r}: need 32 hex digits (16 bytes): {e}",
              file=sys.stderr, flush=True)
        return 1
    try:
        asyncio.run(amain(args, unique_id, Log(args.log)))
    except (StartError, OSError) as e:
        print(f"cyphal_drive: {e}", file=sys.stderr, flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
