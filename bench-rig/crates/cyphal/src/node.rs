//! The node services a user needs at bring-up: Heartbeat, GetInfo and ExecuteCommand
//! (restart, store), as plain structs.

use canadensis_data_types::uavcan::node::execute_command_1_3::{ExecuteCommandRequest, ExecuteCommandResponse};
use canadensis_data_types::uavcan::node::get_info_1_0::GetInfoResponse;
use canadensis_data_types::uavcan::node::health_1_0::Health;
use canadensis_data_types::uavcan::node::heartbeat_1_0::Heartbeat as CHeartbeat;
use canadensis_data_types::uavcan::node::mode_1_0::Mode;
use canadensis_data_types::uavcan::node::version_1_0::Version;

use crate::{DecodeError, EncodeError, decode, encode};

/// uavcan.node.Heartbeat.1.0, sent at 1 Hz by every node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Heartbeat {
    pub uptime_s: u32,
    /// 0 nominal, 1 advisory, 2 caution, 3 warning.
    pub health: u8,
    /// 0 operational, 1 initialization, 2 maintenance, 3 software update.
    pub mode: u8,
    pub vendor_specific_status_code: u8,
}

impl Heartbeat {
    pub const HEALTH_NOMINAL: u8 = 0;
    pub const HEALTH_WARNING: u8 = 3;
    pub const MODE_OPERATIONAL: u8 = 0;

    pub fn encode(&self) -> Vec<u8> {
        encode(&CHeartbeat {
            uptime: self.uptime_s,
            health: Health { value: self.health },
            mode: Mode { value: self.mode },
            vendor_specific_status_code: self.vendor_specific_status_code,
        })
    }

    pub fn decode(payload: &[u8]) -> Result<Heartbeat, DecodeError> {
        let h: CHeartbeat = decode("uavcan.node.Heartbeat.1.0", payload)?;
        Ok(Heartbeat {
            uptime_s: h.uptime,
            health: h.health.value,
            mode: h.mode.value,
            vendor_specific_status_code: h.vendor_specific_status_code,
        })
    }

    pub fn health_name(health: u8) -> &'static str {
        ["NOMINAL", "ADVISORY", "CAUTION", "WARNING"][usize::from(health & 3)]
    }

    pub fn mode_name(mode: u8) -> &'static str {
        ["OPERATIONAL", "INITIALIZATION", "MAINTENANCE", "SOFTWARE_UPDATE"][usize::from(mode & 3)]
    }
}

/// uavcan.node.GetInfo.1.0's answer (the request is empty).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    pub protocol_version: (u8, u8),
    pub hardware_version: (u8, u8),
    pub software_version: (u8, u8),
    pub software_vcs_revision_id: u64,
    pub unique_id: [u8; 16],
    /// As sent (not necessarily UTF-8).
    pub name: Vec<u8>,
}

impl NodeInfo {
    pub fn decode(payload: &[u8]) -> Result<NodeInfo, DecodeError> {
        let r: GetInfoResponse = decode("uavcan.node.GetInfo.1.0 response", payload)?;
        let v = |v: &Version| (v.major, v.minor);
        Ok(NodeInfo {
            protocol_version: v(&r.protocol_version),
            hardware_version: v(&r.hardware_version),
            software_version: v(&r.software_version),
            software_vcs_revision_id: r.software_vcs_revision_id,
            unique_id: r.unique_id,
            name: r.name.to_vec(),
        })
    }

    pub fn encode(&self) -> Result<Vec<u8>, EncodeError> {
        let v = |(major, minor)| Version { major, minor };
        let name = heapless::Vec::from_slice(&self.name)
            .map_err(|_| EncodeError::Value { field: "name", why: format!("{} bytes, at most 50", self.name.len()) })?;
        Ok(encode(&GetInfoResponse {
            protocol_version: v(self.protocol_version),
            hardware_version: v(self.hardware_version),
            software_version: v(self.software_version),
            software_vcs_revision_id: self.software_vcs_revision_id,
            unique_id: self.unique_id,
            name,
            software_image_crc: heapless::Vec::new(),
            certificate_of_authenticity: heapless::Vec::new(),
        }))
    }
}

/// uavcan.node.ExecuteCommand's standard commands the bench sends.
pub mod command {
    pub const RESTART: u16 = 65535;
    pub const STORE_PERSISTENT_STATES: u16 = 65530;
}

pub fn execute_command_request(command: u16) -> Vec<u8> {
    encode(&ExecuteCommandRequest { command, parameter: heapless::Vec::new() })
}

/// A request's command (what a node's side reads).
pub fn decode_execute_command_request(payload: &[u8]) -> Result<u16, DecodeError> {
    let r: ExecuteCommandRequest = decode("uavcan.node.ExecuteCommand request", payload)?;
    Ok(r.command)
}

/// The answer's status: 0 success, 1 failure, 2 not authorized, 3 bad command, 4 bad
/// parameter, 5 bad state, 6 internal error. A 1.1 answer (no output) reads the same.
pub fn decode_execute_command_response(payload: &[u8]) -> Result<u8, DecodeError> {
    let r: ExecuteCommandResponse = decode("uavcan.node.ExecuteCommand response", payload)?;
    Ok(r.status)
}

pub fn execute_command_response(status: u8) -> Vec<u8> {
    encode(&ExecuteCommandResponse { status, output: heapless::Vec::new() })
}

pub fn execute_status_name(status: u8) -> &'static str {
    match status {
        0 => "success",
        1 => "failure",
        2 => "not authorized",
        3 => "bad command",
        4 => "bad parameter",
        5 => "bad state",
        6 => "internal error",
        _ => "unknown status",
    }
}
