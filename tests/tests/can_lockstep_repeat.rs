//! A lockstep CAN run repeats itself exactly however its processes are scheduled (issue 27,
//! item 21): `hexa-rotor2-fail-can` on the SITL bus (`mcast:0:lo`, in a network namespace of
//! the test's own, so no vcan is needed), flown once undisturbed, then again with esc-sim and
//! the bridge stopped (SIGSTOP) for 200-500 ms at a time, over and over; every stream of every
//! rerun equals the first run's, message by message. The stops stay under the lockstep hang
//! bound (1 s), past which a stopped role ends the run by name.
//!
//! Before the fix the bridge waited `status_timeout_s` (0.3 s) of its own running time for each
//! ESC's Status: esc-sim stopped longer than that made healthy ESCs "silent", and the rerun
//! parted from the first run at that cycle (the likely cause of CI's reruns that parted at
//! cycle 1635). `HIL_LOCKSTEP_RERUNS=N` flies N disturbed reruns instead of 2.

use std::path::{Path, PathBuf};
use std::process::{Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use hil_tests::netns::NetNs;
use hil_tests::{TempDir, Watched, bench_exe, edited_scenario, first_differences, output_text, role_pid, streams};
use rustix::process::{Pid, Signal, kill_process};

const LIMIT: Duration = Duration::from_secs(300);
/// Past the rotor-2 failure at 5 s and the switch to M2; shorter than the scenario's 12 s so
/// that CI flies the reference and two reruns in well under a minute.
const DURATION_S: &str = "6.5";
/// (role, stop, run on between stops), in turn: esc-sim's stops are longer than the old Status
/// time-out, the bridge's too; both stay under the 1-s hang bound.
const STOPS: [(&str, u64, u64); 4] =
    [("esc-sim", 450, 500), ("can-bridge", 400, 350), ("esc-sim", 250, 300), ("esc-sim", 500, 650)];

fn scenario(dir: &Path) -> PathBuf {
    edited_scenario(dir, "hexa-rotor2-fail-can.toml", "s.toml", &[("iface = \"vcan0\"", "iface = \"mcast:0:lo\"")])
}

fn fly(ns: &NetNs, f: &Path, out: &Path, id: &str) -> Watched {
    let mut c = ns.command(bench_exe());
    let (f, o) = (f.to_str().expect("utf8"), out.to_str().expect("utf8"));
    c.args(["run", f, "--lockstep", "--duration-s", DURATION_S, "--json", "--out", o, "--run-id", id]);
    c.stdout(Stdio::piped()).stderr(Stdio::piped());
    Watched::spawn(c, LIMIT).run(id)
}

/// Sends `sig` to `pid`; false when it is gone (the run ended).
fn send(pid: u32, sig: Signal) -> bool {
    Pid::from_raw(pid as i32).is_some_and(|p| kill_process(p, sig).is_ok())
}

/// Stops and continues esc-sim and the bridge of run `id` by [`STOPS`] until `done` or the
/// run ends; how many stops it made. Every stopped role is continued before it returns.
fn disturb(id: &str, done: &AtomicBool) -> usize {
    let pid = |role| role_pid(id, role, Duration::from_secs(60));
    let pids = [("esc-sim", pid("esc-sim")), ("can-bridge", pid("can-bridge"))];
    let mut n = 0;
    // Into the flight first: the bridge arms once every ESC has said NodeStatus.
    std::thread::sleep(Duration::from_millis(800));
    for (role, stop_ms, run_ms) in STOPS.iter().cycle() {
        if done.load(Ordering::Relaxed) {
            break;
        }
        let p = pids.iter().find(|(r, _)| r == role).map_or(0, |(_, p)| *p);
        if !send(p, Signal::STOP) {
            break;
        }
        std::thread::sleep(Duration::from_millis(*stop_ms));
        send(p, Signal::CONT);
        n += 1;
        std::thread::sleep(Duration::from_millis(*run_ms));
    }
    n
}

fn assert_flew(o: &Output, what: &str) {
    assert!(o.status.success(), "{what}: {}", output_text(o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json summary");
    assert_eq!(v["mode_switches"][0]["to"], "M2", "{what}: {v}");
    assert_eq!(v["crashed"], false, "{what}: {v}");
}

#[test]
fn a_lockstep_can_run_repeats_itself_with_esc_sim_and_the_bridge_stopped_again_and_again() {
    let Some(ns) = NetNs::new() else { return };
    let tmp = TempDir::new("can-repeat");
    let f = scenario(tmp.path());
    let id = |k: usize| format!("rep{k}x{}", std::process::id());
    let first = fly(&ns, &f, &tmp.path().join("run0"), &id(0)).wait();
    assert_flew(&first, "the undisturbed run");
    let a = streams(&tmp.path().join("run0/run.mcap"));
    let reruns: usize = std::env::var("HIL_LOCKSTEP_RERUNS").ok().and_then(|v| v.parse().ok()).unwrap_or(2);
    for k in 1..=reruns {
        let dir = tmp.path().join(format!("run{k}"));
        let run = fly(&ns, &f, &dir, &id(k));
        let done = AtomicBool::new(false);
        let (out, stops) = std::thread::scope(|s| {
            let d = s.spawn(|| disturb(&id(k), &done));
            let out = run.wait();
            done.store(true, Ordering::Relaxed);
            (out, d.join().expect("the disturber"))
        });
        let b = streams(&dir.join("run.mcap"));
        let parted = first_differences(&a, &b);
        assert!(parted.is_empty(), "rerun {k} ({stops} stops) differs:\n{parted}\n{}", output_text(&out));
        assert_flew(&out, &format!("rerun {k} ({stops} stops)"));
        println!("rerun {k}: {stops} stops of esc-sim and the bridge, every stream identical");
        std::fs::remove_dir_all(&dir).expect("rerun folder");
    }
}
