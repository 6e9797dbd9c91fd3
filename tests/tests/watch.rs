//! The live console in a real terminal: `bench run --watch` and `bench watch --run ID` inside
//! tmux (an isolated server per test), read with `capture-pane` and driven with `send-keys`.
//! It shows the switch to M2 as it happens, a key press fails a rotor of a running real-time
//! bench, and a console killed or stopped never takes the run with it.

use std::path::{Path, PathBuf};
use std::time::Duration;

use hil_tests::tmux::{Tmux, shell};
use hil_tests::{TempDir, Watched, bench, run_files, run_id, wait_until};
use serde_json::Value;

const LIMIT: Duration = Duration::from_secs(120);
/// The hang bound of these runs: this machine is shared, and a stall that the default 100 ms
/// would call a hang is no concern of the console's (failures.rs tests hang detection).
const HANG: &str = "1000";
/// One real-time run at a time: two at once on this 2-core machine would stall each other.
static REALTIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// `bench run SCENARIO --realtime [--watch] ...` into `run_dir`.
fn realtime_run(scenario: &str, id: &str, run_dir: &Path, watch: bool) -> Vec<String> {
    let mut a = vec!["run", scenario, "--realtime", "--hang-ms", HANG, "--run-id", id, "--out"];
    a.push(run_dir.to_str().expect("utf8"));
    if watch {
        a.push("--watch");
    }
    a.into_iter().map(str::to_owned).collect()
}

/// The exit code the shell line wrote, once it has.
fn exit_code(dir: &Path, within: Duration) -> i32 {
    let rc = dir.join("rc");
    assert!(wait_until(within, || std::fs::read_to_string(&rc).is_ok_and(|s| s.ends_with('\n'))), "no exit code");
    std::fs::read_to_string(&rc).expect("rc").trim().parse().expect("exit code")
}

/// A hover of the PNPNPN hexacopter with no fault: nothing switches unless someone acts.
fn hover(dir: &Path, seconds: f64) -> PathBuf {
    let af = hil_tests::repo().join("configs/airframes/hexa-du2015-pnpnpn.toml");
    let f = dir.join("hover.toml");
    std::fs::write(&f, format!("airframe = {af:?}\nduration_s = {seconds}\n[[expect]]\nkind = \"no_crash\"\n"))
        .expect("write");
    f
}

fn summary(run_dir: &Path) -> Value {
    let p = run_dir.join("summary.json");
    assert!(wait_until(Duration::from_secs(10), || p.exists()), "no {}", p.display());
    serde_json::from_slice(&std::fs::read(&p).expect("summary")).expect("json")
}

fn switches(v: &Value) -> Vec<String> {
    v["mode_switches"].as_array().expect("switches").iter().map(|w| w["to"].as_str().expect("to").to_owned()).collect()
}

/// The orchestrator's pid from the registry, and then its console child's.
fn orchestrator_and_console(id: &str) -> (u32, u32) {
    let reg = Path::new("/tmp/hil/runs").join(format!("{id}.json"));
    let mut orch = 0;
    assert!(
        wait_until(Duration::from_secs(20), || {
            orch = std::fs::read(&reg)
                .ok()
                .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
                .and_then(|v| v["pid"].as_u64())
                .unwrap_or(0) as u32;
            orch != 0
        }),
        "run {id} never registered"
    );
    let mut console = 0;
    let found = wait_until(Duration::from_secs(20), || {
        console = children(orch)
            .into_iter()
            .find(|&p| {
                std::fs::read(format!("/proc/{p}/cmdline")).is_ok_and(|c| c.split(|b| *b == 0).any(|a| a == b"watch"))
            })
            .unwrap_or(0);
        console != 0
    });
    assert!(found, "orchestrator {orch} started no console");
    (orch, console)
}

fn children(pid: u32) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()))
        .filter(|p| {
            std::fs::read_to_string(format!("/proc/{p}/stat")).ok().is_some_and(|s| {
                s.rsplit_once(')').and_then(|(_, r)| r.split_whitespace().nth(1)?.parse::<u32>().ok()) == Some(pid)
            })
        })
        .collect()
}

fn no_files_left(id: &str) {
    assert!(wait_until(Duration::from_secs(5), || run_files(id).is_empty()), "run {id} left {:?}", run_files(id));
}

/// `bench run --realtime --watch` of the main scenario: the console shows M2 right after
/// the 5-s failure while the run is still going (no summary.json yet), then the final
/// summary; `q` closes it and the orchestrator prints its usual summary.
#[test]
fn the_console_shows_the_switch_to_m2_as_it_happens() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("watch-m2");
    let id = run_id("wm2");
    let run_dir = tmp.path().join("run");
    let cmd = shell(tmp.path(), &realtime_run("hexa-rotor2-fail", &id, &run_dir, true));
    let Some(tmux) = Tmux::start("m2", &cmd) else { return };
    let live = tmux.wait_for("mode M1 at a running cycle", LIMIT, |s| s.contains("mode M1") && s.contains("running"));
    assert!(live.contains("s1 +") && live.contains("σ_th 0.80"), "{live}");
    let m2 = tmux.wait_for("mode M2", LIMIT, |s| s.contains("mode M2"));
    assert!(!run_dir.join("summary.json").exists(), "M2 was shown only after the run:\n{m2}");
    assert!(m2.contains("M1 → M2") && m2.contains("rotor 2 η 0.00") && m2.contains("applied"), "{m2}");
    let t_switch: f64 = m2
        .split("since t = ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no switch time in\n{m2}"));
    assert!((5.0..5.5).contains(&t_switch), "switched at {t_switch}");
    let end = tmux.wait_for("the final summary", LIMIT, |s| s.contains("expectations: 7 passed, 0 failed"));
    assert!(end.contains("final summary") && end.contains("M1 → M2"), "{end}");
    // The screen bench-rig/doc/live-view.md shows.
    println!("--- live screen ---\n{m2}\n--- final screen ---\n{end}");
    tmux.keys(&["q"]);
    assert_eq!(exit_code(tmp.path(), LIMIT), 0, "{}", tmux.screen());
    let after = tmux.wait_for("the orchestrator's summary", LIMIT, |s| s.contains("run folder:"));
    assert!(after.contains("mode switch at t = ") && after.contains("expectations: 7 passed, 0 failed"), "{after}");
    let err = std::fs::read_to_string(tmp.path().join("err.txt")).expect("err");
    assert!(!err.contains("watcher"), "a console closed after the run is no news: {err}");
    assert_eq!(switches(&summary(&run_dir)), ["M2"]);
    no_files_left(&id);
}

/// `bench watch --run ID` beside a `bench run --realtime` of a plain hover: keys fail rotor 2
/// now and restore it at a typed time. Both are echoed with their cycle, the plant applies
/// them at exactly those cycles, and the hover that would have flown M1 throughout switches.
#[test]
fn keys_fail_a_rotor_of_a_running_realtime_bench() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("watch-keys");
    let id = run_id("wky");
    let run_dir = tmp.path().join("run");
    let f = hover(tmp.path(), 9.0);
    let bench_run =
        Watched::spawn(bench(realtime_run(f.to_str().expect("utf8"), &id, &run_dir, false)), LIMIT).run(&id);
    hil_tests::role_pid(&id, "fault-injector", Duration::from_secs(20));
    let Some(tmux) = Tmux::start("keys", &shell(tmp.path(), &["watch", "--run", &id])) else { return };
    let cycle = tmux.fail_rotor(2, LIMIT);
    tmux.keys(&["t", "6", ".", "5", "Enter", "r"]);
    let healed = tmux.wait_for("the echo of rotor 2 restored at 6.5 s", Duration::from_secs(10), |s| {
        s.contains("rotor 2 η 1.00 applies at cycle 6500 (t = 6.500 s)")
    });
    assert!(healed.contains("console"), "{healed}");
    tmux.wait_for("mode M2", LIMIT, |s| s.contains("mode M2"));
    let out = bench_run.wait();
    let v = summary(&run_dir);
    let applied: Vec<(u64, String)> = v["plant_timing"]["faults_applied"]
        .as_array()
        .expect("faults_applied")
        .iter()
        .map(|f| (f[0].as_u64().expect("cycle"), f[1].as_str().expect("fault").to_owned()))
        .collect();
    assert_eq!(
        applied,
        [(cycle, "Rotor { rotor: 2, efficiency: 0.0 }".into()), (6500, "Rotor { rotor: 2, efficiency: 1.0 }".into())],
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(switches(&v).first().map(String::as_str), Some("M2"), "{v}");
    let end = tmux.wait_for("the final summary", LIMIT, |s| s.contains("final summary") && s.contains("run folder"));
    tmux.keys(&["q"]);
    assert_eq!(exit_code(tmp.path(), LIMIT), 0, "{end}");
    no_files_left(&id);
}

/// The console killed (-9, SIGTERM) or stopped (SIGSTOP) in the middle of `bench run
/// --watch`: the run completes as if nothing happened, the orchestrator says so on stderr,
/// hands the terminal back and prints its summary.
#[test]
fn the_run_goes_on_when_its_console_is_killed_or_stopped() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    for (sig, note) in [
        ("-9", "exited (killed by signal 9); the run goes on"),
        ("-TERM", "exited (exit status 130); the run goes on"),
        ("-STOP", "stopped (SIGSTOP); the run goes on"),
    ] {
        let tag = sig.trim_start_matches('-').to_lowercase();
        let tmp = TempDir::new(&format!("watch-{tag}"));
        let id = run_id(&format!("wk{tag}"));
        let run_dir = tmp.path().join("run");
        let f = hover(tmp.path(), 4.0);
        let args = realtime_run(f.to_str().expect("utf8"), &id, &run_dir, true);
        let Some(tmux) = Tmux::start(&tag, &shell(tmp.path(), &args)) else { return };
        let (orch, console) = orchestrator_and_console(&id);
        tmux.wait_for("the console", LIMIT, |s| s.contains("bench watch"));
        std::thread::sleep(Duration::from_millis(1000));
        hil_tests::signal(sig, console);
        assert_eq!(exit_code(tmp.path(), LIMIT), 0, "{sig}: {}", tmux.screen());
        let err = std::fs::read_to_string(tmp.path().join("err.txt")).expect("err");
        assert!(err.contains(&format!("watcher (pid {console}) {note}")), "{sig}: {err}");
        let v = summary(&run_dir);
        assert_eq!((v["ended"].as_str(), v["cycles"].as_u64()), (Some("completed"), Some(4000)), "{sig}: {v}");
        let screen = tmux.wait_for("the orchestrator's summary", LIMIT, |s| s.contains("run folder:"));
        assert!(screen.contains("expectations: 1 passed, 0 failed"), "{sig}: {screen}");
        assert!(!hil_tests::alive(console) && !hil_tests::alive(orch), "{sig}: console or orchestrator left");
        no_files_left(&id);
    }
}

/// `s` then `y` stops the run the way Ctrl-C does (SIGINT to the orchestrator): the console
/// shows the interrupted run's summary, and `bench run` exits 130 once it is closed.
#[test]
fn the_stop_key_ends_the_run_like_ctrl_c() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("watch-stop");
    let id = run_id("wst");
    let run_dir = tmp.path().join("run");
    let f = hover(tmp.path(), 60.0);
    let Some(tmux) =
        Tmux::start("stop", &shell(tmp.path(), &realtime_run(f.to_str().expect("utf8"), &id, &run_dir, true)))
    else {
        return;
    };
    tmux.wait_for("a running hover", LIMIT, |s| s.contains("running") && s.contains("mode M1"));
    tmux.keys(&["s"]);
    tmux.wait_for("the stop question", Duration::from_secs(10), |s| s.contains("stop the run (as Ctrl-C"));
    tmux.keys(&["y"]);
    let end = tmux.wait_for("the interrupted run's summary", LIMIT, |s| s.contains("ended: interrupted"));
    assert!(end.contains("final summary"), "{end}");
    tmux.keys(&["q"]);
    assert_eq!(exit_code(tmp.path(), LIMIT), 130, "{}", tmux.screen());
    assert!(summary(&run_dir)["ended"].as_str().is_some_and(|e| e.starts_with("interrupted")));
    no_files_left(&id);
}

/// Without a terminal both refuse at once with a clear message and exit code 2.
#[test]
fn without_a_terminal_the_console_refuses() {
    for args in [&["watch"][..], &["run", "--watch"][..]] {
        let out = Watched::spawn(bench(args), LIMIT).wait();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("needs a terminal: stdin and stdout must be a TTY"), "{args:?}: {err}");
    }
}
