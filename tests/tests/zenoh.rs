//! `bench run --zenoh`: the gateway puts the run on real Zenoh (loopback, a free port each);
//! `bench list --connect` and `bench inject --connect` work through it as another host would;
//! a Python eclipse-zenoh client decodes verdicts from the documented layout alone; the
//! gateway may die or stall without touching the run.

use std::process::{Command, Output};
use std::time::{Duration, Instant};

use hil_tests::foxglove::free_port;
use hil_tests::tmux::{Tmux, shell};
use hil_tests::{Reaped, TempDir, Watched, bench, healthy_scenario, role_pid, run_id, scenario, signal, skip};
use serde_json::Value;

const LIMIT: Duration = Duration::from_secs(120);
const REGISTERED: Duration = Duration::from_secs(20);
/// One real-time run at a time (2 cores).
static REALTIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn out_of(mut c: Command) -> Output {
    c.output().expect("bench runs")
}

/// `bench list --connect EP` until it names `id` (the gateway needs a moment after the run).
fn listed(ep: &str, id: &str, within: Duration) -> String {
    let t = Instant::now();
    loop {
        let out = out_of(bench(["list", "--connect", ep]));
        let s = text(&out.stdout);
        if s.contains(id) || t.elapsed() > within {
            assert!(out.status.success(), "{}", text(&out.stderr));
            return s;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn a_remote_host_lists_the_run_and_its_inject_changes_the_outcome() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("zen");
    let id = run_id("zen");
    // hexa-rotor2-fail with its failure made a no-op: only the remote fault can fail rotor 2.
    let f = healthy_scenario(tmp.path());
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let dir = tmp.path().join("run");
    let (f, d) = (f.to_str().expect("utf8"), dir.to_str().expect("utf8"));
    let args = [
        "run",
        f,
        "--realtime",
        "--duration-s",
        "8",
        "--json",
        "--run-id",
        &id,
        "--out",
        d,
        "--zenoh",
        &ep,
        "--rig",
        "lab-a",
    ];
    let child = Watched::spawn(bench(args), LIMIT).run(&id);
    let list = listed(&ep, &id, Duration::from_secs(20));
    assert!(list.contains(&format!("{id}  rig lab-a  scenario healthy  running")), "{list}");
    // Another rig's name finds nothing.
    let other = out_of(bench(["list", "--connect", &ep, "--rig", "lab-b"]));
    assert!(text(&other.stdout).contains("no gateway answered"), "{}", text(&other.stdout));

    // Refused by the gateway's checks, named, and the run goes on.
    let bad = out_of(bench(["inject", "--connect", &ep, "--run", &id, "rotor", "9", "--efficiency", "0"]));
    assert_eq!(bad.status.code(), Some(2), "{}", text(&bad.stderr));
    assert!(text(&bad.stderr).contains("rotor 9 outside 1..=6"), "{}", text(&bad.stderr));

    let good =
        out_of(bench(["inject", "--connect", &ep, "--run", &id, "--rig", "lab-a", "rotor", "2", "--efficiency", "0"]));
    assert!(good.status.success(), "{}", text(&good.stderr));
    let said = text(&good.stdout);
    let cycle: u64 = said
        .split("applies at plant cycle ")
        .nth(1)
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no cycle in `{said}`"));

    let out = child.wait();
    assert!(matches!(out.status.code(), Some(0 | 1)), "{}", text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("--json stays JSON with the gateway's output on stderr");
    assert_eq!(v["ended"], "completed", "{v}");
    assert_eq!(v["mode_switches"][0]["to"], "M2", "the remote fault changed the outcome: {v}");
    assert!(hil_tests::rotor_fault_at(&v, cycle, 2), "{v}");
    let err = text(&out.stderr);
    assert!(err.contains("faults refused") && err.contains("1 faults refused"), "{err}");
}

/// `bench watch --connect` in a real terminal: the live console of a run on "another host",
/// through its gateway; the keys `3` `f` fail rotor 3 and the run switches.
#[test]
fn a_remote_console_watches_the_run_and_a_key_fails_rotor_3() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("zwat");
    let id = run_id("zwat");
    let f = healthy_scenario(tmp.path());
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let dir = tmp.path().join("run");
    let (f, d) = (f.to_str().expect("utf8"), dir.to_str().expect("utf8"));
    let args = [
        "run",
        f,
        "--realtime",
        "--duration-s",
        "9",
        "--json",
        "--run-id",
        &id,
        "--out",
        d,
        "--zenoh",
        &ep,
        "--rig",
        "lab-w",
    ];
    let child = Watched::spawn(bench(args), LIMIT).run(&id);
    let _ = listed(&ep, &id, Duration::from_secs(20));
    let Some(tmux) = Tmux::start("zwatch", &shell(tmp.path(), &["watch", "--connect", &ep, "--run", &id])) else {
        return;
    };
    let cycle = tmux.fail_rotor(3, LIMIT);
    tmux.wait_for("mode M2", LIMIT, |s| s.contains("mode M2"));
    let out = child.wait();
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    assert!(hil_tests::rotor_fault_at(&v, cycle, 3), "{v}");
    assert_eq!(v["mode_switches"][0]["to"], "M2", "{v}");
    let end = tmux.wait_for("the end of the run", LIMIT, |s| s.contains("completed (last sample seen)"));
    assert!(end.contains("lab-w"), "{end}");
    tmux.keys(&["q"]);
}

/// The wire format without our code: Python's eclipse-zenoh subscribes to `hil/**` and
/// unpacks verdicts with `struct` from the layout bench-rig/doc/several-machines.md documents.
#[test]
fn a_python_client_decodes_verdicts_from_the_documented_layout() {
    let probe = Command::new("python3").args(["-c", "import zenoh"]).output();
    if !probe.as_ref().is_ok_and(|o| o.status.success()) {
        skip("python3 with eclipse-zenoh is missing (`pip install eclipse-zenoh`; .ci/run installs it)");
        return;
    }
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("zpy");
    let id = run_id("zpy");
    let (f, ep) = (scenario("hexa-rotor2-fail.toml"), format!("tcp/127.0.0.1:{}", free_port()));
    let child = hil_tests::realtime_run(&f, tmp.path(), &id, "4", &["--zenoh", &ep, "--rig", "py"], LIMIT);
    let _ = listed(&ep, &id, Duration::from_secs(20));
    let script = hil_tests::repo().join("tests/python/verdicts.py");
    let py = Command::new("python3").arg(&script).args([&ep, "300"]).output().expect("python3 runs");
    assert!(py.status.success(), "{}{}", text(&py.stdout), text(&py.stderr));
    let lines: Vec<Value> = text(&py.stdout).lines().map(|l| serde_json::from_str(l).expect("json line")).collect();
    assert_eq!(lines.len(), 300, "{lines:?}");
    for w in lines.windows(2) {
        assert!(w[1]["cycle"].as_u64() > w[0]["cycle"].as_u64(), "{w:?}");
    }
    for l in &lines {
        assert_eq!(l["key"], format!("hil/py/{id}/verdict"), "{l}");
        assert_eq!(l["encoding"], "application/octet-stream;hil/SafetyVerdict/v1", "{l}");
        assert_eq!(l["mode"], 1, "M1 before the failure at 5 s: {l}");
        let sigma = l["sigma1"].as_f64().expect("sigma");
        assert!(sigma > 0.0 && sigma <= 1.0, "{l}");
    }
    let out = child.wait();
    // 4 s of the scenario: its failure at 5 s never comes, so its expectations fail (exit 1).
    assert!(matches!(out.status.code(), Some(0 | 1)), "{}", text(&out.stderr));
}

/// The gateway may be killed, stopped or terminated mid-run: the run completes and names
/// what happened; no process or file of the run is left (the wait checks that).
#[test]
fn the_gateway_dying_or_stalling_leaves_the_run_flying() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    for (sig, said) in
        [("-9", "exited (killed by signal 9)"), ("-STOP", "is stopped (SIGSTOP)"), ("-TERM", "exited (exit status 0)")]
    {
        let tmp = TempDir::new("zsig");
        let id = run_id("zsig");
        let (f, ep) = (scenario("hexa-rotor2-fail.toml"), format!("tcp/127.0.0.1:{}", free_port()));
        let child = hil_tests::realtime_run(&f, tmp.path(), &id, "6", &["--json", "--zenoh", &ep], LIMIT);
        let pid = role_pid(&id, "gateway", REGISTERED);
        let _ = listed(&ep, &id, Duration::from_secs(20));
        signal(sig, pid);
        let out = child.wait();
        let err = text(&out.stderr);
        assert!(out.status.success(), "{sig}: {err}");
        assert!(err.contains(&format!("gateway (pid {pid}) {said}; the run goes on without it")), "{sig}: {err}");
        let v: Value = serde_json::from_slice(&out.stdout).expect("json");
        assert_eq!(v["ended"], "completed", "{sig}: {v}");
        // Nobody answers for the run any more.
        let after = out_of(bench(["list", "--connect", &ep]));
        assert!(!text(&after.stdout).contains(&id), "{sig}: {}", text(&after.stdout));
    }
}

/// `bench record --connect`, started before the run as a lab server's would be, writes the
/// same recording as the rig's own, message by message (real time: the gateway keeps up).
/// Killed mid-run it leaves the rig unaffected; started again it picks up the next run.
#[test]
fn a_remote_recorder_writes_the_rigs_recording_and_may_die_and_come_back() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("zrec");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let remote = tmp.path().join("remote");
    let record = |runs: &str| {
        Reaped::spawn(bench(["record", "--connect", &ep, "--runs", runs, "--out", remote.to_str().expect("utf8")]))
    };
    let f = scenario("hexa-rotor2-fail.toml");
    let fly = |id: &str, secs: &str| {
        let d = tmp.path().join(id);
        let args = ["run", f.to_str().expect("utf8"), "--realtime", "--duration-s", secs, "--run-id", id];
        let mut c = bench(args);
        c.args(["--out", d.to_str().expect("utf8"), "--zenoh", &ep, "--rig", "lab"]);
        Watched::spawn(c, LIMIT).run(id)
    };

    // 1. Recorded whole: every channel equal to the rig's, message by message.
    let rec = record("1");
    std::thread::sleep(Duration::from_millis(500));
    let a = run_id("zra");
    let out = fly(&a, "6").wait();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let rec = rec.output_within(Duration::from_secs(20));
    let said = text(&rec.stdout);
    assert!(rec.status.success(), "{said}{}", text(&rec.stderr));
    assert!(
        said.contains(&format!("recorded run {a} (rig lab)"))
            && said.contains("from cycle 0, 0 cycles lost, completed"),
        "{said}"
    );
    let local = hil_tests::streams(&tmp.path().join(&a).join("run.mcap"));
    let theirs = hil_tests::streams(&remote.join("lab").join(&a).join("run.mcap"));
    assert_eq!(local.keys().collect::<Vec<_>>(), theirs.keys().collect::<Vec<_>>());
    for (topic, msgs) in &local {
        assert_eq!(msgs.len(), theirs[topic].len(), "{topic}");
        assert!(msgs == &theirs[topic], "{topic}: the remote recording differs");
    }
    let s: Value =
        serde_json::from_slice(&std::fs::read(remote.join("lab").join(&a).join("summary.json")).expect("summary"))
            .expect("json");
    let l: Value = serde_json::from_slice(&std::fs::read(tmp.path().join(&a).join("summary.json")).expect("summary"))
        .expect("json");
    assert_eq!(
        (s["cycles"].clone(), s["mode_switches"].clone()),
        (l["cycles"].clone(), l["mode_switches"].clone()),
        "{s}"
    );
    assert_eq!(s["expectations"], l["expectations"], "{s}");
    // inputs/ loads on its own: the recorded scenario flies again here.
    let again = out_of(bench([
        "sim",
        remote.join("lab").join(&a).join("inputs/hexa-rotor2-fail.toml").to_str().expect("utf8"),
        "--json",
    ]));
    assert!(again.status.success(), "{}", text(&again.stderr));

    // 2. Killed mid-run: the rig flies on and completes.
    let rec = record("5");
    std::thread::sleep(Duration::from_millis(500));
    let b = run_id("zrb");
    let run = fly(&b, "7");
    std::thread::sleep(Duration::from_secs(3));
    signal("-9", rec.id());
    drop(rec);
    let out = run.wait();
    assert!(out.status.success(), "{}", text(&out.stderr));

    // 3. Started again: it picks up the next run.
    let rec = record("1");
    std::thread::sleep(Duration::from_millis(500));
    let c = run_id("zrc");
    let out = fly(&c, "3").wait();
    assert!(matches!(out.status.code(), Some(0 | 1)), "{}", text(&out.stderr));
    let rec = rec.output_within(Duration::from_secs(20));
    let said = text(&rec.stdout);
    assert!(said.contains(&format!("recorded run {c} (rig lab)")), "{said}{}", text(&rec.stderr));
    assert!(
        remote.join("lab").join(&c).join("run.mcap").exists()
            && remote.join("lab").join(&c).join("summary.json").exists()
    );
}

/// The remote recorder's part of the failure matrix (killed: above). Stopped (SIGSTOP) for
/// 2 s mid-run, the rig flies on and completes; continued, the recorder closes that run.
/// Terminated (SIGTERM) mid-run, it closes the open recording readable, says so, exits 130
/// and logs no error (it once logged Zenoh's for every sample still arriving at close).
#[test]
fn a_remote_recorder_stopped_or_terminated_leaves_the_rig_flying_and_its_recording_readable() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("zrst");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let remote = tmp.path().join("remote");
    let f = scenario("hexa-rotor2-fail.toml");
    let fly = |id: &str| {
        let d = tmp.path().join(id);
        let args = ["run", f.to_str().expect("utf8"), "--realtime", "--duration-s", "6", "--run-id", id, "--json"];
        let mut c = bench(args);
        c.args(["--out", d.to_str().expect("utf8"), "--zenoh", &ep, "--rig", "lab"]);
        Watched::spawn(c, LIMIT).run(id)
    };
    let rec =
        Reaped::spawn(bench(["record", "--connect", &ep, "--runs", "5", "--out", remote.to_str().expect("utf8")]));
    std::thread::sleep(Duration::from_millis(500));

    let a = run_id("zrs");
    let run = fly(&a);
    std::thread::sleep(Duration::from_secs(2));
    signal("-STOP", rec.id());
    std::thread::sleep(Duration::from_secs(2));
    signal("-CONT", rec.id());
    let out = run.wait();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["ended"], "completed", "{v}");
    // The recorder closes run a by itself once its samples stop (summary.json comes last).
    let summary = remote.join("lab").join(&a).join("summary.json");
    let t = Instant::now();
    while !summary.exists() {
        assert!(t.elapsed() < Duration::from_secs(20), "the continued recorder never closed run {a}");
        std::thread::sleep(Duration::from_millis(100));
    }

    let b = run_id("zrt");
    let run = fly(&b);
    let plant = remote.join("lab").join(&b).join("run.mcap");
    let t = Instant::now();
    while !plant.exists() {
        assert!(t.elapsed() < Duration::from_secs(20), "the recorder never opened run {b}");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(1));
    signal("-TERM", rec.id());
    let rec = rec.output_within(Duration::from_secs(20));
    let (said, err) = (text(&rec.stdout), text(&rec.stderr));
    assert_eq!(rec.status.code(), Some(130), "{said}{err}");
    assert!(said.contains(&format!("recorded run {a} (rig lab)")), "{said}");
    assert!(said.contains(&format!("recorded run {b} (rig lab)")) && said.contains("(stopped)"), "{said}");
    assert!(!err.contains("ERROR"), "{err}");
    let streams = hil_tests::streams(&plant);
    assert!(streams.get("/plant").is_some_and(|m| !m.is_empty()), "{:?}", streams.keys().collect::<Vec<_>>());
    assert!(remote.join("lab").join(&b).join("summary.json").exists());
    // The rig never noticed.
    let out = run.wait();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["ended"], "completed", "{v}");
}

/// configs/zenoh/: a rig whose gateway makes every client log in. A viewer lists the run
/// but its inject is refused by the access-control rule (it never reaches the run); the
/// operator's applies; a client without credentials cannot connect at all.
#[test]
fn an_access_control_rule_refuses_a_viewers_inject() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("zacl");
    let id = run_id("zacl");
    let repo = hil_tests::repo();
    let f = healthy_scenario(tmp.path());
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let dir = tmp.path().join("run");
    let (f, d) = (f.to_str().expect("utf8"), dir.to_str().expect("utf8"));
    let args = ["run", f, "--realtime", "--duration-s", "8", "--json", "--run-id", &id, "--out", d, "--zenoh", &ep];
    // A viewer may record: the lab server's recorder logs in as one.
    let viewer = repo.join("configs/zenoh/viewer.json5");
    let remote = tmp.path().join("remote");
    let rec = Reaped::spawn(bench([
        "record",
        "--connect",
        &ep,
        "--zenoh-config",
        viewer.to_str().expect("utf8"),
        "--runs",
        "1",
        "--out",
        remote.to_str().expect("utf8"),
    ]));
    std::thread::sleep(Duration::from_millis(500));
    // The shipped file names its dictionary relative to the repository, as a user runs it.
    let mut c = bench(args);
    c.args(["--zenoh-config", "configs/zenoh/rig-acl.json5"]).current_dir(&repo);
    let child = Watched::spawn(c, LIMIT).run(&id);
    let as_user = |who: &str, args: &[&str]| {
        let conf = repo.join(format!("configs/zenoh/{who}.json5"));
        // The connection flags before the fault's subcommand, which takes what follows it.
        let mut c = bench(&args[..1]);
        c.args(["--connect", &ep, "--zenoh-config", conf.to_str().expect("utf8")]).args(&args[1..]);
        out_of(c)
    };
    let t = Instant::now();
    while !text(&as_user("viewer", &["list"]).stdout).contains(&id) {
        assert!(t.elapsed() < Duration::from_secs(20), "the viewer never saw run {id}");
        std::thread::sleep(Duration::from_millis(200));
    }
    let refused = as_user("viewer", &["inject", "--run", &id, "rotor", "3", "--efficiency", "0"]);
    assert_eq!(refused.status.code(), Some(1), "{}", text(&refused.stdout));
    assert!(text(&refused.stderr).contains("an access-control rule refuses"), "{}", text(&refused.stderr));
    let applied = as_user("operator", &["inject", "--run", &id, "rotor", "2", "--efficiency", "0"]);
    assert!(applied.status.success(), "{}", text(&applied.stderr));
    let anonymous = out_of(bench(["list", "--connect", &ep]));
    assert!(!anonymous.status.success() && !text(&anonymous.stdout).contains(&id), "{}", text(&anonymous.stdout));

    let out = child.wait();
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    let faults: Vec<&str> =
        v["plant_timing"]["faults_applied"].as_array().expect("faults").iter().filter_map(|a| a[1].as_str()).collect();
    assert!(faults.iter().any(|k| k.contains("rotor: 2")), "{v}");
    assert!(!faults.iter().any(|k| k.contains("rotor: 3")), "the viewer's fault applied: {v}");
    let rec = rec.output_within(Duration::from_secs(20));
    assert!(text(&rec.stdout).contains(&format!("recorded run {id}")), "{}{}", text(&rec.stdout), text(&rec.stderr));
}

#[test]
fn the_gateway_dies_with_a_killed_orchestrator() {
    let _one = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = TempDir::new("zk9");
    let id = run_id("zk9");
    let (f, ep) = (scenario("hexa-rotor2-fail.toml"), format!("tcp/127.0.0.1:{}", free_port()));
    let child =
        hil_tests::realtime_run(&f, tmp.path(), &id, "30", &["--zenoh", &ep], LIMIT).grace(Duration::from_secs(2));
    let pid = role_pid(&id, "gateway", REGISTERED);
    let _ = listed(&ep, &id, Duration::from_secs(20));
    signal("-9", child.pid());
    assert!(
        hil_tests::wait_until(Duration::from_secs(2), || !hil_tests::alive(pid)),
        "the gateway outlived its orchestrator"
    );
    // The wait checks that no process and no file of the run is left.
    let _ = child.wait();
}

#[test]
fn bad_zenoh_arguments_exit_2_naming_them() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let taken = format!("tcp/{}", taken.local_addr().expect("addr"));
    let f = scenario("hexa-rotor2-fail.toml");
    let f = f.to_str().expect("utf8");
    for (args, says) in [
        (vec!["run", f, "--zenoh", "7447"], "--listen `7447`: not a Zenoh endpoint"),
        (vec!["run", f, "--zenoh", &taken], "cannot listen there"),
        // Zenoh parses these; they would fail in the gateway of a run already flying.
        (vec!["run", f, "--zenoh", "tcp/127.0.0.1:notaport"], "`tcp/127.0.0.1:notaport`: port `notaport`"),
        (vec!["run", f, "--zenoh", "tcp/300.1.1.1:7447"], "`tcp/300.1.1.1:7447`: `300.1.1.1` is not an IP"),
        (vec!["run", f, "--zenoh", "udp/127.0.0.1:7447"], "`udp/127.0.0.1:7447`: protocol `udp` is not built in"),
        (vec!["run", f, "--zenoh", "bogus/endpoint"], "`bogus/endpoint`: protocol `bogus` is not built in"),
        (vec!["run", f, "--zenoh", "tcp/127.0.0.1:7447", "--rig", "a/b"], "--rig `a/b`"),
        (
            vec!["run", f, "--zenoh", "tcp/127.0.0.1:7447", "--zenoh-config", "/nonexistent.json5"],
            "--zenoh-config /nonexistent.json5: no such file",
        ),
        (vec!["list", "--connect", "nowhere"], "--connect `nowhere`: not a Zenoh endpoint"),
        (vec!["inject", "--rig", "x", "rotor", "1", "--efficiency", "0"], "--rig names a rig behind --connect"),
        (vec!["record"], "bench record needs --connect ENDPOINT"),
        (vec!["record", "--connect", "tcp/127.0.0.1:7447", "--rig", "*"], "--rig `*`"),
    ] {
        let out = out_of(bench(&args));
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", text(&out.stderr));
        let err = text(&out.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
    }
    // Nobody listening: exit 1, the endpoint named once with what to check, and none of
    // Zenoh's source paths.
    let nobody = format!("tcp/127.0.0.1:{}", free_port());
    for args in
        [vec!["list", "--connect", &nobody], vec!["inject", "--connect", &nobody, "rotor", "1", "--efficiency", "0"]]
    {
        let cmd = args[0];
        let out = out_of(bench(&args));
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{cmd}: {err}");
        assert_eq!(err.matches(&nobody).count(), 2, "{cmd}: {err}");
        assert!(
            err.contains(&format!("connecting to {nobody}: ")) && err.contains("(is a rig's gateway running there?"),
            "{cmd}: {err}"
        );
        assert!(!err.contains(".rs:"), "{cmd}: {err}");
    }
}
