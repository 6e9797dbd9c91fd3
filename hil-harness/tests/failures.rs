//! A role that is `kill -9`'d mid-run, and a role stopped by SIGTERM/SIGINT while waiting.

mod common;

use std::time::Duration;

use common::{TestRun, child_entry, spawn_child};
use hil_harness::bus::{self, Backpressure, BusError, RoleNode, SubscriberOptions, WaitStrategy};
use hil_harness::wire::{DisturbanceEstimate, PlantSample, Role, SampleHeader};
use rustix::process::{Pid, Signal, kill_process};

const TIMEOUT: Duration = Duration::from_secs(10);
const WATCHDOG: Duration = Duration::from_secs(60);

/// One test of this file at a time. The sweep looks at every run under the root while the
/// others keep dead nodes on purpose: one CI run saw the kill test's clean-up fail and the
/// sweep wait forever in iceoryx2 (opening a service of a run being torn down).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Child observer: echoes until killed, or until a stop request when `expect_stop`.
fn observer(bus: &bus::BusConfig, wait: WaitStrategy) -> Result<(), BusError> {
    let node = RoleNode::create(bus, Role::Observer)?;
    let plant = node.subscriber::<PlantSample>(SubscriberOptions::default())?;
    let estimate = node.publisher::<DisturbanceEstimate>(Backpressure::default())?;
    let control = node.control()?;
    control.announce_ready()?;
    loop {
        let s = plant.recv(wait, Duration::from_secs(60))?;
        let mut out = DisturbanceEstimate { header: SampleHeader::new(s.header.cycle, 0), ..Default::default() };
        estimate.publish(&mut out)?;
    }
}

/// Child observer that waits in a WaitSet and relies on iceoryx2's own termination report.
fn waitset_observer(bus: &bus::BusConfig) -> i32 {
    use iceoryx2::prelude::CallbackProgression;
    use iceoryx2::waitset::WaitSetRunResult;
    let node = RoleNode::create(bus, Role::Observer).expect("node");
    let plant = node.subscriber::<PlantSample>(SubscriberOptions::default()).expect("sub");
    let estimate = node.publisher::<DisturbanceEstimate>(Backpressure::default()).expect("pub");
    let control = node.control().expect("control");
    control.announce_ready().expect("ready");
    let waitset = node.waitset().expect("waitset");
    let _guard = waitset.attach_notification(plant.listener()).expect("attach");
    // The interval bounds the wait in case the signal lands on another thread (libtest).
    let _tick = waitset.attach_interval(Duration::from_millis(50)).expect("tick");
    let result = waitset.wait_and_process(|_| {
        let _ = plant.drain_wakeups();
        while let Ok(Some(s)) = plant.try_recv() {
            let mut out = DisturbanceEstimate { header: SampleHeader::new(s.header.cycle, 0), ..Default::default() };
            if estimate.publish(&mut out).is_err() {
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    });
    match result {
        Ok(WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt) if bus::stop_requested() => 0,
        other => {
            eprintln!("waitset ended with {other:?}");
            1
        }
    }
}

fn child_body(mode: &str, bus: bus::BusConfig) -> i32 {
    if mode == "waitset" {
        return waitset_observer(&bus);
    }
    let wait = match mode {
        "spin" => WaitStrategy::Spin,
        _ => WaitStrategy::Block,
    };
    match observer(&bus, wait) {
        Err(e) if e.is_stop() => 0,
        other => {
            eprintln!("observer ended with {other:?}");
            1
        }
    }
}

struct Plant {
    node: RoleNode,
    control: bus::ControlChannel,
    estimates: bus::TopicSubscriber<DisturbanceEstimate>,
    publisher: bus::TopicPublisher<PlantSample>,
}

impl Plant {
    fn new(run: &TestRun) -> Self {
        let node = RoleNode::create(&run.bus, Role::Plant).expect("node");
        let control = node.control().expect("control");
        let estimates = node.subscriber(SubscriberOptions::default()).expect("sub");
        let publisher = node.publisher(Backpressure::Block { give_up_after: Duration::from_millis(200) }).expect("pub");
        Self { node, control, estimates, publisher }
    }

    fn start(&self, test: &str, mode: &str) -> hil_harness::testkit::Watched {
        let mut child = spawn_child(test, mode, self.node.bus(), WATCHDOG);
        self.control
            .wait_for_ready(&[Role::Observer], TIMEOUT, || match child.try_exit() {
                None => Ok(()),
                _ => Err(bus::HandshakeError::NotReady { missing: vec![Role::Observer], waited: Duration::ZERO }),
            })
            .expect("observer ready");
        child
    }

    fn cycles(&self, range: std::ops::Range<u64>) {
        for k in range {
            let mut s = PlantSample { header: SampleHeader::new(k, 0), ..Default::default() };
            assert_eq!(self.publisher.publish(&mut s).expect("publish"), 1);
            self.estimates.recv_cycle(k, WaitStrategy::Block, TIMEOUT).expect("estimate");
        }
    }
}

fn node_monitors(run: &TestRun) -> usize {
    bus::run_files(&run.bus).iter().filter(|p| p.to_string_lossy().ends_with(".node_monitor")).count()
}

#[test]
fn stale_resources_of_a_killed_role_are_removed() {
    child_entry(child_body);
    let _serial = serial();
    let run = TestRun::new("kill");
    {
        let plant = Plant::new(&run);
        let child = plant.start("stale_resources_of_a_killed_role_are_removed", "block");
        plant.cycles(0..100);

        child.signal("-9"); // SIGKILL: no destructor runs
        let _ = child.wait();
        assert_eq!(node_monitors(&run), 2, "dead node still on disk");
        assert_eq!(plant.publisher.subscriber_count(), 1, "dead subscriber still attached");
        // The dead subscriber's queue fills up, then backpressure gives up: the peer-loss signal.
        let queue = SubscriberOptions::default().buffer;
        let mut accepted = 0;
        let err = loop {
            let mut s = PlantSample { header: SampleHeader::new(100 + accepted as u64, 0), ..Default::default() };
            match plant.publisher.publish(&mut s) {
                Ok(1) => accepted += 1,
                other => break other,
            }
        };
        assert_eq!(accepted, queue);
        assert!(matches!(err, Err(bus::PublishError::Backpressure { role: Role::Plant, .. })), "{err:?}");

        let report = bus::cleanup_dead_nodes(&run.bus).expect("cleanup");
        assert_eq!((report.alive, report.cleaned, report.failed), (1, 1, 0), "{report:?}");
        assert_eq!(node_monitors(&run), 1);
        assert_eq!(plant.publisher.subscriber_count(), 0);
        assert_eq!(plant.publisher.publish(&mut PlantSample::default()).expect("no subscriber left"), 0);

        // A restarted observer gets the same services back.
        let child = plant.start("stale_resources_of_a_killed_role_are_removed", "block");
        plant.cycles(100..200);
        kill_process(Pid::from_raw(child.pid() as i32).expect("pid"), Signal::TERM).expect("SIGTERM");
        assert!(child.wait().status.success());
    }
    bus::remove_run_files(&run.bus).expect("remove");
    assert!(bus::run_files(&run.bus).is_empty(), "{:?}", bus::run_files(&run.bus));
}

fn stop_by_signal(test: &str, mode: &str, signal: Signal) {
    let run = TestRun::new("sig");
    {
        let plant = Plant::new(&run);
        let child = plant.start(test, mode);
        plant.cycles(0..10);
        // Child now waits for cycle 10 (blocked in the kernel or spinning).
        std::thread::sleep(Duration::from_millis(50));
        kill_process(Pid::from_raw(child.pid() as i32).expect("pid"), signal).expect("signal");
        let status = child.wait().status;
        assert!(status.success(), "{status}");
        let report = bus::cleanup_dead_nodes(&run.bus).expect("list");
        assert_eq!((report.alive, report.cleaned), (1, 0), "child exited cleanly: {report:?}");
    }
    bus::remove_run_files(&run.bus).expect("remove");
    assert!(bus::run_files(&run.bus).is_empty(), "{:?}", bus::run_files(&run.bus));
}

#[test]
fn sigterm_stops_a_blocked_role() {
    child_entry(child_body);
    let _serial = serial();
    stop_by_signal("sigterm_stops_a_blocked_role", "block", Signal::TERM);
}

#[test]
fn sigint_stops_a_spinning_role() {
    child_entry(child_body);
    let _serial = serial();
    stop_by_signal("sigint_stops_a_spinning_role", "spin", Signal::INT);
}

/// Kills the whole "run" once the child `test` started in it is ready: killed while it
/// creates its services, it leaves one half made, which iceoryx2 waits on forever when it
/// opens it (seen in CI). The plant's node, there to see it ready, leaves first.
fn kill_a_ready_plant(run: &TestRun, test: &str) {
    let child = Plant::new(run).start(test, "block");
    let t = std::time::Instant::now();
    while bus::alive_nodes(&run.bus).expect("list") != 1 {
        assert!(t.elapsed() < TIMEOUT, "the plant's node never left the dead run");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.signal("-9");
    let _ = child.wait();
}

#[test]
fn sweep_removes_a_whole_killed_run_but_not_a_live_one() {
    child_entry(child_body);
    let _serial = serial();
    let dead = TestRun::new("swd");
    let live = TestRun::new("swl");
    kill_a_ready_plant(&dead, "sweep_removes_a_whole_killed_run_but_not_a_live_one");
    let _live_node = RoleNode::create(&live.bus, Role::Monitor).expect("live node");
    assert!(!bus::run_files(&dead.bus).is_empty());

    let removed = bus::sweep_dead_runs(bus::DEFAULT_ROOT).expect("sweep");
    assert!(removed.contains(&dead.bus.run_id().to_owned()), "{removed:?}");
    assert!(!removed.contains(&live.bus.run_id().to_owned()), "{removed:?}");
    assert!(bus::run_files(&dead.bus).is_empty(), "{:?}", bus::run_files(&dead.bus));
    assert!(!bus::run_files(&live.bus).is_empty());
}

/// A run whose role was killed between creating a segment and sizing it: the sweep removes
/// it instead of waiting for ever (iceoryx2 0.10 retries opening a segment of size zero).
#[test]
fn sweep_removes_a_run_killed_while_it_created_a_segment() {
    child_entry(child_body);
    let _serial = serial();
    let dead = TestRun::new("swz");
    kill_a_ready_plant(&dead, "sweep_removes_a_run_killed_while_it_created_a_segment");
    // What the killed creator would have left: its services' dynamic configs, never sized.
    let mut emptied = 0;
    for p in bus::run_files(&dead.bus).iter().filter(|p| p.to_string_lossy().ends_with(".dynamic")) {
        std::fs::File::options().write(true).open(p).and_then(|f| f.set_len(0)).expect("truncate");
        emptied += 1;
    }
    assert!(emptied > 0, "no dynamic config in {:?}", bus::run_files(&dead.bus));
    let root = bus::DEFAULT_ROOT;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(bus::sweep_dead_runs(root).map_err(|e| e.to_string())));
    let removed = rx.recv_timeout(TIMEOUT).expect("the sweep returns").expect("sweep");
    assert!(removed.contains(&dead.bus.run_id().to_owned()), "{removed:?}");
    assert!(bus::run_files(&dead.bus).is_empty(), "{:?}", bus::run_files(&dead.bus));
}

#[test]
fn sigterm_ends_a_waitset_loop() {
    child_entry(child_body);
    let _serial = serial();
    stop_by_signal("sigterm_ends_a_waitset_loop", "waitset", Signal::TERM);
}
