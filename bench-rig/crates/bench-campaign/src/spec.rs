//! A campaign file: a base scenario plus a sweep. Each case is the base scenario with the
//! case's event and settings written in (toml_edit, so the case is a scenario file that
//! `bench sim` and `bench run` load as they load any other).

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::Context;
use hil_harness::config::from_toml_str;
use hil_harness::config::scenario::SensorChannel;
use hil_harness::{Airframe, Scenario};
use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};

/// More cases than this is a mistyped range, not a campaign (about 2 h at 7,000 cases a
/// minute; each case is about 200 bytes in memory before it flies).
pub const MAX_CASES: usize = 1_000_000;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CampaignToml {
    /// The base scenario, relative to the campaign file.
    base: PathBuf,
    #[serde(default)]
    description: String,
    /// Seconds flown after the event; a case lasts `at_s + after_s`.
    #[serde(default = "default_after")]
    after_s: f64,
    #[serde(default)]
    sweep: SweepToml,
    #[serde(default)]
    variant: Vec<Variant>,
    #[serde(default)]
    ground_truth: GroundTruth,
    #[serde(default)]
    expect: CaseExpect,
}

fn default_after() -> f64 {
    5.0
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepToml {
    rotors: Option<Rotors>,
    efficiency: Option<Axis>,
    at_s: Option<Axis>,
    payload_kg: Option<Axis>,
    payload_offset_m: Option<Vec<[f64; 3]>>,
    wind_mps: Option<Vec<[f64; 3]>>,
    sensor: Option<Vec<SensorError>>,
    sensor_delay_cycles: Option<Vec<u32>>,
    observer: Option<Vec<ObserverTuning>>,
    seed: Option<Axis>,
    fly: Option<Vec<Fly>>,
}

/// A list of numbers, or `{ from, to, step }` (both ends included).
#[derive(Debug, Clone, PartialEq)]
pub struct Axis(pub Vec<f64>);

impl<'de> Deserialize<'de> for Axis {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Axis;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a list of numbers such as [0.0, 0.5] or a range { from = 0.0, to = 1.0, step = 0.25 }")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Axis, A::Error> {
                let mut v = Vec::new();
                while let Some(x) = seq.next_element::<f64>()? {
                    v.push(x);
                }
                Ok(Axis(v))
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Axis, A::Error> {
                let (mut from, mut to, mut step) = (None, None, None);
                while let Some(k) = map.next_key::<String>()? {
                    let slot = match k.as_str() {
                        "from" => &mut from,
                        "to" => &mut to,
                        "step" => &mut step,
                        other => return Err(de::Error::unknown_field(other, &["from", "to", "step"])),
                    };
                    *slot = Some(map.next_value::<f64>()?);
                }
                let (Some(from), Some(to), Some(step)) = (from, to, step) else {
                    return Err(de::Error::custom("a range needs from, to and step"));
                };
                if !(from.is_finite() && to.is_finite() && step.is_finite() && step > 0.0 && to >= from) {
                    return Err(de::Error::custom(format!(
                        "range from {from} to {to} step {step}: needs finite numbers, step > 0 and to ≥ from"
                    )));
                }
                let n = ((to - from) / step + 1e-9).floor() + 1.0;
                if n > MAX_CASES as f64 {
                    return Err(de::Error::custom(format!("range has {n:e} values, more than {MAX_CASES}")));
                }
                // Multiplied, not accumulated, and rounded to 12 decimals: the doubles nearest
                // the decimal values (0.075, not 0.07500000000000001), as bench threshold's edges.
                Ok(Axis((0..n as usize).map(|i| ((from + i as f64 * step) * 1e12).round() / 1e12).collect()))
            }
        }
        d.deserialize_any(V)
    }
}

/// Which rotors fail at the event: `"none"`, `"singles"`, `"pairs"` or a list of sets.
#[derive(Debug, Clone, PartialEq)]
pub enum Rotors {
    Named(String),
    Sets(Vec<Vec<usize>>),
}

impl<'de> Deserialize<'de> for Rotors {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Rotors;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("\"none\", \"singles\", \"pairs\" or a list of rotor sets such as [[1], [2, 5]]")
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<Rotors, E> {
                match s {
                    "none" | "singles" | "pairs" => Ok(Rotors::Named(s.into())),
                    _ => Err(E::custom(format!("`{s}`: use \"none\", \"singles\", \"pairs\" or a list of sets"))),
                }
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Rotors, A::Error> {
                let mut v = Vec::new();
                while let Some(set) = seq.next_element::<Vec<usize>>()? {
                    v.push(set);
                }
                Ok(Rotors::Sets(v))
            }
        }
        d.deserialize_any(V)
    }
}

/// A sensor error present from the start: a bias and a noise scale on one channel.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SensorError {
    pub channel: SensorChannel,
    #[serde(default)]
    pub bias: f64,
    #[serde(default = "one")]
    pub noise_scale: f64,
}

fn one() -> f64 {
    1.0
}

/// Observer settings that replace the base scenario's (absent ones are kept).
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ObserverTuning {
    pub q_thrust: Option<f64>,
    pub q_torque: Option<f64>,
    pub q_accel: Option<f64>,
    pub sigma_p: Option<f64>,
    pub sigma_rate: Option<f64>,
}

/// Who decides the mode: the monitor (the switching framework), or a model forced from the
/// start whatever the monitor says (as Algorithm 1 flies its points).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Fly {
    Monitor,
    M1,
    M2,
    M3,
}

impl Fly {
    pub fn name(self) -> &'static str {
        match self {
            Fly::Monitor => "monitor",
            Fly::M1 => "m1",
            Fly::M2 => "m2",
            Fly::M3 => "m3",
        }
    }

    /// The model index of a forced flight.
    pub fn model(self) -> Option<usize> {
        match self {
            Fly::Monitor => None,
            Fly::M1 => Some(0),
            Fly::M2 => Some(1),
            Fly::M3 => Some(2),
        }
    }
}

/// Thresholds and controller settings that every case is also flown with.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    pub name: String,
    /// σ_th for M1, M2, M3 (default: the airframe's).
    pub sigma_th: Option<[f64; 3]>,
    /// `[controller] altitude_i_limit`, m/s² (default: the base scenario's).
    pub altitude_i_limit: Option<f64>,
}

/// When a flight counts as lost, and when the monitor's word is read.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct GroundTruth {
    /// Altitude below the event's altitude while flying M1 or M2, m.
    pub max_altitude_loss_m: f64,
    /// Tilt at any time after the event, deg.
    pub max_tilt_deg: f64,
    /// The monitor's word is its mean s over [event + delay, event + delay + window].
    pub assess_delay_s: f64,
    pub assess_window_s: f64,
}

impl Default for GroundTruth {
    fn default() -> Self {
        GroundTruth { max_altitude_loss_m: 0.5, max_tilt_deg: 45.0, assess_delay_s: 0.5, assess_window_s: 1.0 }
    }
}

/// What every case must do (each becomes a JUnit failure when it does not).
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct CaseExpect {
    pub no_crash: bool,
    /// Not lost by the ground truth.
    pub safe: bool,
    /// Monitor flights: when s of M1 is negative in the assessment window, the first switch
    /// comes within this many seconds of the event.
    pub switch_within_s: Option<f64>,
    /// Never "safe" said of a flight that was lost.
    pub no_missed_alarm: bool,
}

/// One case: the values of every axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    pub index: usize,
    pub key: String,
    pub variant: usize,
    pub fly: Fly,
    pub rotors: Vec<usize>,
    pub efficiency: f64,
    pub at_s: f64,
    pub payload_kg: f64,
    pub payload_offset_m: [f64; 3],
    pub wind_mps: [f64; 3],
    pub sensor: Option<SensorError>,
    pub sensor_delay_cycles: Option<u32>,
    pub observer: Option<usize>,
    pub seed: u64,
}

/// A loaded campaign and its cases.
#[derive(Debug, Clone)]
pub struct Campaign {
    pub name: String,
    pub path: PathBuf,
    /// `base` as the file gives it (outputs quote it; they must not depend on where they run).
    pub base_as_written: String,
    pub base_path: PathBuf,
    base_text: String,
    pub description: String,
    pub after_s: f64,
    pub variants: Vec<Variant>,
    pub observers: Vec<ObserverTuning>,
    pub ground_truth: GroundTruth,
    pub expect: CaseExpect,
    pub cases: Vec<Case>,
    /// The cases that cover every value of every axis (`prepare` loads these).
    check: Vec<usize>,
    text: String,
    /// Where each variant's airframe is written (`prepare`).
    airframes: Vec<PathBuf>,
    airframe_texts: Vec<String>,
    /// σ_th per variant.
    pub sigma_th: Vec<[f64; 3]>,
    /// FNV-1a of the campaign, base scenario and airframe texts: a resumed or merged folder
    /// must come from the same campaign.
    pub fingerprint: String,
}

fn fnv1a(parts: &[&str]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for p in parts {
        for b in p.bytes().chain([0xff]) {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

/// The shortest text of a number that reads back the same.
fn n(x: f64) -> String {
    format!("{x}")
}

fn v3(v: &[f64; 3]) -> String {
    format!("{},{},{}", v[0], v[1], v[2])
}

/// A campaign error at a field: "campaign FILE:LINE:COL: field `F`: message".
fn invalid(path: &Path, text: &str, field: &str, msg: impl fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("campaign {}: field `{field}`: {msg}", hil_harness::config::locate(path, text, field))
}

impl Campaign {
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("cannot read campaign file {}", path.display()))?;
        let raw: CampaignToml = from_toml_str(path, &text).map_err(|e| anyhow::anyhow!("campaign {e}"))?;
        let bad = |field: &str, msg: String| invalid(path, &text, field, msg);
        let base_path = path.parent().unwrap_or(Path::new(".")).join(&raw.base);
        let base = Scenario::load(&base_path).map_err(|e| bad("base", e.to_string()))?;
        let base_text = std::fs::read_to_string(&base_path).with_context(|| base_path.display().to_string())?;
        let airframe_text = std::fs::read_to_string(&base.airframe_path)
            .with_context(|| format!("cannot read airframe {}", base.airframe_path.display()))?;
        if !(raw.after_s.is_finite() && raw.after_s > 0.0) {
            return Err(bad("after_s", format!("{} must be finite and > 0", raw.after_s)));
        }
        let g = raw.ground_truth;
        for (f, v) in [
            ("ground_truth.max_altitude_loss_m", g.max_altitude_loss_m),
            ("ground_truth.max_tilt_deg", g.max_tilt_deg),
            ("ground_truth.assess_window_s", g.assess_window_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(f, format!("{v} must be finite and > 0")));
            }
        }
        if !(g.assess_delay_s.is_finite() && g.assess_delay_s >= 0.0) {
            return Err(bad("ground_truth.assess_delay_s", format!("{} must be finite and ≥ 0", g.assess_delay_s)));
        }
        if let Some(w) = raw.expect.switch_within_s
            && !(w.is_finite() && w > 0.0)
        {
            return Err(bad("expect.switch_within_s", format!("{w} must be finite and > 0")));
        }
        let n_rotors = base.airframe.n_rotors();
        let sw = raw.sweep;
        let rotor_sets: Vec<Vec<usize>> = match sw.rotors.clone().unwrap_or(Rotors::Named("none".into())) {
            Rotors::Named(s) if s == "none" => vec![vec![]],
            Rotors::Named(s) if s == "singles" => (1..=n_rotors).map(|i| vec![i]).collect(),
            Rotors::Named(_) => (1..=n_rotors).flat_map(|i| (i + 1..=n_rotors).map(move |j| vec![i, j])).collect(),
            Rotors::Sets(sets) => {
                for set in &sets {
                    if let Some(r) = set.iter().find(|&&r| r == 0 || r > n_rotors) {
                        return Err(bad(
                            "sweep.rotors",
                            format!("rotor {r} outside 1..={n_rotors} ({} has {n_rotors})", base.airframe.name),
                        ));
                    }
                    let mut s = set.clone();
                    s.sort_unstable();
                    s.dedup();
                    if s.len() != set.len() {
                        return Err(bad("sweep.rotors", format!("{set:?} names a rotor twice")));
                    }
                }
                sets
            }
        };
        let non_empty = |field: &str, len: usize| -> anyhow::Result<()> {
            if len == 0 { Err(bad(field, "is empty: give at least one value or leave it out".into())) } else { Ok(()) }
        };
        non_empty("sweep.rotors", rotor_sets.len())?;
        let any_rotor = rotor_sets.iter().any(|s| !s.is_empty());
        let efficiency = sw.efficiency.map_or(vec![0.0], |a| a.0);
        non_empty("sweep.efficiency", efficiency.len())?;
        if let Some(e) = efficiency.iter().find(|e| !(0.0..=1.0).contains(*e)) {
            return Err(bad("sweep.efficiency", format!("{e} outside [0, 1] (1 healthy, 0 failed)")));
        }
        if !any_rotor && efficiency.len() > 1 {
            return Err(bad("sweep.efficiency", "has several values but no rotor fails (sweep.rotors)".into()));
        }
        let at_s = sw.at_s.map_or(vec![base.duration_s.min(5.0) / 2.0], |a| a.0);
        non_empty("sweep.at_s", at_s.len())?;
        if let Some(t) = at_s.iter().find(|t| !(t.is_finite() && **t >= 0.0)) {
            return Err(bad("sweep.at_s", format!("{t} must be finite and ≥ 0")));
        }
        let payload = sw.payload_kg.map_or(vec![0.0], |a| a.0);
        non_empty("sweep.payload_kg", payload.len())?;
        let offsets = sw.payload_offset_m.unwrap_or_else(|| vec![[0.0; 3]]);
        non_empty("sweep.payload_offset_m", offsets.len())?;
        let winds = sw.wind_mps.unwrap_or_else(|| vec![[0.0; 3]]);
        non_empty("sweep.wind_mps", winds.len())?;
        let sensors: Vec<Option<SensorError>> = sw.sensor.map_or(vec![None], |v| v.into_iter().map(Some).collect());
        non_empty("sweep.sensor", sensors.len())?;
        let delays: Vec<Option<u32>> = sw.sensor_delay_cycles.map_or(vec![None], |v| v.into_iter().map(Some).collect());
        non_empty("sweep.sensor_delay_cycles", delays.len())?;
        let observers = sw.observer.unwrap_or_default();
        let observer_ix: Vec<Option<usize>> =
            if observers.is_empty() { vec![None] } else { (0..observers.len()).map(Some).collect() };
        let seeds: Vec<u64> = match sw.seed {
            None => vec![base.seed],
            Some(a) => {
                non_empty("sweep.seed", a.0.len())?;
                a.0.iter()
                    .map(|&s| {
                        if s >= 0.0 && s.fract() == 0.0 && s <= 2f64.powi(53) {
                            Ok(s as u64)
                        } else {
                            Err(bad("sweep.seed", format!("{s} is not a whole number ≥ 0")))
                        }
                    })
                    .collect::<anyhow::Result<_>>()?
            }
        };
        let flies = sw.fly.unwrap_or_else(|| vec![Fly::Monitor]);
        non_empty("sweep.fly", flies.len())?;
        let variants = if raw.variant.is_empty() {
            vec![Variant { name: "shipped".into(), sigma_th: None, altitude_i_limit: None }]
        } else {
            raw.variant
        };
        for (i, v) in variants.iter().enumerate() {
            let ok = !v.name.is_empty()
                && v.name.len() <= 32
                && v.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
            if !ok {
                return Err(bad(&format!("variant[{i}].name"), format!("`{}`: 1–32 letters, digits, - or _", v.name)));
            }
            if variants[..i].iter().any(|o| o.name == v.name) {
                return Err(bad(&format!("variant[{i}].name"), format!("`{}` is used twice", v.name)));
            }
        }
        let lengths = [
            variants.len(),
            flies.len(),
            rotor_sets.len(),
            efficiency.len(),
            at_s.len(),
            payload.len(),
            offsets.len(),
            winds.len(),
            sensors.len(),
            delays.len(),
            observer_ix.len(),
            seeds.len(),
        ];
        let total = lengths.iter().try_fold(1usize, |acc, &l| acc.checked_mul(l).filter(|&t| t <= MAX_CASES));
        let Some(total) = total else {
            return Err(bad("sweep", format!("the axes ({lengths:?} values) make more than {MAX_CASES} cases")));
        };
        // The key names every axis that varies, so that a case reads the same in every output.
        let many = |l: usize| l > 1;
        let mut cases = Vec::with_capacity(total);
        // Each value of each axis is checked once, with every other axis at its first value:
        // a scenario field depends on one axis alone, so that covers every case.
        let mut check = Vec::new();
        for (i0, (vi, v)) in variants.iter().enumerate().enumerate() {
            for (i1, &fly) in flies.iter().enumerate() {
                for (i2, rs) in rotor_sets.iter().enumerate() {
                    for (i3, &eta) in efficiency.iter().enumerate() {
                        for (i4, &t) in at_s.iter().enumerate() {
                            for (i5, &p) in payload.iter().enumerate() {
                                for (i6, off) in offsets.iter().enumerate() {
                                    for (i7, w) in winds.iter().enumerate() {
                                        for (i8, sen) in sensors.iter().enumerate() {
                                            for (i9, &dl) in delays.iter().enumerate() {
                                                for (i10, &ob) in observer_ix.iter().enumerate() {
                                                    for (i11, &seed) in seeds.iter().enumerate() {
                                                        let ix = [i0, i1, i2, i3, i4, i5, i6, i7, i8, i9, i10, i11];
                                                        if ix.iter().filter(|&&i| i > 0).count() <= 1 {
                                                            check.push(cases.len());
                                                        }
                                                        let mut key = vec![v.name.clone(), fly.name().to_string()];
                                                        if rs.is_empty() {
                                                            key.push("healthy".into());
                                                        } else {
                                                            let r: Vec<String> =
                                                                rs.iter().map(|r| r.to_string()).collect();
                                                            key.push(format!("r{}", r.join("+")));
                                                            key.push(format!("eta{}", n(eta)));
                                                        }
                                                        key.push(format!("t{}", n(t)));
                                                        if many(payload.len()) {
                                                            key.push(format!("m{}", n(p)));
                                                        }
                                                        if many(offsets.len()) {
                                                            key.push(format!("off{}", v3(off)));
                                                        }
                                                        if many(winds.len()) {
                                                            key.push(format!("wind{}", v3(w)));
                                                        }
                                                        if let (true, Some(s)) = (many(sensors.len()), sen) {
                                                            key.push(format!(
                                                                "{:?}{}x{}",
                                                                s.channel,
                                                                n(s.bias),
                                                                n(s.noise_scale)
                                                            ));
                                                        }
                                                        if let (true, Some(d)) = (many(delays.len()), dl) {
                                                            key.push(format!("delay{d}"));
                                                        }
                                                        if let (true, Some(o)) = (many(observer_ix.len()), ob) {
                                                            key.push(format!("obs{o}"));
                                                        }
                                                        if many(seeds.len()) {
                                                            key.push(format!("seed{seed}"));
                                                        }
                                                        cases.push(Case {
                                                            index: cases.len(),
                                                            key: key.join("/").to_lowercase(),
                                                            variant: vi,
                                                            fly,
                                                            rotors: rs.clone(),
                                                            efficiency: if rs.is_empty() { 1.0 } else { eta },
                                                            at_s: t,
                                                            payload_kg: p,
                                                            payload_offset_m: *off,
                                                            wind_mps: *w,
                                                            sensor: *sen,
                                                            sensor_delay_cycles: dl,
                                                            observer: ob,
                                                            seed,
                                                        });
                                                    }
                                                }
                                            }
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        let name = path.file_stem().map_or_else(|| "campaign".into(), |s| s.to_string_lossy().into_owned());
        let mut sigma_th = Vec::new();
        let mut airframe_texts = Vec::new();
        for (i, v) in variants.iter().enumerate() {
            let th = v.sigma_th.unwrap_or(base.airframe.sigma_th);
            if let Some(x) = th.iter().find(|x| !(0.0..1.0).contains(*x)) {
                return Err(bad(&format!("variant[{i}].sigma_th"), format!("{x} outside [0, 1)")));
            }
            if let Some(l) = v.altitude_i_limit
                && !(l.is_finite() && l >= 0.0)
            {
                return Err(bad(&format!("variant[{i}].altitude_i_limit"), format!("{l} must be finite and ≥ 0")));
            }
            sigma_th.push(th);
            airframe_texts.push(with_sigma_th(&base.airframe_path, &airframe_text, th)?);
        }
        let fingerprint = fnv1a(&[&text, &base_text, &airframe_text]);
        let c = Campaign {
            name,
            path: path.to_path_buf(),
            base_as_written: raw.base.display().to_string(),
            base_path,
            base_text,
            description: raw.description,
            after_s: raw.after_s,
            variants,
            observers,
            ground_truth: g,
            expect: raw.expect,
            cases,
            check,
            text,
            airframes: Vec::new(),
            airframe_texts,
            sigma_th,
            fingerprint,
        };
        Ok(c)
    }

    /// Write each variant's airframe under `dir/airframes/` and check that the cases load as
    /// scenarios: a bad value is refused before anything flies, at its axis in the campaign
    /// file. Returns early (Ok) once `cancel` is set.
    pub fn prepare(&mut self, dir: &Path, cancel: &std::sync::atomic::AtomicBool) -> anyhow::Result<()> {
        let adir = dir.join("airframes");
        std::fs::create_dir_all(&adir).with_context(|| format!("cannot create {}", adir.display()))?;
        let adir = std::fs::canonicalize(&adir).with_context(|| adir.display().to_string())?;
        self.airframes.clear();
        for (v, text) in self.variants.iter().zip(&self.airframe_texts) {
            let p = adir.join(format!("{}.toml", v.name));
            std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
            self.airframes.push(p);
        }
        for &i in &self.check {
            if cancel.load(std::sync::atomic::Ordering::Relaxed) {
                return Ok(());
            }
            let c = &self.cases[i];
            let text = self.scenario_text(c)?;
            if let Err(e) = Scenario::from_toml(&Self::case_path(dir, c), &text) {
                let (field, msg) = match &e {
                    hil_harness::config::scenario::ScenarioError::Invalid { field, message, .. } => (
                        axis_of(field, c),
                        format!("case {} ({}): scenario field `{field}`: {message}", c.index, c.key),
                    ),
                    other => ("sweep", format!("case {} ({}): {other}", c.index, c.key)),
                };
                return Err(invalid(&self.path, &self.text, field, msg));
            }
        }
        Ok(())
    }

    /// Where a case's scenario file is (the run engine writes it there).
    pub fn case_path(dir: &Path, c: &Case) -> PathBuf {
        dir.join("cases").join(format!("{:06}", c.index)).join("scenario.toml")
    }

    /// The case as scenario text: the base with the case written in.
    pub fn scenario_text(&self, c: &Case) -> anyhow::Result<String> {
        use toml_edit::{ArrayOfTables, DocumentMut, Item, Table, value};
        anyhow::ensure!(!self.airframes.is_empty(), "internal: campaign not prepared");
        let mut doc: DocumentMut = self
            .base_text
            .parse()
            .with_context(|| format!("base scenario {}: not valid TOML", self.base_path.display()))?;
        for k in ["fault", "expect", "assess"] {
            doc.remove(k);
        }
        doc["airframe"] = value(self.airframes[c.variant].display().to_string());
        doc["duration_s"] = value(c.at_s + self.after_s);
        doc["seed"] = value(i64::try_from(c.seed).context("seed above 2^63")?);
        let table = |doc: &mut DocumentMut, k: &str| {
            if !doc.contains_table(k) {
                doc[k] = Item::Table(Table::new());
            }
        };
        table(&mut doc, "controller");
        match c.fly.model() {
            None => doc["controller"]["switching"] = value(true),
            Some(i) => {
                doc["controller"]["switching"] = value(false);
                doc["controller"]["initial_mode"] = value(["M1", "M2", "M3"][i]);
            }
        }
        if let Some(l) = self.variants[c.variant].altitude_i_limit {
            doc["controller"]["altitude_i_limit"] = value(l);
        }
        if let Some(d) = c.sensor_delay_cycles {
            table(&mut doc, "sensors");
            doc["sensors"]["delay_cycles"] = value(i64::from(d));
        }
        if let Some(o) = c.observer {
            table(&mut doc, "observer");
            let t = self.observers[o];
            for (k, v) in [
                ("q_thrust", t.q_thrust),
                ("q_torque", t.q_torque),
                ("q_accel", t.q_accel),
                ("sigma_p", t.sigma_p),
                ("sigma_rate", t.sigma_rate),
            ] {
                if let Some(v) = v {
                    doc["observer"][k] = value(v);
                }
            }
        }
        let mut faults = ArrayOfTables::new();
        let mut fault = |at: f64, kind: &str, fill: &dyn Fn(&mut Table)| {
            let mut t = Table::new();
            t["at_s"] = value(at);
            t["kind"] = value(kind);
            fill(&mut t);
            faults.push(t);
        };
        let arr = |v: &[f64; 3]| {
            let mut a = toml_edit::Array::new();
            for x in v {
                a.push(*x);
            }
            value(a)
        };
        if let Some(s) = c.sensor {
            let ch = format!("{:?}", s.channel).to_lowercase();
            fault(0.0, "sensor", &|t| {
                t["channel"] = value(ch.clone());
                t["bias"] = value(s.bias);
                t["noise_scale"] = value(s.noise_scale);
            });
        }
        for &r in &c.rotors {
            fault(c.at_s, "rotor", &|t| {
                t["rotor"] = value(r as i64);
                t["efficiency"] = value(c.efficiency);
            });
        }
        if c.payload_kg != 0.0 {
            fault(c.at_s, "payload", &|t| {
                t["mass_kg"] = value(c.payload_kg);
                t["offset_m"] = arr(&c.payload_offset_m);
            });
        }
        if c.wind_mps != [0.0; 3] {
            fault(c.at_s, "wind", &|t| t["velocity_mps"] = arr(&c.wind_mps));
        }
        if !faults.is_empty() {
            doc["fault"] = Item::ArrayOfTables(faults);
        }
        let mut a = Table::new();
        a["from_s"] = value(c.at_s);
        a["delay_s"] = value(self.ground_truth.assess_delay_s);
        a["window_s"] = value(self.ground_truth.assess_window_s);
        doc["assess"] = Item::Table(a);
        Ok(doc.to_string())
    }

    /// The case as a loaded scenario, as the run engine's roles load it from its file.
    pub fn scenario(&self, c: &Case, dir: &Path) -> anyhow::Result<Scenario> {
        let text = self.scenario_text(c)?;
        let path = Self::case_path(dir, c);
        Ok(Scenario::from_toml(&path, &text)?)
    }
}

/// The airframe text with `sigma_th` set, comments kept; it must still load.
fn with_sigma_th(path: &Path, text: &str, th: [f64; 3]) -> anyhow::Result<String> {
    let mut doc: toml_edit::DocumentMut =
        text.parse().with_context(|| format!("airframe {}: not valid TOML", path.display()))?;
    let mut arr = toml_edit::Array::new();
    for v in th {
        arr.push(v);
    }
    doc["sigma_th"] = toml_edit::value(arr);
    let out = doc.to_string();
    Airframe::from_toml(path, &out).context("the airframe with the variant's sigma_th does not load")?;
    Ok(out)
}

/// The campaign field behind a field of a case's scenario.
fn axis_of(field: &str, c: &Case) -> &'static str {
    // The axis behind each `[[fault]]` of the case, in the order `scenario_text` writes them.
    let mut faults: Vec<&'static str> = Vec::new();
    if c.sensor.is_some() {
        faults.push("sweep.sensor");
    }
    faults.extend(c.rotors.iter().map(|_| "sweep.efficiency"));
    if c.payload_kg != 0.0 {
        faults.push("sweep.payload_kg");
    }
    faults.push("sweep.wind_mps");
    let fault_kind = |i: usize| faults.get(i).copied().unwrap_or("sweep");
    match field {
        f if f.starts_with("fault[") => {
            let i = f[6..].split(']').next().and_then(|n| n.parse().ok()).unwrap_or(0);
            match fault_kind(i) {
                "sweep.payload_kg" if f.ends_with("offset_m") => "sweep.payload_offset_m",
                a => a,
            }
        }
        f if f.starts_with("sensors.") => "sweep.sensor_delay_cycles",
        f if f.starts_with("observer.") => "sweep.observer",
        f if f.starts_with("controller.") => "variant",
        f if f.starts_with("assess.") => "ground_truth",
        f if f.starts_with("duration_s") => "after_s",
        _ => "sweep",
    }
}
