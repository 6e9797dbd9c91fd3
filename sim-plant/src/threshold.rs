//! Threshold determination, seed §3.3 Algorithm 1: grid the disturbance box, compute σ at
//! every point, simulate the closed loop at every point with σ > 0, bin by σ and take σ_th
//! as the lower edge of the last bin (from the top) in which every point was stable.
//!
//! The lumped disturbance d is in input space, `[thrust N, τx, τy, τz N·m]`: the vehicle
//! trims when its rotors produce u = B_f f = d. In the plant it becomes a constant external
//! body wrench (a `FaultKind::Disturbance` from t = 0): force `(0, 0, d₁ − m g)` along body z
//! (down: a thrust deficit) and torque `−(d₂, d₃, d₄)`, so that trim needs exactly u = d.

use std::sync::atomic::{AtomicBool, Ordering};

use hil_harness::config::scenario::{FaultKind, SensorParams};
use hil_harness::{Airframe, MAX_ROTORS, Scenario};
use monitor::{Authority, Mode, Model};
use nalgebra::{SMatrix, Vector4};
use rayon::prelude::*;
use serde::Serialize;

use crate::allocation::Thrusts;
use crate::closed_loop::{PlantLoop, SimError};
use crate::controller::{FlightController, Sensed};
use crate::plant::Contact;

/// Points simulated per parallel block (see [`run_threshold`]).
const BLOCK: usize = 1024;

/// Grids larger than this are refused: the per-point results alone would take gigabytes.
pub const MAX_POINTS: usize = 20_000_000;

/// σ within this of a bin edge counts as on the edge. σ is a ratio of O(1) numbers computed
/// with O(1e-15) relative error, so this is far above rounding noise (an ulp of difference
/// in a platform's `sin` cannot move a point across an edge) and far below any
/// meaningful difference in σ.
pub const EDGE_SNAP: f64 = 1e-9;

#[derive(Debug, thiserror::Error)]
pub enum ThresholdError {
    #[error("--nd: {0} points per axis; need at least 2 (the endpoints are included)")]
    Nd(usize),
    #[error("--nd {nd}: {points} grid points on {axes} axes exceeds the limit of {MAX_POINTS}")]
    TooManyPoints { nd: usize, axes: usize, points: u128 },
    #[error("--dsigma: {0} outside (0, 1]")]
    Dsigma(f64),
    #[error("--box: model {model} has {want} axes, got {got} ranges")]
    BoxAxes { model: Model, want: usize, got: usize },
    #[error("--box: axis {axis} range {lo}..{hi} is not finite with LO ≤ HI")]
    BoxRange { axis: usize, lo: f64, hi: f64 },
    #[error("--horizon-s: {0} must be finite and in (0, 600]")]
    Horizon(f64),
    #[error("--rate-hz: {0} Hz outside 250..=10000")]
    Rate(u32),
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// Names of the disturbance axes of each model, for tables and `--box`.
pub fn axis_names(model: Model) -> &'static [&'static str] {
    match model {
        Model::M1 => &["thrust_n", "tau_x_nm", "tau_y_nm", "tau_z_nm"],
        Model::M2 => &["thrust_n", "tau_x_nm", "tau_y_nm"],
        Model::M3 => &["tau_x_nm", "tau_y_nm"],
    }
}

/// The axis-aligned bounding box of Ω for a model (healthy rotors): per row i,
/// `[Σ_j min(0, H_ij K_j), Σ_j max(0, H_ij K_j)]`.
pub fn bounding_box(airframe: &Airframe, model: Model) -> Vec<(f64, f64)> {
    let b = airframe.effectiveness();
    let k = airframe.max_thrust();
    model
        .rows()
        .iter()
        .map(|&r| {
            let (mut lo, mut hi) = (0.0, 0.0);
            for j in 0..airframe.n_rotors() {
                let g = b[(r, j)] * k[j];
                if g < 0.0 { lo += g } else { hi += g }
            }
            (lo, hi)
        })
        .collect()
}

/// n_d points per axis over a box, endpoints included. Point indices run over the axes
/// lexicographically, the first axis slowest.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub model: Model,
    pub nd: usize,
    pub bounds: Vec<(f64, f64)>,
}

impl Grid {
    pub fn new(model: Model, nd: usize, bounds: Vec<(f64, f64)>) -> Result<Self, ThresholdError> {
        let axes = model.rows().len();
        if nd < 2 {
            return Err(ThresholdError::Nd(nd));
        }
        if bounds.len() != axes {
            return Err(ThresholdError::BoxAxes { model, want: axes, got: bounds.len() });
        }
        for (i, &(lo, hi)) in bounds.iter().enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(ThresholdError::BoxRange { axis: i + 1, lo, hi });
            }
        }
        let points = (nd as u128).pow(axes as u32);
        if points > MAX_POINTS as u128 {
            return Err(ThresholdError::TooManyPoints { nd, axes, points });
        }
        Ok(Grid { model, nd, bounds })
    }

    pub fn axes(&self) -> usize {
        self.bounds.len()
    }

    pub fn len(&self) -> usize {
        self.nd.pow(self.axes() as u32)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Coordinate j of an axis. Each value is computed on its own from integers, so it is
    /// the same whatever order points are visited in. Both endpoints are exact, and so is
    /// the middle of a symmetric range (0, not 4e-16).
    pub fn coordinate(&self, axis: usize, j: usize) -> f64 {
        let (lo, hi) = self.bounds[axis];
        let t = j as f64 / (self.nd - 1) as f64;
        lo * (1.0 - t) + hi * t
    }

    /// The model-axis coordinates of point `index` (first `axes()` entries used).
    pub fn point(&self, index: usize) -> [f64; 4] {
        let mut p = [0.0; 4];
        let mut rest = index;
        for axis in (0..self.axes()).rev() {
            p[axis] = self.coordinate(axis, rest % self.nd);
            rest /= self.nd;
        }
        p
    }

    /// The full lumped disturbance of point `index`. Axes a model drops take their hover
    /// value: no yaw disturbance for M2, the weight m g for M3's thrust.
    pub fn disturbance(&self, index: usize, airframe: &Airframe) -> Vector4<f64> {
        let p = self.point(index);
        match self.model {
            Model::M1 => Vector4::from(p),
            Model::M2 => Vector4::new(p[0], p[1], p[2], 0.0),
            Model::M3 => Vector4::new(airframe.weight_n(), p[0], p[1], 0.0),
        }
    }
}

/// The external body wrench that makes `d` the trim input (see the module docs).
pub fn disturbance_fault(d: &Vector4<f64>, airframe: &Airframe) -> FaultKind {
    FaultKind::Disturbance { force_n: [0.0, 0.0, d[0] - airframe.weight_n()], torque_nm: [-d[1], -d[2], -d[3]] }
}

/// Bin edge e_k = 1 − kΔσ, rounded to 12 decimals so that edges are the doubles nearest
/// their decimal values (e_6 = 0.4, not 0.3999999999999999 for Δσ = 0.1). Each edge is
/// computed from the integer k alone: no accumulation, the same on every platform.
pub fn bin_edge(k: i64, dsigma: f64) -> f64 {
    ((1.0 - k as f64 * dsigma) * 1e12).round() / 1e12
}

/// The largest k that Algorithm 1 checks (step 5 stops once kΔσ > 1).
pub fn last_checked_bin(dsigma: f64) -> usize {
    (1.0 / dsigma + EDGE_SNAP).floor() as usize
}

/// The number of bins in the table: k = 0 (σ = 1) down to the one holding σ = 0. With a Δσ
/// that does not divide 1 the last one, `[0, e_K)`, is below every bin Algorithm 1 checks.
pub fn bin_count(dsigma: f64) -> usize {
    (1.0 / dsigma - EDGE_SNAP).ceil() as usize + 1
}

/// σ is at or above edge e (within [`EDGE_SNAP`]).
fn at_or_above(sigma: f64, edge: f64) -> bool {
    sigma >= edge - EDGE_SNAP
}

/// Algorithm 1's bin of σ: the k with e_k ≤ σ < e_{k−1} (bin 0 is σ = 1). A σ on an edge,
/// within [`EDGE_SNAP`], goes to the bin whose lower edge it is. NaN goes to the lowest bin.
pub fn bin_of(sigma: f64, dsigma: f64) -> usize {
    let last = bin_count(dsigma) - 1;
    if sigma.is_nan() {
        return last;
    }
    // A guess from the division, then corrected against the edges themselves: the edges
    // alone decide, so the division's rounding cannot.
    let mut k = (((1.0 - sigma) / dsigma).ceil().max(0.0) as usize).min(last);
    while k < last && !at_or_above(sigma, bin_edge(k as i64, dsigma)) {
        k += 1;
    }
    while k > 0 && at_or_above(sigma, bin_edge(k as i64 - 1, dsigma)) {
        k -= 1;
    }
    k
}

/// One bin of the table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BinTally {
    /// Lower edge max(0, 1 − kΔσ).
    pub lo: f64,
    /// Upper edge 1 − (k−1)Δσ (bin 0 is [1, 1 + Δσ), i.e. σ = 1).
    pub hi: f64,
    pub total: u64,
    pub stable: u64,
    /// Points whose closed loop was decided (simulated, or σ = 0); less than `total` only
    /// after an interruption.
    pub decided: u64,
    /// Points with σ = 0, counted unstable without simulation.
    pub sigma_zero: u64,
}

impl BinTally {
    pub fn empty(k: usize, dsigma: f64) -> Self {
        BinTally {
            lo: bin_edge(k as i64, dsigma).max(0.0),
            hi: bin_edge(k as i64 - 1, dsigma),
            total: 0,
            stable: 0,
            decided: 0,
            sigma_zero: 0,
        }
    }
}

/// Empty tallies for every bin of Δσ.
pub fn empty_bins(dsigma: f64) -> Vec<BinTally> {
    (0..bin_count(dsigma)).map(|k| BinTally::empty(k, dsigma)).collect()
}

/// Algorithm 1, steps 4–14, on binned results. `Some(σ_th)`; `None` when a bin reached
/// before the first unstable one was not fully decided (an interrupted run).
pub fn threshold_from_bins(bins: &[BinTally], dsigma: f64) -> Option<f64> {
    let last = last_checked_bin(dsigma);
    for k in 0..=last {
        let b = bins.get(k).copied().unwrap_or(BinTally::empty(k, dsigma));
        if b.stable < b.decided {
            // Step 12 → 14.
            return Some(bin_edge(k as i64 - 1, dsigma));
        }
        if b.decided < b.total {
            return None;
        }
        // Step 10: every point of Ξ_k stable (or Ξ_k empty): next bin.
    }
    // Step 5: (last + 1)Δσ > 1 → step 14 with k = last + 1.
    Some(bin_edge(last as i64, dsigma))
}

/// Algorithm 1 on (σ, stable) data: bin, then apply the stopping rule.
pub fn algorithm1(data: impl IntoIterator<Item = (f64, bool)>, dsigma: f64) -> (Vec<BinTally>, f64) {
    let mut bins = empty_bins(dsigma);
    for (sigma, stable) in data {
        let b = &mut bins[bin_of(sigma, dsigma)];
        b.total += 1;
        b.decided += 1;
        b.stable += u64::from(stable);
        b.sigma_zero += u64::from(sigma <= 0.0);
    }
    let th = threshold_from_bins(&bins, dsigma).unwrap_or(f64::NAN);
    (bins, th)
}

/// Which plant the closed loop runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlantModel {
    /// The bench's plant: nonlinear 6-DoF rigid body, motor lag, drag (as `bench sim`).
    #[default]
    Nonlinear,
    /// The seed's linear model (3): double integrators ẍ = M⁻¹(u − d), u = B_f f, no lag.
    Linear,
}

/// The stability criterion. A point is stable when the state has stayed within the
/// convergence tolerances of the reference for `hold_s` by the end of the horizon; it is
/// unstable as soon as it leaves the divergence bounds or touches the ground.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StabilityCriterion {
    pub horizon_s: f64,
    /// How long the state must stay within tolerance to count as converged.
    pub hold_s: f64,
    /// Altitude error (M1, M2), m.
    pub tol_altitude_m: f64,
    /// Vertical speed error (M3: from the commanded descent rate), m/s.
    pub tol_climb_mps: f64,
    /// Tilt, degrees.
    pub tol_tilt_deg: f64,
    /// Roll and pitch rate (and yaw rate in M1), rad/s.
    pub tol_rate_radps: f64,
    /// Heading error in M1, degrees.
    pub tol_yaw_deg: f64,
    /// Divergence bounds.
    pub max_tilt_deg: f64,
    pub max_altitude_error_m: f64,
    /// M3: vertical speed error from the commanded descent, m/s.
    pub max_climb_error_mps: f64,
    pub max_yaw_error_deg: f64,
    pub max_rate_radps: f64,
    /// Settled off the reference: vertical speed error (m/s) and body rates (rad/s) below
    /// `settled_rate` for `settle_s`, while outside tolerance by an amount that shrank by
    /// less than `settle_shrink` (relative) over that window. A bounded equilibrium off the
    /// reference (an integrator at its limit) will not converge: stop it early. A slow mode
    /// still converging shrinks by exp(−settle_s/τ), so only τ ≳ 100 s could pass for
    /// settled.
    pub settled_rate: f64,
    pub settle_s: f64,
    pub settle_shrink: f64,
    /// Stop a point as soon as it is clearly stable (turn off to check that this changes
    /// nothing).
    pub early_exit: bool,
}

impl Default for StabilityCriterion {
    fn default() -> Self {
        StabilityCriterion {
            horizon_s: 30.0,
            hold_s: 0.5,
            tol_altitude_m: 0.05,
            tol_climb_mps: 0.05,
            tol_tilt_deg: 2.0,
            tol_rate_radps: 0.1,
            tol_yaw_deg: 2.0,
            max_tilt_deg: 60.0,
            max_altitude_error_m: 2.0,
            max_climb_error_mps: 1.0,
            max_yaw_error_deg: 90.0,
            max_rate_radps: 50.0,
            settled_rate: 0.005,
            settle_s: 2.0,
            settle_shrink: 0.02,
            early_exit: true,
        }
    }
}

/// Why a simulated point is unstable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Unstable {
    /// σ = 0: outside Ω, uncontrollable by Theorem 1; not simulated.
    OutsideOmega,
    GroundContact,
    Tilt,
    Altitude,
    Yaw,
    Rates,
    NonFinite,
    /// Bounded, but not within tolerance of the reference by the end of the horizon.
    NotConverged,
    /// Came to rest off the reference (early exit).
    Settled,
}

impl Unstable {
    pub const ALL: [Unstable; 9] = [
        Unstable::OutsideOmega,
        Unstable::GroundContact,
        Unstable::Tilt,
        Unstable::Altitude,
        Unstable::Yaw,
        Unstable::Rates,
        Unstable::NonFinite,
        Unstable::NotConverged,
        Unstable::Settled,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Unstable::OutsideOmega => "outside_omega",
            Unstable::GroundContact => "ground_contact",
            Unstable::Tilt => "tilt",
            Unstable::Altitude => "altitude",
            Unstable::Yaw => "yaw",
            Unstable::Rates => "rates",
            Unstable::NonFinite => "non_finite",
            Unstable::NotConverged => "not_converged",
            Unstable::Settled => "settled_off_reference",
        }
    }
}

/// The closed loop's verdict at one point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Stable,
    Unstable(Unstable),
    /// Not simulated: the run was interrupted first.
    Skipped,
}

/// One point's result: σ, its bin, the verdict and the cycles simulated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointResult {
    pub sigma: f64,
    pub bin: u32,
    pub outcome: Outcome,
    pub cycles: u32,
}

/// The true state the criterion judges, from either plant.
#[derive(Debug, Clone, Copy)]
struct Observed {
    altitude_m: f64,
    climb_mps: f64,
    euler: [f64; 3],
    rates: [f64; 3],
    tilt_deg: f64,
    grounded: bool,
}

fn wrap(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    a - two_pi * ((a + std::f64::consts::PI) / two_pi).floor()
}

/// The per-cycle judgement of [`StabilityCriterion`].
#[derive(Debug, Clone)]
struct Judge {
    c: StabilityCriterion,
    mode: Mode,
    h0: f64,
    descent_mps: f64,
    yaw_ref: f64,
    hold_cycles: u32,
    settle_cycles: u32,
    /// Consecutive cycles within tolerance.
    streak: u32,
    /// Consecutive cycles at rest outside tolerance, and the excess when that began.
    settled_streak: u32,
    settled_from: f64,
}

impl Judge {
    fn new(c: StabilityCriterion, mode: Mode, h0: f64, descent_mps: f64, yaw_ref: f64, rate_hz: u32) -> Self {
        let cycles = |t: f64| ((t * f64::from(rate_hz)).round() as u32).max(1);
        Judge {
            c,
            mode,
            h0,
            descent_mps,
            yaw_ref,
            hold_cycles: cycles(c.hold_s),
            settle_cycles: cycles(c.settle_s),
            streak: 0,
            settled_streak: 0,
            settled_from: 0.0,
        }
    }

    /// `Some` once the verdict is known.
    fn step(&mut self, t_s: f64, o: &Observed) -> Option<Outcome> {
        let c = &self.c;
        let finite = o.altitude_m.is_finite()
            && o.climb_mps.is_finite()
            && o.euler.iter().chain(&o.rates).all(|v| v.is_finite())
            && o.tilt_deg.is_finite();
        if !finite {
            return Some(Outcome::Unstable(Unstable::NonFinite));
        }
        if o.grounded {
            return Some(Outcome::Unstable(Unstable::GroundContact));
        }
        // M3 tracks a descent at the controller's rate; M1 and M2 hold the initial altitude.
        let (h_ref, climb_ref) =
            if self.mode == Mode::M3 { (self.h0 - self.descent_mps * t_s, -self.descent_mps) } else { (self.h0, 0.0) };
        let h_err = o.altitude_m - h_ref;
        let climb_err = o.climb_mps - climb_ref;
        if o.tilt_deg > c.max_tilt_deg {
            return Some(Outcome::Unstable(Unstable::Tilt));
        }
        // M3 descends: it diverges when its sink rate runs away, not its height.
        let off = if self.mode == Mode::M3 {
            climb_err.abs() > c.max_climb_error_mps
        } else {
            h_err.abs() > c.max_altitude_error_m
        };
        if off {
            return Some(Outcome::Unstable(Unstable::Altitude));
        }
        if o.rates.iter().any(|r| r.abs() > c.max_rate_radps) {
            return Some(Outcome::Unstable(Unstable::Rates));
        }
        // M2 and M3 give up yaw: any heading and a bounded spin are fine.
        let yaw = self.mode == Mode::M1;
        let yaw_err = wrap(o.euler[2] - self.yaw_ref).to_degrees();
        if yaw && yaw_err.abs() > c.max_yaw_error_deg {
            return Some(Outcome::Unstable(Unstable::Yaw));
        }
        // Largest position-like error in units of its tolerance: ≤ 1 is within tolerance.
        // M3's reference is a descent rate, not a height: its altitude only has to stay
        // within the divergence bound of the descent profile.
        let mut excess = o.tilt_deg / c.tol_tilt_deg;
        if self.mode != Mode::M3 {
            excess = excess.max(h_err.abs() / c.tol_altitude_m);
        }
        let mut rates_ok = o.rates[0].abs() <= c.tol_rate_radps && o.rates[1].abs() <= c.tol_rate_radps;
        let mut at_rest = climb_err.abs() <= c.settled_rate
            && o.rates[0].abs() <= c.settled_rate
            && o.rates[1].abs() <= c.settled_rate;
        if yaw {
            excess = excess.max(yaw_err.abs() / c.tol_yaw_deg);
            rates_ok &= o.rates[2].abs() <= c.tol_rate_radps;
            at_rest &= o.rates[2].abs() <= c.settled_rate;
        }
        let within = excess <= 1.0 && climb_err.abs() <= c.tol_climb_mps && rates_ok;
        self.streak = if within { self.streak + 1 } else { 0 };
        if at_rest && !within {
            if self.settled_streak == 0 {
                self.settled_from = excess;
            }
            self.settled_streak += 1;
        } else {
            self.settled_streak = 0;
        }
        if !c.early_exit {
            return None;
        }
        if self.streak >= self.hold_cycles {
            return Some(Outcome::Stable);
        }
        if self.settled_streak >= self.settle_cycles {
            if excess >= (1.0 - c.settle_shrink) * self.settled_from {
                return Some(Outcome::Unstable(Unstable::Settled));
            }
            // Still shrinking: look again over the next window.
            self.settled_streak = 0;
        }
        None
    }

    fn at_horizon(&self) -> Outcome {
        if self.streak >= self.hold_cycles { Outcome::Stable } else { Outcome::Unstable(Unstable::NotConverged) }
    }
}

/// The mode whose controller flies a model's threshold runs.
pub fn mode_of(model: Model) -> Mode {
    match model {
        Model::M1 => Mode::M1,
        Model::M2 => Mode::M2,
        Model::M3 => Mode::M3,
    }
}

/// Everything a threshold run needs besides the grid.
#[derive(Debug, Clone)]
pub struct ThresholdSetup {
    /// Airframe, rate, plant, sensor and controller settings (faults and expectations are
    /// ignored). The controller's mode is forced to the model's.
    pub base: Scenario,
    pub model: Model,
    pub plant_model: PlantModel,
    pub criterion: StabilityCriterion,
}

/// The sensors of a threshold run when no scenario gives them: exact, so that each point
/// is a pure function of d.
pub fn exact_sensors() -> SensorParams {
    SensorParams {
        noise_altitude_m: 0.0,
        noise_vertical_speed_mps: 0.0,
        noise_angle_rad: 0.0,
        noise_rate_radps: 0.0,
        bias: [0.0; 4],
        delay_cycles: 0,
    }
}

/// A base scenario for an airframe: bench defaults, hover at 1 m (the seed's h_c), exact
/// sensors, at `rate_hz`.
pub fn default_base(airframe: Airframe, airframe_path: std::path::PathBuf, rate_hz: u32) -> Scenario {
    Scenario {
        name: format!("threshold-{}", airframe.name),
        path: airframe_path.clone(),
        airframe_path,
        airframe,
        duration_s: 3.0,
        rate_hz,
        seed: 0,
        initial: Default::default(),
        plant: Default::default(),
        sensors: exact_sensors(),
        controller: Default::default(),
        observer: Default::default(),
        monitor: Default::default(),
        faults: Vec::new(),
        expect: Vec::new(),
        can: None,
    }
}

impl ThresholdSetup {
    pub fn new(
        mut base: Scenario,
        model: Model,
        plant_model: PlantModel,
        criterion: StabilityCriterion,
    ) -> Result<Self, ThresholdError> {
        if !(250..=10_000).contains(&base.rate_hz) {
            return Err(ThresholdError::Rate(base.rate_hz));
        }
        if !(criterion.horizon_s.is_finite() && criterion.horizon_s > 0.0 && criterion.horizon_s <= 600.0) {
            return Err(ThresholdError::Horizon(criterion.horizon_s));
        }
        base.faults.clear();
        base.expect.clear();
        base.duration_s = criterion.horizon_s;
        // The monitor never switches: the run forces the model's mode every cycle.
        base.controller.switching = true;
        base.controller.altitude_ref_m = None;
        if model == Model::M3 {
            // High enough that the descent stays airborne over the horizon even at the
            // largest sink rate that is not yet divergence.
            base.initial.altitude_m +=
                (base.controller.descent_rate_mps + criterion.max_climb_error_mps) * criterion.horizon_s + 1.0;
        }
        // Fails early (e.g. a singular allocation) rather than at every point.
        PlantLoop::new(&base)?;
        Ok(ThresholdSetup { base, model, plant_model, criterion })
    }

    fn cycles(&self) -> u64 {
        (self.criterion.horizon_s * f64::from(self.base.rate_hz)).round().max(1.0) as u64
    }

    fn judge(&self) -> Judge {
        let s = &self.base;
        Judge::new(
            self.criterion,
            mode_of(self.model),
            s.initial.altitude_m,
            s.controller.descent_rate_mps,
            s.initial.yaw_deg.to_radians(),
            s.rate_hz,
        )
    }

    /// Simulate the closed loop at one disturbance: the verdict and the cycles it took.
    pub fn simulate(&self, d: &Vector4<f64>) -> Result<(Outcome, u32), SimError> {
        match self.plant_model {
            PlantModel::Nonlinear => self.simulate_nonlinear(d),
            PlantModel::Linear => self.simulate_linear(d),
        }
    }

    fn simulate_nonlinear(&self, d: &Vector4<f64>) -> Result<(Outcome, u32), SimError> {
        let fault = disturbance_fault(d, &self.base.airframe);
        let mode = mode_of(self.model);
        let mut plant = PlantLoop::new(&self.base)?;
        let mut judge = self.judge();
        let n = self.cycles();
        for k in 0..n {
            let faults = if k == 0 { std::slice::from_ref(&fault) } else { &[] };
            let out = plant.cycle(k, faults, Some(mode));
            let o = Observed {
                altitude_m: -out.position_ned[2],
                climb_mps: -out.velocity_ned[2],
                euler: out.euler,
                rates: out.rates,
                tilt_deg: out.tilt_deg,
                grounded: out.contact != Contact::Airborne,
            };
            if let Some(v) = judge.step(out.t_s, &o) {
                return Ok((v, (k + 1) as u32));
            }
        }
        Ok((judge.at_horizon(), n as u32))
    }

    /// Model (3): x = [h, φ, θ, ψ] with ẍ = M⁻¹(u − d) (altitude up), M = diag(m, J), and
    /// u = B_f f from the same controller and allocation. Exact for inputs held over dt.
    fn simulate_linear(&self, d: &Vector4<f64>) -> Result<(Outcome, u32), SimError> {
        let s = &self.base;
        let a = &s.airframe;
        let dt = s.dt();
        let yaw0 = s.initial.yaw_deg.to_radians();
        let mut ctl = FlightController::new(a, s.controller, dt, s.initial.altitude_m, yaw0)?;
        ctl.set_mode(mode_of(self.model), yaw0);
        let b: SMatrix<f64, 4, MAX_ROTORS> = a.effectiveness();
        let mass = [a.mass_kg, a.inertia_kgm2[0], a.inertia_kgm2[1], a.inertia_kgm2[2]];
        let mut x = [s.initial.altitude_m, 0.0, 0.0, yaw0];
        let mut v = [0.0; 4];
        let mut judge = self.judge();
        let n = self.cycles();
        for k in 0..n {
            let sensed =
                Sensed { altitude_m: x[0], climb_mps: v[0], euler: [x[1], x[2], x[3]], rates: [v[1], v[2], v[3]] };
            let f: Thrusts = ctl.update(&sensed).f_cmd;
            let u = b * f;
            for i in 0..4 {
                let acc = (u[i] - d[i]) / mass[i];
                x[i] += v[i] * dt + 0.5 * acc * dt * dt;
                v[i] += acc * dt;
            }
            let tilt = (x[1].cos() * x[2].cos()).clamp(-1.0, 1.0).acos().to_degrees();
            let o = Observed {
                altitude_m: x[0],
                climb_mps: v[0],
                euler: [x[1], x[2], x[3]],
                rates: [v[1], v[2], v[3]],
                tilt_deg: tilt,
                grounded: x[0] <= 0.0,
            };
            if let Some(verdict) = judge.step((k + 1) as f64 * dt, &o) {
                return Ok((verdict, (k + 1) as u32));
            }
        }
        Ok((judge.at_horizon(), n as u32))
    }
}

/// The result of a threshold run.
#[derive(Debug, Clone)]
pub struct ThresholdRun {
    pub grid: Grid,
    pub dsigma: f64,
    /// Per grid point, in grid-index order.
    pub points: Vec<PointResult>,
    pub bins: Vec<BinTally>,
    /// Algorithm 1's σ_th; `None` if an interruption left it undetermined.
    pub sigma_th: Option<f64>,
    /// Points simulated (σ > 0 and not skipped).
    pub simulated: u64,
    /// Points with σ > 0 that were to be simulated.
    pub to_simulate: u64,
    pub interrupted: bool,
}

impl ThresholdRun {
    /// How many points were unstable for each reason (σ = 0 included).
    pub fn unstable_reasons(&self) -> Vec<(Unstable, u64)> {
        let mut counts = [0u64; Unstable::ALL.len()];
        for p in &self.points {
            if let Outcome::Unstable(u) = p.outcome {
                counts[Unstable::ALL.iter().position(|x| *x == u).unwrap_or(0)] += 1;
            }
        }
        Unstable::ALL.iter().copied().zip(counts).filter(|(_, c)| *c > 0).collect()
    }

    /// Total plant cycles simulated.
    pub fn cycles(&self) -> u64 {
        self.points.iter().map(|p| u64::from(p.cycles)).sum()
    }
}

/// What [`run_threshold`] reports as it goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// This many points are to be simulated (σ > 0).
    Planned(u64),
    /// This many more are done.
    Done(u64),
}

/// σ of every grid point, in grid order (parallel; each point on its own).
pub fn sigmas(grid: &Grid, airframe: &Airframe) -> Result<Vec<f64>, ThresholdError> {
    let auth = Authority::new(airframe, &[1.0; MAX_ROTORS]).map_err(SimError::from)?;
    let th = airframe.sigma_th;
    Ok((0..grid.len())
        .into_par_iter()
        .map(|i| auth.evaluate(grid.model, &grid.disturbance(i, airframe), th[grid.model.index()]).sigma)
        .collect())
}

/// The whole of Algorithm 1 over a grid, on the current rayon pool. `progress` hears the
/// number of points to simulate, then each one as it finishes; `cancel` is checked before each point, and a cancelled run returns its
/// partial table.
pub fn run_threshold(
    setup: &ThresholdSetup,
    grid: &Grid,
    dsigma: f64,
    progress: &(dyn Fn(Progress) + Sync),
    cancel: &AtomicBool,
) -> Result<ThresholdRun, ThresholdError> {
    if !(dsigma > 0.0 && dsigma <= 1.0) {
        return Err(ThresholdError::Dsigma(dsigma));
    }
    if grid.model != setup.model {
        return Err(ThresholdError::BoxAxes { model: setup.model, want: setup.model.rows().len(), got: grid.axes() });
    }
    let airframe = &setup.base.airframe;
    let sigma = sigmas(grid, airframe)?;
    let mut points: Vec<PointResult> = sigma
        .iter()
        .map(|&s| PointResult {
            sigma: s,
            bin: bin_of(s, dsigma) as u32,
            // σ = 0 (and NaN): outside Ω, Theorem 1; not simulated.
            outcome: if s > 0.0 { Outcome::Skipped } else { Outcome::Unstable(Unstable::OutsideOmega) },
            cycles: 0,
        })
        .collect();
    // Top bin first, as Algorithm 1 walks them, in blocks run one after the other (each in
    // parallel): an interrupted run has every block before the last one done, so its upper
    // bins are whole. A block is large enough that the wait at its end costs little.
    let mut order: Vec<usize> = (0..points.len()).filter(|&i| points[i].sigma > 0.0).collect();
    order.sort_by_key(|&i| (points[i].bin, i));
    progress(Progress::Planned(order.len() as u64));
    let mut simulated = 0;
    for block in order.chunks(BLOCK) {
        if cancel.load(Ordering::Relaxed) {
            break;
        }
        let results: Vec<Result<Option<(Outcome, u32)>, SimError>> = block
            .par_iter()
            .map(|&i| {
                if cancel.load(Ordering::Relaxed) {
                    return Ok(None);
                }
                let r = setup.simulate(&grid.disturbance(i, airframe))?;
                progress(Progress::Done(1));
                Ok(Some(r))
            })
            .collect();
        for (&i, r) in block.iter().zip(results) {
            if let Some((outcome, cycles)) = r? {
                points[i].outcome = outcome;
                points[i].cycles = cycles;
                simulated += 1;
            }
        }
    }
    let mut bins = empty_bins(dsigma);
    for p in &points {
        let b = &mut bins[p.bin as usize];
        b.total += 1;
        match p.outcome {
            Outcome::Stable => {
                b.stable += 1;
                b.decided += 1;
            }
            Outcome::Unstable(u) => {
                b.decided += 1;
                b.sigma_zero += u64::from(u == Unstable::OutsideOmega);
            }
            Outcome::Skipped => {}
        }
    }
    let to_simulate = order.len() as u64;
    Ok(ThresholdRun {
        grid: grid.clone(),
        dsigma,
        sigma_th: threshold_from_bins(&bins, dsigma),
        points,
        bins,
        simulated,
        to_simulate,
        interrupted: simulated < to_simulate,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edges_are_the_decimal_doubles() {
        assert_eq!(bin_edge(6, 0.1), 0.4);
        assert_eq!(bin_edge(7, 0.1), 0.3);
        assert_eq!(bin_edge(10, 0.1), 0.0);
        assert_eq!(bin_edge(-1, 0.1), 1.1);
        assert_eq!(bin_count(0.1), 11);
        assert_eq!(last_checked_bin(0.1), 10);
        assert_eq!(bin_count(0.3), 5);
        assert_eq!(last_checked_bin(0.3), 3);
    }

    #[test]
    fn sigma_on_an_edge_goes_to_the_bin_above_it() {
        assert_eq!(bin_of(1.0, 0.1), 0);
        assert_eq!(bin_of(0.4, 0.1), 6);
        assert_eq!(bin_of(0.4 - 1e-13, 0.1), 6);
        assert_eq!(bin_of(0.4 + 1e-13, 0.1), 6);
        assert_eq!(bin_of(0.399_999, 0.1), 7);
        assert_eq!(bin_of(0.3, 0.1), 7);
        assert_eq!(bin_of(0.7, 0.1), 3);
        assert_eq!(bin_of(0.0, 0.1), 10);
        assert_eq!(bin_of(f64::NAN, 0.1), 10);
        assert_eq!(bin_of(0.05, 0.3), 4);
        assert_eq!(bin_of(0.1, 0.3), 3);
    }
}
