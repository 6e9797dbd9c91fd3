//! `bench run`: the orchestrator. It re-executes this binary once per role, records every
//! sample to MCAP, pairs plant sample k with verdict k for the summary and the monitor-path
//! latency, and shuts everything down on the scenario's end, Ctrl-C or a dead role.
//! The role processes are in `spawn`, the taps in `capture`, the supervision loop in `supervise`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use hil_harness::Scenario;
use hil_harness::bus::{self, BusConfig, RoleNode};
use hil_harness::wire::Role;

use super::capture::{Capture, Live, Taps};
use super::spawn::{Launch, Onlooker, RoleProc, clock_arg, roles_of, terminate};
use super::supervise::{Ending, Outcome, Supervisor, interrupt_cause};
use crate::exit::CliError;
use crate::registry::{RunEntry, register, registry_dir};
use crate::roles::Clock;
use crate::run::console::Console;
use crate::run::floor::{StallProbe, StallReport};
use crate::run::summary::RunSummary;
use bench_record::record::{Recorder, RunInfo};
use bench_record::time::timestamp;

// The console reads role states the same way.
pub(crate) use super::spawn::{describe, is_stopped};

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
    /// Run folder; default runs/<timestamp>-<scenario>/. One that holds a run is refused.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Run in an --out folder that holds a run: its files are first renamed to
    /// <name>.<UTC time>.old (nothing is deleted or overwritten).
    #[arg(long, requires = "out")]
    pub overwrite: bool,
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
    #[arg(long, value_parser = ["pinv", "qp", "pinv-qp"])]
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
    #[arg(long, value_parser = hil_harness::bus::parse_run_id)]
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

/// The stop signals (SIGINT, SIGTERM, SIGHUP, SIGQUIT), held back from `bench run`'s start
/// until its node's stop handler is in place: one in between (a campaign killed as this run
/// starts, a quick Ctrl-C) would end the process by default with the run's files half made.
/// Held, it is taken when released.
fn stop_signals() -> nix::sys::signal::SigSet {
    let mut s = nix::sys::signal::SigSet::empty();
    for sig in bus::STOP_SIGNALS.iter().filter_map(|&(n, _)| nix::sys::signal::Signal::try_from(n).ok()) {
        s.add(sig);
    }
    s
}

fn hold_stop_signals(hold: bool) -> anyhow::Result<()> {
    use nix::sys::signal::{SigmaskHow, pthread_sigmask};
    let how = if hold { SigmaskHow::SIG_BLOCK } else { SigmaskHow::SIG_UNBLOCK };
    pthread_sigmask(how, Some(&stop_signals()), None).context("stop signal mask")
}

pub fn run(args: &RunArgs) -> Result<ExitCode, CliError> {
    hold_stop_signals(true)?;
    // Started by `bench campaign --engine run`: dies with it (SIGTERM stops the run).
    if std::env::var_os(hil_harness::bus::PARENT_PID_ENV).is_some() {
        hil_harness::bus::die_with_parent(Role::Orchestrator).map_err(anyhow::Error::from)?;
    }
    if args.watch {
        crate::live::watch::require_tty("bench run --watch")?;
    }
    let (path, scenario) = load_scenario(args)?;
    let clock = if args.realtime { Clock::Realtime } else { Clock::Lockstep };
    check_chain(args, &path, &scenario)?;
    check_listeners(args)?;
    // Before anything is made there: a root someone else made or loosened is not used.
    bus::secure_root(bus::DEFAULT_ROOT).map_err(|e| CliError::usage(e.into()))?;
    let cpu = chain_cpu(args.cpu.as_deref()).map_err(|e| CliError::usage(anyhow::anyhow!(e)))?;
    let default = || PathBuf::from("runs").join(format!("{}-{}", timestamp(), scenario.name));
    // Held to the end: `bench recover` refuses a folder whose lock is held.
    let (out, _lock) = run_folder(args.out.as_deref(), default, args.overwrite)?;
    check_room(&out, &scenario)?;
    // Taken now, so a disk that fills during the run still has room for it.
    let summary_file = bench_record::folder::Reserved::new(&out.join("summary.json"), SUMMARY_ROOM)
        .map_err(|e| CliError::usage(e.context("no room for the run's summary")))?;
    let mut console = Console::Off;
    let (r, ending) = match orchestrate(args, &path, &scenario, clock, cpu, &out, &mut console) {
        Ok(v) => v,
        // A stop before the run began: the start-up was undone, nothing flew.
        Err(e) if bus::stop_requested() => {
            eprintln!("interrupted ({}) while starting: {}", interrupt_cause(), crate::exit::error_line(&e));
            return Ok(ExitCode::from(130));
        }
        Err(e) => return Err(e.into()),
    };
    report(args, &r, ending, (&out, summary_file), &mut console)
}

/// Room taken for summary.json at the start (a summary is a few KiB).
const SUMMARY_ROOM: u64 = 256 << 10;

/// Room for the run, checked before anything is made: its recording on the folder's disk and
/// its shared memory in /dev/shm (exit 2 without; a warning where the size is a guess).
fn check_room(out: &Path, s: &Scenario) -> Result<(), CliError> {
    match bench_record::room::check_run(out, s) {
        Ok(Some(warning)) => eprintln!("warning: {warning}"),
        Ok(None) => {}
        Err(e) => return Err(CliError::usage(e.into())),
    }
    bus::check_shm_room(bus::expected_shm_bytes(s.can.is_some())).map_err(|e| CliError::usage(e.into()))?;
    Ok(())
}

/// The run folder, created and locked for this run (the lock goes with the handle): `out`, or
/// a fresh `default()` (`-2`, `-3`, … appended while one holds a run). An `out` that holds a
/// run is refused (exit 2) unless `overwrite`, which first moves its files aside under a
/// dated name (`bench_record::folder`); one a live run holds is refused either way.
pub fn run_folder(
    out: Option<&Path>,
    default: impl Fn() -> PathBuf,
    overwrite: bool,
) -> Result<(PathBuf, std::fs::File), CliError> {
    use bench_record::folder;
    let dir = match out {
        Some(d) => d.to_owned(),
        None => {
            let base = default();
            let mut names =
                (1..1000).map(|n| if n == 1 { base.clone() } else { PathBuf::from(format!("{}-{n}", base.display())) });
            names.find(|d| folder::holds_run(d).is_none()).unwrap_or(base)
        }
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create run folder {}", dir.display()))?;
    // Before any shared memory exists: a run that cannot record never starts.
    folder::check_writable(&dir)
        .map_err(|e| CliError::usage(anyhow::anyhow!("run folder {}: cannot write there: {e}", dir.display())))?;
    let lock = folder::lock(&dir).map_err(|e| CliError::usage(e.context(format!("--out {}", dir.display()))))?;
    let Some(held) = folder::holds_run(&dir) else { return Ok((dir, lock)) };
    if !overwrite {
        let name = held.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        return Err(CliError::usage(anyhow::anyhow!(
            "--out {}: the folder already holds a run ({name}); give a new folder, or --overwrite to keep its files under a dated name",
            dir.display()
        )));
    }
    let stamp = bench_record::time::utc_file_stamp(bench_record::time::utc_now_ns());
    let moved = folder::move_aside(&dir, &stamp).with_context(|| format!("--overwrite {}", dir.display()))?;
    let names: Vec<String> =
        moved.iter().filter_map(|(_, to)| to.file_name().map(|n| n.to_string_lossy().into_owned())).collect();
    eprintln!("--overwrite: the earlier run's files in {} are now {}", dir.display(), names.join(", "));
    Ok((dir, lock))
}

/// The scenario `bench run` names, with its overrides applied and checked.
fn load_scenario(args: &RunArgs) -> Result<(PathBuf, Scenario), CliError> {
    let path = resolve_scenario(args.scenario.as_deref()).map_err(CliError::usage)?;
    let mut scenario = Scenario::load(&path).map_err(|e| CliError::usage(e.into()))?;
    crate::exit::warn_config(&scenario.warnings);
    scenario.apply_overrides(args.allocation.as_deref(), args.seed);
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
    Ok((path, scenario))
}

/// `--rt-priority` and the `[can]` interface, checked before any role starts rather than in
/// the middle of the start-up.
fn check_chain(args: &RunArgs, path: &Path, scenario: &Scenario) -> Result<(), CliError> {
    if let Some(prio) = args.rt_priority {
        if wait_of(args, scenario) != bus::WaitStrategy::Block {
            return Err(CliError::usage(anyhow::anyhow!(
                "--rt-priority needs --wait block: a SCHED_FIFO role that polls keeps every other process off its core (the fault injector there)"
            )));
        }
        crate::roles::check_realtime_priority(prio)?;
    }
    if let Some(can) = &scenario.can {
        // A missing or down interface is bad input: say so before any role starts.
        crate::can::io::check_interface(&can.iface)
            .map_err(|e| CliError::usage(anyhow::anyhow!("{}: [can] iface: {e}", path.display())))?;
    }
    Ok(())
}

/// The onlookers' addresses, checked before any role starts, not in the onlooker later.
fn check_listeners(args: &RunArgs) -> Result<(), CliError> {
    if let Some(addr) = &args.foxglove {
        let a = crate::live::foxglove::parse_listen(addr)
            .map_err(|e| CliError::usage(anyhow::anyhow!("--foxglove {e}")))?;
        // Taken ports fail here.
        std::net::TcpListener::bind(a)
            .map_err(|e| CliError::usage(anyhow::anyhow!("--foxglove {addr}: cannot listen there: {e}")))?;
    }
    if let Some(ep) = &args.zenoh {
        // Bad endpoints, rig names and config files fail here too.
        if let Some(rig) = &args.rig {
            crate::net::check_rig(rig).map_err(CliError::usage)?;
        }
        crate::net::config(args.zenoh_config.as_deref(), std::slice::from_ref(ep), &[]).map_err(CliError::usage)?;
        if let Some(a) = ep.strip_prefix("tcp/").and_then(|a| a.parse::<std::net::SocketAddr>().ok()) {
            std::net::TcpListener::bind(a)
                .map_err(|e| CliError::usage(anyhow::anyhow!("--zenoh {ep}: cannot listen there: {e}")))?;
        }
    }
    Ok(())
}

/// Writes summary.json (into the room taken for it), prints the summary, and gives the exit
/// code of how the run ended. A summary that cannot be written is said on stderr and printed
/// on stdout instead.
fn report(
    args: &RunArgs,
    r: &RunSummary,
    ending: Ending,
    (out, summary_file): (&Path, bench_record::folder::Reserved),
    console: &mut Console,
) -> Result<ExitCode, CliError> {
    let path = out.join("summary.json");
    let json = serde_json::to_vec_pretty(r).map_err(anyhow::Error::from)?;
    let written = match summary_file.write(&json) {
        Ok(()) => true,
        Err(e) if e.downcast_ref::<bench_record::folder::Exists>().is_some() => return Err(e.into()),
        Err(e) => {
            eprintln!("error: no summary: {}; it follows on stdout", crate::exit::error_line(&e));
            false
        }
    };
    let summary_at = match written {
        true => format!("summary in {}", path.display()),
        false => format!("no summary: {} could not be written", path.display()),
    };
    // The console shows summary.json until the operator closes it; then ours follows.
    console.finish();
    let log = out.join("roles.log");
    if std::fs::metadata(&log).is_ok_and(|m| m.len() > 0) {
        eprintln!("the roles' messages while the console ran are in {}", log.display());
    }
    if args.json || !written {
        println!("{}", serde_json::to_string_pretty(r).map_err(anyhow::Error::from)?);
    } else if ending == Ending::Completed {
        crate::run::summary::print_summary(&r.summary);
        print_timing(r, out);
    }
    match ending {
        Ending::Completed => Ok(if r.summary.passed() { ExitCode::SUCCESS } else { ExitCode::from(1) }),
        Ending::Interrupted(m) => {
            eprintln!("{m}; {summary_at}");
            Ok(ExitCode::from(130))
        }
        Ending::Failed(m) => Err(anyhow::anyhow!("{m}; stopping the run ({summary_at})").into()),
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
    let (run_id, b) = claim_run(args)?;
    // Declared before the node, so dropped after it: an error on the way out leaves no shm.
    let mut files = RemovedOnError { bus: &b, armed: true };
    let mut shm = bus::ShmReservation::new(&b);
    let node = RoleNode::create(&b, Role::Orchestrator)?;
    // The stop handler exists with the node; a signal held since the start is taken now.
    hold_stop_signals(false)?;
    bus::restrict_run_files(&b)?;
    let control = node.control()?;
    // Subscribers first: every role waits for them before it reports ready.
    let taps = Taps::open(&node, s.can.is_some())?;
    // The run starts here: the recording's log times count from now.
    let info = RunInfo::now(&run_id, clock_arg(clock), s);
    let mut recorder = Recorder::create(&out.join("run.mcap"), s, &info)?;
    let mut live = Live::create(&node)?;
    let launch = Launch {
        args,
        s,
        exe: std::env::current_exe().context("cannot find the bench executable to start the roles")?,
        scenario_abs: std::fs::canonicalize(path).with_context(|| format!("{}", path.display()))?,
        run_id: &run_id,
        clock,
        wait: wait_of(args, s),
        cpu,
        out,
    };
    let Processes { roles, mut procs, mut onlookers, registered } = spawn_all(&launch, &info, console)?;
    // The VM's own stalls over the run (from cycle 0, not the start-up), on another CPU: the
    // floor of its late verdicts.
    let period = Duration::from_nanos(s.dt_ns());
    let mut probe = None;
    let result = Supervisor {
        s,
        clock,
        roles: &roles,
        control: &control,
        procs: &mut procs,
        onlookers: &mut onlookers,
        cap: Capture { taps: &taps, rec: &mut recorder, live: &mut live },
        hang: hang_of(args, clock),
        console,
        shm: &mut shm,
    }
    .run(&mut || {
        if clock == Clock::Realtime {
            probe = Some(StallProbe::start(side_cpu, period, period));
        }
    });
    let vm_floor = probe.and_then(StallProbe::finish);
    // The start's check is only as good as its estimate: a run past it is said.
    let expected = bus::expected_shm_bytes(s.can.is_some());
    if shm.reserved() > expected {
        tracing::warn!(
            reserved = shm.reserved(),
            expected,
            "the run's shared memory is more than bus::expected_shm_bytes"
        );
    }
    terminate(&mut procs);
    for o in &mut onlookers {
        o.stop();
    }
    console.run_over();
    let messages = recorder.finish();
    std::fs::remove_file(&registered.file).ok();
    drop((taps, control, live));
    drop(node);
    bus::cleanup_dead_nodes(&b).ok();
    if let Err(e) = remove_run_files_once_alone(&b) {
        tracing::warn!(error = %e, "shared memory of the run not fully removed");
    }
    // Removed above, once every role was out.
    files.armed = false;
    let (outcome, mut ending) = result?;
    if let Err(e) = messages {
        closing_failed(&e, &mut ending, out);
    }
    Ok((summarise(&launch, outcome, vm_floor, &ending), ending))
}

/// The recording could not be closed (the disk filled at the end, say): a run that completed
/// fails with it, an interrupted one says it too. A failed run says nothing more: its ending
/// names the failure (a recording that could not be written is one).
fn closing_failed(e: &anyhow::Error, ending: &mut Ending, out: &Path) {
    let m = format!(
        "{} as the run ended: the recording lacks its index (bench recover {} rewrites it)",
        crate::exit::error_line(e),
        out.display()
    );
    match ending {
        Ending::Completed => *ending = Ending::Failed(m),
        Ending::Interrupted(_) => eprintln!("error: {m}"),
        Ending::Failed(_) => {}
    }
}

/// The run's shared memory, removed if the start-up fails after the first node: without it a
/// failed start (a recording that cannot be made) left its `…global_mgmt` in /dev/shm.
struct RemovedOnError<'a> {
    bus: &'a BusConfig,
    armed: bool,
}

impl Drop for RemovedOnError<'_> {
    fn drop(&mut self) {
        // Refused while a node lives (roles already started): the last role out removes it.
        if self.armed {
            let _ = remove_run_files_once_alone(self.bus);
        }
    }
}

/// A run's processes, up and in the registry.
struct Processes {
    roles: Vec<Role>,
    procs: Vec<RoleProc>,
    onlookers: Vec<Onlooker>,
    registered: Registered,
}

/// Starts the roles, registers the run, then starts the onlookers, which find it there.
fn spawn_all(launch: &Launch, info: &RunInfo, console: &mut Console) -> anyhow::Result<Processes> {
    let roles = roles_of(launch.s);
    // The console draws on this terminal: the roles' messages go to a file meanwhile.
    let role_log = match launch.args.watch {
        true => Some(bench_record::folder::create_new(&launch.out.join("roles.log"))?),
        false => None,
    };
    if launch.args.watch {
        *console = Console::pending(&launch.exe, launch.run_id);
    }
    let procs = launch.roles(&roles, role_log.as_ref())?;
    let mut registered = Registered::new(launch, info, &procs)?;
    let onlookers = launch.onlookers()?;
    registered.join(&onlookers)?;
    Ok(Processes { roles, procs, onlookers, registered })
}

/// The run's id and bus, its files not yet made.
fn claim_run(args: &RunArgs) -> anyhow::Result<(String, BusConfig)> {
    let run_id = args.run_id.clone().unwrap_or_else(|| BusConfig::new_run_id("run"));
    let b = BusConfig::for_run(&run_id)?;
    // Before the sweep: cleaning a dead node up can need iceoryx2's process-wide config.
    b.make_process_wide();
    // Runs killed with -9 leave their shm behind; each run has its own prefix, so they never
    // collide, and this removes what they left.
    for gone in bus::sweep_dead_runs(bus::DEFAULT_ROOT).unwrap_or_default() {
        tracing::info!(run = gone, "removed resources of a dead run");
    }
    // And the registry entries an orchestrator killed with -9 could not remove.
    for gone in crate::registry::sweep_dead() {
        tracing::info!(run = gone, "removed the registry entry of a dead run");
    }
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
    Ok((run_id, b))
}

/// `--hang-ms`, or 100 ms in real time and 1000 ms in lockstep.
fn hang_of(args: &RunArgs, clock: Clock) -> Duration {
    Duration::from_millis(args.hang_ms.unwrap_or(match clock {
        Clock::Realtime => 100,
        Clock::Lockstep => 1000,
    }))
}

/// The run's entry in the registry, where onlookers (and `bench watch`) find it.
struct Registered {
    file: PathBuf,
    entry: RunEntry,
}

impl Registered {
    fn new(l: &Launch, info: &RunInfo, procs: &[RoleProc]) -> anyhow::Result<Self> {
        let s = l.s;
        let entry = RunEntry {
            run_id: l.run_id.to_string(),
            pid: std::process::id(),
            scenario: s.name.clone(),
            scenario_path: l.scenario_abs.clone(),
            out: l.out.to_path_buf(),
            // The recording's start: live and recorded log times agree.
            started_utc_ns: info.time.start_utc_ns,
            n_rotors: s.airframe.n_rotors(),
            can: s.can.is_some(),
            chain_cpu: l.cpu,
            clock: Some(l.clock),
            rate_hz: s.rate_hz,
            cycles: s.cycles(),
            roles: procs.iter().map(|p| (p.role.as_str().to_string(), p.child.id())).collect(),
        };
        let reg = registry_dir();
        std::fs::create_dir_all(&reg).ok();
        let file = reg.join(format!("{}.json", l.run_id));
        register(&file, &entry)?;
        Ok(Registered { file, entry })
    }

    /// The onlookers join the entry once they are up.
    fn join(&mut self, onlookers: &[Onlooker]) -> anyhow::Result<()> {
        if !onlookers.is_empty() {
            self.entry.roles.extend(onlookers.iter().map(|o| (o.name.to_string(), o.child.id())));
            register(&self.file, &self.entry)?;
        }
        Ok(())
    }
}

/// The run's summary, from what it flew and how it ended.
fn summarise(l: &Launch, o: Outcome, vm_floor: Option<StallReport>, ending: &Ending) -> RunSummary {
    let s = l.s;
    let cycles = o.trace.cycles() as f64;
    let summary = o.trace.finish(s, o.contact, o.invalid);
    let plant_timing =
        std::fs::read(l.out.join("plant-timing.json")).ok().and_then(|b| serde_json::from_slice(&b).ok());
    RunSummary {
        summary,
        run_id: l.run_id.to_string(),
        clock: l.clock,
        wait: l.wait.to_string(),
        latency: o.latency,
        wall_s: o.wall_s,
        cycles_per_s: cycles / o.wall_s,
        realtime_factor: cycles / o.wall_s / f64::from(s.rate_hz),
        plant_timing,
        vm_floor,
        ended: ending.describe(),
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_folder_moves_on_past_one_that_holds_a_run() {
        let base = std::env::temp_dir().join(format!("hil-default-out-{}", std::process::id()));
        let next = PathBuf::from(format!("{}-2", base.display()));
        let _ = (std::fs::remove_dir_all(&base), std::fs::remove_dir_all(&next));
        let (first, lock) = run_folder(None, || base.clone(), false).expect("created");
        assert_eq!(first, base);
        // Taken by a live run: refused.
        assert_eq!(run_folder(Some(&base), || base.clone(), false).expect_err("locked").exit_code(), 2);
        drop(lock);
        // An empty folder is no run: used again.
        assert_eq!(run_folder(None, || base.clone(), false).expect("again").0, base);
        std::fs::write(base.join("summary.json"), b"{}").expect("write");
        assert_eq!(run_folder(None, || base.clone(), false).expect("the next name").0, next);
        let e = run_folder(Some(&base), || base.clone(), false).expect_err("--out holds a run");
        assert_eq!(e.exit_code(), 2);
        let _ = (std::fs::remove_dir_all(&base), std::fs::remove_dir_all(&next));
    }
}
