//! The whole of Algorithm 1 over a grid: σ at every point, then the closed loop at every
//! point with σ > 0, top bin first, in parallel on the current rayon pool.

use std::sync::atomic::{AtomicBool, Ordering};

use hil_harness::{Airframe, MAX_ROTORS};
use monitor::Authority;
use rayon::prelude::*;

use super::binning::{BinTally, bin_of, empty_bins, threshold_from_bins};
use super::error::ThresholdError;
use super::grid::Grid;
use super::setup::ThresholdSetup;
use super::stability::{Outcome, Unstable};
use crate::closed_loop::SimError;

/// Points simulated per parallel block (see [`run_threshold`]).
const BLOCK: usize = 1024;

/// One point's result: σ, its bin, the verdict and the cycles simulated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointResult {
    pub sigma: f64,
    /// Index into [`ThresholdRun::bins`].
    pub bin: u32,
    pub outcome: Outcome,
    pub cycles: u32,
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

    /// Definition 2 over the points judged so far: (grid index, σ) of the unstable point with
    /// the largest σ, and whether every point with σ > 0 was judged (else a lower bound).
    pub fn definition2(&self) -> Option<(usize, f64, bool)> {
        let judged =
            self.points.iter().enumerate().map(|(i, p)| (i, p.sigma, matches!(p.outcome, Outcome::Unstable(_))));
        let complete = !self.interrupted
            && self.simulated == self.to_simulate
            && self.points.iter().all(|p| p.outcome != Outcome::Skipped);
        super::binning::definition2(judged).map(|(i, s)| (i, s, complete))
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

/// How far Algorithm 1 is walked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Walk {
    /// Every point with σ > 0: the whole of Table 2.
    Table,
    /// The bins from the top until the first with an unstable point, which decides σ_th
    /// (steps 4–14 need no more). Within a bin the lowest σ first, the likeliest to fail, in
    /// blocks of [`DECIDE_BLOCK`]: a bin stops at the end of the block that found one, so
    /// which points ran does not depend on the thread count.
    Decide,
}

/// Points simulated per parallel block when deciding σ_th: small, so that a bin stops soon
/// after its first unstable point; large enough to keep every core busy.
pub const DECIDE_BLOCK: usize = 64;

/// The whole of Algorithm 1 over a grid (the full table), on the current rayon pool.
pub fn run_threshold(
    setup: &ThresholdSetup,
    grid: &Grid,
    dsigma: f64,
    progress: &(dyn Fn(Progress) + Sync),
    cancel: &AtomicBool,
) -> Result<ThresholdRun, ThresholdError> {
    run_algorithm1(setup, grid, dsigma, Walk::Table, progress, cancel)
}

/// Algorithm 1 over a grid, on the current rayon pool, walked as `walk` says. `progress`
/// hears the number of points to simulate (again, growing, as `Decide` enters each bin), then
/// each one as it finishes; `cancel` is checked before each point, and a cancelled run
/// returns its partial table.
pub fn run_algorithm1(
    setup: &ThresholdSetup,
    grid: &Grid,
    dsigma: f64,
    walk: Walk,
    progress: &(dyn Fn(Progress) + Sync),
    cancel: &AtomicBool,
) -> Result<ThresholdRun, ThresholdError> {
    if !(dsigma > 0.0 && dsigma <= 1.0) {
        return Err(ThresholdError::Dsigma(dsigma));
    }
    if grid.model != setup.model {
        return Err(ThresholdError::Model { setup: setup.model, grid: grid.model });
    }
    let sigma = sigmas(grid, &setup.base.airframe)?;
    let mut points = unsimulated(&sigma, dsigma);
    let order = walk_order(&points, walk);
    let has_zero = bins_with_zero(&points, dsigma);
    let walker = Walker { setup, grid, walk, progress, cancel };
    let Walked { planned, simulated, cancelled } = walker.simulate(&order, &has_zero, &mut points)?;
    let bins = tally(&points, dsigma);
    let to_simulate = match walk {
        Walk::Table => order.len() as u64,
        Walk::Decide if cancelled => planned.max(simulated + 1),
        Walk::Decide => simulated,
    };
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

/// Every point binned by its σ, none simulated yet.
fn unsimulated(sigma: &[f64], dsigma: f64) -> Vec<PointResult> {
    sigma
        .iter()
        .map(|&s| PointResult {
            sigma: s,
            bin: bin_of(s, dsigma) as u32,
            // σ = 0 (and NaN): outside Ω, Theorem 1; not simulated.
            outcome: if s > 0.0 { Outcome::Skipped } else { Outcome::Unstable(Unstable::OutsideOmega) },
            cycles: 0,
        })
        .collect()
}

/// The points to simulate (σ > 0), top bin first, as Algorithm 1 walks them.
fn walk_order(points: &[PointResult], walk: Walk) -> Vec<usize> {
    let mut order: Vec<usize> = (0..points.len()).filter(|&i| points[i].sigma > 0.0).collect();
    match walk {
        Walk::Table => order.sort_by_key(|&i| (points[i].bin, i)),
        Walk::Decide => order.sort_by(|&a, &b| {
            (points[a].bin, points[a].sigma, a).partial_cmp(&(points[b].bin, points[b].sigma, b)).expect("σ > 0")
        }),
    }
    order
}

/// Bins that hold a σ = 0 point are unstable without a simulation.
fn bins_with_zero(points: &[PointResult], dsigma: f64) -> Vec<bool> {
    let mut has_zero = vec![false; empty_bins(dsigma).len()];
    for p in points.iter().filter(|p| p.sigma.is_nan() || p.sigma <= 0.0) {
        has_zero[p.bin as usize] = true;
    }
    has_zero
}

/// Each bin's count of points, decided and stable ones.
fn tally(points: &[PointResult], dsigma: f64) -> Vec<BinTally> {
    let mut bins = empty_bins(dsigma);
    for p in points {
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
    bins
}

/// What one walk of the points needs besides them.
struct Walker<'a> {
    setup: &'a ThresholdSetup,
    grid: &'a Grid,
    walk: Walk,
    progress: &'a (dyn Fn(Progress) + Sync),
    cancel: &'a AtomicBool,
}

/// How far a walk got.
struct Walked {
    /// Points announced as planned (`Decide`: those of the bins entered).
    planned: u64,
    simulated: u64,
    cancelled: bool,
}

impl Walker<'_> {
    /// Simulates the points in `order`, in blocks run one after the other (each in parallel):
    /// an interrupted run has every block before the last one done, so its upper bins are
    /// whole. A block is large enough that the wait at its end costs little.
    fn simulate(
        &self,
        order: &[usize],
        has_zero: &[bool],
        points: &mut [PointResult],
    ) -> Result<Walked, ThresholdError> {
        let mut w = Walked { planned: 0, simulated: 0, cancelled: false };
        if self.walk == Walk::Table {
            w.planned = order.len() as u64;
            (self.progress)(Progress::Planned(w.planned));
        }
        let mut start = 0;
        while start < order.len() {
            if self.cancel.load(Ordering::Relaxed) {
                w.cancelled = true;
                break;
            }
            let Some(end) = self.block_end(order, start, points, has_zero, &mut w.planned) else { break };
            let block = &order[start..end];
            let mut unstable = false;
            for (&i, r) in block.iter().zip(self.simulate_block(block)) {
                match r? {
                    Some((outcome, cycles)) => {
                        points[i].outcome = outcome;
                        points[i].cycles = cycles;
                        w.simulated += 1;
                        unstable |= matches!(outcome, Outcome::Unstable(_));
                    }
                    None => w.cancelled = true,
                }
            }
            if self.walk == Walk::Decide && unstable {
                break;
            }
            start = end;
        }
        Ok(w)
    }

    /// Where the block from `start` ends; `None` when `Decide` reaches a bin a σ = 0 point
    /// has decided already. Entering a bin, `Decide` announces its points.
    fn block_end(
        &self,
        order: &[usize],
        start: usize,
        points: &[PointResult],
        has_zero: &[bool],
        planned: &mut u64,
    ) -> Option<usize> {
        match self.walk {
            Walk::Table => Some((start + BLOCK).min(order.len())),
            Walk::Decide => {
                let bin = points[order[start]].bin;
                let bin_end =
                    order[start..].iter().position(|&i| points[i].bin != bin).map_or(order.len(), |n| start + n);
                if start == 0 || points[order[start - 1]].bin != bin {
                    if has_zero[bin as usize] {
                        return None;
                    }
                    *planned += (bin_end - start) as u64;
                    (self.progress)(Progress::Planned(*planned));
                }
                Some((start + DECIDE_BLOCK).min(bin_end))
            }
        }
    }

    /// One block in parallel: each point's outcome and cycles, `None` if cancelled first.
    fn simulate_block(&self, block: &[usize]) -> Vec<Result<Option<(Outcome, u32)>, SimError>> {
        let airframe = &self.setup.base.airframe;
        block
            .par_iter()
            .map(|&i| {
                if self.cancel.load(Ordering::Relaxed) {
                    return Ok(None);
                }
                let r = self.setup.simulate(&self.grid.disturbance(i, airframe))?;
                (self.progress)(Progress::Done(1));
                Ok(Some(r))
            })
            .collect()
    }
}
