//! Two hosts on one machine: network namespaces `rig` and `lab` joined by a veth pair, made
//! by the test (as root). The bench runs in `rig` with its gateway on the rig's veth address;
//! `bench list`, `bench watch` (whose key fails rotor 3) and `bench record` run in `lab` and
//! reach it only over the veth link: the walk-through of bench-rig/doc/several-machines.md. Without root or `ip netns` the test is skipped (a failure under `CI=true`).

use std::ffi::OsStr;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use hil_tests::tmux::{Tmux, shell};
use hil_tests::{Reaped, TempDir, Watched, bench_exe, healthy_scenario, run_id, skip};
use serde_json::Value;

const LIMIT: Duration = Duration::from_secs(120);

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Two namespaces and the veth pair between them; removed on drop.
struct Hosts {
    rig: String,
    lab: String,
    rig_ip: String,
}

fn ip(args: &[&str]) -> Output {
    Command::new("ip").args(args).output().expect("ip runs")
}

impl Hosts {
    fn make(tag: u32) -> Option<Self> {
        let (rig, lab) = (format!("hilrig{tag}"), format!("hillab{tag}"));
        if !ip(&["netns", "add", &rig]).status.success() {
            skip("cannot make network namespaces (needs root and iproute2's `ip netns`)");
            return None;
        }
        let h = Hosts { rig, lab, rig_ip: format!("10.77.{}.1", tag % 250) };
        let lab_ip = format!("10.77.{}.2", tag % 250);
        let (va, vb) = (format!("hva{tag}"), format!("hvb{tag}"));
        for args in [
            vec!["netns", "add", &h.lab],
            vec!["link", "add", &va, "type", "veth", "peer", "name", &vb],
            vec!["link", "set", &va, "netns", &h.rig],
            vec!["link", "set", &vb, "netns", &h.lab],
            vec!["-n", &h.rig, "addr", "add", &format!("{}/24", h.rig_ip), "dev", &va],
            vec!["-n", &h.lab, "addr", "add", &format!("{lab_ip}/24"), "dev", &vb],
            vec!["-n", &h.rig, "link", "set", &va, "up"],
            vec!["-n", &h.lab, "link", "set", &vb, "up"],
            vec!["-n", &h.rig, "link", "set", "lo", "up"],
            vec!["-n", &h.lab, "link", "set", "lo", "up"],
        ] {
            let out = ip(&args);
            assert!(out.status.success(), "ip {args:?}: {}", text(&out.stderr));
        }
        Some(h)
    }

    /// `bench ARGS` inside namespace `ns`.
    fn bench<I: IntoIterator<Item = S>, S: AsRef<OsStr>>(ns: &str, args: I) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(bench_exe()).args(args);
        c.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
        c
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        // Deleting a namespace removes its end of the veth pair, and so the pair.
        let _ = ip(&["netns", "del", &self.rig]);
        let _ = ip(&["netns", "del", &self.lab]);
    }
}

#[test]
fn from_the_lab_host_a_user_watches_fails_rotor_3_with_a_key_and_records_the_rigs_run() {
    let tag = std::process::id() % 10_000;
    let Some(h) = Hosts::make(tag) else { return };
    let tmp = TempDir::new("zhosts");
    let id = run_id("zh");
    let ep = format!("tcp/{}:7447", h.rig_ip);

    let remote = tmp.path().join("recorder");
    let rec = Reaped::spawn(Hosts::bench(
        &h.lab,
        ["record", "--connect", &ep, "--runs", "1", "--out", remote.to_str().expect("utf8")],
    ));
    let f = healthy_scenario(tmp.path());
    let dir = tmp.path().join("rig-run");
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
        "rig1",
    ];
    let run = Watched::spawn(Hosts::bench(&h.rig, args), LIMIT).run(&id);

    let t = Instant::now();
    let listed = loop {
        let out = Hosts::bench(&h.lab, ["list", "--connect", &ep]).output().expect("runs");
        let s = text(&out.stdout);
        if s.contains(&id) || t.elapsed() > Duration::from_secs(20) {
            break s;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(listed.contains(&format!("{id}  rig rig1")), "{listed}");
    // With the gateway up, the lab still cannot reach the rig's loopback: only the veth address.
    let lo = Hosts::bench(&h.lab, ["list", "--connect", "tcp/127.0.0.1:7447"]).output().expect("runs");
    assert!(!lo.status.success(), "the lab reached the rig on its own loopback: {}", text(&lo.stdout));
    // The walk-through of bench-rig/doc/several-machines.md from the lab: the live console, rotor 3 failed with a key.
    let console = format!("ip netns exec {} {}", h.lab, shell(tmp.path(), &["watch", "--connect", &ep, "--run", &id]));
    let Some(tmux) = Tmux::start("zhosts", &console) else { return };
    let cycle = tmux.fail_rotor(3, LIMIT);
    tmux.wait_for("mode M2", LIMIT, |s| s.contains("mode M2"));

    let out = run.wait();
    assert!(matches!(out.status.code(), Some(0 | 1)), "{}", text(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["mode_switches"][0]["to"], "M2", "the lab's fault changed the outcome: {v}");
    assert!(hil_tests::rotor_fault_at(&v, cycle, 3), "{v}");

    let r = rec.output_within(Duration::from_secs(20));
    assert!(r.status.success(), "{}{}", text(&r.stdout), text(&r.stderr));
    let local = hil_tests::streams(&dir.join("run.mcap"));
    let theirs = hil_tests::streams(&remote.join("rig1").join(&id).join("run.mcap"));
    for topic in ["/plant", "/estimate", "/verdict", "/fault", "/tf", "/scene", "/log"] {
        assert_eq!(local.get(topic), theirs.get(topic), "{topic}: the lab's recording differs from the rig's");
    }
}
