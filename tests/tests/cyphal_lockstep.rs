//! `hexa-rotor2-fail-cyphal` in lockstep: the bridge and esc-sim speak Cyphal/UDRAL (one
//! setpoint array, readiness, per-drive feedback, power and dynamics). On the SITL bus
//! `mcast:0:lo` in a network namespace of the test's own (`mcast::`, the whole 12 s) it meets
//! the DroneCAN scenario's expectations, repeats itself message by message, and pycyphal
//! (tests/python/cyphal_decode.py) decodes every transfer on the bus with 0 errors, as
//! `bench can decode` does. On vcan0 (`vcan::`, under UML in CI) the shipped scenario flies
//! 6.5 s, past the failure and the switch to M2, twice: the same expectations, the same streams.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use hil_tests::netns::NetNs;
use hil_tests::{TempDir, Watched, bench_exe, edited_scenario, repo, run_id, streams};
use serde_json::Value;

const LIMIT: Duration = Duration::from_secs(600);

fn scenario(dir: &Path) -> PathBuf {
    edited_scenario(dir, "hexa-rotor2-fail-cyphal.toml", "s.toml", &[("iface = \"vcan0\"", "iface = \"mcast:0:lo\"")])
}

fn fly(ns: &NetNs, f: &Path, out: &Path, id: &str) -> std::process::Output {
    let mut c = ns.command(bench_exe());
    let (f, o) = (f.to_str().expect("utf8"), out.to_str().expect("utf8"));
    c.args(["run", f, "--lockstep", "--json", "--out", o, "--run-id", id]);
    c.stdout(Stdio::piped()).stderr(Stdio::piped());
    Watched::spawn(c, LIMIT).run(id).wait()
}

fn text(o: &std::process::Output) -> String {
    hil_tests::output_text(o)
}

/// `bench can decode --protocol cyphal` of `capture` (JSON lines).
fn bench_decode(capture: &Path, scenario: &Path) -> Vec<Value> {
    let o = Command::new(bench_exe())
        .args(["can", "decode", "--protocol", "cyphal", "--scenario"])
        .arg(scenario)
        .arg(capture)
        .output()
        .expect("bench runs");
    assert!(o.status.success(), "{}", text(&o));
    String::from_utf8_lossy(&o.stdout).lines().map(|l| serde_json::from_str(l).expect("a JSON line")).collect()
}

/// The bench's decode agrees with pycyphal's on every transfer: the same transfers in the
/// same order, and the same values of what esc-sim and the bridge sent.
fn assert_decodes_agree(ours: &[Value], theirs: &[Value]) {
    let theirs: Vec<&Value> = theirs.iter().filter(|t| t["port"].is_u64()).collect();
    assert_eq!(ours.len(), theirs.len(), "transfers");
    let num = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    let same = |a: f64, b: f64| a == b || (a.is_nan() && b.is_nan());
    for (i, (o, t)) in ours.iter().zip(&theirs).enumerate() {
        for k in ["kind", "port", "source", "transfer_id", "priority"] {
            assert_eq!(o[k], t[k], "transfer {i}: {k}\nours {o}\npycyphal {t}");
        }
        let (f, v) = (&o["fields"], &t["value"]);
        let pairs: Vec<(f64, f64)> = match o["type"].as_str().unwrap_or("") {
            "reg.udral.physics.dynamics.rotation.PlanarTs.0.1" => vec![(
                num(&f["angular_velocity_rad_s"]),
                num(&v["value"]["kinematics"]["angular_velocity"]["radian_per_second"]),
            )],
            "reg.udral.physics.electricity.PowerTs.0.1" => vec![
                (num(&f["voltage_v"]), num(&v["value"]["voltage"]["volt"])),
                (num(&f["current_a"]), num(&v["value"]["current"]["ampere"])),
            ],
            "reg.udral.service.actuator.common.Feedback.0.1" => {
                vec![(num(&f["demand_factor_pct"]), num(&v["demand_factor_pct"]))]
            }
            "reg.udral.service.actuator.common.sp" => {
                let ours = f["value"].as_array().expect("setpoints");
                let all = v["value"].as_array().expect("setpoints");
                (0..all.len()).map(|k| (ours.get(k).map_or(0.0, num), num(&all[k]))).collect()
            }
            _ => vec![],
        };
        for (a, b) in pairs {
            assert!(same(a, b), "transfer {i}: {a} against pycyphal's {b}\nours {o}\npycyphal {t}");
        }
    }
}

mod mcast {
    use super::*;

    #[test]
    fn rotor_2_drive_fails_the_monitor_switches_to_m2_and_a_rerun_is_identical() {
        let probe = Command::new("python3").args(["-c", "import pycyphal"]).output();
        if !probe.is_ok_and(|o| o.status.success()) {
            hil_harness::testkit::skip(
                "python3 with pycyphal is missing (tools/test installs tools/py-requirements.txt)",
            );
            return;
        }
        let Some(ns) = NetNs::new() else { return };
        let (a, b) = (TempDir::new("cy-ls-a"), TempDir::new("cy-ls-b"));
        let f = scenario(a.path());
        let out = fly(&ns, &f, a.path(), &run_id("cya"));
        assert!(out.status.success(), "{}", text(&out));
        let v: Value = serde_json::from_slice(&out.stdout).expect("json summary");
        assert!(v["expectations"].as_array().expect("e").iter().all(|e| e["passed"] == true), "{v}");
        assert_eq!(v["mode_switches"][0]["to"], "M2", "{v}");

        let sa = streams(&a.path().join("run.mcap"));
        let online = |t_ns| hil_tests::online_at(&sa, t_ns);
        assert_eq!(online(4_000_000_000), 0b11_1111, "every drive online before the failure");
        assert_eq!(online(12_000_000_000), 0b11_1101, "rotor 2's drive offline after it went silent");
        // The drives' power subject: the pack's voltage reaches the recording.
        let volts = &sa["/esc/telemetry"].last().expect("telemetry").1["voltage_v"][0];
        assert!(volts.as_f64().is_some_and(|v| (10.0..20.0).contains(&v)), "voltage {volts}");

        // pycyphal reads every transfer: the bench's setpoints and readiness, the drives' subjects.
        let lines =
            hil_tests::pycyphal::decode(&a.path().join("can-bus.log"), &hil_tests::pycyphal::plan_types(6), true);
        let s = lines.last().cloned().expect("a summary");
        assert_eq!(s["errors"], 0, "{s}");
        let setpoints = lines.iter().filter(|l| l["port"] == 1100 && l["type"].is_string()).count();
        assert!(setpoints >= 12_000, "one setpoint a cycle: {setpoints} ({s})");
        let untyped: Vec<&Value> = lines.iter().filter(|l| l["port"].is_u64() && l["type"].is_null()).collect();
        assert!(untyped.iter().all(|l| l["port"] == 6200), "only esc-sim's answers have no standard type");
        let ours = bench_decode(&a.path().join("can-bus.log"), &f);
        assert_decodes_agree(&ours, &lines);

        let out2 = fly(&ns, &f, b.path(), &run_id("cyb"));
        assert!(out2.status.success(), "second run: {}", text(&out2));
        let parted = hil_tests::first_differences(&sa, &streams(&b.path().join("run.mcap")));
        assert!(parted.is_empty(), "the rerun differs:\n{parted}");
    }
}

mod vcan {
    use super::*;

    fn fly(out: &Path, id: &str) -> std::process::Output {
        let f = repo().join("configs/scenarios/hexa-rotor2-fail-cyphal.toml");
        let (f, o) = (f.to_str().expect("utf8"), out.to_str().expect("utf8"));
        let mut c = Command::new(bench_exe());
        c.args(["run", f, "--lockstep", "--duration-s", "6.5", "--json", "--out", o, "--run-id", id]);
        c.stdout(Stdio::piped()).stderr(Stdio::piped());
        Watched::spawn(c, LIMIT).run(id).wait()
    }

    #[test]
    fn the_cyphal_scenario_meets_its_expectations_and_a_rerun_is_identical() {
        if !hil_tests::vcan_gate("vcan0") {
            return;
        }
        let (a, b) = (TempDir::new("cy-vc-a"), TempDir::new("cy-vc-b"));
        let out = fly(a.path(), &run_id("cyva"));
        assert!(out.status.success(), "{}", text(&out));
        let v: Value = serde_json::from_slice(&out.stdout).expect("json summary");
        let e = v["expectations"].as_array().expect("expectations");
        assert!(e.len() == 7 && e.iter().all(|e| e["passed"] == true), "{v}");
        let sa = streams(&a.path().join("run.mcap"));
        assert_eq!(hil_tests::online_at(&sa, 6_500_000_000), 0b11_1101, "rotor 2's drive offline after 5 s");
        let out2 = fly(b.path(), &run_id("cyvb"));
        assert!(out2.status.success(), "second run: {}", text(&out2));
        let parted = hil_tests::first_differences(&sa, &streams(&b.path().join("run.mcap")));
        assert!(parted.is_empty(), "the rerun differs:\n{parted}");
    }
}
