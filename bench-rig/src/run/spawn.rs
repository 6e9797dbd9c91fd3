//! The processes of `bench run`: one per role, re-executing this binary, and the onlookers
//! (`--foxglove`, `--zenoh`); how they are started, reaped and stopped.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use hil_harness::Scenario;
use hil_harness::bus;
use hil_harness::wire::Role;

use super::orchestrator::RunArgs;
use crate::roles::Clock;

const ROLES: [Role; 4] = [Role::Plant, Role::Observer, Role::Monitor, Role::FaultInjector];
/// The monitor path: the roles `--rt-priority` applies to.
const CHAIN: [Role; 3] = [Role::Plant, Role::Observer, Role::Monitor];

/// The roles of a run: the four, and esc-sim and the bridge with `[can]`.
pub(super) fn roles_of(s: &Scenario) -> Vec<Role> {
    let mut roles = ROLES.to_vec();
    if let Some(can) = &s.can {
        if can.esc_sim.is_some() {
            roles.push(Role::EscSim);
        }
        roles.push(Role::CanBridge);
    }
    roles
}

/// `--clock` as the roles take it.
pub(super) fn clock_arg(clock: Clock) -> &'static str {
    match clock {
        Clock::Lockstep => "lockstep",
        Clock::Realtime => "realtime",
    }
}

/// What a run's processes are started with; its summary reports the same.
pub(super) struct Launch<'a> {
    pub(super) args: &'a RunArgs,
    pub(super) s: &'a Scenario,
    pub(super) exe: PathBuf,
    pub(super) scenario_abs: PathBuf,
    pub(super) run_id: &'a str,
    pub(super) clock: Clock,
    pub(super) wait: bus::WaitStrategy,
    pub(super) cpu: Option<usize>,
    pub(super) out: &'a Path,
}

impl Launch<'_> {
    /// Starts every role; with `log`, their stderr goes there.
    pub(super) fn roles(&self, roles: &[Role], log: Option<&File>) -> anyhow::Result<Vec<RoleProc>> {
        let mut procs = Vec::new();
        for &role in roles {
            let mut c = self.role_command(role);
            if let Some(f) = log {
                c.stderr(f.try_clone().context("roles.log")?);
            }
            let child = c.spawn().with_context(|| format!("starting role {role}"))?;
            procs.push(RoleProc { role, child, status: None, stopped_since: None });
        }
        Ok(procs)
    }

    fn role_command(&self, role: Role) -> Command {
        let args = self.args;
        let mut c = Command::new(&self.exe);
        c.arg(role.as_str())
            .arg("--scenario")
            .arg(&self.scenario_abs)
            .arg("--run")
            .arg(self.run_id)
            .arg("--clock")
            .arg(clock_arg(self.clock));
        // esc-sim takes only the clock, CPU and rate; every other role the whole set.
        if role != Role::EscSim {
            c.arg("--wait")
                .arg(self.wait.to_string())
                .arg("--out")
                .arg(self.out)
                .arg("--seed")
                .arg(self.s.seed.to_string());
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
        if let Some(cpu) = self.cpu {
            c.arg("--cpu").arg(cpu.to_string());
        }
        if let Some(r) = args.rate_hz {
            c.arg("--rate-hz").arg(r.to_string());
        }
        c.stdin(Stdio::null()).env(hil_harness::bus::PARENT_PID_ENV, std::process::id().to_string());
        c
    }

    /// Starts the onlookers `--foxglove` and `--zenoh` ask for; they find the run in the
    /// registry, so it must be there first.
    pub(super) fn onlookers(&self) -> anyhow::Result<Vec<Onlooker>> {
        let args = self.args;
        let mut onlookers = Vec::new();
        if let Some(addr) = &args.foxglove {
            let mut c = Command::new(&self.exe);
            c.args(["foxglove", "--run", self.run_id, "--listen", addr]);
            onlookers.push(Onlooker::spawn("foxglove", c)?);
        }
        if let Some(ep) = &args.zenoh {
            let mut c = Command::new(&self.exe);
            c.args(["gateway", "--run", self.run_id, "--listen", ep]);
            if let Some(rig) = &args.rig {
                c.args(["--rig", rig]);
            }
            if let Some(f) = &args.zenoh_config {
                c.arg("--zenoh-config").arg(f);
            }
            onlookers.push(Onlooker::spawn("gateway", c)?);
        }
        Ok(onlookers)
    }
}

pub(super) struct RoleProc {
    pub(super) role: Role,
    pub(super) child: Child,
    pub(super) status: Option<ExitStatus>,
    /// Since when /proc says the process is stopped (SIGSTOP, a debugger).
    pub(super) stopped_since: Option<Instant>,
}

/// A process that only watches the run (the Foxglove server): it reads the live tap, so it
/// cannot slow the run, and its death or stall does not stop the run either; it is named
/// on stderr, and stopped with the run.
pub(super) struct Onlooker {
    pub(super) name: &'static str,
    pub(super) child: Child,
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
            .env(hil_harness::bus::PARENT_PID_ENV, std::process::id().to_string());
        let child = c.spawn().with_context(|| format!("starting {name}"))?;
        Ok(Onlooker { name, child, status: None, stopped_noted: false, last_check: Instant::now() })
    }

    /// Notes once that it exited or is stopped; the run goes on either way.
    pub(super) fn check(&mut self) {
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
    pub(super) fn stop(&mut self) {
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
        // What a full /dev/shm does to a process that touches a page of a segment not yet
        // reserved (bus::ShmReservation leaves only a new segment's first moments to it).
        (None, Some(s)) if s == nix::libc::SIGBUS => {
            let room = hil_harness::bus::Room::of(std::path::Path::new(hil_harness::bus::SHM_DIR));
            let room = room.map_or_else(|_| String::new(), |r| format!(": /dev/shm has {r}"));
            format!("killed by signal {s}, SIGBUS: a page of its shared memory could not be had{room}")
        }
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "unknown status".into(),
    }
}

/// Reaps the roles that have exited; returns the first one that failed, described.
pub(super) fn reap_exited(procs: &mut [RoleProc]) -> std::io::Result<Option<String>> {
    Ok(reap(procs)?
        .into_iter()
        .find_map(|(role, st)| (!st.success()).then(|| format!("role {role} died ({})", describe(&st)))))
}

/// Reaps the roles that have exited since the last call, with their status.
pub(super) fn reap(procs: &mut [RoleProc]) -> std::io::Result<Vec<(Role, ExitStatus)>> {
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
pub(super) fn wait_all_exit(procs: &mut [RoleProc], within: Duration) -> std::io::Result<Option<String>> {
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

pub(super) fn terminate(procs: &mut [RoleProc]) {
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        ask_to_stop(p.child.id());
    }
    // Roles honour SIGTERM at once; the grace covers the bridge's zero-throttle hold.
    let _ = wait_all_exit(procs, Duration::from_secs(5));
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        // Said: a role that needs this is a bug (its ESCs got no zero from it).
        eprintln!("role {} (pid {}) still running 5 s after SIGTERM; killed", p.role, p.child.id());
        let _ = p.child.kill();
        p.status = p.child.wait().ok();
    }
}
