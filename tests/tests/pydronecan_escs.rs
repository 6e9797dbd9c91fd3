//! `bench esc-test` against ESCs written with pydronecan (tests/python/esc_peer.py) that
//! behave as Sapog and AP_Periph do. Each check runs on both buses: `mcast::` on `mcast:0:lo`
//! in a network namespace of its own, `vcan::` on vcan0.
//! - Sapog-like: asks for any node ID, reports temperature NaN, 10 Hz running and 1 Hz idle,
//!   a start duty. The step profile completes with "temperature not reported", and the ESC
//!   is mapped by its index (3 here), not by a node ID.
//! - AP_Periph-like: drives its motor only after SafetyState says SAFETY_OFF; with the
//!   scenario's `safety_state = false` it never spins and the RPM cut-off ends the test.
//! - `command = "rpm"`: driven by RPMCommand.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

use hil_tests::netns::NetNs;
use hil_tests::{TempDir, bench_exe, repo};

/// Where the test runs: the SITL bus in a network namespace of its own, or vcan0 (under UML
/// where the kernel has no vcan).
enum Bus {
    Mcast(NetNs),
    Vcan,
}

impl Bus {
    fn mcast() -> Option<Self> {
        NetNs::new().map(Bus::Mcast)
    }

    fn vcan() -> Option<Self> {
        hil_tests::vcan_gate("vcan0").then_some(Bus::Vcan)
    }

    fn iface(&self) -> &'static str {
        match self {
            Bus::Mcast(_) => "mcast:0:lo",
            Bus::Vcan => "vcan0",
        }
    }

    fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        match self {
            Bus::Mcast(ns) => ns.command(program),
            Bus::Vcan => Command::new(program),
        }
    }
}

/// The peer, killed on drop; what it printed is in `dir/peer.out`.
struct Peer(Child, PathBuf);

impl Peer {
    fn start(bus: &Bus, dir: &Path, args: &[&str]) -> Option<Self> {
        let probe = bus.command("python3").args(["-c", "import dronecan"]).output();
        if !probe.is_ok_and(|o| o.status.success()) {
            hil_harness::testkit::skip(
                "python3 with dronecan is missing (tools/test installs tools/py-requirements.txt into target/py-venv)",
            );
            return None;
        }
        let out = dir.join("peer.out");
        let mut c = bus.command("python3");
        c.arg(repo().join("tests/python/esc_peer.py")).args(["--uri", bus.iface(), "--timeout", "120"]).args(args);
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

/// The shipped step profile; on vcan at 50 Hz commands, as esc_test_vcan.rs runs, so that a
/// one-CPU UML guest keeps both the bench and the Python ESC on time. `scenario`: another
/// scenario than the shipped one.
fn profile(bus: &Bus, dir: &Path, scenario: Option<&Path>) -> PathBuf {
    let shipped = repo().join("configs/esc-tests/step.toml");
    if let (Bus::Mcast(_), None) = (bus, scenario) {
        return shipped;
    }
    let text = std::fs::read_to_string(&shipped).expect("step profile");
    let from = "scenario = \"../scenarios/hexa-rotor2-fail-can.toml\"";
    assert!(text.contains(from), "the step profile names its scenario");
    let default = repo().join("configs/scenarios/hexa-rotor2-fail-can.toml");
    let mut to = format!("scenario = {:?}", scenario.unwrap_or(&default).display().to_string());
    if let Bus::Vcan = bus {
        to.push_str("\ncommand_rate_hz = 50.0");
    }
    let p = dir.join("step.toml");
    std::fs::write(&p, text.replace(from, &to)).expect("profile");
    p
}

fn esc_test(bus: &Bus, dir: &Path, more: &[&str]) -> Output {
    esc_test_on(bus, dir, None, more)
}

fn esc_test_on(bus: &Bus, dir: &Path, scenario: Option<&Path>, more: &[&str]) -> Output {
    let mut c: Command = bus.command(bench_exe());
    c.arg("esc-test").arg(profile(bus, dir, scenario));
    c.args(["--iface", bus.iface(), "--yes", "--dna-table"]).arg(dir.join("dna.json"));
    c.arg("--out").arg(dir.join("run")).args(more);
    let start = Instant::now();
    let o = c.output().expect("bench runs");
    eprintln!("esc-test {more:?} took {:?}", start.elapsed());
    o
}

use hil_tests::output_text as text;

fn summary(dir: &Path) -> serde_json::Value {
    let t = std::fs::read_to_string(dir.join("run/summary.json")).expect("summary.json");
    serde_json::from_str(&t).expect("JSON")
}

fn a_sapog_like_esc_is_allocated_mapped_by_index_and_completes_without_a_temperature(bus: &Bus) {
    let dir = TempDir::new("py-sapog");
    let Some(peer) = Peer::start(bus, dir.path(), &["--style", "sapog", "--esc-index", "3"]) else { return };
    let o = esc_test(bus, dir.path(), &["--esc", "3"]);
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

/// `[[can.motor]] unique_id`: ESC 3 is the node with that unique ID (its GetNodeInfo answer),
/// whatever node ID the allocator gave it; pinned to another unique ID, its Status is named and
/// the test never starts.
fn an_esc_pinned_by_unique_id_is_the_node_that_has_it(bus: &Bus) {
    const UID: &str = "0123456789abcdef00112233445566ff";
    let dir = TempDir::new("py-uid");
    let Some(peer) = Peer::start(bus, dir.path(), &["--style", "sapog", "--esc-index", "3", "--uid", UID]) else {
        return;
    };
    // `ready_s`: how long esc-test waits for the ESC (allocation included) before it gives up.
    let pinned = |uid: &str, file: &str, ready_s: f64| {
        let motors: String = (0..6)
            .map(|i| {
                let pin = if i == 3 { format!("\nunique_id = \"{uid}\"") } else { String::new() };
                format!("[[can.motor]]\nesc_index = {i}{pin}\n\n")
            })
            .collect();
        let ready = format!("spinup_s = 1.0\nready_timeout_s = {ready_s}");
        let edits = [("spinup_s = 1.0", ready.as_str()), ("[[fault]]", &format!("{motors}[[fault]]"))];
        hil_tests::edited_scenario(dir.path(), "hexa-rotor2-fail-can.toml", file, &edits)
    };
    let o = esc_test_on(bus, dir.path(), Some(&pinned(UID, "pinned.toml", 10.0)), &["--esc", "3"]);
    assert!(o.status.success(), "{}\npeer:\n{}", text(&o), peer.said());
    assert!(text(&o).contains(&format!("ESC 3 (unique ID {UID})")), "{}", text(&o));
    let node = peer.said().lines().find_map(|l| l.strip_prefix("node ").map(str::to_string)).expect("a node ID");
    let s = summary(dir.path());
    assert_eq!(s["esc_nodes"][0]["node"].to_string(), node, "{s}");
    // Pinned to another unique ID: named once with both IDs, and no test.
    let other = "ffeeddccbbaa99887766554433221100";
    std::fs::remove_dir_all(dir.path().join("run")).expect("fresh --out");
    let o = esc_test_on(bus, dir.path(), Some(&pinned(other, "other.toml", 4.0)), &["--esc", "3"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{}", text(&o));
    let named = format!("ESC 3 is pinned to unique ID {other}, node {node} is {UID}");
    assert_eq!(err.matches(&named).count(), 1, "{err}");
    assert!(err.contains(&format!("no node with unique ID {other}")), "{err}");
}

fn an_ap_periph_like_esc_spins_only_after_safety_state(bus: &Bus) {
    let dir = TempDir::new("py-periph");
    let Some(peer) = Peer::start(bus, dir.path(), &["--style", "periph", "--node-id", "50"]) else { return };
    let o = esc_test(bus, dir.path(), &[]);
    assert!(o.status.success(), "{}\npeer:\n{}", text(&o), peer.said());
    assert!(String::from_utf8_lossy(&o.stderr).contains("is node 50 (the ID it asked for)"), "{}", text(&o));
    let (off, spun) = (peer.at("safety off"), peer.at("spinning"));
    assert!(off.is_some() && spun.is_some() && spun > off, "safety off at {off:?}, spinning at {spun:?}");
}

fn without_safety_state_an_ap_periph_like_esc_never_spins_and_the_rpm_cut_off_ends_the_test(bus: &Bus) {
    let dir = TempDir::new("py-periph-safe");
    let Some(peer) = Peer::start(bus, dir.path(), &["--style", "periph"]) else { return };
    let scenario = hil_tests::edited_scenario(
        dir.path(),
        "hexa-rotor2-fail-can.toml",
        "no-safety-state.toml",
        &[("spinup_s = 1.0", "spinup_s = 1.0\nsafety_state = false")],
    );
    let o = esc_test(bus, dir.path(), &["--scenario", scenario.to_str().expect("path")]);
    assert_eq!(o.status.code(), Some(1), "{}\npeer:\n{}", text(&o), peer.said());
    assert!(String::from_utf8_lossy(&o.stderr).contains("cut-off rpm-not-following: ESC 0"), "{}", text(&o));
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(peer.at("spinning"), None, "{}", peer.said());
    assert_eq!(peer.at("safety off"), None, "{}", peer.said());
}

/// `[can] command = "rpm"`: the bench sends RPMCommand (decoded by pydronecan's own types)
/// with the speed each step stands for, and the ESC holds it.
fn an_esc_that_closes_the_speed_loop_is_driven_by_rpm_command(bus: &Bus) {
    let dir = TempDir::new("py-rpm");
    let Some(peer) = Peer::start(bus, dir.path(), &["--style", "sapog"]) else { return };
    let scenario = hil_tests::edited_scenario(
        dir.path(),
        "hexa-rotor2-fail-can.toml",
        "rpm.toml",
        &[("spinup_s = 1.0", "spinup_s = 1.0\ncommand = \"rpm\"")],
    );
    let o = esc_test(bus, dir.path(), &["--scenario", scenario.to_str().expect("path")]);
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

/// Each check on the SITL bus in a namespace, and on vcan (`tools/test` runs `vcan::` under
/// UML where the kernel has no vcan).
macro_rules! on_both_buses {
    ($($name:ident),* $(,)?) => {
        mod mcast {
            $(#[test] fn $name() { if let Some(b) = super::Bus::mcast() { super::$name(&b) } })*
        }
        mod vcan {
            $(#[test] fn $name() { if let Some(b) = super::Bus::vcan() { super::$name(&b) } })*
        }
    };
}

on_both_buses!(
    a_sapog_like_esc_is_allocated_mapped_by_index_and_completes_without_a_temperature,
    an_ap_periph_like_esc_spins_only_after_safety_state,
    an_esc_pinned_by_unique_id_is_the_node_that_has_it,
    without_safety_state_an_ap_periph_like_esc_never_spins_and_the_rpm_cut_off_ends_the_test,
    an_esc_that_closes_the_speed_loop_is_driven_by_rpm_command,
);
