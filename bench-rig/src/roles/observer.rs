//! `bench observer`: the Kalman disturbance observer as a process.

use std::process::ExitCode;

use hil_harness::bus::{Backpressure, SubscriberOptions};
use hil_harness::wire::{DisturbanceEstimate, HEADER_FINAL, PlantSample, Role};
use monitor::DisturbanceObserver;

use super::{Clock, ESTIMATE_SUBSCRIBERS, READY_TIMEOUT, RoleArgs, RoleContext, next_forever};

/// `bench observer`: plant sample k → disturbance estimate k.
pub fn observer(args: &RoleArgs) -> anyhow::Result<ExitCode> {
    let ctx = RoleContext::new(args, Role::Observer)?;
    let (s, node) = (&ctx.scenario, &ctx.node);
    let input = node.subscriber::<PlantSample>(SubscriberOptions { buffer: 1024 })?;
    if args.clock == Clock::Realtime {
        input.pace(std::time::Duration::from_nanos(s.dt_ns()));
    }
    let out = node.publisher::<DisturbanceEstimate>(Backpressure::default())?;
    out.wait_for_subscribers(ESTIMATE_SUBSCRIBERS, READY_TIMEOUT)?;
    // Kept for the role's lifetime: a publisher dropped right after sending can take its
    // sample with it before the orchestrator reads it.
    let control = node.control()?;
    control.announce_ready()?;
    let r = (|| -> anyhow::Result<()> {
        let mut obs = DisturbanceObserver::for_scenario(s)?;
        loop {
            let p = next_forever(&input, args.wait)?;
            let est = obs.step(&monitor::wire::measurement(&p));
            let mut e = monitor::wire::estimate_sample(p.header.cycle, &est, p.header.t_sim_ns);
            e.header.flags = p.header.flags & HEADER_FINAL;
            e.input_pub_ns = p.header.t_pub_ns;
            out.publish(&mut e)?;
            if p.header.is_final() {
                return Ok(());
            }
        }
    })();
    ctx.finish(r)
}
