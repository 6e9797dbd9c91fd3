//! The test loop on the bus: the plan's command through the bridge's interlock (arming, clamp,
//! ramp limit, zero hold) to RawCommand at the command rate, every ESC Status checked against
//! the cut-offs the moment it arrives, and a candump capture of the bus.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use anyhow::bail;
use hil_harness::MAX_ROTORS;
use hil_harness::bus::monotonic_ns;
use hil_harness::config::can::{CanConfig, CanMotor};

use crate::can::bridge::{CAPTURE_FILE, interlock_config, node_status};
use crate::can::esc_test::outputs::Outputs;
use crate::can::esc_test::profile::{CutOffs, Plan};
use crate::can::esc_test::report::BusNotes;
use crate::can::interlock::{EscTracker, Interlock, State, StopReason, raw_command};
use crate::can::link::{EscLink, Heard};
use crate::can::node::dna::Dna;

/// One ESC Status of a tested ESC, as the test saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// s since the test started.
    pub t: f64,
    /// Index among the tested ESCs.
    pub j: usize,
    pub esc: u8,
    /// The command in effect (after the interlock), fraction of full scale.
    pub command: f64,
    pub rpm: f64,
    pub voltage: f64,
    pub current: f64,
    pub temperature_k: f64,
    /// Kernel receive time of the frame that completed the Status, ns since the epoch.
    pub wall_ns: u64,
}

/// A cut-off that fired: what, where, the value against its limit.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CutOff {
    pub name: &'static str,
    pub esc: Option<u8>,
    pub value: f64,
    pub limit: f64,
    pub unit: &'static str,
    pub t_s: f64,
    /// The Status frame that fired it (kernel receive time, ns since the epoch); none for the
    /// timeouts.
    pub trigger_wall_ns: Option<u64>,
}

impl std::fmt::Display for CutOff {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let esc = self.esc.map_or(String::new(), |e| format!("ESC {e}: "));
        write!(
            f,
            "cut-off {}: {esc}{:.3} {} against the limit {} {} at t = {:.3} s",
            self.name, self.value, self.unit, self.limit, self.unit, self.t_s
        )
    }
}

/// How the test ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Ending {
    Completed,
    CutOff(CutOff),
    /// SIGINT or SIGTERM.
    Signal,
}

/// Per tested ESC: what the cut-offs remember between Status messages.
#[derive(Debug, Clone, Copy, Default)]
struct Watch {
    last_status_ns: u64,
    /// Since when |RPM − expected| has been beyond the band, s.
    out_of_band_since: Option<f64>,
    /// Readings the ESC sent as NaN (bit per cut-off), each warned of once.
    not_reported: u8,
}

/// A reading against its limit: `Some(true)` beyond it (a NaN limit counts as beyond),
/// `None` when the ESC does not report the reading (NaN).
fn beyond(reading: f64, over: bool, limit: f64) -> Option<bool> {
    if reading.is_nan() {
        return None;
    }
    Some(limit.is_nan() || if over { reading > limit } else { reading < limit })
}

fn check(c: &CutOffs, m: &CanMotor, max_rpm: f64, s: &Sample, w: &mut Watch) -> Option<CutOff> {
    let fire = |name, value, limit, unit| {
        Some(CutOff { name, esc: Some(s.esc), value, limit, unit, t_s: s.t, trigger_wall_ns: Some(s.wall_ns) })
    };
    let temp_c = s.temperature_k - 273.15;
    let limits = [
        ("over-current", "current", s.current, true, c.max_current_a, "A", c.require_current),
        ("over-temperature", "temperature", temp_c, true, c.max_temperature_c, "°C", c.require_temperature),
        ("under-voltage", "voltage", s.voltage, false, c.min_voltage_v, "V", c.require_voltage),
    ];
    for (k, (name, field, value, over, limit, unit, required)) in limits.into_iter().enumerate() {
        match beyond(value, over, limit) {
            Some(true) => return fire(name, value, limit, unit),
            Some(false) => {}
            None if required => return fire(name, value, limit, "(not reported; the profile requires it)"),
            None => {
                if w.not_reported & (1 << k) == 0 {
                    w.not_reported |= 1 << k;
                    eprintln!("esc-test: ESC {}: {field} not reported (NaN): its {name} cut-off is off", s.esc);
                }
            }
        }
    }
    let err = (s.rpm - m.rpm_for_command(s.command)).abs();
    if beyond(err, true, c.rpm_band * max_rpm) != Some(false) {
        let since = *w.out_of_band_since.get_or_insert(s.t);
        if s.t - since > c.rpm_band_s {
            return fire("rpm-not-following", err, c.rpm_band * max_rpm, "rpm off the expected");
        }
    } else {
        w.out_of_band_since = None;
    }
    None
}

/// Flags the loop polls: a signal, and the dead-man's last line.
#[derive(Debug, Clone)]
pub struct Controls {
    pub stop: Arc<AtomicBool>,
    /// CLOCK_MONOTONIC of the dead-man's last line; `None`: no dead-man.
    pub deadman: Option<Arc<AtomicU64>>,
}

pub const DEADMAN_TIMEOUT_NS: u64 = 1_000_000_000;

/// What the test loop carries from one pass to the next.
struct Pass {
    /// Command period, ns.
    period: u64,
    next_tick: u64,
    last_tick: Option<u64>,
    ending: Option<Ending>,
}

#[derive(Debug)]
pub struct Driver<'a> {
    can: &'a CanConfig,
    /// The tested ESCs' motors, in `--esc` order.
    motors: Vec<CanMotor>,
    link: EscLink,
    il: Interlock,
    tracker: EscTracker,
    raw_len: usize,
    watch: Vec<Watch>,
    start_ns: u64,
    heartbeat_ns: u64,
    /// The ESCs' time over wall time (a SITL's `--speedup`): every time-out and the plan's
    /// clock run at it.
    speed: f64,
    /// A RawCommand other than zero went out and the interlock has not yet stopped.
    live: bool,
}

impl<'a> Driver<'a> {
    pub fn open(
        can: &'a CanConfig,
        escs: &[u8],
        out: &std::path::Path,
        dna: Option<Dna>,
        speed: f64,
    ) -> anyhow::Result<Self> {
        let motors: Vec<CanMotor> =
            escs.iter().filter_map(|e| can.rotor_of_esc(*e).map(|i| can.motors[i].clone())).collect();
        let link = EscLink::open(can, &motors, Some((&out.join(CAPTURE_FILE), true)), dna)?;
        let n = motors.len();
        let now = monotonic_ns();
        let ns = |s: f64| (s / speed * 1e9) as u64;
        let mut il_cfg = interlock_config(can);
        (il_cfg.zero_hold_ns, il_cfg.command_timeout_ns) = (ns(can.zero_hold_s), ns(can.command_timeout_s));
        (il_cfg.telemetry_timeout_ns, il_cfg.arm_hold_ns) = (ns(can.telemetry_timeout_s), ns(can.arm_hold_s));
        il_cfg.ramp_per_s = can.ramp_per_s * speed;
        Ok(Driver {
            can,
            link,
            il: Interlock::new(il_cfg, n),
            tracker: EscTracker::new(n, ns(can.node_timeout_s), ns(can.status_timeout_s)),
            raw_len: can.motors.iter().map(|m| usize::from(m.esc_index) + 1).max().unwrap_or(0),
            watch: vec![Watch { last_status_ns: now, ..Watch::default() }; n],
            motors,
            start_ns: now,
            heartbeat_ns: now,
            speed,
            live: false,
        })
    }

    pub fn motors(&self) -> &[CanMotor] {
        &self.motors
    }

    /// What the bus side counted and found, for the summary.
    pub fn notes(&self) -> BusNotes {
        BusNotes {
            tx_dropped: self.link.tx_dropped,
            unexpected_status: self.link.map.unexpected,
            esc_nodes: (0..self.motors.len()).map(|j| (self.motors[j].esc_index, self.link.map.node_of(j))).collect(),
            esc_speed: self.speed,
        }
    }

    /// The ESCs' time since the test started, s.
    fn t(&self, now: u64) -> f64 {
        now.saturating_sub(self.start_ns) as f64 * 1e-9 * self.speed
    }

    /// Wall ns for `s` seconds of the ESCs' time.
    fn esc_ns(&self, s: f64) -> u64 {
        (s / self.speed * 1e9) as u64
    }

    /// Zero for every ESC of the table, the tested ones at the interlock's output; the
    /// arming broadcasts with it.
    fn send_raw(&mut self, now: u64) {
        self.live = self.il.output().iter().any(|c| raw_command(*c) != 0);
        self.link.arming(now, self.il.esc_armed());
        if self.link.send_command(self.can.command, &self.motors, self.il.output(), self.raw_len).is_none() {
            return;
        }
        self.il.sent(now);
    }

    fn heartbeat_if_due(&mut self, now: u64) {
        if now >= self.heartbeat_ns {
            self.heartbeat_ns += 1_000_000_000;
            self.link.heartbeat(node_status(&self.il, now - self.start_ns));
        }
    }

    /// Drains the socket into the capture; calls `on_status` for each tested ESC's Status.
    fn receive(
        &mut self,
        now: u64,
        mut on_status: impl FnMut(&mut Self, usize, dronecan::EscStatus, u64),
    ) -> anyhow::Result<()> {
        while let Some(h) = self.link.hear()? {
            match h {
                Heard::Node { slots } => {
                    for j in (0..self.motors.len()).filter(|j| slots & (1 << j) != 0) {
                        self.tracker.node_status(j, now);
                    }
                }
                Heard::Status { j, status, wall_ns } => {
                    let running = self.il.output().get(j).is_some_and(|c| *c > 0.0);
                    self.tracker.status(j, now, running);
                    self.il.answered();
                    self.watch[j].last_status_ns = now;
                    let slowest =
                        (0..self.motors.len()).map(|k| self.tracker.period(k).timeout(0, running)).max().unwrap_or(0);
                    self.il.telemetry_timeout_at_least(slowest);
                    on_status(self, j, status, wall_ns);
                }
                Heard::ForeignCommand { node } => {
                    bail!(
                        "another node ({node}) sends ESC commands on {}: two masters on one bus",
                        self.link.bus.iface()
                    )
                }
                // esc-sim's lockstep ends of answers: esc-test runs in real time.
                Heard::Answered(_) | Heard::Other => {}
            }
        }
        Ok(())
    }

    /// Until every tested ESC has a node and that node has sent NodeStatus (false: a stop
    /// came first).
    pub fn wait_for_escs(&mut self, controls: &Controls) -> anyhow::Result<bool> {
        let deadline = self.start_ns + self.esc_ns(self.can.ready_timeout_s);
        loop {
            let now = monotonic_ns();
            self.receive(now, |_, _, _, _| {})?;
            if self.tracker.all_nodes_alive(now) {
                return Ok(true);
            }
            if controls.stop.load(Ordering::Relaxed) {
                return Ok(false);
            }
            self.heartbeat_if_due(now);
            if now > deadline {
                bail!("{}", self.not_ready(now));
            }
            self.link.bus.wait_readable(Duration::from_millis(20))?;
        }
    }

    /// Why the ESCs are not ready: which have no node, which node is silent, what was heard.
    fn not_ready(&self, now: u64) -> String {
        let alive = self.tracker.nodes_alive(now);
        let missing: Vec<String> = (0..self.motors.len())
            .filter(|j| alive & (1 << j) == 0)
            .map(|j| match self.link.map.node_of(j) {
                Some(n) => format!("ESC {} (node {n}: no NodeStatus)", self.motors[j].esc_index),
                None => match self.motors[j].unique_id {
                    Some(u) => format!("ESC {} (no node with unique ID {u} sent its Status)", self.motors[j].esc_index),
                    None => format!("ESC {} (no Status with this esc_index)", self.motors[j].esc_index),
                },
            })
            .collect();
        let heard: Vec<String> = self
            .link
            .sv
            .nodes
            .iter()
            .map(|(id, n)| match n.esc_index {
                Some(e) => format!("node {id} (ESC {e})"),
                None => format!("node {id}"),
            })
            .collect();
        let heard = if heard.is_empty() { "no node".to_string() } else { heard.join(", ") };
        format!(
            "not ready on {} within {} s: {}; heard {heard} (check wiring, power, bitrate, ESC indices and node IDs; `bench can nodes` lists the nodes)",
            self.can.iface,
            self.can.ready_timeout_s,
            missing.join(", ")
        )
    }

    /// Tells the ESCs armed at zero throttle for the arm hold (ESCs that arm only so), then
    /// the plan may start. The hold is counted on the wall clock at `--esc-speed` and on each
    /// ESC's own NodeStatus uptime (a SITL slower than its `--speedup` holds longer). False: a
    /// stop came first.
    pub fn arm(&mut self, controls: &Controls) -> anyhow::Result<bool> {
        let n = self.motors.len();
        let period = (1e9 / self.can.command_rate_hz) as u64;
        // Uptime ticks in whole seconds: one more than the hold guarantees all of it.
        let need_s = self.can.arm_hold_s.ceil() as u32 + u32::from(self.can.arm_hold_s > 0.0);
        let mut start: Vec<Option<u32>> = (0..n).map(|j| self.uptime(j)).collect();
        let mut next_send = monotonic_ns();
        loop {
            let now = monotonic_ns();
            self.il.prearm(now);
            let mut esc_time_ok = true;
            for (j, s) in start.iter_mut().enumerate() {
                let u = self.uptime(j);
                if let (Some(u0), Some(u)) = (*s, u) {
                    // An uptime that fell: it rebooted, and counts again.
                    esc_time_ok &= u >= u0 && u - u0 >= need_s;
                    if u < u0 {
                        *s = Some(u);
                    }
                } else {
                    *s = s.or(u);
                }
            }
            if self.il.arm_hold_done(now) && esc_time_ok {
                return Ok(true);
            }
            if controls.stop.load(Ordering::Relaxed) {
                self.il.trip(now, StopReason::Signal);
                self.send_raw(now);
                return Ok(false);
            }
            self.receive(now, |_, _, _, _| {})?;
            if now >= next_send {
                let alive = self.tracker.all_nodes_alive(now);
                self.il.update(now, &[0.0; MAX_ROTORS][..n], false, alive, 0.0);
                self.send_raw(now);
                next_send = (next_send + period).max(now);
            }
            self.heartbeat_if_due(now);
            self.link
                .bus
                .wait_readable(Duration::from_nanos(next_send.saturating_sub(monotonic_ns()).min(20_000_000)))?;
        }
    }

    /// The uptime ESC j's node last reported, s.
    fn uptime(&self, j: usize) -> Option<u32> {
        let node = self.link.map.node_of(j)?;
        self.link.node_uptime(node)
    }

    /// Runs the plan to its end, a cut-off or a signal; every ending goes through the zero
    /// hold. Each Status goes to `out` as it arrives.
    pub fn run(
        &mut self,
        plan: &Plan,
        cut: &CutOffs,
        rate_hz: f64,
        controls: &Controls,
        out: &mut Outputs,
    ) -> anyhow::Result<Ending> {
        let r = self.run_inner(plan, cut, rate_hz, controls, out);
        if r.is_err() {
            self.emergency_zero();
        }
        r
    }

    fn run_inner(
        &mut self,
        plan: &Plan,
        cut: &CutOffs,
        rate_hz: f64,
        controls: &Controls,
        out: &mut Outputs,
    ) -> anyhow::Result<Ending> {
        self.start_ns = monotonic_ns();
        out.start(self.start_ns);
        for w in &mut self.watch {
            (w.last_status_ns, w.out_of_band_since) = (self.start_ns, None);
        }
        let mut p = Pass { period: (1e9 / rate_hz) as u64, next_tick: self.start_ns, last_tick: None, ending: None };
        loop {
            let now = monotonic_ns();
            let t = self.t(now);
            if p.ending.is_none() && controls.stop.load(Ordering::Relaxed) {
                self.il.trip(now, StopReason::Signal);
                p.ending = Some(Ending::Signal);
            }
            out.poll()?;
            if let Some(c) = self.receive_checked(now, cut, p.ending.is_none(), out)? {
                p.ending = Some(Ending::CutOff(c));
            }
            // The timeouts on every pass (the wait below ends at their deadlines), and zero
            // at once when one fires.
            if p.ending.is_none() {
                p.ending = self.timeouts(now, t, cut, controls);
                if p.ending.is_some() {
                    self.send_raw(now);
                }
            }
            if now >= p.next_tick && self.tick(now, t, plan, &mut p, out)?.is_break() {
                break;
            }
            if p.ending.is_some() {
                out.freeze();
            }
            self.heartbeat_if_due(now);
            self.wait_for_next(&p, cut, controls)?;
        }
        // Our last frames come back through the socket: capture them too.
        let until = monotonic_ns() + 20_000_000;
        while monotonic_ns() < until && self.link.bus.wait_readable(Duration::from_millis(5))? {
            self.receive(monotonic_ns(), |_, _, _, _| {})?;
        }
        self.link.flush_capture()?;
        Ok(p.ending.unwrap_or(Ending::Completed))
    }

    /// Drains the bus; each Status goes to `out` and, while `checking`, through the cut-offs.
    /// Returns the cut-off that fired (the ESCs are zeroed by then).
    fn receive_checked(
        &mut self,
        now: u64,
        cut: &CutOffs,
        checking: bool,
        out: &mut Outputs,
    ) -> anyhow::Result<Option<CutOff>> {
        let mut fired: Option<CutOff> = None;
        let max_rpm = self.can.max_rpm;
        self.receive(now, |d, j, s, wall_ns| {
            let sample = Sample {
                t: d.t(monotonic_ns()),
                j,
                esc: s.esc_index,
                command: d.il.output().get(j).copied().unwrap_or(0.0),
                rpm: f64::from(s.rpm),
                voltage: f64::from(s.voltage),
                current: f64::from(s.current),
                temperature_k: f64::from(s.temperature),
                wall_ns,
            };
            if checking && fired.is_none() {
                fired = check(cut, &d.motors[j], max_rpm, &sample, &mut d.watch[j]);
                if fired.is_some() {
                    // Zero at once, not at the next tick.
                    let now = monotonic_ns();
                    d.il.trip(now, StopReason::CutOff);
                    d.send_raw(now);
                }
            }
            out.sample(&sample);
            if fired.is_some() {
                out.freeze();
            }
        })?;
        out.check()?;
        Ok(fired)
    }

    /// A command tick: the plan's command (or its end) through the interlock and onto the
    /// bus. `Break` once the interlock has stopped.
    fn tick(
        &mut self,
        now: u64,
        t: f64,
        plan: &Plan,
        p: &mut Pass,
        out: &mut Outputs,
    ) -> anyhow::Result<ControlFlow<()>> {
        let n = self.motors.len();
        let mut demand = [0.0; MAX_ROTORS];
        if p.ending.is_none() {
            match plan.command_at(t) {
                Some(c) => demand[..n].fill(c),
                None => {
                    self.il.trip(now, StopReason::EndOfRun);
                    p.ending = Some(Ending::Completed);
                }
            }
        }
        let dt = p.last_tick.map_or(0.0, |l| now.saturating_sub(l) as f64 * 1e-9 * self.speed);
        p.last_tick = Some(now);
        let alive = self.tracker.all_nodes_alive(now);
        self.il.command(now, &demand[..n], p.ending.is_none(), alive, dt);
        // The interlock's own telemetry timeout (no tested ESC answers at all).
        if p.ending.is_none()
            && let State::ZeroHold { reason: StopReason::TelemetryTimeout, .. } = self.il.state()
        {
            p.ending = Some(Ending::CutOff(CutOff {
                name: "telemetry-loss",
                esc: None,
                value: self.can.telemetry_timeout_s,
                limit: self.can.telemetry_timeout_s,
                unit: "s without any Status (interlock)",
                t_s: t,
                trigger_wall_ns: None,
            }));
        }
        if let State::Stopped(_) = self.il.state() {
            return Ok(ControlFlow::Break(()));
        }
        self.send_raw(now);
        out.command(t, self.il.output())?;
        p.next_tick = p.next_tick.saturating_add(p.period).max(now);
        Ok(ControlFlow::Continue(()))
    }

    /// Waits for a frame, the next tick, or (while running) the first timeout's deadline.
    fn wait_for_next(&self, p: &Pass, cut: &CutOffs, controls: &Controls) -> anyhow::Result<()> {
        let mut deadline = p.next_tick;
        if p.ending.is_none() {
            for j in 0..self.watch.len() {
                deadline = deadline.min(self.watch[j].last_status_ns + self.loss_ns(j, cut) + 1);
            }
            if let Some(d) = &controls.deadman {
                deadline = deadline.min(d.load(Ordering::Relaxed) + DEADMAN_TIMEOUT_NS + 1);
            }
        }
        let wait = deadline.saturating_sub(monotonic_ns()).min(20_000_000);
        self.link.bus.wait_readable(Duration::from_nanos(wait))?;
        Ok(())
    }

    /// ESC j's telemetry-loss time-out, wall ns: three of its Status periods in the state it
    /// is in, never below the profile's.
    fn loss_ns(&self, j: usize, cut: &CutOffs) -> u64 {
        let running = self.il.output().get(j).is_some_and(|c| *c > 0.0);
        self.tracker.period(j).timeout(self.esc_ns(cut.telemetry_loss_s), running)
    }

    /// The cut-offs that are timeouts: telemetry loss per ESC, the dead-man.
    fn timeouts(&mut self, now: u64, t: f64, cut: &CutOffs, controls: &Controls) -> Option<Ending> {
        for j in 0..self.watch.len() {
            let silent = now.saturating_sub(self.watch[j].last_status_ns);
            let loss_ns = self.loss_ns(j, cut);
            if silent > loss_ns {
                let c = CutOff {
                    name: "telemetry-loss",
                    esc: Some(self.motors[j].esc_index),
                    value: silent as f64 * 1e-9 * self.speed,
                    limit: loss_ns as f64 * 1e-9 * self.speed,
                    unit: "s without Status",
                    t_s: t,
                    trigger_wall_ns: None,
                };
                self.il.trip(now, StopReason::CutOff);
                return Some(Ending::CutOff(c));
            }
        }
        if let Some(d) = &controls.deadman {
            let since = now.saturating_sub(d.load(Ordering::Relaxed));
            if since > DEADMAN_TIMEOUT_NS {
                self.il.trip(now, StopReason::CutOff);
                return Some(Ending::CutOff(CutOff {
                    name: "deadman",
                    esc: None,
                    value: since as f64 * 1e-9,
                    limit: DEADMAN_TIMEOUT_NS as f64 * 1e-9,
                    unit: "s without a dead-man line",
                    t_s: t,
                    trigger_wall_ns: None,
                }));
            }
        }
        None
    }

    /// After an error: zeros for the zero hold, whatever else fails.
    fn emergency_zero(&mut self) {
        let now = monotonic_ns();
        self.il.trip(now, StopReason::CutOff);
        let until = now + self.esc_ns(self.can.zero_hold_s);
        let period = Duration::from_nanos((1e9 / self.can.command_rate_hz) as u64);
        while monotonic_ns() < until {
            self.send_raw(monotonic_ns());
            std::thread::sleep(period);
        }
        self.live = false;
        let _ = self.link.flush_capture();
    }
}

impl Drop for Driver<'_> {
    /// A panic or an early return while commands were live: one last zero.
    fn drop(&mut self) {
        if self.live {
            self.il.trip(monotonic_ns(), StopReason::CutOff);
            self.send_raw(monotonic_ns());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hil_harness::config::can::Curve;

    fn motor() -> CanMotor {
        let rpm_to_thrust = Curve::sampled(10_000.0, 21, |r| 6.0 * (r / 10_000.0).powi(2));
        let thrust_to_command =
            Curve::try_from(rpm_to_thrust.points().iter().map(|p| [p[1], p[0] / 10_000.0]).collect::<Vec<_>>())
                .expect("curve");
        let subjects = hil_harness::config::can::DriveSubjects::planned(1200, 0).expect("plan");
        CanMotor {
            esc_index: 0,
            node_id: 20,
            node_pinned: false,
            unique_id: None,
            subjects,
            thrust_to_command,
            rpm_to_thrust,
        }
    }

    fn sample(t: f64, command: f64, rpm: f64) -> Sample {
        Sample { t, j: 0, esc: 0, command, rpm, voltage: 16.0, current: 5.0, temperature_k: 300.0, wall_ns: 7 }
    }

    #[test]
    fn expected_rpm_goes_through_both_curves() {
        assert!((motor().rpm_for_command(0.5) - 5000.0).abs() < 1.0);
    }

    #[test]
    fn limits_fire_on_the_sample_and_nan_counts_as_beyond() {
        let c = CutOffs::default();
        let mut w = Watch::default();
        assert_eq!(check(&c, &motor(), 10_000.0, &sample(1.0, 0.5, 5000.0), &mut w), None);
        let hot = Sample { current: 41.0, ..sample(1.0, 0.5, 5000.0) };
        let f = check(&c, &motor(), 10_000.0, &hot, &mut w).expect("fires");
        assert_eq!((f.name, f.value, f.limit, f.trigger_wall_ns), ("over-current", 41.0, 40.0, Some(7)));
        // Not reported: that cut-off is off (warned of once), unless the profile requires it.
        let nan = Sample { voltage: f64::NAN, temperature_k: f64::NAN, ..sample(1.0, 0.5, 5000.0) };
        assert_eq!(check(&c, &motor(), 10_000.0, &nan, &mut w), None);
        assert_eq!(w.not_reported, 0b110);
        let strict = CutOffs { require_temperature: true, ..CutOffs::default() };
        assert_eq!(check(&strict, &motor(), 10_000.0, &nan, &mut w).expect("fires").name, "over-temperature");
        let t = Sample { temperature_k: 273.15 + 91.0, ..sample(1.0, 0.5, 5000.0) };
        assert_eq!(check(&c, &motor(), 10_000.0, &t, &mut w).expect("fires").name, "over-temperature");
    }

    #[test]
    fn rpm_must_stay_off_the_band_longer_than_its_time() {
        let c = CutOffs { rpm_band: 0.1, rpm_band_s: 0.2, ..CutOffs::default() };
        let mut w = Watch::default();
        let m = motor();
        // 3000 RPM off from 0.1 s on; back in the band at 0.25 s resets the clock.
        assert_eq!(check(&c, &m, 10_000.0, &sample(0.1, 0.5, 2000.0), &mut w), None);
        assert_eq!(check(&c, &m, 10_000.0, &sample(0.25, 0.5, 5000.0), &mut w), None);
        assert_eq!(check(&c, &m, 10_000.0, &sample(0.3, 0.5, 2000.0), &mut w), None);
        assert_eq!(check(&c, &m, 10_000.0, &sample(0.5, 0.5, 2000.0), &mut w), None);
        let f = check(&c, &m, 10_000.0, &sample(0.51, 0.5, 2000.0), &mut w).expect("fires after 0.2 s");
        assert_eq!(f.name, "rpm-not-following");
        assert!((f.value - 3000.0).abs() < 1.0);
    }
}
