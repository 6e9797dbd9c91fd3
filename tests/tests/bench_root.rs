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
