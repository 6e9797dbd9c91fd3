//! What a run leaves in /dev/shm and under the root path, and removing it: dead nodes of a
//! live run, every file of a finished run, whole runs that were `kill -9`'d.

use iceoryx2::node::{NodeCleanupFailure, NodeListFailure, NodeState, NodeView};
use iceoryx2::prelude::{CallbackProgression, Node};

use super::{BusConfig, Ipc};
use crate::wire::Role;

/// Set by `bench run` (and campaigns, consoles, floors) for the processes it starts: the pid
/// they must die with.
pub const PARENT_PID_ENV: &str = "HIL_PARENT_PID";

/// Where iceoryx2 puts POSIX shared memory on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// Listing or removing a run's resources failed.
#[derive(Debug, thiserror::Error)]
pub enum CleanupError {
    #[error("run {prefix}: cannot list nodes: {source}")]
    NodeList { prefix: String, source: NodeListFailure },
    #[error("run {prefix}: {alive} node(s) still alive, not removing its files")]
    RunStillAlive { prefix: String, alive: usize },
    #[error("run {prefix}: cannot remove {path}: {source}")]
    Cleanup { prefix: String, path: String, source: std::io::Error },
}

/// What [`cleanup_dead_nodes`] found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    pub alive: usize,
    pub cleaned: usize,
    pub failed: usize,
    /// Nodes whose state could not be read (another user's, or half-created).
    pub unknown: usize,
}

/// Removes the shm, sockets and files of every dead node of the run (`kill -9`, crash).
/// Safe while other nodes of the run are alive. Run it at start-up and after a role died.
pub fn cleanup_dead_nodes(bus: &BusConfig) -> Result<CleanupReport, CleanupError> {
    // A dead node without details is cleaned with iceoryx2's process-wide config.
    bus.make_process_wide();
    let mut report = CleanupReport::default();
    Node::<Ipc>::list(bus.config(), |state| {
        match state {
            NodeState::Alive(_) => report.alive += 1,
            NodeState::Dead(view) => {
                let pid = view.details().as_ref().map(|d| d.process_id().value());
                match view.try_remove_stale_resources() {
                    Ok(()) | Err(NodeCleanupFailure::ResourcesAlreadyCleanedUp) => {
                        tracing::info!(prefix = bus.prefix(), ?pid, "removed dead node");
                        report.cleaned += 1;
                    }
                    Err(e) => {
                        tracing::warn!(prefix = bus.prefix(), ?pid, error = ?e, "dead node not removed");
                        report.failed += 1;
                    }
                }
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.unknown += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|source| CleanupError::NodeList { prefix: bus.prefix().to_owned(), source })?;
    Ok(report)
}

/// Nodes of the run that are alive now (no clean-up).
pub fn alive_nodes(bus: &BusConfig) -> Result<usize, CleanupError> {
    let mut alive = 0;
    Node::<Ipc>::list(bus.config(), |state| {
        if matches!(state, NodeState::Alive(_)) {
            alive += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|source| CleanupError::NodeList { prefix: bus.prefix().to_owned(), source })?;
    Ok(alive)
}

/// After every node of the run has exited: removes what iceoryx2 leaves behind even after a
/// clean exit (`/dev/shm/<prefix>…global_mgmt`) plus anything of dead nodes. Refuses while a
/// node of the run is alive. Returns the number of files removed.
pub fn remove_run_files(bus: &BusConfig) -> Result<usize, CleanupError> {
    // Look before touching anything: a live run is left exactly as it is.
    let alive = alive_nodes(bus)?;
    if alive > 0 {
        return Err(CleanupError::RunStillAlive { prefix: bus.prefix().to_owned(), alive });
    }
    // A segment of size zero is one that a process killed between creating and sizing it
    // left behind; iceoryx2 0.10 retries opening such a segment for ever (a CI run's sweep
    // hung so), so with no node alive it goes before anything is opened.
    let mut removed = remove_prefixed(bus.prefix(), std::path::Path::new(SHM_DIR), true)?;
    cleanup_dead_nodes(bus)?;
    let root = bus.root().trim_end_matches('/');
    for dir in [SHM_DIR.to_owned(), root.to_owned(), format!("{root}/services"), format!("{root}/nodes")] {
        removed += remove_prefixed(bus.prefix(), std::path::Path::new(&dir), false)?;
    }
    // Per-node directories `<root>/nodes/<node id>/` of dead nodes hold prefixed tags.
    if let Ok(entries) = std::fs::read_dir(format!("{root}/nodes")) {
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                let n = remove_prefixed(bus.prefix(), &path, false)?;
                removed += n;
                if n > 0 {
                    // Only empty once every tag is gone; another run's tags keep it.
                    let _ = std::fs::remove_dir(&path);
                }
            }
        }
    }
    Ok(removed)
}

/// Finds runs under `root` that left nodes behind (a whole run `kill -9`'d, a CI job
/// cancelled) and removes every such run whose nodes are all dead. Runs with a live node are
/// left alone. Returns the run ids removed. Only runs that use this root are seen.
pub fn sweep_dead_runs(root: &str) -> Result<Vec<String>, CleanupError> {
    let nodes = format!("{}/nodes", root.trim_end_matches('/'));
    let mut run_ids: Vec<String> = std::fs::read_dir(&nodes)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let rest = name.strip_prefix("hil_")?;
            name.ends_with(".node_monitor").then(|| rest.split('_').next().unwrap_or_default().to_owned())
        })
        .filter(|id| !id.is_empty())
        .collect();
    run_ids.sort();
    run_ids.dedup();
    let mut removed = Vec::new();
    for id in run_ids {
        let Ok(bus) = BusConfig::for_run_in(&id, root) else { continue };
        match remove_run_files(&bus) {
            Ok(_) => removed.push(id),
            Err(CleanupError::RunStillAlive { .. }) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(removed)
}

/// Removes the files in `dir` whose names start with `prefix` (only those of size zero
/// when `only_empty`); returns how many.
fn remove_prefixed(prefix: &str, dir: &std::path::Path, only_empty: bool) -> Result<usize, CleanupError> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(0);
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let is_ours = name.to_str().is_some_and(|n| n.starts_with(prefix));
        if !is_ours || entry.path().is_dir() || (only_empty && !entry.metadata().is_ok_and(|m| m.len() == 0)) {
            continue;
        }
        match std::fs::remove_file(entry.path()) {
            Ok(()) => removed += 1,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(source) => {
                return Err(CleanupError::Cleanup {
                    prefix: prefix.to_owned(),
                    path: entry.path().display().to_string(),
                    source,
                });
            }
        }
    }
    Ok(removed)
}

/// Makes every file of the run owner-only (0600); call this once the first node exists.
/// [`super::Ipc`] already creates them so (iceoryx2's own `ipc::Service` made the global
/// management segment 0666); this stays as a second line for any file iceoryx2 adds. Returns
/// the files changed.
pub fn restrict_run_files(bus: &BusConfig) -> Result<usize, CleanupError> {
    use std::os::unix::fs::PermissionsExt;
    let mut changed = 0;
    for path in run_files(bus) {
        let Ok(meta) = std::fs::symlink_metadata(&path) else { continue };
        if meta.is_file() && meta.permissions().mode() & 0o077 != 0 {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).map_err(|source| {
                CleanupError::Cleanup { prefix: bus.prefix().to_owned(), path: path.display().to_string(), source }
            })?;
            changed += 1;
        }
    }
    Ok(changed)
}

/// Every file of the run still present: in /dev/shm and anywhere below the root path
/// (tests assert this is empty after clean-up).
pub fn run_files(bus: &BusConfig) -> Vec<std::path::PathBuf> {
    fn walk(dir: &std::path::Path, prefix: &str, deep: bool, found: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let Ok(kind) = e.file_type() else { continue };
            if e.file_name().to_str().is_some_and(|n| n.starts_with(prefix)) {
                found.push(e.path());
            } else if deep && kind.is_dir() {
                walk(&e.path(), prefix, deep, found);
            }
        }
    }
    let mut found = Vec::new();
    walk(std::path::Path::new(SHM_DIR), bus.prefix(), false, &mut found);
    walk(std::path::Path::new(bus.root()), bus.prefix(), true, &mut found);
    found
}

/// Why a process cannot tie its life to its orchestrator's.
#[derive(Debug, thiserror::Error)]
pub enum DieWithParentError {
    #[error("{role}: PR_SET_PDEATHSIG")]
    DeathSignal { role: Role, source: rustix::io::Errno },
    #[error("{role}: the orchestrator (pid {parent}) is gone; exiting")]
    Orphaned { role: Role, parent: i32 },
}

/// No orphans: the kernel sends SIGTERM when the orchestrator dies, which each role handles
/// like a Ctrl-C (the bridge zeroes its ESCs first). A parent that is already gone (reparented
/// to init or a subreaper before the call) ends the role at once.
pub fn die_with_parent(role: Role) -> Result<(), DieWithParentError> {
    rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM))
        .map_err(|source| DieWithParentError::DeathSignal { role, source })?;
    if let Some(parent) = orphaned_from() {
        return Err(DieWithParentError::Orphaned { role, parent });
    }
    Ok(())
}

/// The orchestrator's pid (from [`PARENT_PID_ENV`]) when it is no longer this process's parent.
fn orphaned_from() -> Option<i32> {
    let parent = std::env::var(PARENT_PID_ENV).ok().and_then(|p| p.parse::<i32>().ok())?;
    let ppid = rustix::process::getppid().map_or(0, |p| p.as_raw_nonzero().get());
    (parent != ppid).then_some(parent)
}

/// After a role's node is gone: if its orchestrator died, the roles clean the run's files up
/// themselves. Each sweeps after dropping its own node, so the last one to leave finds every
/// node of the run dead and removes the run's files.
pub fn clean_up_if_orphaned(run_id: &str) {
    if orphaned_from().is_some()
        && let Ok(b) = BusConfig::for_run(run_id)
        && let Ok(n) = remove_run_files(&b)
    {
        tracing::info!(run_id, files = n, "orchestrator gone: removed the run's shared memory");
    }
}
