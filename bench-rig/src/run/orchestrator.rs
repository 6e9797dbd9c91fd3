//! `bench run`: the orchestrator. It re-executes this binary once per role, records every
//! sample to MCAP, pairs plant sample k with verdict k for the summary and the monitor-path
//! latency, and shuts everything down on the scenario's end, Ctrl-C or a dead role.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use hdrhistogram::Histogram;
use hil_harness::Scenario;
use hil_harness::bus::{self, BusConfig, RoleNode};
use hil_harness::wire::{
    DisturbanceEstimate, EscCommand, EscTelemetry, FaultCommand, PlantSample, Role, SafetyVerdict, verdict_reason,
};
use sim_plant::closed_loop::{Summariser, TracePoint, contact_of};
use sim_plant::plant::Contact;

use crate::exit::CliError;
use crate::registry::{RunEntry, register, registry_dir};
use crate::roles::Clock;
use crate::run::console::Console;
use crate::run::floor::StallProbe;
use crate::run::summary::RunSummary;
use bench_record::record::{Recorder, RunInfo};
use bench_record::summary::{Latency, latency_of};
use bench_record::time::timestamp;

/// The built-in default scenario (the README's main job).
pub const DEFAULT_SCENARIO: &str = "hexa-rotor2-fail";

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Scenario TOML, or the name of a shipped scenario; default: hexa-rotor2-fail.
    pub scenario: Option<String>,
    /// Plant waits for verdict k before step k + 1 (deterministic; the default).
    #[arg(long, conflicts_with = "realtime")]
    pub lockstep: bool,
    /// Plant steps on an absolute timer at the scenario rate and flies the latest verdict.
    #[arg(long)]
    pub realtime: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Run folder; default runs/<timestamp>-<scenario>/.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Wait strategy of the roles: block, yield, spin, spin-then-block:<µs> or paced:<µs>.
    /// Default: yield (the chain's core never idles: the best of block, yield and paced at
    /// 1 kHz and in lockstep, README "Wait strategy"); block for a scenario with `[can]` and with
    /// `--rt-priority`.
    #[arg(long, value_parser = crate::roles::parse_wait)]
    pub wait: Option<bus::WaitStrategy>,
    /// CPU for all roles ("none" to leave placement to the kernel). Default: the last CPU,
    /// so the chain's wake-ups stay on one core (see README, Performance).
    #[arg(long)]
    pub cpu: Option<String>,
    #[arg(long, value_parser = ["pinv", "qp"])]
    pub allocation: Option<String>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override the scenario's plant rate, Hz (real-time runs at 1–4 kHz).
    #[arg(long)]
    pub rate_hz: Option<u32>,
    /// Override the scenario's duration, s.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Run id (1–20 letters or digits); default: a fresh one.
    #[arg(long, value_parser = crate::cli::args::parse_run_id)]
    pub run_id: Option<String>,
    /// Run plant, observer and monitor under SCHED_FIFO at this priority (1–99), as
    /// `chrt -f` would. Needs root or CAP_SYS_NICE (or an rtprio limit); with --wait block
    /// only (its default then), since a FIFO poller would starve the rest of its core.
    #[arg(long, value_name = "PRIO", value_parser = clap::value_parser!(u8).range(1..=99))]
    pub rt_priority: Option<u8>,
    /// Serve the run to the Foxglove app over WebSocket (`bench foxglove`) on ADDR
    /// (default 127.0.0.1:8765, loopback only; 0.0.0.0:8765 opens it to the network).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::live::foxglove::DEFAULT_LISTEN)]
    pub foxglove: Option<String>,
    /// Put the run on Zenoh (`bench gateway`), listening on ENDPOINT (default
    /// tcp/127.0.0.1:7447, loopback only; tcp/0.0.0.0:7447 opens it to the network).
    #[arg(long, value_name = "ENDPOINT", num_args = 0..=1, default_missing_value = crate::net::DEFAULT_LISTEN)]
    pub zenoh: Option<String>,
    /// With --zenoh: the rig name in every key (default: this host's name).
    #[arg(long, requires = "zenoh")]
    pub rig: Option<String>,
    /// With --zenoh: a Zenoh JSON5 config file for the gateway (TLS, users, access control).
    #[arg(long, value_name = "FILE", requires = "zenoh")]
    pub zenoh_config: Option<PathBuf>,
    /// A role that makes no progress this long is hung: the run stops and exits 1.
    /// Default: 100 ms in real time, 1000 ms in lockstep.
    #[arg(long, value_name = "MS", value_parser = clap::value_parser!(u64).range(1..=600_000))]
    pub hang_ms: Option<u64>,
    /// Show the live console (`bench watch`) in this terminal once the roles are up; the
    /// usual summary follows when it is closed. Needs a terminal.
    #[arg(long)]
    pub watch: bool,
}

/// The roles' wait strategy: `--wait`, or yield (the chain's core stays busy, so no wake-up
/// from an idle vCPU sits on the monitor path; README "Wait strategy"). Block with `[can]`
/// (the bridge and esc-sim share the chain's core and wait on their sockets; pollers beside
/// them were not measured) and with `--rt-priority` (a SCHED_FIFO poller starves its core).
fn wait_of(args: &RunArgs, s: &Scenario) -> bus::WaitStrategy {
    let block = s.can.is_some() || args.rt_priority.is_some();
    args.wait.unwrap_or(if block { bus::WaitStrategy::Block } else { bus::WaitStrategy::Yield })
}

/// The chain's CPU from `--cpu`: the last by default, `none` for the kernel's choice. Ask
/// before pinning: the count is of the CPUs this thread may use.
pub fn chain_cpu(arg: Option<&str>) -> Result<Option<usize>, String> {
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    match arg {
        None => Ok(Some(n - 1)),
        Some("none") => Ok(None),
        Some(c) => match c.parse::<usize>() {
            Ok(c) if c < n => Ok(Some(c)),
            Ok(c) => Err(format!("--cpu {c}: this machine has CPUs 0–{}", n - 1)),
            Err(_) => Err(format!("--cpu `{c}`: a CPU number or none")),
        },
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
enum Ending {
    Completed,
    /// SIGINT or SIGTERM to the orchestrator: exit 130.
    Interrupted(String),
    /// A role died, hung or left early: exit 1.
    Failed(String),
}

impl Ending {
    fn describe(&self) -> String {
        match self {
            Ending::Completed => "completed".into(),
            Ending::Interrupted(m) | Ending::Failed(m) => m.clone(),
        }
    }
}

/// A shipped scenario by name, or a path.
pub fn resolve_scenario(arg: Option<&str>) -> anyhow::Result<PathBuf> {
    let name = arg.unwrap_or(DEFAULT_SCENARIO);
    let p = PathBuf::from(name);
    if p.exists() || name.ends_with(".toml") || name.contains('/') {
        return Ok(p);
    }
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios").join(format!("{name}.toml"));
    let cwd = Path::new("configs/scenarios").join(format!("{name}.toml"));
    for c in [cwd, shipped] {
        if c.exists() {
            return Ok(c);
        }
    }
    bail!("no scenario `{name}`: give a TOML path or the name of a file in configs/scenarios/")
}

const ROLES: [Role; 4] = [Role::Plant, Role::Observer, Role::Monitor, Role::FaultInjector];
/// The monitor path: the roles `--rt-priority` applies to.
const CHAIN: [Role; 3] = [Role::Plant, Role::Observer, Role::Monitor];

/// Samples each recorder tap holds; a full tap blocks its publisher.
const TAP_BUFFER: usize = 1024;

/// The supervisor's pause after a pass that took `drained` samples (the most of any tap)
/// `elapsed` after the pass before. It polls rather than block on a listener, so as not to
/// add wake-ups to the chain; each pass costs a dozen system calls, which a one-CPU UML
/// guest traps one by one (every 0.5 ms, that was 44 % of its CPU in a 250-Hz CAN run). So
/// it paces itself to take about a sixteenth of a tap per pass, within [0.5, 5] ms: 5 ms
/// holds 20 cycles at 4 kHz, and a tap holds 1,024.
fn poll_pause(drained: usize, elapsed: Duration, last: Duration) -> Duration {
    const MIN: Duration = Duration::from_micros(500);
    const MAX: Duration = Duration::from_millis(5);
    let target = (TAP_BUFFER / 16) as u32;
    let pause = if drained == 0 { last * 2 } else { elapsed * target / drained.min(1 << 20) as u32 };
    pause.clamp(MIN, MAX)
}

struct RoleProc {
    role: Role,
    child: Child,
    status: Option<ExitStatus>,
    /// Since when /proc says the process is stopped (SIGSTOP, a debugger).
    stopped_since: Option<Instant>,
}

/// A process that only watches the run (the Foxglove server): it reads the live tap, so it
/// cannot slow the run, and its death or stall does not stop the run either; it is named
/// on stderr, and stopped with the run.
struct Onlooker {
    name: &'static str,
    child: Child,
    status: Option<ExitStatus>,
    stopped_noted: bool,
    last_check: Instant,
}

impl Onlooker {
    /// Starts `c` as an onlooker: its stdout goes to our stderr, so `--json` stays JSON.
    fn spawn(name: &'static str, mut c: Command) -> anyhow::Result<Self> {
        use std::os::fd::AsFd;
        let err = std::io::stderr().as_fd().try_clone_to_owned().context("duplicating stderr")?;
        c.stdin(Stdio::null())
            .stdout(Stdio::from(err))
            .env(crate::roles::PARENT_PID_ENV, std::process::id().to_string());
        let child = c.spawn().with_context(|| format!("starting {name}"))?;
        Ok(Onlooker { name, child, status: None, stopped_noted: false, last_check: Instant::now() })
    }

    /// Notes once that it exited or is stopped; the run goes on either way.
    fn check(&mut self) {
        if self.status.is_some() || self.last_check.elapsed() < Duration::from_millis(100) {
            return;
        }
        self.last_check = Instant::now();
        if let Ok(Some(st)) = self.child.try_wait() {
            eprintln!("{} (pid {}) exited ({}); the run goes on without it", self.name, self.child.id(), describe(&st));
            self.status = Some(st);
        } else if is_stopped(self.child.id()) && !self.stopped_noted {
            eprintln!("{} (pid {}) is stopped (SIGSTOP); the run goes on without it", self.name, self.child.id());
            self.stopped_noted = true;
        }
    }

    /// SIGTERM (and SIGCONT, should it be stopped), then SIGKILL after a grace.
    fn stop(&mut self) {
        if self.status.is_some() {
            return;
        }
        ask_to_stop(self.child.id());
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(2) {
            if let Ok(Some(st)) = self.child.try_wait() {
                self.status = Some(st);
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        self.status = self.child.wait().ok();
    }
}

/// True when /proc/PID/stat says the process is stopped (state T or t).
pub(crate) fn is_stopped(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| s.rsplit_once(')').map(|(_, rest)| rest.trim_start().starts_with(['T', 't'])))
        .unwrap_or(false)
}

pub(crate) fn describe(status: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "unknown status".into(),
    }
}

/// Reaps the roles that have exited; returns the first one that failed, described.
fn reap_exited(procs: &mut [RoleProc]) -> std::io::Result<Option<String>> {
    Ok(reap(procs)?
        .into_iter()
        .find_map(|(role, st)| (!st.success()).then(|| format!("role {role} died ({})", describe(&st)))))
}

/// Reaps the roles that have exited since the last call, with their status.
fn reap(procs: &mut [RoleProc]) -> std::io::Result<Vec<(Role, ExitStatus)>> {
    let mut exited = Vec::new();
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        if let Some(st) = p.child.try_wait()? {
            p.status = Some(st);
            exited.push((p.role, st));
        }
    }
    Ok(exited)
}

/// Polls until every role has exited or `within` has passed; returns the first failure seen.
fn wait_all_exit(procs: &mut [RoleProc], within: Duration) -> std::io::Result<Option<String>> {
    let start = Instant::now();
    let mut failed = None;
    while procs.iter().any(|p| p.status.is_none()) && start.elapsed() < within {
        failed = failed.or(reap_exited(procs)?);
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(failed)
}

/// SIGTERM, then SIGCONT: a stopped (hung) process acts on SIGTERM only once it runs again.
fn ask_to_stop(pid: u32) {
    if let Some(pid) = rustix::process::Pid::from_raw(pid as i32) {
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::CONT);
    }
}

fn terminate(procs: &mut [RoleProc]) {
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        ask_to_stop(p.child.id());
    }
    // Roles honour SIGTERM at once; the grace covers the bridge's zero-throttle hold.
    let _ = wait_all_exit(procs, Duration::from_secs(5));
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        let _ = p.child.kill();
        p.status = p.child.wait().ok();
    }
}

/// SIGINT and SIGTERM, held back from `bench run`'s start until its node's stop handler is in
/// place: one in between (a campaign killed as this run starts, a quick Ctrl-C) would end the
/// process by default with the run's files half made. Held, it is taken when released.
fn stop_signals() -> nix::sys::signal::SigSet {
    let mut s = nix::sys::signal::SigSet::empty();
    s.add(nix::sys::signal::Signal::SIGINT);
    s.add(nix::sys::signal::Signal::SIGTERM);
    s
}

fn hold_stop_signals(hold: bool) -> anyhow::Result<()> {
    use nix::sys::signal::{SigmaskHow, pthread_sigmask};
    let how = if hold { SigmaskHow::SIG_BLOCK } else { SigmaskHow::SIG_UNBLOCK };
    pthread_sigmask(how, Some(&stop_signals()), None).context("SIGINT/SIGTERM mask")
}

pub fn run(args: &RunArgs) -> Result<ExitCode, CliError> {
    hold_stop_signals(true)?;
    // Started by `bench campaign --engine run`: dies with it (SIGTERM stops the run).
    if std::env::var_os(crate::roles::PARENT_PID_ENV).is_some() {
        crate::roles::die_with_parent(Role::Orchestrator)?;
    }
    if args.watch {
        crate::live::watch::require_tty("bench run --watch")?;
    }
    let path = resolve_scenario(args.scenario.as_deref()).map_err(CliError::usage)?;
    let mut scenario = Scenario::load(&path).map_err(|e| CliError::usage(e.into()))?;
    crate::cli::args::apply_overrides(&mut scenario, args.allocation.as_deref(), args.seed);
    if let Some(r) = args.rate_hz {
        if !(250..=10_000).contains(&r) {
            return Err(CliError::usage(anyhow::anyhow!("--rate-hz {r} outside 250..=10000")));
        }
        scenario.rate_hz = r;
    }
    if let Some(d) = args.duration_s {
        hil_harness::config::scenario::check_length(d, scenario.rate_hz)
            .map_err(|e| CliError::usage(anyhow::anyhow!("--duration-s {e}")))?;
        scenario.duration_s = d;
    }
    if args.rate_hz.is_some() {
        hil_harness::config::scenario::check_length(scenario.duration_s, scenario.rate_hz)
            .map_err(|e| CliError::usage(anyhow::anyhow!("--rate-hz with duration_s {e}")))?;
    }
    let clock = if args.realtime { Clock::Realtime } else { Clock::Lockstep };
    if let Some(prio) = args.rt_priority {
        if wait_of(args, &scenario) != bus::WaitStrategy::Block {
            return Err(CliError::usage(anyhow::anyhow!(
                "--rt-priority needs --wait block: a SCHED_FIFO role that polls keeps every other process off its core (the fault injector there)"
            )));
        }
        // Fail before any role starts, not in the middle of the start-up.
        crate::roles::check_realtime_priority(prio)?;
    }
    if let Some(can) = &scenario.can {
        // A missing or down interface is bad input: say so before any role starts.
        crate::can::io::check_interface(&can.iface)
            .map_err(|e| CliError::usage(anyhow::anyhow!("{}: [can] iface: {e}", path.display())))?;
    }
    if let Some(addr) = &args.foxglove {
        let a = crate::live::foxglove::parse_listen(addr)
            .map_err(|e| CliError::usage(anyhow::anyhow!("--foxglove {e}")))?;
        // Taken ports fail here, before any role starts, not in the onlooker later.
        std::net::TcpListener::bind(a)
            .map_err(|e| CliError::usage(anyhow::anyhow!("--foxglove {addr}: cannot listen there: {e}")))?;
    }
    if let Some(ep) = &args.zenoh {
        // Bad endpoints, rig names and config files fail here, before any role starts.
        if let Some(rig) = &args.rig {
            crate::net::check_rig(rig).map_err(CliError::usage)?;
        }
        crate::net::config(args.zenoh_config.as_deref(), std::slice::from_ref(ep), &[]).map_err(CliError::usage)?;
        if let Some(a) = ep.strip_prefix("tcp/").and_then(|a| a.parse::<std::net::SocketAddr>().ok()) {
            std::net::TcpListener::bind(a)
                .map_err(|e| CliError::usage(anyhow::anyhow!("--zenoh {ep}: cannot listen there: {e}")))?;
        }
    }
    let cpu = chain_cpu(args.cpu.as_deref()).map_err(|e| CliError::usage(anyhow::anyhow!(e)))?;
    let out =
        args.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(format!("{}-{}", timestamp(), scenario.name)));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create run folder {}", out.display()))?;
    let mut console = Console::Off;
    let (r, ending) = match orchestrate(args, &path, &scenario, clock, cpu, &out, &mut console) {
        Ok(v) => v,
        // A stop before the run began: the start-up was undone, nothing flew.
        Err(e) if bus::stop_requested() => {
            eprintln!("interrupted (SIGINT/SIGTERM) while starting: {}", crate::exit::error_line(&e));
            return Ok(ExitCode::from(130));
        }
        Err(e) => return Err(e.into()),
    };
    std::fs::write(out.join("summary.json"), serde_json::to_vec_pretty(&r).map_err(anyhow::Error::from)?)
        .with_context(|| format!("writing {}", out.join("summary.json").display()))?;
    // The console shows summary.json until the operator closes it; then ours follows.
    console.finish();
    let log = out.join("roles.log");
    if std::fs::metadata(&log).is_ok_and(|m| m.len() > 0) {
        eprintln!("the roles' messages while the console ran are in {}", log.display());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r).map_err(anyhow::Error::from)?);
    } else if ending == Ending::Completed {
        crate::run::summary::print_summary(&r.summary);
        print_timing(&r, &out);
    }
    match ending {
        Ending::Completed => Ok(if r.summary.passed() { ExitCode::SUCCESS } else { ExitCode::from(1) }),
        Ending::Interrupted(m) => {
            eprintln!("{m}; summary in {}", out.join("summary.json").display());
            Ok(ExitCode::from(130))
        }
        Ending::Failed(m) => {
            Err(anyhow::anyhow!("{m}; stopping the run (summary in {})", out.join("summary.json").display()).into())
        }
    }
}

fn print_timing(r: &RunSummary, out: &Path) {
    let l = &r.latency;
    println!(
        "monitor path (verdict k − plant sample k): p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs over {} cycles",
        l.p50_us, l.p99_us, l.p999_us, l.max_us, l.samples
    );
    println!(
        "{:?}, --wait {}: {:.0} cycles/s, {:.1}× real time, wall {:.2} s",
        r.clock, r.wait, r.cycles_per_s, r.realtime_factor, r.wall_s
    );
    if let Some(t) = r.plant_timing.as_ref().filter(|t| t.clock == Some(Clock::Realtime)) {
        println!(
            "real time at {} Hz: {} late verdicts, {} deadline misses, wake-up jitter p50 {} µs, p99 {} µs, max {} µs",
            t.rate_hz, t.late_verdicts, t.deadline_misses, t.jitter_us_p50, t.jitter_us_p99, t.jitter_us_max
        );
    }
    if let Some(v) = &r.vm_floor {
        println!("{}", v.line());
    }
    println!("run folder: {}", out.display());
}

fn orchestrate(
    args: &RunArgs,
    path: &Path,
    s: &Scenario,
    clock: Clock,
    cpu: Option<usize>,
    out: &Path,
    console: &mut Console,
) -> anyhow::Result<(RunSummary, Ending)> {
    // The recorder's bursts (and onlookers' extra work beside it) stay off the chain's CPU.
    let side_cpu = crate::onlooker::keep_off_cpu(cpu);
    // Runs killed with -9 leave their shm behind; each run has its own prefix, so they never
    // collide, and this removes what they left.
    for gone in bus::sweep_dead_runs(bus::DEFAULT_ROOT).unwrap_or_default() {
        tracing::info!(run = gone, "removed resources of a dead run");
    }
    let run_id = args.run_id.clone().unwrap_or_else(|| BusConfig::new_run_id("run"));
    let b = BusConfig::for_run(&run_id)?;
    // Dead runs were swept above: a file with this run's prefix now is another run's or
    // someone else's (pre-created to hijack it). Never adopt it.
    if let Some(f) = bus::run_files(&b).first() {
        bail!(
            "run {run_id}: {} already exists (owner uid {}); refusing to join files this run did not create \
             (another bench with this --run-id, or a file planted there)",
            f.display(),
            std::fs::symlink_metadata(f)
                .map_or_else(|_| "?".into(), |m| std::os::unix::fs::MetadataExt::uid(&m).to_string())
        );
    }
    let node = RoleNode::create(&b, Role::Orchestrator)?;
    // The stop handler exists with the node; a signal held since the start is taken now.
    hold_stop_signals(false)?;
    bus::restrict_run_files(&b)?;
    let control = node.control()?;
    // Subscribers first: every role waits for them before it reports ready.
    let taps = Taps {
        plant: node.tap(TAP_BUFFER)?,
        estimate: node.tap(TAP_BUFFER)?,
        verdict: node.tap(TAP_BUFFER)?,
        fault: node.tap(TAP_BUFFER)?,
        esc: match s.can {
            Some(_) => Some((node.tap(TAP_BUFFER)?, node.tap(TAP_BUFFER)?)),
            None => None,
        },
    };
    let clock_arg = match clock {
        Clock::Lockstep => "lockstep",
        Clock::Realtime => "realtime",
    };
    // The run starts here: the recording's log times count from now.
    let info = RunInfo::now(&run_id, clock_arg, s);
    let mut recorder = Recorder::create(&out.join("run.mcap"), s, &info)?;
    let mut live = Live::create(&node)?;

    let exe = std::env::current_exe().context("cannot find the bench executable to start the roles")?;
    let scenario_abs = std::fs::canonicalize(path).with_context(|| format!("{}", path.display()))?;
    let mut roles = ROLES.to_vec();
    if let Some(can) = &s.can {
        if can.esc_sim.is_some() {
            roles.push(Role::EscSim);
        }
        roles.push(Role::CanBridge);
    }
    // The console draws on this terminal: the roles' messages go to a file meanwhile.
    let role_log = match args.watch {
        true => Some(std::fs::File::create(out.join("roles.log")).context("creating roles.log")?),
        false => None,
    };
    if args.watch {
        *console = Console::pending(&exe, &run_id);
    }
    let mut procs = Vec::new();
    for &role in &roles {
        let mut c = Command::new(&exe);
        c.arg(role.as_str())
            .arg("--scenario")
            .arg(&scenario_abs)
            .arg("--run")
            .arg(&run_id)
            .arg("--clock")
            .arg(clock_arg);
        // esc-sim takes only the clock, CPU and rate; every other role the whole set.
        if role != Role::EscSim {
            c.arg("--wait")
                .arg(wait_of(args, s).to_string())
                .arg("--out")
                .arg(out)
                .arg("--seed")
                .arg(s.seed.to_string());
            if let Some(a) = &args.allocation {
                c.arg("--allocation").arg(a);
            }
            if let Some(d) = args.duration_s {
                c.arg("--duration-s").arg(d.to_string());
            }
            if let Some(p) = args.rt_priority.filter(|_| CHAIN.contains(&role)) {
                c.arg("--rt-priority").arg(p.to_string());
            }
        }
        if let Some(cpu) = cpu {
            c.arg("--cpu").arg(cpu.to_string());
        }
        if let Some(r) = args.rate_hz {
            c.arg("--rate-hz").arg(r.to_string());
        }
        c.stdin(Stdio::null()).env(crate::roles::PARENT_PID_ENV, std::process::id().to_string());
        if let Some(f) = &role_log {
            c.stderr(f.try_clone().context("roles.log")?);
        }
        let child = c.spawn().with_context(|| format!("starting role {role}"))?;
        procs.push(RoleProc { role, child, status: None, stopped_since: None });
    }
    let entry = RunEntry {
        run_id: run_id.clone(),
        pid: std::process::id(),
        scenario: s.name.clone(),
        scenario_path: scenario_abs.clone(),
        out: out.to_path_buf(),
        // The recording's start: live and recorded log times agree.
        started_utc_ns: info.time.start_utc_ns,
        n_rotors: s.airframe.n_rotors(),
        can: s.can.is_some(),
        chain_cpu: cpu,
        clock: Some(clock),
        rate_hz: s.rate_hz,
        cycles: s.cycles(),
        roles: procs.iter().map(|p| (p.role.as_str().to_string(), p.child.id())).collect(),
    };
    let reg = registry_dir();
    std::fs::create_dir_all(&reg).ok();
    let reg_file = reg.join(format!("{run_id}.json"));
    let mut entry = entry;
    register(&reg_file, &entry)?;
    // Onlookers find the run in the registry, then join its entry.
    let mut onlookers = Vec::new();
    if let Some(addr) = &args.foxglove {
        let mut c = Command::new(&exe);
        c.args(["foxglove", "--run", &run_id, "--listen", addr]);
        onlookers.push(Onlooker::spawn("foxglove", c)?);
    }
    if let Some(ep) = &args.zenoh {
        let mut c = Command::new(&exe);
        c.args(["gateway", "--run", &run_id, "--listen", ep]);
        if let Some(rig) = &args.rig {
            c.args(["--rig", rig]);
        }
        if let Some(f) = &args.zenoh_config {
            c.arg("--zenoh-config").arg(f);
        }
        onlookers.push(Onlooker::spawn("gateway", c)?);
    }
    if !onlookers.is_empty() {
        entry.roles.extend(onlookers.iter().map(|o| (o.name.to_string(), o.child.id())));
        register(&reg_file, &entry)?;
    }
    let hang = Duration::from_millis(args.hang_ms.unwrap_or(match clock {
        Clock::Realtime => 100,
        Clock::Lockstep => 1000,
    }));
    let mut capture = Capture { taps: &taps, rec: &mut recorder, live: &mut live };
    // The VM's own stalls over the run (from cycle 0, not the start-up), on another CPU: the
    // floor of its late verdicts.
    let period = Duration::from_nanos(s.dt_ns());
    let mut probe = None;
    let mut start_probe = || {
        if clock == Clock::Realtime {
            probe = Some(StallProbe::start(side_cpu, period, period));
        }
    };
    let result = supervise(
        s,
        clock,
        &roles,
        &control,
        &mut procs,
        &mut onlookers,
        &mut capture,
        hang,
        console,
        &mut start_probe,
    );
    let vm_floor = probe.and_then(StallProbe::finish);
    terminate(&mut procs);
    for o in &mut onlookers {
        o.stop();
    }
    console.run_over();
    let messages = recorder.finish();
    std::fs::remove_file(&reg_file).ok();
    drop((taps, control, live));
    drop(node);
    bus::cleanup_dead_nodes(&b).ok();
    if let Err(e) = remove_run_files_once_alone(&b) {
        tracing::warn!(error = %e, "shared memory of the run not fully removed");
    }
    let ((summariser, contact, invalid, latency, wall), ending) = result?;
    messages?;
    let cycles = summariser.cycles() as f64;
    let summary = summariser.finish(s, contact, invalid);
    let plant_timing = std::fs::read(out.join("plant-timing.json")).ok().and_then(|b| serde_json::from_slice(&b).ok());
    let ended = ending.describe();
    let r = RunSummary {
        summary,
        run_id,
        clock,
        wait: wait_of(args, s).to_string(),
        latency,
        wall_s: wall,
        cycles_per_s: cycles / wall,
        realtime_factor: cycles / wall / f64::from(s.rate_hz),
        plant_timing,
        vm_floor,
        ended,
    };
    Ok((r, ending))
}

/// Onlookers (a console) leave the bus once they see the run end: give them a moment
/// before removing the run's files, which is refused while any node is alive.
fn remove_run_files_once_alone(b: &BusConfig) -> Result<usize, bus::CleanupError> {
    let start = Instant::now();
    loop {
        match bus::remove_run_files(b) {
            Err(bus::CleanupError::RunStillAlive { .. }) if start.elapsed() < Duration::from_secs(2) => {
                std::thread::sleep(Duration::from_millis(20));
            }
            r => return r,
        }
    }
}

type Outcome = (Summariser, Contact, u64, Latency, f64);

/// Live copies of everything recorded, for onlookers ([`bus::LivePublisher`]).
struct Live {
    plant: bus::LivePublisher<PlantSample>,
    estimate: bus::LivePublisher<DisturbanceEstimate>,
    verdict: bus::LivePublisher<SafetyVerdict>,
    fault: bus::LivePublisher<FaultCommand>,
    esc_command: bus::LivePublisher<EscCommand>,
    esc_telemetry: bus::LivePublisher<EscTelemetry>,
}

impl Live {
    fn create(node: &RoleNode) -> Result<Self, bus::PortError> {
        Ok(Live {
            plant: bus::LivePublisher::create(node)?,
            estimate: bus::LivePublisher::create(node)?,
            verdict: bus::LivePublisher::create(node)?,
            fault: bus::LivePublisher::create(node)?,
            esc_command: bus::LivePublisher::create(node)?,
            esc_telemetry: bus::LivePublisher::create(node)?,
        })
    }
}

/// The orchestrator's taps, and where every tapped sample goes: the recording, then the
/// live tap.
struct Capture<'a> {
    taps: &'a Taps,
    rec: &'a mut Recorder,
    live: &'a mut Live,
}

impl Capture<'_> {
    fn plant(&mut self, s: &PlantSample) -> anyhow::Result<()> {
        self.rec.plant(s)?;
        Ok(self.live.plant.publish(s)?)
    }
    fn estimate(&mut self, s: &DisturbanceEstimate) -> anyhow::Result<()> {
        self.rec.estimate(s)?;
        Ok(self.live.estimate.publish(s)?)
    }
    fn verdict(&mut self, s: &SafetyVerdict) -> anyhow::Result<()> {
        self.rec.verdict(s)?;
        Ok(self.live.verdict.publish(s)?)
    }
    fn fault(&mut self, s: &FaultCommand) -> anyhow::Result<()> {
        self.rec.fault(s)?;
        Ok(self.live.fault.publish(s)?)
    }
    fn esc_command(&mut self, s: &EscCommand) -> anyhow::Result<()> {
        self.rec.esc_command(s)?;
        Ok(self.live.esc_command.publish(s)?)
    }
    fn esc_telemetry(&mut self, s: &EscTelemetry) -> anyhow::Result<()> {
        self.rec.esc_telemetry(s)?;
        Ok(self.live.esc_telemetry.publish(s)?)
    }
}

/// The orchestrator's subscriptions: everything it records.
struct Taps {
    plant: bus::TopicTap<PlantSample>,
    estimate: bus::TopicTap<DisturbanceEstimate>,
    verdict: bus::TopicTap<SafetyVerdict>,
    fault: bus::TopicTap<FaultCommand>,
    /// Runs with a `[can]` table: the plant's commands and the bridge's telemetry.
    esc: Option<(bus::TopicTap<EscCommand>, bus::TopicTap<EscTelemetry>)>,
}

impl Taps {
    fn attach(&self) -> Result<(), bus::RecvError> {
        self.plant.update_connections()?;
        self.estimate.update_connections()?;
        self.verdict.update_connections()?;
        self.fault.update_connections()?;
        if let Some((c, t)) = &self.esc {
            c.update_connections()?;
            t.update_connections()?;
        }
        Ok(())
    }
}

// Each part is orchestrate's, which tears them down in order after the loop.
#[allow(clippy::too_many_arguments)]
fn supervise(
    s: &Scenario,
    clock: Clock,
    roles: &[Role],
    control: &bus::ControlChannel,
    procs: &mut [RoleProc],
    onlookers: &mut [Onlooker],
    cap: &mut Capture,
    hang: Duration,
    console: &mut Console,
    on_start: &mut dyn FnMut(),
) -> anyhow::Result<(Outcome, Ending)> {
    let check_children = |procs: &mut [RoleProc]| -> anyhow::Result<()> {
        match reap_exited(procs)? {
            Some(failed) => bail!("{failed}; stopping the run"),
            None => Ok(()),
        }
    };
    control
        .wait_for_ready(roles, Duration::from_secs(30), || {
            check_children(procs).map_err(|e| bus::HandshakeError::Peer(format!("{e:#}")))
        })
        .context("starting the roles")?;
    // Every role's publishers exist now. Attached before the start, a full tap blocks its
    // publisher even if this process is held up before its first pass; unattached, lockstep
    // samples past the tap's 1,024 were dropped (a CI run lost 18,501 cycles so).
    cap.taps.attach()?;
    console.start();
    let n = s.cycles();
    control.broadcast_start(n)?;
    on_start();
    let start = Instant::now();

    let mut pending: VecDeque<PlantSample> = VecDeque::new();
    let mut verdicts: VecDeque<SafetyVerdict> = VecDeque::new();
    // Streamed: the orchestrator's memory does not grow with the run.
    let mut trace = Summariser::new(s);
    let mut contact = Contact::Airborne;
    let mut invalid = 0u64;
    let mut hist = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let mut done = false;
    // Progress of the chain: the last cycle seen from each role, and when anything last moved.
    let (mut plant_k, mut estimate_k, mut verdict_k) = (None::<u64>, None::<u64>, None::<u64>);
    let mut last_progress = Instant::now();
    let mut last_state_check = Instant::now();
    // The plant's last sample (or command) has been published: a clean exit is no longer early.
    let mut final_seen = false;
    // A clean exit seen before that: judged after one more drain of the taps, since the last
    // samples may have arrived between the drain and the reap.
    let mut early_exit: Option<String> = None;
    let (mut last_pass, mut pause) = (Instant::now(), Duration::ZERO);
    let ending = loop {
        // Samples taken from each tap this pass (faults are few).
        let mut drained = [0usize; 5];
        while let Some(p) = cap.taps.plant.try_recv()? {
            cap.plant(&p)?;
            plant_k = Some(p.header.cycle);
            final_seen |= p.header.is_final();
            pending.push_back(p);
            drained[0] += 1;
        }
        while let Some(e) = cap.taps.estimate.try_recv()? {
            cap.estimate(&e)?;
            estimate_k = Some(e.header.cycle);
            drained[1] += 1;
        }
        while let Some(f) = cap.taps.fault.try_recv()? {
            cap.fault(&f)?;
        }
        if let Some((cmd, tel)) = &cap.taps.esc {
            while let Some(c) = cmd.try_recv()? {
                cap.esc_command(&c)?;
                final_seen |= c.header.is_final();
                drained[2] += 1;
            }
            while let Some(t) = tel.try_recv()? {
                cap.esc_telemetry(&t)?;
                drained[3] += 1;
            }
        }
        while let Some(v) = cap.taps.verdict.try_recv()? {
            cap.verdict(&v)?;
            verdict_k = Some(v.header.cycle);
            verdicts.push_back(v);
            drained[4] += 1;
        }
        let most = drained.iter().copied().max().unwrap_or(0);
        let got = most > 0;
        // Pair plant sample k with verdict k; each stream is in cycle order.
        while let (Some(p), Some(v)) = (pending.front(), verdicts.front()) {
            match p.header.cycle.cmp(&v.header.cycle) {
                std::cmp::Ordering::Less => {
                    pending.pop_front();
                }
                std::cmp::Ordering::Greater => {
                    verdicts.pop_front();
                }
                std::cmp::Ordering::Equal => {
                    trace.push(&TracePoint::of(p, v));
                    contact = contact_of(p);
                    invalid += u64::from(v.reason != verdict_reason::OK);
                    hist.saturating_record(v.header.t_pub_ns.saturating_sub(p.header.t_pub_ns).max(1));
                    done |= v.header.is_final();
                    pending.pop_front();
                    verdicts.pop_front();
                }
            }
        }
        if done {
            break Ending::Completed;
        }
        if bus::stop_requested() {
            break Ending::Interrupted(format!("interrupted (SIGINT/SIGTERM) after {} cycles", trace.cycles()));
        }
        if let Some(e) = early_exit.take()
            && !final_seen
        {
            break Ending::Failed(e);
        }
        let cycle = plant_k.map_or(0, |k| k + 1);
        let mut failed = None;
        for (role, st) in reap(procs)? {
            if !st.success() {
                failed.get_or_insert(format!("role {role} died ({}) at cycle {cycle}", describe(&st)));
            } else if !final_seen {
                early_exit.get_or_insert(format!("role {role} exited early ({}) at cycle {cycle}", describe(&st)));
            }
        }
        if let Some(f) = failed {
            break Ending::Failed(f);
        }
        for o in onlookers.iter_mut() {
            o.check();
        }
        let now = Instant::now();
        if got || early_exit.is_some() {
            // A role that just left is judged next round, not taken for a hang of its peer.
            last_progress = now;
        }
        // A stopped process (SIGSTOP) is a hang whatever the chain does.
        if now - last_state_check >= Duration::from_millis(10) {
            last_state_check = now;
            console.poll();
            for p in procs.iter_mut().filter(|p| p.status.is_none()) {
                p.stopped_since = if is_stopped(p.child.id()) { p.stopped_since.or(Some(now)) } else { None };
            }
        }
        if let Some(p) = procs.iter().find(|p| p.stopped_since.is_some_and(|t| now - t >= hang)) {
            break Ending::Failed(format!(
                "role {} hung at cycle {cycle}: stopped (SIGSTOP) for {} ms",
                p.role,
                hang.as_millis()
            ));
        }
        // In real time the plant runs on; a role whose output falls a hang bound behind its
        // input hangs. In lockstep the plant waits, so a hang is the no-progress case below
        // (and a recorder that fell behind on one tap must not look like a lagging role).
        let lag = (hang.as_secs_f64() * f64::from(s.rate_hz)) as u64;
        let behind = |ahead: Option<u64>, own: Option<u64>| ahead.is_some_and(|a| a > own.map_or(0, |o| o + 1) + lag);
        let lagging = if clock == Clock::Lockstep {
            None
        } else if behind(plant_k, estimate_k) {
            Some(Role::Observer)
        } else if behind(estimate_k, verdict_k) {
            Some(Role::Monitor)
        } else {
            None
        };
        if let Some(role) = lagging.filter(|_| early_exit.is_none()) {
            break Ending::Failed(format!("role {role} hung at cycle {cycle}: {lag} cycles behind its input"));
        }
        if now - last_progress >= hang {
            // The chain is plant → observer → monitor → plant: the first role whose output
            // lags its input is the one that hangs.
            let role = if estimate_k < plant_k {
                Role::Observer
            } else if verdict_k < estimate_k {
                Role::Monitor
            } else {
                Role::Plant
            };
            break Ending::Failed(format!(
                "role {role} hung at cycle {cycle}: no progress for {} ms",
                hang.as_millis()
            ));
        }
        pause = poll_pause(most, now - last_pass, pause);
        last_pass = now;
        std::thread::sleep(pause);
    };
    let wall = start.elapsed().as_secs_f64();
    if ending != Ending::Completed {
        return Ok(((trace, contact, invalid, latency_of(&hist), wall), ending));
    }
    // The roles that have no last sample to go by (esc-sim) leave on STOP.
    control.broadcast_stop(u64::MAX, 0)?;
    // Let the roles exit on their own, then reap them.
    if let Some(failed) = wait_all_exit(procs, Duration::from_secs(5))? {
        return Ok((
            (trace, contact, invalid, latency_of(&hist), wall),
            Ending::Failed(format!("{failed} at the end of the run")),
        ));
    }
    Ok(((trace, contact, invalid, latency_of(&hist), wall), Ending::Completed))
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn the_supervisor_takes_a_sixteenth_of_a_tap_per_pass() {
        // Lockstep at 50,000 cycles/s: 50 samples in 1 ms, so 64 in 1.28 ms.
        assert_eq!(poll_pause(50, MS, MS / 2), Duration::from_micros(1280));
        // Faster than a tap's sixteenth every 0.5 ms: no shorter than 0.5 ms.
        assert_eq!(poll_pause(500, MS, MS), MS / 2);
        // Real time at 1 kHz: 5 samples in 5 ms would allow 64 ms; 5 ms at most.
        assert_eq!(poll_pause(5, 5 * MS, 5 * MS), 5 * MS);
        // Nothing came: twice as long each pass, up to 5 ms.
        assert_eq!(poll_pause(0, MS, Duration::ZERO), MS / 2);
        assert_eq!(poll_pause(0, MS, 2 * MS), 4 * MS);
        assert_eq!(poll_pause(0, MS, 4 * MS), 5 * MS);
    }
}
