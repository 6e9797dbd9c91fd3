//! Helpers for the process-level tests: the real `bench` binary, one watchdog for every
//! child ([`Watched`]: a time limit, its whole process group killed, no process and no run
//! file left), per-test run ids so parallel tests never share an iceoryx2 prefix, and
//! [`skip`], the one way a test may skip (counted, and an error under `CI=true`).

use std::collections::BTreeMap;
use std::ffi::OsStr;
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, ChildStdin, ChildStdout, Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

/// The `bench` binary cargo built next to this test (`cargo test --workspace` builds it).
pub fn bench_exe() -> PathBuf {
    let exe = std::env::current_exe().expect("test exe");
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    let bench = dir.join("bench");
    assert!(bench.exists(), "{} missing: run the tests with `cargo test --workspace`", bench.display());
    bench
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

pub fn scenario(name: &str) -> PathBuf {
    repo().join("configs/scenarios").join(name)
}

/// Shipped scenario `name` written to `dir/file` with its airframe path made absolute and
/// each (from, to) edit applied; an edit that matches nothing panics, so a test cannot pass
/// on a scenario it no longer changes.
pub fn edited_scenario(dir: &std::path::Path, name: &str, file: &str, edits: &[(&str, &str)]) -> PathBuf {
    let airframes = repo().join("configs/airframes/");
    let mut text = std::fs::read_to_string(scenario(name))
        .expect("shipped scenario")
        .replace("\"../airframes/", &format!("\"{}", airframes.to_str().expect("utf8")));
    for (from, to) in edits {
        assert!(text.contains(from), "{name} has no `{from}` to edit");
        text = text.replace(from, to);
    }
    let path = dir.join(file);
    std::fs::write(&path, text).expect("write the edited scenario");
    path
}

/// A recording's messages per topic as (log time, body); the body leaves out the publish
/// clock, so two runs of one scenario compare message by message.
pub fn streams(path: &Path) -> BTreeMap<String, Vec<(u64, serde_json::Value)>> {
    let mut m: BTreeMap<String, Vec<(u64, serde_json::Value)>> = BTreeMap::new();
    for bench_rig::run::record::Recorded { topic, log_time, body, .. } in
        bench_rig::run::record::read(path).expect("recording")
    {
        m.entry(topic).or_default().push((log_time, body));
    }
    m
}

/// The pid of `role` in run `id`, from the registry `bench list` reads; panics if the run
/// has not registered within `within`.
pub fn role_pid(id: &str, role: &str, within: Duration) -> u32 {
    let start = Instant::now();
    loop {
        let p = Path::new("/tmp/hil/runs").join(format!("{id}.json"));
        if let Some(v) = std::fs::read(&p).ok().and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok()) {
            for r in v["roles"].as_array().expect("roles") {
                if r[0] == role {
                    return r[1].as_u64().expect("pid") as u32;
                }
            }
        }
        assert!(start.elapsed() < within, "run {id} never registered");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A fresh temp folder, removed on drop.
#[derive(Debug)]
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        let d = std::env::temp_dir().join(format!("hil-e2e-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("temp dir");
        TempDir(d)
    }
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A unique run id for this test (letters and digits only).
pub fn run_id(tag: &str) -> String {
    format!("{tag}{}", std::process::id())
}

/// `bench ARGS` with stdout and stderr piped and stdin closed, ready for [`Watched::spawn`].
pub fn bench<I, S>(args: I) -> Command
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let mut c = Command::new(bench_exe());
    c.args(args).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    c
}

/// Runs `bench ARGS` to the end under a [`Watched`] with `limit`.
pub fn bench_output(args: &[&str], limit: Duration) -> Output {
    Watched::spawn(bench(args), limit).wait()
}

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
}

impl Watched {
    pub fn spawn(mut cmd: Command, limit: Duration) -> Self {
        let what = format!("{:?}", cmd);
        let child = cmd.process_group(0).spawn().unwrap_or_else(|e| panic!("{what} does not start: {e}"));
        Watched { child: Some(child), limit, started: Instant::now(), what, run: None, files_may_stay: false }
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
        let left = wait_until(GRACE, || group_members(pgid).is_empty());
        if !left {
            let pids = group_members(pgid);
            kill_group(pgid);
            panic!("processes {pids:?} outlived their leader ({status:?}): {}", context());
        }
        if let Some(id) = &self.run
            && !self.files_may_stay
        {
            let gone = wait_until(GRACE, || run_files(id).is_empty());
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
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        let Some((_, rest)) = stat.rsplit_once(')') else { continue };
        // Fields after the command: state, ppid, pgrp.
        let f: Vec<&str> = rest.split_whitespace().take(3).collect();
        if f.len() == 3 && f[0] != "Z" && f[2].parse() == Ok(pgid) {
            out.push(pid);
        }
    }
    out
}

/// Every file of run `id` in /dev/shm and anywhere below the default root path.
pub fn run_files(id: &str) -> Vec<PathBuf> {
    let bus = hil_harness::bus::BusConfig::for_run(id).unwrap_or_else(|e| panic!("run id {id}: {e}"));
    hil_harness::bus::run_files(&bus)
}

/// A live process: /proc has it and it is not a zombie.
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| s.rsplit_once(')').map(|(_, rest)| !rest.trim_start().starts_with('Z')))
        .unwrap_or(false)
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

/// Whether the CAN tests may run on `iface`: true when it is up. Without it, under
/// `HIL_VCAN=1` (tools/test's vcan pass) or `CI=true` that is an error; otherwise a
/// [`skip`]. tools/test runs every `vcan::` test on a real vcan (UML if the kernel has none).
pub fn vcan_gate(iface: &str) -> bool {
    match bench_rig::can::io::check_interface(iface) {
        Ok(_) => true,
        Err(e) if std::env::var("HIL_VCAN").is_ok_and(|v| v == "1") => panic!("HIL_VCAN=1 but {e}"),
        Err(e) => {
            skip(&format!("{e}. `./tools/test` runs the CAN tests on vcan (UML if needed)"));
            false
        }
    }
}

/// Whether this process runs as root.
pub fn is_root() -> bool {
    rustix::process::geteuid().is_root()
}
