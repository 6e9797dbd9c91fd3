//! The machine's real-time floor, measured beside the bench: a timer probe that counts the
//! VM's own stalls (as cyclictest does), and a paced raw iceoryx2 chain with the three hops,
//! sample sizes, CPU placement and absolute timer of `bench run --realtime` but no bench code
//! (`bench floor`; `--lockstep` and the `ipc_cycle` bench run the same chain unpaced).

use std::path::PathBuf;
use std::process::{Child, Command, ExitCode};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Context;
use hdrhistogram::Histogram;
use hil_harness::bus::{self, BusConfig, Ipc, SERVICE_MAX_BUFFER};
use hil_harness::wire::{DisturbanceEstimate, PlantSample, Role, SafetyVerdict};
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

use crate::exit::CliError;
use bench_record::summary::Latency;

// ---- the VM's stalls ----------------------------------------------------------------------

/// What the timer probe saw: how late its absolute-timer wake-ups came.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StallReport {
    /// The CPU it ran on (`None`: not pinned).
    pub cpu: Option<usize>,
    /// Its timer period, and the chain period its stalls are counted in, µs.
    pub period_us: f64,
    pub chain_period_us: f64,
    /// Whether it ran under SCHED_FIFO, as cyclictest does (root or CAP_SYS_NICE).
    pub fifo: bool,
    pub wakeups: u64,
    pub late_p50_us: f64,
    pub late_p99_us: f64,
    pub late_max_us: f64,
    /// Wake-ups later than one chain period: the VM had the core away that long.
    pub stalls: u64,
    /// Chain periods that fell inside those stalls: the late verdicts no wait strategy can
    /// avoid.
    pub periods_lost: u64,
}

impl StallReport {
    /// The line a run and `bench floor` print.
    pub fn line(&self) -> String {
        format!(
            "VM stall floor (timer probe on {}{}): {} wake-ups over {:.0} µs, {} periods lost; wake-up p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
            on(self.cpu),
            if self.fifo { ", SCHED_FIFO" } else { ", not SCHED_FIFO: it also counts its own waits for the CPU" },
            self.stalls,
            self.chain_period_us,
            self.periods_lost,
            self.late_p50_us,
            self.late_p99_us,
            self.late_max_us,
        )
    }
}

fn on(cpu: Option<usize>) -> String {
    cpu.map_or("any CPU".to_string(), |c| format!("CPU {c}"))
}

/// A thread that sleeps to absolute deadlines every `period` and records how late it wakes.
/// Dropped without [`StallProbe::finish`] (an error on the way), it stops too.
#[derive(Debug)]
pub struct StallProbe {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<StallReport>>,
}

impl Drop for StallProbe {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

impl StallProbe {
    /// Starts the probe on `cpu` (pinned, under SCHED_FIFO 99 where allowed). `chain_period`
    /// is the unit stalls are counted in.
    pub fn start(cpu: Option<usize>, period: Duration, chain_period: Duration) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::spawn(move || probe(cpu, period, chain_period, &flag));
        StallProbe { stop, handle: Some(handle) }
    }

    /// The report; `None` if the probe thread panicked.
    pub fn finish(mut self) -> Option<StallReport> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.take()?.join().ok()
    }
}

fn probe(cpu: Option<usize>, period: Duration, chain_period: Duration, stop: &AtomicBool) -> StallReport {
    let cpu = cpu.filter(|&c| match bus::pin_to_cpu(c) {
        Ok(()) => true,
        Err(e) => {
            tracing::warn!(error = %e, "the stall probe stays where the kernel puts it");
            false
        }
    });
    let fifo = crate::roles::set_realtime_priority(99).is_ok();
    let _ = rustix::thread::set_current_timer_slack(std::num::NonZeroU64::new(1));
    let period_ns = period.as_nanos().max(1) as u64;
    let chain_ns = chain_period.as_nanos().max(1) as u64;
    // 1 µs to 60 s: a late wake-up past that is clamped (saturating_record).
    let mut late = Histogram::<u64>::new_with_bounds(1, 60_000_000, 3).expect("static bounds");
    let (mut stalls, mut lost, mut wakeups) = (0u64, 0u64, 0u64);
    let mut next = bus::monotonic_ns() + period_ns;
    while !stop.load(Ordering::Relaxed) {
        bus::sleep_until(next, 0);
        let now = bus::monotonic_ns();
        let l = now - next;
        wakeups += 1;
        late.saturating_record((l / 1000).max(1));
        if l > chain_ns {
            stalls += 1;
            lost += l / chain_ns;
        }
        next += period_ns;
        if next <= now {
            // Deadlines inside a stall are not wake-ups; start again from now.
            next = now + period_ns;
        }
    }
    StallReport {
        cpu,
        period_us: period_ns as f64 / 1e3,
        chain_period_us: chain_ns as f64 / 1e3,
        fifo,
        wakeups,
        late_p50_us: late.value_at_quantile(0.5) as f64,
        late_p99_us: late.value_at_quantile(0.99) as f64,
        late_max_us: late.max() as f64,
        stalls,
        periods_lost: lost,
    }
}

// ---- the raw chain --------------------------------------------------------------------------

const PLANT: usize = size_of::<PlantSample>();
const EST: usize = size_of::<DisturbanceEstimate>();
const VERDICT: usize = size_of::<SafetyVerdict>();

/// A raw sample of `N` bytes: [`Stamp`] up front, the rest padding.
pub type Raw<const N: usize> = [u8; N];

/// What a raw sample carries: the cycle, the plant sample's publish time and the verdict's
/// (0 until the monitor hop), ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamp {
    pub cycle: u64,
    pub plant_ns: u64,
    pub verdict_ns: u64,
}

impl Stamp {
    fn write<const N: usize>(self) -> Raw<N> {
        let mut r = [0u8; N];
        for (i, w) in [self.cycle, self.plant_ns, self.verdict_ns].into_iter().enumerate() {
            r[i * 8..i * 8 + 8].copy_from_slice(&w.to_ne_bytes());
        }
        r
    }

    fn read<const N: usize>(r: &Raw<N>) -> Self {
        let word = |i: usize| u64::from_ne_bytes(r[i * 8..i * 8 + 8].try_into().expect("8 bytes"));
        Stamp { cycle: word(0), plant_ns: word(1), verdict_ns: word(2) }
    }
}

/// One hop of a raw iceoryx2 chain: a subscriber and listener on `input`, a publisher and
/// notifier on `output`, with no bench code in between.
#[derive(Debug)]
pub struct RawPort<const N: usize, const M: usize> {
    sub: iceoryx2::port::subscriber::Subscriber<Ipc, Raw<N>, ()>,
    listener: iceoryx2::port::listener::Listener<Ipc>,
    publisher: iceoryx2::port::publisher::Publisher<Ipc, Raw<M>, ()>,
    notifier: iceoryx2::port::notifier::Notifier<Ipc>,
}

pub fn raw_node(b: &BusConfig) -> anyhow::Result<Node<Ipc>> {
    b.make_process_wide();
    NodeBuilder::new().config(b.config()).create::<Ipc>().context("raw chain: node")
}

impl<const N: usize, const M: usize> RawPort<N, M> {
    pub fn open(node: &Node<Ipc>, input: &str, output: &str) -> anyhow::Result<Self> {
        let name = |s: &str| ServiceName::new(s).with_context(|| format!("service name {s}"));
        // Queues as deep as the bench's roles': a stalled hop delays replies, never drops one.
        let ps_in = node
            .service_builder(&name(input)?)
            .publish_subscribe::<Raw<N>>()
            .subscriber_max_buffer_size(SERVICE_MAX_BUFFER)
            .open_or_create()?;
        let ev_in = node.service_builder(&name(input)?).event().open_or_create()?;
        let ps_out = node
            .service_builder(&name(output)?)
            .publish_subscribe::<Raw<M>>()
            .subscriber_max_buffer_size(SERVICE_MAX_BUFFER)
            .open_or_create()?;
        let ev_out = node.service_builder(&name(output)?).event().open_or_create()?;
        Ok(RawPort {
            sub: ps_in.subscriber_builder().buffer_size(SERVICE_MAX_BUFFER).create()?,
            listener: ev_in.listener_builder().create()?,
            publisher: ps_out.publisher_builder().create()?,
            notifier: ev_out.notifier_builder().create()?,
        })
    }

    /// Sends `s` on, and wakes the next hop.
    pub fn send(&self, s: Stamp) -> anyhow::Result<()> {
        self.publisher.loan_uninit()?.write_payload(s.write::<M>()).send()?;
        self.notifier.notify()?;
        Ok(())
    }

    /// Every sample queued, without waiting.
    pub fn drain(&self, mut each: impl FnMut(Stamp)) -> anyhow::Result<()> {
        while let Some(s) = self.sub.receive()? {
            each(Stamp::read(s.payload()));
        }
        Ok(())
    }

    /// The next sample, blocking on the wake-up event; `None` after `patience` of silence or
    /// on a stop request.
    pub fn recv(&self, patience: Duration) -> anyhow::Result<Option<Stamp>> {
        self.recv_with(RawWait::Block, patience)
    }

    /// The next sample, waiting as `wait` says.
    pub fn recv_with(&self, wait: RawWait, patience: Duration) -> anyhow::Result<Option<Stamp>> {
        let deadline = Instant::now() + patience;
        let mut polls = 0u32;
        loop {
            if let Some(s) = self.sub.receive()? {
                return Ok(Some(Stamp::read(s.payload())));
            }
            if wait == RawWait::Yield {
                polls = polls.wrapping_add(1);
                if !polls.is_multiple_of(64) {
                    rustix::thread::sched_yield();
                    continue;
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() || bus::stop_requested() {
                return Ok(None);
            }
            if wait == RawWait::Yield {
                continue;
            }
            match self.listener.timed_wait(|_| {}, left.min(Duration::from_millis(100))) {
                Ok(_) => {}
                Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => return Ok(None),
                Err(e) => return Err(e.into()),
            }
        }
    }
}

/// How a raw hop waits: iceoryx2's own blocking wait, or polling with `sched_yield` (the
/// bench's `--wait yield`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RawWait {
    Block,
    Yield,
}

/// `bench floor-hop`: one hop of the raw chain, started by `bench floor`.
#[derive(Debug, clap::Args)]
pub struct HopArgs {
    /// observer (plant → estimate) or monitor (estimate → verdict).
    #[arg(long, value_parser = ["observer", "monitor"])]
    pub hop: String,
    #[arg(long)]
    pub run: String,
    #[arg(long)]
    pub cpu: Option<usize>,
    #[arg(long, value_enum, default_value = "block")]
    pub wait: RawWait,
}

/// A hop stamps its own publish time in the verdict (the monitor hop): the driver's monitor
/// path is t_pub(verdict) − t_pub(plant), as in a run.
pub fn hop(args: &HopArgs) -> anyhow::Result<ExitCode> {
    let role = if args.hop == "observer" { Role::Observer } else { Role::Monitor };
    hil_harness::bus::die_with_parent(role)?;
    bus::stop_on_signals()?;
    if let Some(c) = args.cpu {
        bus::pin_to_cpu(c)?;
    }
    let b = BusConfig::for_run(&args.run)?;
    let node = raw_node(&b)?;
    // Silence this long means the driver is gone (it sends every period).
    let patience = Duration::from_secs(2);
    if role == Role::Observer {
        let port = RawPort::<PLANT, EST>::open(&node, "raw/plant", "raw/estimate")?;
        while let Some(s) = port.recv_with(args.wait, patience)? {
            port.send(s)?;
        }
    } else {
        let port = RawPort::<EST, VERDICT>::open(&node, "raw/estimate", "raw/verdict")?;
        while let Some(s) = port.recv_with(args.wait, patience)? {
            port.send(Stamp { verdict_ns: bus::monotonic_ns(), ..s })?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

// ---- bench floor --------------------------------------------------------------------------

/// `bench floor`: the paced raw chain and the stall probe.
#[derive(Debug, clap::Args)]
pub struct FloorArgs {
    /// Cycle rate, Hz (as `bench run --realtime --rate-hz`).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u32).range(100..=10_000))]
    pub rate_hz: u32,
    /// How long to run, s.
    #[arg(long, default_value_t = 10.0)]
    pub duration_s: f64,
    /// CPU of the chain ("none": the kernel places it); default: the last, as `bench run`.
    #[arg(long)]
    pub cpu: Option<String>,
    /// How the hops wait: block (iceoryx2's wake-up event) or yield (poll with sched_yield,
    /// as `bench run --wait yield`).
    #[arg(long, value_enum, default_value = "yield")]
    pub wait: RawWait,
    /// Busy-wait this long before each deadline, µs (as the plant's default).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(0..=10_000))]
    pub spin_us: u64,
    /// Unpaced, as `bench run --lockstep`: each cycle goes out as soon as the reply to the
    /// last is in, for --duration-s × --rate-hz cycles; reports cycles/s, the floor of
    /// lockstep throughput.
    #[arg(long, conflicts_with = "spin_us")]
    pub lockstep: bool,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Also write the JSON here.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Run id of its iceoryx2 files (1–20 letters or digits); default: a fresh one.
    #[arg(long)]
    pub run_id: Option<String>,
}

/// What `bench floor` measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Floor {
    pub rate_hz: u32,
    pub wait: RawWait,
    /// Unpaced (`--lockstep`): each cycle sent when the reply to the last was in.
    #[serde(default)]
    pub lockstep: bool,
    pub cycles: u64,
    /// Cycles per second of wall time, first send to last reply.
    #[serde(default)]
    pub cycles_per_s: f64,
    pub cpu: Option<usize>,
    /// The raw chain's monitor path, t_pub(verdict k) − t_pub(plant k).
    pub latency: Latency,
    /// Cycles that started without the reply of the cycle before.
    pub late_replies: u64,
    pub vm: StallReport,
}

/// The longest `bench floor` run: its cycle count sizes nothing, but a typo of hours would
/// hold the machine.
const MAX_FLOOR_S: f64 = 3600.0;

pub fn floor(args: &FloorArgs) -> Result<ExitCode, CliError> {
    if !(args.duration_s.is_finite() && args.duration_s > 0.0 && args.duration_s <= MAX_FLOOR_S) {
        return Err(CliError::usage(anyhow::anyhow!("--duration-s {}: give 0 < s ≤ {MAX_FLOOR_S}", args.duration_s)));
    }
    let cpu =
        crate::run::orchestrator::chain_cpu(args.cpu.as_deref()).map_err(|e| CliError::usage(anyhow::anyhow!(e)))?;
    let run_id = args.run_id.clone().unwrap_or_else(|| BusConfig::new_run_id("floor"));
    BusConfig::for_run(&run_id).map_err(|e| CliError::usage(anyhow::anyhow!("--run-id {run_id:?}: {e}")))?;
    bus::secure_root(bus::DEFAULT_ROOT).map_err(|e| CliError::usage(e.into()))?;
    let pace = if args.lockstep { Pace::Lockstep } else { Pace::Timer { spin_us: args.spin_us } };
    let Some(f) = measure(&run_id, args.rate_hz, args.duration_s, cpu, args.wait, pace)? else {
        eprintln!("bench floor: stopped before the first cycle");
        return Ok(ExitCode::from(130));
    };
    let json = serde_json::to_string_pretty(&f).map_err(anyhow::Error::from)?;
    if let Some(p) = &args.out {
        std::fs::write(p, &json).with_context(|| format!("writing {}", p.display()))?;
    }
    if args.json {
        println!("{json}");
    } else {
        print!("{}", describe(&f));
    }
    Ok(if bus::stop_requested() { ExitCode::from(130) } else { ExitCode::SUCCESS })
}

pub fn describe(f: &Floor) -> String {
    let l = &f.latency;
    let pace = if f.lockstep {
        format!(
            "unpaced raw iceoryx2 chain (lockstep: plant → observer → monitor → plant, no bench code), {:.0} cycles/s",
            f.cycles_per_s
        )
    } else {
        format!("paced raw iceoryx2 chain (plant → observer → monitor → plant, no bench code), {} Hz", f.rate_hz)
    };
    format!(
        "{pace} on {}, hops {}, {} cycles\n  \
         monitor path: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs\n  \
         late replies: {}\n{}\n",
        on(f.cpu),
        if f.wait == RawWait::Yield { "yield-polling" } else { "blocking" },
        f.cycles,
        l.p50_us,
        l.p99_us,
        l.p999_us,
        l.max_us,
        f.late_replies,
        f.vm.line(),
    )
}

struct Hops(Vec<Child>);

impl Hops {
    /// Starts the observer and monitor hops of run `run_id`; dropped, they are killed.
    fn spawn(run_id: &str, cpu: Option<usize>, wait: RawWait) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("cannot find the bench executable")?;
        let mut hops = Hops(Vec::new());
        for hop in ["observer", "monitor"] {
            let mut c = Command::new(&exe);
            c.args(["floor-hop", "--hop", hop, "--run", run_id])
                .env(hil_harness::bus::PARENT_PID_ENV, std::process::id().to_string());
            if let Some(c2) = cpu {
                c.arg("--cpu").arg(c2.to_string());
            }
            c.arg("--wait").arg(if wait == RawWait::Yield { "yield" } else { "block" });
            hops.0.push(c.spawn().with_context(|| format!("starting the raw {hop} hop"))?);
        }
        Ok(hops)
    }

    /// Fails naming a hop that has exited.
    fn check(&mut self, k: u64) -> anyhow::Result<()> {
        for (c, hop) in self.0.iter_mut().zip(["observer", "monitor"]) {
            if let Some(st) = c.try_wait()? {
                anyhow::bail!("the raw {hop} hop exited ({st}) at cycle {k}");
            }
        }
        Ok(())
    }

    /// Why the chain went silent at cycle `k`: a hop that exited, by name, or else one that
    /// is stopped or hung.
    fn silent(&mut self, k: u64) -> anyhow::Error {
        match self.check(k) {
            Err(e) => e,
            Ok(()) => anyhow::anyhow!("the raw chain stopped answering at cycle {k} (a hop is stopped or hung)"),
        }
    }
}

/// The reply to cycle `k`, past any priming reply still queued; `None` after half a second
/// of silence or on a stop request.
fn reply_to(port: &RawPort<VERDICT, PLANT>, wait: RawWait, k: u64) -> anyhow::Result<Option<Stamp>> {
    while let Some(s) = port.recv_with(wait, Duration::from_millis(500))? {
        if s.cycle == k {
            return Ok(Some(s));
        }
    }
    Ok(None)
}

impl Drop for Hops {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// What starts a cycle of the raw chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// The absolute timer of `bench run --realtime`, busy-waiting `spin_us` before each deadline.
    Timer { spin_us: u64 },
    /// The reply to the cycle before, as `bench run --lockstep`.
    Lockstep,
}

/// Runs the raw chain for `duration_s` × `rate_hz` cycles with the stall probe beside it.
pub fn measure(
    run_id: &str,
    rate_hz: u32,
    duration_s: f64,
    cpu: Option<usize>,
    wait: RawWait,
    pace: Pace,
) -> anyhow::Result<Option<Floor>> {
    bus::stop_on_signals().context("SIGINT/SIGTERM handler")?;
    let b = BusConfig::for_run(run_id)?;
    anyhow::ensure!(
        bus::run_files(&b).is_empty(),
        "run {run_id}: its files already exist (another bench floor with this --run-id?)"
    );
    let r = Plan { run_id, rate_hz, duration_s, cpu, wait, pace }.run(&b);
    let _ = bus::cleanup_dead_nodes(&b);
    let _ = bus::remove_run_files(&b);
    r
}

/// What [`measure`] was asked for.
struct Plan<'a> {
    run_id: &'a str,
    rate_hz: u32,
    duration_s: f64,
    cpu: Option<usize>,
    wait: RawWait,
    pace: Pace,
}

impl Plan<'_> {
    /// Starts the hops, primes the chain, drives it and reports; `None` on a stop request
    /// before the first cycle. The caller removes the run's files whatever happens.
    fn run(&self, b: &BusConfig) -> anyhow::Result<Option<Floor>> {
        let node = raw_node(b)?;
        let port = RawPort::<VERDICT, PLANT>::open(&node, "raw/verdict", "raw/plant")?;
        let mut hops = Hops::spawn(self.run_id, self.cpu, self.wait)?;
        let side_cpu = crate::onlooker::off_chain_cpu(self.cpu);
        if let Some(c) = self.cpu {
            bus::pin_to_cpu(c)?;
        }
        let _ = rustix::thread::set_current_timer_slack(std::num::NonZeroU64::new(1));
        if !prime(&port, &mut hops)? {
            return Ok(None);
        }
        let period = 1_000_000_000 / u64::from(self.rate_hz);
        let probe = StallProbe::start(side_cpu, Duration::from_nanos(period), Duration::from_nanos(period));
        let n = (self.duration_s * f64::from(self.rate_hz)).round().max(1.0) as u64;
        let replies = Replies::new();
        let t0 = bus::monotonic_ns() + 5_000_000;
        let mut drive = Drive { port: &port, hops: &mut hops, wait: self.wait, pace: self.pace, t0, period, replies };
        let cycles = drive.cycles(n)?;
        drive.last_replies(cycles)?;
        let wall_s = bus::monotonic_ns().saturating_sub(t0) as f64 / 1e9;
        let Replies { hist, late, .. } = drive.replies;
        let vm = probe.finish().context("the stall probe failed")?;
        drop(hops);
        Ok(Some(Floor {
            rate_hz: self.rate_hz,
            wait: self.wait,
            lockstep: self.pace == Pace::Lockstep,
            cycles,
            cycles_per_s: if wall_s > 0.0 { cycles as f64 / wall_s } else { 0.0 },
            cpu: self.cpu,
            latency: bench_record::summary::latency_of(&hist),
            late_replies: late,
            vm,
        }))
    }
}

/// Primes until the whole chain answers (the hops open their ports as they start); false on
/// a stop request.
fn prime(port: &RawPort<VERDICT, PLANT>, hops: &mut Hops) -> anyhow::Result<bool> {
    let priming = Stamp { cycle: u64::MAX, plant_ns: 0, verdict_ns: 0 };
    for _ in 0..100 {
        hops.check(0)?;
        if bus::stop_requested() {
            return Ok(false);
        }
        port.send(priming)?;
        if port.recv(Duration::from_millis(100))?.is_some() {
            return Ok(true);
        }
    }
    anyhow::bail!("the raw chain's hops did not answer within 10 s")
}

/// The replies the raw chain has given.
struct Replies {
    /// Their monitor path, 1 ns to 60 s, as a run's.
    hist: Histogram<u64>,
    /// Cycles that started without the reply of the cycle before.
    late: u64,
    /// The last cycle replied to, and when a reply last came.
    last: Option<u64>,
    at_ns: u64,
}

impl Replies {
    fn new() -> Self {
        let hist = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("static bounds");
        Replies { hist, late: 0, last: None, at_ns: bus::monotonic_ns() }
    }

    /// Every reply, however late, carries both publish times.
    fn record(&mut self, s: Stamp) {
        self.hist.saturating_record(s.verdict_ns.saturating_sub(s.plant_ns).max(1));
    }
}

/// The primed chain as [`measure`] drives it, from cycle 0 at `t0` every `period` ns.
struct Drive<'a> {
    port: &'a RawPort<VERDICT, PLANT>,
    hops: &'a mut Hops,
    wait: RawWait,
    pace: Pace,
    t0: u64,
    period: u64,
    replies: Replies,
}

impl Drive<'_> {
    /// Sends up to `n` cycles, each on its pace; returns how many went out (fewer on a stop
    /// request).
    fn cycles(&mut self, n: u64) -> anyhow::Result<u64> {
        let mut cycles = 0;
        if self.pace == Pace::Lockstep {
            bus::sleep_until(self.t0, 0);
        }
        for k in 0..n {
            if bus::stop_requested() {
                break;
            }
            if let Pace::Timer { spin_us } = self.pace {
                self.on_timer(k, spin_us)?;
            }
            self.port.send(Stamp { cycle: k, plant_ns: bus::monotonic_ns(), verdict_ns: 0 })?;
            cycles += 1;
            if self.pace == Pace::Lockstep {
                self.await_reply(k)?;
            }
            if k % 256 == 0 {
                self.hops.check(k)?;
            }
        }
        Ok(cycles)
    }

    /// Sleeps to cycle `k`'s deadline and takes the replies come since.
    fn on_timer(&mut self, k: u64, spin_us: u64) -> anyhow::Result<()> {
        bus::sleep_until(self.t0 + k * self.period, spin_us * 1000);
        let replies = &mut self.replies;
        // The priming's replies do not count.
        self.port.drain(|s| {
            if s.cycle < k {
                replies.record(s);
                replies.last = Some(s.cycle);
                replies.at_ns = bus::monotonic_ns();
            }
        })?;
        if k > 0 && replies.last != Some(k - 1) {
            replies.late += 1;
            // A stalled VM costs milliseconds; a tenth of a second without any reply is a
            // stopped or hung hop.
            if bus::monotonic_ns().saturating_sub(replies.at_ns) > 100_000_000 {
                return Err(self.hops.silent(k));
            }
        }
        Ok(())
    }

    /// Lockstep: the reply to cycle `k` before the next goes out.
    fn await_reply(&mut self, k: u64) -> anyhow::Result<()> {
        match reply_to(self.port, self.wait, k)? {
            Some(s) => {
                self.replies.record(s);
                self.replies.last = Some(k);
            }
            None if bus::stop_requested() => {}
            None => return Err(self.hops.silent(k)),
        }
        Ok(())
    }

    /// The replies still on their way after the last of `cycles` went out.
    fn last_replies(&mut self, cycles: u64) -> anyhow::Result<()> {
        while self.replies.last.map_or(0, |c| c + 1) < cycles
            && let Some(s) = self.port.recv(Duration::from_millis(100))?
        {
            if s.cycle < cycles {
                self.replies.record(s);
                self.replies.last = Some(s.cycle);
            }
        }
        Ok(())
    }
}
