//! `bench esc-test` against firmware we did not write: AM32's SITL with a fresh EEPROM (node
//! ID 0, `REQUIRE_ARMING` 1) on `mcast:0:lo` inside a network namespace of the test's own.
//! The bench allocates it a node ID, finds it by its ESC index, arms it (ArmingStatus and
//! zero throttle for the arm hold), spins it through the shipped step profile and ends at
//! zero and disarmed; a cut-off fires on it; killed mid-spin, the bench leaves it stopped.
//!
//! AM32 takes about 1.3 cores, so these tests run one at a time (a lock), and the bench runs
//! at `--esc-speed` a little below the SITL's `--speedup`, which this VM holds (about 0.22).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use hil_tests::am32::{self, Am32Esc, EscOptions};
use hil_tests::netns::NetNs;
use hil_tests::{TempDir, bench_exe, repo};

const BUS: &str = "mcast:0:lo";
const SPEEDUP: f64 = 0.25;
const ESC_SPEED: &str = "0.2";

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn esc_test(ns: &NetNs, dir: &Path, profile: &Path, out: &Path) -> Command {
    let mut c = ns.command(bench_exe());
    c.args(["esc-test"]).arg(profile);
    c.args(["--iface", BUS, "--esc-speed", ESC_SPEED, "--yes", "--dna-table"]).arg(dir.join("dna.json"));
    c.arg("--out").arg(out);
    c
}

use hil_tests::output_text as text;

/// The capture's messages of one type, decoded by `bench can decode`.
fn captured(run: &Path, type_name: &str) -> Vec<serde_json::Value> {
    let o = Command::new(bench_exe()).args(["can", "decode"]).arg(run.join("can-bus.log")).output().expect("decode");
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["type"] == type_name)
        .collect()
}

/// What the bench last told the ESCs: zero throttle and disarmed.
fn assert_ended_zero_and_disarmed(run: &Path) {
    let raw = captured(run, "uavcan.equipment.esc.RawCommand");
    let last = raw.last().expect("RawCommands in the capture");
    assert!(last["fields"]["cmd"].as_array().expect("cmd").iter().all(|c| c == 0), "last command {last}");
    for t in ["uavcan.equipment.safety.ArmingStatus", "ardupilot.indication.SafetyState"] {
        let m = captured(run, t);
        assert_eq!(m.first().map(|m| m["fields"]["status"].clone()), Some(255.into()), "{t} armed first");
        assert_eq!(m.last().map(|m| m["fields"]["status"].clone()), Some(0.into()), "{t} disarmed last");
    }
}

/// The shipped step profile, with `edits` to its `[cutoff]` and the scenario path made
/// absolute, in `dir`.
fn profile(dir: &Path, cutoff_edits: &[(&str, &str)]) -> PathBuf {
    let src = repo().join("configs/esc-tests/step.toml");
    let mut t = std::fs::read_to_string(&src).expect("step profile");
    let scenario = repo().join("configs/scenarios/hexa-rotor2-fail-can.toml");
    t = t.replace("\"../scenarios/hexa-rotor2-fail-can.toml\"", &format!("{:?}", scenario.display().to_string()));
    for (from, to) in cutoff_edits {
        assert!(t.contains(from), "{from} in the step profile");
        t = t.replace(from, to);
    }
    let p = dir.join("step.toml");
    std::fs::write(&p, t).expect("profile");
    p
}

fn summary(run: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).expect("summary.json")).expect("JSON")
}

#[test]
fn am32_is_armed_spun_through_the_step_profile_and_left_at_zero_and_disarmed() {
    let _one = ONE_AT_A_TIME.lock();
    let Some(ns) = NetNs::new() else { return };
    let Some(elf) = am32::build() else { return };
    let dir = TempDir::new("am32-step");
    let esc = Am32Esc::start(&ns, &elf, dir.path(), 0, &EscOptions { node_id: None, speedup: Some(SPEEDUP) });
    let run = dir.path().join("run");
    let started = Instant::now();
    let o = esc_test(&ns, dir.path(), &repo().join("configs/esc-tests/step.toml"), &run).output().expect("runs");
    eprintln!("esc-test took {:?}", started.elapsed());
    assert!(o.status.success(), "{}\nAM32:\n{}", text(&o), esc.log());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("DNA: unique ID") && err.contains("a free ID (it asked for any)"), "{err}");
    let s = summary(&run);
    assert_eq!(s["ending"], "completed", "{s}");
    let node = s["esc_nodes"][0]["node"].as_u64().expect("ESC 0's node");
    assert!((1..=125).contains(&node), "an allocated ID: {s}");
    // The RPM rises with the command, step by step.
    let rpm: Vec<f64> =
        s["steps"].as_array().expect("steps").iter().map(|r| r["rpm"].as_f64().unwrap_or(0.0)).collect();
    assert_eq!(rpm.len(), 9, "{s}");
    assert!(rpm[0] > 300.0 && rpm.windows(2).all(|w| w[1] > w[0]), "RPM per step {rpm:?}");
    let csv = std::fs::read_to_string(run.join("esc-test.csv")).expect("esc-test.csv");
    assert!(csv.lines().count() > 50, "{csv}");
    assert_ended_zero_and_disarmed(&run);
}

#[test]
fn an_over_current_cut_off_fires_on_am32() {
    let _one = ONE_AT_A_TIME.lock();
    let Some(ns) = NetNs::new() else { return };
    let Some(elf) = am32::build() else { return };
    let dir = TempDir::new("am32-cutoff");
    let esc = Am32Esc::start(&ns, &elf, dir.path(), 0, &EscOptions { node_id: None, speedup: Some(SPEEDUP) });
    // AM32's model draws about 2.6 A at half throttle.
    let p = profile(dir.path(), &[("max_current_a = 40.0", "max_current_a = 1.0")]);
    let run = dir.path().join("run");
    let o = esc_test(&ns, dir.path(), &p, &run).output().expect("runs");
    assert_eq!(o.status.code(), Some(1), "{}\nAM32:\n{}", text(&o), esc.log());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("cut-off over-current: ESC 0:"), "{err}");
    let s = summary(&run);
    assert_eq!(s["cutoff"]["name"], "over-current", "{s}");
    assert_ended_zero_and_disarmed(&run);
}

/// AM32's `--verbose` state lines: (rpm, armed) of each.
fn states(log: &str) -> Vec<(u32, u32)> {
    let field = |l: &str, k: &str| {
        l.split_whitespace().find_map(|w| w.strip_prefix(k)).and_then(|v| v.parse::<u32>().ok()).unwrap_or(0)
    };
    log.lines().filter(|l| l.starts_with("SITL t=")).map(|l| (field(l, "rpm="), field(l, "armed="))).collect()
}

#[test]
fn killing_the_bench_mid_spin_leaves_am32_stopped_and_disarmed() {
    let _one = ONE_AT_A_TIME.lock();
    let Some(ns) = NetNs::new() else { return };
    let Some(elf) = am32::build() else { return };
    let dir = TempDir::new("am32-kill");
    let esc = Am32Esc::start(&ns, &elf, dir.path(), 0, &EscOptions { node_id: None, speedup: Some(SPEEDUP) });
    let p = profile(dir.path(), &[("settle_s = 0.3", "settle_s = 5.0")]);
    let mut bench = esc_test(&ns, dir.path(), &p, &dir.path().join("run"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("esc-test starts");
    let spinning = |log: &str| states(log).last().is_some_and(|s| s.0 > 300);
    let t0 = Instant::now();
    while !spinning(&esc.log()) {
        assert!(t0.elapsed() < Duration::from_secs(120), "AM32 never spun:\n{}", esc.log());
        assert!(bench.try_wait().expect("wait").is_none(), "esc-test ended before AM32 spun:\n{}", esc.log());
        std::thread::sleep(Duration::from_millis(200));
    }
    bench.kill().expect("kill -9");
    let _ = bench.wait();
    let lines_at_kill = states(&esc.log()).len();
    // Its own RawCommand time-out (0.25 s of its time) zeroes it, and its signal loss (0.5 s)
    // reboots it disarmed: a few seconds of wall time at this speed.
    let t1 = Instant::now();
    loop {
        let after: Vec<(u32, u32)> = states(&esc.log()).into_iter().skip(lines_at_kill).collect();
        if after.iter().any(|&(rpm, armed)| rpm == 0 && armed == 0) {
            eprintln!("AM32 stopped and disarmed {:?} after the kill", t1.elapsed());
            break;
        }
        assert!(t1.elapsed() < Duration::from_secs(30), "AM32 still spinning or armed after the kill: {after:?}");
        std::thread::sleep(Duration::from_millis(200));
    }
}
