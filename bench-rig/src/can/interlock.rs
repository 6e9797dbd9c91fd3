//! The bridge's safety interlocks as plain state: arming, command clamp, ramp limit, the
//! zero-then-stop sequence and the ESC online/offline tracking. No I/O here: the bridge feeds
//! in times (CLOCK_MONOTONIC ns) and events, and sends what this says.

use hil_harness::MAX_ROTORS;
use hil_harness::wire::bridge_state;

use crate::can::link::StatusPeriod;

/// Why the bridge zeroes its commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The plant's last command (HEADER_FINAL) or the orchestrator's STOP.
    EndOfRun,
    /// SIGINT or SIGTERM (the orchestrator sends SIGTERM when any role dies).
    Signal,
    /// No EscCommand for `command_timeout` while armed: the plant or the run is gone.
    PeerLost,
    /// Commands went out but no ESC answered for `telemetry_timeout`.
    TelemetryTimeout,
    /// The controller cleared `armed`.
    Disarm,
    /// A `bench esc-test` cut-off (over-current, telemetry loss, ...) or its dead-man.
    CutOff,
    /// Lockstep with virtual ESCs: a command could not be sent, or a Status esc-sim says it
    /// sent never came. The run could not repeat itself past it.
    FrameLost,
}

impl StopReason {
    /// Latched reasons need a new bridge to arm again; a disarm can be re-armed.
    pub fn latches(self) -> bool {
        !matches!(self, StopReason::Disarm)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum State {
    /// Zero commands; waiting for an arm request with every ESC online.
    Disarmed,
    Armed,
    /// Zero commands until `until_ns`, then `Disarmed` or `Stopped`.
    ZeroHold {
        until_ns: u64,
        reason: StopReason,
    },
    /// Nothing is sent any more.
    Stopped(StopReason),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InterlockConfig {
    /// Largest command, fraction of full scale (0, 1].
    pub max_command: f64,
    /// Largest command change per second, fraction of full scale.
    pub ramp_per_s: f64,
    pub zero_hold_ns: u64,
    pub command_timeout_ns: u64,
    pub telemetry_timeout_ns: u64,
    /// Zero commands while the ESCs are told armed, before the first other one.
    pub arm_hold_ns: u64,
}

/// Arming state machine, clamp and ramp limiter for `n` rotors.
#[derive(Debug, Clone)]
pub struct Interlock {
    cfg: InterlockConfig,
    state: State,
    n: usize,
    output: [f64; MAX_ROTORS],
    /// The arm request must drop before a disarmed bridge arms again.
    armed_seen_low: bool,
    /// Since when the ESCs are told armed (ArmingStatus, SafetyState); `None`: disarmed.
    esc_armed_since: Option<u64>,
    last_command_ns: Option<u64>,
    /// Send time of the oldest command that no ESC has answered yet.
    unanswered_since_ns: Option<u64>,
    /// Non-zero commands asked for while not armed (refused).
    pub refused: u64,
    /// Commands cut by the clamp.
    pub clamped: u64,
    /// The configured one, or longer (see [`Interlock::telemetry_timeout_at_least`]).
    telemetry_timeout_ns: u64,
}

impl Interlock {
    pub fn new(cfg: InterlockConfig, n: usize) -> Self {
        Interlock {
            cfg,
            state: State::Disarmed,
            n: n.min(MAX_ROTORS),
            output: [0.0; MAX_ROTORS],
            armed_seen_low: true,
            esc_armed_since: None,
            last_command_ns: None,
            unanswered_since_ns: None,
            refused: 0,
            clamped: 0,
            telemetry_timeout_ns: cfg.telemetry_timeout_ns,
        }
    }

    pub fn state(&self) -> State {
        self.state
    }

    pub fn state_code(&self) -> u32 {
        match self.state {
            State::Disarmed => bridge_state::DISARMED,
            State::Armed => bridge_state::ARMED,
            State::ZeroHold { .. } => bridge_state::ZERO_HOLD,
            State::Stopped(_) => bridge_state::STOPPED,
        }
    }

    /// Tells the ESCs armed ahead of the controller's arm, so that the arm hold is over when
    /// the first command comes (the bridge does it before the run starts).
    pub fn prearm(&mut self, now: u64) {
        if self.state == State::Disarmed && self.armed_seen_low {
            self.esc_armed_since.get_or_insert(now);
        }
    }

    /// Whether the ESCs are to be told armed: from the (pre-)arm on, until any trip.
    pub fn esc_armed(&self) -> bool {
        self.esc_armed_since.is_some() && matches!(self.state, State::Disarmed | State::Armed)
    }

    /// Whether the ESCs have been told armed at zero throttle for the arm hold.
    pub fn arm_hold_done(&self, now: u64) -> bool {
        self.esc_armed_since.is_some_and(|t| now >= t.saturating_add(self.cfg.arm_hold_ns))
    }

    /// Whether anything should go on the bus (zeros count).
    pub fn sending(&self) -> bool {
        !matches!(self.state, State::Stopped(_))
    }

    /// Commands to send now, fractions of full scale.
    pub fn output(&self) -> &[f64] {
        &self.output[..self.n]
    }

    /// A command from the controller at `now`: `demand` are fractions of full scale (any
    /// value, NaN included), `arm` the controller's request, `all_online` whether every ESC
    /// is alive, `dt_s` the time the ramp may use. Returns the commands to send.
    pub fn command(&mut self, now: u64, demand: &[f64], arm: bool, all_online: bool, dt_s: f64) -> &[f64] {
        self.command_received(now);
        self.update(now, demand, arm, all_online, dt_s)
    }

    /// An EscCommand arrived (feeds the peer-loss timeout).
    pub fn command_received(&mut self, now: u64) {
        self.last_command_ns = Some(now);
    }

    /// As [`Interlock::command`], without counting as a new command (real time: the bridge
    /// re-sends the latest demand at its own rate).
    pub fn update(&mut self, now: u64, demand: &[f64], arm: bool, all_online: bool, dt_s: f64) -> &[f64] {
        self.tick(now);
        match self.state {
            State::Disarmed => {
                if !arm {
                    self.armed_seen_low = true;
                } else if self.armed_seen_low && all_online {
                    self.state = State::Armed;
                    self.esc_armed_since.get_or_insert(now);
                }
            }
            State::Armed if !arm => self.trip(now, StopReason::Disarm),
            _ => {}
        }
        if self.state != State::Armed {
            self.refused += u64::from(demand.iter().any(|d| *d != 0.0));
            self.output = [0.0; MAX_ROTORS];
            return self.output();
        }
        if !self.arm_hold_done(now) {
            self.output = [0.0; MAX_ROTORS];
            return self.output();
        }
        let step = (self.cfg.ramp_per_s * dt_s.max(0.0)).max(0.0);
        for i in 0..self.n {
            let d = demand.get(i).copied().unwrap_or(0.0);
            let d = if d.is_finite() { d } else { 0.0 };
            let target = d.clamp(0.0, self.cfg.max_command);
            self.clamped += u64::from(target != d);
            let cur = self.output[i];
            self.output[i] = cur + (target - cur).clamp(-step, step);
        }
        self.output()
    }

    /// Zero everything now; after the hold, stop (or disarm, for a disarm).
    pub fn trip(&mut self, now: u64, reason: StopReason) {
        self.output = [0.0; MAX_ROTORS];
        self.esc_armed_since = None;
        match self.state {
            State::Stopped(_) => {}
            // A latching reason overrides a disarm in progress, never the other way round.
            State::ZeroHold { until_ns, reason: old } if old.latches() || !reason.latches() => {
                self.state = State::ZeroHold { until_ns, reason: old };
            }
            _ => self.state = State::ZeroHold { until_ns: now.saturating_add(self.cfg.zero_hold_ns), reason },
        }
        if reason == StopReason::Disarm {
            self.armed_seen_low = false;
        }
    }

    /// Time passes: ends a zero hold, checks the command and telemetry timeouts.
    pub fn tick(&mut self, now: u64) {
        if let State::ZeroHold { until_ns, reason } = self.state
            && now >= until_ns
        {
            self.state = if reason.latches() { State::Stopped(reason) } else { State::Disarmed };
        }
        if self.state == State::Armed {
            if self.last_command_ns.is_some_and(|t| now.saturating_sub(t) > self.cfg.command_timeout_ns) {
                self.trip(now, StopReason::PeerLost);
            } else if self.unanswered_since_ns.is_some_and(|t| now.saturating_sub(t) > self.telemetry_timeout_ns) {
                self.trip(now, StopReason::TelemetryTimeout);
            }
        }
    }

    /// Raises the telemetry time-out to `ns` if it is shorter (ESCs whose Status period is
    /// longer than the configured time-out; never below the configured one).
    pub fn telemetry_timeout_at_least(&mut self, ns: u64) {
        self.telemetry_timeout_ns = self.cfg.telemetry_timeout_ns.max(ns);
    }

    /// A RawCommand went out at `now`.
    pub fn sent(&mut self, now: u64) {
        self.unanswered_since_ns.get_or_insert(now);
    }

    /// Some ESC's Status arrived.
    pub fn answered(&mut self) {
        self.unanswered_since_ns = None;
    }
}

/// Full-scale fraction → RawCommand value (0..=8191).
pub fn raw_command(fraction: f64) -> i16 {
    (fraction.clamp(0.0, 1.0) * 8191.0).round() as i16
}

/// Which ESC nodes are alive (NodeStatus within `node_timeout`) and which have a recent
/// Status (within `status_timeout`).
#[derive(Debug, Clone)]
pub struct EscTracker {
    n: usize,
    node_timeout_ns: u64,
    status_timeout_ns: u64,
    /// Real time: each ESC's observed Status period; its online time-out follows it.
    periods: [StatusPeriod; MAX_ROTORS],
    last_node_status: [Option<u64>; MAX_ROTORS],
    last_status: [Option<u64>; MAX_ROTORS],
    /// Gave no Status within the timeout when it was waited for: not waited for again until
    /// it reports.
    silent: u32,
    /// Lockstep: the ages above count the bridge's running time, not the wall clock.
    pass: Option<PassTime>,
}

/// The bridge's running time: the wall clock with a gap between two passes counted at most
/// [`MAX_PASS_NS`] plus 5 ms (as [`AnswerClock`] counts a wait). In lockstep a NodeStatus
/// 3 s old by the wall clock, after a frozen VM, says nothing about a node that answers
/// every command, and judged so it would mark healthy ESCs offline in some runs only.
#[derive(Debug, Clone, Copy)]
struct PassTime {
    last_ns: u64,
    t_ns: u64,
}

impl EscTracker {
    pub fn new(n: usize, node_timeout_ns: u64, status_timeout_ns: u64) -> Self {
        EscTracker {
            n: n.min(MAX_ROTORS),
            node_timeout_ns,
            status_timeout_ns,
            periods: [StatusPeriod::default(); MAX_ROTORS],
            last_node_status: [None; MAX_ROTORS],
            last_status: [None; MAX_ROTORS],
            silent: 0,
            pass: None,
        }
    }

    /// Lockstep: ages count the bridge's running time (see [`PassTime`]) from the first
    /// [`EscTracker::pass`] on; call it once a pass.
    pub fn count_running_time(&mut self) {
        self.pass = Some(PassTime { last_ns: 0, t_ns: 0 });
    }

    /// A pass of the bridge at wall time `now` (lockstep only; no-op otherwise).
    pub fn pass(&mut self, now: u64) {
        if let Some(p) = &mut self.pass {
            p.t_ns =
                if p.last_ns == 0 { now } else { p.t_ns + now.saturating_sub(p.last_ns).min(AnswerClock::MAX_STEP_NS) };
            p.last_ns = p.last_ns.max(now);
        }
    }

    /// `now` on the tracker's clock: the wall clock, or in lockstep the last pass's time.
    fn t(&self, now: u64) -> u64 {
        self.pass.filter(|p| p.last_ns != 0).map_or(now, |p| p.t_ns)
    }

    fn all(&self) -> u32 {
        (1u32 << self.n) - 1
    }

    pub fn node_status(&mut self, rotor: usize, now: u64) {
        if rotor < self.n {
            self.last_node_status[rotor] = Some(self.t(now));
        }
    }

    /// A Status of `rotor` at `now`; `running`: it was commanded above zero (its period is
    /// kept apart from the idle one).
    pub fn status(&mut self, rotor: usize, now: u64, running: bool) {
        if rotor < self.n {
            self.periods[rotor].status(now, running);
            self.last_status[rotor] = Some(self.t(now));
            self.silent &= !(1 << rotor);
        }
    }

    fn fresh(t: Option<u64>, now: u64, timeout: u64) -> bool {
        t.is_some_and(|t| now.saturating_sub(t) <= timeout)
    }

    /// Rotors whose node sent NodeStatus within the node timeout.
    pub fn nodes_alive(&self, now: u64) -> u32 {
        let now = self.t(now);
        (0..self.n)
            .filter(|&i| Self::fresh(self.last_node_status[i], now, self.node_timeout_ns))
            .fold(0, |m, i| m | 1 << i)
    }

    pub fn all_nodes_alive(&self, now: u64) -> bool {
        self.nodes_alive(now) == self.all()
    }

    /// Rotors online: node alive, and a Status within the status timeout.
    pub fn online(&self, now: u64) -> u32 {
        let t = self.t(now);
        let status = (0..self.n)
            .filter(|&i| Self::fresh(self.last_status[i], t, self.status_timeout_of(i)))
            .fold(0, |m, i| m | 1 << i);
        self.nodes_alive(now) & status
    }

    /// Rotors online in the answer to a command: those whose Status answered it (`fresh`),
    /// plus those within the status timeout that were not waited for in vain; node alive in
    /// both cases. A lockstep answer goes out after a timed-out wait, when every Status is
    /// ≈ status_timeout old: judged by the wall clock alone, the ESCs that did answer would
    /// read offline in some runs and online in others.
    pub fn online_in_answer(&self, fresh: u32, now: u64) -> u32 {
        self.nodes_alive(now) & (fresh | (self.online(now) & !self.silent))
    }

    /// The rotors a command sent now should get a Status back from.
    pub fn expected(&self, now: u64) -> u32 {
        self.nodes_alive(now) & !self.silent
    }

    /// A wait for `missing` timed out: stop waiting for them until they report again.
    pub fn mark_silent(&mut self, missing: u32) {
        self.silent |= missing & self.all();
    }

    /// Rotor i's status time-out: in real time three of its observed Status periods if that
    /// is longer (a 10-Hz ESC); in lockstep the configured one (each command is answered).
    fn status_timeout_of(&self, i: usize) -> u64 {
        match self.pass {
            Some(_) => self.status_timeout_ns,
            None => self.periods[i].timeout(self.status_timeout_ns, true),
        }
    }

    /// Rotor i's observed Status periods.
    pub fn period(&self, i: usize) -> &StatusPeriod {
        &self.periods[i]
    }

    pub fn status_timeout_ns(&self) -> u64 {
        self.status_timeout_ns
    }
}

/// esc-sim's answer to one lockstep command (`bench.EscSimAnswered`) against the Status that
/// came before it: what the ESCs sent decides, never how long it took.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Answer {
    /// Rotors whose Status came: the online ones in the answer.
    pub fresh: u32,
    /// Rotors esc-sim says gave no Status: silent ESCs, offline.
    pub silent: u32,
    /// Rotors esc-sim says answered whose Status never came: a frame lost on the bus.
    pub lost: u32,
}

impl Answer {
    /// `esc_index`: rotor j's ESC index, in rotor order; `answered`: esc-sim's bit per ESC
    /// index; `got`: a bit per rotor whose Status came.
    pub fn judge(esc_index: impl IntoIterator<Item = u8>, answered: u32, got: u32) -> Self {
        let (mut all, mut said) = (0u32, 0u32);
        for (j, e) in esc_index.into_iter().enumerate().take(MAX_ROTORS) {
            all |= 1 << j;
            if answered.checked_shr(u32::from(e)).is_some_and(|a| a & 1 != 0) {
                said |= 1 << j;
            }
        }
        Answer { fresh: got & all, silent: all & !got & !said, lost: said & !got }
    }
}

/// The longest a bridge pass sleeps (its wait is capped at this).
pub const MAX_PASS_NS: u64 = 20_000_000;

/// How long a lockstep command has waited for its Status, as the bridge saw it: a gap between
/// two passes counts at most [`MAX_PASS_NS`] plus 5 ms. A longer gap means the bridge itself
/// did not run (a frozen VM, a one-CPU guest busy elsewhere), and the ESCs may not have run
/// either: counted as wall time, it would mark a healthy ESC silent in some runs and not in
/// others, and lockstep would no longer repeat itself.
#[derive(Debug, Clone, Copy)]
pub struct AnswerClock {
    last_ns: u64,
    waited_ns: u64,
}

impl AnswerClock {
    const MAX_STEP_NS: u64 = MAX_PASS_NS + 5_000_000;

    pub fn new(sent_ns: u64) -> Self {
        AnswerClock { last_ns: sent_ns, waited_ns: 0 }
    }

    /// A pass at `now`: the waited time so far.
    pub fn pass(&mut self, now: u64) -> u64 {
        self.waited_ns += now.saturating_sub(self.last_ns).min(Self::MAX_STEP_NS);
        self.last_ns = self.last_ns.max(now);
        self.waited_ns
    }

    /// When the wait reaches `timeout_ns` if the bridge runs on time from the last pass.
    pub fn deadline(&self, timeout_ns: u64) -> u64 {
        self.last_ns.saturating_add(timeout_ns.saturating_sub(self.waited_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_frozen_bridge_does_not_count_the_freeze_as_waiting() {
        let mut c = AnswerClock::new(1000 * MS);
        assert_eq!(c.pass(1010 * MS), 10 * MS);
        assert_eq!(c.deadline(300 * MS), 1300 * MS);
        // The whole guest stood still for 400 ms: 25 ms of it count.
        assert_eq!(c.pass(1410 * MS), 35 * MS);
        assert_eq!(c.deadline(300 * MS), 1675 * MS);
        // A silent ESC, the bridge waking every 20 ms: the timeout passes after its length.
        let mut t = 1410 * MS;
        while c.pass(t) <= 300 * MS {
            t += MAX_PASS_NS;
        }
        assert_eq!(t, 1690 * MS);
        // A clock that goes back (it does not: CLOCK_MONOTONIC) adds nothing.
        assert_eq!(c.pass(t - MS), c.pass(t));
    }

    #[test]
    fn lockstep_liveness_does_not_count_a_frozen_bridge() {
        let (mut wall, mut lock) = (EscTracker::new(2, 3000 * MS, 100 * MS), EscTracker::new(2, 3000 * MS, 100 * MS));
        lock.count_running_time();
        for t in [&mut wall, &mut lock] {
            t.pass(1000 * MS);
            t.node_status(0, 1000 * MS);
            t.node_status(1, 1000 * MS);
            t.status(0, 1000 * MS, true);
            t.status(1, 1000 * MS, true);
        }
        // The whole guest stood still for 4 s, then a pass: 25 ms of it count in lockstep.
        for t in [&mut wall, &mut lock] {
            t.pass(5000 * MS);
        }
        assert_eq!(wall.nodes_alive(5000 * MS), 0, "by the wall clock every NodeStatus is 4 s old");
        assert_eq!(lock.expected(5000 * MS), 0b11);
        assert_eq!(lock.online(5000 * MS), 0b11);
        // Running on without a NodeStatus from node 1: offline after 3 s of passes.
        let mut now = 5000 * MS;
        while now < 8100 * MS {
            now += 20 * MS;
            lock.pass(now);
            lock.node_status(0, now);
        }
        assert_eq!(lock.nodes_alive(now), 0b01);
    }

    #[test]
    fn esc_that_answered_stays_online_after_a_timed_out_wait_for_another() {
        let mut t = EscTracker::new(3, 3000 * MS, 100 * MS);
        for i in 0..3 {
            t.node_status(i, 0);
        }
        // Command at 1000 ms: rotors 0 and 2 answer at once, rotor 1 never does.
        t.status(0, 1000 * MS + 200_000, true);
        t.status(2, 1000 * MS + 300_000, true);
        let now = 1000 * MS + 100 * MS + 400_000; // the wait for rotor 1 timed out
        t.mark_silent(0b010);
        assert_eq!(t.online(now), 0, "by the wall clock alone every Status is too old");
        assert_eq!(t.online_in_answer(0b101, now), 0b101);
        // A rotor that answers again is online again.
        t.status(1, now + MS, true);
        assert_eq!(t.online_in_answer(0b111, now + MS), 0b111);
    }

    #[test]
    fn in_real_time_an_esc_is_online_for_three_of_its_status_periods() {
        let (mut rt, mut lock) = (EscTracker::new(1, 3000 * MS, 100 * MS), EscTracker::new(1, 3000 * MS, 100 * MS));
        lock.count_running_time();
        for t in [&mut rt, &mut lock] {
            for k in 0..5 {
                t.pass(k * 100 * MS);
                t.node_status(0, k * 100 * MS);
                t.status(0, k * 100 * MS, true);
            }
        }
        // 10 Hz: 150 ms after the last Status a real-time ESC is online, gone after 300 ms.
        assert_eq!(rt.online(550 * MS), 1);
        assert_eq!(rt.online(701 * MS), 0);
        // Lockstep keeps the configured time-out (the answer to each command is waited for).
        for k in 1..=8 {
            lock.pass(400 * MS + k * 20 * MS);
        }
        assert_eq!(lock.online(560 * MS), 0);
    }

    fn cfg() -> InterlockConfig {
        InterlockConfig {
            max_command: 0.8,
            ramp_per_s: 10.0,
            zero_hold_ns: 500 * MS,
            command_timeout_ns: 200 * MS,
            telemetry_timeout_ns: 100 * MS,
            arm_hold_ns: 0,
        }
    }

    #[test]
    fn escs_are_told_armed_at_zero_throttle_for_the_hold_and_disarmed_by_any_trip() {
        let mut il = Interlock::new(InterlockConfig { arm_hold_ns: 300 * MS, ..cfg() }, 1);
        assert!(!il.esc_armed());
        assert_eq!(il.command(0, &[0.5], true, true, 1.0), [0.0], "held at zero");
        assert!(il.esc_armed() && !il.arm_hold_done(299 * MS));
        assert_eq!(il.command(299 * MS, &[0.5], true, true, 1.0), [0.0]);
        assert_eq!(il.command(300 * MS, &[0.5], true, true, 1.0), [0.5]);
        il.trip(310 * MS, StopReason::Signal);
        assert!(!il.esc_armed(), "disarmed with the zero hold");
        // A pre-arm before the controller's arm: the hold is over when the first command comes.
        let mut il = Interlock::new(InterlockConfig { arm_hold_ns: 300 * MS, ..cfg() }, 1);
        il.prearm(0);
        assert!(il.esc_armed() && il.state() == State::Disarmed);
        assert_eq!(il.command(300 * MS, &[0.5], true, true, 1.0), [0.5]);
        // A disarm tells the ESCs so, and the next arm holds again.
        il.command(310 * MS, &[0.0], false, true, 1.0);
        il.tick(900 * MS);
        assert_eq!(il.state(), State::Disarmed);
        assert!(!il.esc_armed());
        il.command(901 * MS, &[0.0], false, true, 1.0);
        assert_eq!(il.command(902 * MS, &[0.5], true, true, 1.0), [0.0]);
        assert!(il.esc_armed());
    }

    #[test]
    fn no_non_zero_command_before_an_explicit_arm() {
        let mut il = Interlock::new(cfg(), 2);
        assert_eq!(il.command(0, &[0.5, 0.5], false, true, 1.0), [0.0, 0.0]);
        assert_eq!(il.refused, 1);
        // Arm asked for but an ESC is offline: still zero.
        assert_eq!(il.command(MS, &[0.5, 0.5], true, false, 1.0), [0.0, 0.0]);
        assert_eq!(il.state(), State::Disarmed);
        assert_eq!(il.command(2 * MS, &[0.5, 0.5], true, true, 1.0), [0.5, 0.5]);
        assert_eq!(il.state(), State::Armed);
    }

    #[test]
    fn clamp_limits_every_command() {
        let mut il = Interlock::new(cfg(), 3);
        let out = il.command(0, &[1.0, -0.3, f64::NAN], true, true, 1.0).to_vec();
        assert_eq!(out, [0.8, 0.0, 0.0]);
        assert_eq!(il.clamped, 2, "too high and negative both count");
        assert_eq!(raw_command(out[0]), 6553);
        assert_eq!(raw_command(2.0), 8191);
        assert_eq!(raw_command(-1.0), 0);
    }

    #[test]
    fn ramp_limits_the_change_per_second_both_ways() {
        let mut il = Interlock::new(cfg(), 1);
        // 10 /s over 10 ms: at most 0.1 per step.
        let step = |il: &mut Interlock, t: u64, d: f64| il.command(t * MS, &[d], true, true, 0.01)[0];
        assert!((step(&mut il, 0, 0.8) - 0.1).abs() < 1e-12);
        assert!((step(&mut il, 10, 0.8) - 0.2).abs() < 1e-12);
        assert!((step(&mut il, 20, 0.25) - 0.25).abs() < 1e-12);
        assert!((step(&mut il, 30, 0.0) - 0.15).abs() < 1e-12);
    }

    #[test]
    fn end_of_run_and_signal_zero_then_stop() {
        for reason in [StopReason::EndOfRun, StopReason::Signal] {
            let mut il = Interlock::new(cfg(), 2);
            il.command(0, &[0.5, 0.5], true, true, 1.0);
            il.trip(10 * MS, reason);
            assert_eq!(il.output(), [0.0, 0.0]);
            assert!(il.sending());
            il.tick(509 * MS);
            assert!(matches!(il.state(), State::ZeroHold { .. }));
            // A command during the hold stays zero.
            assert_eq!(il.command(400 * MS, &[0.5, 0.5], true, true, 1.0), [0.0, 0.0]);
            il.tick(510 * MS);
            assert_eq!(il.state(), State::Stopped(reason));
            assert!(!il.sending());
            assert_eq!(il.command(600 * MS, &[0.5, 0.5], true, true, 1.0), [0.0, 0.0], "latched");
        }
    }

    #[test]
    fn peer_loss_trips_after_the_command_timeout() {
        let mut il = Interlock::new(cfg(), 1);
        il.command(0, &[0.5], true, true, 1.0);
        il.tick(200 * MS);
        assert_eq!(il.state(), State::Armed);
        il.tick(201 * MS);
        assert!(matches!(il.state(), State::ZeroHold { reason: StopReason::PeerLost, .. }));
        assert_eq!(il.output(), [0.0]);
    }

    #[test]
    fn telemetry_timeout_trips_when_commands_go_unanswered() {
        let mut il = Interlock::new(cfg(), 1);
        il.command(0, &[0.5], true, true, 1.0);
        il.sent(0);
        il.answered();
        il.command(50 * MS, &[0.5], true, true, 1.0);
        il.sent(50 * MS);
        il.command(100 * MS, &[0.5], true, true, 1.0);
        il.sent(100 * MS);
        il.tick(150 * MS);
        assert_eq!(il.state(), State::Armed, "100 ms since the first unanswered command");
        il.command(151 * MS, &[0.5], true, true, 1.0);
        assert!(matches!(il.state(), State::ZeroHold { reason: StopReason::TelemetryTimeout, .. }));
    }

    #[test]
    fn disarm_zeroes_then_can_be_re_armed() {
        let mut il = Interlock::new(cfg(), 1);
        il.command(0, &[0.5], true, true, 1.0);
        assert_eq!(il.command(MS, &[0.5], false, true, 1.0), [0.0]);
        il.tick(600 * MS);
        assert_eq!(il.state(), State::Disarmed);
        // Still asking to arm from before: not enough, the request must drop first.
        assert_eq!(il.command(601 * MS, &[0.5], true, true, 1.0), [0.0]);
        il.command(602 * MS, &[0.0], false, true, 1.0);
        assert_eq!(il.command(603 * MS, &[0.5], true, true, 1.0), [0.5]);
    }

    #[test]
    fn a_latching_trip_overrides_a_disarm_in_progress() {
        let mut il = Interlock::new(cfg(), 1);
        il.command(0, &[0.5], true, true, 1.0);
        il.trip(MS, StopReason::Disarm);
        il.trip(2 * MS, StopReason::Signal);
        il.trip(3 * MS, StopReason::Disarm);
        il.tick(2000 * MS);
        assert_eq!(il.state(), State::Stopped(StopReason::Signal));
    }

    #[test]
    fn an_answer_is_judged_by_what_came_before_its_end() {
        // Rotors 1..=3 on ESC indices 2, 0, 5; esc-sim: ESCs 0 and 5 answered, 2 is silent.
        let idx = [2, 0, 5];
        let a = Answer::judge(idx, 0b10_0001, 0b110);
        assert_eq!(a, Answer { fresh: 0b110, silent: 0b001, lost: 0 });
        // ESC 5's Status never came although esc-sim sent it: lost, not silent.
        assert_eq!(Answer::judge(idx, 0b10_0001, 0b010), Answer { fresh: 0b010, silent: 0b001, lost: 0b100 });
        // Every one answered; an index beyond 31 bits is no panic.
        assert_eq!(Answer::judge(idx, 0b10_0101, 0b111), Answer { fresh: 0b111, silent: 0, lost: 0 });
        assert_eq!(Answer::judge([40], u32::MAX, 0), Answer { fresh: 0, silent: 1, lost: 0 });
    }

    #[test]
    fn tracker_online_offline() {
        let mut t = EscTracker::new(2, 3000 * MS, 100 * MS);
        assert_eq!(t.nodes_alive(0), 0);
        t.node_status(0, 0);
        t.node_status(1, 0);
        assert!(t.all_nodes_alive(MS));
        assert_eq!(t.online(MS), 0, "no Status yet");
        t.status(0, MS, true);
        t.status(1, MS, true);
        assert_eq!(t.online(2 * MS), 0b11);
        assert_eq!(t.online(102 * MS), 0, "Status timeout");
        assert_eq!(t.nodes_alive(3001 * MS), 0, "NodeStatus timeout (3 s)");
        t.mark_silent(0b10);
        assert_eq!(t.expected(MS), 0b01);
        t.status(1, 5 * MS, true);
        assert_eq!(t.expected(5 * MS), 0b11);
    }
}
