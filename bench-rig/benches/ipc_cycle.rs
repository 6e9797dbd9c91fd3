//! `ipc_cycle`: the cross-process monitor path plant → observer → monitor → plant over
//! iceoryx2, with real child processes pinned as `bench run` pins its roles (all on the last
//! CPU, blocking waits). `ipc_cycle/bench` runs the bench's own code (PlantLoop, observer,
//! monitor, the bus layer); `ipc_cycle/raw` is a raw iceoryx2 chain of the same three hops
//! and sample sizes with no bench logic, measured in the same run as the baseline.

use std::path::Path;
use std::process::{Child, Command};
use std::time::Duration;

use bench_rig::run::floor::{RawPort, Stamp, raw_node};
use criterion::Criterion;
use hil_harness::Scenario;
use hil_harness::bus::{self, Backpressure, BusConfig, RoleNode, SubscriberOptions, WaitStrategy};
use hil_harness::wire::{DisturbanceEstimate, PlantSample, Role, SafetyVerdict};
use monitor::{DisturbanceObserver, SafetyMonitor, wire};
use sim_plant::PlantLoop;

const CHILD: &str = "HIL_IPC_BENCH_CHILD";
const TIMEOUT: Duration = Duration::from_secs(10);
const STAMP: Stamp = Stamp { cycle: 1, plant_ns: 0, verdict_ns: 0 };

fn scenario() -> Scenario {
    Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/hexa-rotor2-fail.toml"))
        .expect("scenario")
}

fn last_cpu() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()) - 1
}

// ---- the bench's own chain -------------------------------------------------------------

fn observer_child(b: &BusConfig) {
    let s = scenario();
    let node = RoleNode::create(b, Role::Observer).expect("node");
    let input = node.subscriber::<PlantSample>(SubscriberOptions::default()).expect("sub");
    let out = node.publisher::<DisturbanceEstimate>(Backpressure::default()).expect("pub");
    let mut obs = DisturbanceObserver::for_scenario(&s).expect("observer");
    while let Ok(p) = input.recv(WaitStrategy::Block, TIMEOUT) {
        let est = obs.step(&wire::measurement(&p));
        let mut e = wire::estimate_sample(p.header.cycle, &est, p.header.t_sim_ns);
        out.publish(&mut e).expect("publish");
    }
}

fn monitor_child(b: &BusConfig) {
    let s = scenario();
    let node = RoleNode::create(b, Role::Monitor).expect("node");
    let input = node.subscriber::<DisturbanceEstimate>(SubscriberOptions::default()).expect("sub");
    let out = node.publisher::<SafetyVerdict>(Backpressure::default()).expect("pub");
    let mut mon = SafetyMonitor::for_scenario(&s).expect("monitor");
    while let Ok(e) = input.recv(WaitStrategy::Block, TIMEOUT) {
        let v = mon.step(e.header.cycle, &wire::estimate(&e));
        out.publish(&mut wire::verdict_sample(&v, e.header.t_sim_ns)).expect("publish");
    }
}

// ---- raw iceoryx2 chain: same hops and sizes, no bench code (bench_rig::run::floor) -------

fn raw_hop<const N: usize, const M: usize>(b: &BusConfig, input: &str, output: &str) {
    let node = raw_node(b).expect("raw node");
    let port = RawPort::<N, M>::open(&node, input, output).expect("raw port");
    while let Some(s) = port.recv(TIMEOUT).expect("recv") {
        port.send(s).expect("send");
    }
}

const PLANT: usize = size_of::<PlantSample>();
const EST: usize = size_of::<DisturbanceEstimate>();
const VERDICT: usize = size_of::<SafetyVerdict>();

fn spawn(mode: &str, b: &BusConfig) -> Child {
    Command::new(std::env::current_exe().expect("exe"))
        .env(CHILD, mode)
        .env(bus::RUN_ID_ENV, b.run_id())
        .spawn()
        .expect("child")
}

fn child_main(mode: &str) {
    let _ = bus::pin_to_cpu(last_cpu());
    let b = BusConfig::from_env().expect("run id");
    match mode {
        "observer" => observer_child(&b),
        "monitor" => monitor_child(&b),
        "raw-observer" => raw_hop::<PLANT, EST>(&b, "raw/plant", "raw/estimate"),
        "raw-monitor" => raw_hop::<EST, VERDICT>(&b, "raw/estimate", "raw/verdict"),
        _ => panic!("unknown child {mode}"),
    }
}

fn benches(c: &mut Criterion) {
    let _ = bus::pin_to_cpu(last_cpu());
    let mut g = c.benchmark_group("ipc_cycle");
    g.measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));

    // Bench chain: the plant cycle, the two hops and the monitor, as `bench run` does them.
    {
        let b = BusConfig::for_run(&BusConfig::new_run_id("ipcb")).expect("bus");
        let node = RoleNode::create(&b, Role::Plant).expect("node");
        let verdicts = node.subscriber::<SafetyVerdict>(SubscriberOptions::default()).expect("sub");
        let out = node.publisher::<PlantSample>(Backpressure::default()).expect("pub");
        let mut kids = vec![spawn("observer", &b), spawn("monitor", &b)];
        out.wait_for_subscribers(1, TIMEOUT).expect("observer up");
        let s = scenario();
        let mut plant = PlantLoop::new(&s).expect("plant");
        let dt_ns = s.dt_ns();
        let n = s.airframe.n_rotors();
        // The monitor's publisher exists once the verdict arrives: prime the chain.
        let mut k = 0u64;
        let mut step = |k: u64| {
            let o = plant.cycle(k, &[], None);
            out.publish(&mut o.to_sample(n, dt_ns)).expect("publish");
            verdicts.recv_cycle(k, WaitStrategy::Block, TIMEOUT).expect("verdict")
        };
        step(k);
        g.bench_function("bench", |bch| {
            bch.iter(|| {
                k += 1;
                step(k)
            })
        });
        drop(out);
        for kid in &mut kids {
            let _ = kid.wait();
        }
        drop((verdicts, node));
        let _ = bus::remove_run_files(&b);
    }

    // Raw chain, same run.
    {
        let b = BusConfig::for_run(&BusConfig::new_run_id("ipcr")).expect("bus");
        let node = raw_node(&b).expect("raw node");
        let port = RawPort::<VERDICT, PLANT>::open(&node, "raw/verdict", "raw/plant").expect("raw port");
        let mut kids = vec![spawn("raw-observer", &b), spawn("raw-monitor", &b)];
        // Prime until the whole chain answers.
        let mut primed = false;
        for _ in 0..200 {
            port.send(STAMP).expect("send");
            if port.recv(Duration::from_millis(100)).expect("recv").is_some() {
                primed = true;
                break;
            }
        }
        assert!(primed, "raw chain did not answer");
        g.bench_function("raw", |bch| {
            bch.iter(|| {
                port.send(STAMP).expect("send");
                port.recv(TIMEOUT).expect("recv")
            })
        });
        drop(port);
        for kid in &mut kids {
            let _ = kid.kill();
            let _ = kid.wait();
        }
        drop(node);
        let _ = bus::cleanup_dead_nodes(&b);
        let _ = bus::remove_run_files(&b);
    }
    g.finish();
}

fn main() {
    if let Ok(mode) = std::env::var(CHILD) {
        child_main(&mode);
        return;
    }
    let mut c = Criterion::default().configure_from_args();
    benches(&mut c);
    c.final_summary();
}
