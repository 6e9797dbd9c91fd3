//! A full disk and a full /dev/shm (issue 27, items 8 and 9), each made for one bench alone in
//! a private mount namespace with a small tmpfs (`hil_tests::mountns`). A disk without room
//! for the recording, or a /dev/shm without room for the run, is refused before anything
//! exists (exit 2, the numbers said); a disk that fills mid-run stops the run with the file
//! named and a summary, and `bench recover` there keeps the original; a /dev/shm that fills
//! before the start fails there with a summary (it killed a role with SIGBUS in flight, or the
//! orchestrator itself, exit 135, its files left), and one that fills in flight costs nothing.

use std::path::Path;
use std::time::{Duration, Instant};

use hil_harness::Scenario;
use hil_tests::mountns::MountNs;
use hil_tests::{TempDir, Watched, bench, bench_exe, edited_scenario, run_id, scenario, wait_until};

const LIMIT: Duration = Duration::from_secs(120);

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// `bench run` of the rotor-failure scenario in `ns`, `clock` and `more` flags, into `out`.
fn run_in(ns: &MountNs, id: &str, out: &Path, more: &[&str]) -> Watched {
    let f = scenario("hexa-rotor2-fail.toml");
    let mut c = ns.command(bench_exe());
    c.args(["run", f.to_str().expect("utf8"), "--run-id", id, "--out", out.to_str().expect("utf8")]).args(more);
    Watched::spawn(c, LIMIT)
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .collect();
    v.sort();
    v
}

/// Waits until `file` is past `bytes` long.
fn grows_past(file: &Path, bytes: u64) {
    let ok = wait_until(Duration::from_secs(30), || std::fs::metadata(file).is_ok_and(|m| m.len() > bytes));
    assert!(ok, "{} never passed {bytes} bytes", file.display());
}

/// No file of run `id` left in the namespace's /dev/shm or /tmp/hil (the last role out may
/// still be removing them).
fn nothing_left(ns: &MountNs, id: &str, what: &str) {
    wait_until(Duration::from_secs(3), || ns.run_files(id).is_empty());
    let left = ns.run_files(id);
    assert!(left.is_empty(), "{what}: {} files of run {id} left, such as {:?}", left.len(), &left[..left.len().min(4)]);
}

#[test]
fn a_disk_without_room_for_the_recording_is_refused_before_the_start() {
    let tmp = TempDir::new("fulldisk");
    let disk = tmp.path().join("disk");
    let Some(ns) = MountNs::new(&[(&disk, "size=1m")]) else { return };
    let (id, out) = (run_id("nodisk"), disk.join("run"));
    let r = run_in(&ns, &id, &out, &["--lockstep"]).run(&id).wait();
    let err = text(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    let said = format!("not enough room in {} for this run: its recording needs about", out.display());
    assert!(err.contains(&said) && err.contains("12000 cycles at 1000 Hz"), "{err}");
    assert!(err.contains("free of 1.0 MiB") && err.contains("nothing was started"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert_eq!(names(&ns.path(&out)), Vec::<String>::new(), "something was written");
}

/// The disk fills 1 MB into a real-time run: it stops with `run.mcap` named, summary.json is
/// written into the room taken for it at the start, and recover in place refuses (no room for
/// its copy) leaving the original as it was; with room made, it recovers and keeps the original.
#[test]
fn a_disk_that_fills_mid_run_ends_it_with_a_summary_and_recover_keeps_the_original() {
    let tmp = TempDir::new("diskfills");
    let disk = tmp.path().join("disk");
    let Some(ns) = MountNs::new(&[(&disk, "size=24m")]) else { return };
    let (id, out) = (run_id("diskfull"), disk.join("run"));
    let mcap = out.join("run.mcap");
    let run = run_in(&ns, &id, &out, &["--realtime"]).run(&id);
    grows_past(&ns.path(&mcap), 1_000_000);
    ns.fill(&disk);
    let r = run.wait();
    let err = text(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{err}");
    let named = format!("cannot write {}", mcap.display());
    assert!(err.contains("recording stopped at cycle") && err.contains(&named), "{err}");
    assert!(err.contains("No space left on device") && err.contains("free of 24.0 MiB"), "{err}");
    assert!(err.contains("keeps the flight up to its last flush, at most 500 ms before"), "{err}");
    assert!(err.contains(&format!("summary in {}", out.join("summary.json").display())), "{err}");
    let summary = std::fs::read(ns.path(&out.join("summary.json"))).expect("summary.json");
    let summary: serde_json::Value = serde_json::from_slice(&summary).expect("summary JSON");
    let ended = summary["ended"].as_str().expect("ended");
    assert!(ended.contains(&named) && summary["cycles"].as_u64() > Some(100), "{summary}");

    let cut = std::fs::read(ns.path(&mcap)).expect("run.mcap");
    let recover = || ns.command(bench_exe()).args(["recover", out.to_str().expect("utf8")]).output().expect("recover");
    let r = recover();
    let err = text(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(err.contains(&format!("not enough room in {} for a recovered copy", out.display())), "{err}");
    assert!(err.contains("the original is left as it is"), "{err}");
    assert_eq!(names(&ns.path(&out)), ["run.mcap", "summary.json"], "a .recovering or more was left");
    assert_eq!(std::fs::read(ns.path(&mcap)).expect("run.mcap"), cut, "the original changed");

    ns.sh(&format!("rm -f {0}/filler {0}/filler2", disk.display()));
    let r = recover();
    assert!(r.status.success() && text(&r.stdout).contains("recovered"), "{}", text(&r.stderr));
    assert_eq!(std::fs::read(ns.path(&out.join("run.mcap.truncated"))).expect("kept"), cut);
    bench_record::record::read(&ns.path(&mcap)).expect("the recovered recording reads");
}

/// 256 KiB killed the orchestrator with SIGBUS (exit 135, 20 files and 40 /tmp/hil entries
/// left); 8 MiB flew on pages it never reserved. Both are refused before any node exists.
#[test]
fn a_dev_shm_without_room_for_the_run_is_refused_before_anything_exists() {
    for (size, shown) in [("256k", "256 KiB free of 256 KiB"), ("8m", "8.0 MiB free of 8.0 MiB")] {
        let tmp = TempDir::new("noshm");
        let Some(ns) =
            MountNs::new(&[(Path::new("/dev/shm"), &format!("size={size}")), (Path::new("/tmp/hil"), "mode=0700")])
        else {
            return;
        };
        let (id, out) = (run_id("noshm"), tmp.path().join("run"));
        let r = run_in(&ns, &id, &out, &["--lockstep", "--duration-s", "1"]).wait();
        let err = text(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{size}: {err}");
        assert!(err.contains("not enough room in /dev/shm for this run: its shared memory takes about"), "{err}");
        assert!(err.contains(shown) && err.contains("nothing was started"), "{size}: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        nothing_left(&ns, &id, size);
        assert_eq!(names(&out), Vec::<String>::new(), "{size}: something was written");
    }
}

/// The run's segments, in the namespace's /dev/shm, once none has come or gone for `quiet`.
fn settled_segments(ns: &MountNs, id: &str, quiet: Duration) -> usize {
    let (start, mut last, mut since) = (Instant::now(), usize::MAX, Instant::now());
    loop {
        let n = ns.run_files(id).iter().filter(|p| p.starts_with(ns.path(Path::new("/dev/shm")))).count();
        if n != last {
            (last, since) = (n, Instant::now());
        } else if n > 0 && since.elapsed() >= quiet {
            return n;
        }
        assert!(start.elapsed() < Duration::from_secs(30), "run {id}: its segments never settled");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// /dev/shm fills while the orchestrator is stopped with every role ready and waiting for the
/// start: the run fails there, before anything flew, with /dev/shm and the sizes named, a
/// summary and nothing left (a role died of SIGBUS in flight before). Then a /dev/shm that
/// fills in flight costs the run nothing: its pages were all taken at the start.
#[test]
fn a_dev_shm_that_fills_fails_at_the_start_not_in_flight() {
    let tmp = TempDir::new("shmfills");
    let Some(ns) = MountNs::new(&[(Path::new("/dev/shm"), "size=48m"), (Path::new("/tmp/hil"), "mode=0700")]) else {
        return;
    };
    let shm = Path::new("/dev/shm");
    let (id, out) = (run_id("shmstart"), tmp.path().join("start"));
    let run = run_in(&ns, &id, &out, &["--lockstep"]);
    let entry = ns.path(&Path::new("/tmp/hil/runs").join(format!("{id}.json")));
    assert!(wait_until(Duration::from_secs(30), || entry.exists()), "run {id} never registered");
    // The roles are started: stopped, the orchestrator holds the start while they get ready.
    run.signal("-STOP");
    let segments = settled_segments(&ns, &id, Duration::from_millis(500));
    ns.fill(shm);
    run.signal("-CONT");
    let r = run.wait();
    let err = text(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{segments} segments: {err}");
    assert!(err.contains("before the start: /dev/shm is full: the run's segment /dev/shm/hil_"), "{err}");
    assert!(err.contains("No space left on device") && err.contains("bytes free of 48.0 MiB"), "{err}");
    assert!(err.contains("nothing flew, and the run's shared memory is removed"), "{err}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary.json")).expect("JSON");
    assert!(summary["ended"].as_str().is_some_and(|e| e.contains("/dev/shm is full")), "{summary}");
    assert_eq!(summary["cycles"], 0, "{summary}");
    nothing_left(&ns, &id, "full before the start");
    ns.sh("rm -f /dev/shm/filler /dev/shm/filler2");

    let (id, out) = (run_id("shmflight"), tmp.path().join("flight"));
    let run = run_in(&ns, &id, &out, &["--lockstep", "--duration-s", "30"]);
    grows_past(&out.join("run.mcap"), 1_000_000);
    ns.fill(shm);
    let r = run.wait();
    let err = text(&r.stderr);
    assert_eq!(r.status.code(), Some(0), "filled in flight: {err}");
    assert!(!err.contains("signal 7"), "{err}");
    nothing_left(&ns, &id, "full in flight");
}

/// `bench run` of scenario file `f` (`cmd`, the bench program to give the arguments to),
/// 3 s in real time with a Foxglove onlooker: the page-rounded bytes of its segments in
/// /dev/shm once it is recording.
fn shm_in_flight(mut cmd: std::process::Command, f: &Path, out: &Path, id: &str) -> u64 {
    let fox = format!("127.0.0.1:{}", hil_tests::foxglove::free_port());
    cmd.args(["run", f.to_str().expect("utf8"), "--realtime", "--duration-s", "3", "--run-id", id, "--foxglove", &fox]);
    cmd.args(["--out", out.to_str().expect("utf8")]);
    let run = Watched::spawn(cmd, LIMIT).run(id);
    grows_past(&out.join("run.mcap"), 200_000);
    let segments = hil_tests::run_files(id).into_iter().filter(|p| p.starts_with("/dev/shm"));
    let used = segments.filter_map(|p| std::fs::metadata(p).ok()).map(|m| m.len().div_ceil(4096) * 4096).sum();
    let r = run.wait();
    assert!(matches!(r.status.code(), Some(0 | 1)), "{}", text(&r.stderr));
    used
}

/// The start-up checks are only as good as their estimates: real runs stay under them (and not
/// far under, or the checks would refuse runs that fit).
#[test]
fn the_room_estimates_hold_for_real_runs() {
    let tmp = TempDir::new("estimates");
    for (name, rate) in [("qball-payload-100g.toml", 1000), ("hexa-rotor2-fail.toml", 250), ("octo-climb.toml", 4000)] {
        let (f, out) = (scenario(name), tmp.path().join(name));
        let id = run_id("estdisk");
        let args =
            ["run", f.to_str().expect("utf8"), "--lockstep", "--duration-s", "8", "--rate-hz", &rate.to_string()];
        let r =
            Watched::spawn(bench(args.iter().chain(&["--run-id", &id, "--out", out.to_str().expect("utf8")])), LIMIT)
                .run(&id)
                .wait();
        assert!(matches!(r.status.code(), Some(0 | 1)), "{name}: {}", text(&r.stderr));
        let written: u64 = names(&out).iter().map(|n| std::fs::metadata(out.join(n)).map_or(0, |m| m.len())).sum();
        let mut s = Scenario::load(&f).expect("scenario");
        (s.rate_hz, s.duration_s) = (rate, 8.0);
        let expected = bench_record::room::expected(&s).bytes;
        assert!(
            written <= expected && expected <= 2 * written,
            "{name} at {rate} Hz: {written} bytes, {expected} expected"
        );
    }
    let f = scenario("hexa-rotor2-fail.toml");
    let used = shm_in_flight(bench::<_, &str>([]), &f, &tmp.path().join("shm"), &run_id("estshm"));
    let expected = hil_harness::bus::expected_shm_bytes(false);
    assert!(used <= expected && expected <= used + used / 5, "{used} bytes of shared memory, {expected} expected");
    // A [can] run, on the SITL bus in a network namespace of the test's own.
    let Some(net) = hil_tests::netns::NetNs::new() else { return };
    let mcast = [("iface = \"vcan0\"", "iface = \"mcast:0:lo\"")];
    let f = edited_scenario(tmp.path(), "hexa-rotor2-fail-can.toml", "can.toml", &mcast);
    let mut cmd = net.command(bench_exe());
    cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
    let used = shm_in_flight(cmd, &f, &tmp.path().join("can"), &run_id("estcan"));
    let expected = hil_harness::bus::expected_shm_bytes(true);
    assert!(
        used <= expected && expected <= used + used / 5,
        "[can]: {used} bytes of shared memory, {expected} expected"
    );
}
