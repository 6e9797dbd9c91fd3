//! Helpers for the process-level tests: the real `bench` binary under the one watchdog
//! ([`Watched`], from `hil_harness::testkit`), per-test run ids so parallel tests never share
//! an iceoryx2 prefix, and the vcan gate.

use std::collections::BTreeMap;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

pub use hil_harness::testkit::*;

pub mod am32;
pub mod foxglove;
pub mod mountns;
pub mod netns;
pub mod pycyphal;
pub mod tmux;

/// The `bench` binary cargo built next to this test (`tools/test` builds it first: `cargo test`
/// alone builds only its test harness, and would leave an old binary in place).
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

/// The text of shipped scenario `name` with its airframe path made absolute, so it loads
/// from any folder.
pub fn scenario_text(name: &str) -> String {
    let airframes = repo().join("configs/airframes/");
    std::fs::read_to_string(scenario(name))
        .expect("shipped scenario")
        .replace("\"../airframes/", &format!("\"{}", airframes.to_str().expect("utf8")))
}

/// Shipped scenario `name` written to `dir/file` with its airframe path made absolute and
/// each (from, to) edit applied; an edit that matches nothing panics, so a test cannot pass
/// on a scenario it no longer changes.
pub fn edited_scenario(dir: &std::path::Path, name: &str, file: &str, edits: &[(&str, &str)]) -> PathBuf {
    let mut text = scenario_text(name);
    for (from, to) in edits {
        assert!(text.contains(from), "{name} has no `{from}` to edit");
        text = text.replace(from, to);
    }
    let path = dir.join(file);
    std::fs::write(&path, text).expect("write the edited scenario");
    path
}

/// A recording's messages per topic as (simulated time, body): log time less the run's start
/// (from the metadata), the Foxglove `timestamp`s in the bodies likewise, and bodies without
/// the publish clock, so two runs of one scenario compare message by message (`/log` in
/// time order).
pub fn streams(path: &Path) -> BTreeMap<String, Vec<(u64, serde_json::Value)>> {
    let start = bench_record::record::run_start_ns(path).expect("recording");
    assert!(start > 0, "{}: no run start in the metadata", path.display());
    let mut m: BTreeMap<String, Vec<(u64, serde_json::Value)>> = BTreeMap::new();
    for bench_record::record::Recorded { topic, log_time, mut body, .. } in
        bench_record::record::read(path).expect("recording")
    {
        since_start(&mut body, start);
        let t =
            log_time.checked_sub(start).unwrap_or_else(|| panic!("{topic}: log time {log_time} before the run start"));
        m.entry(topic).or_default().push((t, body));
    }
    // /log merges lines drawn from several streams (the plant's, the ESCs' telemetry) in the
    // order the recorder happened to drain them; what repeats is the set of timed lines.
    if let Some(log) = m.get_mut("/log") {
        log.sort_by_cached_key(|(t, b)| (*t, b.to_string()));
    }
    m
}

/// Where two recordings ([`streams`]) part: for each topic that differs, its first differing
/// message with both versions, earliest first, then the `/log` lines only one of them has.
/// Empty when they are equal. Made for a failed rerun: the first topic by name is rarely
/// where the runs parted.
pub fn first_differences(
    a: &BTreeMap<String, Vec<(u64, serde_json::Value)>>,
    b: &BTreeMap<String, Vec<(u64, serde_json::Value)>>,
) -> String {
    let mut parted: Vec<(u64, String)> = Vec::new();
    for topic in a.keys().chain(b.keys().filter(|t| !a.contains_key(*t))) {
        let (ma, mb) = (a.get(topic).map_or(&[][..], Vec::as_slice), b.get(topic).map_or(&[][..], Vec::as_slice));
        let i = ma.iter().zip(mb).position(|(x, y)| x != y).unwrap_or(ma.len().min(mb.len()));
        if i == ma.len() && i == mb.len() {
            continue;
        }
        let t = ma.get(i).or(mb.get(i)).map_or(0, |m| m.0);
        parted.push((
            t,
            format!("{topic}: message {i} of {}/{} differs:\n  {:?}\n  {:?}", ma.len(), mb.len(), ma.get(i), mb.get(i)),
        ));
    }
    parted.sort();
    let mut out: Vec<String> = parted.into_iter().map(|(_, s)| s).collect();
    let lines = |m: &BTreeMap<String, Vec<(u64, serde_json::Value)>>| -> std::collections::BTreeSet<String> {
        m.get("/log")
            .map_or_else(Default::default, |l| l.iter().map(|(t, v)| format!("{t} {}", v["message"])).collect())
    };
    let (la, lb) = (lines(a), lines(b));
    for (name, x, y) in [("first", &la, &lb), ("second", &lb, &la)] {
        let only: Vec<&String> = x.difference(y).take(10).collect();
        if !only.is_empty() {
            out.push(format!("/log lines only in the {name} run: {only:?}"));
        }
    }
    out.join("\n")
}

/// Every Foxglove `timestamp: {sec, nsec}` in `v` made relative to `start_ns`.
fn since_start(v: &mut serde_json::Value, start_ns: u64) {
    match v {
        serde_json::Value::Object(o) => {
            if let Some(t) = o.get_mut("timestamp")
                && let (Some(sec), Some(nsec)) = (t["sec"].as_u64(), t["nsec"].as_u64())
            {
                let rel = (sec * 1_000_000_000 + nsec).saturating_sub(start_ns);
                *t = serde_json::json!({"sec": rel / 1_000_000_000, "nsec": rel % 1_000_000_000});
            }
            o.values_mut().for_each(|x| since_start(x, start_ns));
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(|x| since_start(x, start_ns)),
        _ => {}
    }
}

/// A PNG that decodes, has a size, and is drawn on: more than 1 % of its pixels not white.
pub fn assert_png_drawn(path: &Path) {
    let png = resvg::tiny_skia::Pixmap::load_png(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(png.width() > 0 && png.height() > 0, "{}: empty", path.display());
    let drawn = png.pixels().iter().filter(|p| (p.red(), p.green(), p.blue()) != (255, 255, 255)).count();
    assert!(drawn * 100 > png.pixels().len(), "{}: only {drawn} pixels not white", path.display());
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

/// The cycle `bench inject` said its fault applies at ("… applies at plant cycle N").
pub fn told_cycle(inject: &Output) -> u64 {
    let out = String::from_utf8_lossy(&inject.stdout);
    out.rsplit("applies at plant cycle ")
        .next()
        .and_then(|c| c.trim().parse().ok())
        .unwrap_or_else(|| panic!("no cycle in {out}"))
}

/// A run summary's metrics are complete and consistent: `cycles` latency samples with
/// ordered percentiles, and throughput = cycles / wall time.
pub fn assert_metrics_consistent(v: &serde_json::Value, cycles: u64) {
    let lat = &v["latency"];
    assert_eq!(lat["samples"], cycles, "{lat}");
    let p = ["p50_us", "p99_us", "p999_us", "max_us"].map(|k| lat[k].as_f64().unwrap_or_else(|| panic!("{k}: {lat}")));
    assert!(p[0] > 0.0 && p.windows(2).all(|w| w[0] <= w[1]), "{lat}");
    let (rate, wall) = (v["cycles_per_s"].as_f64().expect("cycles_per_s"), v["wall_s"].as_f64().expect("wall_s"));
    assert!((rate - cycles as f64 / wall).abs() < 1.0, "cycles_per_s {rate} vs {cycles} / {wall}");
}

/// Runs `bench ARGS` to the end under a [`Watched`] with `limit`.
/// A finished process's status, stdout and stderr, for an assertion's message.
pub fn output_text(o: &Output) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

pub fn bench_output(args: &[&str], limit: Duration) -> Output {
    Watched::spawn(bench(args), limit).wait()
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

/// A child the test waits for later, killed and reaped if the test ends first (a panic).
#[derive(Debug)]
pub struct Reaped(Option<std::process::Child>);

impl Reaped {
    /// Starts `c` with its stdout and stderr piped.
    pub fn spawn(mut c: Command) -> Self {
        c.stdout(Stdio::piped()).stderr(Stdio::piped());
        Reaped(Some(c.spawn().expect("the child starts")))
    }

    pub fn id(&self) -> u32 {
        self.0.as_ref().map_or(0, std::process::Child::id)
    }

    /// Its output once it exits by itself within `within`; killed after that.
    pub fn output_within(mut self, within: Duration) -> Output {
        let mut c = self.0.take().expect("waited once");
        let t = std::time::Instant::now();
        while c.try_wait().expect("wait").is_none() && t.elapsed() < within {
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = c.kill();
        c.wait_with_output().expect("output")
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// hexa-rotor2-fail with its failure made a no-op (rotor 2 stays at 1.0), written into `dir`:
/// only a fault from outside the scenario can fail a rotor.
pub fn healthy_scenario(dir: &Path) -> PathBuf {
    edited_scenario(dir, "hexa-rotor2-fail.toml", "healthy.toml", &[("efficiency = 0.0", "efficiency = 1.0")])
}

/// A real-time run of scenario file `f`, `duration_s` long, recorded into `out`, with more
/// flags (`--json`, an onlooker's `--zenoh EP`), watched for run `id`'s files.
pub fn realtime_run(f: &Path, out: &Path, id: &str, duration_s: &str, more: &[&str], limit: Duration) -> Watched {
    let (f, d) = (f.to_str().expect("utf8"), out.to_str().expect("utf8"));
    let args = ["run", f, "--realtime", "--duration-s", duration_s, "--run-id", id, "--out", d];
    Watched::spawn(bench(args.iter().chain(more)), limit).run(id)
}

/// Whether a run's summary (`plant_timing.faults_applied`) has rotor `rotor`'s fault applied at
/// plant cycle `cycle`.
pub fn rotor_fault_at(summary: &serde_json::Value, cycle: u64, rotor: usize) -> bool {
    let name = format!("rotor: {rotor}");
    summary["plant_timing"]["faults_applied"]
        .as_array()
        .is_some_and(|a| a.iter().any(|f| f[0] == cycle && f[1].as_str().is_some_and(|k| k.contains(&name))))
}

/// The `online` bits of the last `/esc/telemetry` at or before `t_ns` (bit i: rotor i + 1).
pub fn online_at(streams: &BTreeMap<String, Vec<(u64, serde_json::Value)>>, t_ns: u64) -> u64 {
    streams["/esc/telemetry"]
        .iter()
        .filter(|(t, _)| *t <= t_ns)
        .filter_map(|(_, body)| {
            let online = body["online"].as_array()?;
            Some(online.iter().enumerate().map(|(i, b)| u64::from(*b == true) << i).sum::<u64>())
        })
        .next_back()
        .expect("telemetry")
}
