//! `bench can-bridge`: EscCommand → DroneCAN RawCommand, ESC Status → EscTelemetry, its own
//! NodeStatus heartbeat, ESC online tracking, the interlocks (see [`crate::can::interlock`]) and a
//! candump capture of the bus in the run folder.
//!
//! Lockstep: each EscCommand goes out at once, and the telemetry that answers it is published
//! when esc-sim has ended its answer (`bench.EscSimAnswered`, with `[can.esc_sim]`), else when
//! every ESC expected to answer has sent a Status (or `status_timeout_s` passed).
//! Real time: the latest command goes out at `command_rate_hz`, telemetry with it.

use std::path::Path;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use hil_harness::bus::{self, Backpressure, RoleNode, SubscriberOptions};
use hil_harness::config::can::CanConfig;
use hil_harness::wire::{EscCommand, EscTelemetry, HEADER_FINAL, HEADER_PREROLL, Role, SampleHeader, control_kind};
use hil_harness::{MAX_ROTORS, Scenario};

use crate::can::interlock::{
    Answer, AnswerClock, EscTracker, Interlock, InterlockConfig, MAX_PASS_NS, State, StopReason,
};
use crate::can::io::wait_any;
use crate::can::link::{EscLink, Heard};
use crate::can::node::dna::{self, Dna};
use crate::roles::{Clock, RoleArgs, RoleContext};
use dronecan::{EscSimAnswered, NodeStatus};

#[derive(Debug, Clone, Args)]
pub struct CanBridgeArgs {
    #[command(flatten)]
    pub role: RoleArgs,
    /// CAN interface, or the DroneCAN SITL bus `mcast:N[:IFACE]` (IFACE: lo when not given, never
    /// the default route's interface). Default: the scenario's `[can] iface`.
    #[arg(long)]
    pub iface: Option<String>,
}

/// File name of the bus capture in the run folder.
pub const CAPTURE_FILE: &str = "can-bus.log";
/// Lockstep: how long a full transmit queue is waited out before a frame counts as lost (the
/// lockstep hang bound: by then the run has ended anyway).
pub const LOCKSTEP_SEND_WAIT: Duration = Duration::from_secs(1);

fn s_to_ns(s: f64) -> u64 {
    (s * 1e9) as u64
}

pub fn interlock_config(c: &CanConfig) -> InterlockConfig {
    InterlockConfig {
        max_command: c.max_command,
        ramp_per_s: c.ramp_per_s,
        zero_hold_ns: s_to_ns(c.zero_hold_s),
        command_timeout_ns: s_to_ns(c.command_timeout_s),
        telemetry_timeout_ns: s_to_ns(c.telemetry_timeout_s),
        arm_hold_ns: s_to_ns(c.arm_hold_s),
    }
}

struct Bridge<'a> {
    can: &'a CanConfig,
    link: EscLink,
    il: Interlock,
    tracker: EscTracker,
    tel: EscTelemetry,
    n: usize,
    raw_len: usize,
    start_ns: u64,
    next_heartbeat_ns: u64,
    foreign: u64,
    /// Per field of [`EscTelemetry::fields`], the rotors already named as not reporting it.
    unreported: [u32; 4],
    /// esc-sim's ends of answers heard since the last pass took them.
    answers: Vec<EscSimAnswered>,
}

/// The bridge's NodeStatus: HEALTH_ERROR after a latched stop other than the end or a signal.
pub fn node_status(il: &Interlock, uptime_ns: u64) -> NodeStatus {
    let health = match il.state() {
        State::Stopped(r) if r.latches() && r != StopReason::EndOfRun && r != StopReason::Signal => {
            NodeStatus::HEALTH_ERROR
        }
        _ => NodeStatus::HEALTH_OK,
    };
    NodeStatus {
        uptime_sec: (uptime_ns / 1_000_000_000) as u32,
        health,
        mode: NodeStatus::MODE_OPERATIONAL,
        sub_mode: 0,
        vendor_specific_status_code: il.state_code() as u16,
    }
}

impl Bridge<'_> {
    /// The interlock's output, and the arming broadcasts with it; the command's transfer ID
    /// when it went out whole.
    fn send_raw(&mut self, now: u64) -> Option<u8> {
        self.link.arming(now, self.il.esc_armed());
        let tid = self.link.send_command(self.can.command, &self.can.motors, self.il.output(), self.raw_len)?;
        self.il.sent(now);
        tid
    }

    /// Names once each field an ESC does not report (NaN): it is recorded as null and shown
    /// as n/a, never as a number.
    fn warn_unreported(&mut self, i: usize) {
        let bit = 1u32 << i;
        for (k, (field, _, mask)) in self.tel.fields().into_iter().enumerate() {
            if mask & bit == 0 && self.unreported[k] & bit == 0 {
                self.unreported[k] |= bit;
                tracing::warn!("ESC of rotor {} does not report {field} (NaN): recorded as null, shown as n/a", i + 1);
            }
        }
    }

    fn heartbeat(&mut self, now: u64) {
        self.link.heartbeat(node_status(&self.il, now - self.start_ns));
    }

    /// Drains the socket; returns the rotors whose Status arrived.
    fn receive(&mut self, now: u64) -> anyhow::Result<u32> {
        let mut got = 0u32;
        while let Some(h) = self.link.hear()? {
            match h {
                Heard::Node { slots } => {
                    for i in (0..self.n).filter(|i| slots & (1 << i) != 0) {
                        self.tracker.node_status(i, now);
                    }
                }
                Heard::Status { j: i, status: s, .. } => {
                    let running = self.il.output().get(i).is_some_and(|c| *c > 0.0);
                    self.tracker.status(i, now, running);
                    self.il.answered();
                    // Kelvin, as DroneCAN carries it: one unit from the bus to the recording.
                    let (v, a, k) = (f64::from(s.voltage), f64::from(s.current), f64::from(s.temperature));
                    self.tel.set_status(i, f64::from(s.rpm), v, a, k);
                    self.tel.error_count[i] = s.error_count;
                    self.warn_unreported(i);
                    got |= 1 << i;
                }
                Heard::ForeignCommand { node } => {
                    // Another node commands these ESCs: two masters on one bus.
                    if self.foreign == 0 {
                        tracing::error!(node, "another node sends ESC commands on {}", self.link.bus.iface());
                    }
                    self.foreign += 1;
                }
                Heard::Answered(a) => self.answers.push(a),
                Heard::Other => {}
            }
        }
        Ok(got)
    }

    /// The telemetry answering command `seq`: `fresh` the rotors whose Status came, `online`
    /// those flown on.
    fn publish(
        &mut self,
        out: &bus::TopicPublisher<EscTelemetry>,
        header: SampleHeader,
        seq: u64,
        fresh: u32,
        online: u32,
    ) -> anyhow::Result<()> {
        self.tel.header = SampleHeader { flags: header.flags & (HEADER_PREROLL | HEADER_FINAL), ..header };
        self.tel.command_seq = seq;
        self.tel.fresh = fresh;
        self.tel.online = online;
        self.tel.bridge_state = self.il.state_code();
        self.tel.n_rotors = self.n as u32;
        let mut t = self.tel;
        out.publish(&mut t)?;
        Ok(())
    }
}

/// The role's place in the run: its scenario (`--rate-hz` applied), the scenario's `[can]`
/// table (`--iface` applied) and its iceoryx2 node with the command and telemetry ports.
struct SetUp {
    scenario: Scenario,
    can: CanConfig,
    node: RoleNode,
    commands: bus::TopicSubscriber<EscCommand>,
    out: bus::TopicPublisher<EscTelemetry>,
}

fn set_up(args: &CanBridgeArgs) -> anyhow::Result<SetUp> {
    let RoleContext { scenario: s, node, .. } = RoleContext::new(&args.role, Role::CanBridge)?;
    let Some(mut can) = s.can.clone() else {
        bail!("can-bridge: scenario {} has no [can] table", args.role.scenario.display());
    };
    if let Some(i) = &args.iface {
        can.iface.clone_from(i);
    }
    let commands = node.subscriber::<EscCommand>(SubscriberOptions { buffer: 1024 })?;
    let out = node.publisher::<EscTelemetry>(Backpressure::default())?;
    Ok(SetUp { scenario: s, can, node, commands, out })
}

pub fn can_bridge(args: &CanBridgeArgs) -> anyhow::Result<ExitCode> {
    let SetUp { scenario: s, can, node, commands, out } = set_up(args)?;
    let lockstep = args.role.clock == Clock::Lockstep;
    let mut br = Bridge::open(&can, s.airframe.n_rotors(), args.role.out.as_deref(), lockstep)?;
    if lockstep {
        br.tracker.count_running_time();
    }
    // The plant and the recorder: no telemetry may go out before both listen.
    out.wait_for_subscribers(2, Duration::from_secs(20))
        .context("can-bridge: the plant or the recorder never subscribed")?;
    if !br.wait_for_escs()? || !br.prearm(lockstep)? {
        return Ok(ExitCode::SUCCESS);
    }
    let control = node.control()?;
    control.announce_ready()?;
    tracing::info!(iface = can.iface, escs = br.n, "can-bridge armed for commands");

    let mut cl = CommandLoop::new(lockstep, can.esc_sim.is_some(), s.rate_hz, can.command_rate_hz);
    let r = loop {
        let now = bus::monotonic_ns();
        if let Some(r) = cl.iteration(&mut br, &control, &commands, &out, now)? {
            break r;
        }
        cl.wait(&br, &commands)?;
    };
    br.shut_down(r)
}

impl<'a> Bridge<'a> {
    /// Opens the CAN interface, the bus capture (in `out_dir`, when given) and the DNA table.
    /// Lockstep has no arm hold: the virtual ESCs step on every command, and the run must not
    /// depend on when the wall clock ended a hold.
    fn open(can: &'a CanConfig, n: usize, out_dir: Option<&Path>, lockstep: bool) -> anyhow::Result<Self> {
        let dna = if can.dna { Some(Dna::open(&dna::default_table(), can.bridge_node_id, 1.0)?) } else { None };
        let capture = out_dir.map(|d| d.join(CAPTURE_FILE));
        let mut link =
            EscLink::open(can, &can.motors, capture.as_deref().map(|p| (p, false)), dna).context("can-bridge")?;
        let mut il_cfg = interlock_config(can);
        if lockstep {
            il_cfg.arm_hold_ns = 0;
            // Every command goes out: a lost one would go unanswered.
            link.send_wait = Some(LOCKSTEP_SEND_WAIT);
        }
        let now = bus::monotonic_ns();
        Ok(Bridge {
            can,
            link,
            il: Interlock::new(il_cfg, n),
            tracker: EscTracker::new(n, s_to_ns(can.node_timeout_s), s_to_ns(can.status_timeout_s)),
            tel: EscTelemetry::default(),
            n,
            raw_len: can.motors.iter().map(|m| usize::from(m.esc_index) + 1).max().unwrap_or(0),
            start_ns: now,
            next_heartbeat_ns: now,
            foreign: 0,
            unreported: [0; 4],
            answers: Vec::new(),
        })
    }

    /// Tells the ESCs armed at zero throttle for the arm hold, before the run starts (real
    /// time; lockstep only tells them). False: a stop came first.
    fn prearm(&mut self, lockstep: bool) -> anyhow::Result<bool> {
        let period = Duration::from_nanos((1e9 / self.can.command_rate_hz) as u64);
        loop {
            let now = bus::monotonic_ns();
            self.il.prearm(now);
            if lockstep {
                self.link.arming(now, self.il.esc_armed());
                return Ok(true);
            }
            if self.il.arm_hold_done(now) {
                return Ok(true);
            }
            if bus::stop_requested() {
                return Ok(false);
            }
            self.receive(now)?;
            self.send_raw(now);
            self.heartbeat_if_due(now);
            self.link.bus.wait_readable(period)?;
        }
    }

    /// Our NodeStatus once a second, from start-up on.
    fn heartbeat_if_due(&mut self, now: u64) {
        if now >= self.next_heartbeat_ns {
            self.heartbeat(now);
            self.next_heartbeat_ns += 1_000_000_000;
        }
    }

    /// Waits until every ESC node has said NodeStatus: arming needs them all. `false` when a
    /// stop was requested first; an error after `ready_timeout_s`.
    fn wait_for_escs(&mut self) -> anyhow::Result<bool> {
        let deadline = self.start_ns + s_to_ns(self.can.ready_timeout_s);
        loop {
            let now = bus::monotonic_ns();
            self.tracker.pass(now);
            self.receive(now)?;
            if self.tracker.all_nodes_alive(now) {
                return Ok(true);
            }
            if bus::stop_requested() {
                return Ok(false);
            }
            self.heartbeat_if_due(now);
            if now > deadline {
                let alive = self.tracker.nodes_alive(now);
                let missing: Vec<String> = self
                    .can
                    .motors
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| alive & (1 << i) == 0)
                    .map(|(i, m)| match self.link.map.node_of(i) {
                        Some(node) => format!("rotor {} (ESC {}, node {node}: no NodeStatus)", i + 1, m.esc_index),
                        None => format!(
                            "rotor {} (ESC {}: no Status with this esc_index, no node {})",
                            i + 1,
                            m.esc_index,
                            m.node_id
                        ),
                    })
                    .collect();
                bail!(
                    "can-bridge: no NodeStatus on {} within {} s from {} (check wiring, bitrate and node IDs)",
                    self.can.iface,
                    self.can.ready_timeout_s,
                    missing.join(", ")
                );
            }
            self.link.bus.wait_readable(Duration::from_millis(20))?;
        }
    }

    /// After the command loop: captures the echo of our last frames, flushes the capture,
    /// logs the counters, and turns the stop reason into the exit.
    fn shut_down(mut self, r: Result<(), StopReason>) -> anyhow::Result<ExitCode> {
        // Our last frames come back through the socket (own-frame echo): capture them too.
        let until = bus::monotonic_ns() + 20_000_000;
        while bus::monotonic_ns() < until && self.link.bus.wait_readable(Duration::from_millis(5))? {
            self.receive(bus::monotonic_ns())?;
        }
        self.link.flush_capture()?;
        let st = self.link.rx_stats();
        tracing::info!(
            transfers = st.transfers,
            rx_errors = st.errors(),
            refused = self.il.refused,
            clamped = self.il.clamped,
            tx_dropped = self.link.tx_dropped,
            unexpected = self.link.map.unexpected,
            foreign = self.foreign,
            "can-bridge done"
        );
        match r {
            Ok(()) => Ok(ExitCode::SUCCESS),
            Err(reason) => bail!(
                "can-bridge: interlock {reason:?} on {}: commands zeroed for {} s, bridge stopped",
                self.can.iface,
                self.can.zero_hold_s
            ),
        }
    }
}

/// A lockstep command sent and not yet answered by every ESC expected to.
struct Waiting {
    header: SampleHeader,
    seq: u64,
    /// The command's transfer ID, which esc-sim's end of answer names.
    tid: Option<u8>,
    clock: AnswerClock,
    expected: u32,
    got: u32,
    /// Said once that esc-sim is slow to answer.
    warned: bool,
}

/// The state of the command loop, from arming to the stop.
struct CommandLoop {
    lockstep: bool,
    /// Lockstep with `[can.esc_sim]`: esc-sim ends each answer, and that end (not a time-out)
    /// tells which ESCs gave no Status.
    sim_answers: bool,
    /// With `sim_answers`: the rotors the last answer had silent (named when the set grows).
    silent: u32,
    dt_cycle: f64,
    period: u64,
    next_send: u64,
    waiting: Option<Waiting>,
    last: Option<(SampleHeader, u64)>,
    last_send_ns: Option<u64>,
    latest: ([f64; MAX_ROTORS], bool),
    /// Real time: the rotors whose Status arrived since the last publish (their `fresh` bits).
    fresh_since_publish: u32,
    signalled: bool,
}

impl CommandLoop {
    fn new(lockstep: bool, sim_answers: bool, rate_hz: u32, command_rate_hz: f64) -> Self {
        CommandLoop {
            lockstep,
            sim_answers: lockstep && sim_answers,
            silent: 0,
            dt_cycle: 1.0 / f64::from(rate_hz),
            period: (1e9 / command_rate_hz) as u64,
            next_send: bus::monotonic_ns(),
            waiting: None,
            last: None,
            last_send_ns: None,
            latest: ([0.0; MAX_ROTORS], false),
            fresh_since_publish: 0,
            signalled: false,
        }
    }

    /// One pass at `now`: stop requests, new EscCommands, the Status received, the send at
    /// the command rate and the heartbeat. `Some` once the interlock has stopped the bridge:
    /// `Ok` at the end of the run or on a signal, the reason otherwise.
    fn iteration(
        &mut self,
        br: &mut Bridge<'_>,
        control: &bus::ControlChannel,
        commands: &bus::TopicSubscriber<EscCommand>,
        out: &bus::TopicPublisher<EscTelemetry>,
        now: u64,
    ) -> anyhow::Result<Option<Result<(), StopReason>>> {
        br.tracker.pass(now);
        if bus::stop_requested() && !self.signalled {
            self.signalled = true;
            br.il.trip(now, StopReason::Signal);
        }
        while let Some(c) = control.poll()? {
            if c.kind == control_kind::STOP {
                br.il.trip(now, StopReason::EndOfRun);
            }
        }
        while let Some(c) = commands.try_recv()? {
            self.on_command(br, out, &c, now)?;
        }
        commands.drain_wakeups()?;
        let got = br.receive(now)?;
        self.collect_answer(br, out, got, now)?;
        br.il.tick(now);
        self.send_at_rate(br, out, got, now)?;
        br.heartbeat_if_due(now);
        Ok(match br.il.state() {
            State::Stopped(StopReason::EndOfRun | StopReason::Signal) => Some(Ok(())),
            State::Stopped(reason) => Some(Err(reason)),
            _ => None,
        })
    }

    /// An EscCommand from the plant: into the interlock, and in lockstep onto the bus at once.
    fn on_command(
        &mut self,
        br: &mut Bridge<'_>,
        out: &bus::TopicPublisher<EscTelemetry>,
        c: &EscCommand,
        now: u64,
    ) -> anyhow::Result<()> {
        let n = br.n;
        let mut demand = [0.0; MAX_ROTORS];
        for i in 0..n {
            demand[i] = br.can.motors[i].thrust_to_command.eval(c.thrust_n[i]);
        }
        let dt = self.dt_cycle;
        let alive = br.tracker.all_nodes_alive(now);
        self.latest = (demand, c.armed != 0);
        if self.lockstep {
            br.il.command(now, &demand[..n], c.armed != 0, alive, dt);
        } else {
            br.il.command_received(now);
        }
        // Lockstep flies the last cycle like any other and ends the run once it is answered
        // (below): zeroing first would answer it with whatever the zero hold raced in.
        if c.header.is_final() && !self.lockstep {
            br.il.trip(now, StopReason::EndOfRun);
        }
        self.last = Some((c.header, c.seq));
        if self.lockstep {
            let tid = br.send_raw(now);
            if tid.is_none() && self.sim_answers {
                tracing::error!(
                    seq = c.seq,
                    "ESC command not sent on {}: esc-sim cannot answer it",
                    br.link.bus.iface()
                );
                br.il.trip(now, StopReason::FrameLost);
            }
            if let Some(w) = self.waiting.take() {
                // A new command before the old one was answered: answer it as it stands.
                let online = br.tracker.online_in_answer(w.got, now);
                br.publish(out, w.header, w.seq, w.got, online)?;
            }
            self.waiting = Some(Waiting {
                header: c.header,
                seq: c.seq,
                tid,
                clock: AnswerClock::new(now),
                expected: br.tracker.expected(now),
                got: 0,
                warned: false,
            });
        }
        Ok(())
    }

    /// Lockstep: publishes the telemetry of the waiting command (`got`: the rotors whose
    /// Status just arrived) once it is answered: see [`CommandLoop::sim_answer`] and
    /// [`timed_answer`].
    fn collect_answer(
        &mut self,
        br: &mut Bridge<'_>,
        out: &bus::TopicPublisher<EscTelemetry>,
        got: u32,
        now: u64,
    ) -> anyhow::Result<()> {
        let answers = std::mem::take(&mut br.answers);
        let Some(w) = self.waiting.as_mut() else { return Ok(()) };
        w.got |= got;
        let waited = w.clock.pass(now);
        let answer = if self.sim_answers {
            self.sim_answer(br, &answers, waited, now)
        } else {
            self.waiting.as_ref().and_then(|w| timed_answer(br, w, waited, now))
        };
        let Some((fresh, online)) = answer else { return Ok(()) };
        let Some(w) = self.waiting.take() else { return Ok(()) };
        br.publish(out, w.header, w.seq, fresh, online)?;
        if w.header.is_final() {
            br.il.trip(now, StopReason::EndOfRun);
        }
        Ok(())
    }

    /// With virtual ESCs: the answer is complete when esc-sim's end of it for this command has
    /// come (its Status frames come before it, from one socket, in order). An ESC whose Status
    /// did not come before it is silent: offline in this answer. No clock decides, so the
    /// answer is the same however the processes were scheduled; a stalled esc-sim is a hang of
    /// the run (the supervisor's hang bound), never a silent ESC. (fresh, online) when complete.
    fn sim_answer(
        &mut self,
        br: &mut Bridge<'_>,
        answers: &[EscSimAnswered],
        waited: u64,
        now: u64,
    ) -> Option<(u32, u32)> {
        let w = self.waiting.as_mut()?;
        let Some(a) = answers.iter().find(|a| Some(a.command_transfer_id) == w.tid) else {
            if waited > br.tracker.status_timeout_ns() && !w.warned {
                w.warned = true;
                let ms = waited / 1_000_000;
                tracing::warn!(
                    seq = w.seq,
                    "no answer from esc-sim after {ms} ms: waiting (lockstep has no Status time-out)"
                );
            }
            return None;
        };
        let a = Answer::judge(br.can.motors.iter().map(|m| m.esc_index), a.answered, w.got);
        if a.lost != 0 {
            let lost = format!("{:#b}", a.lost);
            tracing::error!(
                seq = w.seq,
                lost,
                "ESC Status lost on {}: esc-sim sent it, the bridge never got it",
                br.link.bus.iface()
            );
            br.il.trip(now, StopReason::FrameLost);
        }
        if a.silent & !self.silent != 0 {
            let missing = format!("{:#b}", a.silent);
            tracing::warn!(missing, seq = w.seq, "ESC Status missing from esc-sim's answer: rotors offline");
        }
        self.silent = a.silent;
        Some((a.fresh, a.fresh))
    }
}

/// Without virtual ESCs: the answer is complete once every expected ESC has answered, or after
/// `status_timeout_s` of the bridge's running time (`waited`), the missing ones then silent.
fn timed_answer(br: &mut Bridge<'_>, w: &Waiting, waited: u64, now: u64) -> Option<(u32, u32)> {
    let missing = w.expected & !w.got;
    if missing != 0 && waited <= br.tracker.status_timeout_ns() {
        return None;
    }
    if missing != 0 {
        tracing::warn!(missing = format!("{missing:#b}"), "ESC Status timeout: rotors offline");
        br.tracker.mark_silent(missing);
    }
    Some((w.got, br.tracker.online_in_answer(w.got, now)))
}

impl CommandLoop {
    /// At the command rate: real time sends the latest command (and publishes the telemetry
    /// with it); lockstep sends on each command and here only keeps the zero hold going.
    fn send_at_rate(
        &mut self,
        br: &mut Bridge<'_>,
        out: &bus::TopicPublisher<EscTelemetry>,
        got: u32,
        now: u64,
    ) -> anyhow::Result<()> {
        self.fresh_since_publish |= got;
        if now < self.next_send {
            return Ok(());
        }
        let holding = matches!(br.il.state(), State::ZeroHold { .. });
        if br.il.sending() && (!self.lockstep || holding) {
            if !self.lockstep {
                let dt = self.last_send_ns.map_or(0.0, |t| now.saturating_sub(t) as f64 * 1e-9);
                let alive = br.tracker.all_nodes_alive(now);
                br.il.update(now, &self.latest.0[..br.n], self.latest.1, alive, dt);
            }
            self.last_send_ns = Some(now);
            br.send_raw(now);
            if let (false, Some((h, seq))) = (self.lockstep, self.last) {
                let fresh = self.fresh_since_publish;
                br.publish(out, h, seq, fresh, br.tracker.online_in_answer(fresh, now))?;
                self.fresh_since_publish = 0;
            }
        }
        self.next_send = self.next_send.saturating_add(self.period).max(now);
        Ok(())
    }

    /// Sleeps until a frame or a command arrives, or the next deadline (at most 20 ms).
    fn wait(&self, br: &Bridge<'_>, commands: &bus::TopicSubscriber<EscCommand>) -> anyhow::Result<()> {
        let mut deadline = br.next_heartbeat_ns.min(self.next_send);
        if let Some(w) = &self.waiting {
            deadline = deadline.min(w.clock.deadline(br.tracker.status_timeout_ns()) + 1);
        }
        let wait = Duration::from_nanos(deadline.saturating_sub(bus::monotonic_ns()).min(MAX_PASS_NS));
        wait_any(&[br.link.bus.as_fd(), commands.wakeup_fd()], wait)?;
        Ok(())
    }
}
