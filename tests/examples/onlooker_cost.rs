//! What onlookers cost a real-time run: alternating runs of the default scenario without
//! onlookers and with a Foxglove client subscribed to every channel plus `bench watch` in a
//! tmux session, each run's monitor-path latency and late verdicts, and the medians.
//!
//! `cargo build --release -p bench-rig && cargo run --release -p hil-tests --example onlooker_cost -- [PAIRS] [SECONDS]`
//! (defaults 3 pairs of 20-s runs). Measure on a quiet machine: no build running. The client
//! and tmux stand in for other machines and run on CPU 0, off the chain's (the last) CPU.

use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use hil_tests::foxglove::{FoxgloveClient, free_port};
use serde_json::Value;

#[derive(Debug, Clone, Copy)]
struct Figures {
    p50: f64,
    p99: f64,
    p999: f64,
    late: f64,
    misses: f64,
}

fn run(seconds: &str, watched: bool) -> (Figures, u64) {
    let id = format!("cost{}{}", std::process::id(), u8::from(watched));
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    let mut args = vec!["run", "--realtime", "--duration-s", seconds, "--json", "--run-id", &id];
    let out_dir = std::env::temp_dir().join(format!("onlooker-cost-{id}"));
    let out_s = out_dir.to_str().expect("utf8").to_owned();
    args.extend(["--out", &out_s]);
    if watched {
        args.extend(["--foxglove", &addr]);
    }
    let child = Command::new(hil_tests::bench_exe())
        .args(&args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("bench run");
    let received = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let tmux = format!("cost{}", std::process::id());
    let client = watched.then(|| {
        let (received, done, addr) = (received.clone(), done.clone(), addr.clone());
        std::thread::spawn(move || {
            // The client stands in for another machine: keep it off the chain's CPU.
            let _ = hil_harness::bus::pin_to_cpu(0);
            let mut c = FoxgloveClient::connect(&addr, Duration::from_secs(20));
            for t in ["/plant", "/estimate", "/verdict", "/fault", "/log"] {
                c.subscribe(t, Duration::from_secs(5));
            }
            while !done.load(Ordering::Relaxed) && !c.closed {
                if c.poll().is_some() {
                    received.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
    });
    if watched {
        let watch = format!("{} watch --run {id}", hil_tests::bench_exe().display());
        // tmux and its terminal stand in for the operator's screen: CPU 0, like the client.
        let _ = Command::new("taskset")
            .args(["-c", "0", "tmux", "-L", &tmux, "new-session", "-d", "-x", "160", "-y", "50", &watch])
            .status();
    }
    let out = child.wait_with_output().expect("bench run");
    done.store(true, Ordering::Relaxed);
    if let Some(c) = client {
        let _ = c.join();
    }
    if watched {
        let _ = Command::new("tmux").args(["-L", &tmux, "kill-server"]).stderr(Stdio::null()).status();
    }
    let _ = std::fs::remove_dir_all(&out_dir);
    let v: Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    let f = |p: &str| v.pointer(p).and_then(Value::as_f64).unwrap_or(f64::NAN);
    (
        Figures {
            p50: f("/latency/p50_us"),
            p99: f("/latency/p99_us"),
            p999: f("/latency/p999_us"),
            late: f("/plant_timing/late_verdicts"),
            misses: f("/plant_timing/deadline_misses"),
        },
        received.load(Ordering::Relaxed),
    )
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = || -> ! {
        eprintln!("usage: onlooker_cost [PAIRS (1-50)] [SECONDS (1-600)]; got {args:?}");
        std::process::exit(2)
    };
    let pairs: usize = match args.first() {
        None => 3,
        Some(a) => a.parse().ok().filter(|n| (1..=50).contains(n)).unwrap_or_else(|| usage()),
    };
    let seconds = match args.get(1) {
        None => "20".to_owned(),
        Some(a) => a.parse::<u32>().ok().filter(|s| (1..=600).contains(s)).map_or_else(|| usage(), |s| s.to_string()),
    };
    if args.len() > 2 {
        usage();
    }
    let mut bare = Vec::new();
    let mut watched = Vec::new();
    println!("run      onlookers  p50 µs  p99 µs  p99.9 µs  late  misses  client msgs");
    for i in 0..pairs {
        for w in [false, true] {
            let (f, n) = run(&seconds, w);
            println!(
                "{:<8} {:<10} {:>6.1}  {:>6.1}  {:>8.1}  {:>4}  {:>6}  {}",
                i + 1,
                if w { "fox+watch" } else { "none" },
                f.p50,
                f.p99,
                f.p999,
                f.late,
                f.misses,
                n
            );
            if w { watched.push(f) } else { bare.push(f) }
        }
    }
    for (name, v) in [("none", &bare), ("fox+watch", &watched)] {
        println!(
            "median {name:<10} p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, late {:.0}, misses {:.0}",
            median(v.iter().map(|f| f.p50).collect()),
            median(v.iter().map(|f| f.p99).collect()),
            median(v.iter().map(|f| f.p999).collect()),
            median(v.iter().map(|f| f.late).collect()),
            median(v.iter().map(|f| f.misses).collect()),
        );
    }
}
