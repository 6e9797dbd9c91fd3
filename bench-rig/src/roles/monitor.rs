//! `bench monitor`: the safety monitor (ρ, σ, s, the mode) as a process.

use std::process::ExitCode;

use hil_harness::bus::{Backpressure, SubscriberOptions};
use hil_harness::wire::{DisturbanceEstimate, HEADER_FINAL, Role, SafetyVerdict};
use monitor::SafetyMonitor;

use super::{Clock, READY_TIMEOUT, RoleArgs, RoleContext, VERDICT_SUBSCRIBERS, next_forever};

/// `bench monitor`: estimate k → safety verdict k.
pub fn monitor(args: &RoleArgs) -> anyhow::Result<ExitCode> {
    let ctx = RoleContext::new(args, Role::Monitor)?;
    let (s, node) = (&ctx.scenario, &ctx.node);
    let input = node.subscriber::<DisturbanceEstimate>(SubscriberOptions { buffer: 1024 })?;
    let out = node.publisher::<SafetyVerdict>(Backpressure::default())?;
    out.wait_for_subscribers(VERDICT_SUBSCRIBERS, READY_TIMEOUT)?;
    // Kept for the role's lifetime: a publisher dropped right after sending can take its
    // sample with it before the orchestrator reads it.
    let control = node.control()?;
    control.announce_ready()?;
    let r = (|| -> anyhow::Result<()> {
        let mut mon = SafetyMonitor::for_scenario(s)?;
        let dt_ns = s.dt_ns();
        loop {
            let e = next_forever(&input, args.wait)?;
            let v = mon.step_aged(e.header.cycle, age_cycles(&e, args.clock, dt_ns), &monitor::wire::estimate(&e));
            let mut out_v = monitor::wire::verdict_sample(&v, e.header.t_sim_ns);
            out_v.header.flags = e.header.flags & HEADER_FINAL;
            out.publish(&mut out_v)?;
            if e.header.is_final() {
                return Ok(());
            }
        }
    })();
    ctx.finish(r)
}

/// How old the estimate's plant sample is, in cycles, for the staleness check. Lockstep: 0
/// (the plant waits for every verdict). Real time: its age on the shared monotonic clock, so
/// estimates an observer produces while catching up on a backlog (after a stall) are stale
/// and cannot move the plant.
fn age_cycles(e: &DisturbanceEstimate, clock: Clock, dt_ns: u64) -> u64 {
    match clock {
        Clock::Realtime if e.input_pub_ns != 0 => {
            hil_harness::bus::monotonic_ns().saturating_sub(e.input_pub_ns) / dt_ns.max(1)
        }
        _ => 0,
    }
}
