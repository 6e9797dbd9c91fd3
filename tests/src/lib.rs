//! Helpers for the end-to-end tests: the real `bench` binary, a watchdog on every child,
//! and per-test run ids so parallel tests never share an iceoryx2 prefix.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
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

/// Run `bench ARGS`, killing it if it takes longer than `limit` (a hung bench must fail the
/// test, not the CI job).
pub fn bench_with_watchdog(args: &[&str], limit: Duration) -> Output {
    let child = Command::new(bench_exe())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("bench starts");
    wait_with_watchdog(child, limit)
}

pub fn wait_with_watchdog(mut child: Child, limit: Duration) -> Output {
    let start = Instant::now();
    loop {
        if child.try_wait().expect("wait").is_some() {
            return child.wait_with_output().expect("output");
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!(
                "watchdog: bench ran longer than {limit:?}\nstdout:\n{}\nstderr:\n{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Every file of a run's iceoryx2 prefix, under /dev/shm and anywhere below the root path.
pub fn run_files(run_id: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() && !p.is_symlink() {
                walk(&p, prefix, out);
            } else if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(p);
            }
        }
    }
    let prefix = format!("hil_{run_id}_");
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), &prefix, &mut out);
    walk(Path::new("/tmp/hil"), &prefix, &mut out);
    out
}

/// Files of a run's iceoryx2 prefix left in /dev/shm and under the root path.
pub fn leftovers(run_id: &str) -> Vec<PathBuf> {
    let prefix = format!("hil_{run_id}_");
    let mut out = Vec::new();
    for dir in ["/dev/shm", "/tmp/hil"] {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().starts_with(&prefix) {
                    out.push(e.path());
                }
            }
        }
    }
    out
}

pub fn status_text(s: &ExitStatus) -> String {
    format!("{s:?}")
}
