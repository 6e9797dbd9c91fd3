//! The failure matrix over Cyphal: `hexa-rotor2-fail-cyphal` in real time on the SITL bus
//! `mcast:0:lo` in a network namespace of the test's own, with the can-bridge killed (-9),
//! stopped (SIGSTOP) or terminated (SIGTERM), and with the observer killed. Each ends as a
//! failure naming the role, with nothing of the run left; where the bridge can still act
//! (SIGTERM, another role failing) its last setpoints are zero, held, and its last readiness
//! is STANDBY, as pycyphal reads the capture.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hil_tests::netns::NetNs;
use hil_tests::{TempDir, Watched, bench_exe, edited_scenario, role_pid, run_id};
use serde_json::Value;

const LIMIT: Duration = Duration::from_secs(300);

/// The bridge's (node 100) setpoints as (time, all zero) and its last readiness, by pycyphal.
fn bridge_side(capture: &Path) -> (Vec<(f64, bool)>, Option<u64>) {
    let lines = hil_tests::pycyphal::decode(capture, &hil_tests::pycyphal::plan_types(0), false);
    let ours = |l: &&Value| l["source"] == 100 && l["error"].is_null();
    let setpoints = lines
        .iter()
        .filter(ours)
        .filter(|l| l["port"] == 1100)
        .map(|l| {
            let zero = l["value"]["value"].as_array().is_some_and(|v| v.iter().all(|x| x.as_f64() == Some(0.0)));
            (l["t"].as_f64().unwrap_or(0.0), zero)
        })
        .collect();
    let readiness = lines.iter().filter(ours).rfind(|l| l["port"] == 1101).and_then(|l| l["value"]["value"].as_u64());
    (setpoints, readiness)
}

fn case(ns: &NetNs, target: &str, sig: &str) {
    let dir = TempDir::new(&format!("cyfail-{target}{sig}"));
    let f = edited_scenario(
        dir.path(),
        "hexa-rotor2-fail-cyphal.toml",
        "s.toml",
        &[("iface = \"vcan0\"", "iface = \"mcast:0:lo\"")],
    );
    let id = run_id(&format!("cf{}{}", &target[..2], sig.trim_start_matches('-').to_lowercase()));
    let mut c = ns.command(bench_exe());
    c.args(["run", f.to_str().expect("utf8"), "--out", dir.path().to_str().expect("utf8"), "--run-id", &id]);
    c.stdout(Stdio::piped()).stderr(Stdio::piped());
    let child = Watched::spawn(c, LIMIT).run(&id);
    for r in ["plant", "observer", "monitor", "can-bridge", "esc-sim"] {
        role_pid(&id, r, Duration::from_secs(60));
    }
    let capture = dir.path().join("can-bus.log");
    let start = Instant::now();
    while std::fs::metadata(&capture).map_or(0, |m| m.len()) < 300_000 {
        assert!(start.elapsed() < Duration::from_secs(120), "{target}: the run never flew");
        std::thread::sleep(Duration::from_millis(100));
    }
    let pid = role_pid(&id, target, Duration::from_secs(1));
    assert!(Command::new("kill").args([sig, &pid.to_string()]).status().expect("kill").success());
    let out = child.wait();
    if sig == "-STOP" {
        let _ = Command::new("kill").args(["-CONT", &pid.to_string()]).stderr(Stdio::null()).status();
    }
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{target} {sig}: {err}");
    let named = match sig {
        "-9" => vec![format!("role {target} died")],
        // A stopped bridge holds the plant up too: in real time the orchestrator may see the
        // plant's missing progress first and name it (a known misattribution, issue 27's note).
        "-STOP" => vec![format!("role {target} hung"), "role plant hung".to_string()],
        _ => vec![format!("role {target}")],
    };
    assert!(named.iter().any(|n| err.contains(n.as_str())), "{target} {sig}: {err}");
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).expect("summary.json"))
            .expect("JSON");
    assert!(summary.is_object(), "{summary}");
    if target != "can-bridge" || sig == "-TERM" {
        let (setpoints, readiness) = bridge_side(&capture);
        let last_live = setpoints.iter().rposition(|(_, zero)| !zero).expect("the drives were commanded");
        let zeros = &setpoints[last_live + 1..];
        assert!(zeros.len() >= 2, "{target} {sig}: no zero setpoints at the end");
        let held = zeros[zeros.len() - 1].0 - zeros[0].0;
        assert!(held >= 0.25, "{target} {sig}: zero setpoints for only {held:.3} s");
        assert_eq!(readiness, Some(2), "{target} {sig}: the last readiness is STANDBY (2)");
    }
}

mod mcast {
    use super::*;

    #[test]
    fn every_failure_of_the_cyphal_bridge_ends_the_run_and_leaves_the_drives_standby_at_zero() {
        let probe = Command::new("python3").args(["-c", "import pycyphal"]).output();
        if !probe.is_ok_and(|o| o.status.success()) {
            hil_harness::testkit::skip(
                "python3 with pycyphal is missing (tools/test installs tools/py-requirements.txt)",
            );
            return;
        }
        let Some(ns) = NetNs::new() else { return };
        for (target, sig) in
            [("can-bridge", "-TERM"), ("can-bridge", "-9"), ("can-bridge", "-STOP"), ("observer", "-9")]
        {
            case(&ns, target, sig);
        }
    }
}
