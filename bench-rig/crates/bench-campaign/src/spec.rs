//! A campaign file: a base scenario plus a sweep. Each case is the base scenario with the
//! case's event and settings written in (toml_edit, so the case is a scenario file that
//! `bench sim` and `bench run` load as they load any other).

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::Context;
use hil_harness::config::ranges::{Checks, Warning};
use hil_harness::config::scenario::SensorChannel;
use hil_harness::config::{TomlError, from_toml_str, read_config};
use hil_harness::{Airframe, AirframeError, Scenario, ScenarioError};
use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};

pub use crate::judging::{CaseExpect, GroundTruth};
use crate::sweep::{Axes, SweepToml};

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
    #[serde(default, deserialize_with = "hil_harness::config::exact_opt")]
    pub sigma_th: Option<[f64; 3]>,
    /// `[controller] altitude_i_limit`, m/s² (default: the base scenario's).
    pub altitude_i_limit: Option<f64>,
    /// `[monitor] switch_on_sink`: beyond the seed, the monitor also switches on the
    /// predicted sink (default off: the seed's framework).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub switch_on_sink: bool,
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
    /// Values that loaded but are odd: the base scenario's and airframe's, the campaign's own,
    /// and (after `prepare`) the cases', each named at its axis.
    pub warnings: Vec<Warning>,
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

/// Why a campaign does not load: its file, the base scenario or airframe it names, or a value
/// that cannot be flown. Every one is bad input.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    #[error("cannot read campaign file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("campaign {0}")]
    Toml(#[from] TomlError),
    /// `at` is "path:line:column" where the campaign text has the field, else the path.
    #[error("campaign {at}: field `{field}`: {message}")]
    Invalid { at: String, field: String, message: String },
    /// The base scenario does not load; `at` is where the campaign names it.
    #[error("campaign {at}: field `base`: {source}")]
    Scenario { at: String, base: PathBuf, source: Box<ScenarioError> },
    /// The base scenario's text, read again for the cases.
    #[error("{path}: {source}")]
    ReadBase { path: PathBuf, source: std::io::Error },
    #[error("cannot read airframe {path}: {source}")]
    ReadAirframe { path: PathBuf, source: std::io::Error },
    /// The base scenario's airframe, to write a variant's `sigma_th` into.
    #[error("airframe {path}: not valid TOML: {source}")]
    AirframeToml { path: PathBuf, source: Box<toml_edit::TomlError> },
    /// The airframe with the variant's `sigma_th` written in.
    #[error("the airframe with the variant's sigma_th does not load: {source}")]
    Airframe { variant: String, source: Box<AirframeError> },
}

/// Where the errors of one campaign text point: a field's line and column in it.
#[derive(Clone, Copy)]
pub(crate) struct At<'a> {
    pub path: &'a Path,
    pub text: &'a str,
}

impl At<'_> {
    /// "campaign FILE:LINE:COL: field `F`: message".
    pub fn invalid(self, field: &str, message: impl fmt::Display) -> CampaignError {
        CampaignError::Invalid {
            at: hil_harness::config::locate(self.path, self.text, field),
            field: field.to_string(),
            message: message.to_string(),
        }
    }

    /// A case's warning, at the campaign axis behind it.
    pub fn warning(self, axis: &str, w: &Warning) -> Warning {
        let at = hil_harness::config::locate(self.path, self.text, axis);
        let message = format!("scenario field `{}`: {}", w.field, w.message);
        Warning { file: "campaign", at, field: axis.to_string(), message }
    }

    /// An axis given as an empty list.
    pub fn non_empty(self, field: &str, len: usize) -> Result<(), CampaignError> {
        if len == 0 { Err(self.invalid(field, "is empty: give at least one value or leave it out")) } else { Ok(()) }
    }
}

/// The base scenario and the texts the fingerprint covers.
struct Base {
    scenario: Scenario,
    path: PathBuf,
    text: String,
    airframe_text: String,
}

impl Base {
    /// `base` is relative to the campaign file.
    fn load(at: At, base: &Path) -> Result<Self, CampaignError> {
        let path = at.path.parent().unwrap_or(Path::new(".")).join(base);
        let scenario = Scenario::load(&path).map_err(|e| CampaignError::Scenario {
            at: hil_harness::config::locate(at.path, at.text, "base"),
            base: path.clone(),
            source: Box::new(e),
        })?;
        let text = read_config(&path).map_err(|source| CampaignError::ReadBase { path: path.clone(), source })?;
        let airframe_text = read_config(&scenario.airframe_path)
            .map_err(|source| CampaignError::ReadAirframe { path: scenario.airframe_path.clone(), source })?;
        Ok(Base { scenario, path, text, airframe_text })
    }
}

/// `after_s`, `[ground_truth]` and `[expect]`: the numbers every case is judged with, each in
/// its range (`hil_harness::config::ranges`); odd ones go to `c`.
fn check_judging(at: At, raw: &CampaignToml, c: &mut Checks) -> Result<(), CampaignError> {
    use hil_harness::config::ranges as r;
    let g = raw.ground_truth;
    let mut values = vec![
        ("after_s", raw.after_s, r::SPAN_S),
        ("ground_truth.max_altitude_loss_m", g.max_altitude_loss_m, r::ALTITUDE_ERROR_M),
        ("ground_truth.max_tilt_deg", g.max_tilt_deg, r::TILT_DEG),
        ("ground_truth.assess_delay_s", g.assess_delay_s, r::TIME_S),
        ("ground_truth.assess_window_s", g.assess_window_s, r::SPAN_S),
        ("ground_truth.max_steady_altitude_error_m", g.max_steady_altitude_error_m, r::ALTITUDE_ERROR_M),
        ("ground_truth.recovery_band_m", g.recovery_band_m, r::BAND_M),
    ];
    values.extend(g.settle_s.map(|t| ("ground_truth.settle_s", t, r::TIME_S)));
    values.extend(raw.expect.switch_within_s.map(|w| ("expect.switch_within_s", w, r::SPAN_S)));
    for (f, v, range) in values {
        c.check(f, v, range).map_err(|(f, m)| at.invalid(&f, m))?;
    }
    if let Some(t) = g.settle_s
        && t >= raw.after_s
    {
        return Err(at.invalid("ground_truth.settle_s", format!("{t} must be in [0, after_s {})", raw.after_s)));
    }
    if raw.expect.fail_on.contains(&crate::results::Verdict::Error) {
        return Err(at.invalid("expect.fail_on", "\"error\" always fails its case; list verdicts only".to_string()));
    }
    Ok(())
}

/// The variants (one named `shipped` when the file has none), their names checked.
fn variants(at: At, given: Vec<Variant>) -> Result<Vec<Variant>, CampaignError> {
    let variants = if given.is_empty() {
        vec![Variant { name: "shipped".into(), sigma_th: None, altitude_i_limit: None, switch_on_sink: false }]
    } else {
        given
    };
    for (i, v) in variants.iter().enumerate() {
        let ok = !v.name.is_empty()
            && v.name.len() <= 32
            && v.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok {
            return Err(
                at.invalid(&format!("variant[{i}].name"), format!("`{}`: 1–32 letters, digits, - or _", v.name))
            );
        }
        if variants[..i].iter().any(|o| o.name == v.name) {
            return Err(at.invalid(&format!("variant[{i}].name"), format!("`{}` is used twice", v.name)));
        }
    }
    Ok(variants)
}

/// Each variant's σ_th and airframe text (the base airframe with that σ_th).
fn variant_airframes(at: At, base: &Base, variants: &[Variant]) -> Result<(Vec<[f64; 3]>, Vec<String>), CampaignError> {
    let mut sigma_th = Vec::new();
    let mut airframe_texts = Vec::new();
    for (i, v) in variants.iter().enumerate() {
        let th = v.sigma_th.unwrap_or(base.scenario.airframe.sigma_th);
        if let Some(x) = th.iter().find(|x| !(0.0..1.0).contains(*x)) {
            return Err(at.invalid(&format!("variant[{i}].sigma_th"), format!("{x} outside [0, 1)")));
        }
        if let Some(l) = v.altitude_i_limit {
            let field = format!("variant[{i}].altitude_i_limit");
            hil_harness::config::ranges::ALTITUDE_I_LIMIT.check(l).map_err(|m| at.invalid(&field, m))?;
        }
        sigma_th.push(th);
        airframe_texts.push(with_sigma_th(&base.scenario.airframe_path, &base.airframe_text, th, &v.name)?);
    }
    Ok((sigma_th, airframe_texts))
}

impl Campaign {
    pub fn load(path: &Path) -> Result<Self, CampaignError> {
        let text = read_config(path).map_err(|source| CampaignError::Read { path: path.to_path_buf(), source })?;
        Self::from_toml(path, text)
    }

    /// Parse a campaign read from `path` (its `base` is relative to that path).
    pub fn from_toml(path: &Path, text: String) -> Result<Self, CampaignError> {
        let raw: CampaignToml = from_toml_str(path, &text)?;
        let at = At { path, text: &text };
        let base = Base::load(at, &raw.base)?;
        let mut checks = Checks::default();
        check_judging(at, &raw, &mut checks)?;
        let axes = Axes::resolve(at, raw.sweep, &base.scenario)?;
        let variants = variants(at, raw.variant)?;
        let (cases, check) = axes.expand(at, &variants)?;
        let (sigma_th, airframe_texts) = variant_airframes(at, &base, &variants)?;
        let name = path.file_stem().map_or_else(|| "campaign".into(), |s| s.to_string_lossy().into_owned());
        let fingerprint = fnv1a(&[&text, &base.text, &base.airframe_text]);
        let mut warnings = base.scenario.warnings.clone();
        warnings.extend(checks.located("campaign", path, &text));
        Ok(Campaign {
            warnings,
            name,
            path: path.to_path_buf(),
            base_as_written: raw.base.display().to_string(),
            base_path: base.path,
            base_text: base.text,
            description: raw.description,
            after_s: raw.after_s,
            variants,
            observers: axes.observers,
            ground_truth: raw.ground_truth,
            expect: {
                let mut e = raw.expect.clone();
                if e.no_missed_alarm && !e.fail_on.contains(&crate::results::Verdict::MissedAlarm) {
                    e.fail_on.push(crate::results::Verdict::MissedAlarm);
                }
                e
            },
            cases,
            check,
            text,
            airframes: Vec::new(),
            airframe_texts,
            sigma_th,
            fingerprint,
        })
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
        let mut found = Vec::new();
        for &i in &self.check {
            if cancel.load(std::sync::atomic::Ordering::Relaxed) {
                return Ok(());
            }
            let c = &self.cases[i];
            let text = self.scenario_text(c)?;
            let at = At { path: &self.path, text: &self.text };
            match Scenario::from_toml(&Self::case_path(dir, c), &text) {
                Ok(s) => {
                    for w in s.warnings.into_iter().filter(|w| w.file == "scenario") {
                        let said = |o: &Warning| o.message == w.message && (o.field == w.field || o.file == "campaign");
                        if !self.warnings.iter().chain(&found).any(said) {
                            found.push(at.warning(axis_of(&w.field, c), &w));
                        }
                    }
                }
                Err(e) => {
                    let (field, msg) = match &e {
                        ScenarioError::Invalid { field, message, .. } => (
                            axis_of(field, c),
                            format!("case {} ({}): scenario field `{field}`: {message}", c.index, c.key),
                        ),
                        other => ("sweep", format!("case {} ({}): {other}", c.index, c.key)),
                    };
                    return Err(at.invalid(field, msg).into());
                }
            }
        }
        self.warnings.extend(found);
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
        self.write_settings(&mut doc, c);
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
        a["settle_s"] = value(self.ground_truth.settle_s.unwrap_or(0.7 * self.after_s));
        a["band_m"] = value(self.ground_truth.recovery_band_m);
        doc["assess"] = Item::Table(a);
        Ok(doc.to_string())
    }

    /// The case's `[controller]`, `[monitor]`, `[sensors]` and `[observer]` settings.
    fn write_settings(&self, doc: &mut toml_edit::DocumentMut, c: &Case) {
        use toml_edit::{DocumentMut, Item, Table, value};
        let table = |doc: &mut DocumentMut, k: &str| {
            if !doc.contains_table(k) {
                doc[k] = Item::Table(Table::new());
            }
        };
        table(doc, "controller");
        match c.fly.model() {
            None => doc["controller"]["switching"] = value(true),
            Some(i) => {
                doc["controller"]["switching"] = value(false);
                doc["controller"]["initial_mode"] = value(["M1", "M2", "M3"][i]);
                // Forced at the event: forced from the start, M3 descends and lands before it.
                doc["controller"]["forced_from_s"] = value(c.at_s);
            }
        }
        if let Some(l) = self.variants[c.variant].altitude_i_limit {
            doc["controller"]["altitude_i_limit"] = value(l);
        }
        // The predicted sink is judged against the transient's bound.
        table(doc, "monitor");
        doc["monitor"]["sink_bound_m"] = value(self.ground_truth.max_altitude_loss_m);
        if self.variants[c.variant].switch_on_sink {
            doc["monitor"]["switch_on_sink"] = value(true);
        }
        if let Some(d) = c.sensor_delay_cycles {
            table(doc, "sensors");
            doc["sensors"]["delay_cycles"] = value(i64::from(d));
        }
        if let Some(o) = c.observer {
            table(doc, "observer");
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
    }

    /// The case as a loaded scenario, as the run engine's roles load it from its file.
    pub fn scenario(&self, c: &Case, dir: &Path) -> anyhow::Result<Scenario> {
        let text = self.scenario_text(c)?;
        let path = Self::case_path(dir, c);
        Ok(Scenario::from_toml(&path, &text)?)
    }
}

/// The airframe text with `sigma_th` set, comments kept; it must still load.
fn with_sigma_th(path: &Path, text: &str, th: [f64; 3], variant: &str) -> Result<String, CampaignError> {
    let mut doc: toml_edit::DocumentMut =
        text.parse().map_err(|e| CampaignError::AirframeToml { path: path.to_path_buf(), source: Box::new(e) })?;
    let mut arr = toml_edit::Array::new();
    for v in th {
        arr.push(v);
    }
    doc["sigma_th"] = toml_edit::value(arr);
    let out = doc.to_string();
    Airframe::from_toml(path, &out)
        .map_err(|e| CampaignError::Airframe { variant: variant.to_string(), source: Box::new(e) })?;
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
        f if f.starts_with("controller.") || f == "monitor.switch_on_sink" => "variant",
        f if f.starts_with("monitor.sink_bound_m") => "ground_truth.max_altitude_loss_m",
        f if f.starts_with("assess.") => "ground_truth",
        f if f.starts_with("duration_s") => "after_s",
        _ => "sweep",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A campaign file in a fresh folder whose base is the shipped PNPNPN rotor-failure scenario.
    fn campaign(name: &str, body: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("bench-campaign-spec-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../configs/scenarios/hexa-rotor2-fail.toml");
        let p = dir.join(format!("{name}.toml"));
        std::fs::write(&p, format!("base = {:?}\n{body}", base.display().to_string())).expect("campaign file");
        p
    }

    fn error(name: &str, body: &str) -> (PathBuf, CampaignError) {
        let p = campaign(name, body);
        let e = Campaign::load(&p).expect_err("refused");
        remove(&p);
        (p, e)
    }

    fn remove(p: &Path) {
        std::fs::remove_dir_all(p.parent().expect("a folder")).ok();
    }

    #[test]
    fn each_error_says_where_and_what() {
        let missing = std::env::temp_dir().join("bench-campaign-spec-no-such-file.toml");
        let e = Campaign::load(&missing).expect_err("refused");
        assert!(matches!(e, CampaignError::Read { .. }), "{e:?}");
        assert!(e.to_string().starts_with(&format!("cannot read campaign file {}: ", missing.display())), "{e}");

        let (p, e) = error("unknown", "[sweep]\nrotor = \"singles\"\n");
        assert!(matches!(e, CampaignError::Toml(_)), "{e:?}");
        assert!(e.to_string().starts_with(&format!("campaign {}:3:1: unknown field `rotor`", p.display())), "{e}");

        let (p, e) = error("rotor9", "[sweep]\nrotors = [[2], [9]]\n");
        let CampaignError::Invalid { at, field, message } = &e else { panic!("{e:?}") };
        assert_eq!((at.as_str(), field.as_str()), (format!("{}:3:10", p.display()).as_str(), "sweep.rotors"));
        assert_eq!(message, "rotor 9 outside 1..=6 (hexa-du2015-pnpnpn has 6)");
        assert_eq!(e.to_string(), format!("campaign {at}: field `sweep.rotors`: {message}"));

        let p = campaign("nobase", "");
        std::fs::write(&p, "base = \"no-such-scenario.toml\"\n").expect("campaign file");
        let e = Campaign::load(&p).expect_err("refused");
        remove(&p);
        assert!(matches!(&e, CampaignError::Scenario { source, .. } if matches!(**source, ScenarioError::Read { .. })));
        assert!(
            e.to_string().starts_with(&format!("campaign {}:1:8: field `base`: cannot read scenario", p.display()))
        );

        let (_, e) = error("th", "[[variant]]\nname = \"x\"\nsigma_th = [0.8, 1.0, 0.4]\n");
        assert!(matches!(&e, CampaignError::Invalid { field, .. } if field == "variant[0].sigma_th"), "{e:?}");
    }

    #[test]
    fn arrays_too_long_and_files_too_big_are_refused() {
        for (body, at) in [
            ("[[variant]]\nname = \"x\"\nsigma_th = [0.4, 0.4, 0.4, 0.4]\n", ":4:12"),
            ("[sweep]\nwind_mps = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 2.0]]\n", ":3:30"),
            ("[sweep]\npayload_offset_m = [[0.0, 0.0, 0.0, 0.0]]\n", ":3:21"),
        ] {
            let (p, e) = error("long", body);
            let want = format!("campaign {}{at}: 4 items given, 3 expected", p.display());
            assert!(e.to_string().starts_with(&want), "{body}: {e}");
        }
        let (p, e) = error("big", &"# padding\n".repeat(110_000));
        assert!(matches!(e, CampaignError::Read { .. }), "{e:?}");
        assert!(e.to_string().contains(&format!("{}: larger than 1024 KiB", p.display())), "{e}");
    }

    #[test]
    fn cases_run_the_last_axis_fastest_and_check_each_value_once() {
        let p = campaign("order", "[sweep]\nrotors = [[1], [2, 5]]\nefficiency = [0.0, 0.5]\nseed = [1, 2]\n");
        let c = Campaign::load(&p).expect("loads");
        remove(&p);
        let keys: Vec<&str> = c.cases.iter().map(|c| c.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "shipped/monitor/r1/eta0/t2.5/seed1",
                "shipped/monitor/r1/eta0/t2.5/seed2",
                "shipped/monitor/r1/eta0.5/t2.5/seed1",
                "shipped/monitor/r1/eta0.5/t2.5/seed2",
                "shipped/monitor/r2+5/eta0/t2.5/seed1",
                "shipped/monitor/r2+5/eta0/t2.5/seed2",
                "shipped/monitor/r2+5/eta0.5/t2.5/seed1",
                "shipped/monitor/r2+5/eta0.5/t2.5/seed2",
            ]
        );
        assert!(c.cases.iter().enumerate().all(|(i, c)| c.index == i));
        assert_eq!(c.check, [0, 1, 2, 4]);
        assert_eq!((c.cases[7].rotors.as_slice(), c.cases[7].efficiency, c.cases[7].seed), (&[2, 5][..], 0.5, 2));
    }

    /// Issue 27, item 15: the campaign's own numbers have ranges too, refused at their place;
    /// a case's odd value is a warning named at the axis that made it.
    #[test]
    fn campaign_values_out_of_range_are_refused_and_odd_ones_named_at_their_axis() {
        for (body, at) in [
            ("after_s = 1e300\n", ":2:11: field `after_s`: 1e300 s is outside"),
            ("[ground_truth]\nmax_tilt_deg = 1e9\n", ":3:16: field `ground_truth.max_tilt_deg`"),
            (
                "[ground_truth]\nrecovery_band_m = nan\n",
                ":3:19: field `ground_truth.recovery_band_m`: must be a finite",
            ),
        ] {
            let (p, e) = error("range", body);
            assert!(e.to_string().starts_with(&format!("campaign {}{at}", p.display())), "{body}: {e}");
        }
        let p = campaign("odd", "[[sweep.observer]]\nq_thrust = 500.0\n");
        let mut c = Campaign::load(&p).expect("loads");
        assert!(c.warnings.is_empty(), "{:?}", c.warnings);
        let dir = p.parent().expect("dir").join("out");
        c.prepare(&dir, &std::sync::atomic::AtomicBool::new(false)).expect("prepared");
        remove(&p);
        let w: Vec<String> = c.warnings.iter().map(|w| w.to_string()).collect();
        assert_eq!(w.len(), 1, "{w:?}");
        let want = format!(
            "campaign {}:2:1: field `sweep.observer`: scenario field `observer.q_thrust`: 500 is outside the usual",
            p.display()
        );
        assert!(w[0].starts_with(&want), "{w:?}");
    }

    #[test]
    fn shipped_campaigns_load_without_warnings() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../configs/campaigns");
        let out = std::env::temp_dir().join(format!("bench-campaign-spec-{}-shipped", std::process::id()));
        let mut n = 0;
        for e in std::fs::read_dir(&dir).expect("campaigns").flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "toml") {
                let mut c = Campaign::load(&p).unwrap_or_else(|e| panic!("{e}"));
                c.prepare(&out.join(&c.name), &std::sync::atomic::AtomicBool::new(false)).expect("prepared");
                assert!(c.warnings.is_empty(), "{}: {:?}", p.display(), c.warnings);
                n += 1;
            }
        }
        std::fs::remove_dir_all(&out).ok();
        assert!(n >= 5, "{n} campaigns");
    }
}
