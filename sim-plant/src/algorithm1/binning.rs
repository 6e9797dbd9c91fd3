//! The bins of σ and Algorithm 1's stopping rule (steps 4–14), on results already known.
//!
//! The seed's bin k is Ξ_k = {e_k ≤ σ < e_{k−1}} with edges e_k = 1 − kΔσ, walked from
//! k = 0 while kΔσ ≤ 1. Read literally, Ξ_0 holds σ = 1 alone; Table 2 has no such row
//! and its top row [0.9, 1) holds the centre point too (its counts sum to 21⁴ only then). So
//! the table here has 1/Δσ bins: table bin i is the seed's Ξ_{i+1}, and the top one, i = 0,
//! is closed, [1 − Δσ, 1], taking Ξ_0 in. Stopping at table bin i is stopping at k = i + 1.

use serde::Serialize;

/// σ within this of a bin edge counts as on the edge. σ is a ratio of O(1) numbers computed
/// with O(1e-15) relative error, so this is far above rounding noise (an ulp of difference
/// in a platform's `sin` cannot move a point across an edge) and far below any
/// meaningful difference in σ.
pub const EDGE_SNAP: f64 = 1e-9;

/// Bin edge e_k = 1 − kΔσ, rounded to 12 decimals so that edges are the doubles nearest
/// their decimal values (e_6 = 0.4, not 0.3999999999999999 for Δσ = 0.1). Each edge is
/// computed from the integer k alone: no accumulation, the same on every platform.
pub fn bin_edge(k: i64, dsigma: f64) -> f64 {
    ((1.0 - k as f64 * dsigma) * 1e12).round() / 1e12
}

/// The last table bin Algorithm 1 checks: the seed's step 5 stops once kΔσ > 1.
pub fn last_checked_bin(dsigma: f64) -> usize {
    ((1.0 / dsigma + EDGE_SNAP).floor() as usize).saturating_sub(1)
}

/// The number of bins in the table, from [1 − Δσ, 1] down to the one holding σ = 0: 1/Δσ.
/// With a Δσ that does not divide 1 the last one, `[0, e_K)`, is below every bin Algorithm 1
/// checks.
pub fn bin_count(dsigma: f64) -> usize {
    (1.0 / dsigma - EDGE_SNAP).ceil() as usize
}

/// σ is at or above edge e (within [`EDGE_SNAP`]).
fn at_or_above(sigma: f64, edge: f64) -> bool {
    sigma >= edge - EDGE_SNAP
}

/// The table bin of σ: the i with e_{i+1} ≤ σ < e_i, and 0 for σ up to 1 (and above it, which
/// only rounding could give). A σ on an edge, within [`EDGE_SNAP`], goes to the bin whose
/// lower edge it is. NaN goes to the lowest bin.
pub fn bin_of(sigma: f64, dsigma: f64) -> usize {
    let last = bin_count(dsigma) - 1;
    if sigma.is_nan() {
        return last;
    }
    // A guess from the division, then corrected against the edges themselves: the edges
    // alone decide, so the division's rounding cannot.
    let mut i = ((((1.0 - sigma) / dsigma).ceil() - 1.0).max(0.0) as usize).min(last);
    while i < last && !at_or_above(sigma, bin_edge(i as i64 + 1, dsigma)) {
        i += 1;
    }
    while i > 0 && at_or_above(sigma, bin_edge(i as i64, dsigma)) {
        i -= 1;
    }
    i
}

/// One bin of the table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BinTally {
    /// Lower edge max(0, 1 − (i+1)Δσ).
    pub lo: f64,
    /// Upper edge 1 − iΔσ: open, except for the top bin, [1 − Δσ, 1].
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
    /// Table bin `i`, with nothing in it yet.
    pub fn empty(i: usize, dsigma: f64) -> Self {
        BinTally {
            lo: bin_edge(i as i64 + 1, dsigma).max(0.0),
            hi: bin_edge(i as i64, dsigma),
            total: 0,
            stable: 0,
            decided: 0,
            sigma_zero: 0,
        }
    }
}

/// Empty tallies for every bin of Δσ.
pub fn empty_bins(dsigma: f64) -> Vec<BinTally> {
    (0..bin_count(dsigma)).map(|i| BinTally::empty(i, dsigma)).collect()
}

/// Algorithm 1, steps 4–14, on binned results. `Some(σ_th)`; `None` when a bin reached
/// before the first unstable one was not fully decided (an interrupted run).
pub fn threshold_from_bins(bins: &[BinTally], dsigma: f64) -> Option<f64> {
    let last = last_checked_bin(dsigma);
    for i in 0..=last {
        let b = bins.get(i).copied().unwrap_or(BinTally::empty(i, dsigma));
        if b.stable < b.decided {
            // Step 12 → 14 at k = i + 1: σ_th = 1 − (k−1)Δσ.
            return Some(bin_edge(i as i64, dsigma));
        }
        if b.decided < b.total {
            return None;
        }
        // Step 10: every point of Ξ_k stable (or Ξ_k empty): next bin.
    }
    // Step 5: (last + 2)Δσ > 1 → step 14 with k = last + 2.
    Some(bin_edge(last as i64 + 1, dsigma))
}

/// Definition 2: σ_th = sup{σ(d) : d ∉ S}, the largest σ of a point judged unstable, with
/// the point's index; `None` when no point was judged unstable. On a grid this is a lower
/// bound of the true sup (the grid may miss the worst d), and Algorithm 1's binned value is
/// the upper edge of its bin.
pub fn definition2(points: impl IntoIterator<Item = (usize, f64, bool)>) -> Option<(usize, f64)> {
    points.into_iter().filter(|&(_, sigma, unstable)| unstable && !sigma.is_nan()).fold(
        None,
        |best: Option<(usize, f64)>, (i, sigma, _)| match best {
            Some((_, b)) if b >= sigma => best,
            _ => Some((i, sigma)),
        },
    )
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edges_are_the_decimal_doubles() {
        assert_eq!(bin_edge(6, 0.1), 0.4);
        assert_eq!(bin_edge(7, 0.1), 0.3);
        assert_eq!(bin_edge(10, 0.1), 0.0);
        assert_eq!(bin_edge(-1, 0.1), 1.1);
        assert_eq!(bin_count(0.1), 10);
        assert_eq!(last_checked_bin(0.1), 9);
        assert_eq!(bin_count(0.3), 4);
        assert_eq!(last_checked_bin(0.3), 2);
        assert_eq!((bin_count(1.0), last_checked_bin(1.0)), (1, 0));
    }

    #[test]
    fn sigma_on_an_edge_goes_to_the_bin_above_it() {
        assert_eq!(bin_of(1.0, 0.1), 0);
        assert_eq!(bin_of(0.4, 0.1), 5);
        assert_eq!(bin_of(0.4 - 1e-13, 0.1), 5);
        assert_eq!(bin_of(0.4 + 1e-13, 0.1), 5);
        assert_eq!(bin_of(0.399_999, 0.1), 6);
        assert_eq!(bin_of(0.3, 0.1), 6);
        assert_eq!(bin_of(0.7, 0.1), 2);
        assert_eq!(bin_of(0.0, 0.1), 9);
        assert_eq!(bin_of(f64::NAN, 0.1), 9);
        assert_eq!(bin_of(0.05, 0.3), 3);
        assert_eq!(bin_of(0.1, 0.3), 2);
    }

    /// A grid whose sup is known by construction: unstable points at σ 0, 0.12, 0.37 (index
    /// 4) and 0.37 again later (index 6: the first is kept), stable ones above and between.
    #[test]
    fn definition2_is_the_largest_sigma_of_an_unstable_point() {
        let pts = [(0.95, true), (0.6, true), (0.12, false), (0.0, false), (0.37, false), (0.5, true), (0.37, false)];
        let data = pts.iter().enumerate().map(|(i, &(s, stable))| (i, s, !stable));
        assert_eq!(definition2(data), Some((4, 0.37)));
        // Algorithm 1 on the same points: the bin [0.3, 0.4) holds the first unstable point
        // from the top, so its value is the bin's upper edge, 0.4 ≥ the sup.
        let (_, th) = algorithm1(pts.iter().copied(), 0.1);
        assert_eq!(th, 0.4);
        assert_eq!(definition2([(0, 0.9, false), (1, f64::NAN, true)]), None, "no unstable point");
    }

    #[test]
    fn sigma_one_is_in_the_closed_top_bin() {
        // The seed's Table 2: [0.9, 1] is one row, and there are 1/Δσ rows.
        assert_eq!(bin_of(1.0, 0.1), bin_of(0.95, 0.1));
        assert_eq!(bin_of(1.0, 0.1), bin_of(0.9, 0.1));
        assert_eq!(bin_of(1.0 + 1e-15, 0.1), 0);
        let bins = empty_bins(0.1);
        assert_eq!(bins.len(), 10);
        assert_eq!((bins[0].lo, bins[0].hi), (0.9, 1.0));
        assert_eq!((bins[9].lo, bins[9].hi), (0.0, 0.1));
        for (dsigma, n) in [(0.25, 4), (0.5, 2), (1.0, 1), (0.3, 4)] {
            assert_eq!(empty_bins(dsigma).len(), n, "Δσ = {dsigma}");
            assert_eq!(bin_of(1.0, dsigma), 0, "Δσ = {dsigma}");
        }
        // σ = 1 unstable fails the top bin: σ_th = 1 − (1−1)Δσ = 1.
        let (bins, th) = algorithm1([(1.0, false), (0.95, true)], 0.1);
        assert_eq!((bins[0].total, bins[0].stable, th), (2, 1, 1.0));
    }
}
