//! What the console knows about the run, fed sample by sample from the live tap. No bus, no
//! terminal: the view draws it and the tests drive it with made-up samples.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::Instant;

use hdrhistogram::Histogram;
use hil_harness::MAX_ROTORS;
use hil_harness::config::scenario::{FaultKind, SensorChannel};
use hil_harness::wire::{EscTelemetry, FaultCommand, Mode, PlantSample, SafetyVerdict};

use crate::roles::Clock;

/// The run as the registry and its scenario describe it.
#[derive(Debug, Clone)]
pub struct RunInfo {
    pub run_id: String,
    pub scenario: String,
    /// The orchestrator: SIGINT to it stops the run like Ctrl-C.
    pub pid: u32,
    /// The run folder, absolute.
    pub out: PathBuf,
    pub n_rotors: usize,
    pub can: bool,
    pub clock: Option<Clock>,
    pub rate_hz: u32,
    pub cycles: u64,
    /// σ_th of M1, M2, M3.
    pub sigma_th: [f64; 3],
    /// K_i per rotor, N (the thrust bars' full scale).
    pub max_thrust_n: Vec<f64>,
}

impl RunInfo {
    pub fn duration_s(&self) -> f64 {
        self.cycles as f64 / f64::from(self.rate_hz.max(1))
    }
}

/// Who asked for a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// The scenario's timeline.
    Scenario,
    /// Another operator (`bench inject`, a Foxglove client).
    Operator,
    /// A key press in this console.
    Console,
}

#[derive(Debug, Clone, PartialEq)]
pub struct FaultEntry {
    pub cycle: u64,
    pub kind: FaultKind,
    pub origin: Origin,
}

/// One point of the strip charts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TracePoint {
    pub t_s: f64,
    pub altitude_m: f64,
    /// Roll, pitch, yaw, degrees.
    pub euler_deg: [f64; 3],
}

/// How the run stands, as far as the console can tell.
#[derive(Debug, Clone, PartialEq)]
pub enum Phase {
    Running,
    /// SIGINT sent; the orchestrator is zeroing the ESCs and closing the recording.
    Stopping,
    /// The run is over; its `summary.json` once it is written.
    Ended {
        summary: Option<serde_json::Value>,
        why: String,
    },
}

/// Monitor-path latency and lateness from the pairs the console received. Samples are put in
/// a ring by cycle, so a pair is judged when its second half arrives, in whichever order.
#[derive(Debug)]
pub struct Timing {
    slots: Vec<Slot>,
    hist: Histogram<u64>,
    /// Verdict k published after plant sample k + 1: the plant surely flew cycle k + 1
    /// without it (a lower bound of the plant's own count).
    pub late_verdicts: u64,
    /// Real time: plant sample k published more than one period after its slot (the slot's
    /// origin estimated from the earliest sample seen; again a lower bound).
    pub deadline_misses: u64,
    origin_ns: Option<i128>,
}

#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    cycle: u64,
    plant_ns: Option<u64>,
    verdict_ns: Option<u64>,
}

const SLOTS: usize = 4096;

impl Timing {
    fn new() -> Result<Self, hdrhistogram::CreationError> {
        Ok(Timing {
            slots: vec![Slot { cycle: u64::MAX, ..Default::default() }; SLOTS],
            // 1 ns to 60 s, 3 significant digits: the orchestrator's bounds.
            hist: Histogram::new_with_bounds(1, 60_000_000_000, 3)?,
            late_verdicts: 0,
            deadline_misses: 0,
            origin_ns: None,
        })
    }

    fn slot(&mut self, cycle: u64) -> &mut Slot {
        let s = &mut self.slots[(cycle % SLOTS as u64) as usize];
        if s.cycle != cycle {
            *s = Slot { cycle, plant_ns: None, verdict_ns: None };
        }
        s
    }

    fn peek(&self, cycle: u64) -> Option<Slot> {
        let s = self.slots[(cycle % SLOTS as u64) as usize];
        (s.cycle == cycle).then_some(s)
    }

    fn plant(&mut self, cycle: u64, pub_ns: u64, period_ns: Option<u64>) {
        self.slot(cycle).plant_ns = Some(pub_ns);
        if let Some(v) = self.peek(cycle).and_then(|s| s.verdict_ns) {
            self.pair(pub_ns, v);
        }
        if let Some(v) = cycle.checked_sub(1).and_then(|k| self.peek(k)).and_then(|s| s.verdict_ns) {
            self.late_verdicts += u64::from(v > pub_ns);
        }
        if let Some(p) = period_ns {
            let offset = i128::from(pub_ns) - i128::from(cycle) * i128::from(p);
            let origin = *self.origin_ns.get_or_insert(offset);
            self.origin_ns = Some(origin.min(offset));
            self.deadline_misses += u64::from(offset - origin > i128::from(p));
        }
    }

    fn verdict(&mut self, cycle: u64, pub_ns: u64) {
        self.slot(cycle).verdict_ns = Some(pub_ns);
        if let Some(p) = self.peek(cycle).and_then(|s| s.plant_ns) {
            self.pair(p, pub_ns);
        }
        if let Some(next) = self.peek(cycle.saturating_add(1)).and_then(|s| s.plant_ns) {
            self.late_verdicts += u64::from(pub_ns > next);
        }
    }

    fn pair(&mut self, plant_ns: u64, verdict_ns: u64) {
        self.hist.saturating_record(verdict_ns.saturating_sub(plant_ns).max(1));
    }

    /// (p50, p99, max) in µs and the number of pairs, or `None` before the first pair.
    pub fn latency_us(&self) -> Option<(f64, f64, f64, u64)> {
        let us = |ns: u64| ns as f64 / 1000.0;
        (!self.hist.is_empty()).then(|| {
            (
                us(self.hist.value_at_quantile(0.5)),
                us(self.hist.value_at_quantile(0.99)),
                us(self.hist.max()),
                self.hist.len(),
            )
        })
    }
}

/// Cycles per second of wall time over the last second or so.
#[derive(Debug, Default)]
struct RateMeter {
    marks: VecDeque<(Instant, u64)>,
}

impl RateMeter {
    fn mark(&mut self, now: Instant, cycle: u64) {
        if self.marks.back().is_none_or(|(t, _)| now.duration_since(*t).as_millis() >= 100) {
            self.marks.push_back((now, cycle));
        }
        while self.marks.len() > 2
            && self.marks.front().is_some_and(|(t, _)| now.duration_since(*t).as_secs_f64() > 2.0)
        {
            self.marks.pop_front();
        }
    }

    fn per_s(&self) -> Option<f64> {
        let ((t0, k0), (t1, k1)) = (self.marks.front()?, self.marks.back()?);
        let dt = t1.duration_since(*t0).as_secs_f64();
        (dt >= 0.3).then(|| k1.saturating_sub(*k0) as f64 / dt)
    }
}

/// Most fault log entries kept (the oldest go first).
const MAX_FAULTS: usize = 200;
/// Most mode switches kept.
const MAX_SWITCHES: usize = 100;
/// Points per strip chart window.
const TRACE_POINTS: f64 = 400.0;

#[derive(Debug)]
pub struct Model {
    pub info: RunInfo,
    /// Strip chart window, s.
    pub window_s: f64,
    pub plant: Option<PlantSample>,
    pub verdict: Option<SafetyVerdict>,
    pub esc: Option<EscTelemetry>,
    /// (t_s, from, to) of every mode change the verdicts showed.
    pub switches: VecDeque<(f64, Mode, Mode)>,
    mode: Option<Mode>,
    pub trace: VecDeque<TracePoint>,
    pub timing: Timing,
    rate: RateMeter,
    pub faults: VecDeque<FaultEntry>,
    /// Samples the console lost to overwriting, over all topics.
    pub lost: u64,
    pub received: u64,
    /// A final sample arrived: the chain is done.
    pub final_seen: bool,
    pub phase: Phase,
    pub attached: Instant,
}

impl Model {
    pub fn new(
        info: RunInfo,
        schedule: &[(u64, FaultKind)],
        window_s: f64,
    ) -> Result<Self, hdrhistogram::CreationError> {
        let faults =
            schedule.iter().map(|&(cycle, kind)| FaultEntry { cycle, kind, origin: Origin::Scenario }).collect();
        Ok(Model {
            info,
            window_s,
            plant: None,
            verdict: None,
            esc: None,
            switches: VecDeque::new(),
            mode: None,
            trace: VecDeque::new(),
            timing: Timing::new()?,
            rate: RateMeter::default(),
            faults,
            lost: 0,
            received: 0,
            final_seen: false,
            phase: Phase::Running,
            attached: Instant::now(),
        })
    }

    /// The plant's latest cycle, or 0 before the first sample.
    pub fn cycle(&self) -> u64 {
        self.plant.map_or(0, |p| p.header.cycle)
    }

    pub fn t_sim_s(&self) -> f64 {
        self.plant.map_or(0.0, |p| p.header.t_sim_ns as f64 * 1e-9)
    }

    pub fn mode(&self) -> Option<Mode> {
        self.mode
    }

    pub fn on_plant(&mut self, p: &PlantSample, now: Instant) {
        let period = match self.info.clock {
            Some(Clock::Realtime) => Some(1_000_000_000 / u64::from(self.info.rate_hz.max(1))),
            _ => None,
        };
        self.timing.plant(p.header.cycle, p.header.t_pub_ns, period);
        self.rate.mark(now, p.header.cycle);
        self.final_seen |= p.header.is_final();
        let t_s = p.header.t_sim_ns as f64 * 1e-9;
        if self.trace.back().is_none_or(|b| t_s - b.t_s >= self.window_s / TRACE_POINTS || t_s < b.t_s) {
            self.trace.push_back(TracePoint { t_s, altitude_m: -p.position_ned[2], euler_deg: euler_deg(&p.attitude) });
        }
        while self.trace.front().is_some_and(|f| f.t_s < t_s - self.window_s) {
            self.trace.pop_front();
        }
        // The mode flown, as the run summary counts switches (one cycle after the verdict).
        if let Some(m) = Mode::from_code(p.mode) {
            if let Some(from) = self.mode.filter(|&f| f != m) {
                if self.switches.len() == MAX_SWITCHES {
                    self.switches.pop_front();
                }
                self.switches.push_back((t_s, from, m));
            }
            self.mode = Some(m);
        }
        self.plant = Some(*p);
    }

    pub fn on_verdict(&mut self, v: &SafetyVerdict) {
        self.timing.verdict(v.header.cycle, v.header.t_pub_ns);
        self.final_seen |= v.header.is_final();
        self.verdict = Some(*v);
    }

    pub fn on_esc(&mut self, t: &EscTelemetry) {
        self.esc = Some(*t);
    }

    /// A fault the injector published: already known (the timeline, this console's echo)
    /// or another operator's. The end-of-timeline marker and malformed commands are skipped.
    pub fn on_fault(&mut self, f: &FaultCommand) {
        let Ok(kind) = f.to_kind(self.info.n_rotors) else { return };
        self.log_fault(f.header.cycle, kind, Origin::Operator);
    }

    /// This console's injection, confirmed by the injector at `cycle`.
    pub fn on_injected(&mut self, cycle: u64, kind: FaultKind) {
        self.log_fault(cycle, kind, Origin::Console);
    }

    fn log_fault(&mut self, cycle: u64, kind: FaultKind, origin: Origin) {
        let same = |e: &FaultEntry| e.cycle == cycle && same_command(&e.kind, &kind);
        if let Some(e) = self.faults.iter_mut().find(|e| same(e)) {
            // Our own echo may come after the live copy of it: it is ours, not another's.
            if origin == Origin::Console {
                e.origin = Origin::Console;
            }
            return;
        }
        if self.faults.len() == MAX_FAULTS {
            self.faults.pop_front();
        }
        // Kept in cycle order: a fault asked for a later time may be logged before others.
        let at = self.faults.iter().position(|e| e.cycle > cycle).unwrap_or(self.faults.len());
        self.faults.insert(at, FaultEntry { cycle, kind, origin });
    }

    pub fn lost_and_received(&mut self, lost: u64, received: u64) {
        (self.lost, self.received) = (lost, received);
    }

    /// Cycles per wall second, and that over the plant rate (the real-time factor).
    pub fn rate(&self) -> Option<(f64, f64)> {
        self.rate.per_s().map(|r| (r, r / f64::from(self.info.rate_hz.max(1))))
    }

    /// Rotor efficiencies as the faults applied so far (cycle ≤ now) leave them.
    pub fn efficiency(&self) -> [f64; MAX_ROTORS] {
        let mut eta = [1.0; MAX_ROTORS];
        let now = self.cycle();
        for e in self.faults.iter().filter(|e| e.cycle <= now) {
            if let FaultKind::Rotor { rotor, efficiency } = e.kind
                && (1..=MAX_ROTORS).contains(&rotor)
            {
                eta[rotor - 1] = efficiency;
            }
        }
        eta
    }

    /// The commands that undo every fault the console can set and that is applied or
    /// pending: rotors back to η = 1, payload detached, calm air, clean sensors, no external
    /// wrench. (A battery drain cannot be undone.)
    pub fn clearing_faults(&self) -> Vec<FaultKind> {
        let mut eta = [1.0; MAX_ROTORS];
        let (mut payload, mut wind, mut wrench) = (false, false, false);
        let mut sensors = [false; 4];
        for e in &self.faults {
            match e.kind {
                FaultKind::Rotor { rotor, efficiency } if (1..=MAX_ROTORS).contains(&rotor) => {
                    eta[rotor - 1] = efficiency;
                }
                FaultKind::Payload { attach, mass_kg, .. } => payload = attach && mass_kg > 0.0,
                FaultKind::Wind { velocity_mps, gust_mps, .. } => {
                    wind = gust_mps > 0.0 || velocity_mps.iter().any(|v| *v != 0.0);
                }
                FaultKind::Sensor { channel, bias, noise_scale } => {
                    sensors[channel.index()] = bias != 0.0 || noise_scale != 1.0;
                }
                FaultKind::Disturbance { force_n, torque_nm } => {
                    wrench = force_n.iter().chain(&torque_nm).any(|v| *v != 0.0);
                }
                _ => {}
            }
        }
        let mut out: Vec<FaultKind> = (0..self.info.n_rotors.min(MAX_ROTORS))
            .filter(|&i| eta[i] != 1.0)
            .map(|i| FaultKind::Rotor { rotor: i + 1, efficiency: 1.0 })
            .collect();
        if payload {
            out.push(FaultKind::Payload { mass_kg: 0.0, offset_m: [0.0; 3], attach: false });
        }
        if wind {
            out.push(FaultKind::Wind { velocity_mps: [0.0; 3], gust_mps: 0.0, gust_tau_s: 1.0 });
        }
        let channels = [SensorChannel::Altitude, SensorChannel::Roll, SensorChannel::Pitch, SensorChannel::Yaw];
        for c in channels.into_iter().filter(|c| sensors[c.index()]) {
            out.push(FaultKind::Sensor { channel: c, bias: 0.0, noise_scale: 1.0 });
        }
        if wrench {
            out.push(FaultKind::Disturbance { force_n: [0.0; 3], torque_nm: [0.0; 3] });
        }
        out
    }

    /// The run has ended: the console drops its bus node and waits for `summary.json`.
    pub fn end(&mut self, why: impl Into<String>) {
        if !matches!(self.phase, Phase::Ended { .. }) {
            self.phase = Phase::Ended { summary: None, why: why.into() };
        }
    }

    pub fn ended(&self) -> bool {
        matches!(self.phase, Phase::Ended { .. })
    }
}

/// Two faults are the same command when they encode to the same wire fields.
fn same_command(a: &FaultKind, b: &FaultKind) -> bool {
    let (a, b) = (FaultCommand::from_kind(0, a), FaultCommand::from_kind(0, b));
    a.kind == b.kind && a.index == b.index && a.values == b.values
}

/// Roll, pitch, yaw in degrees from a body → NED quaternion `[w, x, y, z]`.
pub fn euler_deg(q: &[f64; 4]) -> [f64; 3] {
    use nalgebra::{Quaternion, UnitQuaternion};
    let q = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
    sim_plant::dynamics::euler(&q).map(f64::to_degrees)
}

/// A fault in a few words, as the log shows it.
pub fn describe(kind: &FaultKind) -> String {
    let v3 = |v: &[f64; 3]| format!("({}, {}, {})", v[0], v[1], v[2]);
    match *kind {
        FaultKind::Rotor { rotor, efficiency } => format!("rotor {rotor} η {efficiency:.2}"),
        FaultKind::Payload { attach: false, .. } => "payload detached".into(),
        FaultKind::Payload { mass_kg, offset_m, .. } => format!("payload {mass_kg} kg at {} m", v3(&offset_m)),
        FaultKind::Battery { drain_per_s, min_scale } => format!("battery drain {drain_per_s}/s to {min_scale}"),
        FaultKind::Wind { velocity_mps, gust_mps, .. } => format!("wind {} m/s gust {gust_mps}", v3(&velocity_mps)),
        FaultKind::Sensor { channel, bias, noise_scale } => {
            format!("sensor {channel:?} bias {bias:+} noise ×{noise_scale}").to_lowercase()
        }
        FaultKind::EscNoise { rotor, rpm_sigma } => format!("esc {rotor} rpm noise σ {rpm_sigma}"),
        FaultKind::EscThermal { rotor, heat_w } => format!("esc {rotor} thermal runaway +{heat_w} W"),
        FaultKind::EscStall { rotor, stalled } => {
            format!("esc {rotor} {}", if stalled { "stalled" } else { "unstalled" })
        }
        FaultKind::EscWrong { rotor, rpm_scale, rpm_bias, current_scale, current_bias } => {
            format!("esc {rotor} wrong rpm ×{rpm_scale}{rpm_bias:+} current ×{current_scale}{current_bias:+}")
        }
        FaultKind::EscStuck { rotor, stuck } => {
            format!("esc {rotor} telemetry {}", if stuck { "stuck" } else { "live" })
        }
        FaultKind::Disturbance { force_n, torque_nm } => {
            format!("wrench F {} N τ {} N·m", v3(&force_n), v3(&torque_nm))
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use hil_harness::wire::SampleHeader;

    pub(crate) fn info() -> RunInfo {
        RunInfo {
            run_id: "t1".into(),
            scenario: "hexa".into(),
            pid: 1,
            out: PathBuf::from("/tmp"),
            n_rotors: 6,
            can: false,
            clock: Some(Clock::Realtime),
            rate_hz: 1000,
            cycles: 12_000,
            sigma_th: [0.8, 0.4, 0.4],
            max_thrust_n: vec![6.125; 6],
        }
    }

    fn plant(k: u64, pub_ns: u64) -> PlantSample {
        PlantSample {
            header: SampleHeader { cycle: k, t_sim_ns: (k + 1) * 1_000_000, t_pub_ns: pub_ns, ..Default::default() },
            attitude: [1.0, 0.0, 0.0, 0.0],
            position_ned: [0.0, 0.0, -1.0],
            ..Default::default()
        }
    }

    fn verdict(k: u64, pub_ns: u64, mode: Mode) -> SafetyVerdict {
        SafetyVerdict {
            header: SampleHeader { cycle: k, t_sim_ns: (k + 1) * 1_000_000, t_pub_ns: pub_ns, ..Default::default() },
            mode: mode.code(),
            ..Default::default()
        }
    }

    #[test]
    fn latency_pairs_in_either_order_and_late_verdicts_count() {
        let mut m = Model::new(info(), &[], 10.0).expect("model");
        let now = Instant::now();
        let ms = 1_000_000;
        // Cycle 0: plant at 1 ms, verdict 20 µs later. Cycle 1: verdict before its plant
        // arrives (out of order), 30 µs. Verdict 1 is published after plant 2: late.
        m.on_plant(&plant(0, ms), now);
        m.on_verdict(&verdict(0, ms + 20_000, Mode::M1));
        m.on_verdict(&verdict(1, 2 * ms + 30_000, Mode::M1));
        m.on_plant(&plant(1, 2 * ms), now);
        m.on_plant(&plant(2, 2 * ms + 10_000), now);
        let (p50, _, max, n) = m.timing.latency_us().expect("pairs");
        assert_eq!(n, 2);
        assert!((p50 - 20.0).abs() < 0.1 && (max - 30.0).abs() < 0.1, "{p50} {max}");
        assert_eq!(m.timing.late_verdicts, 1);
    }

    #[test]
    fn deadline_misses_are_publishes_past_their_slot() {
        let mut m = Model::new(info(), &[], 10.0).expect("model");
        let now = Instant::now();
        let ms = 1_000_000;
        for k in 0..5 {
            m.on_plant(&plant(k, 100 * ms + k * ms + 50_000), now);
        }
        m.on_plant(&plant(5, 100 * ms + 5 * ms + 1_200_000), now);
        assert_eq!(m.timing.deadline_misses, 1);
    }

    #[test]
    fn mode_history_is_the_mode_flown() {
        let mut m = Model::new(info(), &[], 10.0).expect("model");
        let flown = |k: u64, mode: u32| PlantSample { mode, ..plant(k, k) };
        let now = Instant::now();
        m.on_plant(&flown(0, Mode::M1.code()), now);
        m.on_plant(&flown(1, 0), now);
        m.on_plant(&flown(5136, Mode::M2.code()), now);
        assert_eq!(m.switches.iter().map(|s| (s.1, s.2)).collect::<Vec<_>>(), [(Mode::M1, Mode::M2)]);
        assert!((m.switches[0].0 - 5.137).abs() < 1e-9);
        assert_eq!(m.mode(), Some(Mode::M2));
    }

    #[test]
    fn the_fault_log_merges_the_timeline_live_copies_and_echoes() {
        let fail = FaultKind::Rotor { rotor: 2, efficiency: 0.0 };
        let mut m = Model::new(info(), &[(5000, fail)], 10.0).expect("model");
        // The live copy of the scheduled fault is the same entry.
        m.on_fault(&FaultCommand::from_kind(5000, &fail));
        // The end-of-timeline marker is no fault.
        m.on_fault(&FaultCommand { header: SampleHeader { flags: 1, ..Default::default() }, ..Default::default() });
        let half = FaultKind::Rotor { rotor: 3, efficiency: 0.5 };
        m.on_fault(&FaultCommand::from_kind(7010, &half));
        m.on_injected(7010, half);
        let other = FaultKind::Wind { velocity_mps: [1.0, 0.0, 0.0], gust_mps: 0.0, gust_tau_s: 1.0 };
        m.on_fault(&FaultCommand::from_kind(6000, &other));
        let log: Vec<(u64, Origin)> = m.faults.iter().map(|e| (e.cycle, e.origin)).collect();
        assert_eq!(log, [(5000, Origin::Scenario), (6000, Origin::Operator), (7010, Origin::Console)]);
        m.on_plant(&plant(6500, 1), Instant::now());
        assert_eq!(&m.efficiency()[..3], &[1.0, 0.0, 1.0]);
        let clear = m.clearing_faults();
        assert_eq!(
            clear,
            [
                FaultKind::Rotor { rotor: 2, efficiency: 1.0 },
                FaultKind::Rotor { rotor: 3, efficiency: 1.0 },
                FaultKind::Wind { velocity_mps: [0.0; 3], gust_mps: 0.0, gust_tau_s: 1.0 },
            ]
        );
    }

    #[test]
    fn the_trace_keeps_the_window() {
        let mut m = Model::new(info(), &[], 1.0).expect("model");
        let now = Instant::now();
        for k in 0..3000 {
            m.on_plant(&plant(k, k), now);
        }
        let (first, last) = (m.trace.front().expect("points").t_s, m.trace.back().expect("points").t_s);
        assert!(last - first <= 1.0 && last - first > 0.9, "{first}..{last}");
        assert!(m.trace.len() <= 402, "{}", m.trace.len());
        assert_eq!(m.trace[0].altitude_m, 1.0);
    }
}
