//! The disturbance grid Ξ (Algorithm 1, step 1) and how a grid point reaches the plant.
//!
//! The lumped disturbance d is in input space, `[thrust N, τx, τy, τz N·m]`: the vehicle
//! trims when its rotors produce u = B_f f = d. In the plant it becomes a constant external
//! body wrench (a `FaultKind::Disturbance` from t = 0): force `(0, 0, d₁ − m g)` along body z
//! (down: a thrust deficit) and torque `−(d₂, d₃, d₄)`, so that trim needs exactly u = d.

use hil_harness::Airframe;
use hil_harness::config::scenario::FaultKind;
use monitor::Model;
use nalgebra::Vector4;

use super::error::ThresholdError;

/// Grids larger than this are refused: the per-point results alone would take gigabytes.
pub const MAX_POINTS: usize = 20_000_000;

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
