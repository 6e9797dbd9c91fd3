//! Scenario configs: the airframe, timing, plant, sensor, controller, observer and monitor
//! settings, a fault timeline and the expectations checked at the end of a run.
//!
//! - `params`: the settings tables, each with its defaults;
//! - `faults`: the fault timeline and the bounds of a fault (shared with live faults);
//! - `expect`: the expectations and the `[assess]` table;
//! - `validate`: the checks beyond the schema, and the run-length limit.

mod expect;
mod faults;
mod params;
mod validate;

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::config::airframe::{Airframe, AirframeError};
use crate::config::ranges::Warning;
use crate::config::{Positive, TomlError, from_toml_str};

use expect::ExpectTable;
pub use expect::{Assess, Expect, Sign};
pub use faults::{Fault, FaultKind, SensorChannel, fault_limits, validate_fault};
pub use params::{Allocation, ControllerParams, Initial, MonitorParams, ObserverParams, PlantParams, SensorParams};
pub use validate::{MAX_CYCLES, check_length};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioToml {
    airframe: PathBuf,
    #[serde(default = "default_duration")]
    duration_s: Positive,
    #[serde(default = "default_rate")]
    rate_hz: u32,
    #[serde(default)]
    seed: u64,
    #[serde(default)]
    initial: Initial,
    #[serde(default)]
    plant: PlantParams,
    #[serde(default)]
    sensors: SensorParams,
    #[serde(default)]
    controller: ControllerParams,
    #[serde(default)]
    observer: ObserverParams,
    #[serde(default)]
    monitor: MonitorParams,
    #[serde(default)]
    fault: Vec<Fault>,
    #[serde(default)]
    expect: Vec<ExpectTable>,
    #[serde(default)]
    assess: Option<Assess>,
    /// HIL over DroneCAN (see [`crate::config::can`]); absent: a pure simulation.
    #[serde(default)]
    can: Option<crate::config::can::CanToml>,
}

fn default_duration() -> Positive {
    Positive(10.0)
}
fn default_rate() -> u32 {
    1000
}

// Serde defaults the tables share.
fn yes() -> bool {
    true
}
fn one() -> f64 {
    1.0
}

/// A loaded scenario, its airframe resolved.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: String,
    pub path: PathBuf,
    pub airframe_path: PathBuf,
    pub airframe: Airframe,
    pub duration_s: f64,
    pub rate_hz: u32,
    pub seed: u64,
    pub initial: Initial,
    pub plant: PlantParams,
    pub sensors: SensorParams,
    pub controller: ControllerParams,
    pub observer: ObserverParams,
    pub monitor: MonitorParams,
    pub faults: Vec<Fault>,
    pub expect: Vec<Expect>,
    /// `[can]`: rotor thrust comes from ESC telemetry over DroneCAN (HIL mode).
    pub can: Option<crate::config::can::CanConfig>,
    /// `[assess]`: what happened after an event, for campaigns (the summary's `assessment`).
    pub assess: Option<Assess>,
    /// Values that loaded but are odd for a lab vehicle, the airframe's first (the loader
    /// prints nothing: the command that loads the file for its user says them).
    pub warnings: Vec<Warning>,
}

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("scenario {0}")]
    Toml(#[from] TomlError),
    #[error("scenario {path}: field `airframe` ({airframe}): {source}")]
    Airframe { path: PathBuf, airframe: PathBuf, source: Box<AirframeError> },
    /// `at` is "path:line:column" where the text has the field, else the path.
    #[error("scenario {at}: field `{field}`: {message}")]
    Invalid { path: PathBuf, at: String, field: String, message: String },
}

impl ScenarioError {
    /// Points a semantic error at its field's line and column in `text`.
    fn located(self, text: &str) -> Self {
        match self {
            ScenarioError::Invalid { path, field, message, .. } => {
                ScenarioError::Invalid { at: crate::config::locate(&path, text, &field), path, field, message }
            }
            e => e,
        }
    }
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = crate::config::read_config(path)
            .map_err(|source| ScenarioError::Read { path: path.to_path_buf(), source })?;
        Self::from_toml(path, &text)
    }

    /// Parse a scenario; its `airframe` path is relative to the scenario file.
    pub fn from_toml(path: &Path, text: &str) -> Result<Self, ScenarioError> {
        Self::parse(path, text, |raw| {
            let p = path.parent().unwrap_or(Path::new(".")).join(raw);
            let a = Airframe::load(&p)?;
            Ok((p, a))
        })
    }

    /// Parse a scenario whose airframe is given, not read from its `airframe` path (another
    /// host's run: both texts came over the network and are kept at these paths).
    pub fn from_toml_with_airframe(
        path: &Path,
        text: &str,
        airframe_path: &Path,
        airframe_text: &str,
    ) -> Result<Self, ScenarioError> {
        Self::parse(path, text, |_| {
            Ok((airframe_path.to_path_buf(), Airframe::from_toml(airframe_path, airframe_text)?))
        })
    }

    fn parse(
        path: &Path,
        text: &str,
        airframe: impl FnOnce(&Path) -> Result<(PathBuf, Airframe), AirframeError>,
    ) -> Result<Self, ScenarioError> {
        let raw: ScenarioToml = from_toml_str(path, text)?;
        let (airframe_path, airframe) = airframe(&raw.airframe).map_err(|e| ScenarioError::Airframe {
            path: path.to_path_buf(),
            airframe: raw.airframe.clone(),
            source: Box::new(e),
        })?;
        let mut checks = crate::config::ranges::Checks::default();
        let can = match raw.can {
            Some(c) => Some(c.resolve(&airframe, &mut checks).map_err(|(field, message)| {
                let field = format!("can.{}", field.trim_start_matches("can."));
                ScenarioError::Invalid { path: path.to_path_buf(), at: String::new(), field, message }.located(text)
            })?),
            None => None,
        };
        let name = path.file_stem().map_or_else(|| "scenario".into(), |s| s.to_string_lossy().into_owned());
        let mut s = Scenario {
            warnings: airframe.warnings.clone(),
            name,
            path: path.to_path_buf(),
            airframe_path,
            airframe,
            duration_s: raw.duration_s.0,
            rate_hz: raw.rate_hz,
            seed: raw.seed,
            initial: raw.initial,
            plant: raw.plant,
            sensors: raw.sensors,
            controller: raw.controller,
            observer: raw.observer,
            monitor: raw.monitor,
            faults: raw.fault,
            expect: raw.expect.into_iter().map(|t| t.expect).collect(),
            can,
            assess: raw.assess,
        };
        s.validate(&mut checks).map_err(|e| e.located(text))?;
        s.warnings.extend(checks.located("scenario", path, text));
        Ok(s)
    }

    /// Plant cycles in the run.
    pub fn cycles(&self) -> u64 {
        (self.duration_s * f64::from(self.rate_hz)).round() as u64
    }

    pub fn dt(&self) -> f64 {
        1.0 / f64::from(self.rate_hz)
    }

    /// The step in whole ns: `SampleHeader::t_sim_ns` of cycle k is (k + 1) · dt_ns.
    pub fn dt_ns(&self) -> u64 {
        (1e9 / f64::from(self.rate_hz)).round() as u64
    }

    /// The fault timeline as (cycle, fault), sorted by cycle (stable: file order within a
    /// cycle). The fault injector publishes exactly these.
    pub fn fault_schedule(&self) -> Vec<(u64, FaultKind)> {
        let mut v: Vec<(u64, FaultKind)> = self.faults.iter().map(|f| (self.cycle_at(f.at_s.0), f.kind)).collect();
        v.sort_by_key(|(c, _)| *c);
        v
    }

    /// The cycle at which a time falls: faults land on exactly this cycle in every run.
    pub fn cycle_at(&self, t_s: f64) -> u64 {
        (t_s * f64::from(self.rate_hz)).round() as u64
    }

    /// The `--allocation` and `--seed` overrides of `bench sim`, `bench run` and the roles.
    pub fn apply_overrides(&mut self, allocation: Option<&str>, seed: Option<u64>) {
        if let Some(a) = allocation {
            self.controller.allocation = Allocation::parse(a).unwrap_or_default();
        }
        if let Some(seed) = seed {
            self.seed = seed;
        }
    }
}

#[cfg(test)]
mod tests;
