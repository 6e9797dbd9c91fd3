//! A whole CAN HIL flight on the SITL bus instead of vcan: `hexa-rotor2-fail-can` with
//! `[can] iface = "mcast:0:lo"`, the bridge and esc-sim over UDP multicast inside a network
//! namespace of the test's own. A machine without vcan (or UML) flies the CAN path so.

use std::path::PathBuf;

use hil_tests::netns::NetNs;
use hil_tests::{TempDir, bench_exe, edited_scenario, streams};

/// `hexa-rotor2-fail-can` on `mcast:0:lo` with `edits`, flown in `ns` with `clock`; asserts
/// it passed all 7 expectations and returns its run folder.
fn fly(ns: &NetNs, tmp: &TempDir, edits: &[(&str, &str)], clock: &str) -> PathBuf {
    let mut all = vec![("iface = \"vcan0\"", "iface = \"mcast:0:lo\"")];
    all.extend_from_slice(edits);
    let f = edited_scenario(tmp.path(), "hexa-rotor2-fail-can.toml", "s.toml", &all);
    let out_dir = tmp.path().join("run");
    let out = ns
        .command(bench_exe())
        .args(["run", f.to_str().expect("utf8"), clock, "--out", out_dir.to_str().expect("utf8")])
        .output()
        .expect("bench runs");
    let text = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    assert!(text.contains("expectations: 7 passed, 0 failed"), "{text}");
    out_dir
}

#[test]
fn the_can_scenario_flies_on_the_mcast_bus() {
    let Some(ns) = NetNs::new() else { return };
    let tmp = TempDir::new("can-mcast");
    let out_dir = fly(&ns, &tmp, &[], "--lockstep");
    let log = std::fs::read_to_string(out_dir.join("can-bus.log")).expect("the bus capture");
    assert!(log.lines().count() > 1000, "{} captured frames", log.lines().count());
    let tel = &streams(&out_dir.join("run.mcap"))["/esc/telemetry"];
    assert!(tel.len() > 100, "{} ESC telemetry messages recorded", tel.len());
}

#[test]
fn a_bad_sitl_bus_in_a_scenario_is_named_with_its_place() {
    let tmp = TempDir::new("can-mcast-bad");
    let f = edited_scenario(
        tmp.path(),
        "hexa-rotor2-fail-can.toml",
        "s.toml",
        &[("iface = \"vcan0\"", "iface = \"mcast:12\"")],
    );
    let out = hil_tests::bench(["run", f.to_str().expect("utf8")]).output().expect("bench runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("s.toml:") && err.contains("iface") && err.contains("mcast:12"), "{err}");
}

/// Real-time HIL with ESCs that report at 10 Hz, as Sapog does while running: the plant
/// carries each rotor's RPM forward with the motor model between two Status messages (held
/// flat, the flight lost altitude and its safety margin before the failure). The rotor-failure
/// scenario's expectations hold, and the failed rotor's silence is named as stale.
#[test]
fn a_real_time_flight_with_10_hz_escs_meets_the_rotor_failure_expectations() {
    let Some(ns) = NetNs::new() else { return };
    let tmp = TempDir::new("can-mcast-10hz");
    // Sapog-like: 10 Hz and no temperature sensor (NaN in every Status).
    let edit = ("time_constant_s = 0.02", "time_constant_s = 0.02\nstatus_rate_hz = 10.0\ntemperature_sensor = false");
    let out_dir = fly(&ns, &tmp, &[edit], "--realtime");
    let rec = streams(&out_dir.join("run.mcap"));
    let tel = &rec["/esc/telemetry"];
    // About 10 Status per rotor a second: most telemetry samples carry no fresh one.
    let fresh = tel.iter().filter(|(_, v)| v["fresh"][0] == true).count();
    assert!(fresh > 60 && fresh < tel.len() / 4, "{fresh} of {} samples with a fresh rotor-1 Status", tel.len());
    // The NaN temperature is null with its reason, never a number; the rest is data.
    let (_, last) = tel.last().expect("telemetry");
    assert!(last["temperature_k"].as_array().is_some_and(|a| a.len() == 6 && a.iter().all(|v| v.is_null())), "{last}");
    assert!(last["rpm"][0].is_number() && last["current_a"][0].is_number(), "{last}");
    let why = last["not_reported"].as_array().cloned().unwrap_or_default();
    assert!(
        why.iter().any(|e| e["rotor"] == 1
            && e["field"] == "temperature_k"
            && e["reason"].as_str().is_some_and(|r| r.contains("NaN"))),
        "{last}"
    );
    let said = rec["/log"]
        .iter()
        .filter(|(_, l)| l["message"].as_str().is_some_and(|m| m.contains("temperature_k n/a")))
        .count();
    assert_eq!(said, 6, "one n/a line per rotor in /log");
}

/// `[can] command = "rpm"`: the bridge sends RPMCommand and esc-sim takes it; the scenario
/// flies as with RawCommand.
#[test]
fn the_can_scenario_flies_on_rpm_commands() {
    let Some(ns) = NetNs::new() else { return };
    let tmp = TempDir::new("can-mcast-rpm");
    let out_dir = fly(&ns, &tmp, &[("spinup_s = 1.0", "spinup_s = 1.0\ncommand = \"rpm\"")], "--lockstep");
    let log = std::fs::read_to_string(out_dir.join("can-bus.log")).expect("the bus capture");
    // RPMCommand is data type 1031 (0x407), RawCommand 1030 (0x406), priority 8, from node 100.
    assert!(log.contains(" 08040764#") && !log.contains(" 08040664#"), "RPMCommand only");
}
