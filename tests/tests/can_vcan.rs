//! CAN tests on a real kernel vcan: tools/test runs every `vcan::` test under tools/vcan-run
//! with HIL_VCAN=1 (see `hil_tests::vcan_gate` for when one may skip). They share vcan0:
//! run them one at a time (`--test-threads=1`, as tools/test does).
//!
//! The bridge ↔ esc-sim tests stand in for the plant: they publish EscCommands, read the
//! bridge's EscTelemetry, and watch the frames on the bus through a socket of their own.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use bench_rig::can::io::{BusFrame, CanBus, CanIoError};
use dronecan::{DEFAULT_TRANSFER_TIMEOUT_NS, EscStatus, Message, RawCommand, Receiver, Transmitter};
use hil_harness::bus::{self, Backpressure, BusConfig, RoleNode, SubscriberOptions, WaitStrategy};
use hil_harness::config::scenario::FaultKind;
use hil_harness::wire::{EscCommand, EscTelemetry, FaultCommand, HEADER_FINAL, Role, SampleHeader, bridge_state};
use hil_tests::{Watched, bench, vcan_gate};

const IFACE: &str = "vcan0";

/// Whether vcan0 is up; see `vcan_gate` for the skip.
fn vcan() -> bool {
    vcan_gate(IFACE)
}

/// A bridge or esc-sim ends within this (its zero hold is 0.3 s).
const LIMIT: Duration = Duration::from_secs(60);

// ---------------------------------------------------------------------------------------------
// Bridge ↔ esc-sim

fn repo() -> PathBuf {
    hil_tests::repo()
}

/// A quad on vcan0 with `extra` lines added to its `[can]` table.
fn scenario(dir: &Path, extra: &str) -> PathBuf {
    let af = repo().join("configs/airframes/quad-x-450.toml");
    let text = format!(
        "airframe = {af:?}\nduration_s = 5.0\n[can]\niface = \"vcan0\"\ntelemetry_timeout_s = 0.3\ncommand_timeout_s = 0.5\nzero_hold_s = 0.3\nstatus_timeout_s = 0.1\n{extra}\n[can.esc_sim]\n"
    );
    let p = dir.join("can.toml");
    std::fs::write(&p, text).expect("write scenario");
    p
}

struct Rig {
    dir: PathBuf,
    bus_cfg: BusConfig,
    commands: bus::TopicPublisher<EscCommand>,
    telemetry: bus::TopicSubscriber<EscTelemetry>,
    /// Stands in for `bench run`'s recorder, which the bridge waits for too.
    recorder: bus::TopicSubscriber<EscTelemetry>,
    faults: bus::TopicPublisher<FaultCommand>,
    _control: bus::ControlChannel,
    _node: RoleNode,
    bridge: Option<Watched>,
    esc: Option<Watched>,
    sniff: CanBus,
    rx: Receiver,
    seq: u64,
    /// RawCommands the bridge (node 100) sent, with their receive times.
    raw: Vec<(u64, Vec<i16>)>,
    /// ESC Status frames on the bus, in order.
    status: Vec<EscStatus>,
}

impl Rig {
    fn start(tag: &str, extra: &str) -> Rig {
        Rig::start_with(tag, extra, &[])
    }

    /// With more esc-sim flags (start-up faults).
    fn start_with(tag: &str, extra: &str, esc_args: &[&str]) -> Rig {
        let dir = std::env::temp_dir().join(format!("can-vcan-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let sc = scenario(&dir, extra);
        let id = BusConfig::new_run_id(tag);
        let bus_cfg = BusConfig::for_run(&id).expect("bus");
        let node = RoleNode::create(&bus_cfg, Role::Plant).expect("node");
        let telemetry = node.subscriber::<EscTelemetry>(SubscriberOptions { buffer: 1024 }).expect("sub");
        let recorder = node.subscriber::<EscTelemetry>(SubscriberOptions { buffer: 1024 }).expect("sub");
        let commands = node.publisher::<EscCommand>(Backpressure::default()).expect("pub");
        let faults = node.publisher::<FaultCommand>(Backpressure::default()).expect("pub");
        let control = node.control().expect("control");
        let sniff = CanBus::open(IFACE, false).expect("sniffer");
        while sniff.recv().expect("drain").is_some() {}
        let sc_s = sc.to_str().expect("utf8");
        let esc_args = ["esc-sim", "--scenario", sc_s, "--run", &id, "--clock", "lockstep"]
            .into_iter()
            .chain(esc_args.iter().copied());
        let esc = Watched::spawn(bench(esc_args), LIMIT);
        let dir_s = dir.to_str().expect("utf8");
        let bridge = Watched::spawn(
            bench(["can-bridge", "--scenario", sc_s, "--run", &id, "--clock", "lockstep", "--out", dir_s]),
            LIMIT,
        );
        control
            .wait_for_ready(&[Role::CanBridge, Role::EscSim], Duration::from_secs(30), || Ok(()))
            .expect("bridge and esc-sim ready");
        commands.wait_for_subscribers(2, Duration::from_secs(10)).expect("bridge and esc-sim subscribe");
        faults.wait_for_subscribers(1, Duration::from_secs(10)).expect("esc-sim subscribes to faults");
        Rig {
            dir,
            bus_cfg,
            commands,
            telemetry,
            recorder,
            faults,
            _control: control,
            _node: node,
            bridge: Some(bridge),
            esc: Some(esc),
            sniff,
            rx: Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS),
            seq: 0,
            raw: Vec::new(),
            status: Vec::new(),
        }
    }

    fn send(&mut self, cycle: u64, thrust: f64, armed: bool, flags: u32) {
        let mut c = EscCommand {
            header: SampleHeader { flags, ..SampleHeader::new(cycle, (cycle + 1) * 1_000_000) },
            seq: self.seq,
            armed: u32::from(armed),
            n_rotors: 4,
            ..Default::default()
        };
        c.thrust_n[..4].fill(thrust);
        self.commands.publish(&mut c).expect("publish");
        self.seq += 1;
    }

    /// One lockstep cycle: command, then the telemetry that answers it.
    fn cycle(&mut self, cycle: u64, thrust: f64, armed: bool) -> EscTelemetry {
        self.send(cycle, thrust, armed, 0);
        let want = self.seq - 1;
        loop {
            let t = self.telemetry.recv(WaitStrategy::Block, Duration::from_secs(10)).expect("telemetry");
            while self.recorder.try_recv().expect("recorder stand-in").is_some() {}
            if t.command_seq == want {
                self.sniff_now();
                return t;
            }
        }
    }

    fn sniff_now(&mut self) {
        while let Some(r) = self.sniff.recv().expect("sniff") {
            if let BusFrame::Extended(f) = r.frame
                && let Ok(Some(t)) = self.rx.push(&f, r.wall_ns)
            {
                match t.message {
                    Message::RawCommand(c) if t.id.source_node == 100 => self.raw.push((r.wall_ns, c.cmd().to_vec())),
                    Message::EscStatus(s) => self.status.push(s),
                    _ => {}
                }
            }
        }
    }

    fn bridge(&mut self) -> &mut Watched {
        self.bridge.as_mut().expect("bridge not waited yet")
    }

    /// Sniffs until the bridge exits; its exit status and stderr.
    fn wait_bridge(&mut self) -> (std::process::ExitStatus, String) {
        let start = Instant::now();
        while self.bridge().try_exit().is_none() {
            self.sniff_now();
            assert!(start.elapsed() < LIMIT, "watchdog: can-bridge did not exit");
            let _ = self.sniff.wait_readable(Duration::from_millis(5));
        }
        self.sniff_now();
        let out = self.bridge.take().expect("bridge").wait();
        (out.status, String::from_utf8_lossy(&out.stderr).into_owned())
    }

    /// Ends the rig: SIGTERM to what still runs, every process gone, and no file of the run
    /// left once this test (the orchestrator's stand-in) removed what a clean exit leaves.
    fn finish(mut self) {
        for w in [self.bridge.take(), self.esc.take()].into_iter().flatten() {
            let mut w = w;
            if w.try_exit().is_none() {
                w.signal("-TERM");
            }
            w.wait();
        }
        let bus_cfg = self.bus_cfg.clone();
        drop(self);
        bus::remove_run_files(&bus_cfg).expect("every node of the run has exited");
        assert!(bus::run_files(&bus_cfg).is_empty(), "{:?}", bus::run_files(&bus_cfg));
    }

    /// The zero hold: every RawCommand after the last non-zero one is zero, and they span
    /// a good part of the hold time.
    fn assert_zeroed_then_stopped(&self, hold_s: f64) {
        let last_nz = self.raw.iter().rposition(|(_, c)| c.iter().any(|v| *v != 0)).expect("some non-zero command");
        let zeros = &self.raw[last_nz + 1..];
        assert!(zeros.len() >= 2, "no zero commands after the last non-zero one");
        let span = (zeros[zeros.len() - 1].0 - zeros[0].0) as f64 * 1e-9;
        // Half the hold at least: a guest with one CPU may starve the bridge near the end of the
        // hold, so no tighter timing claim here (the interlock unit tests check the hold itself).
        assert!(span >= hold_s / 2.0, "zero commands for only {span:.3} s, expected {hold_s} s");
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        // A failed test: the Watched children kill their groups as they drop.
        self.bridge.take();
        self.esc.take();
        let _ = bus::cleanup_dead_nodes(&self.bus_cfg);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Arms and flies `n` cycles at `thrust`; returns the last telemetry.
fn fly(rig: &mut Rig, from: u64, n: u64, thrust: f64) -> EscTelemetry {
    let mut t = EscTelemetry::default();
    for k in from..from + n {
        t = rig.cycle(k, thrust, true);
    }
    t
}

/// Every test here needs a CAN-capable kernel with vcan0 up.
mod vcan {
    use super::*;

    #[test]
    fn transport_sends_and_receives_dronecan_with_timestamps() {
        if !vcan() {
            return;
        }
        let tx = CanBus::open(IFACE, false).expect("open tx");
        let rx = CanBus::open(IFACE, false).expect("open rx");
        while rx.recv().expect("drain").is_some() {}
        let msg = Message::RawCommand(RawCommand::new(&[1000, 2000, 3000, -8192, 5, 6]).expect("cmd"));
        let out = Transmitter::new().encode(&msg, 0, 10).expect("encode");
        let before = bench_record::time::utc_now_ns();
        let mut n = 0;
        for f in out.frames() {
            tx.send(&f).expect("send");
            n += 1;
        }
        assert!(n > 1, "six commands take more than one frame");
        let mut receiver = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
        let mut got = None;
        while got.is_none() {
            assert!(rx.wait_readable(Duration::from_secs(5)).expect("poll"), "nothing received in 5 s");
            while let Some(r) = rx.recv().expect("recv") {
                assert!(r.wall_ns + 1_000_000 >= before, "receive timestamp is wall clock");
                if let BusFrame::Extended(f) = r.frame
                    && let Some(t) = receiver.push(&f, r.wall_ns).expect("valid frames")
                {
                    got = Some(t.message);
                }
            }
        }
        assert_eq!(got, Some(msg));
        // The sender does not see its own frames unless it asked to.
        assert!(tx.recv().expect("recv").is_none());
    }

    #[test]
    fn a_missing_interface_is_named_with_how_to_create_it() {
        if !vcan() {
            return;
        }
        let err = CanBus::open("vcan9", false).expect_err("no vcan9");
        assert!(matches!(err, CanIoError::NoSuchInterface { .. }));
        let text = err.to_string();
        assert!(text.contains("vcan9") && text.contains("ip link add dev vcan9 type vcan"), "{text}");
        let err = CanBus::open("lo", false).expect_err("lo is not CAN");
        assert!(err.to_string().contains("not a CAN interface"), "{err}");
    }

    #[test]
    fn no_non_zero_command_before_an_explicit_arm() {
        if !vcan() {
            return;
        }
        let mut rig = Rig::start("arm", "");
        for k in 0..20 {
            let t = rig.cycle(k, 3.0, false);
            assert_eq!(t.bridge_state, bridge_state::DISARMED);
        }
        assert!(!rig.raw.is_empty() && rig.raw.iter().all(|(_, c)| c.iter().all(|v| *v == 0)), "{:?}", rig.raw.last());
        let t = fly(&mut rig, 20, 200, 3.0);
        assert_eq!(t.bridge_state, bridge_state::ARMED);
        assert!(rig.raw.last().expect("raw").1[0] > 0);
        assert_eq!(t.online, 0b1111, "every ESC reports");
        assert!(t.rpm[0] > 1000.0, "esc-sim's motor follows the command: {:?}", t.rpm);
        rig.finish();
    }

    #[test]
    fn commands_are_clamped_and_ramp_limited_on_the_bus() {
        if !vcan() {
            return;
        }
        // 0.5 of full scale at most; 10 /s at 1 kHz is 0.01 of full scale (82 counts) per cycle.
        let mut rig = Rig::start("clamp", "max_command = 0.5\nramp_per_s = 10.0");
        fly(&mut rig, 0, 150, 100.0);
        // Every step of every rotor, over the whole flight, is within one ramp step.
        for rotor in 0..4 {
            let cmds: Vec<i16> = rig.raw.iter().map(|(_, c)| c[rotor]).collect();
            assert!(cmds[0] <= 82, "rotor {rotor}: the first armed command is one ramp step: {:?}", &cmds[..5]);
            if let Some(i) = cmds.windows(2).position(|w| (w[1] - w[0]).abs() > 82) {
                panic!("rotor {rotor}: ramp exceeded at command {i}: {:?}", &cmds[i..i + 2]);
            }
            let reached = cmds.iter().position(|&c| c == 4096).expect("reaches the clamp");
            assert!(reached >= 4096 / 82, "rotor {rotor} at full scale after {reached} commands");
        }
        let max = rig.raw.iter().flat_map(|(_, c)| c.iter().copied()).max().expect("commands");
        assert_eq!(max, (0.5f64 * 8191.0).round() as i16, "clamped at 0.5 of full scale");
        rig.finish();
    }

    #[test]
    fn end_of_run_zeroes_then_stops() {
        if !vcan() {
            return;
        }
        let mut rig = Rig::start("end", "");
        fly(&mut rig, 0, 100, 3.0);
        rig.send(100, 3.0, true, HEADER_FINAL);
        let (st, err) = rig.wait_bridge();
        assert!(st.success(), "{err}");
        rig.assert_zeroed_then_stopped(0.3);
        rig.finish();
    }

    #[test]
    fn sigterm_and_sigint_zero_then_stop() {
        if !vcan() {
            return;
        }
        for sig in ["-TERM", "-INT"] {
            let mut rig = Rig::start("sig", "");
            fly(&mut rig, 0, 100, 3.0);
            rig.bridge().signal(sig);
            let (st, err) = rig.wait_bridge();
            assert!(st.success(), "{sig}: {err}");
            rig.assert_zeroed_then_stopped(0.3);
            rig.finish();
        }
    }

    #[test]
    fn losing_the_plant_zeroes_then_stops() {
        if !vcan() {
            return;
        }
        // The plant (or any role it waits on) dies: no more EscCommands.
        let mut rig = Rig::start("peer", "");
        fly(&mut rig, 0, 100, 3.0);
        let (st, err) = rig.wait_bridge();
        assert!(!st.success());
        assert!(err.contains("PeerLost"), "{err}");
        rig.assert_zeroed_then_stopped(0.3);
        rig.finish();
    }

    #[test]
    fn telemetry_timeout_zeroes_then_stops() {
        if !vcan() {
            return;
        }
        let mut rig = Rig::start("tel", "");
        fly(&mut rig, 0, 100, 3.0);
        // Every ESC stops answering from cycle 101 (live faults through the run's fault topic).
        for rotor in 1..=4 {
            let mut f = FaultCommand::from_kind(101, &FaultKind::Rotor { rotor, efficiency: 0.0 });
            rig.faults.publish(&mut f).expect("fault");
        }
        let mut k = 100;
        let start = Instant::now();
        while rig.bridge().try_exit().is_none() {
            rig.send(k, 3.0, true, 0);
            k += 1;
            rig.sniff_now();
            std::thread::sleep(Duration::from_millis(5));
            assert!(start.elapsed() < Duration::from_secs(30), "watchdog: no telemetry timeout");
        }
        let (st, err) = rig.wait_bridge();
        assert!(!st.success());
        assert!(err.contains("TelemetryTimeout"), "{err}");
        rig.assert_zeroed_then_stopped(0.3);
        rig.finish();
    }

    #[test]
    fn live_esc_faults_arrive_over_the_run_and_disarm_zeroes() {
        if !vcan() {
            return;
        }
        let mut rig = Rig::start("disarm", "");
        fly(&mut rig, 0, 100, 3.0);
        // ESC of rotor 3 fails at cycle 101: offline in the telemetry, the others carry on. Rotor
        // 4's gets noisy and rotor 1's degraded (capped at a quarter of its thrust: half its RPM).
        for kind in [
            FaultKind::Rotor { rotor: 3, efficiency: 0.0 },
            FaultKind::EscNoise { rotor: 4, rpm_sigma: 500.0 },
            FaultKind::Rotor { rotor: 1, efficiency: 0.25 },
        ] {
            rig.faults.publish(&mut FaultCommand::from_kind(101, &kind)).expect("fault");
        }
        let before = rig.cycle(100, 3.0, true);
        let mut rpm4 = Vec::new();
        let mut t = before;
        for k in 101..300 {
            t = rig.cycle(k, 3.0, true);
            rpm4.push(t.rpm[3]);
        }
        assert_eq!(t.online, 0b1011, "rotor 3 offline");
        let jumps = rpm4.windows(2).filter(|w| (w[1] - w[0]).abs() > 100.0).count();
        assert!(jumps > 50, "rotor 4's RPM is noisy: {:?}", &rpm4[..10]);
        assert!(t.rpm[0] <= 5001.0 && before.rpm[0] > 5001.0, "rotor 1 capped: {} (was {})", t.rpm[0], before.rpm[0]);
        assert_eq!(t.bridge_state, bridge_state::ARMED);
        let t = rig.cycle(300, 3.0, false);
        assert_eq!(t.bridge_state, bridge_state::ZERO_HOLD);
        assert!(rig.raw.last().expect("raw").1.iter().all(|v| *v == 0));
        for k in 301..305 {
            rig.cycle(k, 3.0, false);
        }
        assert!(rig.raw.last().expect("raw").1.iter().all(|v| *v == 0), "disarmed commands stay zero");
        rig.finish();
    }

    /// The last `n` Status frames of ESC `esc` on the bus.
    fn last_status(rig: &Rig, esc: u8, n: usize) -> Vec<EscStatus> {
        let v: Vec<EscStatus> = rig.status.iter().filter(|s| s.esc_index == esc).copied().collect();
        v[v.len().saturating_sub(n)..].to_vec()
    }

    /// esc-sim's model and its start-up faults, as the bus carries them: current, the shared
    /// pack's sag, a wrong RPM (scaled by 0.5) and a stalled motor.
    #[test]
    fn esc_sim_reports_current_sag_and_start_up_telemetry_faults() {
        if !vcan() {
            return;
        }
        let mut rig = Rig::start_with("escmodel", "", &["--fault", "0=wrong:rpm_scale=0.5", "--fault", "1=stall"]);
        fly(&mut rig, 0, 300, 3.0);
        let [wrong, stalled, healthy] = [0, 1, 2].map(|e| *last_status(&rig, e, 1).last().expect("status"));
        assert!(healthy.rpm > 1000, "{healthy:?}");
        assert!((wrong.rpm - healthy.rpm / 2).abs() <= 2, "wrong ×0.5: {} vs {}", wrong.rpm, healthy.rpm);
        assert_eq!(stalled.rpm, 0, "a stalled motor stops though commanded");
        assert!(stalled.current > 2.0 * healthy.current, "stall current {} vs {}", stalled.current, healthy.current);
        assert!(healthy.current > 0.5, "current above idle: {}", healthy.current);
        // One pack for all: the same sagged voltage from every ESC.
        assert!(healthy.voltage < 16.0 && healthy.voltage > 14.0, "{}", healthy.voltage);
        assert_eq!(wrong.voltage, healthy.voltage);
        rig.finish();
    }

    /// The new fault kinds through the run's fault commands (what the injector publishes for a
    /// scenario `[[fault]]` or `bench inject`), each on its own rotor from cycle 101.
    #[test]
    fn live_thermal_runaway_stall_wrong_and_stuck_reach_esc_sim() {
        if !vcan() {
            return;
        }
        let mut rig = Rig::start("esclive", "");
        fly(&mut rig, 0, 100, 3.0);
        for kind in [
            FaultKind::EscThermal { rotor: 1, heat_w: 2000.0 },
            FaultKind::EscStall { rotor: 2, stalled: true },
            FaultKind::EscWrong { rotor: 3, rpm_scale: 2.0, rpm_bias: 0.0, current_scale: 1.0, current_bias: 0.0 },
            FaultKind::EscStuck { rotor: 4, stuck: true },
        ] {
            rig.faults.publish(&mut FaultCommand::from_kind(101, &kind)).expect("fault");
        }
        let before = [0, 1, 2, 3].map(|e| *last_status(&rig, e, 1).last().expect("status"));
        // A new thrust, so that a stuck RPM shows.
        fly(&mut rig, 100, 300, 4.0);
        let after = [0, 1, 2, 3].map(|e| *last_status(&rig, e, 1).last().expect("status"));
        // 2 kW into 20 J/K: 100 K/s for 0.3 s of lockstep time.
        assert!(
            after[0].temperature > before[0].temperature + 15.0,
            "{} → {}",
            before[0].temperature,
            after[0].temperature
        );
        assert!(after[0].rpm > before[0].rpm, "rotor 1 still follows the new command");
        assert_eq!(after[1].rpm, 0, "rotor 2 stalled");
        assert!(
            (after[2].rpm - 2 * after[0].rpm).abs() <= 4,
            "rotor 3 reports ×2: {} vs {}",
            after[2].rpm,
            after[0].rpm
        );
        let stuck = last_status(&rig, 3, 150);
        assert!(stuck.iter().all(|s| *s == stuck[0]), "rotor 4 frozen: {:?} … {:?}", stuck[0], stuck[stuck.len() - 1]);
        assert!(stuck[0].rpm < after[0].rpm - 100, "frozen near the old RPM: {} vs {}", stuck[0].rpm, after[0].rpm);
        rig.finish();
    }

    /// `bench load-cell-sim` over a real pty pair: thrust = 6 · (rpm / 10000)² and torque
    /// 0.016 · thrust from the RPM an esc-sim reports on the bus.
    #[test]
    fn load_cell_sim_prints_thrust_from_the_esc_rpm_over_a_pty() {
        use bench_rig::can::loadcell::{LineParser, LoadCellConfig};
        use serialport::SerialPort;
        use std::io::Read;
        if !vcan() {
            return;
        }
        let (mut master, slave) = serialport::TTYPort::pair().expect("openpty");
        let path = slave.name().expect("pty path");
        let sniff = CanBus::open(IFACE, false).expect("sniffer");
        while sniff.recv().expect("drain").is_some() {}
        let esc = Watched::spawn(bench(["esc-sim", "--iface", IFACE, "--escs", "1", "--status-hz", "100"]), LIMIT);
        let cell = Watched::spawn(bench(["load-cell-sim", "--iface", IFACE, "--port", &path, "--esc", "0"]), LIMIT);
        let tx = CanBus::open(IFACE, false).expect("tx");
        let mut t = Transmitter::new();
        let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
        let mut parser = LineParser::new(LoadCellConfig::new(path.clone()));
        let mut buf = [0u8; 4096];
        let mut rpm = 0;
        let start = Instant::now();
        // Half scale for 2 s from node 10, as a bridge would at 100 Hz.
        while start.elapsed() < Duration::from_secs(2) {
            let cmd = Message::RawCommand(RawCommand::new(&[4096]).expect("cmd"));
            for f in t.encode(&cmd, 0, 10).expect("encode").frames() {
                tx.send(&f).expect("send");
            }
            std::thread::sleep(Duration::from_millis(10));
            while let Some(r) = sniff.recv().expect("sniff") {
                if let BusFrame::Extended(f) = r.frame
                    && let Ok(Some(m)) = rx.push(&f, r.wall_ns)
                    && let Message::EscStatus(s) = m.message
                {
                    rpm = s.rpm;
                }
            }
            let n = master.bytes_to_read().expect("pty") as usize;
            if n > 0 {
                let n = master.read(&mut buf[..n.min(4096)]).expect("read pty");
                parser.push(&buf[..n], 0);
            }
        }
        let s = parser.latest().expect("load-cell lines on the pty");
        assert!(rpm > 4000, "esc-sim spins: {rpm}");
        let want = 6.0 * (f64::from(rpm) / 10_000.0).powi(2);
        assert!((s.thrust_n - want).abs() < 0.05 * want, "thrust {} for {rpm} rpm, want {want}", s.thrust_n);
        let q = s.torque_nm.expect("torque column");
        assert!((q - 0.016 * s.thrust_n).abs() < 1e-3, "torque {q}");
        // Far fewer than 80 a second would be no load cell to speak of (no tight timing claim).
        assert!(parser.good_lines() > 40, "{} lines in 2 s", parser.good_lines());
        assert_eq!(parser.bad_lines(), 0, "{:?}", parser.first_error());
        // SIGTERM ends both cleanly (exit 0), and Watched checks their groups are gone.
        for w in [cell, esc] {
            w.signal("-TERM");
            let out = w.wait();
            assert!(out.status.success(), "{:?}: {}", out.status, String::from_utf8_lossy(&out.stderr));
        }
        drop(slave);
    }
}
