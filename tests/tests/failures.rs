//! The failure matrix of a bench run, over real processes, real signals and real iceoryx2:
//! for each case the named error, the exit code, a bound on the shutdown time, no process
//! left (by PID) and no file left in /dev/shm or under the root path.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use bench_record::record::read;
use hil_tests::{
    TempDir, Watched, alive, bench, bench_exe, bench_output, edited_scenario, is_root, role_pid, run_files, run_id,
    scenario, signal, skip,
};
use serde_json::Value;

const LIMIT: Duration = Duration::from_secs(120);
const REGISTERED: Duration = Duration::from_secs(20);
const ROLES: [&str; 4] = ["plant", "observer", "monitor", "fault-injector"];
/// From the signal to the orchestrator's exit. The run stops at the 100-ms hang bound (real
/// time) or 1 s (lockstep); the rest is the roles' shutdown and the recorder's finish. Under
/// the 5-s SIGKILL grace and the 5-s give-up of a blocked delivery: a role that waits either
/// out fails the case (a lockstep plant blocked on a full tap did, 4 runs in 10, at 5.2 s).
const STOPPED_WITHIN: Duration = Duration::from_secs(3);

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A run whose processes and files must all be gone 2 s after the orchestrator's exit (after
/// an orchestrator's kill -9 the last role to leave removes the files).
fn start(id: &str, dir: &Path, clock: &str, seconds: &str) -> Watched {
    let f = scenario("hexa-rotor2-fail.toml");
    let (f, dir) = (f.to_str().expect("utf8"), dir.to_str().expect("utf8"));
    let cmd = bench(["run", f, clock, "--duration-s", seconds, "--run-id", id, "--out", dir]);
    Watched::spawn(cmd, LIMIT).run(id).grace(Duration::from_secs(2))
}

/// Waits until none of `pids` is alive; false if one still is after `within`.
fn all_gone(pids: &[u32], within: Duration) -> bool {
    hil_tests::wait_until(within, || !pids.iter().any(|&p| alive(p)))
}

fn summary(dir: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(dir.join("summary.json")).expect("summary.json written")).expect("json")
}

/// Starts a run, waits until it flies, sends `sig` to `target` (a role, or "orchestrator"),
/// and returns the run's exit code, stderr and the time from the signal to its exit. The
/// wait checks that every process of the run and every file of it is gone within 2 s.
fn fail_run(tag: &str, clock: &str, target: &str, sig: &str, dir: &Path) -> (Option<i32>, String, Duration) {
    let id = run_id(tag);
    // Long enough to be still flying when the signal comes: lockstep runs ≈ 45× real time.
    let child = start(&id, dir, clock, if clock == "--lockstep" { "600" } else { "30" });
    for r in ROLES {
        role_pid(&id, r, REGISTERED);
    }
    // Well into the flight, past the start-up handshake.
    std::thread::sleep(Duration::from_millis(1500));
    let pid = if target == "orchestrator" { child.pid() } else { role_pid(&id, target, REGISTERED) };
    signal(sig, pid);
    if (target, sig) == ("orchestrator", "-STOP") {
        // Stopped past either clock's hang bound, then continued: timed from the SIGCONT.
        std::thread::sleep(Duration::from_secs(2));
        signal("-CONT", pid);
    }
    let t = Instant::now();
    // A role told to stop leaves at its next receive, also while its samples keep coming
    // (lockstep): an observer once flew on for seconds after its SIGTERM.
    let stop = !matches!(sig, "-9" | "-STOP");
    let left = !stop || target == "orchestrator" || hil_tests::wait_until(Duration::from_secs(1), || !alive(pid));
    let out = child.wait();
    assert!(left, "{clock} {target} {sig}: the role was still running 1 s after the signal");
    let took = t.elapsed();
    // Every ending but the orchestrator's own death takes the run out of the registry.
    let entry = Path::new(hil_harness::bus::DEFAULT_ROOT).join("runs").join(format!("{id}.json"));
    let kept = (target, sig) != ("orchestrator", "-9") && entry.exists();
    assert!(!kept, "{clock} {target} {sig}: {} left", entry.display());
    if sig == "-STOP" {
        let _ = Command::new("kill").args(["-CONT", &pid.to_string()]).status();
    }
    (out.status.code(), text(&out.stderr), took)
}

/// The whole matrix: every role × {kill -9, SIGSTOP, SIGTERM} and the orchestrator ×
/// {kill -9, SIGSTOP then SIGCONT, SIGTERM, SIGHUP, SIGQUIT}, in real time and in lockstep, one
/// case after another
/// (in parallel a loaded 2-core machine would stall real-time roles past the hang bound).
/// SIGHUP and SIGQUIT to a role are one case each: they take the SIGTERM path.
#[test]
fn the_failure_matrix() {
    let mut cases = Vec::new();
    for clock in ["--realtime", "--lockstep"] {
        for role in ROLES {
            for sig in ["-9", "-STOP", "-TERM"] {
                cases.push((clock, role, sig));
            }
        }
        for sig in ["-9", "-STOP", "-TERM", "-HUP", "-QUIT"] {
            cases.push((clock, "orchestrator", sig));
        }
    }
    cases.push(("--realtime", "plant", "-HUP"));
    cases.push(("--lockstep", "observer", "-QUIT"));
    for (clock, target, sig) in cases {
        let case = format!("{clock} {target} {sig}");
        let tmp = TempDir::new("matrix");
        let (code, err, took) = fail_run("mtx", clock, target, sig, tmp.path());
        assert!(took < STOPPED_WITHIN, "{case}: stopped after {took:?}: {err}");
        // Every role left on its SIGTERM; none was killed after the grace.
        assert!(!err.contains("after SIGTERM; killed"), "{case}: {err}");
        let mcap = tmp.path().join("run.mcap");
        match (target, sig) {
            ("orchestrator", "-9") => {
                let r = bench_output(&["recover", tmp.path().to_str().expect("utf8")], LIMIT);
                assert!(r.status.success(), "{case}: {}", text(&r.stderr));
            }
            ("orchestrator", "-STOP") => {
                // Named as the orchestrator's stop, not blamed on the role found behind after it
                // (issue 27, item 13); ended within the hang bound of the SIGCONT (the bound above).
                let named = "orchestrator stopped (SIGSTOP) for";
                assert_eq!(code, Some(1), "{case}: {err}");
                assert!(err.contains(named) && !err.contains("role "), "{case}: {err}");
                let s = summary(tmp.path());
                assert!(s["ended"].as_str().expect("ended").starts_with(named), "{case}: {s}");
            }
            ("orchestrator", sig) => {
                let named = format!("interrupted (SIG{})", &sig[1..]);
                assert_eq!(code, Some(130), "{case}: {err}");
                assert!(err.contains(&named), "{case}: {err}");
                let s = summary(tmp.path());
                assert!(s["ended"].as_str().expect("ended").starts_with(&named), "{case}: {s}");
            }
            (role, sig) => {
                let named = match sig {
                    "-9" => format!("role {role} died (killed by signal 9)"),
                    "-STOP" => format!("role {role} hung at cycle"),
                    _ => format!("role {role} exited early (exit status 0)"),
                };
                assert_eq!(code, Some(1), "{case}: {err}");
                assert!(err.contains(&named), "{case}: {err}");
                let s = summary(tmp.path());
                assert!(s["ended"].as_str().expect("ended").contains(&named), "{case}: {s}");
            }
        }
        assert!(!read(&mcap).unwrap_or_else(|e| panic!("{case}: {e:#}")).is_empty(), "{case}: empty recording");
        println!("{case}: {took:?}");
    }
}

#[test]
fn the_roles_die_with_a_killed_orchestrator() {
    let tmp = TempDir::new("kill9orch");
    let id = run_id("k9o");
    let child = start(&id, tmp.path(), "--realtime", "30");
    let pids: Vec<u32> = ROLES.iter().map(|r| role_pid(&id, r, REGISTERED)).collect();
    std::thread::sleep(Duration::from_millis(2500));
    signal("-9", child.pid());
    // PR_SET_PDEATHSIG: SIGTERM to every role as the orchestrator dies; each stops at once.
    assert!(
        all_gone(&pids, Duration::from_millis(1000)),
        "orphans: {:?}",
        pids.iter().filter(|&&p| alive(p)).collect::<Vec<_>>()
    );
    // And the last role to leave removes the run's shared memory (the wait checks it).
    let _ = child.wait();
    // The recording lost its summary with its writer; `bench recover` rebuilds it from the
    // chunks flushed every 0.5 s. About 2 s were flown: at most about 1 s may be lost.
    let mcap = tmp.path().join("run.mcap");
    assert!(read(&mcap).is_err(), "a killed recorder cannot have written its summary");
    let out = bench_output(&["recover", tmp.path().to_str().expect("utf8")], LIMIT);
    assert!(out.status.success() && text(&out.stdout).contains("recovered"), "{}", text(&out.stderr));
    let plant = read(&mcap).expect("recovered file reads").into_iter().filter(|m| m.topic == "/plant").count();
    assert!(plant >= 1000, "only {plant} plant samples recovered");
    // The run's context survives too: its start (so log times still mean something) and the
    // scenario attached.
    let kept = bench_record::record::embedded(&mcap).expect("recovered file reads");
    assert!(kept.run_start_ns().is_some_and(|t| t > 0), "{:?}", kept.metadata);
    assert!(kept.attachments.iter().any(|a| a.name.starts_with("scenario/")), "no scenario attached after recovery");
    assert!(tmp.path().join("run.mcap.truncated").exists());
    let again = bench_output(&["recover", tmp.path().to_str().expect("utf8")], LIMIT);
    assert!(text(&again.stdout).contains("complete"), "{}", text(&again.stdout));
    the_next_run_sweeps_the_dead_entry(&id);
}

/// A `kill -9`'d orchestrator cannot remove its registry entry (issue 27, item 11): the next
/// `bench run` does, and so it does an entry whose pid a later process took and a
/// half-written `.json.new`.
fn the_next_run_sweeps_the_dead_entry(killed: &str) {
    let runs = Path::new(hil_harness::bus::DEFAULT_ROOT).join("runs");
    let reused = runs.join(format!("{}.json", run_id("reuse")));
    // This test's own pid, said to be a run's from 1970: alive, but started after that run.
    let entry = serde_json::json!({"run_id": run_id("reuse"), "pid": std::process::id(), "scenario": "x",
        "out": "/nonexistent", "started_utc_ns": 1_000_000_000u64, "n_rotors": 6, "roles": []});
    std::fs::write(&reused, entry.to_string()).expect("plant an entry");
    let half = runs.join(format!("{}.json.new", run_id("half")));
    std::fs::write(&half, b"{\"run_id\": \"ha").expect("plant a half entry");
    let ok = Command::new("touch").args(["-d", "2 minutes ago"]).arg(&half).status().expect("touch");
    assert!(ok.success());
    let tmp = TempDir::new("sweep");
    let id = run_id("swp");
    // 50 cycles: too short for the scenario's expectations (exit 1), long enough to start.
    let out = start(&id, tmp.path(), "--lockstep", "0.05").wait();
    assert!(tmp.path().join("summary.json").exists(), "{:?}: {}", out.status, text(&out.stderr));
    for f in [runs.join(format!("{killed}.json")), reused, half] {
        let kept = f.exists();
        let _ = std::fs::remove_file(&f);
        assert!(!kept, "{} survived the next bench run", f.display());
    }
}

/// A run killed whole (orchestrator and roles at once, a CI job cancelled) whose nodes lost
/// their details files: the next run's sweep cleans them with iceoryx2's process-wide config,
/// which printed "No config file was loaded" on stderr (issue 27, item 20). Now quiet, and
/// the dead run is gone.
#[test]
fn sweeping_a_dead_run_prints_no_iceoryx2_warning() {
    let tmp = TempDir::new("quiet");
    let id = run_id("qui");
    let child = start(&id, tmp.path(), "--realtime", "30").files_may_stay();
    let _ = role_pid(&id, "monitor", REGISTERED);
    std::thread::sleep(Duration::from_millis(500));
    // Its own process group: every process of the run at once.
    let ok = Command::new("kill").args(["-9", "--", &format!("-{}", child.pid())]).status().expect("kill");
    assert!(ok.success());
    let _ = child.wait();
    let details: Vec<_> =
        run_files(&id).into_iter().filter(|f| f.to_string_lossy().ends_with("node.details")).collect();
    assert!(!details.is_empty(), "no node details of the killed run: {:?}", run_files(&id));
    for f in &details {
        std::fs::remove_file(f).expect("remove a node's details");
    }
    let next = TempDir::new("quiet2");
    let out = start(&run_id("qu2"), next.path(), "--lockstep", "0.05").wait();
    let err = text(&out.stderr);
    assert!(next.path().join("summary.json").exists(), "{:?}: {err}", out.status);
    assert!(!err.contains("No config file was loaded") && !err.contains("[W]"), "{err}");
    assert!(run_files(&id).is_empty(), "the dead run was not swept: {:?}", run_files(&id));
}

#[test]
fn a_run_longer_than_the_limit_is_refused_at_load() {
    let tmp = TempDir::new("toolong");
    let f = scenario("hexa-rotor2-fail.toml");
    let long = edited_scenario(
        tmp.path(),
        "hexa-rotor2-fail.toml",
        "long.toml",
        &[("duration_s = 12.0", "duration_s = 1e12")],
    );
    for args in [
        vec!["run", f.to_str().expect("utf8"), "--duration-s", "1e12"],
        vec!["run", long.to_str().expect("utf8")],
        vec!["sim", long.to_str().expect("utf8")],
    ] {
        let out = bench_output(&args, LIMIT);
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("1000000000000 s at 1000 Hz") && err.contains("limit of 1000000000 "), "{args:?}: {err}");
    }
}

/// A bad run id is a usage error (exit 2) that names the argument, before a run folder or
/// anything else exists; the other commands that join a run refuse it the same way.
#[test]
fn a_bad_run_id_is_refused_before_anything_is_made() {
    let tmp = TempDir::new("badid");
    let out_dir = tmp.path().join("out");
    let f = scenario("hexa-rotor2-fail.toml");
    let o = out_dir.to_str().expect("utf8");
    for (args, why) in [
        (vec!["run", f.to_str().expect("utf8"), "--run-id", "bad id!", "--out", o], "only ASCII letters and digits"),
        (vec!["run", f.to_str().expect("utf8"), "--run-id", "abcdefghijklmnopqrstu", "--out", o], "1 to 20 characters"),
        (vec!["inject", "--run", "x!", "rotor", "3", "--efficiency", "0"], "only ASCII letters and digits"),
        (vec!["watch", "--run", ""], "1 to 20 characters"),
    ] {
        let out = bench_output(&args, LIMIT);
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("invalid value") && err.contains(why), "{args:?}: {err}");
        assert!(!out_dir.exists(), "{args:?} made {}", out_dir.display());
    }
}

/// Every file of a running bench, in /dev/shm and under the root path, is owner-only:
/// bus::Ipc never opens its global management segment to others (bench_root.rs races for it).
#[test]
fn a_running_bench_shares_memory_with_its_owner_only() {
    use std::os::unix::fs::PermissionsExt;
    let tmp = TempDir::new("perm");
    let id = run_id("prm");
    let child = start(&id, tmp.path(), "--realtime", "30");
    let _ = role_pid(&id, "monitor", REGISTERED);
    std::thread::sleep(Duration::from_millis(500));
    let files = run_files(&id);
    let open: Vec<_> = files
        .iter()
        .filter(|f| std::fs::symlink_metadata(f).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o077 != 0))
        .collect();
    signal("-TERM", child.pid());
    let _ = child.wait();
    assert!(files.len() > 10, "the run's files were not found: {files:?}");
    assert!(open.is_empty(), "files readable by others: {open:?}");
}

/// A file planted with a run's prefix (another user pre-creating it) is refused, not adopted.
#[test]
fn a_pre_created_file_with_the_runs_prefix_is_refused() {
    let tmp = TempDir::new("planted");
    let id = run_id("pln");
    let planted = std::path::PathBuf::from(format!("/dev/shm/hil_{id}_planted"));
    std::fs::write(&planted, b"x").expect("plant");
    let f = scenario("hexa-rotor2-fail.toml");
    let out = bench_output(
        &["run", f.to_str().expect("utf8"), "--run-id", &id, "--out", tmp.path().to_str().expect("utf8")],
        LIMIT,
    );
    let _ = std::fs::remove_file(&planted);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("refusing to join files this run did not create") && err.contains("planted"), "{err}");
}

fn rss_kb(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.trim().trim_end_matches(" kB").trim().parse().ok())
}

/// 10⁶ lockstep cycles (1000 s of flight): every cycle recorded, none lost (a gap fails the
/// lockstep run itself), and the orchestrator's memory flat. About a minute: `--ignored`.
#[test]
#[ignore = "soak: 10^6 cycles, about a minute; run with --ignored"]
fn a_million_lockstep_cycles_keep_memory_flat_and_lose_nothing() {
    let tmp = TempDir::new("soak");
    let id = run_id("sok");
    let child = start(&id, tmp.path(), "--lockstep", "1000");
    let pid = child.pid();
    let _ = role_pid(&id, "plant", REGISTERED);
    let t = Instant::now();
    let mut samples = Vec::new();
    while alive(pid) && t.elapsed() < Duration::from_secs(600) {
        if let Some(kb) = rss_kb(pid) {
            samples.push((t.elapsed().as_secs_f64(), kb));
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    let out = child.wait();
    // The status too: a run killed by a signal writes no stderr.
    assert!(out.status.success(), "{:?}: {}{}", out.status, text(&out.stderr), text(&out.stdout));
    let s = summary(tmp.path());
    assert_eq!(s["cycles"], 1_000_000, "{s}");
    let bytes = std::fs::read(tmp.path().join("run.mcap")).expect("recording");
    let stats = mcap::Summary::read(&bytes).expect("summary").and_then(|m| m.stats).expect("statistics");
    let plant_channel = mcap::Summary::read(&bytes)
        .expect("summary")
        .and_then(|m| m.channels.values().find(|c| c.topic == "/plant").map(|c| c.id))
        .expect("/plant");
    assert_eq!(stats.channel_message_counts[&plant_channel], 1_000_000);
    // Flat: from a quarter of the run to its end the orchestrator grows by under 16 MB.
    let n = samples.len();
    assert!(n >= 8, "too few RSS samples: {samples:?}");
    let (early, late) = (samples[n / 4].1, samples.iter().map(|s| s.1).max().unwrap_or(0));
    println!(
        "orchestrator RSS: {early} kB at a quarter, at most {late} kB; {n} samples over {:.0} s",
        t.elapsed().as_secs_f64()
    );
    assert!(late < early + 16_384, "RSS grew from {early} kB to {late} kB: {samples:?}");
}

/// Another user cannot see into or touch a root bench: `bench list` and `bench inject` say
/// "permission denied" and whose it is, not "no bench is running".
#[test]
fn another_user_is_told_the_bench_is_not_theirs() {
    if !is_root() {
        skip("needs root to act as another user (setpriv)");
        return;
    }
    let tmp = TempDir::new("nobody");
    let id = run_id("nbd");
    let child = start(&id, tmp.path(), "--realtime", "30");
    let _ = role_pid(&id, "monitor", REGISTERED);
    let as_nobody = |args: &[&str]| {
        let mut c = Command::new("setpriv");
        c.args(["--reuid", "65534", "--regid", "65534", "--clear-groups"]).arg(bench_exe()).args(args);
        c.current_dir("/").stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
        Watched::spawn(c, LIMIT).wait()
    };
    let list = as_nobody(&["list"]);
    let inject = as_nobody(&["inject", "rotor", "1", "--efficiency", "0.5"]);
    signal("-TERM", child.pid());
    let _ = child.wait();
    for out in [list, inject] {
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains("permission denied") && err.contains("is owned by root"), "{err}");
    }
}
