//! Cross-process tests: the test binary re-executes itself as a child role.

mod common;

use std::time::Duration;

use common::{TestRun, child_entry, spawn_child};
use hil_harness::bus::{self, Backpressure, BusError, RoleNode, SubscriberOptions, WaitStrategy};
use hil_harness::wire::{DisturbanceEstimate, HEADER_FINAL, PlantSample, Role, SampleHeader, control_kind};

const CYCLES: u64 = 10_000;
const TIMEOUT: Duration = Duration::from_secs(10);
const WATCHDOG: Duration = Duration::from_secs(120);

/// Child "observer": answers every PlantSample k with DisturbanceEstimate k.
fn echo_observer(bus: &bus::BusConfig, wait: WaitStrategy) -> Result<u64, BusError> {
    let node = RoleNode::create(bus, Role::Observer)?;
    let plant = node.subscriber::<PlantSample>(SubscriberOptions::default())?;
    let estimate = node.publisher::<DisturbanceEstimate>(Backpressure::default())?;
    let control = node.control()?;
    control.announce_ready()?;
    let mut cycles = 0;
    loop {
        let s = plant.recv(wait, TIMEOUT)?;
        let mut out = DisturbanceEstimate {
            header: SampleHeader { flags: s.header.flags, ..SampleHeader::new(s.header.cycle, s.header.t_sim_ns) },
            d_hat: [s.f_cmd[0], 0.0, 0.0, 0.0],
            valid: 1,
            ..Default::default()
        };
        estimate.publish(&mut out)?;
        cycles += 1;
        if s.header.is_final() {
            control.announce_exit(0, s.header.cycle)?;
            return Ok(cycles);
        }
    }
}

fn run_lockstep(test_name: &str, wait: WaitStrategy, mode: &str) {
    let run = TestRun::new("ls");
    {
        // Orchestrator + plant in this process. Control subscriber first, then spawn.
        let node = RoleNode::create(&run.bus, Role::Plant).expect("plant node");
        let control = node.control().expect("control");
        let estimates = node.subscriber::<DisturbanceEstimate>(SubscriberOptions::default()).expect("sub");
        let plant = node.publisher::<PlantSample>(Backpressure::default()).expect("pub");
        let mut child = spawn_child(test_name, mode, &run.bus, WATCHDOG);
        control
            .wait_for_ready(&[Role::Observer], TIMEOUT, || match child.try_exit() {
                None => Ok(()),
                _ => Err(bus::HandshakeError::NotReady { missing: vec![Role::Observer], waited: Duration::ZERO }),
            })
            .expect("observer ready");

        for k in 0..CYCLES {
            let mut s = PlantSample { header: SampleHeader::new(k, k * 1_000_000), ..Default::default() };
            s.f_cmd[0] = k as f64;
            if k == CYCLES - 1 {
                s.header.flags |= HEADER_FINAL;
            }
            assert_eq!(plant.publish(&mut s).expect("publish"), 1, "cycle {k}");
            let est = estimates.recv_cycle(k, wait, TIMEOUT).expect("estimate");
            assert_eq!(est.d_hat[0], k as f64);
        }
        assert!(estimates.try_recv().expect("try_recv").is_none(), "one estimate per cycle");

        let status = child.wait().status;
        assert!(status.success(), "observer: {status}");
        let mut exit = None;
        while let Some(msg) = control.poll().expect("poll") {
            if msg.kind == control_kind::EXITING {
                exit = Some(msg);
            }
        }
        let exit = exit.expect("observer said goodbye");
        assert_eq!((exit.role, exit.code, exit.value), (Role::Observer as u32, 0, CYCLES - 1));
    }
    bus::remove_run_files(&run.bus).expect("remove run files");
    assert!(bus::run_files(&run.bus).is_empty(), "{:?}", bus::run_files(&run.bus));
}

#[test]
fn lockstep_10k_samples_block() {
    child_entry(|_, bus| match echo_observer(&bus, WaitStrategy::Block) {
        Ok(n) if n == CYCLES => 0,
        other => {
            eprintln!("observer: {other:?}");
            1
        }
    });
    run_lockstep("lockstep_10k_samples_block", WaitStrategy::Block, "echo");
}

#[test]
fn lockstep_10k_samples_spin_then_block() {
    let wait = WaitStrategy::SpinThenBlock { spin: Duration::from_micros(50) };
    child_entry(|_, bus| match echo_observer(&bus, wait) {
        Ok(n) if n == CYCLES => 0,
        other => {
            eprintln!("observer: {other:?}");
            1
        }
    });
    run_lockstep("lockstep_10k_samples_spin_then_block", wait, "echo");
}
