//! The roles of a bench run, each a separate OS process started by `bench run`: plant
//! (airframe + flight controller), observer, monitor and fault injector. Each role calls
//! the same library functions as `bench sim`; this file only moves samples.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use hdrhistogram::Histogram;
use hil_harness::Scenario;
use hil_harness::bus::{self, Backpressure, BusConfig, BusError, RoleNode, SubscriberOptions, WaitStrategy};
use hil_harness::samples::{
    DisturbanceEstimate, EscCommand, EscTelemetry, FaultCommand, HEADER_FINAL, HEADER_PREROLL, OperatorCommand,
    PLANT_ESC_IN_LOOP, PlantSample, Role, SafetyVerdict, SampleHeader, Topic,
};
use hil_harness::scenario::FaultKind;
use serde::{Deserialize, Serialize};
use sim_plant::PlantLoop;
use sim_plant::closed_loop::{disturbance_observer, fault_schedule, safety_monitor};
use sim_plant::wire;

/// Lockstep: the plant waits for verdict k before step k + 1 (deterministic, CI).
/// Real time: the plant steps on an absolute timer and flies the latest verdict (bench).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
pub enum Clock {
    Lockstep,
    Realtime,
}

/// What every role is told by the orchestrator.
#[derive(Debug, Clone, Args)]
pub struct RoleArgs {
    /// Scenario TOML.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Run id (the iceoryx2 prefix is derived from it).
    #[arg(long)]
    pub run: String,
    #[arg(long, value_enum, default_value = "lockstep")]
    pub clock: Clock,
    /// block, yield, spin or spin-then-block:<µs>.
    #[arg(long, default_value = "block", value_parser = parse_wait)]
    pub wait: WaitStrategy,
    /// Pin this process to a CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    #[arg(long, value_parser = ["pinv", "qp"])]
    pub allocation: Option<String>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run folder: the plant writes its timing statistics there.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long)]
    pub rate_hz: Option<u32>,
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Real time: busy-wait this long before each deadline instead of sleeping through it.
    #[arg(long, default_value_t = 50)]
    pub spin_us: u64,
    /// Run under SCHED_FIFO at this priority (1–99).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub rt_priority: Option<u8>,
}

/// Puts the calling thread (and the threads it starts later) under SCHED_FIFO at `prio`.
pub fn set_realtime_priority(prio: u8) -> anyhow::Result<()> {
    use thread_priority::{
        Error, RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy, set_thread_priority_and_policy,
        thread_native_id,
    };
    let priority = ThreadPriority::try_from(prio).map_err(|e| anyhow::anyhow!("--rt-priority {prio}: {e}"))?;
    let policy = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
    set_thread_priority_and_policy(thread_native_id(), priority, policy).map_err(|e| match e {
        Error::OS(code) if code == rustix::io::Errno::PERM.raw_os_error() => anyhow::anyhow!(
            "--rt-priority {prio}: not permitted to use SCHED_FIFO; run as root, give the binary CAP_SYS_NICE \
             (setcap cap_sys_nice+ep), or raise the rtprio limit (ulimit -r {prio})"
        ),
        e => anyhow::anyhow!("--rt-priority {prio}: cannot set SCHED_FIFO: {e}"),
    })
}

/// Tries SCHED_FIFO at `prio` on a throwaway thread, so `bench run` can refuse before it
/// starts any role.
pub fn check_realtime_priority(prio: u8) -> anyhow::Result<()> {
    std::thread::spawn(move || set_realtime_priority(prio))
        .join()
        .map_err(|_| anyhow::anyhow!("--rt-priority {prio}: the check thread panicked"))?
}

pub fn parse_wait(s: &str) -> Result<WaitStrategy, String> {
    s.parse()
}

/// How long a lockstep role waits for its input before it calls the peer dead.
const PEER_TIMEOUT: Duration = Duration::from_secs(10);
/// Every role publishes to these many subscribers before it reports ready.
const PLANT_SUBSCRIBERS: usize = 3; // observer, fault injector, recorder
const ESTIMATE_SUBSCRIBERS: usize = 2; // monitor, recorder
const VERDICT_SUBSCRIBERS: usize = 2; // plant, recorder
const FAULT_SUBSCRIBERS: usize = 2; // plant, recorder (+ esc-sim)
const READY_TIMEOUT: Duration = Duration::from_secs(20);

/// Timing of a real-time plant, written to `plant-timing.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct PlantTiming {
    pub clock: Option<Clock>,
    pub rate_hz: u32,
    pub cycles: u64,
    /// Cycles that started without the verdict of the cycle before.
    pub late_verdicts: u64,
    /// Cycles that ended after the next deadline.
    pub deadline_misses: u64,
    /// Wake-up minus deadline, µs.
    pub jitter_us_p50: f64,
    pub jitter_us_p99: f64,
    pub jitter_us_max: f64,
    /// Faults applied, as (cycle, description).
    pub faults_applied: Vec<(u64, String)>,
}

fn setup(args: &RoleArgs, role: Role) -> anyhow::Result<(Scenario, BusConfig)> {
    if let Some(cpu) = args.cpu {
        bus::pin_to_cpu(cpu).with_context(|| format!("{role}: pinning to CPU {cpu}"))?;
    }
    if let Some(prio) = args.rt_priority {
        set_realtime_priority(prio).with_context(|| format!("{role}"))?;
    }
    let mut s = Scenario::load(&args.scenario)?;
    crate::sim::apply_overrides(&mut s, args.allocation.as_deref(), args.seed);
    if let Some(r) = args.rate_hz {
        s.rate_hz = r;
    }
    if let Some(d) = args.duration_s {
        s.duration_s = d;
    }
    let b = BusConfig::for_run(&args.run)?;
    Ok((s, b))
}

/// Block for the next sample, in slices, until it comes or a stop is requested.
fn next<T: Topic>(sub: &bus::TopicSubscriber<T>, wait: WaitStrategy, patience: Duration) -> Result<T, BusError> {
    sub.recv(wait, patience)
}

fn role_exit(r: Result<(), anyhow::Error>, role: Role) -> anyhow::Result<ExitCode> {
    match r {
        Ok(()) => Ok(ExitCode::SUCCESS),
        // Asked to stop (SIGINT/SIGTERM from the orchestrator or the terminal): not a failure.
        Err(e) if e.downcast_ref::<BusError>().is_some_and(|b| matches!(b, BusError::Stopped { .. })) => {
            tracing::info!(%role, "stopped");
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => Err(e.context(format!("role {role}"))),
    }
}

/// `bench plant`: plant + flight controller, the cycle clock.
pub fn plant(args: &RoleArgs) -> anyhow::Result<ExitCode> {
    let (s, b) = setup(args, Role::Plant)?;
    let node = RoleNode::create(&b, Role::Plant)?;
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
        let timing = plant_loop(args, &s, &verdicts, &faults, &out, esc)?;
        if let Some(dir) = &args.out {
            let f = dir.join("plant-timing.json");
            std::fs::write(&f, serde_json::to_vec_pretty(&timing)?)
                .with_context(|| format!("writing {}", f.display()))?;
        }
        Ok(())
    })();
    role_exit(r, Role::Plant)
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
            // An offline ESC gives no thrust: the bench assumes the worst.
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
    let dt_ns = (1e9 / f64::from(s.rate_hz)).round() as u64;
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
            if args.clock == Clock::Realtime {
                sleep_until(t_start + j * period, args.spin_us * 1000);
            }
            let h = SampleHeader { flags: HEADER_PREROLL, ..SampleHeader::new(0, 0) };
            e.exchange(s, h, &hover, true, args.clock, &mut last_tel).context("HIL spin-up")?;
        }
    }
    let t0 = bus::monotonic_ns() + 5_000_000;
    let mut last_mode = None;
    let mut last_verdict: Option<u64> = None;
    for k in 0..n {
        if args.clock == Clock::Realtime {
            let deadline = t0 + k * period;
            sleep_until(deadline, args.spin_us * 1000);
            let now = bus::monotonic_ns();
            jitter.saturating_record((now.saturating_sub(deadline) / 1000).max(1));
            if let Some(v) = verdicts.recv_latest()? {
                last_mode = wire::verdict_mode(&v).or(last_mode);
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
        let mut sample = wire::plant_sample(&o, n_rotors, dt_ns);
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
                last_mode = wire::verdict_mode(&v);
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

/// Sleep on the absolute monotonic clock until `spin_ns` before `deadline_ns`, then spin.
fn sleep_until(deadline_ns: u64, spin_ns: u64) {
    let wake = deadline_ns.saturating_sub(spin_ns);
    if bus::monotonic_ns() < wake {
        let ts =
            rustix::time::Timespec { tv_sec: (wake / 1_000_000_000) as i64, tv_nsec: (wake % 1_000_000_000) as i64 };
        let _ = rustix::thread::clock_nanosleep_absolute(rustix::thread::ClockId::Monotonic, &ts);
    }
    while bus::monotonic_ns() < deadline_ns {
        std::hint::spin_loop();
    }
}

/// `bench observer`: plant sample k → disturbance estimate k.
pub fn observer(args: &RoleArgs) -> anyhow::Result<ExitCode> {
    let (s, b) = setup(args, Role::Observer)?;
    let node = RoleNode::create(&b, Role::Observer)?;
    let input = node.subscriber::<PlantSample>(SubscriberOptions { buffer: 1024 })?;
    let out = node.publisher::<DisturbanceEstimate>(Backpressure::default())?;
    out.wait_for_subscribers(ESTIMATE_SUBSCRIBERS, READY_TIMEOUT)?;
    // Kept for the role's lifetime: a publisher dropped right after sending can take its
    // sample with it before the orchestrator reads it.
    let control = node.control()?;
    control.announce_ready()?;
    let r = (|| -> anyhow::Result<()> {
        let mut obs = disturbance_observer(&s)?;
        loop {
            let p = next_forever(&input, args.wait)?;
            let est = obs.step(&wire::measurement(&p));
            let mut e = wire::estimate_sample(p.header.cycle, &est, p.header.t_sim_ns);
            e.header.flags = p.header.flags & HEADER_FINAL;
            out.publish(&mut e)?;
            if p.header.is_final() {
                return Ok(());
            }
        }
    })();
    role_exit(r, Role::Observer)
}

/// `bench monitor`: estimate k → safety verdict k.
pub fn monitor(args: &RoleArgs) -> anyhow::Result<ExitCode> {
    let (s, b) = setup(args, Role::Monitor)?;
    let node = RoleNode::create(&b, Role::Monitor)?;
    let input = node.subscriber::<DisturbanceEstimate>(SubscriberOptions { buffer: 1024 })?;
    let out = node.publisher::<SafetyVerdict>(Backpressure::default())?;
    out.wait_for_subscribers(VERDICT_SUBSCRIBERS, READY_TIMEOUT)?;
    // Kept for the role's lifetime: a publisher dropped right after sending can take its
    // sample with it before the orchestrator reads it.
    let control = node.control()?;
    control.announce_ready()?;
    let r = (|| -> anyhow::Result<()> {
        let mut mon = safety_monitor(&s)?;
        loop {
            let e = next_forever(&input, args.wait)?;
            let v = mon.step(e.header.cycle, &wire::estimate(&e));
            let mut out_v = wire::verdict_sample(&v, e.header.t_sim_ns);
            out_v.header.flags = e.header.flags & HEADER_FINAL;
            out.publish(&mut out_v)?;
            if e.header.is_final() {
                return Ok(());
            }
        }
    })();
    role_exit(r, Role::Monitor)
}

/// Wait for the next sample however long it takes (the orchestrator stops us if a peer
/// dies), waking every second to notice a stop request.
fn next_forever<T: Topic>(sub: &bus::TopicSubscriber<T>, wait: WaitStrategy) -> Result<T, BusError> {
    loop {
        match sub.recv(wait, Duration::from_secs(1)) {
            Err(BusError::Timeout { .. }) => continue,
            r => return r,
        }
    }
}

/// `bench fault-injector`: publishes the scenario's fault timeline, then turns operator
/// commands (`bench inject`) into fault commands stamped with the plant's next cycle.
pub fn fault_injector(args: &RoleArgs) -> anyhow::Result<ExitCode> {
    let (s, b) = setup(args, Role::FaultInjector)?;
    let node = RoleNode::create(&b, Role::FaultInjector)?;
    let plant = node.subscriber::<PlantSample>(SubscriberOptions { buffer: 1024 })?;
    let operator = node.subscriber::<OperatorCommand>(SubscriberOptions::default())?;
    let out = node.publisher::<FaultCommand>(Backpressure::default())?;
    let esc_sim = s.can.as_ref().is_some_and(|c| c.esc_sim.is_some());
    out.wait_for_subscribers(FAULT_SUBSCRIBERS + usize::from(esc_sim), READY_TIMEOUT)?;
    let control = node.control()?;
    control.announce_ready()?;
    let r = (|| -> anyhow::Result<()> {
        control.wait_for_start(READY_TIMEOUT)?;
        for (cycle, kind) in fault_schedule(&s) {
            out.publish(&mut FaultCommand::from_kind(cycle, &kind))?;
        }
        out.publish(&mut FaultCommand {
            header: hil_harness::samples::SampleHeader { flags: HEADER_FINAL, ..Default::default() },
            ..Default::default()
        })?;
        let mut last_cycle = 0u64;
        loop {
            // Keep up with the plant's cycle without waking on each of its samples.
            let mut finished = false;
            while let Some(p) = plant.try_recv()? {
                last_cycle = p.header.cycle;
                finished |= p.header.is_final();
            }
            plant.drain_wakeups()?;
            if finished {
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
                    f.header.cycle = last_cycle + 1;
                    tracing::info!(cycle = f.header.cycle, kind = f.kind, "operator fault");
                    out.publish(&mut f)?;
                }
                Err(BusError::Timeout { .. }) => {}
                Err(e) => bail!(e),
            }
        }
    })();
    role_exit(r, Role::FaultInjector)
}
