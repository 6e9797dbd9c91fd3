//! `bench run` over real processes and real iceoryx2: expectations, bit-identical records,
//! dead roles, stale shared memory, malformed input and live fault injection.

use std::collections::BTreeMap;
use std::process::Command;
use std::time::{Duration, Instant};

use bench_record::record::read;
use hil_tests::{
    TempDir, Watched, bench, bench_exe, bench_output, is_root, role_pid, run_files, run_id, scenario, skip, streams,
};
use serde_json::Value;

const LIMIT: Duration = Duration::from_secs(120);
/// How long a run may take to register its roles.
const REGISTERED: Duration = Duration::from_secs(20);

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn lockstep_run_passes_and_matches_sim_and_itself() {
    let tmp = TempDir::new("lockstep");
    let f = scenario("hexa-rotor2-fail.toml");
    let f = f.to_str().expect("utf8");
    let (a, b, sim) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("sim"));
    for (dir, id) in [(&a, run_id("lsa")), (&b, run_id("lsb"))] {
        let out = bench_output(&["run", f, "--lockstep", "--out", dir.to_str().expect("utf8"), "--run-id", &id], LIMIT);
        assert!(out.status.success(), "stdout {}\nstderr {}", text(&out.stdout), text(&out.stderr));
        let stdout = text(&out.stdout);
        assert!(stdout.contains("M1 -> M2") && stdout.contains("monitor path"), "{stdout}");
        assert!(run_files(&id).is_empty(), "shm left: {:?}", run_files(&id));
    }
    let out = bench_output(&["sim", f, "--out", sim.to_str().expect("utf8")], LIMIT);
    assert!(out.status.success());

    let (ra, rb, rs) = (streams(&a.join("run.mcap")), streams(&b.join("run.mcap")), streams(&sim.join("run.mcap")));
    for topic in ["/plant", "/estimate", "/verdict", "/fault", "/tf", "/scene", "/log"] {
        assert_eq!(ra[topic].len(), rs[topic].len(), "{topic} count");
        assert!(ra[topic] == rb[topic], "{topic}: two runs differ");
        assert!(ra[topic] == rs[topic], "{topic}: bench run differs from bench sim");
    }
    assert_eq!(ra["/plant"].len(), 12_000);

    let summary: Value =
        serde_json::from_slice(&std::fs::read(a.join("summary.json")).expect("summary")).expect("json");
    let sim_summary: Value =
        serde_json::from_slice(&std::fs::read(sim.join("summary.json")).expect("summary")).expect("json");
    for k in ["mode_switches", "min_s", "final", "crashed", "expectations"] {
        assert_eq!(summary[k], sim_summary[k], "{k}");
    }
    hil_tests::assert_metrics_consistent(&summary, 12_000);

    recording_replays_in_foxglove(&a.join("run.mcap"), f);

    // The report draws the figures, each as SVG and PNG, and exports the cycles.
    let out = bench_output(&["report", a.to_str().expect("utf8")], LIMIT);
    assert!(out.status.success(), "{}", text(&out.stderr));
    for f in ["fig6-states-and-measures.svg", "fig7-rotor-thrusts.svg", "latency-histogram.svg", "cycles.csv"] {
        let body = std::fs::read_to_string(a.join(f)).expect(f);
        assert!(body.len() > 1000, "{f} is nearly empty");
    }
    for f in ["fig6-states-and-measures.png", "fig7-rotor-thrusts.png", "latency-histogram.png"] {
        hil_tests::assert_png_drawn(&a.join(f));
    }
    let fig6 = std::fs::read_to_string(a.join("fig6-states-and-measures.svg")).expect("svg");
    for label in ["mode M1", "mode M2", "rotor 2 efficiency 0", "yaw"] {
        assert!(fig6.contains(label), "Fig. 6 has no `{label}`");
    }
    assert!(!a.join("esc-telemetry.svg").exists(), "no ESC figure without ESC telemetry");
    let csv = std::fs::read_to_string(a.join("cycles.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 12_001);
    assert!(std::fs::read_to_string(a.join("fig6-states-and-measures.svg")).expect("svg").contains("s2"));
    let out = bench_output(&["report", tmp.path().to_str().expect("utf8")], LIMIT);
    assert_eq!(out.status.code(), Some(2), "a folder without run.mcap is bad input");
}

/// What Foxglove needs to replay `mcap` (hexa-rotor2-fail, lockstep, read with the `mcap`
/// crate itself): the well-known channels, the fault at its apply time, the scenario and
/// airframe attached, the run described, and schemas that name their enums.
fn recording_replays_in_foxglove(mcap: &std::path::Path, scenario_file: &str) {
    let bytes = std::fs::read(mcap).expect("run.mcap");
    let summary = mcap::Summary::read(&bytes).expect("summary").expect("a complete file");
    let channel = |topic: &str| {
        summary.channels.values().find(|c| c.topic == topic).unwrap_or_else(|| panic!("no channel {topic}")).clone()
    };
    for (topic, schema) in
        [("/tf", "foxglove.FrameTransform"), ("/scene", "foxglove.SceneUpdate"), ("/log", "foxglove.Log")]
    {
        let c = channel(topic);
        let s = c.schema.as_ref().expect("schema");
        assert_eq!((s.name.as_str(), s.encoding.as_str(), c.message_encoding.as_str()), (schema, "jsonschema", "json"));
    }
    let verdict: Value =
        serde_json::from_slice(&channel("/verdict").schema.as_ref().expect("schema").data).expect("json");
    let mode = &verdict["properties"]["mode"];
    assert_eq!(mode["enum"], serde_json::json!(["INVALID", "M1", "M2", "M3", "LAND", "UNKNOWN"]), "{mode}");
    assert!(mode["description"].as_str().is_some_and(|d| !d.is_empty()), "{mode}");
    assert!(verdict["required"].as_array().is_some_and(|r| r.iter().any(|f| f == "reason")), "{verdict}");

    let meta: Vec<_> = summary
        .metadata_indexes
        .iter()
        .map(|i| mcap::read::metadata(&bytes, i).expect("metadata"))
        .filter(|m| m.name == "bench")
        .collect();
    assert_eq!(meta.len(), 1, "one metadata `bench`");
    let m = &meta[0].metadata;
    for k in ["version", "command_line", "run_id", "run_start_utc", "scenario_file", "airframe_file"] {
        assert!(m.get(k).is_some_and(|v| !v.is_empty()), "metadata `{k}` missing: {m:?}");
    }
    assert_eq!(m["clock"], "lockstep");
    assert!(m["command_line"].contains("--lockstep"), "{m:?}");
    let start: u64 = m["run_start_utc_ns"].parse().expect("run start");
    // A UTC time of this century, not 1970.
    assert!(start > 1_600_000_000_000_000_000, "run start {start}");

    let names: Vec<String> = summary
        .attachment_indexes
        .iter()
        .map(|i| {
            let a = mcap::read::attachment(&bytes, i).expect("attachment");
            if a.name.starts_with("scenario/") {
                assert_eq!(
                    &*a.data,
                    std::fs::read(scenario_file).expect("scenario").as_slice(),
                    "scenario attached as is"
                );
            }
            a.name
        })
        .collect();
    assert!(names.contains(&"scenario/hexa-rotor2-fail.toml".to_string()), "{names:?}");
    assert!(names.iter().any(|n| n.starts_with("airframe/") && n.ends_with(".toml")), "{names:?}");

    let mut faults = Vec::new();
    let (mut tf, mut scene, mut log) = (0, 0, Vec::new());
    for msg in mcap::MessageStream::new(&bytes).expect("messages") {
        let msg = msg.expect("message");
        assert!(msg.log_time >= start, "{}: log time before the run started", msg.channel.topic);
        let body = || serde_json::from_slice::<Value>(&msg.data).expect("json");
        match msg.channel.topic.as_str() {
            "/fault" if body()["kind"] == "ROTOR" => faults.push((msg.log_time - start, body())),
            "/tf" => tf += 1,
            "/scene" => scene += 1,
            "/log" => log.push(body()["message"].as_str().expect("message").to_string()),
            _ => {}
        }
    }
    // Cycle 5000 at 1 kHz: the failure is at 5.000 s on the timeline, not at 0.
    assert_eq!(faults.len(), 1, "{faults:?}");
    assert_eq!(faults[0].0, 5_000_000_000, "{:?}", faults[0].1);
    assert_eq!(faults[0].1["text"], "rotor 2 efficiency 0");
    // 12 s: /tf at 100 Hz and /scene at 30 Hz of simulated time (plant samples run from
    // t = 1 ms to 12.000 s: the first one, then one per 10 ms).
    assert_eq!(tf, 1201);
    assert!((355..=365).contains(&scene), "{scene} scene updates");
    assert!(log.iter().any(|l| l.contains("rotor 2 efficiency 0")), "{log:?}");
    assert!(log.iter().any(|l| l.contains("M1 → M2")), "{log:?}");
}

/// Start a real-time run that lasts long enough to be interfered with.
fn start_realtime(id: &str, dir: &std::path::Path, seconds: &str) -> Watched {
    hil_tests::realtime_run(&scenario("hexa-rotor2-fail.toml"), dir, id, seconds, &[], LIMIT)
}

fn kill9(pid: u32) {
    let ok = Command::new("kill").args(["-9", &pid.to_string()]).status().expect("kill");
    assert!(ok.success());
}

#[test]
fn killing_the_observer_stops_the_run_cleanly() {
    let tmp = TempDir::new("killobs");
    let id = run_id("kob");
    let child = start_realtime(&id, tmp.path(), "30");
    let obs = role_pid(&id, "observer", REGISTERED);
    std::thread::sleep(Duration::from_millis(800));
    kill9(obs);
    let out = child.wait();
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.contains("role observer died") && err.contains("signal 9"), "{err}");
    // The recording is finalised and readable.
    assert!(!read(&tmp.path().join("run.mcap")).expect("readable after a dead role").is_empty());
}

#[test]
fn a_run_starts_fine_after_a_kill_9_left_stale_shm() {
    let tmp = TempDir::new("stale");
    let id = run_id("stl");
    let child = start_realtime(&id, &tmp.path().join("dead"), "30").files_may_stay();
    let pids: Vec<u32> =
        ["plant", "observer", "monitor", "fault-injector"].iter().map(|r| role_pid(&id, r, REGISTERED)).collect();
    std::thread::sleep(Duration::from_millis(500));
    kill9(child.pid());
    // The roles die with the orchestrator (SIGTERM from PR_SET_PDEATHSIG); kill any that
    // are still there so that nothing cleans up after them.
    for p in pids {
        let _ = Command::new("kill").args(["-9", &p.to_string()]).status();
    }
    let _ = child.wait();
    assert!(!run_files(&id).is_empty(), "kill -9 should have left shared memory behind");
    let id2 = run_id("st2");
    let f = scenario("hexa-rotor2-fail.toml");
    let out = bench_output(
        &["run", f.to_str().expect("utf8"), "--run-id", &id2, "--out", tmp.path().join("ok").to_str().expect("utf8")],
        LIMIT,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(run_files(&id).is_empty(), "the dead run's shm was not swept: {:?}", run_files(&id));
    assert!(run_files(&id2).is_empty());
}

#[test]
fn malformed_scenario_names_file_line_and_field() {
    let tmp = TempDir::new("bad");
    let f =
        hil_tests::edited_scenario(tmp.path(), "hexa-rotor2-fail.toml", "broken.toml", &[("rotor = 2", "rotr = 2")]);
    let out = bench_output(&["run", f.to_str().expect("utf8")], LIMIT);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(err.contains("broken.toml:") && err.contains("rotr"), "{err}");
    let out = bench_output(&["run", "no-such-scenario"], LIMIT);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("no-such-scenario"));
}

#[test]
fn a_cpu_the_machine_lacks_is_refused_before_any_role_starts() {
    let out = bench_output(&["run", "--cpu", "64"], LIMIT);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("--cpu 64: this machine has CPUs"), "{}", text(&out.stderr));
}

#[test]
fn a_can_scenario_on_a_missing_interface_is_refused_before_any_role_starts() {
    let tmp = TempDir::new("nocan");
    let edit = [("iface = \"vcan0\"", "iface = \"nocan7\"")];
    let f = hil_tests::edited_scenario(tmp.path(), "hexa-rotor2-fail-can.toml", "nocan.toml", &edit);
    let id = run_id("nocan");
    let out = tmp.path().join("run");
    let res =
        bench_output(&["run", f.to_str().expect("utf8"), "--run-id", &id, "--out", out.to_str().expect("utf8")], LIMIT);
    assert_eq!(res.status.code(), Some(2), "{}", text(&res.stderr));
    let err = text(&res.stderr);
    assert!(err.contains("nocan.toml") && err.contains("nocan7"), "{err}");
    assert!(run_files(&id).is_empty(), "a role started: {:?}", run_files(&id));
    assert!(!out.join("run.mcap").exists(), "the recorder started");
}

/// Scheduling policy of `pid` (0 = SCHED_OTHER, 1 = SCHED_FIFO) and its real-time priority,
/// from /proc/PID/stat fields 40 and 41.
fn sched_of(pid: u32) -> Option<(u32, u32)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after_comm = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = after_comm.split_whitespace().collect();
    // after_comm starts at field 3.
    Some((f.get(40 - 3)?.parse().ok()?, f.get(41 - 3)?.parse().ok()?)).map(|(prio, policy)| (policy, prio))
}

#[test]
fn rt_priority_runs_the_chain_under_sched_fifo_and_says_why_when_it_cannot() {
    for wait in ["spin", "yield", "paced:100"] {
        let out = bench_output(&["run", "--rt-priority", "50", "--wait", wait], LIMIT);
        assert_eq!(out.status.code(), Some(2), "{wait}");
        assert!(text(&out.stderr).contains("--rt-priority needs --wait block"), "{wait}: {}", text(&out.stderr));
    }
    let out = bench_output(&["run", "--rt-priority", "0"], LIMIT);
    assert_eq!(out.status.code(), Some(2), "priority 0 is not a SCHED_FIFO priority");
    if !is_root() {
        // Without the privilege, the refusal comes before any role starts.
        let out = bench_output(&["run", "--realtime", "--rt-priority", "50"], LIMIT);
        assert!(!out.status.success());
        assert!(text(&out.stderr).contains("not permitted to use SCHED_FIFO"), "{}", text(&out.stderr));
        skip("running under SCHED_FIFO needs root");
        return;
    }
    // As root: an unprivileged user (setpriv, util-linux) is refused with what to grant.
    let mut np = Command::new("setpriv");
    np.args(["--reuid", "65534", "--regid", "65534", "--clear-groups"]).arg(bench_exe());
    np.args(["run", "--realtime", "--rt-priority", "50", "--duration-s", "1"]).current_dir("/");
    np.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
    let np = Watched::spawn(np, LIMIT).wait();
    assert!(!np.status.success());
    assert!(text(&np.stderr).contains("not permitted to use SCHED_FIFO"), "{}", text(&np.stderr));
    // And root gets it: plant, observer and monitor under SCHED_FIFO 50, the injector not.
    let tmp = TempDir::new("fifo");
    let id = run_id("fifo");
    let dir = tmp.path().to_str().expect("utf8");
    let args = ["run", "--realtime", "--duration-s", "3", "--rt-priority", "50", "--run-id", &id, "--out", dir];
    let child = Watched::spawn(bench(args), LIMIT).run(&id);
    let start = Instant::now();
    let mut seen = BTreeMap::new();
    for role in ["plant", "observer", "monitor", "fault-injector"] {
        let pid = role_pid(&id, role, REGISTERED);
        loop {
            let s = sched_of(pid);
            if s == Some((1, 50)) || role == "fault-injector" || start.elapsed() > Duration::from_secs(10) {
                seen.insert(role, s);
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    let out = child.wait();
    for role in ["plant", "observer", "monitor"] {
        assert_eq!(seen[role], Some((1, 50)), "{role} not under SCHED_FIFO 50: {seen:?}");
    }
    assert_eq!(seen["fault-injector"].map(|s| s.0), Some(0), "{seen:?}");
    assert!(!text(&out.stderr).contains("rt-priority"), "{}", text(&out.stderr));
}

#[test]
fn bench_inject_fails_a_rotor_on_a_running_bench() {
    let tmp = TempDir::new("inject");
    let af = hil_tests::repo().join("configs/airframes/hexa-du2015-pnpnpn.toml");
    let f = tmp.path().join("hover.toml");
    std::fs::write(
        &f,
        format!("airframe = {:?}\nduration_s = 5.0\n[observer]\nq_torque = 1.0\n[[expect]]\nkind = \"no_crash\"\n", af),
    )
    .expect("write");
    let id = run_id("inj");
    let out_dir = tmp.path().join("run");
    let args = [
        "run",
        f.to_str().expect("utf8"),
        "--realtime",
        "--json",
        "--run-id",
        &id,
        "--out",
        out_dir.to_str().expect("utf8"),
    ];
    let child = Watched::spawn(bench(args), LIMIT).run(&id);
    role_pid(&id, "fault-injector", REGISTERED);
    std::thread::sleep(Duration::from_millis(1500));
    let list = bench_output(&["list"], LIMIT);
    assert!(text(&list.stdout).contains(&id), "{}", text(&list.stdout));
    let inj = bench_output(&["inject", "--run", &id, "rotor", "2", "--efficiency", "0"], LIMIT);
    assert!(inj.status.success(), "{}", text(&inj.stderr));
    let bad = bench_output(&["inject", "--run", &id, "rotor", "9", "--efficiency", "0"], LIMIT);
    assert_eq!(bad.status.code(), Some(2));
    let out = child.wait();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    let sw = v["mode_switches"].as_array().expect("switches");
    assert!(!sw.is_empty() && sw[0]["to"] == "M2", "the injected failure must switch to M2: {v}");
    let applied = v["plant_timing"]["faults_applied"].as_array().expect("faults");
    assert!(applied.iter().any(|f| f[1].as_str().is_some_and(|s| s.contains("Rotor"))), "{applied:?}");
    // The cycle the operator is told is the cycle the plant applied it at.
    let told = hil_tests::told_cycle(&inj);
    assert!(
        applied.iter().any(|f| f[0].as_u64() == Some(told) && f[1].as_str().is_some_and(|s| s.contains("Rotor"))),
        "told cycle {told}, applied {applied:?}"
    );
}
