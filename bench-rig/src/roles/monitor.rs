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
    if args.clock == Clock::Realtime {
        input.pace(std::time::Duration::from_nanos(s.dt_ns()));
    }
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
            // In real time an observer catching up on a backlog (after a stall) answers old
            // samples: their age makes those estimates stale, so they cannot move the plant.
            let age = args.clock.cycles_since(e.input_pub_ns, dt_ns);
            let v = mon.step_aged(e.header.cycle, age, &monitor::wire::estimate(&e));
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
