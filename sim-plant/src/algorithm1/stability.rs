//! When a simulated point counts as stable (Algorithm 1, step 8): the criterion, and the
//! judge that applies it cycle by cycle to the true state of either plant.

use monitor::Mode;
use monitor::linalg::wrap_angle;
use serde::Serialize;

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

/// The true state the criterion judges, from either plant.
#[derive(Debug, Clone, Copy)]
pub(super) struct Observed {
    pub(super) altitude_m: f64,
    pub(super) climb_mps: f64,
    pub(super) euler: [f64; 3],
    pub(super) rates: [f64; 3],
    /// cos of the tilt: its acos is taken only where the exact angle matters.
    pub(super) cos_tilt: f64,
    pub(super) grounded: bool,
}

/// The per-cycle judgement of [`StabilityCriterion`].
#[derive(Debug, Clone)]
pub(super) struct Judge {
    c: StabilityCriterion,
    mode: Mode,
    h0: f64,
    descent_mps: f64,
    yaw_ref: f64,
    hold_cycles: u32,
    settle_cycles: u32,
    /// A tilt with a cosine at or above this is below both the tolerance and the bound.
    cos_fast: f64,
    /// Consecutive cycles within tolerance.
    streak: u32,
    /// Consecutive cycles at rest outside tolerance, and the excess when that began.
    settled_streak: u32,
    settled_from: f64,
}

impl Judge {
    pub(super) fn new(
        c: StabilityCriterion,
        mode: Mode,
        h0: f64,
        descent_mps: f64,
        yaw_ref: f64,
        rate_hz: u32,
    ) -> Self {
        let cycles = |t: f64| ((t * f64::from(rate_hz)).round() as u32).max(1);
        // 0.1 % below the smaller angle: far more than acos's rounding.
        let fast_deg = c.tol_tilt_deg.min(c.max_tilt_deg) * 0.999;
        let cos_fast = if fast_deg > 0.0 && fast_deg < 90.0 { fast_deg.to_radians().cos() } else { f64::INFINITY };
        Judge {
            c,
            mode,
            h0,
            descent_mps,
            yaw_ref,
            hold_cycles: cycles(c.hold_s),
            settle_cycles: cycles(c.settle_s),
            cos_fast,
            streak: 0,
            settled_streak: 0,
            settled_from: 0.0,
        }
    }

    /// `Some` once the verdict is known.
    pub(super) fn step(&mut self, t_s: f64, o: &Observed) -> Option<Outcome> {
        let c = &self.c;
        let finite = o.altitude_m.is_finite()
            && o.climb_mps.is_finite()
            && o.euler.iter().chain(&o.rates).all(|v| v.is_finite())
            && !o.cos_tilt.is_nan();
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
        let tilt_deg = || crate::dynamics::tilt_of_cos(o.cos_tilt).to_degrees();
        let mut tilt = (o.cos_tilt < self.cos_fast).then(tilt_deg);
        if tilt.is_some_and(|t| t > c.max_tilt_deg) {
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
        let yaw_err = wrap_angle(o.euler[2] - self.yaw_ref).to_degrees();
        if yaw && yaw_err.abs() > c.max_yaw_error_deg {
            return Some(Outcome::Unstable(Unstable::Yaw));
        }
        // Largest position-like error in units of its tolerance: ≤ 1 is within tolerance.
        // M3's reference is a descent rate, not a height: its altitude only has to stay
        // within the divergence bound of the descent profile.
        // The tilt's share is taken last: without it (`tilt` None) it is below 1.
        let mut others = 0.0_f64;
        if self.mode != Mode::M3 {
            others = others.max(h_err.abs() / c.tol_altitude_m);
        }
        let mut rates_ok = o.rates[0].abs() <= c.tol_rate_radps && o.rates[1].abs() <= c.tol_rate_radps;
        let mut at_rest = climb_err.abs() <= c.settled_rate
            && o.rates[0].abs() <= c.settled_rate
            && o.rates[1].abs() <= c.settled_rate;
        if yaw {
            others = others.max(yaw_err.abs() / c.tol_yaw_deg);
            rates_ok &= o.rates[2].abs() <= c.tol_rate_radps;
            at_rest &= o.rates[2].abs() <= c.settled_rate;
        }
        let excess_of = |t: f64| (t / c.tol_tilt_deg).max(others);
        let excess_within = tilt.map_or(others <= 1.0, |t| excess_of(t) <= 1.0);
        let within = excess_within && climb_err.abs() <= c.tol_climb_mps && rates_ok;
        // Settling compares the exact excess: only then is the acos needed.
        let excess = if at_rest && !within { excess_of(*tilt.get_or_insert_with(tilt_deg)) } else { f64::NAN };
        self.count(within, at_rest, excess)
    }

    /// The streaks over time: within tolerance for `hold_s` is stable, at rest off the
    /// reference for `settle_s` with an `excess` that no longer shrinks is settled.
    fn count(&mut self, within: bool, at_rest: bool, excess: f64) -> Option<Outcome> {
        let c = &self.c;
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

    pub(super) fn at_horizon(&self) -> Outcome {
        if self.streak >= self.hold_cycles { Outcome::Stable } else { Outcome::Unstable(Unstable::NotConverged) }
    }
}
