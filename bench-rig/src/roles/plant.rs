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
use monitor::Mode;
use sim_plant::{PlantLoop, PlantOutput};

use super::rpm_estimate::RpmEstimate;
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
            Some(EscPorts { telemetry, commands, seq: 0, estimate: RpmEstimate::default() })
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
            bench_record::folder::write_new(&f, &serde_json::to_vec_pretty(&timing)?)?;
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
    /// Real time: each rotor's RPM between its Status messages.
    estimate: RpmEstimate,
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
                // Every sample since the last cycle, for the rotors whose Status came in any.
                let mut fresh = 0;
                while let Some(t) = self.telemetry.try_recv()? {
                    fresh |= t.fresh;
                    *last = t;
                }
                last.fresh = fresh;
            }
        }
        self.seq += 1;
        let mut f = sim_plant::allocation::Thrusts::zeros();
        let now = bus::monotonic_ns();
        for i in 0..n {
            let k = s.airframe.rotors[i].max_thrust_n;
            let rpm = match clock {
                Clock::Lockstep => last.rpm[i],
                Clock::Realtime => {
                    let target = can.motors[i].rpm_to_thrust.inverse(c.thrust_n[i].clamp(0.0, k));
                    let fresh = last.fresh & (1 << i) != 0;
                    self.estimate.step(can, i, fresh, last.rpm[i], target, 1.0 / f64::from(s.rate_hz), now)
                }
            };
            // An offline ESC gives no thrust: the bench assumes the worst. An online one is
            // believed: the airframe flies on the reported RPM, so a wrong ESC (esc_wrong) flies
            // its scaled thrust (bounded by [0, K]), a stuck one a frozen thrust, a stalled one
            // none. No cross-check here: catching lying telemetry is the monitor's and the
            // esc-test cut-offs' job, and these faults exist to show what they do.
            if last.online & (1 << i) != 0 {
                f[i] = can.thrust_from_rpm(i, rpm, k);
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
    esc: Option<EscPorts>,
) -> anyhow::Result<PlantTiming> {
    let mut c = Cycles {
        args,
        s,
        verdicts,
        faults,
        out,
        esc,
        n: s.cycles(),
        n_rotors: s.airframe.n_rotors(),
        dt_ns: s.dt_ns(),
        plant: PlantLoop::new(s)?,
        pending: Vec::with_capacity(64),
        due: Vec::with_capacity(64),
        timing: PlantTiming { clock: Some(args.clock), rate_hz: s.rate_hz, ..Default::default() },
        jitter: Histogram::<u64>::new_with_bounds(1, 60_000_000, 3)?,
        last_tel: EscTelemetry::default(),
        last_mode: None,
        last_verdict: None,
    };
    c.wait_for_fault_timeline()?;
    if args.clock == Clock::Realtime {
        // The default 50 µs timer slack would eat the whole spin window.
        if let Err(e) = rustix::thread::set_current_timer_slack(std::num::NonZeroU64::new(1)) {
            tracing::warn!(error = %e, "cannot lower the timer slack; wake-ups will be late by up to 50 µs");
        }
    }
    c.spin_up()?;
    let t0 = bus::monotonic_ns() + 5_000_000;
    for k in 0..c.n {
        c.cycle(k, t0)?;
    }
    Ok(c.finish())
}

/// The plant loop's state: what a cycle touches, all of it made before cycle 0 so that a
/// cycle allocates nothing.
struct Cycles<'a> {
    args: &'a RoleArgs,
    s: &'a Scenario,
    verdicts: &'a bus::TopicSubscriber<SafetyVerdict>,
    faults: &'a bus::TopicSubscriber<FaultCommand>,
    out: &'a bus::TopicPublisher<PlantSample>,
    esc: Option<EscPorts>,
    /// Cycles in the run.
    n: u64,
    n_rotors: usize,
    /// The cycle period, ns.
    dt_ns: u64,
    plant: PlantLoop,
    /// Faults waiting for their cycle, and those that apply at this one.
    pending: Vec<(u64, FaultKind)>,
    due: Vec<FaultKind>,
    timing: PlantTiming,
    /// Real-time wake-up lateness, µs.
    jitter: Histogram<u64>,
    last_tel: EscTelemetry,
    /// The verdict's mode the controller flies, and (real time) the cycle of the latest one.
    last_mode: Option<Mode>,
    last_verdict: Option<u64>,
}

impl Cycles<'_> {
    /// The fault injector sends the scenario's timeline, then an end marker: waiting for it
    /// lands a fault at cycle 0 on cycle 0 in every run.
    fn wait_for_fault_timeline(&mut self) -> anyhow::Result<()> {
        loop {
            let f = next(self.faults, WaitStrategy::Block, PEER_TIMEOUT).context("waiting for the fault timeline")?;
            if f.header.flags & HEADER_FINAL != 0 {
                return Ok(());
            }
            take_fault(&f, self.n_rotors, 0, &mut self.pending, &mut self.timing);
        }
    }

    /// HIL spin-up: the airframe is held at its initial hover while the motors come up to
    /// the hover command (through the bridge's arming and ramp limit), so cycle 0 starts in
    /// hover.
    fn spin_up(&mut self) -> anyhow::Result<()> {
        let (Some(e), Some(can)) = (self.esc.as_mut(), self.s.can.as_ref()) else { return Ok(()) };
        let hover = self.plant.hover_command().f_cmd;
        let spinup = (can.spinup_s * f64::from(self.s.rate_hz)).round() as u64;
        let t_start = bus::monotonic_ns();
        for j in 0..spinup {
            if bus::stop_requested() {
                return Err(RecvError::Stopped { role: Role::Plant, service: "the HIL spin-up" }.into());
            }
            if self.args.clock == Clock::Realtime {
                bus::sleep_until(t_start + j * self.dt_ns, self.args.spin_us * 1000);
            }
            let h = SampleHeader { flags: HEADER_PREROLL, ..SampleHeader::new(0, 0) };
            e.exchange(self.s, h, &hover, true, self.args.clock, &mut self.last_tel).context("HIL spin-up")?;
        }
        Ok(())
    }

    /// Cycle k: its faults, one step, the sample out, and the verdict (lockstep) or the
    /// deadline (real time).
    #[inline]
    fn cycle(&mut self, k: u64, t0: u64) -> anyhow::Result<()> {
        // Lockstep waits return on a stop request; the real-time timer does not.
        if bus::stop_requested() {
            return Err(RecvError::Stopped { role: Role::Plant, service: "the cycle timer" }.into());
        }
        if self.args.clock == Clock::Realtime {
            self.await_tick(k, t0)?;
        }
        self.take_due_faults(k)?;
        let o = self.step(k)?;
        let mut sample = o.to_sample(self.n_rotors, self.dt_ns);
        if self.esc.is_some() {
            sample.status |= PLANT_ESC_IN_LOOP;
        }
        if k + 1 == self.n {
            sample.header.flags |= HEADER_FINAL;
        }
        self.out.publish(&mut sample)?;
        match self.args.clock {
            Clock::Lockstep => {
                let v = self
                    .verdicts
                    .recv_cycle(k, self.args.wait, PEER_TIMEOUT)
                    .context("waiting for the monitor's verdict")?;
                self.last_mode = monitor::wire::verdict_mode(&v);
            }
            Clock::Realtime => {
                if bus::monotonic_ns() > t0 + (k + 1) * self.dt_ns {
                    self.timing.deadline_misses += 1;
                }
            }
        }
        self.timing.cycles += 1;
        Ok(())
    }

    /// Real time: sleeps to cycle k's deadline, then takes the latest verdict there is.
    #[inline]
    fn await_tick(&mut self, k: u64, t0: u64) -> anyhow::Result<()> {
        let deadline = t0 + k * self.dt_ns;
        bus::sleep_until(deadline, self.args.spin_us * 1000);
        let now = bus::monotonic_ns();
        self.jitter.saturating_record((now.saturating_sub(deadline) / 1000).max(1));
        if let Some(v) = self.verdicts.recv_latest()? {
            self.last_mode = monitor::wire::verdict_mode(&v).or(self.last_mode);
            self.last_verdict = Some(v.header.cycle);
        }
        if k > 0 && self.last_verdict != Some(k - 1) {
            self.timing.late_verdicts += 1;
        }
        Ok(())
    }

    /// Moves the faults due at cycle k from `pending` to `due`.
    #[inline]
    fn take_due_faults(&mut self, k: u64) -> anyhow::Result<()> {
        while let Some(f) = self.faults.try_recv()? {
            take_fault(&f, self.n_rotors, k, &mut self.pending, &mut self.timing);
        }
        self.due.clear();
        let due = &mut self.due;
        self.pending.retain(|(c, f)| {
            if *c <= k {
                due.push(*f);
                false
            } else {
                true
            }
        });
        for f in &self.due {
            self.timing.faults_applied.push((k, format!("{f:?}")));
        }
        Ok(())
    }

    /// One plant step: simulated rotors, or (HIL) the command out to the ESCs and their
    /// measured thrust back.
    #[inline]
    fn step(&mut self, k: u64) -> anyhow::Result<PlantOutput> {
        let Some(e) = self.esc.as_mut() else { return Ok(self.plant.cycle(k, &self.due, self.last_mode)) };
        let mut header = SampleHeader::new(k, (k + 1) * self.dt_ns);
        if k + 1 == self.n {
            header.flags |= HEADER_FINAL;
        }
        let (s, clock, last_tel) = (self.s, self.args.clock, &mut self.last_tel);
        let mut failed = None;
        let o = self.plant.cycle_hil(k, &self.due, self.last_mode, |cmd, armed| {
            match e.exchange(s, header, &cmd.f_cmd, armed, clock, last_tel) {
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
        Ok(o)
    }

    /// After the last cycle: the jitter's quantiles into the timing.
    fn finish(mut self) -> PlantTiming {
        if self.args.clock == Clock::Realtime {
            // Let the last verdict through before leaving.
            let _ = self.verdicts.recv_cycle(self.n - 1, WaitStrategy::Block, Duration::from_millis(200));
        }
        self.timing.jitter_us_p50 = self.jitter.value_at_quantile(0.5) as f64;
        self.timing.jitter_us_p99 = self.jitter.value_at_quantile(0.99) as f64;
        self.timing.jitter_us_max = self.jitter.max() as f64;
        self.timing
    }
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
