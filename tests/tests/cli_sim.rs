//! `bench sim` as a user runs it.

use std::path::PathBuf;
use std::process::Output;
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(120);

fn scenarios() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios")
}

fn bench(args: &[&str]) -> Output {
    hil_tests::bench_output(args, LIMIT)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bench-sim-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).expect("tmp");
    d
}

#[test]
fn json_summary_has_the_documented_fields() {
    let f = scenarios().join("hexa-rotor2-fail.toml");
    let out = bench(&["sim", f.to_str().expect("utf8"), "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let sw = v["mode_switches"].as_array().expect("switches");
    assert_eq!(sw[0]["from"], "M1");
    assert_eq!(sw[0]["to"], "M2");
    assert!(sw[0]["t_s"].as_f64().expect("t") > 5.0);
    assert_eq!(v["min_s"].as_array().expect("min_s").len(), 3);
    assert!(v["final"]["altitude_m"].is_f64() && v["final"]["tilt_deg"].is_f64());
    assert_eq!(v["crashed"], false);
    assert!(v["expectations"].as_array().expect("list").iter().all(|e| e["passed"] == true && e["name"].is_string()));
}

#[test]
fn csv_is_bit_identical_across_runs() {
    let d = tmp("csv");
    let f = scenarios().join("hexa-rotor2-fail.toml");
    let (a, b) = (d.join("a.csv"), d.join("b.csv"));
    for p in [&a, &b] {
        let out = bench(&["sim", f.to_str().expect("utf8"), "--csv", p.to_str().expect("utf8")]);
        assert!(out.status.success());
    }
    let (x, y) = (std::fs::read(&a).expect("a"), std::fs::read(&b).expect("b"));
    assert!(x.len() > 1_000_000, "a full log: {} bytes", x.len());
    assert!(x == y, "two runs differ");
    let text = String::from_utf8(x).expect("utf8");
    let header = text.lines().next().expect("header");
    for col in ["t_s", "f_cmd6_n", "f6_n", "d1_n", "sigma1", "s3", "mode", "h_meas_m"] {
        assert!(header.split(',').any(|c| c == col), "{col} in {header}");
    }
    assert_eq!(text.lines().count(), 12_001);
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn failed_expectation_exits_non_zero() {
    let d = tmp("fail");
    let f = d.join("impossible.toml");
    let airframe = scenarios().join("../airframes/hexa-du2015-pnpnpn.toml");
    std::fs::write(
        &f,
        format!(
            "airframe = {:?}\nduration_s = 1.0\n[[expect]]\nkind = \"mode_at\"\nt_s = 0.5\nmode = \"M3\"\n",
            airframe.to_str().expect("utf8")
        ),
    )
    .expect("write");
    let out = bench(&["sim", f.to_str().expect("utf8")]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stdout).contains("[FAIL] mode_at"));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn malformed_scenario_names_file_line_and_field() {
    let d = tmp("bad");
    let f = d.join("bad.toml");
    let text = std::fs::read_to_string(scenarios().join("hexa-rotor2-fail.toml"))
        .expect("read")
        .replace("../airframes/", &format!("{}/", scenarios().join("../airframes").display()))
        .replace("efficiency = 0.0", "efficency = 0.0");
    std::fs::write(&f, text).expect("write");
    let out = bench(&["sim", f.to_str().expect("utf8")]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml:") && err.contains("efficency"), "{err}");
    let out = bench(&["sim", "no/such/scenario.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no/such/scenario.toml"));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn qp_allocation_runs_the_failure_scenario() {
    let f = scenarios().join("hexa-rotor2-fail.toml");
    let out = bench(&["sim", f.to_str().expect("utf8"), "--allocation", "qp", "--json"]);
    assert!(out.status.success(), "every expectation holds under QP too: {}", String::from_utf8_lossy(&out.stdout));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["crashed"], false, "{v}");
    assert_eq!(v["mode_switches"][0]["to"], "M2");
}

/// `[controller] switching = false` with `initial_mode`: the model is flown from the start
/// whatever the monitor says (a campaign's forced flight), and `[assess]` reads it.
#[test]
fn a_forced_model_flies_throughout_and_the_assessment_reads_it() {
    let d = tmp("forced");
    let f = hil_tests::edited_scenario(
        &d,
        "hexa-rotor2-fail.toml",
        "forced.toml",
        &[(
            "[observer]",
            "[controller]\nswitching = false\ninitial_mode = \"M2\"\n\n[assess]\nfrom_s = 5.0\n\n[observer]",
        )],
    );
    let out = bench(&["sim", f.to_str().expect("utf8"), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["mode_switches"].as_array().expect("switches").len(), 0, "{v}");
    let a = &v["assessment"];
    assert_eq!(a["final_mode"], "M2", "{a}");
    assert!(a["first_switch"].is_null());
    // After the rotor-2 failure: s1 < 0, s2 > 0 in the window, and M2 holds the altitude.
    assert!(a["mean_s"][0].as_f64().expect("s1") < 0.0 && a["mean_s"][1].as_f64().expect("s2") > 0.0, "{a}");
    assert!(a["min_altitude_m"].as_f64().expect("h") > 0.5, "{a}");
    assert_eq!(a["window_samples"], 1000);
    // LAND is not a mode to start in.
    let bad = hil_tests::edited_scenario(
        &d,
        "hexa-rotor2-fail.toml",
        "land.toml",
        &[("[observer]", "[controller]\ninitial_mode = \"LAND\"\n\n[observer]")],
    );
    let out = bench(&["sim", bad.to_str().expect("utf8")]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("controller.initial_mode"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_dir_all(&d).ok();
}

/// Issue 27, item 15: a value outside the usual span of a lab vehicle loads with one warning
/// that names it; 10,001 faults (a generated file gone wrong) are refused at the first one too
/// many. Both with the file's line and column.
#[test]
fn odd_values_warn_and_too_many_faults_are_refused_at_their_line() {
    let d = tmp("ranges");
    let airframe = scenarios().join("../airframes/hexa-du2015-pnpnpn.toml");
    let base = format!("airframe = {:?}\nduration_s = 0.2\n", airframe.display().to_string());
    let odd = d.join("odd.toml");
    std::fs::write(&odd, format!("{base}[initial]\naltitude_m = 800.0\n")).expect("write");
    let out = bench(&["sim", odd.to_str().expect("utf8")]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning:")).collect();
    assert_eq!(warnings.len(), 1, "{err}");
    assert!(warnings[0].contains("odd.toml:4:14: field `initial.altitude_m`: 800 m is outside the usual"), "{err}");
    let many = d.join("many.toml");
    let fault = "[[fault]]\nat_s = 0.1\nkind = \"rotor\"\nrotor = 1\nefficiency = 1.0\n";
    std::fs::write(&many, format!("{base}{}", fault.repeat(10_001))).expect("write");
    let out = bench(&["sim", many.to_str().expect("utf8")]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    // The faults start at line 3, five lines each: the 10,001st at 3 + 5 · 10,000.
    assert!(err.contains("many.toml:50003:1: field `fault[10000]`: 10001 [[fault]] tables"), "{err}");
    std::fs::remove_dir_all(&d).ok();
}
