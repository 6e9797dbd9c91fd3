//! `bench campaign` as CI and a lab engineer run it: both engines, shards and merge, the
//! baseline, Ctrl-C and resume, JUnit read by a JUnit reader, bad input.

use std::path::{Path, PathBuf};
use std::time::Duration;

use hil_harness::testkit::{Watched, run_files, wait_until};
use hil_tests::{TempDir, bench, bench_output, repo};

const LIMIT: Duration = Duration::from_secs(300);

fn campaigns() -> PathBuf {
    repo().join("configs/campaigns")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf8 path")
}

/// A campaign file in `dir` whose base is the shipped PNPNPN rotor-failure scenario.
fn campaign(dir: &Path, name: &str, body: &str) -> PathBuf {
    let base = repo().join("configs/scenarios/hexa-rotor2-fail.toml");
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, format!("base = {:?}\n{body}", s(&base))).expect("campaign file");
    p
}

fn summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("json")
}

/// The cases with the run engine's latency left out, which the sim engine has not, and the
/// predicted sink, which only the sim engine has (bench run's verdict samples do not carry it).
fn cases_without_latency(v: &serde_json::Value) -> Vec<serde_json::Value> {
    let mut cases = v["cases"].as_array().expect("cases").clone();
    for c in &mut cases {
        let o = c.as_object_mut().expect("case");
        for k in ["latency_p50_us", "latency_p99_us", "sink_m", "sink_said_within"] {
            o.remove(k);
        }
    }
    cases
}

/// Processes whose command line mentions `needle` (the roles of a run engine's cases name
/// their scenario file, which is under the campaign folder).
fn processes_mentioning(needle: &str) -> Vec<u32> {
    let mut v = Vec::new();
    for e in std::fs::read_dir("/proc").expect("/proc").flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else { continue };
        if let Ok(cmd) = std::fs::read(e.path().join("cmdline"))
            && String::from_utf8_lossy(&cmd).contains(needle)
        {
            v.push(pid);
        }
    }
    v
}

#[test]
fn sim_and_run_engines_give_the_same_case_results() {
    let d = TempDir::new("camp-engines");
    let c = campaign(
        d.path(),
        "pair",
        "after_s = 2.5\n[sweep]\nrotors = [[2], [3]]\nefficiency = [0.0, 0.75]\nat_s = [2.0]\n",
    );
    let (sim, run) = (d.path().join("sim"), d.path().join("run"));
    let out = bench_output(&["campaign", s(&c), "--out", s(&sim)], LIMIT);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let w = Watched::spawn(bench(["campaign", s(&c), "--engine", "run", "--jobs", "2", "--out", s(&run)]), LIMIT);
    let campaign_pid = w.pid();
    let out = w.wait();
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let (a, b) = (summary(&sim), summary(&run));
    assert_eq!(a["cases_done"], 4);
    assert_eq!(b["engine"], "run");
    assert_eq!(cases_without_latency(&a), cases_without_latency(&b), "the engines disagree");
    // The run engine measured the monitor path of every case; the sim engine has none. The
    // predicted sink is the other way round.
    for c in a["cases"].as_array().expect("cases") {
        assert!(c["sink_m"][0].as_f64().is_some() && c["sink_said_within"].is_boolean(), "{c}");
    }
    for c in b["cases"].as_array().expect("cases") {
        assert!(c["sink_m"][0].is_null() && c["sink_said_within"].is_null(), "{c}");
        assert!(c["latency_p50_us"].as_f64().is_some_and(|l| l > 0.0), "{c}");
        assert!(c["latency_p99_us"].as_f64() >= c["latency_p50_us"].as_f64(), "{c}");
    }
    assert!(a["cases"][0]["latency_p50_us"].is_null());
    // Rotor 2 at η 0: the monitor switches to M2 (the seed's scenario); at η 0.75 it stays in M1.
    let by_key = |k: &str| a["cases"].as_array().expect("cases").iter().find(|c| c["key"] == k).cloned();
    let full = by_key("shipped/monitor/r2/eta0/t2").expect("r2 eta0");
    assert_eq!((full["switch_to"].as_str(), full["outcome"].as_str()), (Some("M2"), Some("safe in M2")), "{full}");
    let half = by_key("shipped/monitor/r2/eta0.75/t2").expect("r2 eta0.75");
    assert_eq!(half["outcome"], "safe in M1", "{half}");
    // Nothing of the four runs is left: no process, no shared memory.
    let dir = d.path().display().to_string();
    assert!(processes_mentioning(&dir).is_empty(), "left running: {:?}", processes_mentioning(&dir));
    for i in 0..4 {
        let id = format!("c{campaign_pid}x{i}");
        assert!(run_files(&id).is_empty(), "run {id} left {:?}", run_files(&id));
    }
}

#[test]
fn three_shards_merge_into_the_outputs_of_one_run_byte_for_byte() {
    let d = TempDir::new("camp-shards");
    let c = campaigns().join("ci-regression.toml");
    let whole = d.path().join("whole");
    let out = bench_output(&["campaign", s(&c), "--out", s(&whole)], LIMIT);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mut dirs = Vec::new();
    for k in 1..=3 {
        let dir = d.path().join(format!("shard{k}"));
        let out = bench_output(&["campaign", s(&c), "--shard", &format!("{k}/3"), "--out", s(&dir)], LIMIT);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v = summary(&dir);
        assert_eq!(v["cases_done"], 8, "shard {k}");
        assert_eq!(v["complete"], false);
        dirs.push(dir);
    }
    let merged = d.path().join("merged");
    let mut args = vec!["campaign".to_string(), "merge".into()];
    args.extend(dirs.iter().map(|p| s(p).to_string()));
    args.extend(["--out".into(), s(&merged).into()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = bench_output(&args, LIMIT);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["summary.json", "campaign.csv", "junit.xml", "failure-matrix-shipped.svg", "failure-matrix-shipped.png"] {
        let (x, y) = (std::fs::read(whole.join(f)).expect(f), std::fs::read(merged.join(f)).expect(f));
        assert!(x == y, "{f}: the merge differs from the unsharded run");
    }
    // A lost shard fails the merge (a CI job must not pass on two of three).
    let part = d.path().join("part");
    let out = bench_output(&["campaign", "merge", s(&dirs[0]), s(&dirs[1]), "--out", s(&part)], LIMIT);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("16 of 24 cases (shards 1/3, 2/3)"));
    // A shard given twice is refused, not counted twice.
    let out = bench_output(&["campaign", "merge", s(&dirs[0]), s(&dirs[0]), "--out", s(&d.path().join("m2"))], LIMIT);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("more than one folder"));
}

#[test]
fn the_baseline_fails_on_a_changed_threshold_and_passes_unchanged() {
    let d = TempDir::new("camp-baseline");
    let baseline = campaigns().join("ci-regression.baseline.json");
    let text = std::fs::read_to_string(campaigns().join("ci-regression.toml")).expect("ci-regression");
    let body: String = text.lines().filter(|l| !l.starts_with("base =")).collect::<Vec<_>>().join("\n");
    // The committed baseline is this campaign's: an unchanged run passes.
    let same = campaign(d.path(), "ci-regression", &body);
    let out = bench_output(&["campaign", s(&same), "--out", s(&d.path().join("a")), "--baseline", s(&baseline)], LIMIT);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("0 changes, 0 of outcome"), "{stdout}");
    // σ2,th 0.4 → 0.7: after a full rotor failure σ2 ≈ 0.62 is below it, so the monitor
    // flies M3 instead of M2 (the seed's Algorithm 1 question).
    let changed = d.path().join("changed");
    std::fs::create_dir_all(&changed).expect("dir");
    let c = campaign(
        &changed,
        "ci-regression",
        &format!("{body}\n[[variant]]\nname = \"shipped\"\nsigma_th = [0.8, 0.7, 0.4]\n"),
    );
    let out = bench_output(&["campaign", s(&c), "--out", s(&d.path().join("b")), "--baseline", s(&baseline)], LIMIT);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}");
    assert!(
        stdout.contains("CHANGED shipped/monitor/r2/eta0/t4: outcome safe in M2 (safe, 0 failed) → safe in M3"),
        "{stdout}"
    );
}

#[test]
fn ctrl_c_writes_the_partial_results_and_resume_finishes_them() {
    let d = TempDir::new("camp-ctrlc");
    let c = campaign(
        d.path(),
        "bigger",
        "after_s = 3.0\n[sweep]\nrotors = \"singles\"\nefficiency = [0.0, 0.25, 0.5, 0.75]\nat_s = [2.0, 3.0, 4.0]\nfly = [\"monitor\", \"m2\"]\n",
    );
    let part = d.path().join("part");
    let w = Watched::spawn(bench(["campaign", s(&c), "--jobs", "1", "--out", s(&part)]), LIMIT);
    let lines = || std::fs::read_to_string(part.join("cases.jsonl")).map_or(0, |t| t.lines().count());
    assert!(wait_until(Duration::from_secs(60), || lines() >= 5), "no progress");
    w.signal("-INT");
    let out = w.wait();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("--resume"), "{stderr}");
    let v = summary(&part);
    let done = v["cases_done"].as_u64().expect("done");
    assert!(v["complete"] == false && (5..144).contains(&done), "{done} of 144");
    // Resume flies only the rest, and ends with the outputs of an uninterrupted run.
    let out = bench_output(&["campaign", s(&c), "--resume", s(&part)], LIMIT);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains(&format!("{} to fly", 144 - done)), "{stderr}");
    let whole = d.path().join("whole");
    let out = bench_output(&["campaign", s(&c), "--out", s(&whole)], LIMIT);
    assert!(out.status.success());
    for f in ["summary.json", "campaign.csv", "junit.xml"] {
        assert!(std::fs::read(part.join(f)).expect(f) == std::fs::read(whole.join(f)).expect(f), "{f} differs");
    }
    // A resumed folder must be of the same campaign.
    let other = campaign(d.path(), "other", "after_s = 3.0\n[sweep]\nrotors = [[1]]\nat_s = [2.0]\n");
    let out = bench_output(&["campaign", s(&other), "--resume", s(&part)], LIMIT);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not this one"));
}

#[test]
fn junit_is_read_by_a_junit_reader_with_the_failed_values() {
    let d = TempDir::new("camp-junit");
    // Rotors 1 and 2 both lost: a crash. Variant `blind` has every σ_th at 0, so its s = σ ≥
    // 0 always says safe: its crash is a missed alarm, which fails by default (fail_on).
    // Opposite rotors 1 and 4: a sink beyond the transient's bound that recovers, no loss
    // of control and no failure.
    let c = campaign(
        d.path(),
        "pairs",
        "after_s = 4.0\n[sweep]\nrotors = [[1, 4], [1, 2], [2]]\nat_s = [3.0]\n[expect]\nno_crash = true\n\
         [[variant]]\nname = \"shipped\"\n[[variant]]\nname = \"blind\"\nsigma_th = [0.0, 0.0, 0.0]\n",
    );
    let out_dir = d.path().join("out");
    let junit = d.path().join("report.xml");
    let out = bench_output(&["campaign", s(&c), "--out", s(&out_dir), "--junit", s(&junit)], LIMIT);
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stdout));
    // Python's own XML parser, as CI reporters read JUnit: 6 testcases, 3 failures (blind's
    // r2 too: never leaving M1, it flips).
    let script = r#"
import sys, xml.etree.ElementTree as ET
root = ET.parse(sys.argv[1]).getroot()
cases = root.findall('.//testcase')
print(root.get('tests'), root.get('failures'), len(cases))
for c in cases:
    f = c.find('failure')
    print(c.get('name'), '|', f.get('message') if f is not None else 'ok')
"#;
    let py = std::process::Command::new("python3").args(["-c", script, s(&junit)]).output().expect("python3");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let text = String::from_utf8_lossy(&py.stdout);
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("6 3 6"), "{text}");
    let rest: Vec<&str> = lines.collect();
    assert!(rest.contains(&"shipped/monitor/r2/eta0/t3 | ok"), "{text}");
    assert!(rest.contains(&"shipped/monitor/r1+4/eta0/t3 | ok"), "a recovered transient: {text}");
    let crash = rest.iter().find(|l| l.starts_with("shipped/monitor/r1+2/")).expect("r1+2");
    assert!(crash.contains("no_crash: the vehicle crashed") && !crash.contains("fail_on"), "alarmed: {crash}");
    let missed = rest.iter().find(|l| l.starts_with("blind/monitor/r1+2/")).expect("blind r1+2");
    assert!(missed.contains("fail_on missed_alarm: said safe") && missed.contains("lost control (crash"), "{missed}");
    assert!(missed.contains("σ_th 0: s = σ ≥ 0 says safe"), "the written cause: {missed}");
    // The same file in the folder, and the failing case's scenario to rerun by hand.
    assert_eq!(std::fs::read(&junit).expect("junit"), std::fs::read(out_dir.join("junit.xml")).expect("junit.xml"));
    let written: Vec<_> = std::fs::read_dir(out_dir.join("cases")).expect("cases").flatten().collect();
    assert_eq!(written.len(), 3, "the three failing cases");
    let out = bench_output(&["sim", s(&written[0].path().join("scenario.toml")), "--json"], LIMIT);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("sim json");
    assert!(v["assessment"]["max_tilt_deg"].as_f64().is_some_and(|t| t > 45.0), "{v}");
}

/// The shipped double-failure campaign, judged in three parts. It had 15 missed alarms of 30
/// monitor flights; the causes were the bench's:
/// - the monitor's word averaged s after the crash, where the estimate relaxes on the ground
///   and s3 rises to +1 (the adjacent pairs: the monitor had said LAND before the crash);
/// - a sink beyond the altitude bound that recovers was counted as lost (the other pairs);
/// - forced M3 flew from the start, so it had landed before the failure (all 30 "safe").
#[test]
fn the_double_failures_are_judged_in_three_parts_with_no_missed_alarm() {
    let d = TempDir::new("camp-double");
    let out_dir = d.path().join("out");
    let c = campaigns().join("hexa-double-failures.toml");
    let out = bench_output(&["campaign", s(&c), "--out", s(&out_dir)], LIMIT);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stdout));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).expect("summary")).expect("json");
    let cell =
        |fly: &str| v["confusion"].as_array().and_then(|a| a.iter().find(|c| c["fly"] == fly)).cloned().expect("cell");
    let (monitor, m3) = (cell("monitor"), cell("m3"));
    assert_eq!((monitor["missed_alarms"].as_u64(), monitor["lost_alarmed"].as_u64()), (Some(0), Some(6)), "{monitor}");
    assert_eq!(monitor["transient_beyond_bound"].as_u64(), Some(15), "{monitor}");
    assert_eq!(m3["lost_alarmed"].as_u64(), Some(6), "forced M3 flies the failure now: {m3}");
    let case = |key: &str| v["cases"].as_array().and_then(|a| a.iter().find(|c| c["key"] == key)).cloned().expect(key);
    let adjacent = case("shipped/monitor/r1+2/eta0/t4");
    assert!(
        adjacent["verdict"] == "lost_alarmed" && adjacent["mean_s"][2].as_f64().is_some_and(|s| s < 0.0),
        "{adjacent}"
    );
    assert!(adjacent["ground_contact_after_s"].as_f64().is_some_and(|t| t < 1.0), "{adjacent}");
    let opposite = case("shipped/monitor/r1+4/eta0/t4");
    assert!(opposite["verdict"] == "safe" && opposite["transient_beyond_bound"] == true, "{opposite}");
    assert!(opposite["recovery_s"].as_f64().is_some() && opposite["steady_holds"] == true, "{opposite}");
    // Beyond the seed, the predicted sink's own matrices: it says beyond the bound for each of
    // the 15 transients beyond it and for none of the others; with s it misses no loss of
    // control either, and alarms on the 9 transients that recovered.
    let companion = v["companion"].as_array().and_then(|a| a.iter().find(|c| c["fly"] == "monitor")).expect("cell");
    let cells = |k: &str| {
        let c = &companion[k];
        (c["caught"].as_u64(), c["missed"].as_u64(), c["false_alarms"].as_u64(), c["quiet"].as_u64())
    };
    assert_eq!(companion["cases"].as_u64(), Some(30), "{companion}");
    assert_eq!(cells("transient"), (Some(15), Some(0), Some(0), Some(15)), "{companion}");
    assert_eq!(cells("s_alone"), (Some(6), Some(0), Some(0), Some(24)), "{companion}");
    assert_eq!(cells("s_and_sink"), (Some(6), Some(0), Some(9), Some(15)), "{companion}");
    assert!(opposite["sink_said_within"] == false && opposite["sink_m"][0].as_f64().is_some_and(|s| s > 0.5));
    let csv = std::fs::read_to_string(out_dir.join("campaign.csv")).expect("campaign.csv");
    assert!(csv.lines().next().is_some_and(|h| h.ends_with(",sink1_m,sink2_m,sink_said_within")), "{csv}");
}

/// `switch_on_sink` (a variant's, default off): the monitor also needs a holding mode's
/// predicted sink within the bound. Rotors 1+4 at η 0: the seed's framework stays in M1 and
/// the vehicle sinks 0.59 m and recovers; with the flag the prediction passes 0.5 m about
/// 0.9 s after the failure and the monitor descends in M3 and lands. The bench fault this
/// found: a vehicle that touched down in M3 was not disarmed, so once d̂ relaxed on the ground
/// the monitor flew M1 again, took off, and "diverged" (a missed alarm).
#[test]
fn the_monitor_switches_on_the_predicted_sink_only_behind_its_flag() {
    let d = TempDir::new("camp-sink-flag");
    let c = campaign(
        d.path(),
        "flag",
        "after_s = 4.0\n[sweep]\nrotors = [[1, 4]]\nat_s = [3.0]\n\
         [[variant]]\nname = \"seed\"\n[[variant]]\nname = \"sink\"\nswitch_on_sink = true\n",
    );
    let out_dir = d.path().join("out");
    let out = bench_output(&["campaign", s(&c), "--out", s(&out_dir)], LIMIT);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stdout));
    let v = summary(&out_dir);
    let case = |key: &str| v["cases"].as_array().and_then(|a| a.iter().find(|c| c["key"] == key)).cloned().expect(key);
    let (seed, sink) = (case("seed/monitor/r1+4/eta0/t3"), case("sink/monitor/r1+4/eta0/t3"));
    assert!(seed["switch_to"].is_null() && seed["final_mode"] == "M1", "{seed}");
    assert!(seed["transient_beyond_bound"] == true && seed["verdict"] == "safe", "{seed}");
    assert_eq!(sink["switch_to"], "M3", "{sink}");
    assert!(sink["switch_after_s"].as_f64().is_some_and(|t| t > 0.5 && t < 1.5), "{sink}");
    // Landed in M3 and stayed down: no loss of control, and the descent is no transient.
    assert!(sink["outcome"] == "safe in M3" && sink["verdict"] == "safe", "{sink}");
    assert!(sink["ground_contact_after_s"].as_f64().is_some() && sink["transient_beyond_bound"] == false, "{sink}");
}

#[test]
fn bad_campaigns_and_arguments_are_refused_with_their_place() {
    let d = TempDir::new("camp-bad");
    let cases: &[(&str, &str, &str)] = &[
        ("unknown", "[sweep]\nrotor = \"singles\"\n", ":3:1"),
        ("rotor9", "[sweep]\nrotors = [[2], [9]]\n", "field `sweep.rotors`: rotor 9 outside 1..=6"),
        ("empty", "[sweep]\nefficiency = []\n", "field `sweep.efficiency`: is empty"),
        ("eta", "[sweep]\nrotors = \"singles\"\nefficiency = [0.5, 1.5]\n", "1.5 outside [0, 1]"),
        ("range", "[sweep]\nrotors = \"singles\"\nat_s = { from = 3.0, to = 1.0, step = 1.0 }\n", "to ≥ from"),
        ("variant", "[[variant]]\nname = \"a b\"\n", "field `variant[0].name`"),
        ("th", "[[variant]]\nname = \"x\"\nsigma_th = [0.8, 1.0, 0.4]\n", "1 outside [0, 1)"),
        ("payload", "[sweep]\npayload_kg = [500.0]\n", "mass_kg"),
        ("fail_on", "[expect]\nfail_on = [\"error\"]\n", "field `expect.fail_on`"),
        ("fail_on_bad", "[expect]\nfail_on = [\"lost\"]\n", "unknown variant `lost`"),
        ("settle", "[ground_truth]\nsettle_s = 9.0\n", "field `ground_truth.settle_s`"),
    ];
    for (name, body, want) in cases {
        let c = campaign(d.path(), name, body);
        let out = bench_output(&["campaign", s(&c), "--out", s(&d.path().join(format!("o-{name}")))], LIMIT);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert!(err.contains(want), "{name}: wanted `{want}` in: {err}");
        assert!(err.contains(s(&c)) || err.contains(&format!("{name}.toml")), "{name}: names the file: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let c = campaigns().join("ci-regression.toml");
    for (args, want) in [
        (vec!["--shard", "4/3"], "1 ≤ K ≤ N"),
        (vec!["--shard", "x"], "expected K/N"),
        (vec!["--jobs", "0"], "at least 1"),
        (vec!["--engine", "fast"], "possible values"),
    ] {
        let mut a = vec!["campaign", s(&c), "--out", "/nonexistent/never"];
        a.extend(args);
        let out = bench_output(&a, LIMIT);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(want), "wanted `{want}` in {err}");
    }
    // A broken baseline is said before any case flies, not after the whole campaign.
    let broken = d.path().join("broken.json");
    std::fs::write(&broken, "{\"cases\": [").expect("baseline");
    let o = d.path().join("o-baseline");
    for update in [false, true] {
        let mut a = vec!["campaign", s(&c), "--out", s(&o), "--baseline", s(&broken)];
        a.extend(update.then_some("--update-baseline"));
        let out = bench_output(&a, LIMIT);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(&format!("baseline {}: not a campaign summary.json", broken.display())), "{err}");
        assert!(!o.exists(), "a case flew: {err}");
    }
    // A folder that already holds a campaign is not overwritten.
    let o = d.path().join("twice");
    assert!(bench_output(&["campaign", s(&c), "--out", s(&o)], LIMIT).status.success());
    let out = bench_output(&["campaign", s(&c), "--out", s(&o)], LIMIT);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--resume"));
}

/// The run engine's campaign is a supervisor: kill -9 takes its runs with it (their roles and
/// shared memory too), SIGTERM stops like Ctrl-C, SIGSTOP only pauses it.
#[test]
fn the_run_engine_survives_the_failure_matrix() {
    let d = TempDir::new("camp-matrix");
    let c = campaign(d.path(), "six", "after_s = 2.0\n[sweep]\nrotors = \"singles\"\nat_s = [2.0]\n");
    let dir = d.path().display().to_string();
    let started = |out: PathBuf| move || out.join("cases/000000/bench.log").exists();
    let gone = |pid: u32| {
        wait_until(Duration::from_secs(10), || {
            processes_mentioning(&dir).is_empty() && (0..6).all(|i| run_files(&format!("c{pid}x{i}")).is_empty())
        })
    };

    // kill -9: nothing of its runs outlives it; what was done is kept for --resume.
    let k9 = d.path().join("k9");
    let w = Watched::spawn(bench(["campaign", s(&c), "--engine", "run", "--jobs", "1", "--out", s(&k9)]), LIMIT);
    let pid = w.pid();
    assert!(wait_until(Duration::from_secs(60), started(k9.clone())), "no case started");
    w.signal("-9");
    let out = w.wait();
    assert_eq!(out.status.code(), None, "killed");
    assert!(
        gone(pid),
        "left: {:?} {:?}",
        processes_mentioning(&dir),
        (0..6).map(|i| run_files(&format!("c{pid}x{i}"))).collect::<Vec<_>>()
    );
    // The engine comes from the folder.
    let out = bench_output(&["campaign", s(&c), "--jobs", "1", "--resume", s(&k9)], LIMIT);
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert_eq!(summary(&k9)["cases_done"], 6);
    assert_eq!(summary(&k9)["engine"], "run");

    // SIGTERM: as Ctrl-C, the run in flight stopped, the outputs written, exit 130.
    let term = d.path().join("term");
    let w = Watched::spawn(bench(["campaign", s(&c), "--engine", "run", "--jobs", "1", "--out", s(&term)]), LIMIT);
    let pid = w.pid();
    assert!(wait_until(Duration::from_secs(60), started(term.clone())), "no case started");
    w.signal("-TERM");
    let out = w.wait();
    assert_eq!(out.status.code(), Some(130), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(summary(&term)["complete"], false);
    let ok = gone(pid);
    let files: Vec<_> = (0..6).flat_map(|i| run_files(&format!("c{pid}x{i}"))).collect();
    assert!(ok, "left: {:?} {files:?}", processes_mentioning(&dir));

    // SIGSTOP then SIGCONT: a pause, and the campaign ends as usual.
    let stop = d.path().join("stop");
    let w = Watched::spawn(bench(["campaign", s(&c), "--engine", "run", "--jobs", "1", "--out", s(&stop)]), LIMIT);
    assert!(wait_until(Duration::from_secs(60), started(stop.clone())), "no case started");
    w.signal("-STOP");
    std::thread::sleep(Duration::from_millis(1500));
    w.signal("-CONT");
    let out = w.wait();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(summary(&stop)["cases_done"], 6);
}

/// What nothing was tuned for: the octocopter climbing and the Qball-like quadrotor, partial
/// failures (η 0.1–0.4) with and without wind. No missed alarm in either; the Qball's 16
/// false alarms are monitor flights that said no model was safe and landed.
#[test]
fn the_untuned_campaigns_give_no_missed_alarm() {
    let d = TempDir::new("camp-untuned");
    for (name, lost) in [("untuned-octo", 0), ("untuned-qball", 8)] {
        let out_dir = d.path().join(name);
        let c = campaigns().join(format!("{name}.toml"));
        let out = bench_output(&["campaign", s(&c), "--out", s(&out_dir)], LIMIT);
        assert!(out.status.success(), "{name}: {}", String::from_utf8_lossy(&out.stdout));
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).expect("summary"))
                .expect("json");
        let monitor = v["confusion"].as_array().and_then(|a| a.iter().find(|c| c["fly"] == "monitor")).expect("cell");
        assert_eq!(
            (monitor["missed_alarms"].as_u64(), monitor["lost_alarmed"].as_u64()),
            (Some(0), Some(lost)),
            "{name}: {monitor}"
        );
    }
}

/// The octocopter with rotors 1 and 2 at 10 % during its climb: the seed's pseudo-inverse
/// clips per rotor and sinks to the ground in M1, which s1 > 0 said could climb; with the QP on its
/// saturated cycles (`pinv-qp`, what octo-climb.toml flies) it climbs on to 2 m.
#[test]
fn the_pseudo_inverse_loses_authority_the_qp_on_saturation_finds() {
    let d = TempDir::new("camp-pinvqp");
    let pair = "[[fault]]\nat_s = 1.0\nkind = \"rotor\"\nrotor = 1\nefficiency = 0.1\n\n[[fault]]\nat_s = 1.0\nkind = \"rotor\"\nrotor = 2\nefficiency = 0.1\n";
    let f = hil_tests::edited_scenario(
        d.path(),
        "octo-climb.toml",
        "pair.toml",
        &[("[[fault]]\nat_s = 1.0\nkind = \"rotor\"\nrotor = 1\nefficiency = 0.25\n", pair)],
    );
    let fly = |allocation: &str| {
        let out = bench_output(&["sim", s(&f), "--allocation", allocation, "--json"], LIMIT);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("sim json");
        let switched = v["mode_switches"].as_array().is_none_or(|a| !a.is_empty());
        (v["final"]["altitude_m"].as_f64().expect("altitude"), switched)
    };
    // The monitor never left M1 while it sank: the measure said M1 could hold.
    let (pinv, switched) = fly("pinv");
    assert!(pinv < 0.1 && !switched, "pinv: altitude {pinv} m at the end, a mode switch: {switched}");
    let (fixed, _) = fly("pinv-qp");
    assert!((fixed - 2.0).abs() < 0.1, "pinv-qp: altitude {fixed} m at the end");
}
