//! The modes of Table 1 end to end over real processes: M3 and LAND after a double failure,
//! the upgrade back to M1 when a fault clears, stale verdicts that must not move the plant,
//! and every `bench inject` kind on a running bench, with its real-time metrics.

use std::time::Duration;

use hil_tests::{TempDir, Watched, bench, bench_output, role_pid, run_id, scenario, signal, streams};
use serde_json::Value;

const LIMIT: Duration = Duration::from_secs(180);
const REGISTERED: Duration = Duration::from_secs(20);
/// One real-time run at a time: two at once on this 2-core machine would stall each other
/// past the timing these tests check.
static REALTIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// `bench run NAME --lockstep --json`: its summary and the folder it recorded into.
fn lockstep(name: &str, tag: &str) -> (Value, TempDir) {
    let tmp = TempDir::new(tag);
    let id = run_id(tag);
    let f = scenario(name);
    let args = ["run", f.to_str().expect("utf8"), "--lockstep", "--json", "--run-id", &id];
    let out = Watched::spawn(bench(args.iter().copied().chain(["--out", tmp.path().to_str().expect("utf8")])), LIMIT)
        .run(&id)
        .wait();
    assert!(out.status.success(), "{name}: {}\n{}", text(&out.stdout), text(&out.stderr));
    (serde_json::from_slice(&out.stdout).expect("json summary"), tmp)
}

fn switches(v: &Value) -> Vec<String> {
    v["mode_switches"].as_array().expect("switches").iter().map(|w| w["to"].as_str().expect("to").to_owned()).collect()
}

/// M1 → M2 (rotor 2 fails) → M3 (rotor 1 halves) → LAND, a gentle touchdown, and the motors
/// stopped for good: every command after touchdown is zero, and the rotors spin down to 0.
#[test]
fn a_double_failure_goes_through_m3_to_land_and_disarms() {
    let (v, tmp) = lockstep("hexa-double-failure-land.toml", "land");
    assert_eq!(switches(&v), ["M2", "M3", "LAND"], "{v}");
    assert_eq!(v["landed"], true, "{v}");
    assert_eq!(v["crashed"], false, "{v}");
    let plant = &streams(&tmp.path().join("run.mcap"))["/plant"];
    let landed_at = plant.iter().position(|(_, p)| p["status"]["landed"] == true).expect("a plant sample says landed");
    assert!(landed_at < plant.len() - 1000, "landed only at sample {landed_at} of {}", plant.len());
    let rotors = |p: &Value, k: &str| -> Vec<f64> {
        p[k].as_array().unwrap_or_else(|| panic!("{k}")).iter().map(|x| x.as_f64().expect("f")).collect()
    };
    for (t, p) in &plant[landed_at + 1..] {
        assert!(rotors(p, "f_cmd").iter().all(|&x| x == 0.0), "command after touchdown at t={t} ns: {p}");
    }
    let last = &plant[plant.len() - 1].1;
    assert!(rotors(last, "f_actual").iter().all(|&x| x.abs() < 1e-6), "rotors still spinning at the end: {last}");
}

/// A fault that clears: M1 → M2 at the failure, back to M1 once s1 has recovered.
#[test]
fn a_cleared_fault_upgrades_back_to_m1() {
    let (v, _tmp) = lockstep("hexa-rotor2-recover.toml", "upg");
    assert_eq!(switches(&v), ["M2", "M1"], "{v}");
    let back = v["mode_switches"][1]["t_s"].as_f64().expect("t");
    assert!((8.0..9.5).contains(&back), "back to M1 at t={back}");
    assert!(v["expectations"].as_array().expect("e").iter().all(|e| e["passed"] == true), "{v}");
}

/// The observer stalls for 300 ms (SIGSTOP, under a hang bound of 2 s) while the plant is in
/// M2. The plant flies on in M2 without fresh verdicts (late verdicts, counted); then the
/// observer catches up on its backlog, and the monitor judges those estimates stale by the
/// age of their plant samples: explicit invalid verdicts, counted, that the plant ignores.
#[test]
fn stale_verdicts_keep_the_plant_in_its_mode_and_are_counted() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("stale-verdicts");
    let id = run_id("stv");
    // The shipped failure scenario without its s_sign expectations: an invalid verdict has no
    // s, so those (rightly) fail over the stall.
    let shipped = hil_tests::scenario_text("hexa-rotor2-fail.toml");
    let flight = shipped[..shipped.find("[[expect]]").expect("expectations")].to_owned();
    let f = tmp.path().join("stall.toml");
    let expect = "[[expect]]\nkind = \"switch_within\"\nmode = \"M2\"\nafter_s = 5.0\nwithin_s = 0.5\n\n[[expect]]\nkind = \"no_crash\"\n";
    std::fs::write(&f, flight + expect).expect("write");
    let child = hil_tests::realtime_run(&f, tmp.path(), &id, "8", &["--hang-ms", "2000", "--json"], LIMIT);
    let observer = role_pid(&id, "observer", REGISTERED);
    // The failure is at 5 s and the switch 0.14 s later: stall at about 6.5 s.
    std::thread::sleep(Duration::from_millis(6500));
    signal("-STOP", observer);
    std::thread::sleep(Duration::from_millis(300));
    signal("-CONT", observer);
    let out = child.wait();
    assert!(out.status.success(), "{}\n{}", text(&out.stdout), text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(switches(&v), ["M2"], "the stale verdicts moved the plant: {v}");
    let late = v["plant_timing"]["late_verdicts"].as_u64().expect("late_verdicts");
    assert!(late >= 250, "300 ms without a fresh verdict at 1 kHz, {late} late verdicts counted");
    let invalid = v["invalid_verdicts"].as_u64().expect("invalid_verdicts");
    assert!(invalid >= 200, "a 300-ms backlog answered late, {invalid} invalid verdicts counted: {v}");
    let rec = streams(&tmp.path().join("run.mcap"));
    let stale = rec["/verdict"].iter().filter(|(_, b)| b["reason"] == "STALE_ESTIMATE").count() as u64;
    assert!(stale >= 200 && stale <= invalid, "{stale} stale verdicts recorded, {invalid} counted");
    // Every plant sample after the switch flies M2.
    let after: Vec<&str> = rec["/plant"]
        .iter()
        .filter(|(t, _)| *t > 5_500_000_000)
        .map(|(_, p)| p["mode"].as_str().expect("mode"))
        .collect();
    assert!(!after.is_empty() && after.iter().all(|&m| m == "M2"), "a plant sample left M2");
}

/// Every kind `bench inject` knows, on one running bench: each is accepted, told its cycle,
/// and applied by the plant at exactly that cycle; ESC noise without `[can]` is refused and
/// says why. The run's real-time metrics are all present and consistent.
#[test]
fn every_inject_kind_applies_on_a_running_bench() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("inject-all");
    let af = hil_tests::repo().join("configs/airframes/hexa-du2015-pnpnpn.toml");
    let f = tmp.path().join("hover.toml");
    std::fs::write(&f, format!("airframe = {af:?}\nduration_s = 6.0\n[[expect]]\nkind = \"no_crash\"\n"))
        .expect("write");
    let id = run_id("inja");
    let dir = tmp.path().join("run");
    let args = ["run", f.to_str().expect("utf8"), "--realtime", "--json", "--run-id", &id, "--out"];
    let child = Watched::spawn(bench(args.iter().copied().chain([dir.to_str().expect("utf8")])), LIMIT).run(&id);
    role_pid(&id, "fault-injector", REGISTERED);
    std::thread::sleep(Duration::from_millis(1000));
    let kinds: [(&[&str], &str); 7] = [
        (&["rotor", "3", "--efficiency", "0.8"], "Rotor"),
        (&["payload", "--mass-kg", "0.1", "--offset-m", "0.02,0,0"], "Payload"),
        (&["battery", "--drain-per-s", "0.001"], "Battery"),
        (&["wind", "--velocity-mps", "1,0,0"], "Wind"),
        (&["sensor", "altitude", "--bias", "0.05"], "Sensor"),
        (&["disturbance", "--force-n", "0,0,0.5"], "Disturbance"),
        (&["rotor", "3", "--efficiency", "1.0"], "Rotor"),
    ];
    let mut told = Vec::new();
    for (a, kind) in kinds {
        let mut args = vec!["inject", "--run", &id];
        args.extend_from_slice(a);
        let out = bench_output(&args, LIMIT);
        assert!(out.status.success(), "{a:?}: {}", text(&out.stderr));
        told.push((hil_tests::told_cycle(&out), kind));
        std::thread::sleep(Duration::from_millis(200));
    }
    let noise = bench_output(&["inject", "--run", &id, "esc-noise", "1", "--rpm-sigma", "100"], LIMIT);
    assert_eq!(noise.status.code(), Some(2), "{}", text(&noise.stderr));
    assert!(text(&noise.stderr).contains("[can]"), "{}", text(&noise.stderr));
    let out = child.wait();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    let applied = v["plant_timing"]["faults_applied"].as_array().expect("faults_applied");
    for (cycle, kind) in &told {
        assert!(
            applied.iter().any(|f| f[0].as_u64() == Some(*cycle) && f[1].as_str().is_some_and(|s| s.contains(kind))),
            "{kind} told cycle {cycle}, applied {applied:?}"
        );
    }
    assert_eq!(applied.len(), told.len(), "{applied:?}");

    // Real-time metrics: every cycle ran and was measured, the percentiles are ordered.
    assert_eq!(v["clock"], "Realtime");
    assert_eq!(v["cycles"], 6000);
    hil_tests::assert_metrics_consistent(&v, 6000);
    let t = &v["plant_timing"];
    assert_eq!(t["cycles"], 6000);
    assert_eq!(t["rate_hz"], 1000);
    let j = ["jitter_us_p50", "jitter_us_p99", "jitter_us_max"].map(|k| t[k].as_f64().unwrap_or_else(|| panic!("{k}")));
    assert!(j.windows(2).all(|w| w[0] <= w[1]), "{t}");
    let misses = t["deadline_misses"].as_u64().expect("deadline_misses");
    assert!(misses <= 6000 && t["late_verdicts"].as_u64().is_some(), "{t}");
    // Real time: the wall clock covers the flight (a run cannot finish early).
    let wall = v["wall_s"].as_f64().expect("wall_s");
    // Cycle 0 at 0 s, cycle 5999 at 5.999 s: the run's wall clock spans at least that.
    assert!(wall >= 5.999, "6000 cycles at 1 kHz in {wall} s of wall time");
}
