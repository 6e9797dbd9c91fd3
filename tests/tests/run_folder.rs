//! Run folders are created, never clobbered: a folder that holds a run is refused unless
//! `--overwrite`, which keeps the old files under a dated name; planted symlinks are never
//! followed; `bench recover` never overwrites a kept original.

use std::path::Path;
use std::time::Duration;

use hil_tests::{TempDir, Watched, bench, bench_exe, bench_output, is_root, role_pid, run_id, scenario, signal, skip};

const LIMIT: Duration = Duration::from_secs(120);
const REGISTERED: Duration = Duration::from_secs(20);
const RUN_FILES: [&str; 3] = ["run.mcap", "summary.json", "plant-timing.json"];

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A 1-s lockstep run into `dir` with `more` flags; its stderr and exit code.
fn run_into(dir: &Path, id: &str, more: &[&str]) -> (Option<i32>, String) {
    let f = scenario("hexa-rotor2-fail.toml");
    let (f, d) = (f.to_str().expect("utf8"), dir.to_str().expect("utf8"));
    let args = ["run", f, "--lockstep", "--duration-s", "1", "--run-id", id, "--out", d];
    let out = Watched::spawn(bench(args.iter().chain(more)), LIMIT).run(id).wait();
    (out.status.code(), text(&out.stderr))
}

/// The names in `dir` that start with `prefix`.
fn names(dir: &Path, prefix: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .expect("dir")
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n.starts_with(prefix))
        .collect();
    v.sort();
    v
}

#[test]
fn a_folder_that_holds_a_run_is_refused_and_its_files_kept() {
    let tmp = TempDir::new("heldrun");
    for file in RUN_FILES {
        let dir = tmp.path().join(file);
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::write(dir.join(file), b"an earlier run").expect("write");
        let (code, err) = run_into(&dir, &run_id("held"), &[]);
        assert_eq!(code, Some(2), "{file}: {err}");
        let named = format!("--out {}: the folder already holds a run ({file})", dir.display());
        assert!(err.contains(&named) && err.contains("--overwrite"), "{file}: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert_eq!(names(&dir, ""), [file], "{file}: something was made");
        assert_eq!(std::fs::read(dir.join(file)).expect("kept"), b"an earlier run");
    }
}

/// `nobody` made the folder with the run's files as symlinks to root's files: refused
/// without `--overwrite`; with it the links are moved aside (not followed), the run writes
/// new files, and the targets are untouched.
#[test]
fn planted_symlinks_are_moved_aside_never_followed() {
    let tmp = TempDir::new("symlinks");
    let dir = tmp.path().join("run");
    std::fs::create_dir_all(&dir).expect("dir");
    let target = tmp.path().join("roots-file");
    std::fs::write(&target, b"root's data").expect("target");
    for f in RUN_FILES {
        std::os::unix::fs::symlink(&target, dir.join(f)).expect("symlink");
    }
    let (code, err) = run_into(&dir, &run_id("syml"), &[]);
    assert_eq!(code, Some(2), "{err}");
    let (code, err) = run_into(&dir, &run_id("symo"), &["--overwrite"]);
    assert!(matches!(code, Some(0 | 1)), "the run flew: {err}");
    assert!(err.contains("--overwrite: the earlier run's files in"), "{err}");
    assert_eq!(std::fs::read(&target).expect("target"), b"root's data");
    for f in RUN_FILES {
        let new = dir.join(f).symlink_metadata().unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(new.file_type().is_file(), "{f} is not a new file");
        let old = names(&dir, &format!("{f}.20"));
        assert_eq!(old.len(), 1, "{f}: {old:?}");
        // A UTC stamp with no colon: run.mcap.2026-12-23T18-40-00Z.old.
        assert!(old[0].ends_with("Z.old") && !old[0].contains(':'), "{old:?}");
        assert!(dir.join(&old[0]).symlink_metadata().expect("kept").file_type().is_symlink(), "{old:?}");
    }
    // A second --overwrite within the same second keeps both earlier runs.
    let (code, err) = run_into(&dir, &run_id("symp"), &["--overwrite"]);
    assert!(matches!(code, Some(0 | 1)), "{err}");
    assert_eq!(names(&dir, "summary.json.20").len(), 2, "{:?}", names(&dir, ""));
    bench_record::record::read(&dir.join("run.mcap")).expect("the new recording reads");
}

#[test]
fn recover_never_overwrites_a_kept_original() {
    let tmp = TempDir::new("recoverkeep");
    let dir = tmp.path().join("run");
    let (code, err) = run_into(&dir, &run_id("rkp"), &[]);
    assert!(matches!(code, Some(0 | 1)), "{err}");
    // A recording cut short, as a crash leaves it, beside an original an earlier recover kept.
    let mcap = dir.join("run.mcap");
    let whole = std::fs::read(&mcap).expect("run.mcap");
    // Past the first chunks, which a slow start may fill with no message at all.
    let cut = &whole[..whole.len() * 9 / 10];
    std::fs::write(&mcap, cut).expect("cut");
    let kept = dir.join("run.mcap.truncated");
    std::fs::write(&kept, b"the first crash").expect("kept");
    let d = dir.to_str().expect("utf8");
    let out = bench_output(&["recover", d], LIMIT);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains(&format!("{} already exists", kept.display())), "{err}");
    assert_eq!(std::fs::read(&kept).expect("kept"), b"the first crash");
    assert_eq!(std::fs::read(&mcap).expect("run.mcap"), cut);
    // Moved away, the recovery goes ahead.
    std::fs::rename(&kept, dir.join("first-crash")).expect("rename");
    let out = bench_output(&["recover", d], LIMIT);
    assert!(out.status.success() && text(&out.stdout).contains("recovered"), "{}", text(&out.stderr));
    assert_eq!(std::fs::read(&kept).expect("kept"), cut);
}

/// A read-only `--out` (a read-only mount: root writes through any mode bits) is exit 2, said
/// before any shared memory exists; each try left a `…global_mgmt` in /dev/shm (issue 27,
/// item 10). The watchdog checks that no file of the run is left.
#[test]
fn a_read_only_out_folder_is_refused_before_any_shared_memory() {
    if !is_root() {
        skip("a read-only bind mount needs root (unshare --mount)");
        return;
    }
    let tmp = TempDir::new("rofolder");
    let (id, f) = (run_id("rof"), scenario("hexa-rotor2-fail.toml"));
    let d = tmp.path().to_str().expect("utf8");
    // A private mount namespace: the read-only bind of the folder is seen by this bench only.
    let script = r#"mount --bind "$1" "$1" && mount -o remount,ro,bind "$1" && shift && exec "$@""#;
    let mut cmd = std::process::Command::new("unshare");
    cmd.args(["--mount", "sh", "-c", script, "sh", d]).arg(bench_exe());
    cmd.args(["run", f.to_str().expect("utf8"), "--lockstep", "--duration-s", "1", "--run-id", &id, "--out", d]);
    cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
    let out = Watched::spawn(cmd, LIMIT).run(&id).wait();
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("cannot write there") && err.contains("Read-only file system"), "{err}");
    assert_eq!(names(tmp.path(), ""), Vec::<String>::new());
}

/// `bench recover` on a live run's folder renamed the recording under the orchestrator, which
/// wrote on into `run.mcap.truncated` (issue 27, item 6). The orchestrator holds a lock on its
/// folder: recover (and `--overwrite`) refuse it with exit 2 and touch nothing; the run flies on
/// and ends with a complete recording.
#[test]
fn recover_refuses_a_live_runs_folder() {
    let tmp = TempDir::new("recoverlive");
    let (id, f) = (run_id("rlv"), scenario("hexa-rotor2-fail.toml"));
    let d = tmp.path().to_str().expect("utf8");
    let args = ["run", f.to_str().expect("utf8"), "--realtime", "--duration-s", "30", "--run-id", &id, "--out", d];
    let child = Watched::spawn(bench(args), LIMIT).run(&id);
    let _ = role_pid(&id, "monitor", REGISTERED);
    std::thread::sleep(Duration::from_millis(700));
    let out = bench_output(&["recover", d], LIMIT);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("the folder of a live run") && err.contains("not recovering"), "{err}");
    let again = ["run", f.to_str().expect("utf8"), "--lockstep", "--out", d, "--overwrite"];
    let overwrite = bench_output(&again, LIMIT);
    assert_eq!(overwrite.status.code(), Some(2), "{}", text(&overwrite.stderr));
    signal("-TERM", child.pid());
    let out = child.wait();
    assert_eq!(out.status.code(), Some(130), "{}", text(&out.stderr));
    assert_eq!(names(tmp.path(), "run.mcap"), ["run.mcap"], "the recording was moved under the run");
    let whole = bench_output(&["recover", d], LIMIT);
    assert!(text(&whole.stdout).contains("complete"), "{}", text(&whole.stderr));
}
