//! What every onlooker of a run (console, Foxglove server, Zenoh gateway, remote recorder)
//! does alike: keep off the chain's CPU and know when the run is over.

use std::time::{Duration, Instant};

use crate::registry::RunEntry;

/// An onlooker's loop is over: a stop request, the orchestrator gone, or a second past the
/// run's last sample (`ended`).
pub fn onlooker_done(entry: &RunEntry, ended: Option<Instant>) -> bool {
    hil_harness::bus::stop_requested()
        || !std::path::Path::new(&format!("/proc/{}", entry.pid)).exists()
        || ended.is_some_and(|t| t.elapsed() > Duration::from_secs(1))
}

/// An onlooker moves off the CPU the run's roles are pinned to, so its drawing or encoding
/// never preempts the chain there. Call it first, before any thread starts (threads inherit
/// it).
pub fn keep_off_chain_cpu(entry: &RunEntry) {
    let _ = keep_off_cpu(entry.chain_cpu);
}

/// Pins the calling thread to a CPU other than `chain` (one CPU, or no pinning: nothing to
/// keep off).
/// Returns the CPU it pinned to.
pub fn keep_off_cpu(chain: Option<usize>) -> Option<usize> {
    let other = off_chain_cpu(chain)?;
    match hil_harness::bus::pin_to_cpu(other) {
        Ok(()) => Some(other),
        Err(e) => {
            tracing::warn!(error = %e, "staying where the kernel puts this process");
            None
        }
    }
}

/// The CPU beside the chain's (`None`: the chain is not pinned, or there is one CPU). Ask
/// before pinning: the count is of the CPUs this thread may use.
pub fn off_chain_cpu(chain: Option<usize>) -> Option<usize> {
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    chain.filter(|_| n > 1).map(|c| if c == 0 { 1 } else { c - 1 })
}
