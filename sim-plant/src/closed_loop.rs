//! The closed loop in one process: plant + controller, observer and monitor, stepped through
//! exactly the functions the separate roles call. Also the run summary and expectations.

use hil_harness::config::scenario::{Assess, Expect, FaultKind, Sign};
use hil_harness::wire::{
    DisturbanceEstimate, PLANT_CRASHED, PLANT_LANDED, PlantSample, Role, SafetyVerdict, SampleHeader, verdict_reason,
};
use hil_harness::{MAX_ROTORS, Scenario};
use monitor::{
    AuthorityError, DisturbanceObserver, Estimate, Measurement, Mode, SafetyMonitor, Verdict, observer::ObserverError,
};
use nalgebra::UnitQuaternion;
use serde::{Deserialize, Deserializer, Serialize};

use crate::allocation::{AllocationError, Thrusts};
use crate::assess::Assessing;
pub use crate::assess::Assessment;
use crate::controller::{Command, FlightController, Sensed};
use crate::plant::{Contact, Plant};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Allocation(#[from] AllocationError),
    #[error(transparent)]
    Authority(#[from] AuthorityError),
    #[error(transparent)]
    Observer(#[from] ObserverError),
}

/// What the plant publishes each cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantOutput {
    pub cycle: u64,
    /// Simulated time at the end of the step, s.
    pub t_s: f64,
    pub position_ned: [f64; 3],
    pub velocity_ned: [f64; 3],
    /// True roll, pitch, yaw, rad.
    pub euler: [f64; 3],
    /// True attitude quaternion body → NED, [w, x, y, z].
    pub attitude: [f64; 4],
    pub rates: [f64; 3],
    /// Measured outputs at the end of the step (what the observer and the next cycle's
    /// controller see).
    pub sensed: Sensed,
    pub command: Command,
    /// Actual rotor thrusts, N.
    pub thrust: Thrusts,
    /// The mode the controller flew this cycle.
    pub mode: Mode,
    pub contact: Contact,
}

impl PlantOutput {
    fn attitude_quaternion(&self) -> UnitQuaternion<f64> {
        let [w, x, y, z] = self.attitude;
        UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(w, x, y, z))
    }

    /// cos of the tilt (see [`crate::dynamics::cos_tilt`]).
    pub fn cos_tilt(&self) -> f64 {
        crate::dynamics::cos_tilt(&self.attitude_quaternion())
    }

    /// Angle between body z and NED z, degrees (computed on demand: acos is costly).
    pub fn tilt_deg(&self) -> f64 {
        crate::dynamics::tilt_of_cos(self.cos_tilt()).to_degrees()
    }

    /// Plant output of cycle k → PlantSample k. `dt_ns`: the step length.
    pub fn to_sample(&self, n_rotors: usize, dt_ns: u64) -> PlantSample {
        let mut f_cmd = [0.0; MAX_ROTORS];
        let mut f_actual = [0.0; MAX_ROTORS];
        f_cmd[..n_rotors].copy_from_slice(&self.command.f_cmd.as_slice()[..n_rotors]);
        f_actual[..n_rotors].copy_from_slice(&self.thrust.as_slice()[..n_rotors]);
        PlantSample {
            header: SampleHeader::new(self.cycle, (self.cycle + 1) * dt_ns),
            position_ned: self.position_ned,
            velocity_ned: self.velocity_ned,
            attitude: self.attitude,
            body_rates: self.rates,
            y_meas: [self.sensed.altitude_m, self.sensed.euler[0], self.sensed.euler[1], self.sensed.euler[2]],
            rates_meas: self.sensed.rates,
            u_cmd: self.command.u_cmd.into(),
            f_cmd,
            f_actual,
            n_rotors: n_rotors as u32,
            mode: self.mode.code(),
            status: match self.contact {
                Contact::Crashed => PLANT_CRASHED,
                Contact::Landed => PLANT_LANDED,
                Contact::Airborne => 0,
            },
            _pad: 0,
        }
    }

    /// The observer's input for this cycle.
    pub fn measurement(&self) -> Measurement {
        Measurement {
            cycle: self.cycle,
            y: [self.sensed.altitude_m, self.sensed.euler[0], self.sensed.euler[1], self.sensed.euler[2]],
            rates: self.sensed.rates,
            u_cmd: self.command.u_cmd.into(),
        }
    }
}

/// Plant + flight controller: the `plant` role's per-cycle work.
#[derive(Debug, Clone)]
pub struct PlantLoop {
    plant: Plant,
    controller: FlightController,
    sensed: Sensed,
    switching: bool,
    /// `forced_from_s`: the cycle from which the forced model flies, and that model.
    forced_from: Option<(u64, Mode)>,
    /// Landed in M3 or LAND (both descend to land) or crashed: motors stopped for good (a real
    /// vehicle disarms). Without it a monitor that landed in M3 took off again once d̂
    /// relaxed on the ground.
    disarmed: bool,
}

impl PlantLoop {
    pub fn new(s: &Scenario) -> Result<Self, SimError> {
        let yaw = s.initial.yaw_deg.to_radians();
        let altitude_ref = s.controller.altitude_ref_m.unwrap_or(s.initial.altitude_m);
        let mut controller = FlightController::new(&s.airframe, s.controller, s.dt(), altitude_ref, yaw)?;
        let c = &s.controller;
        let forced_from = c.forced_from_s.filter(|_| !c.switching).map(|t| (s.cycle_at(t), c.initial_mode));
        if c.initial_mode != Mode::M1 && forced_from.is_none() {
            controller.set_mode(c.initial_mode, yaw);
        }
        let hover = controller.hover_command();
        let plant = Plant::new(s, &hover.f_cmd);
        let sensed =
            Sensed { altitude_m: s.initial.altitude_m, climb_mps: 0.0, euler: [0.0, 0.0, yaw], rates: [0.0; 3] };
        Ok(PlantLoop { plant, controller, sensed, switching: s.controller.switching, forced_from, disarmed: false })
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Cycle k: apply the faults due at k and the latest valid verdict's mode, run the
    /// controller on the last measurement, integrate one step.
    pub fn cycle(&mut self, k: u64, faults: &[FaultKind], verdict_mode: Option<Mode>) -> PlantOutput {
        self.cycle_with(k, faults, verdict_mode, None::<fn(&Command, bool) -> Thrusts>)
    }

    /// HIL cycle k: as [`PlantLoop::cycle`], but `esc(command, armed)` sends the command to
    /// the ESCs and returns the thrusts measured on them, which the step integrates.
    pub fn cycle_hil(
        &mut self,
        k: u64,
        faults: &[FaultKind],
        verdict_mode: Option<Mode>,
        esc: impl FnMut(&Command, bool) -> Thrusts,
    ) -> PlantOutput {
        self.cycle_with(k, faults, verdict_mode, Some(esc))
    }

    /// The controller's command for a held airframe at the initial hover (HIL spin-up).
    pub fn hover_command(&self) -> Command {
        self.controller.hover_command()
    }

    fn cycle_with(
        &mut self,
        k: u64,
        faults: &[FaultKind],
        verdict_mode: Option<Mode>,
        esc: Option<impl FnMut(&Command, bool) -> Thrusts>,
    ) -> PlantOutput {
        for f in faults {
            // HIL: rotor faults reach the plant through the ESCs' telemetry, not from here.
            if esc.is_some() && matches!(f, FaultKind::Rotor { .. }) {
                continue;
            }
            self.plant.apply_fault(f);
        }
        if self.switching
            && !self.disarmed
            && let Some(mode) = verdict_mode
        {
            self.controller.set_mode(mode, self.sensed.euler[2]);
        }
        if let Some((from, mode)) = self.forced_from
            && k >= from
        {
            self.controller.set_mode(mode, self.sensed.euler[2]);
            self.forced_from = None;
        }
        let mode = self.controller.mode();
        let mut command = self.controller.update(&self.sensed);
        if self.disarmed {
            command.f_cmd = Thrusts::zeros();
            command.u_cmd = nalgebra::Vector4::zeros();
        }
        self.sensed = match esc {
            Some(mut esc) => {
                let measured = esc(&command, !self.disarmed);
                self.plant.step_measured(&measured)
            }
            None => self.plant.step(&command.f_cmd),
        };
        let contact = self.plant.contact();
        if (matches!(mode, Mode::M3 | Mode::Land) && contact != Contact::Airborne) || contact == Contact::Crashed {
            self.disarmed = true;
        }
        let b = &self.plant.body;
        PlantOutput {
            cycle: k,
            t_s: self.plant.time_s(),
            position_ned: b.position.into(),
            velocity_ned: b.velocity.into(),
            euler: self.plant.euler(),
            attitude: [b.attitude.w, b.attitude.i, b.attitude.j, b.attitude.k],
            rates: b.rates.into(),
            sensed: self.sensed,
            command,
            thrust: *self.plant.thrust(),
            mode,
            contact: self.plant.contact(),
        }
    }
}

/// One cycle of the whole loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleRecord {
    pub plant: PlantOutput,
    pub estimate: Estimate,
    pub verdict: Verdict,
}

/// The in-process closed loop (`bench sim`).
#[derive(Debug)]
pub struct ClosedLoop {
    pub plant: PlantLoop,
    pub observer: DisturbanceObserver,
    pub monitor: SafetyMonitor,
    schedule: Vec<(u64, FaultKind)>,
    next_fault: usize,
    cycle: u64,
    last_mode: Option<Mode>,
    due: Vec<FaultKind>,
}

impl ClosedLoop {
    pub fn new(s: &Scenario) -> Result<Self, SimError> {
        let schedule = s.fault_schedule();
        Ok(ClosedLoop {
            plant: PlantLoop::new(s)?,
            observer: DisturbanceObserver::for_scenario(s)?,
            monitor: SafetyMonitor::for_scenario(s)?,
            due: Vec::with_capacity(schedule.len()),
            schedule,
            next_fault: 0,
            cycle: 0,
            last_mode: None,
        })
    }

    /// One cycle: plant k, estimate k, verdict k (used by the plant at k + 1).
    pub fn step(&mut self) -> CycleRecord {
        let k = self.cycle;
        self.due.clear();
        while let Some((c, f)) = self.schedule.get(self.next_fault)
            && *c <= k
        {
            self.due.push(*f);
            self.next_fault += 1;
        }
        let plant = self.plant.cycle(k, &self.due, self.last_mode);
        let estimate = self.observer.step(&plant.measurement());
        let verdict = self.monitor.step(k, &estimate);
        self.last_mode = verdict.requested_mode();
        self.cycle += 1;
        CycleRecord { plant, estimate, verdict }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ModeSwitch {
    pub t_s: f64,
    pub from: Mode,
    pub to: Mode,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FinalState {
    #[serde(deserialize_with = "f64_or_nan")]
    pub altitude_m: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub tilt_deg: f64,
}

/// JSON has no NaN or ∞ (serde_json writes null): null reads back as NaN.
fn f64_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Option::<f64>::deserialize(d).map(|v| v.unwrap_or(f64::NAN))
}

fn f64s_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    <[Option<f64>; 3]>::deserialize(d).map(|a| a.map(|v| v.unwrap_or(f64::NAN)))
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ExpectationResult {
    pub name: String,
    pub passed: bool,
    pub detail: String,
}

/// The run summary (`--json`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    pub scenario: String,
    pub seed: u64,
    pub cycles: u64,
    pub duration_s: f64,
    pub mode_switches: Vec<ModeSwitch>,
    /// Minimum s per model over valid verdicts after the monitor armed.
    #[serde(deserialize_with = "f64s_or_nan")]
    pub min_s: [f64; 3],
    #[serde(rename = "final")]
    pub final_state: FinalState,
    pub crashed: bool,
    pub landed: bool,
    pub invalid_verdicts: u64,
    pub expectations: Vec<ExpectationResult>,
    /// With an `[assess]` table only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub assessment: Option<Assessment>,
}

impl Summary {
    pub fn passed(&self) -> bool {
        self.expectations.iter().all(|e| e.passed)
    }
}

/// The compact per-cycle trace the expectations are checked on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TracePoint {
    pub t_s: f64,
    pub altitude_m: f64,
    pub tilt_deg: f64,
    pub mode: Mode,
    pub s: [f64; 3],
    pub valid: bool,
    /// Crashed or landed.
    pub on_ground: bool,
    /// The predicted sink of M1 and M2, m (beyond the seed): not on the wire, so NaN from
    /// bus samples; the in-process loop fills it in.
    pub sink_m: [f64; 2],
}

impl TracePoint {
    /// From the bus samples of one cycle: `bench sim` and `bench run` summarise the same way.
    pub fn of(p: &PlantSample, v: &SafetyVerdict) -> Self {
        let [w, x, y, z] = p.attitude;
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        TracePoint {
            t_s: p.header.t_sim_ns as f64 * 1e-9,
            altitude_m: -p.position_ned[2],
            tilt_deg: crate::dynamics::tilt(&q).to_degrees(),
            mode: Mode::from_code(p.mode).unwrap_or(Mode::Land),
            s: v.s,
            valid: v.reason == verdict_reason::OK,
            on_ground: contact_of(p) != Contact::Airborne,
            sink_m: [f64::NAN; 2],
        }
    }
}

/// Ground contact as the plant sample reports it.
pub fn contact_of(p: &PlantSample) -> Contact {
    if p.status & PLANT_CRASHED != 0 {
        Contact::Crashed
    } else if p.status & PLANT_LANDED != 0 {
        Contact::Landed
    } else {
        Contact::Airborne
    }
}

/// The bus samples of one in-process cycle, stamped as the roles would stamp them.
pub fn cycle_samples(s: &Scenario, r: &CycleRecord) -> (PlantSample, DisturbanceEstimate, SafetyVerdict) {
    let mut p = r.plant.to_sample(s.airframe.n_rotors(), s.dt_ns());
    let t = p.header.t_sim_ns;
    let mut e = monitor::wire::estimate_sample(r.plant.cycle, &r.estimate, t);
    let mut v = monitor::wire::verdict_sample(&r.verdict, t);
    p.header.source = Role::Plant as u32;
    e.header.source = Role::Observer as u32;
    v.header.source = Role::Monitor as u32;
    (p, e, v)
}

/// Builds the summary and checks every expectation cycle by cycle, so its memory does not
/// grow with the run (only the mode switches are kept, and the dwell time bounds them).
/// `bench sim` and `bench run` summarise through it.
#[derive(Debug, Clone)]
pub struct Summariser {
    expect: Vec<Expect>,
    checks: Vec<Check>,
    arm_after_s: f64,
    cycles: u64,
    last: Option<TracePoint>,
    switches: Vec<ModeSwitch>,
    min_s: [f64; 3],
    assess: Option<(Assess, Assessing)>,
}

/// What one expectation has seen so far.
#[derive(Debug, Clone)]
enum Check {
    ModeAt(Option<(f64, Mode)>),
    /// The extreme so far and the samples it saw (an empty window is a failure, not ±∞).
    Extreme {
        m: f64,
        n: u64,
    },
    SSign {
        n: u64,
        bad: Option<(f64, f64)>,
        lo: f64,
        hi: f64,
    },
    SFalls(FallMeans),
    /// Decided from the switches or the contact at the end.
    AtEnd,
}

/// The 1-s means of s over a window, as far as a steady fall needs them.
#[derive(Debug, Clone)]
struct FallMeans {
    start: f64,
    sum: f64,
    n: usize,
    first: Option<f64>,
    last: Option<f64>,
    worst_rise: f64,
    count: usize,
}

impl Summariser {
    pub fn new(s: &Scenario) -> Self {
        let checks = s
            .expect
            .iter()
            .map(|e| match e {
                Expect::ModeAt { .. } => Check::ModeAt(None),
                Expect::MinAltitudeM { .. } => Check::Extreme { m: f64::INFINITY, n: 0 },
                Expect::MaxTiltDeg { .. } => Check::Extreme { m: f64::NEG_INFINITY, n: 0 },
                Expect::SSign { .. } => Check::SSign { n: 0, bad: None, lo: f64::INFINITY, hi: f64::NEG_INFINITY },
                Expect::SFalls { from_s, .. } => Check::SFalls(FallMeans {
                    start: *from_s,
                    sum: 0.0,
                    n: 0,
                    first: None,
                    last: None,
                    worst_rise: f64::NEG_INFINITY,
                    count: 0,
                }),
                _ => Check::AtEnd,
            })
            .collect();
        Summariser {
            expect: s.expect.clone(),
            checks,
            arm_after_s: s.monitor.arm_after_s,
            cycles: 0,
            last: None,
            switches: Vec::new(),
            min_s: [f64::INFINITY; 3],
            assess: s.assess.map(|a| (a, Assessing::default())),
        }
    }

    /// Cycles summarised so far.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    pub fn push(&mut self, p: &TracePoint) {
        self.cycles += 1;
        if let Some(l) = self.last
            && p.mode != l.mode
        {
            self.switches.push(ModeSwitch { t_s: p.t_s, from: l.mode, to: p.mode });
        }
        if p.valid && p.t_s >= self.arm_after_s {
            for i in 0..3 {
                self.min_s[i] = self.min_s[i].min(p.s[i]);
            }
        }
        if let Some((a, acc)) = &mut self.assess
            && p.t_s >= a.from_s - 1e-9
        {
            acc.push(a, p);
        }
        for (e, c) in self.expect.iter().zip(&mut self.checks) {
            c.push(e, p);
        }
        self.last = Some(*p);
    }

    /// The summary, with every expectation checked.
    pub fn finish(self, s: &Scenario, contact: Contact, invalid: u64) -> Summary {
        let final_state = FinalState {
            altitude_m: self.last.map_or(f64::NAN, |p| p.altitude_m),
            tilt_deg: self.last.map_or(f64::NAN, |p| p.tilt_deg),
        };
        let expectations = self
            .expect
            .iter()
            .zip(&self.checks)
            .map(|(e, c)| {
                let (passed, detail) = c.judge(e, &self.switches, contact);
                ExpectationResult { name: e.name(), passed, detail }
            })
            .collect();
        let final_mode = self.last.map(|p| p.mode);
        let assessment = self.assess.map(|(a, acc)| acc.assessment(&a, &self.switches, final_mode));
        Summary {
            scenario: s.name.clone(),
            seed: s.seed,
            cycles: self.cycles,
            duration_s: s.duration_s,
            mode_switches: self.switches,
            min_s: self.min_s,
            final_state,
            crashed: contact == Contact::Crashed,
            landed: contact == Contact::Landed,
            invalid_verdicts: invalid,
            expectations,
            assessment,
        }
    }
}

impl Check {
    /// One more sample for expectation `e`.
    fn push(&mut self, e: &Expect, p: &TracePoint) {
        match (e, self) {
            (Expect::ModeAt { t_s, .. }, Check::ModeAt(seen)) if seen.is_none() && p.t_s >= *t_s - 1e-9 => {
                *seen = Some((p.t_s, p.mode));
            }
            (Expect::MinAltitudeM { after_s, .. }, Check::Extreme { m, n }) if p.t_s >= *after_s => {
                *m = m.min(p.altitude_m);
                *n += 1;
            }
            (Expect::MaxTiltDeg { after_s, .. }, Check::Extreme { m, n }) if p.t_s >= *after_s => {
                *m = m.max(p.tilt_deg);
                *n += 1;
            }
            (Expect::SSign { model, sign, after_s, until_s }, Check::SSign { n, bad, lo, hi }) => {
                let i = model.index();
                if p.t_s >= *after_s && p.t_s <= until_s.unwrap_or(f64::INFINITY) {
                    *n += 1;
                    let wrong = !p.valid
                        || match sign {
                            Sign::Positive => p.s[i].is_nan() || p.s[i] <= 0.0,
                            Sign::Negative => p.s[i].is_nan() || p.s[i] >= 0.0,
                        };
                    if wrong && bad.is_none() {
                        *bad = Some((p.s[i], p.t_s));
                    }
                    *lo = lo.min(p.s[i]);
                    *hi = hi.max(p.s[i]);
                }
            }
            (Expect::SFalls { model, from_s, .. }, Check::SFalls(f)) if p.t_s >= *from_s && p.valid => {
                f.push(p.t_s, p.s[model.index()]);
            }
            _ => {}
        }
    }

    /// Whether expectation `e` held over the run, and what was seen.
    fn judge(&self, e: &Expect, switches: &[ModeSwitch], contact: Contact) -> (bool, String) {
        let crashed = contact == Contact::Crashed;
        match (e, self) {
            (Expect::ModeAt { t_s, mode }, Check::ModeAt(seen)) => match seen {
                Some((t, m)) => (m == mode, format!("mode at t={t:.3} s is {m}")),
                None => (false, format!("the run ended before t={t_s}")),
            },
            (Expect::SwitchWithin { mode, after_s, within_s }, _) => {
                switch_within(switches, *mode, *after_s, *within_s)
            }
            (Expect::NoSwitch {}, _) => (switches.is_empty(), format!("{} switches", switches.len())),
            (
                Expect::MinAltitudeM { after_s, .. } | Expect::MaxTiltDeg { after_s, .. },
                Check::Extreme { n: 0, .. },
            ) => (false, format!("no samples after t={after_s}")),
            (Expect::MinAltitudeM { value, .. }, Check::Extreme { m, .. }) => {
                (*m >= *value, format!("minimum altitude {m:.3} m"))
            }
            (Expect::MaxTiltDeg { value, .. }, Check::Extreme { m, .. }) => {
                (*m <= *value, format!("maximum tilt {m:.2}°"))
            }
            (Expect::SSign { model, .. }, Check::SSign { n, bad, lo, hi }) => {
                let i = model.index();
                match (n, bad) {
                    (0, _) => (false, "no samples in the window".into()),
                    (_, Some((v, t))) => (false, format!("s{} = {v:.4} at t={t:.3} s", i + 1)),
                    (_, None) => (true, format!("s{} in [{lo:.4}, {hi:.4}]", i + 1)),
                }
            }
            (Expect::SFalls { model, by, tolerance, .. }, Check::SFalls(f)) => match (f.first, f.last) {
                (Some(first), Some(last)) if f.count >= 2 => {
                    let fall = first - last;
                    (
                        fall >= *by && f.worst_rise <= *tolerance,
                        format!(
                            "1-s means of s{} fall by {fall:.4} (largest rise {:.4})",
                            model.index() + 1,
                            f.worst_rise
                        ),
                    )
                }
                _ => (false, "window shorter than 2 s".into()),
            },
            (Expect::Landed {}, _) => {
                let landed = contact == Contact::Landed;
                (landed, if landed { "landed".into() } else { format!("ended {contact:?}").to_lowercase() })
            }
            (Expect::NoCrash {}, _) => (!crashed, if crashed { "crashed".into() } else { "no crash".into() }),
            (Expect::Crash {}, _) => (crashed, if crashed { "crashed".into() } else { "no crash".into() }),
            _ => (false, "internal: expectation without its check".into()),
        }
    }
}

/// `switch_within`: the event at `after_s` causes the switch, so an earlier switch to the same
/// mode, or another switch first, is a failure.
fn switch_within(switches: &[ModeSwitch], mode: Mode, after_s: f64, within_s: f64) -> (bool, String) {
    let early = switches.iter().find(|w| w.t_s < after_s && w.to == mode);
    match (early, switches.iter().find(|w| w.t_s >= after_s)) {
        (Some(w), _) => (false, format!("switched to {mode} early, at t={:.3} s", w.t_s)),
        (None, Some(w)) if w.to != mode => {
            (false, format!("first switch after t={after_s} is to {}, at t={:.3} s", w.to, w.t_s))
        }
        (None, Some(w)) => {
            let dt = w.t_s - after_s;
            (dt <= within_s, format!("switched to {} {:.3} s after t={after_s}", w.to, dt))
        }
        (None, None) => (false, format!("no switch to {mode} after t={after_s}")),
    }
}

impl FallMeans {
    /// A valid sample of s at `t_s`: closes the current 1-s window first if `t_s` is past it.
    fn push(&mut self, t_s: f64, s: f64) {
        if t_s >= self.start + 1.0 {
            if self.n > 0 {
                let mean = self.sum / self.n as f64;
                if let Some(prev) = self.last {
                    self.worst_rise = self.worst_rise.max(mean - prev);
                }
                self.first.get_or_insert(mean);
                self.last = Some(mean);
                self.count += 1;
            }
            self.start += 1.0;
            self.sum = 0.0;
            self.n = 0;
        }
        self.sum += s;
        self.n += 1;
    }
}

/// The summary of a whole trace (tests and tools that hold one).
pub fn summarise(s: &Scenario, trace: &[TracePoint], contact: Contact, invalid: u64) -> Summary {
    let mut sum = Summariser::new(s);
    for p in trace {
        sum.push(p);
    }
    sum.finish(s, contact, invalid)
}

/// Run a scenario to the end, calling `each` on every cycle.
pub fn run_scenario(s: &Scenario, mut each: impl FnMut(&CycleRecord)) -> Result<Summary, SimError> {
    let mut sim = ClosedLoop::new(s)?;
    let n = s.cycles();
    let mut summary = Summariser::new(s);
    let (mut contact, mut invalid) = (Contact::Airborne, 0);
    for _ in 0..n {
        let r = sim.step();
        each(&r);
        let (p, _, v) = cycle_samples(s, &r);
        summary.push(&TracePoint { sink_m: r.verdict.sink_m, ..TracePoint::of(&p, &v) });
        contact = contact_of(&p);
        invalid += u64::from(v.reason != verdict_reason::OK);
    }
    Ok(summary.finish(s, contact, invalid))
}
