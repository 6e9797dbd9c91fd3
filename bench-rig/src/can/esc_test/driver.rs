//! The test loop on the bus: the plan's command through the bridge's interlock (arming, clamp,
//! ramp limit, zero hold) to RawCommand at the command rate, every ESC Status checked against
//! the cut-offs the moment it arrives, and a candump capture of the bus.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use anyhow::{Context, bail};
use hil_harness::MAX_ROTORS;
use hil_harness::bus::monotonic_ns;
use hil_harness::config::can::{CanConfig, CanMotor};

use crate::can::bridge::{
    CAPTURE_FILE, PRIO_COMMAND, PRIO_HEARTBEAT, interlock_config, node_status, raw_command_for, send_message,
};
use crate::can::esc_test::outputs::Outputs;
use crate::can::esc_test::profile::{CutOffs, Plan};
use crate::can::interlock::{EscTracker, Interlock, State, StopReason, raw_command};
use crate::can::io::{BusFrame, CanBus, Capture};
use dronecan::{self, Message, Receiver, Transmitter};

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
}

/// The RPM a command should give: through the rotor's curves (command → thrust → RPM).
pub fn expected_rpm(m: &CanMotor, command: f64) -> f64 {
    m.rpm_to_thrust.inverse(m.thrust_to_command.inverse(command))
}

/// `a > b`, and a NaN reading counts as beyond any limit.
fn above(a: f64, b: f64) -> bool {
    a.is_nan() || b.is_nan() || a > b
}

fn check(c: &CutOffs, m: &CanMotor, max_rpm: f64, s: &Sample, w: &mut Watch) -> Option<CutOff> {
    let fire = |name, value, limit, unit| {
        Some(CutOff { name, esc: Some(s.esc), value, limit, unit, t_s: s.t, trigger_wall_ns: Some(s.wall_ns) })
    };
    let temp_c = s.temperature_k - 273.15;
    if above(s.current, c.max_current_a) {
        return fire("over-current", s.current, c.max_current_a, "A");
    }
    if above(temp_c, c.max_temperature_c) {
        return fire("over-temperature", temp_c, c.max_temperature_c, "°C");
    }
    if above(c.min_voltage_v, s.voltage) {
        return fire("under-voltage", s.voltage, c.min_voltage_v, "V");
    }
    let err = (s.rpm - expected_rpm(m, s.command)).abs();
    if above(err, c.rpm_band * max_rpm) {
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
    bus: CanBus,
    capture: Capture,
    tx: Transmitter,
    rx: Receiver,
    il: Interlock,
    tracker: EscTracker,
    raw_len: usize,
    watch: Vec<Watch>,
    start_ns: u64,
    heartbeat_ns: u64,
    pub tx_dropped: u64,
    /// A RawCommand other than zero went out and the interlock has not yet stopped.
    live: bool,
}

impl<'a> Driver<'a> {
    pub fn open(can: &'a CanConfig, escs: &[u8], out: &std::path::Path) -> anyhow::Result<Self> {
        let bus = CanBus::open(&can.iface, true)?;
        let p = out.join(CAPTURE_FILE);
        let capture = Capture::create(&p, &can.iface).with_context(|| format!("creating {}", p.display()))?;
        let motors: Vec<CanMotor> =
            escs.iter().filter_map(|e| can.rotor_of_esc(*e).map(|i| can.motors[i].clone())).collect();
        let n = motors.len();
        let now = monotonic_ns();
        Ok(Driver {
            can,
            bus,
            capture,
            tx: Transmitter::new(),
            rx: Receiver::new(dronecan::DEFAULT_TRANSFER_TIMEOUT_NS),
            il: Interlock::new(interlock_config(can), n),
            tracker: EscTracker::new(n, (can.node_timeout_s * 1e9) as u64, (can.status_timeout_s * 1e9) as u64),
            raw_len: can.motors.iter().map(|m| usize::from(m.esc_index) + 1).max().unwrap_or(0),
            watch: vec![Watch { last_status_ns: now, out_of_band_since: None }; n],
            motors,
            start_ns: now,
            heartbeat_ns: now,
            tx_dropped: 0,
            live: false,
        })
    }

    pub fn motors(&self) -> &[CanMotor] {
        &self.motors
    }

    /// Zero for every ESC of the table, the tested ones at the interlock's output.
    fn send_raw(&mut self, now: u64) {
        self.live = self.il.output().iter().any(|c| raw_command(*c) != 0);
        let Some(m) = raw_command_for(&self.motors, self.il.output(), self.raw_len) else { return };
        self.tx_dropped += send_message(&self.bus, &mut self.tx, &m, PRIO_COMMAND, self.can.bridge_node_id);
        self.il.sent(now);
    }

    fn heartbeat_if_due(&mut self, now: u64) {
        if now >= self.heartbeat_ns {
            self.heartbeat_ns += 1_000_000_000;
            let m = node_status(&self.il, now - self.start_ns);
            self.tx_dropped += send_message(&self.bus, &mut self.tx, &m, PRIO_HEARTBEAT, self.can.bridge_node_id);
        }
    }

    /// Drains the socket into the capture; calls `on_status` for each tested ESC's Status.
    fn receive(
        &mut self,
        now: u64,
        mut on_status: impl FnMut(&mut Self, usize, dronecan::EscStatus, u64),
    ) -> anyhow::Result<()> {
        while let Some(r) = self.bus.recv()? {
            self.capture.write(&r).context("writing the bus capture")?;
            let BusFrame::Extended(f) = r.frame else { continue };
            if f.id() & 0x7F == u32::from(self.can.bridge_node_id) {
                continue;
            }
            let Ok(Some(t)) = self.rx.push(&f, r.wall_ns) else { continue };
            let node = t.id.source_node;
            match t.message {
                Message::NodeStatus(_) => {
                    for j in 0..self.motors.len() {
                        if self.motors[j].node_id == node {
                            self.tracker.node_status(j, now);
                        }
                    }
                }
                Message::EscStatus(s) => {
                    if let Some(j) = self.motors.iter().position(|m| m.esc_index == s.esc_index && m.node_id == node) {
                        self.tracker.status(j, now);
                        self.il.answered();
                        self.watch[j].last_status_ns = now;
                        on_status(self, j, s, r.wall_ns);
                    }
                }
                Message::RawCommand(_) | Message::RpmCommand(_) => {
                    bail!("another node ({node}) sends ESC commands on {}: two masters on one bus", self.bus.iface())
                }
                // Arming broadcasts of another node: not the ESCs' telemetry.
                Message::ArmingStatus(_) | Message::SafetyState(_) => {}
            }
        }
        Ok(())
    }

    /// Until every tested ESC's node has sent NodeStatus (false: a stop came first).
    pub fn wait_for_escs(&mut self, controls: &Controls) -> anyhow::Result<bool> {
        let deadline = self.start_ns + (self.can.ready_timeout_s * 1e9) as u64;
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
                let alive = self.tracker.nodes_alive(now);
                let missing: Vec<String> = self
                    .motors
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| alive & (1 << j) == 0)
                    .map(|(_, m)| format!("ESC {} (node {})", m.esc_index, m.node_id))
                    .collect();
                bail!(
                    "no NodeStatus on {} within {} s from {} (check wiring, power, bitrate and node IDs)",
                    self.can.iface,
                    self.can.ready_timeout_s,
                    missing.join(", ")
                );
            }
            self.bus.wait_readable(Duration::from_millis(20))?;
        }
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
            *w = Watch { last_status_ns: self.start_ns, out_of_band_since: None };
        }
        let mut p = Pass { period: (1e9 / rate_hz) as u64, next_tick: self.start_ns, last_tick: None, ending: None };
        loop {
            let now = monotonic_ns();
            let t = now.saturating_sub(self.start_ns) as f64 * 1e-9;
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
        while monotonic_ns() < until && self.bus.wait_readable(Duration::from_millis(5))? {
            self.receive(monotonic_ns(), |_, _, _, _| {})?;
        }
        self.capture.flush().context("writing the bus capture")?;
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
        let start = self.start_ns;
        let max_rpm = self.can.max_rpm;
        self.receive(now, |d, j, s, wall_ns| {
            let sample = Sample {
                t: monotonic_ns().saturating_sub(start) as f64 * 1e-9,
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
        let dt = p.last_tick.map_or(0.0, |l| now.saturating_sub(l) as f64 * 1e-9);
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
            let loss_ns = (cut.telemetry_loss_s * 1e9) as u64;
            for w in &self.watch {
                deadline = deadline.min(w.last_status_ns + loss_ns + 1);
            }
            if let Some(d) = &controls.deadman {
                deadline = deadline.min(d.load(Ordering::Relaxed) + DEADMAN_TIMEOUT_NS + 1);
            }
        }
        let wait = deadline.saturating_sub(monotonic_ns()).min(20_000_000);
        self.bus.wait_readable(Duration::from_nanos(wait))?;
        Ok(())
    }

    /// The cut-offs that are timeouts: telemetry loss per ESC, the dead-man.
    fn timeouts(&mut self, now: u64, t: f64, cut: &CutOffs, controls: &Controls) -> Option<Ending> {
        let loss_ns = (cut.telemetry_loss_s * 1e9) as u64;
        for (j, w) in self.watch.iter().enumerate() {
            let silent = now.saturating_sub(w.last_status_ns);
            if silent > loss_ns {
                let c = CutOff {
                    name: "telemetry-loss",
                    esc: Some(self.motors[j].esc_index),
                    value: silent as f64 * 1e-9,
                    limit: cut.telemetry_loss_s,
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
        let until = now + (self.can.zero_hold_s * 1e9) as u64;
        let period = Duration::from_nanos((1e9 / self.can.command_rate_hz) as u64);
        while monotonic_ns() < until {
            self.send_raw(monotonic_ns());
            std::thread::sleep(period);
        }
        self.live = false;
        let _ = self.capture.flush();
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
        CanMotor { esc_index: 0, node_id: 20, thrust_to_command, rpm_to_thrust }
    }

    fn sample(t: f64, command: f64, rpm: f64) -> Sample {
        Sample { t, j: 0, esc: 0, command, rpm, voltage: 16.0, current: 5.0, temperature_k: 300.0, wall_ns: 7 }
    }

    #[test]
    fn expected_rpm_goes_through_both_curves() {
        assert!((expected_rpm(&motor(), 0.5) - 5000.0).abs() < 1.0);
    }

    #[test]
    fn limits_fire_on_the_sample_and_nan_counts_as_beyond() {
        let c = CutOffs::default();
        let mut w = Watch::default();
        assert_eq!(check(&c, &motor(), 10_000.0, &sample(1.0, 0.5, 5000.0), &mut w), None);
        let hot = Sample { current: 41.0, ..sample(1.0, 0.5, 5000.0) };
        let f = check(&c, &motor(), 10_000.0, &hot, &mut w).expect("fires");
        assert_eq!((f.name, f.value, f.limit, f.trigger_wall_ns), ("over-current", 41.0, 40.0, Some(7)));
        let nan = Sample { voltage: f64::NAN, ..sample(1.0, 0.5, 5000.0) };
        assert_eq!(check(&c, &motor(), 10_000.0, &nan, &mut w).expect("fires").name, "under-voltage");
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
