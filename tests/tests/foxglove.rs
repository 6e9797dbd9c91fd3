//! `bench run --foxglove`: a real WebSocket client speaking the Foxglove protocol receives
//! the run live at its rate, injects a fault that changes the outcome, and has malformed
//! publishes refused while the run goes on; the server is an onlooker that may die or stall
//! without touching the run, and dies with its orchestrator.

use std::time::{Duration, Instant};

use hil_tests::foxglove::{FoxgloveClient, free_port};
use hil_tests::{TempDir, Watched, alive, bench, healthy_scenario, role_pid, run_id, scenario, signal};
use serde_json::Value;

const LIMIT: Duration = Duration::from_secs(120);
const REGISTERED: Duration = Duration::from_secs(20);
/// One real-time run at a time (2 cores).
static REALTIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn a_foxglove_client_follows_the_run_and_its_fault_changes_the_outcome() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("fox");
    let id = run_id("fox");
    // hexa-rotor2-fail with its failure made a no-op: only the client's fault can fail rotor 2.
    let f = healthy_scenario(tmp.path());
    let addr = format!("127.0.0.1:{}", free_port());
    let dir = tmp.path().join("run");
    let child = hil_tests::realtime_run(&f, &dir, &id, "9", &["--json", "--foxglove", &addr], LIMIT);
    let mut c = FoxgloveClient::connect(&addr, Duration::from_secs(20));
    assert!(
        c.server_info["capabilities"].as_array().expect("caps").iter().any(|x| x == "clientPublish"),
        "{}",
        c.server_info
    );
    for t in ["/verdict", "/plant", "/tf", "/scene", "/log"] {
        c.subscribe(t, Duration::from_secs(5));
    }
    let schema =
        |c: &FoxgloveClient, t: &str| c.channels.values().find(|ch| ch.topic == t).map(|ch| ch.schema_name.clone());
    assert_eq!(schema(&c, "/tf").as_deref(), Some("foxglove.FrameTransform"));
    assert_eq!(schema(&c, "/scene").as_deref(), Some("foxglove.SceneUpdate"));
    assert_eq!(schema(&c, "/log").as_deref(), Some("foxglove.Log"));

    // At the run rate (1 kHz; /tf at 100 Hz, /scene at 30 Hz): count 2 s once the run flies.
    let (mut verdicts, mut tf, mut scene) = (0u64, 0u64, 0u64);
    let mut offsets = Vec::new();
    let t0 = Instant::now();
    c.until(Duration::from_secs(2), |_, r| {
        match r {
            Some(r) if r.topic == "/verdict" => {
                verdicts += 1;
                let v: Value = serde_json::from_slice(&r.payload).expect("verdict JSON");
                offsets.push(r.log_time_ns as i128 - v["header"]["t_sim_ns"].as_i64().expect("t_sim") as i128);
            }
            Some(r) if r.topic == "/tf" => {
                let v: Value = serde_json::from_slice(&r.payload).expect("tf JSON");
                assert_eq!(
                    (v["parent_frame_id"].as_str(), v["child_frame_id"].as_str()),
                    (Some("world"), Some("body"))
                );
                tf += 1;
            }
            Some(r) if r.topic == "/scene" => scene += 1,
            _ => {}
        }
        false
    });
    let secs = t0.elapsed().as_secs_f64();
    let rate = verdicts as f64 / secs;
    assert!(rate > 800.0, "{verdicts} verdicts in 2 s: {rate:.0}/s, the run is at 1000/s");
    assert!(tf as f64 / secs > 80.0 && scene as f64 / secs > 24.0, "/tf {tf}, /scene {scene} in {secs:.1} s");
    // Log time is the run's start (UTC) plus simulated time: one offset, near now.
    offsets.dedup();
    assert_eq!(offsets.len(), 1, "log time − sim time varies: {:?}", &offsets[..offsets.len().min(5)]);
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).expect("clock").as_nanos() as i128;
    assert!((now - offsets[0]).abs() < 60_000_000_000, "run start {} ns is not within a minute of now", offsets[0]);

    // Malformed and invalid faults are refused with a status, and never applied.
    c.advertise(1, "/inject", "json");
    c.publish(1, b"not json");
    c.publish(1, br#"{"kind":"rotor","rotor":9,"efficiency":0.0}"#);
    c.publish(1, br#"{"kind":"rotor","rotor":2,"efficiency":0.0,"extra":1}"#);
    let refused = |c: &FoxgloveClient| c.statuses.iter().filter(|(l, m)| *l == 2 && m.contains("refused")).count();
    assert!(c.until(Duration::from_secs(10), |c, _| refused(c) >= 3), "statuses: {:?}", c.statuses);
    assert!(c.statuses.iter().any(|(_, m)| m.contains("rotor") && m.contains("6 rotors")), "{:?}", c.statuses);

    // A real fault: rotor 2 fails, and the client sees the monitor switch to M2 live.
    c.publish(1, br#"{"kind":"rotor","rotor":2,"efficiency":0.0}"#);
    let mut cycle = None;
    let mut m2_at = None;
    let mut logged = Vec::new();
    let seen = c.until(Duration::from_secs(5), |c, r| {
        if let Some(r) = r.as_ref().filter(|r| r.topic == "/log") {
            let l: Value = serde_json::from_slice(&r.payload).expect("log JSON");
            logged.push(l["message"].as_str().unwrap_or("").to_owned());
        }
        if cycle.is_none() {
            cycle = c.statuses.iter().find_map(|(_, m)| {
                m.split("applies at plant cycle ").nth(1).and_then(|n| n.trim().parse::<u64>().ok())
            });
        }
        if let Some(r) = r.filter(|r| r.topic == "/plant") {
            let p: Value = serde_json::from_slice(&r.payload).expect("plant JSON");
            if p["mode"] == "M2" {
                m2_at.get_or_insert(p["header"]["cycle"].as_u64().expect("cycle"));
            }
        }
        cycle.is_some() && m2_at.is_some() && logged.iter().any(|m| m.contains("M2"))
    });
    assert!(seen, "applied at {cycle:?}, M2 seen at {m2_at:?}; statuses {:?}; /log {logged:?}", c.statuses);
    let (cycle, m2_at) = (cycle.expect("cycle"), m2_at.expect("m2"));
    assert!(m2_at > cycle && m2_at < cycle + 500, "fault at cycle {cycle}, M2 at {m2_at}");

    let out = child.wait();
    assert!(matches!(out.status.code(), Some(0 | 1)), "{}", text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("--json stays JSON with the server's output on stderr");
    assert_eq!(v["ended"], "completed", "{v}");
    assert_eq!(v["mode_switches"][0]["to"], "M2", "{v}");
    assert!(hil_tests::rotor_fault_at(&v, cycle, 2), "{v}");
    let applied = v["plant_timing"]["faults_applied"].as_array().expect("faults");
    assert!(
        !applied.iter().any(|a| a[1].as_str().is_some_and(|k| k.contains("rotor: 9"))),
        "a refused fault was applied: {v}"
    );
    let err = text(&out.stderr);
    assert!(err.contains("3 client faults refused"), "{err}");
}

/// The server may be killed, stopped or terminated mid-run: the run completes, passes, and
/// names what happened; no process or file of the run is left (the wait checks that).
#[test]
fn the_foxglove_server_dying_or_stalling_leaves_the_run_flying() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    for (sig, said) in
        [("-9", "exited (killed by signal 9)"), ("-STOP", "is stopped (SIGSTOP)"), ("-TERM", "exited (exit status 0)")]
    {
        let tmp = TempDir::new("foxsig");
        let id = run_id("foxsig");
        let (f, addr) = (scenario("hexa-rotor2-fail.toml"), format!("127.0.0.1:{}", free_port()));
        let child = hil_tests::realtime_run(&f, tmp.path(), &id, "7", &["--json", "--foxglove", &addr], LIMIT);
        let pid = role_pid(&id, "foxglove", REGISTERED);
        let mut c = FoxgloveClient::connect(&addr, Duration::from_secs(20));
        c.subscribe("/verdict", Duration::from_secs(5));
        assert!(c.until(Duration::from_secs(5), |_, r| r.is_some()), "{sig}: no data before the signal");
        signal(sig, pid);
        let out = child.wait();
        let err = text(&out.stderr);
        assert!(out.status.success(), "{sig}: {err}");
        let v: Value = serde_json::from_slice(&out.stdout).expect("json");
        assert_eq!(v["ended"], "completed", "{sig}: {v}");
        assert_eq!(v["plant_timing"]["cycles"], 7000, "{sig}: {v}");
        assert!(err.contains(&format!("foxglove (pid {pid}) {said}; the run goes on")), "{sig}: {err}");
        assert!(!alive(pid), "{sig}: the server outlived its run");
    }
}

/// Lockstep waits for nothing it need not: a server stopped with a client attached, while
/// the live tap's queues overflow, leaves the run at full speed to its last cycle (were the
/// tap lossless, the chain would block on it and the hang bound would end the run).
#[test]
fn a_stopped_foxglove_server_never_holds_up_lockstep() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("foxls");
    let id = run_id("foxls");
    let f = scenario("hexa-rotor2-fail.toml");
    let addr = format!("127.0.0.1:{}", free_port());
    let (f, d) = (f.to_str().expect("utf8"), tmp.path().to_str().expect("utf8"));
    // 200,000 cycles: about 4 s at lockstep speed, so the stop lands mid-run.
    let args =
        ["run", f, "--lockstep", "--duration-s", "200", "--json", "--run-id", &id, "--out", d, "--foxglove", &addr];
    let child = Watched::spawn(bench(args), LIMIT).run(&id);
    let pid = role_pid(&id, "foxglove", REGISTERED);
    let mut c = FoxgloveClient::connect(&addr, Duration::from_secs(20));
    c.subscribe("/plant", Duration::from_secs(5));
    assert!(c.until(Duration::from_secs(5), |_, r| r.is_some()), "no data before the stop");
    signal("-STOP", pid);
    let out = child.wait();
    let err = text(&out.stderr);
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["ended"], "completed", "{v}\n{err}");
    assert_eq!(v["plant_timing"]["cycles"], 200_000, "{v}");
    assert!(err.contains("is stopped (SIGSTOP); the run goes on"), "{err}");
    println!("lockstep with a stopped Foxglove server: {} cycles/s", v["cycles_per_s"]);
}

#[test]
fn the_foxglove_server_dies_with_a_killed_orchestrator() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("foxk9");
    let id = run_id("foxk9");
    let (f, addr) = (scenario("hexa-rotor2-fail.toml"), format!("127.0.0.1:{}", free_port()));
    let child =
        hil_tests::realtime_run(&f, tmp.path(), &id, "30", &["--foxglove", &addr], LIMIT).grace(Duration::from_secs(2));
    let pid = role_pid(&id, "foxglove", REGISTERED);
    let _c = FoxgloveClient::connect(&addr, Duration::from_secs(20));
    signal("-9", child.pid());
    assert!(hil_tests::wait_until(Duration::from_secs(1), || !alive(pid)), "the server outlived its orchestrator");
    // The wait checks that no process and no file of the run is left.
    let _ = child.wait();
}

#[test]
fn a_taken_or_bad_foxglove_address_is_refused_before_the_run_starts() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = taken.local_addr().expect("addr").to_string();
    for (arg, said) in [(addr.as_str(), "cannot listen there"), ("localhost:80x", "is not HOST:PORT")] {
        let id = run_id("foxbad");
        let out = Watched::spawn(bench(["run", "--run-id", &id, "--foxglove", arg]), LIMIT).run(&id).wait();
        assert_eq!(out.status.code(), Some(2), "{arg}: {}", text(&out.stderr));
        let err = text(&out.stderr);
        assert!(err.contains("--foxglove") && err.contains(said), "{arg}: {err}");
    }
}
