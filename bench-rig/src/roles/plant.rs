//! `bench plant`: the airframe and the flight controller under test, the cycle clock. In
//! lockstep it waits for verdict k before step k + 1; in real time it steps on an absolute
//! timer and flies the latest verdict. With `[can]` it flies the ESCs' measured RPM.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use hdrhistogram::Histogram;
use hil_harness::Scenario;
use hil_harness::bus::{self, Backpressure, RecvError, SubscriberOptions, WaitStrategy};
use hil_harness::config::scenario::FaultKind;
use hil_harness::wire::{
    EscCommand, EscTelemetry, FaultCommand, HEADER_FINAL, HEADER_PREROLL, PLANT_ESC_IN_LOOP, PlantSample, Role,
    SafetyVerdict, SampleHeader,
};
use sim_plant::PlantLoop;

use super::{Clock, PEER_TIMEOUT, PLANT_SUBSCRIBERS, PlantTiming, READY_TIMEOUT, RoleArgs, RoleContext, next};

/// `bench plant`: plant + flight controller, the cycle clock.
pub fn plant(args: &RoleArgs) -> anyhow::Result<ExitCode> {
    let ctx = RoleContext::new(args, Role::Plant)?;
    let (s, node) = (&ctx.scenario, &ctx.node);
    let verdicts = node.subscriber::<SafetyVerdict>(SubscriberOptions::default())?;
    let faults = node.subscriber::<FaultCommand>(SubscriberOptions { buffer: 1024 })?;
    let esc = match &s.can {
        Some(can) => {
            let telemetry = node.subscriber::<EscTelemetry>(SubscriberOptions { buffer: 1024 })?;
            let commands = node.publisher::<EscCommand>(Backpressure::default())?;
            // can-bridge, the recorder, and esc-sim for its cycle clock.
            commands.wait_for_subscribers(2 + usize::from(can.esc_sim.is_some()), READY_TIMEOUT)?;
            Some(EscPorts { telemetry, commands, seq: 0 })
        }
        None => None,
    };
    let out = node.publisher::<PlantSample>(Backpressure::default())?;
    out.wait_for_subscribers(PLANT_SUBSCRIBERS, READY_TIMEOUT)?;
    let control = node.control()?;
    control.announce_ready()?;
    let r = (|| -> anyhow::Result<()> {
        control.wait_for_start(READY_TIMEOUT)?;
        let timing = plant_loop(args, s, &verdicts, &faults, &out, esc)?;
        if let Some(dir) = &args.out {
            let f = dir.join("plant-timing.json");
            std::fs::write(&f, serde_json::to_vec_pretty(&timing)?)
                .with_context(|| format!("writing {}", f.display()))?;
        }
        Ok(())
    })();
    ctx.finish(r)
}

/// HIL: the plant's link to the can-bridge.
struct EscPorts {
    telemetry: bus::TopicSubscriber<EscTelemetry>,
    commands: bus::TopicPublisher<EscCommand>,
    seq: u64,
}

impl EscPorts {
    /// Sends the thrusts and returns the ones measured on the ESCs: in lockstep the
    /// telemetry that answers this very command, in real time the latest there is.
    fn exchange(
        &mut self,
        s: &Scenario,
        header: SampleHeader,
        f_cmd: &sim_plant::allocation::Thrusts,
        armed: bool,
        clock: Clock,
        last: &mut EscTelemetry,
    ) -> anyhow::Result<sim_plant::allocation::Thrusts> {
        let can = s.can.as_ref().context("HIL without [can]")?;
        let n = s.airframe.n_rotors();
        let mut c =
            EscCommand { header, seq: self.seq, armed: u32::from(armed), n_rotors: n as u32, ..Default::default() };
        for i in 0..n {
            let k = s.airframe.rotors[i].max_thrust_n;
            c.thrust_n[i] = if armed { f_cmd[i] } else { 0.0 };
            c.throttle[i] = c.thrust_n[i] / k;
        }
        self.commands.publish(&mut c)?;
        match clock {
            Clock::Lockstep => loop {
                let t = self.telemetry.recv(WaitStrategy::Block, PEER_TIMEOUT).context("waiting for ESC telemetry")?;
                if t.command_seq == self.seq {
                    *last = t;
                    break;
                }
            },
            Clock::Realtime => {
                if let Some(t) = self.telemetry.recv_latest()? {
                    *last = t;
                }
            }
        }
        self.seq += 1;
        let mut f = sim_plant::allocation::Thrusts::zeros();
        for i in 0..n {
            // An offline ESC gives no thrust: the bench assumes the worst. An online one is
            // believed: the airframe flies on the reported RPM, so a wrong ESC (esc_wrong) flies
            // its scaled thrust (bounded by [0, K]), a stuck one a frozen thrust, a stalled one
            // none. No cross-check here: catching lying telemetry is the monitor's and the
            // esc-test cut-offs' job, and these faults exist to show what they do.
            if last.online & (1 << i) != 0 {
                f[i] = can.thrust_from_rpm(i, last.rpm[i], s.airframe.rotors[i].max_thrust_n);
            }
        }
        Ok(f)
    }
}

fn plant_loop(
    args: &RoleArgs,
    s: &Scenario,
    verdicts: &bus::TopicSubscriber<SafetyVerdict>,
    faults: &bus::TopicSubscriber<FaultCommand>,
    out: &bus::TopicPublisher<PlantSample>,
    mut esc: Option<EscPorts>,
) -> anyhow::Result<PlantTiming> {
    let n = s.cycles();
    let n_rotors = s.airframe.n_rotors();
    let dt_ns = s.dt_ns();
    let mut plant = PlantLoop::new(s)?;
    let mut pending: Vec<(u64, FaultKind)> = Vec::with_capacity(64);
    let mut due: Vec<FaultKind> = Vec::with_capacity(64);
    let mut timing = PlantTiming { clock: Some(args.clock), rate_hz: s.rate_hz, ..Default::default() };

    // The fault injector sends the scenario's timeline, then an end marker: wait for it so
    // that a fault at cycle 0 lands on cycle 0 in every run.
    loop {
        let f = next(faults, WaitStrategy::Block, PEER_TIMEOUT).context("waiting for the fault timeline")?;
        if f.header.flags & HEADER_FINAL != 0 {
            break;
        }
        take_fault(&f, n_rotors, 0, &mut pending, &mut timing);
    }

    let mut jitter = Histogram::<u64>::new_with_bounds(1, 60_000_000, 3)?;
    if args.clock == Clock::Realtime {
        // The default 50 µs timer slack would eat the whole spin window.
        if let Err(e) = rustix::thread::set_current_timer_slack(std::num::NonZeroU64::new(1)) {
            tracing::warn!(error = %e, "cannot lower the timer slack; wake-ups will be late by up to 50 µs");
        }
    }
    let period = dt_ns;
    let mut last_tel = EscTelemetry::default();
    // HIL spin-up: the airframe is held at its initial hover while the motors come up to the
    // hover command (through the bridge's arming and ramp limit), so cycle 0 starts in hover.
    if let (Some(e), Some(can)) = (esc.as_mut(), s.can.as_ref()) {
        let hover = plant.hover_command().f_cmd;
        let spinup = (can.spinup_s * f64::from(s.rate_hz)).round() as u64;
        let t_start = bus::monotonic_ns();
        for j in 0..spinup {
            if bus::stop_requested() {
                return Err(RecvError::Stopped { role: Role::Plant, service: "the HIL spin-up" }.into());
            }
            if args.clock == Clock::Realtime {
                bus::sleep_until(t_start + j * period, args.spin_us * 1000);
            }
            let h = SampleHeader { flags: HEADER_PREROLL, ..SampleHeader::new(0, 0) };
            e.exchange(s, h, &hover, true, args.clock, &mut last_tel).context("HIL spin-up")?;
        }
    }
    let t0 = bus::monotonic_ns() + 5_000_000;
    let mut last_mode = None;
    let mut last_verdict: Option<u64> = None;
    for k in 0..n {
        // Lockstep waits return on a stop request; the real-time timer does not.
        if bus::stop_requested() {
            return Err(RecvError::Stopped { role: Role::Plant, service: "the cycle timer" }.into());
        }
        if args.clock == Clock::Realtime {
            let deadline = t0 + k * period;
            bus::sleep_until(deadline, args.spin_us * 1000);
            let now = bus::monotonic_ns();
            jitter.saturating_record((now.saturating_sub(deadline) / 1000).max(1));
            if let Some(v) = verdicts.recv_latest()? {
                last_mode = monitor::wire::verdict_mode(&v).or(last_mode);
                last_verdict = Some(v.header.cycle);
            }
            if k > 0 && last_verdict != Some(k - 1) {
                timing.late_verdicts += 1;
            }
        }
        while let Some(f) = faults.try_recv()? {
            take_fault(&f, n_rotors, k, &mut pending, &mut timing);
        }
        due.clear();
        pending.retain(|(c, f)| {
            if *c <= k {
                due.push(*f);
                false
            } else {
                true
            }
        });
        for f in &due {
            timing.faults_applied.push((k, format!("{f:?}")));
        }
        let o = match esc.as_mut() {
            None => plant.cycle(k, &due, last_mode),
            Some(e) => {
                let mut header = SampleHeader::new(k, (k + 1) * dt_ns);
                if k + 1 == n {
                    header.flags |= HEADER_FINAL;
                }
                let mut failed = None;
                let o = plant.cycle_hil(k, &due, last_mode, |cmd, armed| {
                    match e.exchange(s, header, &cmd.f_cmd, armed, args.clock, &mut last_tel) {
                        Ok(f) => f,
                        Err(err) => {
                            failed = Some(err);
                            sim_plant::allocation::Thrusts::zeros()
                        }
                    }
                });
                if let Some(err) = failed {
                    return Err(err.context(format!("cycle {k}")));
                }
                o
            }
        };
        let mut sample = o.to_sample(n_rotors, dt_ns);
        if esc.is_some() {
            sample.status |= PLANT_ESC_IN_LOOP;
        }
        if k + 1 == n {
            sample.header.flags |= HEADER_FINAL;
        }
        out.publish(&mut sample)?;
        match args.clock {
            Clock::Lockstep => {
                let v = verdicts.recv_cycle(k, args.wait, PEER_TIMEOUT).context("waiting for the monitor's verdict")?;
                last_mode = monitor::wire::verdict_mode(&v);
            }
            Clock::Realtime => {
                if bus::monotonic_ns() > t0 + (k + 1) * period {
                    timing.deadline_misses += 1;
                }
            }
        }
        timing.cycles += 1;
    }
    if args.clock == Clock::Realtime {
        // Let the last verdict through before leaving.
        let _ = verdicts.recv_cycle(n - 1, WaitStrategy::Block, Duration::from_millis(200));
    }
    timing.jitter_us_p50 = jitter.value_at_quantile(0.5) as f64;
    timing.jitter_us_p99 = jitter.value_at_quantile(0.99) as f64;
    timing.jitter_us_max = jitter.max() as f64;
    Ok(timing)
}

/// Queue a fault command for its cycle (or the next cycle if that has passed). A malformed
/// command is logged and dropped: input from another process is never trusted.
fn take_fault(
    f: &FaultCommand,
    n_rotors: usize,
    k: u64,
    pending: &mut Vec<(u64, FaultKind)>,
    timing: &mut PlantTiming,
) {
    match f.to_kind(n_rotors) {
        Ok(kind) => pending.push((f.header.cycle.max(k), kind)),
        Err(e) => {
            tracing::warn!(error = %e, "fault command rejected");
            timing.faults_applied.push((k, format!("rejected: {e}")));
        }
    }
}
