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
    /// here (IPI to a halted vCPU).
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
    /// Real time: sleep until `lead` before the sample is due (the last one's publish time
    /// plus the period set with `TopicSubscriber::pace`), then poll with `sched_yield` until
    /// it comes. The chain's core does not idle while the sample is due, so no wake-up sits
    /// on the monitor path, and the roles sharing the core hand it on by yielding. Queued
    /// samples are taken at once; one that arrives during the sleep (the one after a late
    /// sample) waits for the window. Without a period (lockstep, or before the first sample)
    /// it waits as `Yield`.
    Paced { lead: Duration },
}

impl core::str::FromStr for WaitStrategy {
    type Err = String;
    /// `block`, `spin`, `yield`, `spin-then-block:<µs>` or `paced:<µs>`.
    fn from_str(s: &str) -> Result<Self, String> {
        let us = |prefix: &str| s.strip_prefix(prefix).and_then(|us| us.parse::<u64>().ok()).map(Duration::from_micros);
        match s {
            "block" => Ok(Self::Block),
            "spin" => Ok(Self::Spin),
            "yield" => Ok(Self::Yield),
            _ => us("spin-then-block:")
                .map(|spin| Self::SpinThenBlock { spin })
                .or_else(|| us("paced:").map(|lead| Self::Paced { lead }))
                .ok_or_else(|| {
                    format!("unknown wait strategy {s:?}: use block, spin, yield, spin-then-block:<µs> or paced:<µs>")
                }),
        }
    }
}

/// The text `from_str` reads back.
impl core::fmt::Display for WaitStrategy {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Block => f.write_str("block"),
            Self::Spin => f.write_str("spin"),
            Self::Yield => f.write_str("yield"),
            Self::SpinThenBlock { spin } => write!(f, "spin-then-block:{}", spin.as_micros()),
            Self::Paced { lead } => write!(f, "paced:{}", lead.as_micros()),
        }
    }
}

/// Sleeps on the absolute monotonic clock until `spin_ns` before `deadline_ns`, then spins
/// to it (a sleep alone wakes tens of µs late here). Lower the timer slack first
/// (`set_current_timer_slack`), or its default 50 µs eats the spin window.
pub fn sleep_until(deadline_ns: u64, spin_ns: u64) {
    let wake = deadline_ns.saturating_sub(spin_ns);
    let ts = rustix::time::Timespec { tv_sec: (wake / 1_000_000_000) as i64, tv_nsec: (wake % 1_000_000_000) as i64 };
    // A signal ends the sleep early: sleep on, unless it asked for a stop.
    while super::monotonic_ns() < wake
        && rustix::thread::clock_nanosleep_absolute(rustix::thread::ClockId::Monotonic, &ts)
            == Err(rustix::io::Errno::INTR)
        && !super::stop_requested()
    {}
    while super::monotonic_ns() < deadline_ns {
        core::hint::spin_loop();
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
