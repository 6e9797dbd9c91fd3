//! The bench against a Cyphal/UDRAL drive written with pycyphal (tests/python/cyphal_drive.py,
//! none of the bench's code), on vcan0: plug-and-play allocation, registers set through
//! `bench can param --protocol cyphal`, `bench esc-test` spinning it, pycyphal decoding every
//! transfer of the capture, and the drive disengaged at zero on every exit path of esc-test.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use hil_tests::{TempDir, bench_exe, output_text as text, repo};

const UID: &str = "c0ffee00112233445566778899aabbcc";

/// The drive, killed on drop; its stdout in `dir/drive.out`, its events in `dir/drive.log`.
struct Drive {
    child: Child,
    dir: PathBuf,
}

impl Drive {
    fn start(dir: &Path) -> Option<Drive> {
        if !hil_tests::pycyphal::available() {
            return None;
        }
        let mut c = Command::new("python3");
        c.arg(repo().join("tests/python/cyphal_drive.py"));
        c.args(["--iface", "vcan0", "--unique-id", UID, "--timeout", "300", "--feedback-max-rate", "50"]);
        c.arg("--store").arg(dir.join("store.json")).arg("--log").arg(dir.join("drive.log"));
        c.stdout(File::create(dir.join("drive.out")).expect("out"))
            .stderr(File::create(dir.join("drive.err")).expect("err"));
        let d = Drive { child: c.spawn().expect("python3 starts"), dir: dir.to_path_buf() };
        d.wait_for(|d| d.said().contains("anonymous") || d.said().contains("node "), 60.0, "the drive to start");
        Some(d)
    }

    fn said(&self) -> String {
        let out = std::fs::read_to_string(self.dir.join("drive.out")).unwrap_or_default();
        out + &std::fs::read_to_string(self.dir.join("drive.err")).unwrap_or_default()
    }

    fn events(&self) -> Vec<serde_json::Value> {
        let log = std::fs::read_to_string(self.dir.join("drive.log")).unwrap_or_default();
        log.lines().filter_map(|l| serde_json::from_str(l).ok()).collect()
    }

    fn wait_for(&self, done: impl Fn(&Drive) -> bool, s: f64, what: &str) {
        let end = Instant::now() + Duration::from_secs_f64(s);
        while !done(self) {
            assert!(Instant::now() < end, "waited {s} s for {what}; drive:\n{}\n{:?}", self.said(), self.events());
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Drive {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn bench(args: &[&str], dir: &Path) -> Output {
    let mut c = Command::new(bench_exe());
    c.args(args).args(["--protocol", "cyphal", "--iface", "vcan0", "--dna-table"]).arg(dir.join("dna.json"));
    c.stdin(Stdio::null()).output().expect("bench runs")
}

/// A scenario whose `[can]` speaks Cyphal, and the shipped `profile` over it, both at 50 Hz: a
/// one-CPU UML guest keeps the Python drive on time at that rate (at 400 Hz, the bench's rate
/// while it arms, the drive falls seconds behind and never sees the step's setpoints).
fn profile(dir: &Path, profile: &str, more: &str) -> PathBuf {
    let airframe = repo().join("configs/airframes/hexa-du2015-pnpnpn.toml");
    let scenario = dir.join("cyphal.toml");
    let s = format!(
        "airframe = {:?}\nduration_s = 12.0\n[can]\niface = \"vcan0\"\nprotocol = \"cyphal\"\ncommand_rate_hz = 50.0\n\
         status_timeout_s = 0.3\ntelemetry_timeout_s = 1.0\ncommand_timeout_s = 2.0\nzero_hold_s = 0.5\n",
        airframe.display().to_string()
    );
    std::fs::write(&scenario, s).expect("scenario");
    let text = std::fs::read_to_string(repo().join("configs/esc-tests").join(profile)).expect("profile");
    let from = "scenario = \"../scenarios/hexa-rotor2-fail-can.toml\"";
    assert!(text.contains(from), "{profile} names its scenario");
    let to = format!("scenario = {:?}\ncommand_rate_hz = 50.0", scenario.display().to_string());
    let p = dir.join(profile);
    std::fs::write(&p, text.replace(from, &to) + more).expect("profile");
    p
}

fn esc_test(profile: &Path, dir: &Path, out: &str) -> Command {
    let mut c = Command::new(bench_exe());
    c.arg("esc-test").arg(profile).args(["--iface", "vcan0", "--yes", "--dna-table"]).arg(dir.join("dna.json"));
    c.arg("--out").arg(dir.join(out)).stdin(Stdio::null());
    c
}

/// The node ID the allocator gave the drive (the DNA table's Cyphal list).
fn allocated(dir: &Path) -> u64 {
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("dna.json")).expect("table")).expect("JSON");
    assert_eq!(t["cyphal"][0]["unique_id"], UID, "GetInfo's unique ID in the table: {t}");
    t["cyphal"][0]["node_id"].as_u64().expect("node id")
}

fn a_pycyphal_drive_is_allocated_configured_and_spun_by_esc_test() {
    let dir = TempDir::new("cy-drive");
    let d = dir.path();
    let Some(drive) = Drive::start(d) else { return };
    let o = bench(&["can", "nodes", "--listen-s", "3"], d);
    assert!(o.status.success(), "{}", text(&o));
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(err.contains("PnP: unique-ID hash") && err.contains("(a free ID)"), "{err}");
    assert!(out.contains("org.example.udral_drive") && out.contains(UID) && out.contains("NOMINAL"), "{out}");
    let node = allocated(d).to_string();
    drive.wait_for(|dr| dr.said().contains(&format!("node {node}")), 10.0, "the drive to run as its node");

    // Its speed at full command, 10000 RPM as the scenario's default curves say; stored.
    let o = bench(&["can", "param", &node, "esc.max_speed", "1047.2", "--save"], d);
    assert!(o.status.success(), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("esc.max_speed = 1047.2 (real32[1])"), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("registers stored"), "{}", text(&o));
    let o = bench(&["can", "param", &node, "esc.index", "256"], d);
    assert_eq!(o.status.code(), Some(2), "refused, not clamped: {}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("256 does not fit natural8"), "{}", text(&o));
    let o = bench(&["can", "param", &node], d);
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("uavcan.pub.dynamics.id = 1203 (natural16[1])"),
        "{}",
        text(&o)
    );

    let o = esc_test(&profile(d, "step.toml", ""), d, "run").output().expect("esc-test");
    assert!(o.status.success(), "{}\ndrive: {:?}", text(&o), drive.events());
    let csv = std::fs::read_to_string(d.join("run/esc-test.csv")).expect("esc-test.csv");
    let rows: Vec<Vec<f64>> =
        csv.lines().skip(1).map(|l| l.split(',').map(|x| x.parse().unwrap_or(f64::NAN)).collect()).collect();
    let at_90: Vec<f64> = rows.iter().filter(|r| (r[2] - 0.9).abs() < 1e-9).map(|r| r[3]).collect();
    let top = at_90.iter().copied().fold(0.0, f64::max);
    assert!((8500.0..=9500.0).contains(&top), "the drive's speed at 90 % as RPM: {top} ({} rows)", at_90.len());
    assert!(rows.iter().all(|r| (r[4] - 16.0).abs() < 1e-6), "the drive's power subject gives the voltage");

    // Every transfer on the bus, the bench's and the drive's, decodes with pycyphal.
    let lines = hil_tests::pycyphal::decode(&d.join("run/can-bus.log"), &hil_tests::pycyphal::plan_types(1), true);
    let s = lines.last().cloned().expect("a summary");
    assert_eq!((s["errors"].as_u64(), s["untyped"].as_u64()), (Some(0), Some(0)), "{s}");
    assert!(s["transfers"].as_u64().is_some_and(|n| n > 300), "{s}");
    drive.wait_for(
        |dr| dr.events().last().is_some_and(|e| e["event"] == "standby" || e["event"] == "setpoint"),
        3.0,
        "the drive to stop",
    );
    let last_engaged = drive.events().iter().rposition(|e| e["event"] == "engaged");
    let last_standby = drive.events().iter().rposition(|e| e["event"] == "standby");
    assert!(last_standby > last_engaged, "{:?}", drive.events());
}

/// esc-test ended by `signal` while the drive spins: the drive ends in STANDBY at zero, by
/// the bench's readiness (a signal it catches) or by UDRAL's own 1-s time-out (one it cannot).
fn ended_by(drive: &Drive, d: &Path, signal: &str, run: &str) {
    let seen = drive.events().len();
    let mut c = esc_test(&profile(d, "endurance.toml", "\n"), d, run);
    let log = d.join(format!("{run}.txt"));
    c.stdout(File::create(&log).expect("log")).stderr(Stdio::from(File::create(&log).expect("log")));
    let mut child = c.spawn().expect("esc-test");
    let said = || std::fs::read_to_string(&log).unwrap_or_default();
    let spinning = |dr: &Drive| {
        dr.events()[seen..].iter().any(|e| e["event"] == "setpoint" && e["value"].as_f64().is_some_and(|v| v > 0.0))
    };
    let end = Instant::now() + Duration::from_secs(30);
    while !spinning(drive) {
        let ended = child.try_wait().expect("try_wait");
        assert!(ended.is_none(), "{signal}: esc-test ended first ({ended:?}): {}\n{:?}", said(), drive.events());
        assert!(Instant::now() < end, "{signal}: no non-zero setpoint in 30 s: {}\n{:?}", said(), drive.events());
        std::thread::sleep(Duration::from_millis(20));
    }
    let t0 = drive.events().last().and_then(|e| e["t"].as_f64()).expect("t");
    let pid = child.id().to_string();
    assert!(Command::new("kill").args(["-s", signal, &pid]).status().expect("kill").success());
    drive.wait_for(
        |dr| dr.events()[seen..].iter().any(|e| e["event"] == "standby"),
        3.0,
        &format!("STANDBY after {signal}"),
    );
    let ev = drive.events();
    let standby = ev[seen..].iter().find(|e| e["event"] == "standby").expect("standby");
    let dt = standby["t"].as_f64().expect("t") - t0;
    let by = if matches!(signal, "KILL" | "STOP") { "timeout" } else { "readiness" };
    assert_eq!(standby["reason"], by, "{signal}: {ev:?}");
    assert!(dt < 2.5, "{signal}: STANDBY {dt} s after the non-zero setpoint was logged");
    let applied = ev.iter().rev().find(|e| e["event"] == "setpoint").expect("setpoint");
    assert_eq!(applied["value"].as_f64(), Some(0.0), "{signal}: the drive's applied setpoint ends at zero: {ev:?}");
    if signal == "STOP" {
        let _ = Command::new("kill").args(["-s", "KILL", &pid]).status();
    }
    let status = child.wait().expect("esc-test ends");
    match signal {
        "TERM" | "HUP" => assert!(!status.success(), "{signal}: {status}: {}", said()),
        _ => assert!(status.code().is_none(), "{signal}: {status}: {}", said()),
    }
}

fn a_cyphal_drive_ends_disengaged_at_zero_on_every_exit_path() {
    let dir = TempDir::new("cy-exit");
    let d = dir.path();
    let Some(drive) = Drive::start(d) else { return };
    let o = bench(&["can", "nodes", "--listen-s", "3"], d);
    assert!(o.status.success(), "{}", text(&o));
    for (i, signal) in ["TERM", "HUP", "KILL", "STOP"].iter().enumerate() {
        ended_by(&drive, d, signal, &format!("run{i}"));
    }
}

mod vcan {
    #[test]
    fn a_pycyphal_drive_is_allocated_configured_and_spun_by_esc_test() {
        if hil_tests::vcan_gate("vcan0") {
            super::a_pycyphal_drive_is_allocated_configured_and_spun_by_esc_test();
        }
    }

    #[test]
    fn a_cyphal_drive_ends_disengaged_at_zero_on_every_exit_path() {
        if hil_tests::vcan_gate("vcan0") {
            super::a_cyphal_drive_ends_disengaged_at_zero_on_every_exit_path();
        }
    }
}
