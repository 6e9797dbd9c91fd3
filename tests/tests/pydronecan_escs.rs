//! `bench esc-test` against ESCs written with pydronecan (tests/python/esc_peer.py) that
//! behave as Sapog and AP_Periph do, on `mcast:0:lo` in a network namespace of the test's own:
//! - Sapog-like: asks for any node ID, reports temperature NaN, 10 Hz running and 1 Hz idle,
//!   a start duty. The step profile completes with "temperature not reported", and the ESC
//!   is mapped by its index (3 here), not by a node ID.
//! - AP_Periph-like: drives its motor only after SafetyState says SAFETY_OFF; with the
//!   scenario's `safety_state = false` it never spins and the RPM cut-off ends the test.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

use hil_tests::netns::NetNs;
use hil_tests::{TempDir, bench_exe, repo};

const BUS: &str = "mcast:0:lo";

/// The peer, killed on drop; what it printed is in `dir/peer.out`.
struct Peer(Child, PathBuf);

impl Peer {
    fn start(ns: &NetNs, dir: &Path, args: &[&str]) -> Option<Self> {
        let probe = ns.command("python3").args(["-c", "import dronecan"]).output();
        if !probe.is_ok_and(|o| o.status.success()) {
            hil_harness::testkit::skip(
                "python3 with dronecan is missing (tools/test installs tools/py-requirements.txt into target/py-venv)",
            );
            return None;
        }
        let out = dir.join("peer.out");
        let mut c = ns.command("python3");
        c.arg(repo().join("tests/python/esc_peer.py")).args(["--uri", BUS, "--timeout", "120"]).args(args);
        c.stdout(File::create(&out).expect("log")).stderr(File::create(dir.join("peer.err")).expect("log"));
        Some(Peer(c.spawn().expect("python3 starts"), out))
    }

    fn said(&self) -> String {
        let err = std::fs::read_to_string(self.1.with_file_name("peer.err")).unwrap_or_default();
        format!("{}{err}", std::fs::read_to_string(&self.1).unwrap_or_default())
    }

    /// The time T of its line `what at T`.
    fn at(&self, what: &str) -> Option<f64> {
        self.said().lines().find_map(|l| l.strip_prefix(&format!("{what} at ")).and_then(|t| t.parse().ok()))
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn esc_test(ns: &NetNs, dir: &Path, more: &[&str]) -> Output {
    let mut c: Command = ns.command(bench_exe());
    c.arg("esc-test").arg(repo().join("configs/esc-tests/step.toml"));
    c.args(["--iface", BUS, "--yes", "--dna-table"]).arg(dir.join("dna.json"));
    c.arg("--out").arg(dir.join("run")).args(more);
    let start = Instant::now();
    let o = c.output().expect("bench runs");
    eprintln!("esc-test {more:?} took {:?}", start.elapsed());
    o
}

fn text(o: &Output) -> String {
    format!(
        "{}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn summary(dir: &Path) -> serde_json::Value {
    let t = std::fs::read_to_string(dir.join("run/summary.json")).expect("summary.json");
    serde_json::from_str(&t).expect("JSON")
}

#[test]
fn a_sapog_like_esc_is_allocated_mapped_by_index_and_completes_without_a_temperature() {
    let Some(ns) = NetNs::new() else { return };
    let dir = TempDir::new("py-sapog");
    let Some(peer) = Peer::start(&ns, dir.path(), &["--style", "sapog", "--esc-index", "3"]) else { return };
    let o = esc_test(&ns, dir.path(), &["--esc", "3"]);
    assert!(o.status.success(), "{}\npeer:\n{}", text(&o), peer.said());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("a free ID (it asked for any)"), "{err}");
    assert_eq!(
        err.matches("esc-test: ESC 3: temperature not reported (NaN): its over-temperature cut-off is off").count(),
        1,
        "warned once: {err}"
    );
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("n/a"), "the table says n/a for the temperature: {out}");
    let s = summary(dir.path());
    assert_eq!(s["ending"], "completed", "{s}");
    let said = peer.said();
    let node = said.lines().find_map(|l| l.strip_prefix("node ")).expect("the peer got a node ID");
    assert_eq!(s["esc_nodes"][0], serde_json::json!({"esc": 3, "node": node.parse::<u64>().expect("ID")}), "{s}");
    assert_ne!(node, "23", "not the configured node of ESC 3");
    let rpm: Vec<f64> =
        s["steps"].as_array().expect("steps").iter().map(|r| r["rpm"].as_f64().unwrap_or(0.0)).collect();
    assert!(rpm.len() == 9 && rpm.windows(2).all(|w| w[1] > w[0]), "{rpm:?}");
}

#[test]
fn an_ap_periph_like_esc_spins_only_after_safety_state() {
    let Some(ns) = NetNs::new() else { return };
    let dir = TempDir::new("py-periph");
    let Some(peer) = Peer::start(&ns, dir.path(), &["--style", "periph", "--node-id", "50"]) else { return };
    let o = esc_test(&ns, dir.path(), &[]);
    assert!(o.status.success(), "{}\npeer:\n{}", text(&o), peer.said());
    assert!(String::from_utf8_lossy(&o.stderr).contains("is node 50 (the ID it asked for)"), "{}", text(&o));
    let (off, spun) = (peer.at("safety off"), peer.at("spinning"));
    assert!(off.is_some() && spun.is_some() && spun > off, "safety off at {off:?}, spinning at {spun:?}");
}

#[test]
fn without_safety_state_an_ap_periph_like_esc_never_spins_and_the_rpm_cut_off_ends_the_test() {
    let Some(ns) = NetNs::new() else { return };
    let dir = TempDir::new("py-periph-safe");
    let Some(peer) = Peer::start(&ns, dir.path(), &["--style", "periph"]) else { return };
    let scenario = hil_tests::edited_scenario(
        dir.path(),
        "hexa-rotor2-fail-can.toml",
        "no-safety-state.toml",
        &[("spinup_s = 1.0", "spinup_s = 1.0\nsafety_state = false")],
    );
    let o = esc_test(&ns, dir.path(), &["--scenario", scenario.to_str().expect("path")]);
    assert_eq!(o.status.code(), Some(1), "{}\npeer:\n{}", text(&o), peer.said());
    assert!(String::from_utf8_lossy(&o.stderr).contains("cut-off rpm-not-following: ESC 0"), "{}", text(&o));
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(peer.at("spinning"), None, "{}", peer.said());
    assert_eq!(peer.at("safety off"), None, "{}", peer.said());
}

/// `[can] command = "rpm"`: the bench sends RPMCommand (decoded by pydronecan's own types)
/// with the speed each step stands for, and the ESC holds it.
#[test]
fn an_esc_that_closes_the_speed_loop_is_driven_by_rpm_command() {
    let Some(ns) = NetNs::new() else { return };
    let dir = TempDir::new("py-rpm");
    let Some(peer) = Peer::start(&ns, dir.path(), &["--style", "sapog"]) else { return };
    let scenario = hil_tests::edited_scenario(
        dir.path(),
        "hexa-rotor2-fail-can.toml",
        "rpm.toml",
        &[("spinup_s = 1.0", "spinup_s = 1.0\ncommand = \"rpm\"")],
    );
    let o = esc_test(&ns, dir.path(), &["--scenario", scenario.to_str().expect("path")]);
    assert!(o.status.success(), "{}\npeer:\n{}", text(&o), peer.said());
    assert!(peer.at("rpm command").is_some(), "{}", peer.said());
    let s = summary(dir.path());
    let steps = s["steps"].as_array().expect("steps");
    // Default curves: command ∝ RPM, 10,000 rpm at full scale.
    for r in steps {
        let (c, rpm) = (r["command"].as_f64().expect("command"), r["rpm"].as_f64().expect("rpm"));
        assert!((rpm - c * 10_000.0).abs() < 100.0, "{r}");
    }
    let d = Command::new(bench_exe()).args(["can", "decode"]).arg(dir.path().join("run/can-bus.log")).output();
    let d = String::from_utf8_lossy(&d.expect("decode").stdout).into_owned();
    assert!(d.contains("\"uavcan.equipment.esc.RPMCommand\"") && !d.contains("\"uavcan.equipment.esc.RawCommand\""));
}
