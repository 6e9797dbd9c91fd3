//! The `[sweep]` table: each axis's values, checked against the base scenario, and the cases
//! they make (every combination, in sweep order).

use hil_harness::{Airframe, Scenario};
use serde::Deserialize;

use crate::spec::{At, Axis, CampaignError, Case, Fly, MAX_CASES, ObserverTuning, Rotors, SensorError, Variant};

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SweepToml {
    rotors: Option<Rotors>,
    efficiency: Option<Axis>,
    at_s: Option<Axis>,
    payload_kg: Option<Axis>,
    #[serde(default, deserialize_with = "hil_harness::config::exact_each")]
    payload_offset_m: Option<Vec<[f64; 3]>>,
    #[serde(default, deserialize_with = "hil_harness::config::exact_each")]
    wind_mps: Option<Vec<[f64; 3]>>,
    sensor: Option<Vec<SensorError>>,
    sensor_delay_cycles: Option<Vec<u32>>,
    observer: Option<Vec<ObserverTuning>>,
    seed: Option<Axis>,
    fly: Option<Vec<Fly>>,
}

/// The variant and the eleven axes of [`Axes`]: a case's indices, outermost first.
const N_AXES: usize = 12;

/// The values of every axis, in sweep order, each at least one.
#[derive(Debug)]
pub(crate) struct Axes {
    flies: Vec<Fly>,
    rotor_sets: Vec<Vec<usize>>,
    efficiency: Vec<f64>,
    at_s: Vec<f64>,
    payload: Vec<f64>,
    offsets: Vec<[f64; 3]>,
    winds: Vec<[f64; 3]>,
    sensors: Vec<Option<SensorError>>,
    delays: Vec<Option<u32>>,
    /// The observer tunings; none keeps the base scenario's.
    pub observers: Vec<ObserverTuning>,
    observer_ix: Vec<Option<usize>>,
    seeds: Vec<u64>,
}

impl Axes {
    /// Each axis's values (a left-out axis: the base scenario's one value), checked.
    pub fn resolve(at: At, sw: SweepToml, base: &Scenario) -> Result<Self, CampaignError> {
        let rotor_sets = rotor_sets(at, sw.rotors, &base.airframe)?;
        at.non_empty("sweep.rotors", rotor_sets.len())?;
        let any_rotor = rotor_sets.iter().any(|s| !s.is_empty());
        let efficiency = sw.efficiency.map_or(vec![0.0], |a| a.0);
        at.non_empty("sweep.efficiency", efficiency.len())?;
        if let Some(e) = efficiency.iter().find(|e| !(0.0..=1.0).contains(*e)) {
            return Err(at.invalid("sweep.efficiency", format!("{e} outside [0, 1] (1 healthy, 0 failed)")));
        }
        if !any_rotor && efficiency.len() > 1 {
            return Err(at.invalid("sweep.efficiency", "has several values but no rotor fails (sweep.rotors)"));
        }
        let at_s = sw.at_s.map_or(vec![base.duration_s.min(5.0) / 2.0], |a| a.0);
        at.non_empty("sweep.at_s", at_s.len())?;
        if let Some(t) = at_s.iter().find(|t| !(t.is_finite() && **t >= 0.0)) {
            return Err(at.invalid("sweep.at_s", format!("{t} must be finite and ≥ 0")));
        }
        let payload = sw.payload_kg.map_or(vec![0.0], |a| a.0);
        at.non_empty("sweep.payload_kg", payload.len())?;
        let offsets = sw.payload_offset_m.unwrap_or_else(|| vec![[0.0; 3]]);
        at.non_empty("sweep.payload_offset_m", offsets.len())?;
        let winds = sw.wind_mps.unwrap_or_else(|| vec![[0.0; 3]]);
        at.non_empty("sweep.wind_mps", winds.len())?;
        let sensors: Vec<Option<SensorError>> = sw.sensor.map_or(vec![None], |v| v.into_iter().map(Some).collect());
        at.non_empty("sweep.sensor", sensors.len())?;
        let delays: Vec<Option<u32>> = sw.sensor_delay_cycles.map_or(vec![None], |v| v.into_iter().map(Some).collect());
        at.non_empty("sweep.sensor_delay_cycles", delays.len())?;
        let observers = sw.observer.unwrap_or_default();
        let observer_ix = if observers.is_empty() { vec![None] } else { (0..observers.len()).map(Some).collect() };
        let seeds = seeds(at, sw.seed, base.seed)?;
        let flies = sw.fly.unwrap_or_else(|| vec![Fly::Monitor]);
        at.non_empty("sweep.fly", flies.len())?;
        Ok(Axes {
            flies,
            rotor_sets,
            efficiency,
            at_s,
            payload,
            offsets,
            winds,
            sensors,
            delays,
            observers,
            observer_ix,
            seeds,
        })
    }

    /// Values per axis, outermost first.
    fn lengths(&self, n_variants: usize) -> [usize; N_AXES] {
        [
            n_variants,
            self.flies.len(),
            self.rotor_sets.len(),
            self.efficiency.len(),
            self.at_s.len(),
            self.payload.len(),
            self.offsets.len(),
            self.winds.len(),
            self.sensors.len(),
            self.delays.len(),
            self.observer_ix.len(),
            self.seeds.len(),
        ]
    }

    /// Every case, and the ones that cover every value of every axis (`prepare` loads those).
    pub fn expand(&self, at: At, variants: &[Variant]) -> Result<(Vec<Case>, Vec<usize>), CampaignError> {
        let lengths = self.lengths(variants.len());
        let total = lengths.iter().try_fold(1usize, |acc, &l| acc.checked_mul(l).filter(|&t| t <= MAX_CASES));
        let Some(total) = total else {
            return Err(at.invalid("sweep", format!("the axes ({lengths:?} values) make more than {MAX_CASES} cases")));
        };
        let mut cases = Vec::with_capacity(total);
        // Each value of each axis is checked once, with every other axis at its first value:
        // a scenario field depends on one axis alone, so that covers every case.
        let mut check = Vec::new();
        // The indices count as nested loops would, the last axis fastest.
        let mut ix = [0usize; N_AXES];
        for index in 0..total {
            if ix.iter().filter(|&&i| i > 0).count() <= 1 {
                check.push(index);
            }
            cases.push(self.case(index, ix, &variants[ix[0]]));
            for (i, &len) in ix.iter_mut().zip(&lengths).rev() {
                *i += 1;
                if *i < len {
                    break;
                }
                *i = 0;
            }
        }
        Ok((cases, check))
    }

    /// The case at axis indices `ix`.
    fn case(&self, index: usize, ix: [usize; N_AXES], variant: &Variant) -> Case {
        let [vi, fly, rotors, eta, t, payload, offset, wind, sensor, delay, observer, seed] = ix;
        let rotors = self.rotor_sets[rotors].clone();
        let c = Case {
            index,
            key: String::new(),
            variant: vi,
            fly: self.flies[fly],
            efficiency: if rotors.is_empty() { 1.0 } else { self.efficiency[eta] },
            rotors,
            at_s: self.at_s[t],
            payload_kg: self.payload[payload],
            payload_offset_m: self.offsets[offset],
            wind_mps: self.winds[wind],
            sensor: self.sensors[sensor],
            sensor_delay_cycles: self.delays[delay],
            observer: self.observer_ix[observer],
            seed: self.seeds[seed],
        };
        Case { key: self.key(&c, &variant.name), ..c }
    }

    /// The key names every axis that varies, so that a case reads the same in every output.
    fn key(&self, c: &Case, variant: &str) -> String {
        let many = |l: usize| l > 1;
        let mut key = vec![variant.to_string(), c.fly.name().to_string()];
        if c.rotors.is_empty() {
            key.push("healthy".into());
        } else {
            let r: Vec<String> = c.rotors.iter().map(|r| r.to_string()).collect();
            key.push(format!("r{}", r.join("+")));
            key.push(format!("eta{}", n(c.efficiency)));
        }
        key.push(format!("t{}", n(c.at_s)));
        if many(self.payload.len()) {
            key.push(format!("m{}", n(c.payload_kg)));
        }
        if many(self.offsets.len()) {
            key.push(format!("off{}", v3(&c.payload_offset_m)));
        }
        if many(self.winds.len()) {
            key.push(format!("wind{}", v3(&c.wind_mps)));
        }
        if let (true, Some(s)) = (many(self.sensors.len()), c.sensor) {
            key.push(format!("{:?}{}x{}", s.channel, n(s.bias), n(s.noise_scale)));
        }
        if let (true, Some(d)) = (many(self.delays.len()), c.sensor_delay_cycles) {
            key.push(format!("delay{d}"));
        }
        if let (true, Some(o)) = (many(self.observer_ix.len()), c.observer) {
            key.push(format!("obs{o}"));
        }
        if many(self.seeds.len()) {
            key.push(format!("seed{}", c.seed));
        }
        key.join("/").to_lowercase()
    }
}

/// `sweep.rotors` as sets of 1-based rotors, each checked against the airframe.
fn rotor_sets(at: At, rotors: Option<Rotors>, airframe: &Airframe) -> Result<Vec<Vec<usize>>, CampaignError> {
    let n_rotors = airframe.n_rotors();
    Ok(match rotors.unwrap_or(Rotors::Named("none".into())) {
        Rotors::Named(s) if s == "none" => vec![vec![]],
        Rotors::Named(s) if s == "singles" => (1..=n_rotors).map(|i| vec![i]).collect(),
        Rotors::Named(_) => (1..=n_rotors).flat_map(|i| (i + 1..=n_rotors).map(move |j| vec![i, j])).collect(),
        Rotors::Sets(sets) => {
            for set in &sets {
                if let Some(r) = set.iter().find(|&&r| r == 0 || r > n_rotors) {
                    return Err(at.invalid(
                        "sweep.rotors",
                        format!("rotor {r} outside 1..={n_rotors} ({} has {n_rotors})", airframe.name),
                    ));
                }
                let mut s = set.clone();
                s.sort_unstable();
                s.dedup();
                if s.len() != set.len() {
                    return Err(at.invalid("sweep.rotors", format!("{set:?} names a rotor twice")));
                }
            }
            sets
        }
    })
}

/// `sweep.seed` as whole numbers (left out: the base scenario's seed).
fn seeds(at: At, axis: Option<Axis>, base_seed: u64) -> Result<Vec<u64>, CampaignError> {
    let Some(a) = axis else { return Ok(vec![base_seed]) };
    at.non_empty("sweep.seed", a.0.len())?;
    a.0.iter()
        .map(|&s| {
            if s >= 0.0 && s.fract() == 0.0 && s <= 2f64.powi(53) {
                Ok(s as u64)
            } else {
                Err(at.invalid("sweep.seed", format!("{s} is not a whole number ≥ 0")))
            }
        })
        .collect()
}

/// The shortest text of a number that reads back the same.
fn n(x: f64) -> String {
    format!("{x}")
}

fn v3(v: &[f64; 3]) -> String {
    format!("{},{},{}", v[0], v[1], v[2])
}
