//! The bench's dynamic node ID allocator: [`dronecan::allocator::Allocator`] over a table
//! kept in a file, so an ESC keeps its node ID across runs and tools.
//!
//! The table is `$XDG_STATE_HOME/hil-bench/dna.json` (default `~/.local/state/hil-bench/`),
//! or `--dna-table FILE`. It is written whole to a fresh temporary file beside it and renamed
//! into place, never through a symlink.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use dronecan::allocator::{Allocated, Allocator, FOLLOWUP_TIMEOUT_NS, UniqueId};
use dronecan::node::Allocation;
use serde::{Deserialize, Serialize};

/// One allocation the table remembers.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TableEntry {
    /// 32 hex digits.
    pub unique_id: String,
    pub node_id: u8,
    /// The name GetNodeInfo gave, when a tool asked.
    #[serde(default)]
    pub name: String,
}

/// A Cyphal node allocated by plug-and-play: it sends only a 48-bit hash of its unique ID;
/// the unique ID and name are filled in once GetInfo answered.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PnpEntry {
    /// 12 hex digits.
    pub unique_id_hash: String,
    pub node_id: u8,
    #[serde(default)]
    pub unique_id: String,
    #[serde(default)]
    pub name: String,
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TableFile {
    nodes: Vec<TableEntry>,
    /// Cyphal's allocations; node IDs are unique across both lists.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    cyphal: Vec<PnpEntry>,
}

pub fn hex(uid: &UniqueId) -> String {
    hil_harness::config::can::UniqueId(*uid).to_string()
}

/// Where the table lives by default.
pub fn default_table() -> PathBuf {
    let state = std::env::var_os("XDG_STATE_HOME")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute())
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/state")))
        .unwrap_or_else(|| PathBuf::from("/tmp"));
    state.join("hil-bench").join("dna.json")
}

/// The allocator and its table file.
#[derive(Debug)]
pub struct Dna {
    path: PathBuf,
    names: BTreeMap<UniqueId, String>,
    pub allocator: Allocator,
    /// Cyphal's allocations, by unique-ID hash.
    pub cyphal: BTreeMap<u64, PnpEntry>,
}

impl Dna {
    /// Loads the table (none yet is an empty one). `speed`: the ESCs' time over wall time (a
    /// SITL's `--speedup`), which stretches the follow-up time-out.
    pub fn open(path: &Path, local_id: u8, speed: f64) -> anyhow::Result<Self> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(e).with_context(|| format!("reading the DNA table {}", path.display())),
        };
        let file: TableFile = if text.trim().is_empty() {
            TableFile::default()
        } else {
            serde_json::from_str(&text).with_context(|| format!("DNA table {}", path.display()))?
        };
        let mut table = Vec::new();
        let mut names = BTreeMap::new();
        for (i, e) in file.nodes.iter().enumerate() {
            let uid = hil_harness::config::can::UniqueId::parse(&e.unique_id).map(|u| u.0).with_context(|| {
                format!("DNA table {}: nodes[{i}].unique_id {:?} is not 32 hex digits", path.display(), e.unique_id)
            })?;
            if !(1..=dronecan::allocator::MAX_ALLOCATED_ID).contains(&e.node_id) {
                anyhow::bail!("DNA table {}: nodes[{i}].node_id {} is outside 1..=125", path.display(), e.node_id);
            }
            table.push((uid, e.node_id));
            names.insert(uid, e.name.clone());
        }
        let timeout = (FOLLOWUP_TIMEOUT_NS as f64 / speed.max(1e-3)) as u64;
        let mut allocator = Allocator::new(table, &[local_id, 126, 127], timeout);
        let mut cyphal = BTreeMap::new();
        for (i, e) in file.cyphal.into_iter().enumerate() {
            let hash = u64::from_str_radix(&e.unique_id_hash, 16).ok().filter(|_| e.unique_id_hash.len() == 12);
            let hash = hash.with_context(|| {
                format!(
                    "DNA table {}: cyphal[{i}].unique_id_hash {:?} is not 12 hex digits",
                    path.display(),
                    e.unique_id_hash
                )
            })?;
            let taken = allocator.table().values().any(|&id| id == e.node_id)
                || cyphal.values().any(|c: &PnpEntry| c.node_id == e.node_id);
            if !(1..=dronecan::allocator::MAX_ALLOCATED_ID).contains(&e.node_id) || taken {
                anyhow::bail!(
                    "DNA table {}: cyphal[{i}].node_id {} is outside 1..=125 or given twice",
                    path.display(),
                    e.node_id
                );
            }
            allocator.note_online(e.node_id);
            cyphal.insert(hash, e);
        }
        Ok(Self { path: path.to_path_buf(), names, allocator, cyphal })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A request: the reply to broadcast, and a line for the user when a node got its ID.
    pub fn on_request(&mut self, req: &Allocation, now_ns: u64) -> (Option<Allocation>, Option<String>) {
        let (reply, what) = self.allocator.on_request(req, now_ns);
        let note = match what {
            Allocated::Node { unique_id, node_id, preferred, reused } => {
                if !reused && let Err(e) = self.save() {
                    tracing::warn!("{e:#}");
                }
                let how = match (reused, preferred) {
                    (true, _) => "its ID from the table".to_string(),
                    (false, 0) => "a free ID (it asked for any)".to_string(),
                    (false, p) if p == node_id => "the ID it asked for".to_string(),
                    (false, p) => format!("a free ID ({p} was taken)"),
                };
                Some(format!("DNA: unique ID {} is node {node_id} ({how})", hex(&unique_id)))
            }
            Allocated::Full { unique_id } => {
                Some(format!("DNA: no node ID free for unique ID {} (table {})", hex(&unique_id), self.path.display()))
            }
            Allocated::Part { .. } | Allocated::Ignored => None,
        };
        (reply, note)
    }

    /// A Cyphal plug-and-play request (the hash of a unique ID): the node ID to answer with,
    /// and a line for the user when it is a new allocation or the table is full.
    pub fn on_pnp_request(&mut self, hash: u64) -> (Option<u8>, Option<String>) {
        if let Some(e) = self.cyphal.get(&hash) {
            return (Some(e.node_id), None);
        }
        let Some(id) = self.allocator.free_id(0) else {
            return (
                None,
                Some(format!("PnP: no node ID free for unique-ID hash {hash:012x} (table {})", self.path.display())),
            );
        };
        self.allocator.note_online(id);
        let e = PnpEntry {
            unique_id_hash: format!("{hash:012x}"),
            node_id: id,
            unique_id: String::new(),
            name: String::new(),
        };
        self.cyphal.insert(hash, e);
        if let Err(e) = self.save() {
            tracing::warn!("{e:#}");
        }
        (Some(id), Some(format!("PnP: unique-ID hash {hash:012x} is node {id} (a free ID)")))
    }

    /// A Cyphal node's GetInfo: its unique ID and name go into its entry.
    pub fn learn_cyphal(&mut self, node_id: u8, unique_id: &UniqueId, name: &str) {
        let Some(e) = self.cyphal.values_mut().find(|e| e.node_id == node_id) else { return };
        let (u, n) = (hex(unique_id), name.to_string());
        if e.unique_id != u || e.name != n {
            (e.unique_id, e.name) = (u, n);
            if let Err(e) = self.save() {
                tracing::warn!("{e:#}");
            }
        }
    }

    /// Remembers a node's name (from GetNodeInfo) and says when the table disagrees with
    /// what the node reports: a node ID given to another unique ID, or a changed unique ID.
    pub fn check_node(&mut self, node_id: u8, unique_id: &UniqueId, name: &str) -> Option<String> {
        let table = self.allocator.table();
        // The name comes off the bus: shown escaped, kept as given.
        let shown = crate::exit::terminal_safe(name);
        let owner = table.iter().find(|(_, id)| **id == node_id).map(|(u, _)| *u);
        let note = match (owner, table.get(unique_id)) {
            (Some(u), _) if u != *unique_id => Some(format!(
                "DNA conflict: node {node_id} ({shown}) reports unique ID {}, but the table gave {node_id} to {} (a static ID, or a node that changed its unique ID)",
                hex(unique_id),
                hex(&u)
            )),
            (None, Some(&other)) => Some(format!(
                "DNA: unique ID {} ({shown}) was node {other} in the table, now it is node {node_id} (set by hand or by another allocator)",
                hex(unique_id)
            )),
            _ => None,
        };
        if owner == Some(*unique_id) && self.names.get(unique_id).is_none_or(|n| n != name) {
            self.names.insert(*unique_id, name.to_string());
            if let Err(e) = self.save() {
                tracing::warn!("{e:#}");
            }
        }
        note
    }

    fn save(&self) -> anyhow::Result<()> {
        let nodes = self
            .allocator
            .table()
            .iter()
            .map(|(u, &id)| TableEntry {
                unique_id: hex(u),
                node_id: id,
                name: self.names.get(u).cloned().unwrap_or_default(),
            })
            .collect();
        let cyphal = self.cyphal.values().cloned().collect();
        let text = serde_json::to_string_pretty(&TableFile { nodes, cyphal })?;
        let dir = self.path.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let tmp = dir.join(format!(".dna.json.{}", std::process::id()));
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .with_context(|| format!("creating {}", tmp.display()))?;
        f.write_all(text.as_bytes())
            .and_then(|()| f.sync_all())
            .with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, &self.path)
            .with_context(|| format!("renaming {} to {}", tmp.display(), self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A node's name is the node's to choose: what reaches the terminal is escaped.
    #[test]
    fn a_conflict_note_shows_the_nodes_name_escaped() {
        let dir = std::env::temp_dir().join(format!("hil-dna-esc-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("dna.json");
        let owner = "00112233445566778899aabbccddeeff";
        std::fs::write(&path, format!(r#"{{"nodes": [{{"unique_id": "{owner}", "node_id": 5}}]}}"#)).expect("table");
        let mut dna = Dna::open(&path, 127, 1.0).expect("table loads");
        let note = dna.check_node(5, &[0xab; 16], "esc\x1b]0;owned\x07\x1b[2J").expect("a conflict");
        let _ = std::fs::remove_dir_all(&dir);
        assert!(!note.chars().any(char::is_control), "{note:?}");
        assert!(note.contains(r"esc\u{1b}]0;owned\u{7}\u{1b}[2J"), "{note}");
    }
}
