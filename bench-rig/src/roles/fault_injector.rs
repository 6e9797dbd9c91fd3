//! `bench fault-injector`: the scenario's fault timeline and the operator's live faults,
//! stamped with the plant cycle at which they apply.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::bail;
use hil_harness::bus::{self, Backpressure, RecvError, SubscriberOptions, WaitStrategy};
use hil_harness::config::scenario::FaultKind;
use hil_harness::wire::{FaultCommand, HEADER_FINAL, OperatorCommand, PlantSample, Role};

use super::{Clock, FAULT_SUBSCRIBERS, READY_TIMEOUT, RoleArgs, RoleContext};

/// The smallest queue of a fault subscriber (the plant's, esc-sim's, the recorder's tap).
const FAULT_QUEUE: usize = 1024;

/// `bench fault-injector`: publishes the scenario's fault timeline, then turns operator
/// commands (`bench inject`) into fault commands stamped with the plant's next cycle.
pub fn fault_injector(args: &RoleArgs) -> anyhow::Result<ExitCode> {
    let ctx = RoleContext::new(args, Role::FaultInjector)?;
    let (s, node) = (&ctx.scenario, &ctx.node);
    // Only polled (the injector sleeps on the operator's topic): no wake-up listener for
    // the plant to notify every cycle.
    let plant = node.tap::<PlantSample>(1024)?;
    let operator = node.subscriber::<OperatorCommand>(SubscriberOptions::default())?;
    let out = node.publisher::<FaultCommand>(Backpressure::default())?;
    let esc_sim = s.can.as_ref().is_some_and(|c| c.esc_sim.is_some());
    out.wait_for_subscribers(FAULT_SUBSCRIBERS + usize::from(esc_sim), READY_TIMEOUT)?;
    let control = node.control()?;
    // The timeline goes out before this role reports ready, so it waits in the plant's queue
    // when cycle 0 starts: sent after the start, a lockstep plant could outrun it (a CI soak
    // saw rotor 2 fail 14 s late while this process was descheduled). Beyond what the
    // subscribers' queues hold, the rest follows the start.
    let schedule = s.fault_schedule();
    let (before, after) = schedule.split_at(schedule.len().min(FAULT_QUEUE - 1));
    // Part of the timeline, and the end marker after its last part.
    let send = |faults: &[(u64, FaultKind)], last: bool| -> anyhow::Result<()> {
        for (cycle, kind) in faults {
            out.publish(&mut FaultCommand::from_kind(*cycle, kind))?;
        }
        if last {
            out.publish(&mut FaultCommand {
                header: hil_harness::wire::SampleHeader { flags: HEADER_FINAL, ..Default::default() },
                ..Default::default()
            })?;
        }
        Ok(())
    };
    send(before, after.is_empty())?;
    control.announce_ready()?;
    let r = (|| -> anyhow::Result<()> {
        control.wait_for_start(READY_TIMEOUT)?;
        if !after.is_empty() {
            send(after, true)?;
        }
        let mut latest = Latest::default();
        let dt_ns = s.dt_ns();
        let lead = match args.clock {
            // The injector polls every 2 ms; 10 ms covers that and a scheduler slice or two.
            Clock::Realtime => (0.010 * f64::from(s.rate_hz)).ceil() as u64,
            // The lockstep plant waits for nothing from us: one cycle is all it can promise.
            Clock::Lockstep => 1,
        };
        loop {
            latest.catch_up(&plant)?;
            if latest.finished {
                return Ok(());
            }
            match operator.recv(WaitStrategy::Block, Duration::from_millis(2)) {
                Ok(cmd) => {
                    let mut f = cmd.fault;
                    let n_rotors = s.airframe.n_rotors();
                    if let Err(e) = f.to_kind(n_rotors) {
                        tracing::warn!(error = %e, "operator command rejected");
                        continue;
                    }
                    // Where the plant is now: its latest sample, plus (in real time) the time
                    // since it was published, since this process may have been descheduled.
                    latest.catch_up(&plant)?;
                    let since = args.clock.cycles_since(latest.pub_ns, dt_ns);
                    // Stamped far enough ahead that it reaches the plant before its cycle, so the
                    // cycle the operator is told is the cycle it applies at. A requested time
                    // (t_sim_ns > 0: `bench inject --at-s`, the console) lands on the cycle a
                    // scenario file's `at_s` would give, unless that has passed.
                    let asked = if f.header.t_sim_ns > 0 { s.cycle_at(f.header.t_sim_ns as f64 * 1e-9) } else { 0 };
                    f.header.cycle = asked.max(latest.cycle + since + lead);
                    f.header.t_sim_ns = 0;
                    if f.header.cycle >= s.cycles() {
                        tracing::warn!(cycle = f.header.cycle, "operator command rejected: the run ends before it");
                        continue;
                    }
                    if hil_harness::wire::fault_kind::acts_on_escs(f.kind) && s.can.is_none() {
                        tracing::warn!("operator command rejected: an ESC fault on a run without [can]");
                        continue;
                    }
                    tracing::info!(cycle = f.header.cycle, kind = f.kind, "operator fault");
                    out.publish(&mut f)?;
                }
                Err(RecvError::Timeout { .. }) => {}
                Err(e) => bail!(e),
            }
        }
    })();
    ctx.finish(r)
}

/// The plant's latest sample: its cycle, when it was published, and whether it was the last.
#[derive(Debug, Default)]
struct Latest {
    cycle: u64,
    pub_ns: u64,
    finished: bool,
}

impl Latest {
    /// Keeps up with the plant's cycle without waking on each of its samples.
    fn catch_up(&mut self, plant: &bus::TopicTap<PlantSample>) -> Result<(), RecvError> {
        while let Some(p) = plant.try_recv()? {
            (self.cycle, self.pub_ns) = (p.header.cycle, p.header.t_pub_ns);
            self.finished |= p.header.is_final();
        }
        Ok(())
    }
}
