//! `bench watch`: the live console. It attaches to a running bench as one more onlooker of
//! the live tap ([`bus::LiveSubscriber`]: polled, lossy, no wake-up to anyone), draws it at
//! 20 Hz, and sends the operator's faults through the fault injector like `bench inject`.
//!
//! - [`model`]: what the console knows, fed sample by sample;
//! - [`keys`]: what each key asks for;
//! - [`view`]: the screen.

pub mod keys;
pub mod model;
pub mod remote;
pub mod view;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use hil_harness::Scenario;
use hil_harness::bus::{self, BusConfig, LiveSubscriber, RoleNode};
use hil_harness::config::scenario::FaultKind;
use hil_harness::wire::{EscTelemetry, FaultCommand, PlantSample, Role, SafetyVerdict};
use ratatui::crossterm::event::{self, Event, KeyEventKind};

use crate::exit::CliError;
use crate::faults::{send_at, validate, validate_at};
use crate::registry::{RunEntry, pick_run, registry_dir};
use keys::{Action, Ui};
use model::{Model, Phase, RunInfo};

/// One frame: 20 Hz.
const FRAME: Duration = Duration::from_millis(50);

#[derive(Debug, Args)]
pub struct WatchArgs {
    /// Run id (see `bench list`); may be left out when exactly one bench is running.
    #[arg(long, value_parser = hil_harness::bus::parse_run_id)]
    pub run: Option<String>,
    /// Strip chart window, s.
    #[arg(long, default_value_t = 10.0, value_parser = parse_window)]
    pub window_s: f64,
    /// With --connect: the rig the run is on.
    #[arg(long)]
    pub rig: Option<String>,
    #[command(flatten)]
    pub zenoh: crate::net::ZenohArgs,
}

fn parse_window(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(w) if w.is_finite() && (0.1..=3600.0).contains(&w) => Ok(w),
        _ => Err(format!("`{s}`: a window in seconds, 0.1 to 3600")),
    }
}

/// Refuses to start without a terminal on stdin and stdout (a pipe, cron, `ssh host cmd`
/// without `-t`): the console would have nowhere to draw or read keys from.
pub fn require_tty(what: &str) -> Result<(), CliError> {
    if std::io::stdin().is_terminal() && std::io::stdout().is_terminal() {
        return Ok(());
    }
    Err(CliError::usage(anyhow::anyhow!(
        "{what} needs a terminal: stdin and stdout must be a TTY (over SSH use `ssh -t`); \
         without one, use `bench list` and `bench inject`, or read the run's summary.json"
    )))
}

pub fn watch(args: &WatchArgs) -> Result<ExitCode, CliError> {
    // Started by `bench run --watch`: die with the orchestrator, like its roles.
    if std::env::var_os(hil_harness::bus::PARENT_PID_ENV).is_some() {
        hil_harness::bus::die_with_parent(Role::Watcher).map_err(anyhow::Error::from)?;
    }
    require_tty("bench watch")?;
    if args.zenoh.remote() {
        return remote::watch(args);
    }
    if args.rig.is_some() {
        return Err(CliError::usage(anyhow::anyhow!("--rig names a rig behind --connect")));
    }
    let entry = pick_run(args.run.as_deref())?;
    crate::onlooker::keep_off_chain_cpu(&entry);
    let scenario = Scenario::load(&entry.scenario_path)
        .with_context(|| format!("run {}: its scenario {}", entry.run_id, entry.scenario_path.display()))?;
    let info = run_info(&entry, &scenario);
    let mut model = Model::new(info, &schedule(&entry, &scenario), args.window_s).map_err(anyhow::Error::from)?;
    let mut feed = Local {
        tap: Some(Tap::attach(&entry.run_id)?),
        registry: registry_dir().join(format!("{}.json", entry.run_id)),
    };
    let e = entry.clone();
    let injector = Injector::spawn(move |kind, at_s| {
        validate(&e, &kind)
            .and_then(|()| at_s.map_or(Ok(()), |t| validate_at(&e, t)))
            .and_then(|()| send_at(&e.run_id, &kind, at_s))
            .map_err(|err| crate::exit::error_line(&err))
    });
    console(&mut model, &mut feed, &injector)
}

/// The console on its terminal until the operator leaves.
pub fn console(model: &mut Model, feed: &mut dyn Feed, injector: &Injector) -> Result<ExitCode, CliError> {
    let mut screen = Screen::enter().context("setting up the terminal")?;
    let r = run_loop(&mut screen, model, feed, injector);
    drop(screen);
    r.map_err(CliError::from)
}

/// Where the console's samples come from, and how it learns the run is over.
pub trait Feed {
    /// Everything that arrived since the last frame.
    fn drain(&mut self, m: &mut Model, now: Instant) -> anyhow::Result<()>;
    /// Why the run is over, if it is.
    fn over(&self, m: &Model) -> Option<String>;
    /// The run ended: let go of the source at once.
    fn leave(&mut self);
    /// The run's summary.json once it is written, if this console can read it.
    fn summary(&self, m: &Model) -> Option<serde_json::Value>;
    /// Whether waiting longer for the summary is pointless (its writer is gone).
    fn summary_lost(&self, m: &Model) -> bool;
    /// Stops the run, as Ctrl-C on the rig would.
    fn stop(&self, m: &mut Model, ui: &mut Ui);
}

/// A run on this host: its live tap, its registry entry and its folder.
struct Local {
    tap: Option<Tap>,
    registry: PathBuf,
}

impl Feed for Local {
    fn drain(&mut self, m: &mut Model, now: Instant) -> anyhow::Result<()> {
        match self.tap.as_mut() {
            Some(t) => t.drain(m, now),
            None => Ok(()),
        }
    }
    fn over(&self, m: &Model) -> Option<String> {
        run_is_over(m, &self.registry)
    }
    fn leave(&mut self) {
        // Leave the bus at once, so the orchestrator can remove the run's files.
        self.tap = None;
    }
    fn summary(&self, m: &Model) -> Option<serde_json::Value> {
        std::fs::read(m.info.out.join("summary.json")).ok().and_then(|b| serde_json::from_slice(&b).ok())
    }
    fn summary_lost(&self, m: &Model) -> bool {
        !Path::new(&format!("/proc/{}", m.info.pid)).exists()
    }
    fn stop(&self, m: &mut Model, ui: &mut Ui) {
        stop_run(m, ui);
    }
}

/// The registry entry plus what the scenario adds: thresholds and thrust scale.
pub(crate) fn run_info(entry: &RunEntry, s: &Scenario) -> RunInfo {
    // A relative run folder is relative to the orchestrator's working directory.
    let out = if entry.out.is_absolute() {
        entry.out.clone()
    } else {
        std::fs::read_link(format!("/proc/{}/cwd", entry.pid))
            .map_or_else(|_| entry.out.clone(), |cwd| cwd.join(&entry.out))
    };
    RunInfo {
        run_id: entry.run_id.clone(),
        scenario: entry.scenario.clone(),
        pid: entry.pid,
        out,
        n_rotors: entry.n_rotors,
        can: entry.can,
        clock: entry.clock,
        // Registries of older benches lack these: the scenario's own values.
        rate_hz: if entry.rate_hz > 0 { entry.rate_hz } else { s.rate_hz },
        cycles: if entry.cycles > 0 { entry.cycles } else { s.cycles() },
        sigma_th: s.airframe.sigma_th,
        max_thrust_n: s.airframe.rotors.iter().map(|r| r.max_thrust_n).collect(),
    }
}

/// The scenario's fault timeline in the run's cycles (its rate may be overridden).
pub(crate) fn schedule(entry: &RunEntry, s: &Scenario) -> Vec<(u64, FaultKind)> {
    let mut s = s.clone();
    if entry.rate_hz > 0 {
        s.rate_hz = entry.rate_hz;
    }
    s.fault_schedule()
}

/// The console's bus side: its node and one live subscriber per topic. Fields drop in
/// order, the ports before the node.
struct Tap {
    plant: LiveSubscriber<PlantSample>,
    verdict: LiveSubscriber<SafetyVerdict>,
    fault: LiveSubscriber<FaultCommand>,
    esc: LiveSubscriber<EscTelemetry>,
    _node: RoleNode,
}

impl Tap {
    fn attach(run_id: &str) -> anyhow::Result<Self> {
        let node = RoleNode::create(&BusConfig::for_run(run_id)?, Role::Watcher)
            .with_context(|| format!("attaching to run {run_id}"))?;
        Ok(Tap {
            plant: LiveSubscriber::create(&node)?,
            verdict: LiveSubscriber::create(&node)?,
            fault: LiveSubscriber::create(&node)?,
            esc: LiveSubscriber::create(&node)?,
            _node: node,
        })
    }

    /// Everything that arrived since the last frame (at most a queue's worth per topic).
    fn drain(&mut self, m: &mut Model, now: Instant) -> anyhow::Result<()> {
        while let Some(p) = self.plant.try_recv_cycle()? {
            m.on_plant(&p, now);
        }
        while let Some(v) = self.verdict.try_recv_cycle()? {
            m.on_verdict(&v);
        }
        while let Some(f) = self.fault.try_recv()? {
            m.on_fault(&f);
        }
        while let Some(t) = self.esc.try_recv_cycle()? {
            m.on_esc(&t);
        }
        let lost = self.plant.lost() + self.verdict.lost() + self.esc.lost();
        let received = self.plant.received() + self.verdict.received() + self.esc.received() + self.fault.received();
        m.lost_and_received(lost, received);
        Ok(())
    }
}

/// Sends faults off the UI thread: each send waits up to seconds for the injector's answer.
#[derive(Debug)]
pub struct Injector {
    requests: mpsc::Sender<(FaultKind, Option<f64>)>,
    /// (fault, the cycle it applies at, or why not).
    results: mpsc::Receiver<(FaultKind, Result<u64, String>)>,
}

impl Injector {
    /// `send(fault, at_s)`: the cycle it applies at, or why not.
    pub fn spawn(send: impl Fn(FaultKind, Option<f64>) -> Result<u64, String> + Send + 'static) -> Self {
        let (requests, rx) = mpsc::channel::<(FaultKind, Option<f64>)>();
        let (tx, results) = mpsc::channel();
        std::thread::spawn(move || {
            for (kind, at_s) in rx {
                let r = send(kind, at_s);
                if tx.send((kind, r)).is_err() {
                    break;
                }
            }
        });
        Injector { requests, results }
    }
}

/// The terminal in raw mode on the alternate screen; restored when dropped, and by the
/// panic hook `ratatui::try_init` installs.
struct Screen {
    terminal: ratatui::DefaultTerminal,
}

impl Screen {
    fn enter() -> std::io::Result<Self> {
        match ratatui::try_init() {
            Ok(terminal) => Ok(Screen { terminal }),
            Err(e) => {
                ratatui::restore();
                Err(e)
            }
        }
    }
}

impl Drop for Screen {
    fn drop(&mut self) {
        let _ = self.terminal.show_cursor();
        ratatui::restore();
    }
}

/// Whether the run is over as far as an onlooker can see: its chain sent its last sample,
/// or the orchestrator has left the registry or is gone.
fn run_is_over(m: &Model, registry: &Path) -> Option<String> {
    if m.final_seen {
        return Some("completed (last sample seen)".into());
    }
    if !Path::new(&format!("/proc/{}", m.info.pid)).exists() {
        return Some(format!("the orchestrator (pid {}) is gone", m.info.pid));
    }
    (!registry.exists()).then(|| "the orchestrator is shutting the run down".into())
}

fn run_loop(screen: &mut Screen, m: &mut Model, feed: &mut dyn Feed, injector: &Injector) -> anyhow::Result<ExitCode> {
    let mut ui = Ui::default();
    let summary_path = m.info.out.join("summary.json");
    let mut ended_at: Option<Instant> = None;
    loop {
        let now = Instant::now();
        if !m.ended()
            && let Err(e) = feed.drain(m, now)
        {
            ui.status = Some((format!("live tap: {}", crate::exit::error_line(&e)), true));
            m.end("the live tap failed");
        }
        if !m.ended()
            && let Some(why) = feed.over(m)
        {
            m.end(why);
        }
        if m.ended() {
            feed.leave();
            ended_at.get_or_insert(now);
        }
        let summary = if matches!(m.phase, Phase::Ended { summary: None, .. }) { feed.summary(m) } else { None };
        let lost = ended_at.is_some_and(|t| t.elapsed() > Duration::from_secs(10)) && feed.summary_lost(m);
        if let Phase::Ended { summary: slot @ None, why } = &mut m.phase {
            match summary {
                Some(v) => *slot = Some(v),
                None if lost => {
                    *why = format!("{why}; it wrote no {}", summary_path.display());
                    ended_at = None;
                }
                None => {}
            }
        }
        while let Ok((kind, r)) = injector.results.try_recv() {
            match r {
                Ok(cycle) => {
                    m.on_injected(cycle, kind);
                    let t = cycle as f64 / f64::from(m.info.rate_hz.max(1));
                    ui.status =
                        Some((format!("{} applies at cycle {cycle} (t = {t:.3} s)", model::describe(&kind)), false));
                }
                Err(e) => ui.status = Some((format!("{}: {e}", model::describe(&kind)), true)),
            }
        }
        if bus::stop_requested() {
            // SIGINT/SIGTERM to the console itself (not a key): leave, the run goes on.
            return Ok(ExitCode::from(130));
        }
        screen.terminal.draw(|f| view::draw(f, m, &ui))?;
        let deadline = now + FRAME;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            // A signal (SIGTERM, SIGWINCH) may interrupt the wait: on to the next frame.
            let ready = match event::poll(left) {
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => false,
                r => r?,
            };
            if left.is_zero() || !ready {
                break;
            }
            let key = match event::read() {
                Ok(Event::Key(key)) => key,
                Err(e) if e.kind() != std::io::ErrorKind::Interrupted => return Err(e.into()),
                _ => continue,
            };
            if key.kind == KeyEventKind::Release {
                continue;
            }
            match ui.on_key(key, m) {
                Action::None => {}
                Action::Quit => return Ok(ExitCode::SUCCESS),
                Action::Stop => feed.stop(m, &mut ui),
                Action::Inject { faults, at_s } => {
                    let n = faults.len();
                    for kind in faults {
                        if injector.requests.send((kind, at_s)).is_err() {
                            ui.status = Some(("the injection thread is gone".into(), true));
                        }
                    }
                    ui.status = Some((format!("sending {n} fault(s) …"), false));
                }
            }
        }
    }
}

/// The same path as Ctrl-C: SIGINT to the orchestrator, which zeroes the ESCs and closes
/// the recording; the console shows the summary once it is written.
fn stop_run(m: &mut Model, ui: &mut Ui) {
    let pid = rustix::process::Pid::from_raw(m.info.pid as i32);
    match pid.map(|p| rustix::process::kill_process(p, rustix::process::Signal::INT)) {
        Some(Ok(())) => {
            m.phase = Phase::Stopping;
            ui.status = Some((format!("SIGINT sent to the orchestrator (pid {})", m.info.pid), false));
        }
        Some(Err(e)) => ui.status = Some((format!("cannot signal the orchestrator (pid {}): {e}", m.info.pid), true)),
        None => ui.status = Some((format!("orchestrator pid {} is not valid", m.info.pid), true)),
    }
}
