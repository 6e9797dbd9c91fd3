//! One pass over a recording, in bounded memory whatever the flight's length: each cycle's
//! plant sample and verdict are joined as they stream by (held only until the cycle is
//! [`WINDOW`] cycles behind the newest), written to `cycles.csv` at once, and kept for the
//! figures as [`Envelope`]s; the latency as a count per value (exact quantiles and bins).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use bench_plot::{Band, Envelope, Mark};
use serde_json::Value;

/// A cycle's plant sample or verdict that comes this many cycles after the newest seen is
/// too late to join (a role that far behind is hung: the supervisor ends the run at 100).
pub const WINDOW: u64 = 4096;
/// Distinct latencies counted exactly; past this they are binned coarser (see [`Latency`]).
const LATENCY_VALUES: usize = 1 << 20;

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array().map_or_else(Vec::new, |a| a.iter().map(num).collect())
}

fn euler_deg(q: &Value) -> [f64; 3] {
    let (w, x, y, z) = (num(&q[0]), num(&q[1]), num(&q[2]), num(&q[3]));
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()]
}

/// Makes an angle sequence (deg) continuous as it comes: each step is taken as the shortest
/// turn; a value that is not finite passes as it is.
#[derive(Debug, Default)]
struct Unwrap {
    offset: f64,
    prev: Option<f64>,
}

impl Unwrap {
    fn next(&mut self, a: f64) -> f64 {
        if !a.is_finite() {
            return a;
        }
        if let Some(p) = self.prev {
            let step = a + self.offset - p;
            self.offset -= 360.0 * (step / 360.0).round();
        }
        let a = a + self.offset;
        self.prev = Some(a);
        a
    }
}

/// One cycle, joined from the plant sample and the verdict of that cycle.
#[derive(Debug, Clone, Default)]
struct Row {
    t: f64,
    altitude: f64,
    /// Roll, pitch and yaw, deg; yaw unwrapped (continuous through ±180°).
    euler_deg: [f64; 3],
    s: [f64; 3],
    mode: String,
    thrust: Vec<f64>,
    thrust_cmd: Vec<f64>,
    latency_us: Option<f64>,
}

/// A plant sample's part of a row, with its publish time.
#[derive(Debug)]
struct PlantPart {
    row: Row,
    published: u64,
}

fn plant_part(p: &Value, published: u64) -> PlantPart {
    let row = Row {
        t: num(&p["header"]["t_sim_ns"]) * 1e-9,
        altitude: -num(&p["position_ned"][2]),
        euler_deg: euler_deg(&p["attitude"]),
        mode: p["mode"].as_str().unwrap_or("UNKNOWN").to_string(),
        thrust: nums(&p["f_actual"]),
        thrust_cmd: nums(&p["f_cmd"]),
        ..Row::default()
    };
    PlantPart { row, published }
}

/// The monitor-path latency of every cycle as a count per value (ns): exact quantiles and
/// bins in memory that grows with the spread of values, not the flight. Past
/// [`LATENCY_VALUES`] distinct values they are counted in bins of 2^`shift` ns.
#[derive(Debug, Default)]
pub struct Latency {
    counts: BTreeMap<u64, u64>,
    pub shift: u32,
    pub n: u64,
}

impl Latency {
    fn add(&mut self, ns: u64) {
        *self.counts.entry(ns >> self.shift).or_default() += 1;
        self.n += 1;
        if self.counts.len() > LATENCY_VALUES {
            self.shift += 1;
            let mut coarser = BTreeMap::new();
            for (k, c) in std::mem::take(&mut self.counts) {
                *coarser.entry(k >> 1).or_default() += c;
            }
            self.counts = coarser;
        }
    }

    /// Each value (µs) with its count, ascending.
    pub fn values(&self) -> impl DoubleEndedIterator<Item = (f64, u64)> + '_ {
        self.counts.iter().map(|(&k, &c)| ((k << self.shift) as f64 / 1000.0, c))
    }

    /// The value (µs) at rank `⌊n·q⌋` of the sorted cycles.
    pub fn quantile(&self, q: f64) -> f64 {
        let rank = ((self.n as f64 * q) as u64).min(self.n.saturating_sub(1));
        let mut below = 0;
        for (v, c) in self.values() {
            below += c;
            if below > rank {
                return v;
            }
        }
        f64::NAN
    }

    pub fn min(&self) -> f64 {
        self.values().next().map_or(f64::NAN, |v| v.0)
    }

    pub fn max(&self) -> f64 {
        self.values().next_back().map_or(f64::NAN, |v| v.0)
    }
}

/// ESC telemetry over time: per quantity (rpm, current, temperature), one trace per ESC.
#[derive(Debug, Default)]
pub struct Esc {
    pub quantities: [Vec<Envelope>; 3],
    pub messages: u64,
}

impl Esc {
    /// One message; an ESC first seen now gets a trace with no value before.
    fn push(&mut self, t: f64, body: &Value) {
        let values = [nums(&body["rpm"]), nums(&body["current_a"]), nums(&body["temperature_k"])];
        // As many traces as the most ESCs a message's rpm names.
        let n = values[0].len().max(self.quantities[0].len());
        for (traces, v) in self.quantities.iter_mut().zip(&values) {
            while traces.len() < n {
                // No value before (at this t: a point that is no point of the line).
                let mut e = Envelope::new();
                for _ in 0..self.messages {
                    e.push(t, f64::NAN);
                }
                traces.push(e);
            }
            for (i, e) in traces.iter_mut().enumerate() {
                e.push(t, v.get(i).copied().unwrap_or(f64::NAN));
            }
        }
        self.messages += 1;
    }
}

/// What the figures are drawn from.
#[derive(Debug, Default)]
pub struct RunData {
    pub rows: u64,
    /// Fig. 6's traces: altitude, roll, pitch, yaw, s1, s2, s3.
    pub states: [Envelope; 7],
    /// Fig. 7's: commanded and actual thrust of each rotor the first cycle has.
    pub thrust: Vec<[Envelope; 2]>,
    pub modes: Vec<Band>,
    pub faults: Vec<Mark>,
    /// s2 and s3 are equal at every cycle (NaN where the other is NaN).
    pub s2_is_s3: bool,
    pub latency: Latency,
    pub esc: Esc,
}

/// `cycles.csv`, written under a temporary name as the cycles come and renamed once the
/// report is whole; removed if it is not.
struct Csv {
    tmp: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
}

impl Csv {
    fn create(path: &Path, rotors: usize) -> anyhow::Result<Self> {
        let tmp = path.with_extension("csv.partial");
        // Ours, left by a report that was killed (a symlink there is removed, not followed).
        match std::fs::remove_file(&tmp) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(anyhow::Error::from(e).context(format!("cannot remove {}", tmp.display())));
            }
            _ => {}
        }
        let mut out = std::io::BufWriter::new(bench_record::folder::create_new(&tmp)?);
        let thrust_cols: Vec<String> = (1..=rotors).map(|i| format!("f{i}_n")).collect();
        writeln!(out, "t_s,altitude_m,roll_deg,pitch_deg,yaw_deg,s1,s2,s3,mode,{},latency_us", thrust_cols.join(","))?;
        Ok(Csv { tmp, out })
    }

    fn row(&mut self, r: &Row) -> std::io::Result<()> {
        let th: Vec<String> = r.thrust.iter().map(f64::to_string).collect();
        writeln!(
            self.out,
            "{},{},{},{},{},{},{},{},{},{},{}",
            r.t,
            r.altitude,
            r.euler_deg[0],
            r.euler_deg[1],
            r.euler_deg[2],
            r.s[0],
            r.s[1],
            r.s[2],
            r.mode,
            th.join(","),
            r.latency_us.map_or(String::new(), |l| l.to_string())
        )
    }
}

/// The cycles as they are joined: written to the CSV and folded into the figures' data.
struct Sink {
    csv_path: PathBuf,
    csv: Option<Csv>,
    yaw: Unwrap,
    data: RunData,
}

impl Sink {
    fn row(&mut self, mut r: Row) -> anyhow::Result<()> {
        r.euler_deg[2] = self.yaw.next(r.euler_deg[2]);
        let d = &mut self.data;
        if self.csv.is_none() {
            self.csv = Some(Csv::create(&self.csv_path, r.thrust.len())?);
            d.thrust = (0..r.thrust.len()).map(|_| Default::default()).collect();
            d.s2_is_s3 = true;
        }
        if let Some(csv) = self.csv.as_mut() {
            csv.row(&r).with_context(|| format!("writing {}", csv.tmp.display()))?;
        }
        let values = [r.altitude, r.euler_deg[0], r.euler_deg[1], r.euler_deg[2], r.s[0], r.s[1], r.s[2]];
        for (e, v) in d.states.iter_mut().zip(values) {
            e.push(r.t, v);
        }
        for (i, [cmd, actual]) in d.thrust.iter_mut().enumerate() {
            cmd.push(r.t, r.thrust_cmd.get(i).copied().unwrap_or(f64::NAN));
            actual.push(r.t, r.thrust.get(i).copied().unwrap_or(f64::NAN));
        }
        let (s2, s3) = (r.s[1], r.s[2]);
        d.s2_is_s3 &= (s2 - s3).abs() <= 1e-9 * s2.abs().max(1.0) || (s2.is_nan() && s3.is_nan());
        band(&mut d.modes, r.t, r.mode);
        d.rows += 1;
        Ok(())
    }
}

/// The mode flown at `t`, after `bands`: each band reaches to where the next begins, the last
/// to the last cycle.
fn band(bands: &mut Vec<Band>, t: f64, mode: String) {
    match bands.last_mut() {
        Some(b) if b.mode == mode => b.t1 = t,
        last => {
            if let Some(b) = last {
                b.t1 = t;
            }
            bands.push(Band { t0: t, t1: t, mode });
        }
    }
}

/// A cycle's plant sample and its verdict's s with its publish time, as far as they came.
type Halves = (Option<PlantPart>, Option<([f64; 3], u64)>);

/// Plant samples and verdicts by cycle until their cycle is [`WINDOW`] behind the newest.
#[derive(Debug, Default)]
struct Join {
    pending: BTreeMap<u64, Halves>,
    newest: u64,
    /// Cycles up to this one are written (or given up).
    done: Option<u64>,
    /// Messages that came after their cycle was written.
    late: u64,
}

impl Join {
    /// The slot of `cycle`, None when it is too late for it.
    fn slot(&mut self, cycle: u64) -> Option<&mut Halves> {
        if self.done.is_some_and(|d| cycle <= d) {
            self.late += 1;
            return None;
        }
        self.newest = self.newest.max(cycle);
        Some(self.pending.entry(cycle).or_default())
    }

    /// The rows of every cycle at least `behind` cycles older than the newest, in cycle order.
    fn ripe(&mut self, behind: u64, sink: &mut Sink) -> anyhow::Result<()> {
        while let Some(entry) = self.pending.first_entry() {
            if entry.key().saturating_add(behind) > self.newest {
                break;
            }
            let (cycle, (p, v)) = entry.remove_entry();
            self.done = Some(cycle);
            let (Some(PlantPart { mut row, published: tp }), Some((s, tv))) = (p, v) else { continue };
            row.s = s;
            // bench sim runs in one process and has no publish clock.
            let ns = (tp > 0 && tv >= tp).then(|| tv - tp);
            row.latency_us = ns.map(|ns| ns as f64 / 1000.0);
            if let Some(ns) = ns {
                sink.data.latency.add(ns);
            }
            sink.row(row)?;
        }
        Ok(())
    }
}

/// The figures' data of the recording `mcap`, and its cycles written under a temporary name
/// beside `csv` (returned: the caller renames it once the report is whole; None without a
/// cycle). `start_ns` is the run's start, to put faults and ESC telemetry in run time. A
/// half of a cycle that comes too late to join (see [`WINDOW`]) is counted on stderr.
pub fn run_data(mcap: &Path, start_ns: u64, csv: &Path) -> anyhow::Result<(RunData, Option<PathBuf>)> {
    let secs = |log_time: u64| log_time.saturating_sub(start_ns) as f64 * 1e-9;
    let mut sink = Sink { csv_path: csv.to_path_buf(), csv: None, yaw: Unwrap::default(), data: RunData::default() };
    let mut join = Join::default();
    let mut stream = bench_record::record::messages(mcap)?;
    let result = (|| {
        while let Some(m) = stream.next() {
            let m = m?;
            let topic = m.channel.topic.as_str();
            if !matches!(topic, "/plant" | "/verdict" | "/fault" | "/esc/telemetry") {
                continue;
            }
            let body = stream.body(&m)?;
            let cycle = body["header"]["cycle"].as_u64().unwrap_or(0);
            match topic {
                "/plant" => {
                    if let Some(slot) = join.slot(cycle) {
                        slot.0 = Some(plant_part(&body, m.publish_time));
                    }
                }
                "/verdict" => {
                    if let Some(slot) = join.slot(cycle) {
                        slot.1 = Some(([num(&body["s"][0]), num(&body["s"][1]), num(&body["s"][2])], m.publish_time));
                    }
                }
                "/fault" if body["kind"] != "NONE" => {
                    let label = body["text"].as_str().unwrap_or("fault").to_string();
                    sink.data.faults.push(Mark { t: secs(m.log_time), label });
                }
                "/esc/telemetry" => sink.data.esc.push(secs(m.log_time), &body),
                _ => {}
            }
            join.ripe(WINDOW, &mut sink)?;
        }
        join.ripe(0, &mut sink)?;
        if let Some(csv) = sink.csv.as_mut() {
            csv.out.flush().with_context(|| format!("writing {}", csv.tmp.display()))?;
        }
        Ok(())
    })();
    let tmp = sink.csv.map(|c| c.tmp);
    if let Err(e) = result {
        if let Some(tmp) = &tmp {
            let _ = std::fs::remove_file(tmp);
        }
        return Err(e);
    }
    if join.late > 0 {
        eprintln!(
            "warning: {} plant samples or verdicts of {} came more than {WINDOW} cycles out of order, too late to join their cycle; they are not in the report",
            join.late,
            mcap.display()
        );
    }
    sink.data.faults.sort_by(|a, b| a.t.total_cmp(&b.t));
    Ok((sink.data, tmp))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_unwraps_through_180() {
        let mut u = Unwrap::default();
        let a: Vec<f64> = [170.0, 179.0, -179.0, -170.0, 179.0, f64::NAN, -178.0].map(|a| u.next(a)).to_vec();
        assert_eq!(&a[..5], &[170.0, 179.0, 181.0, 190.0, 179.0]);
        assert!(a[5].is_nan());
        assert_eq!(a[6], 182.0);
    }

    #[test]
    fn mode_bands_are_contiguous() {
        let mut b = Vec::new();
        for (t, m) in [(0.0, "M1"), (1.0, "M1"), (2.0, "M2"), (3.0, "M2")] {
            band(&mut b, t, m.into());
        }
        assert_eq!(b, [Band { t0: 0.0, t1: 2.0, mode: "M1".into() }, Band { t0: 2.0, t1: 3.0, mode: "M2".into() }]);
    }

    /// Quantiles and extremes from the counts are those of the sorted values.
    #[test]
    fn latency_counts_give_the_sorted_values() {
        let ns: Vec<u64> = (0..10_001u64).map(|i| (i * 7919) % 3001 * 10 + 5000).collect();
        let mut l = Latency::default();
        for &v in &ns {
            l.add(v);
        }
        let mut sorted: Vec<f64> = ns.iter().map(|&v| v as f64 / 1000.0).collect();
        sorted.sort_by(f64::total_cmp);
        for q in [0.0, 0.5, 0.99, 0.999] {
            assert_eq!(l.quantile(q), sorted[((sorted.len() as f64 * q) as usize).min(sorted.len() - 1)], "q {q}");
        }
        assert_eq!((l.min(), l.max(), l.n), (sorted[0], sorted[sorted.len() - 1], 10_001));
    }
}
