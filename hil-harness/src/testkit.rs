//! Test support for process-level tests, here so that every crate's tests share it:
//! [`Watched`], one watchdog for
//! every child (a time limit, its whole process group killed, no process and no run file
//! left), and [`skip`], the one way a test may skip (counted, and an error under `CI=true`).

use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, ChildStdin, ChildStdout, Command, ExitStatus, Output};
use std::time::{Duration, Instant};

/// How long the rest of a process group may outlive its leader, and a run's files its last
/// process (the last role out removes them).
const GRACE: Duration = Duration::from_secs(3);

/// A child in its own process group, under a time limit.
///
/// [`Watched::wait`] kills the whole group when the limit passes (a hung bench fails its
/// test, not the CI job), then asserts that no process of the group outlived the leader and,
/// for [`Watched::run`], that no file of the run is left in /dev/shm or under the root path.
/// Dropped without a wait (a failed assert), it kills the group.
#[derive(Debug)]
pub struct Watched {
    child: Option<Child>,
    limit: Duration,
    started: Instant,
    what: String,
    run: Option<String>,
    files_may_stay: bool,
    grace: Duration,
}

impl Watched {
    pub fn spawn(mut cmd: Command, limit: Duration) -> Self {
        let what = format!("{:?}", cmd);
        let child = cmd.process_group(0).spawn().unwrap_or_else(|e| panic!("{what} does not start: {e}"));
        Watched {
            child: Some(child),
            limit,
            started: Instant::now(),
            what,
            run: None,
            files_may_stay: false,
            grace: GRACE,
        }
    }

    /// How long the group and the run's files may outlive the leader (default 3 s).
    pub fn grace(mut self, grace: Duration) -> Self {
        self.grace = grace;
        self
    }

    /// Checks run `id`'s files after the wait.
    pub fn run(mut self, id: &str) -> Self {
        self.run = Some(id.to_owned());
        self
    }

    /// The run is expected to leave its files (a test of the clean-up that comes after).
    pub fn files_may_stay(mut self) -> Self {
        self.files_may_stay = true;
        self
    }

    fn child(&mut self) -> &mut Child {
        self.child.as_mut().expect("not waited yet")
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("not waited yet").id()
    }

    pub fn stdin(&mut self) -> ChildStdin {
        self.child().stdin.take().expect("stdin piped and not taken")
    }

    pub fn stdout(&mut self) -> ChildStdout {
        self.child().stdout.take().expect("stdout piped and not taken")
    }

    pub fn stderr(&mut self) -> ChildStderr {
        self.child().stderr.take().expect("stderr piped and not taken")
    }

    /// Sends `sig` (as `kill` spells it: "-9", "-TERM") to the leader only.
    pub fn signal(&self, sig: &str) {
        signal(sig, self.pid());
    }

    /// The leader's exit status once it has exited, without waiting.
    pub fn try_exit(&mut self) -> Option<ExitStatus> {
        self.child().try_wait().expect("try_wait")
    }

    pub fn wait(mut self) -> Output {
        let mut child = self.child.take().expect("waited once");
        let pgid = child.id();
        // Drain the pipes while waiting: a chatty child must not block on a full pipe.
        let out = child.stdout.take().map(drain);
        let err = child.stderr.take().map(drain);
        let status = loop {
            if let Some(s) = child.try_wait().expect("wait") {
                break s;
            }
            if self.started.elapsed() > self.limit {
                kill_group(pgid);
                let _ = child.wait();
                let (o, e) = (joined(out), joined(err));
                panic!(
                    "watchdog: {} ran longer than {:?}; its process group was killed\nstdout:\n{}\nstderr:\n{}",
                    self.what,
                    self.limit,
                    String::from_utf8_lossy(&o),
                    String::from_utf8_lossy(&e)
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let output = Output { status, stdout: joined(out), stderr: joined(err) };
        let context = || {
            format!(
                "{}\nstdout:\n{}\nstderr:\n{}",
                self.what,
                String::from_utf8_lossy(&output.stdout),
                String::from_utf8_lossy(&output.stderr)
            )
        };
        let left = wait_until(self.grace, || group_members(pgid).is_empty());
        if !left {
            let pids = group_members(pgid);
            kill_group(pgid);
            panic!("processes {pids:?} outlived their leader ({status:?}): {}", context());
        }
        if let Some(id) = &self.run
            && !self.files_may_stay
        {
            let gone = wait_until(self.grace, || run_files(id).is_empty());
            let left = run_files(id);
            assert!(
                gone,
                "run {id} left {} files, such as {:?}: {}",
                left.len(),
                &left[..left.len().min(4)],
                context()
            );
        }
        output
    }
}

impl Drop for Watched {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            kill_group(c.id());
            let _ = c.wait();
        }
    }
}

fn drain<R: std::io::Read + Send + 'static>(mut r: R) -> std::thread::JoinHandle<Vec<u8>> {
    std::thread::spawn(move || {
        let mut v = Vec::new();
        let _ = r.read_to_end(&mut v);
        v
    })
}

fn joined(h: Option<std::thread::JoinHandle<Vec<u8>>>) -> Vec<u8> {
    h.map(|h| h.join().unwrap_or_default()).unwrap_or_default()
}

/// Polls `done` every 20 ms for up to `within`; whether it became true.
pub fn wait_until(within: Duration, mut done: impl FnMut() -> bool) -> bool {
    let t = Instant::now();
    loop {
        if done() {
            return true;
        }
        if t.elapsed() > within {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Sends `sig` (as `kill` spells it) to `pid`.
pub fn signal(sig: &str, pid: u32) {
    let ok = Command::new("kill").args([sig, &pid.to_string()]).status().expect("kill");
    assert!(ok.success(), "kill {sig} {pid}");
}

fn kill_group(pgid: u32) {
    if let Some(p) = rustix::process::Pid::from_raw(pgid as i32) {
        let _ = rustix::process::kill_process_group(p, rustix::process::Signal::KILL);
    }
}

/// Live (not zombie) processes of process group `pgid`, from /proc.
pub fn group_members(pgid: u32) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()))
        .filter(|&pid| live_pgrp(pid) == Some(pgid))
        .collect()
}

/// The process group of `pid` if it is alive (in /proc and not a zombie).
fn live_pgrp(pid: u32) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command: state, ppid, pgrp.
    let mut f = stat.rsplit_once(')')?.1.split_whitespace();
    let state = f.next()?;
    let pgrp = f.nth(1)?.parse().ok()?;
    (state != "Z").then_some(pgrp)
}

/// Every file of run `id` in /dev/shm and anywhere below the default root path.
pub fn run_files(id: &str) -> Vec<PathBuf> {
    let bus = crate::bus::BusConfig::for_run(id).unwrap_or_else(|e| panic!("run id {id}: {e}"));
    crate::bus::run_files(&bus)
}

/// A live process: /proc has it and it is not a zombie.
pub fn alive(pid: u32) -> bool {
    live_pgrp(pid).is_some()
}

/// Whether `CI=true` (or `CI=1`): nothing may skip.
pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v == "true" || v == "1")
}

/// The one way a test skips. Under `CI=true` it panics with `reason` (a missing facility is
/// a CI failure). Otherwise it prints `SKIPPED <test>: <reason>` on the real stdout (past
/// libtest's capture) and appends it to `$HIL_SKIP_LOG`, which tools/test counts. Returns so
/// the caller can `return`.
pub fn skip(reason: &str) {
    let test = std::thread::current().name().unwrap_or("?").to_owned();
    assert!(!in_ci(), "CI=true and {test} would skip: {reason}");
    let line = format!("SKIPPED {test}: {reason}\n");
    let _ = std::io::stdout().write_all(line.as_bytes());
    if let Some(log) = std::env::var_os("HIL_SKIP_LOG") {
        let f = std::fs::OpenOptions::new().create(true).append(true).open(&log);
        let ok = f.and_then(|mut f| f.write_all(line.as_bytes()));
        ok.unwrap_or_else(|e| panic!("HIL_SKIP_LOG {}: {e}", Path::new(&log).display()));
    }
}

/// Whether this process runs as root.
pub fn is_root() -> bool {
    rustix::process::geteuid().is_root()
}
