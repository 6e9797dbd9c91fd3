//! The server side of dynamic node ID allocation (`uavcan.protocol.dynamic_node_id`), as a
//! flight stack's centralized allocator runs it, without I/O: anonymous requests in, the
//! broadcasts to send out. The table (unique ID → node ID) is the caller's to keep.
//!
//! A node sends its 16-byte unique ID in three anonymous parts of at most 6 bytes; after each
//! the server echoes what it has, and after the last it answers with the node ID. A part that
//! comes later than the follow-up time-out after the previous one starts over: that time-out
//! is the ESC's own time, so a slowed SITL needs it scaled (DSDL: 500 ms).

use std::collections::{BTreeMap, BTreeSet};

use serde::Serialize;

use super::node::Allocation;

/// The highest node ID given out: 126 and 127 are for servers and tools.
pub const MAX_ALLOCATED_ID: u8 = 125;
/// The DSDL's follow-up time-out, in the node's time.
pub const FOLLOWUP_TIMEOUT_NS: u64 = 500_000_000;

pub type UniqueId = [u8; 16];

/// What a request led to, beside the reply to broadcast.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub enum Allocated {
    /// A part of the unique ID was taken and echoed.
    Part { have: usize },
    /// The node got its ID: `reused` when the table had it already, `preferred` what it asked.
    Node { unique_id: UniqueId, node_id: u8, preferred: u8, reused: bool },
    /// A complete unique ID, but no ID is free.
    Full { unique_id: UniqueId },
    /// A follow-up without a first part, or one that overflows 16 bytes: ignored.
    Ignored,
}

#[derive(Debug, Clone)]
struct Pending {
    unique_id: Vec<u8>,
    preferred: u8,
    last_ns: u64,
}

/// The allocator's state: the table, the nodes heard on the bus, the request in progress.
#[derive(Debug, Clone)]
pub struct Allocator {
    table: BTreeMap<UniqueId, u8>,
    online: BTreeSet<u8>,
    pending: Option<Pending>,
    followup_timeout_ns: u64,
    /// The server's own ID and others that must not be given out.
    reserved: BTreeSet<u8>,
}

impl Allocator {
    /// `followup_timeout_ns` in wall time: the DSDL's 500 ms divided by the node's speed.
    pub fn new(table: impl IntoIterator<Item = (UniqueId, u8)>, reserved: &[u8], followup_timeout_ns: u64) -> Self {
        Self {
            table: table.into_iter().collect(),
            online: BTreeSet::new(),
            pending: None,
            followup_timeout_ns,
            reserved: reserved.iter().copied().collect(),
        }
    }

    pub fn table(&self) -> &BTreeMap<UniqueId, u8> {
        &self.table
    }

    /// A node heard on the bus (its NodeStatus): its ID is taken.
    pub fn note_online(&mut self, node_id: u8) {
        self.online.insert(node_id);
    }

    /// An anonymous request: the reply to broadcast (if any) and what happened.
    pub fn on_request(&mut self, req: &Allocation, now_ns: u64) -> (Option<Allocation>, Allocated) {
        let fresh = self.pending.as_ref().is_some_and(|p| now_ns.saturating_sub(p.last_ns) <= self.followup_timeout_ns);
        if req.first_part_of_unique_id {
            self.pending = Some(Pending { unique_id: Vec::new(), preferred: req.node_id, last_ns: now_ns });
        } else if !fresh {
            self.pending = None;
            return (None, Allocated::Ignored);
        }
        let Some(p) = self.pending.as_mut() else { return (None, Allocated::Ignored) };
        if req.unique_id.len() > Allocation::MAX_IN_REQUEST
            || p.unique_id.len() + req.unique_id.len() > Allocation::UNIQUE_ID_LEN
        {
            self.pending = None;
            return (None, Allocated::Ignored);
        }
        p.unique_id.extend_from_slice(&req.unique_id);
        p.last_ns = now_ns;
        if p.unique_id.len() < Allocation::UNIQUE_ID_LEN {
            let have = p.unique_id.len();
            let echo = Allocation { node_id: 0, first_part_of_unique_id: false, unique_id: p.unique_id.clone() };
            return (Some(echo), Allocated::Part { have });
        }
        let Some(p) = self.pending.take() else { return (None, Allocated::Ignored) };
        let mut unique_id = [0u8; 16];
        unique_id.copy_from_slice(&p.unique_id);
        self.allocate(unique_id, p.preferred)
    }

    fn allocate(&mut self, unique_id: UniqueId, preferred: u8) -> (Option<Allocation>, Allocated) {
        let (node_id, reused) = match self.table.get(&unique_id) {
            Some(&id) => (id, true),
            None => match self.free_id(preferred) {
                Some(id) => (id, false),
                None => return (None, Allocated::Full { unique_id }),
            },
        };
        self.table.insert(unique_id, node_id);
        self.online.insert(node_id);
        let reply = Allocation { node_id, first_part_of_unique_id: false, unique_id: unique_id.to_vec() };
        (Some(reply), Allocated::Node { unique_id, node_id, preferred, reused })
    }

    /// The preferred ID when free, else the nearest free one above it, else below; with no
    /// preference, the highest free one (as pydronecan's and ArduPilot's allocators do).
    pub fn free_id(&self, preferred: u8) -> Option<u8> {
        let taken =
            |id: u8| self.reserved.contains(&id) || self.online.contains(&id) || self.table.values().any(|&v| v == id);
        let start = if (1..=MAX_ALLOCATED_ID).contains(&preferred) { preferred } else { MAX_ALLOCATED_ID };
        (start..=MAX_ALLOCATED_ID).chain((1..start).rev()).find(|&id| !taken(id))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part(first: bool, node_id: u8, bytes: &[u8]) -> Allocation {
        Allocation { node_id, first_part_of_unique_id: first, unique_id: bytes.to_vec() }
    }

    const UID: UniqueId = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16];

    fn run(a: &mut Allocator, preferred: u8, gap_ns: u64) -> Allocated {
        let (r1, _) = a.on_request(&part(true, preferred, &UID[..6]), 0);
        assert_eq!(r1.map(|r| r.unique_id), Some(UID[..6].to_vec()));
        let (r2, _) = a.on_request(&part(false, preferred, &UID[6..12]), gap_ns);
        assert_eq!(r2.map(|r| r.unique_id.len()), Some(12));
        a.on_request(&part(false, preferred, &UID[12..]), 2 * gap_ns).1
    }

    #[test]
    fn three_parts_give_the_preferred_id_then_the_same_one_again() {
        let mut a = Allocator::new([], &[127], FOLLOWUP_TIMEOUT_NS);
        let got = run(&mut a, 42, 100_000_000);
        assert_eq!(got, Allocated::Node { unique_id: UID, node_id: 42, preferred: 42, reused: false });
        let again = run(&mut a, 0, 100_000_000);
        assert_eq!(again, Allocated::Node { unique_id: UID, node_id: 42, preferred: 0, reused: true });
    }

    #[test]
    fn any_id_is_the_highest_free_and_online_nodes_are_skipped() {
        let mut a = Allocator::new([], &[127], FOLLOWUP_TIMEOUT_NS);
        a.note_online(125);
        assert!(matches!(run(&mut a, 0, 1), Allocated::Node { node_id: 124, .. }));
    }

    #[test]
    fn a_late_follow_up_starts_over_and_a_scaled_time_out_waits() {
        let mut a = Allocator::new([], &[], FOLLOWUP_TIMEOUT_NS);
        a.on_request(&part(true, 0, &UID[..6]), 0);
        let (r, what) = a.on_request(&part(false, 0, &UID[6..12]), 600_000_000);
        assert_eq!((r, what), (None, Allocated::Ignored));
        // A 0.25x SITL: four times the wall time.
        let mut slow = Allocator::new([], &[], 4 * FOLLOWUP_TIMEOUT_NS);
        assert!(matches!(run(&mut slow, 0, 1_500_000_000), Allocated::Node { node_id: 125, .. }));
    }

    #[test]
    fn a_full_table_is_named() {
        let table = (1..=MAX_ALLOCATED_ID).map(|id| ([id; 16], id));
        let mut a = Allocator::new(table, &[], FOLLOWUP_TIMEOUT_NS);
        assert_eq!(run(&mut a, 0, 1), Allocated::Full { unique_id: UID });
    }

    #[test]
    fn a_taken_preferred_id_goes_up_then_down() {
        let mut a = Allocator::new([([9; 16], 124), ([8; 16], 125)], &[], FOLLOWUP_TIMEOUT_NS);
        assert!(matches!(run(&mut a, 124, 1), Allocated::Node { node_id: 123, .. }));
    }
}
