//! A network namespace of the test's own (DESIGN.md §10): `lo` alone, up, with multicast routed
//! to it, so the SITL bus `mcast:N` and its peers never reach a real network. Deleted on drop,
//! with whatever still runs inside.

use std::ffi::OsStr;
use std::os::fd::AsFd;
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use crate::{is_root, skip};

static NEXT: AtomicU32 = AtomicU32::new(0);

/// `hil-<pid>-<n>`: unique per test process, and a dead process's leftovers are recognisable.
#[derive(Debug)]
pub struct NetNs {
    name: String,
}

fn ip(args: &[&str]) -> std::io::Result<Output> {
    Command::new("ip").args(args).stdin(Stdio::null()).output()
}

fn checked(args: &[&str]) {
    let out = ip(args).unwrap_or_else(|e| panic!("ip {}: {e}", args.join(" ")));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "ip {} failed: {err}", args.join(" "));
}

/// The pids running inside namespace `name` (`ip netns pids`).
fn pids_in(name: &str) -> Vec<i32> {
    let out = ip(&["netns", "pids", name]).map(|o| String::from_utf8_lossy(&o.stdout).into_owned());
    out.unwrap_or_default().split_whitespace().filter_map(|p| p.parse().ok()).collect()
}

/// Kills what runs in `name`, then deletes it.
fn delete(name: &str) {
    let until = Instant::now() + Duration::from_secs(5);
    loop {
        let pids = pids_in(name);
        if pids.is_empty() || Instant::now() > until {
            break;
        }
        for p in pids.into_iter().filter_map(rustix::process::Pid::from_raw) {
            let _ = rustix::process::kill_process(p, rustix::process::Signal::KILL);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = ip(&["netns", "del", name]);
}

/// Namespaces of test processes that died before their drop ran.
fn delete_stale() {
    let Ok(out) = ip(&["netns", "list"]) else { return };
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let name = line.split_whitespace().next().unwrap_or("");
        let pid = name.strip_prefix("hil-").and_then(|r| r.split_once('-')).and_then(|(p, _)| p.parse::<u32>().ok());
        if let Some(pid) = pid
            && !std::path::Path::new(&format!("/proc/{pid}")).exists()
        {
            delete(name);
        }
    }
}

impl NetNs {
    /// A fresh namespace, or `None` after a [`skip`] when this process may not make one (not
    /// root, no `ip`); under CI=true that is a failure.
    pub fn new() -> Option<Self> {
        if !is_root() {
            skip("a network namespace needs root (ip netns add)");
            return None;
        }
        if !ip(&["-V"]).is_ok_and(|o| o.status.success()) {
            skip("no `ip` command (iproute2) for a network namespace");
            return None;
        }
        delete_stale();
        let name = format!("hil-{}-{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed));
        match ip(&["netns", "add", &name]) {
            Ok(o) if o.status.success() => {}
            Ok(o) => {
                skip(&format!("ip netns add {name}: {}", String::from_utf8_lossy(&o.stderr).trim()));
                return None;
            }
            Err(e) => {
                skip(&format!("ip netns add {name}: {e}"));
                return None;
            }
        }
        let ns = NetNs { name };
        ns.ip(&["link", "set", "lo", "up"]);
        // What peers joining on INADDR_ANY (pydronecan) and unbound senders need.
        ns.ip(&["route", "add", "224.0.0.0/4", "dev", "lo"]);
        Some(ns)
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// `ip -n NAME ARGS`; panics with its error when it fails.
    pub fn ip(&self, args: &[&str]) {
        checked(&[&["-n", &self.name], args].concat());
    }

    /// `program` to be run inside (`ip netns exec NAME program`): add its arguments.
    pub fn command(&self, program: impl AsRef<OsStr>) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.name]).arg(program).stdin(Stdio::null());
        c
    }

    /// Runs `f` on a thread of its own moved into the namespace: the sockets `f` opens live
    /// there (a namespace is per thread). A panic in `f` is this call's panic.
    pub fn run<T: Send>(&self, f: impl FnOnce() -> T + Send) -> T {
        let path = PathBuf::from("/var/run/netns").join(&self.name);
        let ns = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let test = std::thread::current().name().unwrap_or("netns").to_owned();
        std::thread::scope(|s| {
            let t = std::thread::Builder::new().name(test).spawn_scoped(s, || {
                let net = Some(rustix::thread::LinkNameSpaceType::Network);
                rustix::thread::move_into_link_name_space(ns.as_fd(), net)
                    .unwrap_or_else(|e| panic!("entering {}: {e}", path.display()));
                f()
            });
            match t.expect("a thread").join() {
                Ok(v) => v,
                Err(p) => std::panic::resume_unwind(p),
            }
        })
    }

    /// The pids running inside.
    pub fn pids(&self) -> Vec<i32> {
        pids_in(&self.name)
    }
}

impl Drop for NetNs {
    fn drop(&mut self) {
        delete(&self.name);
    }
}
