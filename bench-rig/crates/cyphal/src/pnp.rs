//! Plug-and-play node-ID allocation on classic CAN (uavcan.pnp.NodeIDAllocationData.1.0):
//! an anonymous node sends a 48-bit hash of its unique ID; the allocator answers with the
//! same hash and a node ID. The table that remembers who got what is the bench's.

use canadensis_data_types::uavcan::node::id_1_0::ID;
use canadensis_data_types::uavcan::pnp::node_id_allocation_data_1_0::NodeIDAllocationData;

use crate::{DecodeError, decode, encode};

/// A request (no node ID) or an answer (with one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Allocation {
    /// The low 48 bits of a hash of the node's unique ID (the node chooses the hash).
    pub unique_id_hash: u64,
    pub node_id: Option<u16>,
}

impl Allocation {
    pub const HASH_MASK: u64 = (1 << 48) - 1;

    pub fn encode(&self) -> Vec<u8> {
        let mut allocated_node_id = heapless::Vec::new();
        if let Some(n) = self.node_id {
            let _ = allocated_node_id.push(ID { value: n }); // capacity 1: cannot fail
        }
        encode(&NodeIDAllocationData { unique_id_hash: self.unique_id_hash & Self::HASH_MASK, allocated_node_id })
    }

    pub fn decode(payload: &[u8]) -> Result<Allocation, DecodeError> {
        let a: NodeIDAllocationData = decode("uavcan.pnp.NodeIDAllocationData.1.0", payload)?;
        Ok(Allocation { unique_id_hash: a.unique_id_hash, node_id: a.allocated_node_id.first().map(|i| i.value) })
    }
}

/// The hash pycyphal's allocatee sends: CRC-64/WE of the unique ID, low 48 bits.
pub fn unique_id_hash(unique_id: &[u8; 16]) -> u64 {
    crc64_we(unique_id) & Allocation::HASH_MASK
}

fn crc64_we(bytes: &[u8]) -> u64 {
    let mut crc: u64 = !0;
    for b in bytes {
        crc ^= u64::from(*b) << 56;
        for _ in 0..8 {
            crc = if crc & (1 << 63) != 0 { (crc << 1) ^ 0x42F0_E1EB_A9EA_3693 } else { crc << 1 };
        }
    }
    !crc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_and_its_answer_round_trip() {
        let q = Allocation { unique_id_hash: 0x1234_5678_9abc, node_id: None };
        assert_eq!(q.encode().len(), 7, "single frame: anonymous nodes send only those");
        assert_eq!(Allocation::decode(&q.encode()).expect("request"), q);
        let a = Allocation { node_id: Some(125), ..q };
        assert_eq!(Allocation::decode(&a.encode()).expect("answer"), a);
    }

    #[test]
    fn the_crc64_we_check_value() {
        assert_eq!(crc64_we(b"123456789"), 0x62EC_59E3_F1A4_F00A);
    }
}
