//! `bench threshold` as a user runs it.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::Output;
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(120);

use hil_harness::Airframe;

fn airframes() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/airframes")
}

fn hexa() -> String {
    airframes().join("hexa-du2015-pnpnpn.toml").to_str().expect("utf8").to_string()
}

fn bench(args: &[&str]) -> Output {
    hil_tests::bench_output(args, LIMIT)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bench-threshold-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).expect("tmp");
    d
}

fn json(out: &Output) -> serde_json::Value {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("json")
}

#[test]
fn json_has_the_documented_fields_and_consistent_counts() {
    let f = hexa();
    let v = json(&bench(&["threshold", "--airframe", &f, "--nd", "5", "--horizon-s", "3", "--table", "--json"]));
    assert_eq!(v["walk"], "table");
    let bins = v["bins"].as_array().expect("bins");
    assert_eq!(bins.len(), 10);
    assert_eq!(bins[0]["lo"], 0.9);
    assert_eq!(bins[5]["lo"], 0.4);
    assert_eq!(bins[5]["hi"], 0.5);
    assert_eq!(bins[9]["lo"], 0.0);
    let total: u64 = bins.iter().map(|b| b["total"].as_u64().expect("total")).sum();
    assert_eq!(total, 625);
    assert_eq!(v["points"], 625);
    let zero = v["sigma_zero"].as_u64().expect("sigma_zero");
    assert_eq!(bins[9]["sigma_zero"].as_u64(), Some(zero));
    assert_eq!(v["simulated"].as_u64(), Some(625 - zero));
    assert!(bins.iter().all(|b| b["stable"].as_u64() <= b["total"].as_u64()));
    assert!(v["sigma_th"].is_f64() && v["seconds"].is_f64());
    assert_eq!(v["interrupted"], false);
    // Definition 2, every point flown: the sup lies in the bin that decided Algorithm 1's
    // value (its upper edge open, but for the closed top bin), at a point of the grid.
    let (th, d2) = (v["sigma_th"].as_f64().expect("σ_th"), &v["definition2"]);
    let sup = d2["sigma_th"].as_f64().expect("definition2");
    let below_edge = sup < th || (th == 1.0 && sup == 1.0);
    assert!(below_edge && sup >= th - 0.1 - 1e-9 && d2["complete"] == true, "{d2} against {th}");
    assert!(d2["index"].as_u64().is_some_and(|i| i < 625) && d2["d"].as_array().is_some_and(|d| d.len() == 4), "{d2}");
}

#[test]
fn output_is_the_same_for_any_thread_count() {
    let f = hexa();
    let run = |threads: &str| {
        let mut v = json(&bench(&[
            "threshold",
            "--airframe",
            &f,
            "--model",
            "m2",
            "--nd",
            "7",
            "--horizon-s",
            "5",
            "--threads",
            threads,
            "--json",
        ]));
        v["seconds"] = serde_json::Value::Null;
        v
    };
    let one = run("1");
    assert_eq!(one, run("2"));
    assert_eq!(one, run("3"));
}

#[test]
fn table_names_the_sigma_zero_points_and_the_threshold() {
    let f = hexa();
    let out = bench(&["threshold", "--airframe", &f, "--nd", "5", "--horizon-s", "3", "--table"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    for want in ["N_total", "N_stable", "Percentage", "[0.4, 0.5)", "[0, 0.1)", "σ1,th = ", "without simulation"] {
        assert!(text.contains(want), "{want} in\n{text}");
    }
}

/// The default walk stops in the bin that decides σ_th: the same σ_th as `--table`, far
/// fewer points, and the table says which bins it did not need.
#[test]
fn deciding_stops_at_the_bin_that_decides() {
    let f = hexa();
    let args = ["threshold", "--airframe", &f, "--nd", "11", "--json"];
    let decide = json(&bench(&args));
    let table = json(&bench(&[&args[..], &["--table"]].concat()));
    assert_eq!(decide["walk"], "decide");
    assert_eq!(decide["sigma_th"], table["sigma_th"]);
    assert_eq!(decide["sigma_th"], 0.8, "the shipped σ1,th of the PNPNPN hexacopter");
    // Definition 2 from the table: an unstable point in [0.7, 0.8); deciding flies fewer
    // points, so its value is only a lower bound.
    let sup = table["definition2"]["sigma_th"].as_f64().expect("definition2");
    assert!((0.7..0.8).contains(&sup) && table["definition2"]["complete"] == true, "{}", table["definition2"]);
    assert_eq!(decide["definition2"]["complete"], false);
    assert!(decide["definition2"]["sigma_th"].as_f64().is_some_and(|s| s <= sup));
    let (d, t) = (decide["simulated"].as_u64().expect("d"), table["simulated"].as_u64().expect("t"));
    assert!(d * 4 < t, "decide simulated {d} of the table's {t}");
    let out = bench(&["threshold", "--airframe", &f, "--nd", "11"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("not simulated: σ_th is decided above (--table for every bin)"), "{text}");
    assert!(!text.contains("[0, 0.1)"), "{text}");
}

#[test]
fn write_sets_one_entry_and_keeps_the_comments() {
    let d = tmp("write");
    let f = d.join("hexa.toml");
    let original = std::fs::read_to_string(hexa()).expect("read");
    std::fs::write(&f, &original).expect("write");
    let path = f.to_str().expect("utf8");
    let v = json(&bench(&["threshold", "--airframe", path, "--model", "m3", "--nd", "5", "--json", "--write"]));
    assert_eq!(v["written"], true);
    let th = v["sigma_th"].as_f64().expect("σ_th");
    let text = std::fs::read_to_string(&f).expect("read");
    let before = Airframe::load(std::path::Path::new(&hexa())).expect("loads").sigma_th;
    assert_eq!(Airframe::load(&f).expect("loads").sigma_th, [before[0], before[1], th]);
    // Only that line changed.
    let changed: Vec<(&str, &str)> = original.lines().zip(text.lines()).filter(|(a, b)| a != b).collect();
    assert_eq!(changed.len(), 1, "{changed:?}");
    assert_eq!(original.lines().count(), text.lines().count());

    // No `sigma_th` entry yet: one is added, the defaults kept for the other models.
    let bare: String = original.lines().filter(|l| !l.starts_with("sigma_th")).map(|l| format!("{l}\n")).collect();
    std::fs::write(&f, &bare).expect("write");
    let v = json(&bench(&["threshold", "--airframe", path, "--model", "m3", "--nd", "5", "--json", "--write"]));
    let text = std::fs::read_to_string(&f).expect("read");
    assert_eq!(Airframe::load(&f).expect("loads").sigma_th, [0.4, 0.4, v["sigma_th"].as_f64().expect("σ_th")]);
    assert!(text.contains("# The hexacopter of Du"));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn csv_lists_every_point() {
    let d = tmp("csv");
    let f = d.join("points.csv");
    let out =
        bench(&["threshold", "--airframe", &hexa(), "--model", "m3", "--nd", "5", "--csv", f.to_str().expect("utf8")]);
    assert!(out.status.success());
    let text = std::fs::read_to_string(&f).expect("csv");
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("index,tau_x_nm,tau_y_nm,sigma,bin_lo,bin_hi,verdict,cycles"));
    assert_eq!(lines.clone().count(), 25);
    assert!(text.contains(",outside_omega,0") && text.contains(",stable,"));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn bad_arguments_exit_2_and_name_the_argument() {
    let f = hexa();
    let cases: &[(&[&str], &str)] = &[
        (&["--nd", "1"], "--nd"),
        (&["--nd", "200"], "--nd 200"),
        (&["--dsigma", "0"], "--dsigma"),
        (&["--dsigma", "1.5"], "--dsigma"),
        (&["--dsigma", "nan"], "--dsigma"),
        (&["--box", "0..30,-1..1,-1..1"], "--box"),
        (&["--box", "0..30,-1..1,-1..1,1..-1"], "axis 4"),
        (&["--box", "0..30,a..1,-1..1,-1..1"], "`a` is not a number"),
        (&["--box", "0:30,-1..1,-1..1,-1..1"], "LO..HI"),
        (&["--model", "m4"], "m4"),
        (&["--horizon-s", "0"], "--horizon-s"),
        (&["--threads", "0"], "--threads"),
        (&["--rate-hz", "100"], "100 Hz"),
        (&["--plant", "quadratic"], "quadratic"),
        (&["--scenario", "no/such/scenario.toml"], "no/such/scenario.toml"),
    ];
    for (extra, want) in cases {
        let mut args = vec!["threshold", "--airframe", &f];
        args.extend_from_slice(extra);
        let out = bench(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains(want), "{extra:?}: `{want}` in {err}");
    }
    let out = bench(&["threshold", "--airframe", "no/such/airframe.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no/such/airframe.toml"));
}

#[test]
fn ctrl_c_prints_the_partial_table() {
    let f = hexa();
    let cmd = hil_tests::bench([
        "threshold",
        "--airframe",
        &f,
        "--nd",
        "31",
        "--threads",
        "1",
        "--rate-hz",
        "1000",
        "--no-early-exit",
    ]);
    // Hours of work if Ctrl-C is not handled: the watchdog ends it.
    let mut child = hil_tests::Watched::spawn(cmd, LIMIT);
    // The handler is installed before this line is printed.
    let mut stderr = BufReader::new(child.stderr());
    let mut line = String::new();
    while !line.contains("Ctrl-C") {
        line.clear();
        assert!(stderr.read_line(&mut line).expect("read") > 0, "bench ended early");
    }
    child.signal("-INT");
    let out = child.wait();
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(130), "{text}");
    assert!(text.contains("N_total") && text.contains("INTERRUPTED"), "{text}");
}

/// The shipped thresholds of `hexa-du2015-pnpnpn.toml` that came from Algorithm 1 (its file
/// says n_d = 21: σ1,th = 0.8 and σ3,th = 0.4) come out the same at n_d = 11. (σ2,th = 0.4 is
/// the seed's eq. 16, not computed; PPNNPN's three are the seed's Table 2 and eq. 16.)
#[test]
fn the_shipped_computed_thresholds_are_reproduced_at_a_small_grid() {
    let f = hexa();
    let shipped = Airframe::load(std::path::Path::new(&f)).expect("airframe").sigma_th;
    assert_eq!(shipped, [0.8, 0.4, 0.4]);
    for (model, i) in [("m1", 0), ("m3", 2)] {
        let v = json(&bench(&["threshold", "--airframe", &f, "--model", model, "--nd", "11", "--json"]));
        assert_eq!(v["sigma_th"].as_f64(), Some(shipped[i]), "{model}: {v}");
    }
}
