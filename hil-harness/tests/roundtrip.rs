//! Publish-subscribe round trip between two nodes in one process.

mod common;

use std::time::Duration;

use common::TestRun;
use hil_harness::bus::{self, Backpressure, RoleNode, SubscriberOptions, WaitStrategy};
use hil_harness::wire::{PlantSample, Role, SafetyVerdict, SampleHeader, Topic};

const TIMEOUT: Duration = Duration::from_secs(5);

#[test]
fn plant_sample_round_trip_between_two_nodes() {
    let run = TestRun::new("rt");
    {
        let plant = RoleNode::create(&run.bus, Role::Plant).expect("plant node");
        let observer = RoleNode::create(&run.bus, Role::Observer).expect("observer node");
        let sub = observer.subscriber::<PlantSample>(SubscriberOptions::default()).expect("subscriber");
        let publ = plant.publisher::<PlantSample>(Backpressure::default()).expect("publisher");
        assert_eq!(publ.subscriber_count(), 1);
        assert_eq!(sub.publisher_count(), 1);

        for strategy in [
            WaitStrategy::Block,
            WaitStrategy::Spin,
            WaitStrategy::Yield,
            WaitStrategy::SpinThenBlock { spin: Duration::from_micros(20) },
            // No period set: it waits as Yield.
            WaitStrategy::Paced { lead: Duration::from_micros(100) },
        ] {
            for k in 0..100u64 {
                let mut sample = PlantSample {
                    header: SampleHeader::new(k, k * 2_500_000),
                    n_rotors: 6,
                    mode: 1,
                    ..Default::default()
                };
                sample.f_cmd[5] = k as f64 * 0.5;
                sample.attitude = [1.0, 0.0, 0.0, 0.0];
                let before = bus::monotonic_ns();
                assert_eq!(publ.publish(&mut sample).expect("publish"), 1);
                let got = sub.recv_cycle(k, strategy, TIMEOUT).expect("receive");
                assert_eq!(got, sample, "{strategy:?}");
                assert_eq!(got.header.source, Role::Plant as u32);
                assert!(got.header.t_pub_ns >= before);
            }
        }
        assert!(sub.try_recv().expect("try_recv").is_none());
    }
    bus::remove_run_files(&run.bus).expect("remove run files");
    assert!(bus::run_files(&run.bus).is_empty(), "{:?}", bus::run_files(&run.bus));
}

#[test]
fn a_tap_takes_every_sample_and_adds_no_wake_up_listener() {
    let run = TestRun::new("tap");
    {
        let plant = RoleNode::create(&run.bus, Role::Plant).expect("plant node");
        let observer = RoleNode::create(&run.bus, Role::Observer).expect("observer node");
        let recorder = RoleNode::create(&run.bus, Role::Orchestrator).expect("recorder node");
        let sub = observer.subscriber::<PlantSample>(SubscriberOptions::default()).expect("subscriber");
        let tap = recorder.tap::<PlantSample>(256).expect("tap");
        let publ = plant.publisher::<PlantSample>(Backpressure::default()).expect("publisher");
        assert_eq!(publ.subscriber_count(), 2);
        // The observer may sleep on its wake-up event; the tap is only polled.
        assert_eq!(publ.listener_count(), 1);
        for k in 0..200u64 {
            let mut sample = PlantSample { header: SampleHeader::new(k, k * 1_000_000), ..Default::default() };
            assert_eq!(publ.publish(&mut sample).expect("publish"), 2);
            assert_eq!(sub.recv_cycle(k, WaitStrategy::Block, TIMEOUT).expect("observer").header.cycle, k);
        }
        let taken: Vec<u64> = std::iter::from_fn(|| tap.try_recv().expect("tap")).map(|s| s.header.cycle).collect();
        assert_eq!(taken, (0..200).collect::<Vec<_>>());
    }
    bus::remove_run_files(&run.bus).expect("remove run files");
    assert!(bus::run_files(&run.bus).is_empty(), "{:?}", bus::run_files(&run.bus));
}

/// CPU time of the calling thread.
fn thread_cpu() -> Duration {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    Duration::new(t.tv_sec as u64, t.tv_nsec as u32)
}

#[test]
fn a_paced_wait_sleeps_until_the_sample_is_nearly_due_and_takes_an_early_one_at_once() {
    let run = TestRun::new("pace");
    {
        let observer = RoleNode::create(&run.bus, Role::Observer).expect("observer node");
        let sub = observer.subscriber::<PlantSample>(SubscriberOptions::default()).expect("subscriber");
        let period = Duration::from_millis(2);
        sub.pace(period);
        let b = run.bus.clone();
        // A paced publisher, then (after cycle 99) one that sends ten at once.
        let sender = std::thread::spawn(move || {
            let plant = RoleNode::create(&b, Role::Plant).expect("plant node");
            let publ = plant.publisher::<PlantSample>(Backpressure::default()).expect("publisher");
            publ.wait_for_subscribers(1, TIMEOUT).expect("subscriber");
            let t0 = bus::monotonic_ns() + 10_000_000;
            for k in 0..110u64 {
                if k < 100 {
                    bus::sleep_until(t0 + k * period.as_nanos() as u64, 0);
                }
                publ.publish(&mut PlantSample { header: SampleHeader::new(k, 0), ..Default::default() })
                    .expect("publish");
            }
            std::thread::sleep(Duration::from_millis(200));
        });
        let wait = WaitStrategy::Paced { lead: Duration::from_micros(300) };
        assert_eq!(sub.recv_cycle(0, wait, TIMEOUT).expect("first").header.cycle, 0);
        let (cpu0, wall0) = (thread_cpu(), std::time::Instant::now());
        for k in 1..100 {
            assert_eq!(sub.recv_cycle(k, wait, TIMEOUT).expect("paced").header.cycle, k);
        }
        let (cpu, wall) = (thread_cpu() - cpu0, wall0.elapsed());
        // Polling 300 µs of every 2 ms: far from a spinner's 100 %.
        assert!(cpu * 2 < wall, "paced wait used {cpu:?} of CPU in {wall:?}");
        // The burst comes before it is due: queued samples are taken at once (the sleep is
        // only for an empty queue), so ten take at most the one window they came in.
        let t = std::time::Instant::now();
        for k in 100..110 {
            assert_eq!(sub.recv_cycle(k, wait, TIMEOUT).expect("burst").header.cycle, k);
        }
        assert!(t.elapsed() < period * 3, "the early samples waited {:?}", t.elapsed());
        sender.join().expect("sender");
    }
    bus::remove_run_files(&run.bus).expect("remove run files");
}

#[test]
fn timeout_names_the_role_and_service() {
    let run = TestRun::new("to");
    let monitor = RoleNode::create(&run.bus, Role::Monitor).expect("node");
    let sub = monitor.subscriber::<SafetyVerdict>(SubscriberOptions::default()).expect("subscriber");
    let err = sub.recv(WaitStrategy::Block, Duration::from_millis(20)).expect_err("nothing was sent");
    let text = err.to_string();
    assert!(text.contains("monitor") && text.contains(SafetyVerdict::SERVICE), "{text}");
}

#[test]
fn samples_sent_before_a_subscriber_exists_are_not_delivered() {
    // Why the ready handshake exists: no history, so an early sample is gone.
    let run = TestRun::new("early");
    let plant = RoleNode::create(&run.bus, Role::Plant).expect("node");
    let observer = RoleNode::create(&run.bus, Role::Observer).expect("node");
    let publ = plant.publisher::<PlantSample>(Backpressure::default()).expect("publisher");
    assert_eq!(publ.publish(&mut PlantSample::default()).expect("publish"), 0);
    let sub = observer.subscriber::<PlantSample>(SubscriberOptions::default()).expect("subscriber");
    assert!(sub.try_recv().expect("try_recv").is_none());
    let mut second = PlantSample { header: SampleHeader::new(1, 0), ..Default::default() };
    assert_eq!(publ.publish(&mut second).expect("publish"), 1);
    assert_eq!(sub.recv(WaitStrategy::Block, TIMEOUT).expect("second").header.cycle, 1);
}

#[test]
fn full_queue_blocks_then_gives_up() {
    let run = TestRun::new("bp");
    let plant = RoleNode::create(&run.bus, Role::Plant).expect("node");
    let observer = RoleNode::create(&run.bus, Role::Observer).expect("node");
    let sub = observer.subscriber::<PlantSample>(SubscriberOptions { buffer: 2 }).expect("subscriber");
    let publ = plant
        .publisher::<PlantSample>(Backpressure::Block { give_up_after: Duration::from_millis(50) })
        .expect("publisher");
    // Backpressure needs the subscriber side of the connection attached, which happens on its
    // first receive: a full queue of a never-polled subscriber is discarded silently instead.
    assert!(sub.try_recv().expect("connect").is_none());
    for _ in 0..2 {
        assert_eq!(publ.publish(&mut PlantSample::default()).expect("fits"), 1);
    }
    let err = publ.publish(&mut PlantSample::default()).expect_err("queue is full");
    assert!(matches!(err, bus::PublishError::Backpressure { role: Role::Plant, .. }), "{err}");
}

#[test]
fn waitset_wakes_on_samples_and_reports_a_silent_peer() {
    use iceoryx2::prelude::{CallbackProgression, WaitSetAttachmentId};
    use iceoryx2::waitset::WaitSetRunResult;

    let run = TestRun::new("ws");
    let plant = RoleNode::create(&run.bus, Role::Plant).expect("node");
    let monitor = RoleNode::create(&run.bus, Role::Monitor).expect("node");
    let verdicts = plant.subscriber::<SafetyVerdict>(SubscriberOptions::default()).expect("sub");
    let publ = monitor.publisher::<SafetyVerdict>(Backpressure::default()).expect("pub");

    let waitset = plant.waitset().expect("waitset");
    let guard = waitset.attach_deadline(verdicts.listener(), Duration::from_millis(30)).expect("attach");
    let tick = waitset.attach_interval(Duration::from_millis(5)).expect("interval");

    let mut got = Vec::new();
    let (mut missed, mut ticks) = (0, 0);
    for k in 0..3u64 {
        let mut v = SafetyVerdict { header: SampleHeader::new(k, 0), mode: 1, ..Default::default() };
        publ.publish(&mut v).expect("publish");
    }
    let result = waitset
        .wait_and_process(|id: WaitSetAttachmentId<bus::Ipc>| {
            if id.has_event_from(&guard) {
                verdicts.drain_wakeups().expect("drain");
                while let Some(v) = verdicts.try_recv().expect("recv") {
                    got.push(v.header.cycle);
                }
            } else if id.has_missed_deadline(&guard) {
                missed += 1;
                return CallbackProgression::Stop;
            } else if id.has_event_from(&tick) {
                ticks += 1;
            }
            CallbackProgression::Continue
        })
        .expect("wait");
    assert_eq!(result, WaitSetRunResult::StopRequest);
    assert_eq!(got, [0, 1, 2]);
    assert_eq!(missed, 1);
    assert!(ticks >= 1);
}
