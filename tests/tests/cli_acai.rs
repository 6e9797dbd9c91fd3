//! `bench acai` as a user runs it.

use std::path::PathBuf;
use std::process::Output;
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(120);

fn configs() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/airframes")
}

fn bench(args: &[&str]) -> Output {
    hil_tests::bench_output(args, LIMIT)
}

fn json(args: &[&str]) -> serde_json::Value {
    let out = bench(args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("valid JSON")
}

#[test]
fn json_has_every_model_and_field() {
    let f = configs().join("hexa-du2015-pnpnpn.toml");
    let v = json(&["acai", "--airframe", f.to_str().expect("utf8"), "--json"]);
    let rows = v.as_array().expect("array");
    assert_eq!(rows.len(), 3);
    for (row, m) in rows.iter().zip(["m1", "m2", "m3"]) {
        assert_eq!(row["model"], m);
        for k in ["rho", "rho_max", "sigma", "s"] {
            assert!(row[k].is_f64(), "{k} in {row}");
        }
        assert!(row["exact_distance"].is_null(), "hover is inside Ω");
    }
    assert!((rows[0]["sigma"].as_f64().expect("σ") - 1.0).abs() < 1e-9, "symmetric hexa hovers at the centre");
}

#[test]
fn rotor_failure_outside_gives_exact_distance() {
    let f = configs().join("hexa-du2015-ppnnpn.toml");
    let v = json(&["acai", "--airframe", f.to_str().expect("utf8"), "--model", "m1", "--efficiency", "5=0", "--json"]);
    let row = &v[0];
    let rho = row["rho"].as_f64().expect("ρ");
    let exact = row["exact_distance"].as_f64().expect("outside Ω: a distance");
    assert!(rho < 0.0);
    assert!(-rho <= exact + 1e-6);
    assert_eq!(row["sigma"].as_f64(), Some(0.0));
}

/// `bench acai --json` prints Du et al. (2015)'s ρ at hover for every single failure (the
/// table in bench-rig/doc/computation.md, "bench acai"): PNPNPN 0 exactly; PPNNPN 0.7221
/// (rotor 1 or 4), 0.4510 (2 or 3) and −0.2133 (5 or 6, exact distance 0.2133).
#[test]
fn pnpnpn_loses_m1_on_every_failure_ppnnpn_keeps_four() {
    let ppnnpn = [0.7221, 0.4510, 0.4510, 0.7221, -0.2133, -0.2133];
    for (name, want) in [("hexa-du2015-pnpnpn.toml", [0.0; 6]), ("hexa-du2015-ppnnpn.toml", ppnnpn)] {
        let f = configs().join(name);
        for (i, want) in (1..=6).zip(want) {
            let e = format!("{i}=0");
            let v =
                json(&["acai", "--airframe", f.to_str().expect("utf8"), "--model", "m1", "--efficiency", &e, "--json"]);
            let rho = v[0]["rho"].as_f64().expect("ρ");
            if want == 0.0 {
                assert_eq!(rho, 0.0, "{name} rotor {i}");
                // On the boundary: clarabel's distance is zero to its tolerance.
                let exact = v[0]["exact_distance"].as_f64().unwrap_or(0.0);
                assert!(exact < 1e-6, "{name} rotor {i}: exact distance {exact} on ∂Ω");
            } else {
                assert!((rho - want).abs() < 1e-4, "{name} rotor {i}: ρ {rho}, Du 2015 {want}");
            }
            if want < 0.0 {
                let exact = v[0]["exact_distance"].as_f64().expect("outside Ω: the clarabel distance");
                assert!((exact - 0.2133).abs() < 1e-4, "{name} rotor {i}: exact distance {exact}");
            }
        }
    }
}

#[test]
fn explicit_disturbance_and_table_output() {
    let f = configs().join("quad-x-450.toml");
    let out = bench(&["acai", "--airframe", f.to_str().expect("utf8"), "--d", "21.582,0.1,-0.1,0"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("quad-x-450") && text.contains("m1") && text.contains("m3"), "{text}");
}

fn fails_with(args: &[&str], needle: &str) {
    let out = bench(args);
    assert_eq!(out.status.code(), Some(2), "args {args:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "args {args:?}: stderr `{err}` lacks `{needle}`");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bad_input_is_a_clear_error_with_exit_2() {
    let f = configs().join("hexa-du2015-pnpnpn.toml");
    let f = f.to_str().expect("utf8");
    fails_with(&["acai", "--airframe", "no/such.toml"], "no/such.toml");
    fails_with(&["acai", "--airframe", f, "--d", "1,2,3"], "4 comma-separated");
    fails_with(&["acai", "--airframe", f, "--d", "1,2,3,nan"], "not finite");
    fails_with(&["acai", "--airframe", f, "--efficiency", "7=0"], "only 6 rotors");
    fails_with(&["acai", "--airframe", f, "--efficiency", "2=1.5"], "outside [0, 1]");
    fails_with(&["acai", "--airframe", f, "--model", "m4"], "unknown model");
    fails_with(&["acai"], "--airframe");

    let dir = std::env::temp_dir().join(format!("bench-acai-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let bad = dir.join("bad.toml");
    let text = std::fs::read_to_string(f).expect("read").replace("mass_kg = 1.535", "mass_kg = 0.0");
    std::fs::write(&bad, text).expect("write");
    fails_with(&["acai", "--airframe", bad.to_str().expect("utf8")], "bad.toml:");
    fails_with(&["acai", "--airframe", bad.to_str().expect("utf8")], "greater than 0");
    std::fs::remove_dir_all(&dir).ok();
}
