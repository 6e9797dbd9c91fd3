//! `bench floor` over real processes and real iceoryx2: the paced raw chain measures, and its
//! hops are supervised like a run's roles (kill -9, SIGSTOP, SIGTERM; they die with it and
//! leave no file behind).

use std::time::{Duration, Instant};

use hil_tests::{Watched, alive, bench, run_id, signal, wait_until};
use serde_json::Value;

const LIMIT: Duration = Duration::from_secs(60);

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn floor(id: &str, seconds: &str, extra: &[&str]) -> Watched {
    let mut args = vec!["floor", "--duration-s", seconds, "--run-id", id, "--json"];
    args.extend_from_slice(extra);
    Watched::spawn(bench(args), LIMIT).run(id).grace(Duration::from_secs(3))
}

/// The two hops `bench floor` started (its children), once both are up.
fn hops(pid: u32) -> Vec<u32> {
    let mut kids = Vec::new();
    assert!(
        wait_until(Duration::from_secs(10), || {
            kids = std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
                .unwrap_or_default()
                .split_whitespace()
                .filter_map(|p| p.parse().ok())
                .collect();
            kids.len() == 2
        }),
        "bench floor has children {kids:?}"
    );
    // Past the priming: the chain answers.
    std::thread::sleep(Duration::from_millis(800));
    kids
}

#[test]
fn the_paced_raw_chain_and_the_stall_probe_measure_every_cycle() {
    let id = run_id("flr");
    let out = floor(&id, "1", &["--rate-hz", "2000"]).wait();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["rate_hz"], 2000);
    assert_eq!(v["cycles"], 2000, "{v}");
    let l = &v["latency"];
    // Every reply, however late.
    assert_eq!(l["samples"], 2000, "{l}");
    let p = ["p50_us", "p99_us", "p999_us", "max_us"].map(|k| l[k].as_f64().expect(k));
    assert!(p[0] >= 1.0 && p.windows(2).all(|w| w[0] <= w[1]), "{l}");
    // The probe woke every chain period (500 µs) on the other CPU.
    let vm = &v["vm"];
    let wakeups = vm["wakeups"].as_u64().expect("wakeups");
    assert!((1500..=2100).contains(&wakeups), "{vm}");
    assert_eq!(vm["chain_period_us"], 500.0, "{vm}");
    assert!(vm["stalls"].as_u64().expect("stalls") <= vm["periods_lost"].as_u64().expect("lost"), "{vm}");
    if std::thread::available_parallelism().map_or(1, |n| n.get()) > 1 {
        assert_ne!(v["cpu"], vm["cpu"], "the probe shares the chain's CPU: {v}");
    }
}

#[test]
fn the_unpaced_raw_chain_measures_lockstep_throughput() {
    let id = run_id("fll");
    let out = floor(&id, "3", &["--lockstep"]).wait();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["lockstep"], true, "{v}");
    // --duration-s × --rate-hz cycles, as `bench run --lockstep`, each answered before the next.
    assert_eq!(v["cycles"], 3000, "{v}");
    assert_eq!(v["latency"]["samples"], 3000, "{v}");
    assert_eq!(v["late_replies"], 0, "{v}");
    // Not paced: a timer would hold it to 1000 cycles/s.
    let rate = v["cycles_per_s"].as_f64().expect("cycles_per_s");
    assert!(rate > 2000.0, "{v}");
    let paced = floor(&run_id("flp"), "1", &[]).wait();
    let p: Value = serde_json::from_slice(&paced.stdout).expect("json");
    assert_eq!(p["lockstep"], false, "{p}");
    let paced_rate = p["cycles_per_s"].as_f64().expect("cycles_per_s");
    assert!((900.0..=1010.0).contains(&paced_rate), "{p}");
}

#[test]
fn bad_arguments_exit_2_naming_the_argument() {
    for (args, says) in [
        (&["floor", "--duration-s", "0"][..], "--duration-s 0"),
        (&["floor", "--duration-s", "1e9"][..], "--duration-s 1000000000"),
        (&["floor", "--cpu", "first"][..], "--cpu `first`"),
        (&["floor", "--rate-hz", "50"][..], "--rate-hz"),
        (&["floor", "--cpu", "64"][..], "--cpu 64: this machine has CPUs"),
        (&["floor", "--run-id", "no such id!"][..], "--run-id \"no such id!\""),
        (&["floor", "--spin-us", "99999999999"][..], "--spin-us"),
        (&["floor", "--lockstep", "--spin-us", "10"][..], "--spin-us"),
    ] {
        let out = Watched::spawn(bench(args), LIMIT).wait();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", text(&out.stderr));
        let err = text(&out.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
    }
}

#[test]
fn sigterm_stops_it_with_130_and_nothing_left() {
    let id = run_id("flt");
    let child = floor(&id, "30", &[]);
    let kids = hops(child.pid());
    signal("-TERM", child.pid());
    let t = Instant::now();
    let out = child.wait();
    assert_eq!(out.status.code(), Some(130), "{}", text(&out.stderr));
    assert!(t.elapsed() < Duration::from_secs(3), "took {:?}", t.elapsed());
    assert!(kids.iter().all(|&k| !alive(k)));
}

#[test]
fn a_killed_or_stopped_hop_fails_it_by_name() {
    // Paced for 30 s, or lockstep for 3.6 million cycles (over a minute here).
    for (sig, says, seconds, mode) in [
        ("-9", "the raw observer hop exited", "30", &[][..]),
        ("-STOP", "stopped answering", "30", &[][..]),
        ("-9", "the raw observer hop exited", "3600", &["--lockstep"][..]),
        ("-STOP", "stopped answering", "3600", &["--lockstep"][..]),
    ] {
        let id = run_id(if sig == "-9" { "flk" } else { "fls" });
        let child = floor(&id, seconds, mode);
        let kids = hops(child.pid());
        signal(sig, kids[0]);
        let t = Instant::now();
        let out = child.wait();
        assert_eq!(out.status.code(), Some(1), "{sig} {mode:?}: {}", text(&out.stderr));
        let err = text(&out.stderr);
        assert!(err.contains(says), "{sig} {mode:?}: {err}");
        assert!(t.elapsed() < Duration::from_secs(3), "{sig} {mode:?}: took {:?}", t.elapsed());
        // The stopped hop is killed with the rest (a stopped process still takes SIGKILL).
        assert!(wait_until(Duration::from_secs(3), || kids.iter().all(|&k| !alive(k))), "{sig}: hops left");
    }
}

#[test]
fn the_hops_die_with_it_and_clean_up() {
    let id = run_id("fl9");
    let child = floor(&id, "30", &[]);
    let kids = hops(child.pid());
    signal("-9", child.pid());
    // PR_SET_PDEATHSIG: SIGTERM to each hop; the last to leave removes the files (the
    // wait checks them).
    assert!(wait_until(Duration::from_secs(3), || kids.iter().all(|&k| !alive(k))), "hops outlived bench floor");
    let _ = child.wait();
}
