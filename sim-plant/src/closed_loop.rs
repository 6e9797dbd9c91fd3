//! The closed loop in one process: plant + controller, observer and monitor, stepped through
//! exactly the functions the separate roles call. Also the run summary and expectations.

use hil_harness::config::scenario::{Expect, FaultKind, Sign};
use hil_harness::wire::{
    DisturbanceEstimate, PLANT_CRASHED, PLANT_LANDED, PlantSample, Role, SafetyVerdict, SampleHeader, verdict_reason,
};
use hil_harness::{MAX_ROTORS, Scenario};
use monitor::{
    AuthorityError, DisturbanceObserver, Estimate, Measurement, Mode, SafetyMonitor, Verdict, observer::ObserverError,
};
use nalgebra::UnitQuaternion;
use serde::Serialize;

use crate::allocation::{AllocationError, Thrusts};
use crate::controller::{Command, FlightController, Sensed};
use crate::dynamics::euler;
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
    pub tilt_deg: f64,
}

impl PlantOutput {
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
    /// Landed in LAND mode or crashed: motors stopped for good (a real vehicle disarms).
    disarmed: bool,
}

impl PlantLoop {
    pub fn new(s: &Scenario) -> Result<Self, SimError> {
        let yaw = s.initial.yaw_deg.to_radians();
        let altitude_ref = s.controller.altitude_ref_m.unwrap_or(s.initial.altitude_m);
        let controller = FlightController::new(&s.airframe, s.controller, s.dt(), altitude_ref, yaw)?;
        let hover = controller.hover_command();
        let plant = Plant::new(s, &hover.f_cmd);
        let sensed =
            Sensed { altitude_m: s.initial.altitude_m, climb_mps: 0.0, euler: [0.0, 0.0, yaw], rates: [0.0; 3] };
        Ok(PlantLoop { plant, controller, sensed, switching: s.controller.switching, disarmed: false })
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
        if (mode == Mode::Land && contact != Contact::Airborne) || contact == Contact::Crashed {
            self.disarmed = true;
        }
        let b = &self.plant.body;
        PlantOutput {
            cycle: k,
            t_s: self.plant.time_s(),
            position_ned: b.position.into(),
            velocity_ned: b.velocity.into(),
            euler: euler(&b.attitude),
            attitude: [b.attitude.w, b.attitude.i, b.attitude.j, b.attitude.k],
            rates: b.rates.into(),
            sensed: self.sensed,
            command,
            thrust: *self.plant.thrust(),
            mode,
            contact: self.plant.contact(),
            tilt_deg: self.plant.tilt_deg(),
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

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ModeSwitch {
    pub t_s: f64,
    pub from: Mode,
    pub to: Mode,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FinalState {
    pub altitude_m: f64,
    pub tilt_deg: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ExpectationResult {
    pub name: String,
    pub passed: bool,
    pub detail: String,
}

/// The run summary (`--json`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Summary {
    pub scenario: String,
    pub seed: u64,
    pub cycles: u64,
    pub duration_s: f64,
    pub mode_switches: Vec<ModeSwitch>,
    /// Minimum s per model over valid verdicts after the monitor armed.
    pub min_s: [f64; 3],
    #[serde(rename = "final")]
    pub final_state: FinalState,
    pub crashed: bool,
    pub landed: bool,
    pub invalid_verdicts: u64,
    pub expectations: Vec<ExpectationResult>,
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

/// Build the summary and check every expectation of the scenario on a trace.
pub fn summarise(s: &Scenario, trace: &[TracePoint], contact: Contact, invalid: u64) -> Summary {
    let mut switches = Vec::new();
    for w in trace.windows(2) {
        if w[1].mode != w[0].mode {
            switches.push(ModeSwitch { t_s: w[1].t_s, from: w[0].mode, to: w[1].mode });
        }
    }
    let arm = s.monitor.arm_after_s;
    let mut min_s = [f64::INFINITY; 3];
    for p in trace.iter().filter(|p| p.valid && p.t_s >= arm) {
        for i in 0..3 {
            min_s[i] = min_s[i].min(p.s[i]);
        }
    }
    let last = trace.last().copied();
    let final_state = FinalState {
        altitude_m: last.map_or(f64::NAN, |p| p.altitude_m),
        tilt_deg: last.map_or(f64::NAN, |p| p.tilt_deg),
    };
    let crashed = contact == Contact::Crashed;
    let expectations = s.expect.iter().map(|e| check(e, trace, &switches, crashed)).collect();
    Summary {
        scenario: s.name.clone(),
        seed: s.seed,
        cycles: trace.len() as u64,
        duration_s: s.duration_s,
        mode_switches: switches,
        min_s,
        final_state,
        crashed,
        landed: contact == Contact::Landed,
        invalid_verdicts: invalid,
        expectations,
    }
}

fn check(e: &Expect, trace: &[TracePoint], switches: &[ModeSwitch], crashed: bool) -> ExpectationResult {
    let (passed, detail) = match e {
        Expect::ModeAt { t_s, mode } => {
            let want = *mode;
            match trace.iter().find(|p| p.t_s >= *t_s - 1e-9) {
                Some(p) => (p.mode == want, format!("mode at t={:.3} s is {}", p.t_s, p.mode)),
                None => (false, format!("the run ended before t={t_s}")),
            }
        }
        Expect::SwitchWithin { mode, after_s, within_s } => {
            let want = *mode;
            match switches.iter().find(|w| w.t_s >= *after_s && w.to == want) {
                Some(w) => {
                    let dt = w.t_s - after_s;
                    (dt <= *within_s, format!("switched to {} {:.3} s after t={after_s}", w.to, dt))
                }
                None => (false, format!("no switch to {mode} after t={after_s}")),
            }
        }
        Expect::NoSwitch {} => (switches.is_empty(), format!("{} switches", switches.len())),
        Expect::MinAltitudeM { value, after_s } => {
            let m = trace.iter().filter(|p| p.t_s >= *after_s).map(|p| p.altitude_m).fold(f64::INFINITY, f64::min);
            (m >= *value, format!("minimum altitude {m:.3} m"))
        }
        Expect::MaxTiltDeg { value, after_s } => {
            let m = trace.iter().filter(|p| p.t_s >= *after_s).map(|p| p.tilt_deg).fold(0.0, f64::max);
            (m <= *value, format!("maximum tilt {m:.2}°"))
        }
        Expect::SSign { model, sign, after_s, until_s } => {
            let i = model.index();
            let until = until_s.unwrap_or(f64::INFINITY);
            let window: Vec<&TracePoint> = trace.iter().filter(|p| p.t_s >= *after_s && p.t_s <= until).collect();
            let bad = window.iter().find(|p| {
                !p.valid
                    || match sign {
                        Sign::Positive => p.s[i].is_nan() || p.s[i] <= 0.0,
                        Sign::Negative => p.s[i].is_nan() || p.s[i] >= 0.0,
                    }
            });
            let (lo, hi) =
                window.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.s[i]), hi.max(p.s[i])));
            match (window.is_empty(), bad) {
                (true, _) => (false, "no samples in the window".into()),
                (false, Some(p)) => (false, format!("s{} = {:.4} at t={:.3} s", i + 1, p.s[i], p.t_s)),
                (false, None) => (true, format!("s{} in [{lo:.4}, {hi:.4}]", i + 1)),
            }
        }
        Expect::SFalls { model, from_s, by, tolerance } => {
            let i = model.index();
            // 1-s means of s over the window: a steady fall never rises by more than `tolerance`.
            let pts: Vec<&TracePoint> = trace.iter().filter(|p| p.t_s >= *from_s && p.valid).collect();
            let mut means = Vec::new();
            let mut start = *from_s;
            let (mut sum, mut n) = (0.0, 0usize);
            for p in &pts {
                if p.t_s >= start + 1.0 {
                    if n > 0 {
                        means.push(sum / n as f64);
                    }
                    start += 1.0;
                    sum = 0.0;
                    n = 0;
                }
                sum += p.s[i];
                n += 1;
            }
            if means.len() < 2 {
                (false, "window shorter than 2 s".into())
            } else {
                let fall = means[0] - means[means.len() - 1];
                let worst_rise = means.windows(2).map(|w| w[1] - w[0]).fold(f64::NEG_INFINITY, f64::max);
                (
                    fall >= *by && worst_rise <= *tolerance,
                    format!("1-s means of s{} fall by {fall:.4} (largest rise {worst_rise:.4})", i + 1),
                )
            }
        }
        Expect::NoCrash {} => (!crashed, if crashed { "crashed".into() } else { "no crash".into() }),
        Expect::Crash {} => (crashed, if crashed { "crashed".into() } else { "no crash".into() }),
    };
    ExpectationResult { name: e.name(), passed, detail }
}

/// Run a scenario to the end, calling `each` on every cycle.
pub fn run_scenario(s: &Scenario, mut each: impl FnMut(&CycleRecord)) -> Result<Summary, SimError> {
    let mut sim = ClosedLoop::new(s)?;
    let n = s.cycles();
    // Grown as it fills: nothing is reserved from a user-given duration.
    let mut trace = Vec::new();
    let (mut contact, mut invalid) = (Contact::Airborne, 0);
    for _ in 0..n {
        let r = sim.step();
        each(&r);
        let (p, _, v) = cycle_samples(s, &r);
        trace.push(TracePoint::of(&p, &v));
        contact = contact_of(&p);
        invalid += u64::from(v.reason != verdict_reason::OK);
    }
    Ok(summarise(s, &trace, contact, invalid))
}
