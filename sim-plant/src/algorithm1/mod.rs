//! Algorithm 1 of the seed (§3.3, "Threshold value determination"): grid the disturbance
//! box, compute σ at every grid point, simulate the closed loop at every point with σ > 0,
//! bin the points by σ in steps of Δσ and walk the bins from the top: σ_th is the lower edge
//! of the last bin in which every point was stable.
//!
//! - `binning`: the bins and the stopping rule, pure (no simulation).
//! - `stability`: when a simulated point counts as stable.
//! - `grid`: the disturbance grid and how a grid point becomes a plant disturbance.
//! - `setup`: the closed loop a point is simulated on.
//! - `runner`: the whole algorithm over a grid, in parallel.

mod binning;
mod error;
mod grid;
mod runner;
mod setup;
mod stability;

pub use binning::{
    BinTally, EDGE_SNAP, algorithm1, bin_count, bin_edge, bin_of, empty_bins, last_checked_bin, threshold_from_bins,
};
pub use error::ThresholdError;
pub use grid::{Grid, MAX_POINTS, axis_names, bounding_box, disturbance_fault};
pub use runner::{DECIDE_BLOCK, PointResult, Progress, ThresholdRun, Walk, run_algorithm1, run_threshold, sigmas};
pub use setup::{PlantModel, ThresholdSetup, default_base, exact_sensors};
pub use stability::{Outcome, StabilityCriterion, Unstable};
