//! The bench root (`/tmp/hil`) is checked as OpenSSH checks its files before a run uses it
//! (issue 27, item 2): a symlink, a plain file, a folder of another user's or one others can
//! write in is refused with exit 2 and a message that says what to fix, before any shared
//! memory exists. Each case runs the real bench in a private mount namespace whose `/tmp` is a
//! fresh tmpfs, so the bad root is made where the bench looks, and the host's is untouched.

use std::process::{Command, Stdio};
use std::time::Duration;

use hil_tests::{Watched, bench_exe, is_root, run_files, run_id, scenario, skip};

const LIMIT: Duration = Duration::from_secs(60);

/// `setup` (sh, in the namespace, after a tmpfs went on /tmp), `bench ARGS`, then `after`;
/// the bench's exit code and stderr (with `after`'s). No file of run `id` may be left in
/// /dev/shm.
fn bench_in_fresh_tmp(id: &str, setup: &str, after: &str, args: &[&str]) -> (Option<i32>, String) {
    let script = format!("mount -t tmpfs tmpfs /tmp && {setup} || exit 99; \"$@\" >/dev/null; s=$?; {after}; exit $s");
    let mut cmd = Command::new("unshare");
    cmd.args(["--mount", "sh", "-c", &script, "sh"]).arg(bench_exe()).args(args);
    cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    let out = Watched::spawn(cmd, LIMIT).wait();
    let left = run_files(id);
    assert!(left.is_empty(), "{setup}: files of run {id} left: {left:?}");
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

fn run_args(id: &str) -> Vec<String> {
    let f = scenario("hexa-rotor2-fail.toml");
    ["run", f.to_str().expect("utf8"), "--lockstep", "--duration-s", "0.05", "--run-id", id, "--out", "/tmp/out"]
        .map(String::from)
        .to_vec()
}

#[test]
fn a_bad_bench_root_is_refused_with_what_to_fix() {
    if !is_root() {
        skip("a private /tmp needs root (unshare --mount), and a root owned by another user chown");
        return;
    }
    let cases = [
        ("mkdir /tmp/elsewhere && ln -s /tmp/elsewhere /tmp/hil", "is a symlink (to /tmp/elsewhere)", "rm /tmp/hil"),
        ("touch /tmp/hil", "is not a folder (a file)", "remove it"),
        ("mkdir -m 0777 /tmp/hil", "writable by others (mode 0777)", "chmod go-w /tmp/hil"),
        ("mkdir -m 0755 /tmp/hil && mkdir -m 0777 /tmp/hil/runs", "/tmp/hil/runs is writable by others", "chmod go-w"),
        ("mkdir -m 0755 /tmp/hil && chown 65534 /tmp/hil", "is owned by nobody, not by root", "run this as nobody"),
    ];
    for (setup, why, fix) in cases {
        let id = run_id("root");
        let args = run_args(&id);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, err) = bench_in_fresh_tmp(&id, setup, "true", &args);
        assert_eq!(code, Some(2), "{setup}: {err}");
        assert!(err.contains(why) && err.contains(fix), "{setup}: {err}");
        assert_eq!(err.lines().count(), 1, "{setup}: one line: {err}");
        // The tools that read the registry refuse it the same way.
        let (code, list) = bench_in_fresh_tmp(&id, setup, "true", &["list"]);
        assert_eq!(code, Some(2), "{setup}: bench list: {list}");
        assert!(list.contains(why), "{setup}: bench list: {list}");
    }
    // A root the bench makes itself is owner-only, and a run flies in it.
    let id = run_id("rootok");
    let args = run_args(&id);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, err) = bench_in_fresh_tmp(&id, "true", "stat -c 'root mode %a' /tmp/hil >&2", &args);
    // 50 cycles: too short for the scenario's expectations (exit 1), long enough to fly.
    assert!(matches!(code, Some(0 | 1)), "{err}");
    assert!(err.contains("root mode 700"), "{err}");
}

/// Another local user racing for a run's shared memory gets no handle on it (issue 27, item 1).
/// iceoryx2 0.10 made each run's global management segment 0666 for some milliseconds before
/// the bench narrowed it, and a read-write handle taken then outlives the chmod.
/// tests/python/shm_racer.py, run as `nobody`, opens every new or re-moded `hil_` file in
/// /dev/shm read-write the moment inotify tells it; 50 runs must give it nothing. A planted
/// 20-ms 0666 window first shows the racer would see one.
#[test]
fn another_user_racing_for_a_runs_shared_memory_gets_no_handle() {
    use std::io::{BufRead, BufReader};
    use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
    if !is_root() {
        skip("running the racer as nobody needs root (setpriv)");
        return;
    }
    let tag = run_id("race");
    // The racer's folder must be readable by nobody (the project tree may not be).
    let dir = std::env::temp_dir().join(format!("hil-racer-{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir(&dir).expect("racer folder");
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    let script = dir.join("shm_racer.py");
    std::fs::copy(hil_tests::repo().join("tests/python/shm_racer.py"), &script).expect("copy racer");
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let mut racer = Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", "/usr/bin/python3"])
        .arg(&script)
        .arg(format!("hil_{tag}"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("setpriv python3");
    let mut lines = BufReader::new(racer.stdout.take().expect("stdout")).lines();
    assert_eq!(lines.next().and_then(Result::ok).as_deref(), Some("ready"), "the racer did not start");

    // The control: a 0666 window of 20 ms on a file of ours.
    let control = std::path::PathBuf::from(format!("/dev/shm/hil_{tag}control"));
    let f = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o200).open(&control).expect("control");
    std::thread::sleep(Duration::from_millis(5));
    f.set_permissions(std::fs::Permissions::from_mode(0o666)).expect("open the window");
    std::thread::sleep(Duration::from_millis(20));
    f.set_permissions(std::fs::Permissions::from_mode(0o600)).expect("close the window");
    let got = lines.next().and_then(Result::ok).unwrap_or_default();
    let _ = std::fs::remove_file(&control);
    assert!(got.starts_with(&format!("GOT hil_{tag}control")), "the racer missed a 20-ms window: {got:?}");

    let f = scenario("hexa-rotor2-fail.toml");
    let out = dir.join("out");
    for n in 0..50 {
        let id = format!("{tag}n{n}");
        let o = out.join(&id);
        let run = ["run", f.to_str().expect("utf8"), "--lockstep", "--duration-s", "0.05", "--run-id", &id, "--out"];
        let r = hil_tests::bench_output(&[&run[..], &[o.to_str().expect("utf8")]].concat(), LIMIT);
        // 50 cycles: too short for the scenario's expectations (exit 1), long enough to fly.
        assert!(matches!(r.status.code(), Some(0 | 1)), "run {n}: {}", String::from_utf8_lossy(&r.stderr));
        assert!(o.join("summary.json").is_file(), "run {n} left no summary: {}", String::from_utf8_lossy(&r.stderr));
    }
    drop(racer.stdin.take());
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let _ = racer.wait();
    let _ = std::fs::remove_dir_all(&dir);
    let handles: Vec<&String> = rest.iter().filter(|l| l.starts_with("GOT") && !l.contains("control")).collect();
    let first: Vec<_> = handles.iter().take(3).collect();
    assert!(handles.is_empty(), "nobody got {} handles on runs' shared memory, first {first:?}", handles.len());
    let events = rest.last().and_then(|l| l.strip_prefix("done ")).and_then(|n| n.parse::<u32>().ok());
    // Each run creates its files under its prefix: the racer saw them (and was refused).
    assert!(events.is_some_and(|n| n >= 50), "the racer saw too little: {rest:?}");
}
