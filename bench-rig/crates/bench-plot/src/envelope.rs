//! A trace thinned as it streams in, so a figure over a flight of any length takes bounded
//! memory and still shows every excursion: each point up to [`RAW`], then buckets of 2^k
//! consecutive points (between [`RAW`]/4 and [`RAW`]/2 of them, each narrower than a pixel
//! column of a bench figure) kept as their first, lowest, highest and last point. A line
//! through those draws what the line through every point draws (the M4 aggregation of
//! Jugel et al., VLDB 2014): no spike between two kept points is lost, as one would be by
//! keeping every n-th point.

/// Up to this many points a trace keeps them all (the figure is drawn from every point).
pub const RAW: usize = 8000;

/// A point of a trace with its index in the stream, which orders a bucket's kept points.
#[derive(Debug, Clone, Copy)]
struct At {
    i: u64,
    t: f64,
    v: f64,
}

/// Consecutive points seen as four: the first and last finite, the lowest and highest.
/// `end` is the last point (finite or not): a panel's time axis reaches it, as it reaches
/// every point it is given.
#[derive(Debug, Clone, Copy)]
struct Bucket {
    first: Option<At>,
    lo: Option<At>,
    hi: Option<At>,
    last: Option<At>,
    end: At,
}

impl Bucket {
    fn of(p: At) -> Self {
        let finite = p.v.is_finite().then_some(p);
        Bucket { first: finite, lo: finite, hi: finite, last: finite, end: p }
    }

    /// `self` then `next` (the points right after `self`'s), as one bucket.
    fn then(self, next: Bucket) -> Self {
        let pick = |a: Option<At>, b: Option<At>, keep_a: fn(f64, f64) -> bool| match (a, b) {
            (Some(a), Some(b)) => Some(if keep_a(a.v, b.v) { a } else { b }),
            (a, b) => a.or(b),
        };
        Bucket {
            first: self.first.or(next.first),
            lo: pick(self.lo, next.lo, |a, b| a <= b),
            hi: pick(self.hi, next.hi, |a, b| a >= b),
            last: next.last.or(self.last),
            end: next.end,
        }
    }

    /// The kept points in stream order, each once; the end after them when it is not finite.
    fn points(&self, out: &mut Vec<(f64, f64)>) {
        let mut kept: Vec<At> = [self.first, self.lo, self.hi, self.last].into_iter().flatten().collect();
        kept.sort_by_key(|p| p.i);
        kept.dedup_by_key(|p| p.i);
        out.extend(kept.iter().map(|p| (p.t, p.v)));
        if !self.end.v.is_finite() {
            out.push((self.end.t, self.end.v));
        }
    }
}

/// A trace as it streams in: every point until [`RAW`], then buckets (see the module).
#[derive(Debug, Clone, Default)]
pub struct Envelope {
    raw: Vec<(f64, f64)>,
    buckets: Vec<Bucket>,
    /// Points per bucket once bucketed (a power of two), 0 before.
    size: u64,
    /// Points pushed so far.
    n: u64,
}

impl Envelope {
    pub fn new() -> Self {
        Self::default()
    }

    /// Points pushed so far.
    pub fn len(&self) -> u64 {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The next point, (t, v); a v that is not finite is no point of the line.
    pub fn push(&mut self, t: f64, v: f64) {
        let p = At { i: self.n, t, v };
        self.n += 1;
        if self.size == 0 {
            if self.raw.len() < RAW {
                self.raw.push((t, v));
                return;
            }
            self.size = 4;
            let raw = std::mem::take(&mut self.raw);
            let at = |i: usize| Bucket::of(At { i: i as u64, t: raw[i].0, v: raw[i].1 });
            self.buckets = (0..raw.len())
                .step_by(4)
                .map(|k| (k + 1..(k + 4).min(raw.len())).fold(at(k), |b, i| b.then(at(i))))
                .collect();
        }
        match self.buckets.last_mut() {
            Some(last) if !p.i.is_multiple_of(self.size) => *last = last.then(Bucket::of(p)),
            _ => {
                if self.buckets.len() >= RAW / 2 {
                    self.buckets = self
                        .buckets
                        .chunks(2)
                        .map(|c| c.iter().copied().reduce(Bucket::then).unwrap_or(c[0]))
                        .collect();
                    self.size *= 2;
                }
                self.buckets.push(Bucket::of(p));
            }
        }
    }

    /// The points to draw, in stream order.
    pub fn points(&self) -> Vec<(f64, f64)> {
        if self.size == 0 {
            return self.raw.clone();
        }
        let mut out = Vec::with_capacity(4 * self.buckets.len());
        for b in &self.buckets {
            b.points(&mut out);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Up to RAW points, every point as given.
    #[test]
    fn short_traces_are_kept_whole() {
        let mut e = Envelope::new();
        let pts: Vec<(f64, f64)> = (0..RAW).map(|i| (i as f64, ((i * 7919) % 101) as f64)).collect();
        for &(t, v) in &pts {
            e.push(t, v);
        }
        assert_eq!(e.points(), pts);
    }

    /// A long trace: bounded, in order, and every bucket's extremes kept, so a one-point spike
    /// anywhere survives; the last point ends it.
    #[test]
    fn long_traces_keep_every_spike_in_bounded_points() {
        for n in [RAW + 1, 3 * RAW + 17, 50 * RAW + 3] {
            let spike = n / 3 + 1;
            let mut e = Envelope::new();
            for i in 0..n {
                let v = if i == spike {
                    1e6
                } else if i == spike + 5 {
                    -1e6
                } else {
                    (i % 10) as f64
                };
                e.push(i as f64, v);
            }
            let pts = e.points();
            assert!(pts.len() <= 4 * RAW / 2, "{n}: {} points", pts.len());
            assert!(pts.windows(2).all(|w| w[0].0 < w[1].0), "{n}: not in order");
            for want in [(spike as f64, 1e6), ((spike + 5) as f64, -1e6), ((n - 1) as f64, ((n - 1) % 10) as f64)] {
                assert!(pts.contains(&want), "{n}: {want:?} lost");
            }
            assert_eq!(e.len(), n as u64);
        }
    }

    /// Values that are not finite are no points of the line, but the last one still ends the
    /// trace (a panel's time axis reaches it).
    #[test]
    fn nan_is_skipped_but_ends_the_trace() {
        let mut e = Envelope::new();
        for i in 0..3 * RAW {
            e.push(i as f64, if i.is_multiple_of(3) { f64::NAN } else { 1.0 });
        }
        e.push(3.0 * RAW as f64, f64::NAN);
        let pts = e.points();
        let (finite, nan): (Vec<&(f64, f64)>, Vec<_>) = pts.iter().partition(|p| p.1.is_finite());
        assert!(finite.iter().all(|p| p.1 == 1.0));
        assert_eq!(nan.last().map(|p| p.0), Some(3.0 * RAW as f64));
        assert_eq!(pts.last().map(|p| p.0), Some(3.0 * RAW as f64));
    }
}
