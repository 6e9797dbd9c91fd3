//! Errors of a threshold run. Each bad setting names the field of the grid, setup or run at
//! fault; a front end can put its own name for that field in the message with
//! [`ThresholdError::describe`] (the CLI shows its flags).

use std::fmt;

use monitor::Model;

use super::grid::MAX_POINTS;
use crate::closed_loop::SimError;

/// Display and `source` are by hand: the message comes from [`describe`](Self::describe), and
/// a simulation error stays transparent (its own message and source).
#[derive(Debug)]
pub enum ThresholdError {
    /// `nd`: fewer than 2 points per axis.
    Nd(usize),
    /// `nd`: the grid would have more than [`MAX_POINTS`] points.
    TooManyPoints {
        nd: usize,
        axes: usize,
        points: u128,
    },
    /// `dsigma`: Δσ outside (0, 1].
    Dsigma(f64),
    /// `bounds`: not one range per axis of the model.
    BoxAxes {
        model: Model,
        want: usize,
        got: usize,
    },
    /// `bounds`: a range that is not finite or has LO > HI (`axis` counts from 1).
    BoxRange {
        axis: usize,
        lo: f64,
        hi: f64,
    },
    /// `model`: the grid is for another model than the setup.
    Model {
        setup: Model,
        grid: Model,
    },
    /// `horizon_s` of the stability criterion.
    Horizon(f64),
    /// `rate_hz` of the base scenario.
    Rate(u32),
    Sim(SimError),
}

impl ThresholdError {
    /// The field at fault; `None` for a simulation error.
    pub fn field(&self) -> Option<&'static str> {
        Some(match self {
            ThresholdError::Nd(_) | ThresholdError::TooManyPoints { .. } => "nd",
            ThresholdError::Dsigma(_) => "dsigma",
            ThresholdError::BoxAxes { .. } | ThresholdError::BoxRange { .. } => "bounds",
            ThresholdError::Model { .. } => "model",
            ThresholdError::Horizon(_) => "horizon_s",
            ThresholdError::Rate(_) => "rate_hz",
            ThresholdError::Sim(_) => return None,
        })
    }

    /// The message, with `name` standing for the field (the `Display` form uses
    /// [`field`](Self::field)). A simulation error ignores `name`.
    pub fn describe(&self, name: &str) -> String {
        match self {
            ThresholdError::Nd(nd) => {
                format!("{name}: {nd} points per axis; need at least 2 (the endpoints are included)")
            }
            ThresholdError::TooManyPoints { nd, axes, points } => {
                format!("{name} {nd}: {points} grid points on {axes} axes exceeds the limit of {MAX_POINTS}")
            }
            ThresholdError::Dsigma(ds) => format!("{name}: {ds} outside (0, 1]"),
            ThresholdError::BoxAxes { model, want, got } => {
                format!("{name}: model {model} has {want} axes, got {got} ranges")
            }
            ThresholdError::BoxRange { axis, lo, hi } => {
                format!("{name}: axis {axis} range {lo}..{hi} is not finite with LO ≤ HI")
            }
            ThresholdError::Model { setup, grid } => {
                format!("{name}: the grid is for {grid}, the closed loop for {setup}")
            }
            ThresholdError::Horizon(h) => format!("{name}: {h} must be finite and in (0, 600]"),
            ThresholdError::Rate(hz) => format!("{name}: {hz} Hz outside 250..=10000"),
            ThresholdError::Sim(e) => e.to_string(),
        }
    }
}

impl fmt::Display for ThresholdError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.describe(self.field().unwrap_or_default()))
    }
}

impl std::error::Error for ThresholdError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ThresholdError::Sim(e) => e.source(),
            _ => None,
        }
    }
}

impl From<SimError> for ThresholdError {
    fn from(e: SimError) -> Self {
        ThresholdError::Sim(e)
    }
}
