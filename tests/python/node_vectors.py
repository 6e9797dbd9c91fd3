"""Reference frames of the node services, made by pydronecan (PyPI `dronecan`), as candump
`ID#DATA` lines: the dronecan crate's tests decode them and must encode the same frames.
Run: python3 tests/python/node_vectors.py (prints one `name frame frame ...` line per case)."""
import dronecan
from dronecan import uavcan, ardupilot
from dronecan.transport import Transfer


def frames(payload, **kw):
    t = Transfer(payload=payload, **kw)
    return " ".join("%08X#%s" % (f.message_id, bytes(f.bytes).hex().upper()) for f in t.to_frames())


def anonymous(payload, prio):
    # pydronecan's node: discriminator from the payload's CRC, as libcanard computes it.
    t = Transfer(payload=payload, source_node_id=0, transfer_priority=prio, discriminator=0)
    crc = dronecan.dsdl.common.crc16_from_bytes(t.payload)
    return frames(payload, source_node_id=0, transfer_priority=prio, discriminator=(crc & 0x7FFE) >> 1)


A = uavcan.protocol.dynamic_node_id.Allocation
uid = bytes(range(0xA0, 0xB0))
cases = {
    "alloc_request": anonymous(A(node_id=0, first_part_of_unique_id=True, unique_id=list(uid[:6])), 30),
    "alloc_followup": anonymous(A(node_id=0, first_part_of_unique_id=False, unique_id=list(uid[6:12])), 30),
    "alloc_response": frames(A(node_id=125, first_part_of_unique_id=False, unique_id=list(uid)),
                             source_node_id=127, transfer_priority=30, transfer_id=3),
    "node_info_request": frames(uavcan.protocol.GetNodeInfo.Request(), source_node_id=127, dest_node_id=20,
                                service_not_message=True, request_not_response=True, transfer_id=1,
                                transfer_priority=30),
    "node_info_response": frames(uavcan.protocol.GetNodeInfo.Response(
        status=uavcan.protocol.NodeStatus(uptime_sec=42, health=1, mode=2, sub_mode=3,
                                          vendor_specific_status_code=0xBEEF),
        software_version=uavcan.protocol.SoftwareVersion(major=2, minor=20, optional_field_flags=1,
                                                         vcs_commit=0x2DD1295F, image_crc=0x0123456789ABCDEF),
        hardware_version=uavcan.protocol.HardwareVersion(major=1, minor=0, unique_id=list(uid),
                                                         certificate_of_authenticity=list(b"coa")),
        name="org.am32.sitl"), source_node_id=20, dest_node_id=127, service_not_message=True,
        request_not_response=False, transfer_id=1, transfer_priority=30),
    "getset_request_name": frames(uavcan.protocol.param.GetSet.Request(index=0, name="TELEM_RATE",
        value=uavcan.protocol.param.Value(integer_value=50)), source_node_id=127, dest_node_id=20,
        service_not_message=True, request_not_response=True, transfer_id=2, transfer_priority=30),
    "getset_request_index": frames(uavcan.protocol.param.GetSet.Request(index=7), source_node_id=127,
        dest_node_id=20, service_not_message=True, request_not_response=True, transfer_id=3,
        transfer_priority=30),
    "getset_response": frames(uavcan.protocol.param.GetSet.Response(
        value=uavcan.protocol.param.Value(integer_value=25),
        default_value=uavcan.protocol.param.Value(integer_value=25),
        max_value=uavcan.protocol.param.NumericValue(integer_value=100),
        min_value=uavcan.protocol.param.NumericValue(integer_value=0), name="TELEM_RATE"),
        source_node_id=20, dest_node_id=127, service_not_message=True, request_not_response=False,
        transfer_id=2, transfer_priority=30),
    "getset_response_real_string": frames(uavcan.protocol.param.GetSet.Response(
        value=uavcan.protocol.param.Value(string_value=list(b"cw")),
        default_value=uavcan.protocol.param.Value(real_value=1.5),
        name="DIR"), source_node_id=20, dest_node_id=127, service_not_message=True,
        request_not_response=False, transfer_id=4, transfer_priority=30),
    "opcode_request": frames(uavcan.protocol.param.ExecuteOpcode.Request(opcode=0), source_node_id=127,
        dest_node_id=20, service_not_message=True, request_not_response=True, transfer_id=5,
        transfer_priority=30),
    "opcode_response": frames(uavcan.protocol.param.ExecuteOpcode.Response(argument=0, ok=True), source_node_id=20,
        dest_node_id=127, service_not_message=True, request_not_response=False, transfer_id=5,
        transfer_priority=30),
    "restart_request": frames(uavcan.protocol.RestartNode.Request(magic_number=0xACCE551B1E), source_node_id=127,
        dest_node_id=20, service_not_message=True, request_not_response=True, transfer_id=6,
        transfer_priority=30),
    "restart_response": frames(uavcan.protocol.RestartNode.Response(ok=True), source_node_id=20,
        dest_node_id=127, service_not_message=True, request_not_response=False, transfer_id=6,
        transfer_priority=30),
    "log": frames(uavcan.protocol.debug.LogMessage(level=uavcan.protocol.debug.LogLevel(value=2), source="esc",
        text="overcurrent trip at 40 A"), source_node_id=20, transfer_id=7, transfer_priority=30),
    "arming": frames(uavcan.equipment.safety.ArmingStatus(status=255), source_node_id=127, transfer_id=8,
                     transfer_priority=20),
    "safety": frames(ardupilot.indication.SafetyState(status=255), source_node_id=127, transfer_id=9,
                     transfer_priority=20),
    "rpm_command": frames(uavcan.equipment.esc.RPMCommand(rpm=[1000, -2000, 131071, -131072, 0, 7]),
                          source_node_id=127, transfer_id=10, transfer_priority=8),
}
for k, v in cases.items():
    print(k, v)
