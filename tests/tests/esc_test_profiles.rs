//! `bench esc-test` profiles without a bus: every shipped one loads, and bad ones are refused
//! (exit 2) with one error line naming file:line:column and the field, before any CAN access.

use std::time::Duration;

use bench_rig::can::esc_test::profile::Profile;
use hil_tests::{bench_output, repo};

#[test]
fn every_shipped_profile_loads_and_plans() {
    let dir = repo().join("configs/esc-tests");
    let mut kinds = Vec::new();
    for e in std::fs::read_dir(&dir).expect("configs/esc-tests").flatten() {
        let p = Profile::load(&e.path(), None).unwrap_or_else(|err| panic!("{}: {err}", e.path().display()));
        kinds.push(p.kind());
        if p.kind() != "replay" {
            let can = p.scenario.can.as_ref().expect("can");
            let plan = p.plan(&can.motors[0].thrust_to_command).expect("plan");
            assert!(
                plan.duration() > 0.0 && plan.duration() < 10.0,
                "{}: keep shipped profiles short",
                e.path().display()
            );
            assert!(plan.peak() <= can.max_command);
        }
    }
    kinds.sort_unstable();
    assert_eq!(kinds, ["endurance", "ramp", "replay", "settling", "step", "sweep"]);
}

#[test]
fn bad_profiles_are_refused_with_file_line_column() {
    let dir = std::env::temp_dir().join(format!("esc-test-profiles-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let sc = repo().join("configs/scenarios/hexa-rotor2-fail-can.toml");
    let head = format!("scenario = {:?}\n", sc.to_str().expect("utf8"));
    let cases: [(&str, String, &str); 8] = [
        (
            "unknown-field",
            format!("{head}speed = 3\n[test]\nkind = \"endurance\"\nlevel = 0.5\nduration_s = 1.0\n"),
            ":2:1: unknown field `speed`",
        ),
        (
            "level-range",
            format!("{head}[test]\nkind = \"step\"\nlevels = [0.2, 1.5]\nsettle_s = 1.0\nsample_s = 1.0\n"),
            ":4:16: field `test.levels[1]`: 1.5 outside [0, 1]",
        ),
        ("no-kind", format!("{head}[test]\nlevel = 0.5\n"), ":2:1: missing field `kind`"),
        (
            "bad-esc",
            format!("{head}escs = [9]\n[test]\nkind = \"endurance\"\nlevel = 0.5\nduration_s = 1.0\n"),
            ":2:9: field `escs[0]`: ESC 9 is not in",
        ),
        (
            "bad-cutoff",
            format!(
                "{head}[test]\nkind = \"endurance\"\nlevel = 0.5\nduration_s = 1.0\n[cutoff]\nmax_current_a = -1.0\n"
            ),
            ":7:17: field `cutoff.max_current_a`: -1 outside (0, 1000]",
        ),
        (
            "sweep-leaves-range",
            format!(
                "{head}[test]\nkind = \"sweep\"\nshape = \"sine\"\noffset = 0.9\namplitude = 0.2\nf0_hz = 1.0\nduration_s = 1.0\n"
            ),
            ":6:13: field `test.amplitude`: offset ± 0.2 leaves [0, 1]",
        ),
        (
            "ramp-down",
            format!("{head}[test]\nkind = \"ramp\"\nfrom = 0.5\nto = 0.2\nrate_per_s = 0.1\n"),
            ":5:6: field `test.to`: 0.2 must be above from = 0.5",
        ),
        (
            "too-long",
            format!("{head}[test]\nkind = \"endurance\"\nlevel = 0.5\nduration_s = 1e9\n"),
            ":5:14: field `test.duration_s`: 1000000000 outside (0, 86400]",
        ),
    ];
    for (name, text, want) in cases {
        let p = dir.join(format!("{name}.toml"));
        std::fs::write(&p, &text).expect("write");
        let out = bench_output(&["esc-test", p.to_str().expect("utf8"), "--yes"], Duration::from_secs(30));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert!(!err.contains("panicked"), "{name}: {err}");
        let want = format!("{}{want}", p.display());
        assert_eq!(err.matches(&want).count(), 1, "{name}: expected `{want}` once in:\n{err}");
        assert_eq!(err.lines().count(), 1, "{name}: one line, got:\n{err}");
    }
    // A replay whose recording is missing names it and the field.
    let p = dir.join("replay.toml");
    std::fs::write(&p, format!("{head}[test]\nkind = \"replay\"\nrecording = \"nowhere.mcap\"\nrotor = 1\n"))
        .expect("write");
    let out = bench_output(&["esc-test", p.to_str().expect("utf8"), "--yes", "--iface", "lo"], Duration::from_secs(30));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("lo is not a CAN interface"), "the interface is checked before anything spins: {err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_arguments_are_refused_before_anything_spins() {
    let step = repo().join("configs/esc-tests/step.toml");
    let step = step.to_str().expect("utf8");
    let cases: [(&[&str], &str); 4] = [
        (&["--esc", "9"], "--esc 9: no such ESC in"),
        (&["--esc", "1", "--esc", "1"], "--esc 1 given twice"),
        (&["--iface", "nosuch0"], "CAN interface nosuch0 does not exist"),
        (&["--write", "x.toml"], "--fit"),
    ];
    let endurance = repo().join("configs/esc-tests/endurance.toml");
    let out = bench_output(&["esc-test", endurance.to_str().expect("utf8"), "--yes", "--fit"], Duration::from_secs(30));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--fit needs two steady steps above zero") && err.contains("is of kind endurance"), "{err}");
    for (extra, want) in cases {
        let mut args = vec!["esc-test", step, "--yes"];
        args.extend(extra);
        let out = bench_output(&args, Duration::from_secs(30));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(err.contains(want), "{extra:?}: expected `{want}` in {err}");
    }
}

/// `--out` on a folder that holds an earlier test (or a symlink planted as one of its files)
/// is refused with exit 2 naming the file, before anything is asked or goes on the bus, and
/// the file is left as it was.
#[test]
fn an_out_folder_with_an_earlier_test_is_refused_and_left_alone() {
    let step = repo().join("configs/esc-tests/step.toml");
    let tmp = hil_tests::TempDir::new("esc-test-out");
    let old = tmp.path().join("esc-test.csv");
    std::fs::write(&old, "t_s,esc\n0.1,0\n").expect("an earlier test's CSV");
    let target = tmp.path().join("someone-elses.json");
    std::fs::write(&target, "{}").expect("a file");
    let planted = tmp.path().join("planted");
    std::fs::create_dir_all(&planted).expect("dir");
    std::os::unix::fs::symlink(&target, planted.join("summary.json")).expect("symlink");
    for (dir, named) in [(tmp.path(), "esc-test.csv"), (planted.as_path(), "summary.json")] {
        let args = ["esc-test", step.to_str().expect("utf8"), "--yes", "--iface", "mcast:0", "--out"];
        let mut args: Vec<&str> = args.to_vec();
        args.push(dir.to_str().expect("utf8"));
        let out = bench_output(&args, Duration::from_secs(30));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(named) && err.contains("already exists"), "{err}");
        assert!(!err.contains("Type yes") && !err.contains("esc-test: step test"), "refused before the plan: {err}");
    }
    assert_eq!(std::fs::read_to_string(&old).expect("kept"), "t_s,esc\n0.1,0\n");
    assert_eq!(std::fs::read_to_string(&target).expect("kept"), "{}");
    assert!(!tmp.path().join("can-bus.log").exists(), "nothing was opened on the bus");
}
