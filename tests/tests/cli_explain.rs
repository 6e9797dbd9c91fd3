//! `bench explain`: a case of a campaign folder flown again and analysed (explain.md,
//! explain.json, the figure), written by `bench campaign` for each missed alarm too; bad
//! input refused with exit 2 and what is wrong.

use std::path::{Path, PathBuf};
use std::time::Duration;

use hil_tests::{TempDir, assert_png_drawn, bench_output, output_text, repo};

const LIMIT: Duration = Duration::from_secs(300);

fn s(p: &Path) -> &str {
    p.to_str().expect("utf8 path")
}

/// Rotors 1+2 (a crash, alarmed) and 1+4 (a sink beyond the bound that recovers) at 3 s, and
/// variant `blind` (every σ_th 0: s = σ ≥ 0 says safe), whose crash is a missed alarm.
/// Cases: 0 shipped r1+2, 1 shipped r1+4, 2 blind r1+2, 3 blind r1+4.
fn flown(d: &TempDir) -> (PathBuf, PathBuf) {
    let base = repo().join("configs/scenarios/hexa-rotor2-fail.toml");
    let c = d.path().join("pairs.toml");
    let body = "after_s = 4.0\n[sweep]\nrotors = [[1, 2], [1, 4]]\nat_s = [3.0]\n\
                [[variant]]\nname = \"shipped\"\n[[variant]]\nname = \"blind\"\nsigma_th = [0.0, 0.0, 0.0]\n";
    std::fs::write(&c, format!("base = {:?}\n{body}", s(&base))).expect("campaign file");
    let out = d.path().join("out");
    let o = bench_output(&["campaign", s(&c), "--out", s(&out)], LIMIT);
    assert_eq!(o.status.code(), Some(1), "the missed alarm fails the campaign: {}", output_text(&o));
    (c, out)
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).expect("explain.json")).expect("json")
}

#[test]
fn a_case_is_flown_again_and_explained_with_its_values() {
    let d = TempDir::new("explain");
    let (_, out) = flown(&d);
    // The campaign analysed its missed alarm where it wrote the case.
    let missed = out.join("cases/000002");
    let md = std::fs::read_to_string(missed.join("explain.md")).expect("explain.md by bench campaign");
    assert!(md.contains("# Case 2: blind/monitor/r1+2/eta0/t3") && md.contains("Verdict **missed_alarm**"), "{md}");
    assert!(md.contains("Miss cause: said safe") && md.contains("σ_th 0: s = σ ≥ 0 says safe"), "{md}");
    assert_png_drawn(&missed.join("explain.png"));

    // A case the sim engine wrote no scenario for: rebuilt from the campaign file the folder
    // names. Rotors 1+2 at 3 s: M1 → M2 at 0.12 s, LAND after the 0.5-s dwell, a crash.
    let o = bench_output(&["explain", s(&out), "0"], LIMIT);
    assert!(o.status.success(), "{}", output_text(&o));
    let text = output_text(&o);
    assert!(text.contains("case 0 shipped/monitor/r1+2/eta0/t3: lost_alarmed"), "{text}");
    let v = json(&out.join("cases/000000/explain.json"));
    assert_eq!(v["case"]["verdict"], "lost_alarmed", "{v}");
    assert_eq!(v["event_s"], 3.0);
    let faults: Vec<(f64, String)> = serde_json::from_value(v["faults"].clone()).expect("faults");
    assert_eq!(faults, [(3.0, "rotor 1 at η 0".to_string()), (3.0, "rotor 2 at η 0".to_string())]);
    let switches = v["mode_switches"].as_array().expect("switches");
    let at = |i: usize| (switches[i]["from"].as_str(), switches[i]["to"].as_str(), switches[i]["t_s"].as_f64());
    assert_eq!((at(0).0, at(0).1), (Some("M1"), Some("M2")), "{switches:?}");
    assert!(at(0).2.is_some_and(|t| (t - 3.124).abs() < 0.01), "{switches:?}");
    assert_eq!((at(1).0, at(1).1), (Some("M2"), Some("LAND")), "{switches:?}");
    assert!(v["crashed"] == true && v["ground_contact_s"].as_f64().is_some_and(|t| t > 3.5 && t < 4.0), "{v}");
    // The allocation clipped the lost rotors' commands at K (the controller does not know).
    assert!(v["saturation"][0]["at_max_pct"].as_f64().is_some_and(|p| p > 50.0), "{v}");
    assert_eq!(v["rerun_differs"], serde_json::Value::Null, "the rerun is the campaign's flight");
    assert_png_drawn(&out.join("cases/000000/explain.png"));

    // By key, and as a case folder; r1+4: the sink passed the bound, the prediction first.
    let o = bench_output(&["explain", s(&out), "shipped/monitor/r1+4/eta0/t3"], LIMIT);
    assert!(o.status.success(), "{}", output_text(&o));
    let o = bench_output(&["explain", s(&out.join("cases/000001"))], LIMIT);
    assert!(o.status.success(), "{}", output_text(&o));
    let v = json(&out.join("cases/000001/explain.json"));
    assert!(v["altitude_loss_m"].as_f64().is_some_and(|l| (l - 0.59).abs() < 0.01), "{v}");
    assert!(v["warning_lead_s"].as_f64().is_some_and(|l| l > 0.0), "the prediction passed the bound first: {v}");
}

#[test]
fn bad_input_is_refused_with_what_is_wrong() {
    let d = TempDir::new("explain-bad");
    let (c, out) = flown(&d);
    let refused = |args: &[&str], want: &str| {
        let o = bench_output(args, LIMIT);
        let text = output_text(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {text}");
        assert!(text.contains(want), "{args:?}: wanted {want:?} in {text}");
    };
    refused(&["explain", s(&d.path().join("nowhere")), "0"], "nowhere: no such folder");
    refused(&["explain", s(&out)], "is a campaign folder: name the case too");
    refused(&["explain", s(&out), "99"], "no case `99` among the 4 cases flown");
    refused(&["explain", s(&out), "shipped/monitor/r9/eta0/t3"], "no case `shipped/monitor/r9/eta0/t3`");
    refused(&["explain", s(d.path())], "not a campaign folder (no campaign.json)");
    refused(&["explain", s(&out.join("cases/000002")), "1"], "give a case folder alone");

    // A broken case scenario: its file, line and column.
    let broken = out.join("cases/000002/scenario.toml");
    std::fs::write(&broken, "airframe = [\n").expect("break it");
    refused(&["explain", s(&out), "2"], &format!("{}:", s(&broken)));

    // The campaign file changed since: not the campaign the folder holds.
    let text = std::fs::read_to_string(&c).expect("campaign");
    std::fs::write(&c, text.replace("after_s = 4.0", "after_s = 3.0")).expect("edit");
    refused(&["explain", s(&out), "1"], "not the campaign");

    // A broken folder: campaign.json that is not one.
    std::fs::write(out.join("campaign.json"), "{").expect("break it");
    refused(&["explain", s(&out), "1"], "campaign.json");
}
