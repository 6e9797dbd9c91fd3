//! Onlookers of a running bench: they read the run's live tap and never slow it.

pub mod foxglove;
pub mod watch;

use crate::run::orchestrator::RunEntry;

/// An onlooker moves off the CPU the run's roles are pinned to, so its drawing or encoding
/// never preempts the chain there. Call it first, before any thread starts (threads inherit
/// it).
pub fn keep_off_chain_cpu(entry: &RunEntry) {
    keep_off_cpu(entry.chain_cpu);
}

/// Pins the calling thread to a CPU other than `chain` (one CPU, or no pinning: nothing to
/// keep off).
pub fn keep_off_cpu(chain: Option<usize>) {
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    if let Some(chain) = chain.filter(|_| n > 1) {
        let other = if chain == 0 { 1 } else { chain - 1 };
        if let Err(e) = hil_harness::bus::pin_to_cpu(other) {
            tracing::warn!(error = %e, "staying where the kernel puts this process");
        }
    }
}
