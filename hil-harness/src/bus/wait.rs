//! How a role waits for its input, and where it runs.

use core::time::Duration;

/// The calling thread cannot be pinned.
#[derive(Debug, thiserror::Error)]
#[error("cannot pin to CPU {cpu}: {source}")]
pub struct AffinityError {
    pub cpu: usize,
    pub source: std::io::Error,
}

/// How a subscriber waits for its next sample. Round trips measured on the 2-core VM
/// (256-B sample, `examples/latency.rs`): see each variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitStrategy {
    /// Sleep in the kernel until the publisher's wake-up event arrives. Cheap when the
    /// peers share a core (≈ 4–5 µs per hop); a wake-up across cores costs ≈ 40 µs per hop
    /// here (IPI to a halted vCPU). The default: pin a lockstep chain to one core.
    Block,
    /// Busy-poll for up to `spin`, then block. Only pays off when the waiter has a core of its
    /// own; on a shared core the peer cannot run while we spin (+2·`spin` per round trip).
    SpinThenBlock { spin: Duration },
    /// Busy-poll only (1.7 µs round trip on two cores). Needs a core per spinner: with more
    /// spinners than cores a waiter holds the CPU its peer needs until the next tick
    /// (HZ = 250, ≈ 4 ms per hop).
    Spin,
    /// Poll, `sched_yield` between polls. For a chain that shares one core: the peer runs
    /// as soon as we yield, without the wake-up path (≈ 2 µs per hop), but the core stays
    /// 100 % busy, so give the chain a core of its own.
    Yield,
}

impl core::str::FromStr for WaitStrategy {
    type Err = String;
    /// `block`, `spin`, `yield` or `spin-then-block:<µs>`.
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "block" => Ok(Self::Block),
            "spin" => Ok(Self::Spin),
            "yield" => Ok(Self::Yield),
            _ => s
                .strip_prefix("spin-then-block:")
                .and_then(|us| us.parse::<u64>().ok())
                .map(|us| Self::SpinThenBlock { spin: Duration::from_micros(us) })
                .ok_or_else(|| format!("unknown wait strategy {s:?}: use block, spin, yield or spin-then-block:<µs>")),
        }
    }
}

/// Pins the calling thread (call it first thing in `main`, threads inherit it) to `cpu`.
pub fn pin_to_cpu(cpu: usize) -> Result<(), AffinityError> {
    let mut set = rustix::thread::CpuSet::new();
    set.set(cpu);
    rustix::thread::sched_setaffinity(None, &set).map_err(|e| AffinityError { cpu, source: e.into() })
}

/// CPU the calling thread runs on now.
pub fn current_cpu() -> usize {
    rustix::thread::sched_getcpu()
}
