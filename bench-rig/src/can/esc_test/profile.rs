//! Test profiles (`configs/esc-tests/*.toml`): what to command, for how long, and the cut-off
//! limits. Parse errors and invalid values name file:line:column like every other config.

use std::path::{Path, PathBuf};

use hil_harness::Scenario;
use hil_harness::config::can::Curve;
use hil_harness::config::{TomlError, from_toml_str, locate};
use serde::Deserialize;

use crate::can::loadcell::LoadCellConfig;

/// Longest test a profile may ask for, s (a day: endurance runs).
pub const MAX_DURATION_S: f64 = 86_400.0;
/// Most levels (or pauses) a profile may list: the per-step tables are this long at most.
pub const MAX_LEVELS: usize = 256;
/// Longest settling hold, s: settling keeps one hold's samples for its two passes.
pub const MAX_SETTLING_HOLD_S: f64 = 10.0;

#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    #[error("cannot read ESC test profile {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("ESC test profile {0}")]
    Toml(#[from] TomlError),
    /// `at` is "path:line:column" where the text has the field, else the path.
    #[error("ESC test profile {at}: field `{field}`: {message}")]
    Invalid { at: String, field: String, message: String },
    #[error("ESC test profile {path}: field `scenario` ({scenario}): {source}")]
    Scenario { path: PathBuf, scenario: String, source: Box<hil_harness::config::scenario::ScenarioError> },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Shape {
    Sine,
    Chirp,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stream {
    /// `/esc/command` `thrust_n` (a CAN run).
    #[default]
    EscCommand,
    /// `/plant` `f_cmd` (any run, `bench sim --out` too).
    Plant,
}

fn yes() -> bool {
    true
}

/// `[test]`: the kind and its parameters. Commands are fractions of full scale.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Test {
    /// Each level held `settle_s + sample_s`; the steady state is the mean over the last
    /// `sample_s`.
    Step { levels: Vec<f64>, settle_s: f64, sample_s: f64 },
    /// `from` → `to` at `rate_per_s` (and back down), holding `pause_s` at each `pause_at`.
    Ramp {
        #[serde(default)]
        from: f64,
        to: f64,
        rate_per_s: f64,
        #[serde(default = "yes")]
        down: bool,
        #[serde(default)]
        pause_at: Vec<f64>,
        #[serde(default)]
        pause_s: f64,
    },
    /// offset + amplitude · sin(phase): a sine at f0, or a linear chirp f0 → f1.
    Sweep { shape: Shape, offset: f64, amplitude: f64, f0_hz: f64, f1_hz: Option<f64>, duration_s: f64 },
    /// One level for `duration_s`; the summary gives the temperature and current trend.
    Endurance { level: f64, duration_s: f64 },
    /// Steps held `hold_s` each: 10–90 % rise time and the time to ±5 % of the final RPM.
    Settling { levels: Vec<f64>, hold_s: f64 },
    /// One rotor's thrust commands of a recording, mapped through the tested motor's
    /// `thrust_to_command`, from `from_s` to `to_s` of the recording.
    Replay {
        recording: String,
        rotor: usize,
        #[serde(default)]
        stream: Stream,
        #[serde(default)]
        from_s: f64,
        to_s: Option<f64>,
    },
}

/// `[cutoff]`: each one zeroes the ESCs, names itself and its value, and ends the test with
/// exit 1. Defaults suit a 4S–6S pack and a 30–40 A ESC.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CutOffs {
    pub max_current_a: f64,
    pub max_temperature_c: f64,
    pub min_voltage_v: f64,
    /// |RPM − expected| beyond this fraction of `max_rpm` ...
    pub rpm_band: f64,
    /// ... for longer than this: stalled or desynchronised.
    pub rpm_band_s: f64,
    /// No ESC Status from a tested ESC for this long (or three of its Status periods, if
    /// longer).
    pub telemetry_loss_s: f64,
    /// An ESC that does not report the field (NaN, as UDRAL says for unknown values) is cut
    /// off; otherwise its cut-off is off, with a warning.
    pub require_current: bool,
    pub require_temperature: bool,
    pub require_voltage: bool,
}

impl Default for CutOffs {
    fn default() -> Self {
        CutOffs {
            max_current_a: 40.0,
            max_temperature_c: 90.0,
            min_voltage_v: 10.5,
            rpm_band: 0.25,
            rpm_band_s: 0.5,
            telemetry_loss_s: 0.25,
            require_current: false,
            require_temperature: false,
            require_voltage: false,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProfileToml {
    /// The scenario whose `[can]` table gives the interface, node IDs, curves and interlocks.
    scenario: String,
    #[serde(default)]
    escs: Option<Vec<u8>>,
    #[serde(default)]
    command_rate_hz: Option<f64>,
    test: Test,
    #[serde(default)]
    cutoff: CutOffs,
    /// A thrust stand's load cell under the first tested ESC's motor.
    #[serde(default)]
    load_cell: Option<LoadCellConfig>,
}

/// A steady-state window: `level` commanded over [t0, t1), averaged over [w0, t1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub level: f64,
    pub t0: f64,
    pub w0: f64,
    pub t1: f64,
}

/// What the test commands over time.
#[derive(Debug, Clone, PartialEq)]
pub enum Plan {
    /// Piecewise linear through (t, command); two knots at one t make a step.
    Knots(Vec<(f64, f64)>),
    Sweep {
        shape: Shape,
        offset: f64,
        amplitude: f64,
        f0: f64,
        f1: f64,
        duration: f64,
    },
    /// Zero-order hold of (t, command) samples (a replay).
    Held(Vec<(f64, f64)>),
}

impl Plan {
    /// The command at `t` s into the test; `None` once it is over.
    pub fn command_at(&self, t: f64) -> Option<f64> {
        if !(t >= 0.0 && t <= self.duration()) {
            return None;
        }
        Some(match self {
            Plan::Knots(k) => {
                let i = k.partition_point(|p| p.0 <= t);
                if i == 0 {
                    k[0].1
                } else if i >= k.len() {
                    k[k.len() - 1].1
                } else {
                    let (a, b) = (k[i - 1], k[i]);
                    a.1 + (b.1 - a.1) * (t - a.0) / (b.0 - a.0)
                }
            }
            Plan::Sweep { shape, offset, amplitude, f0, f1, duration } => {
                let phase = match shape {
                    Shape::Sine => f0 * t,
                    Shape::Chirp => f0 * t + (f1 - f0) * t * t / (2.0 * duration),
                };
                offset + amplitude * (std::f64::consts::TAU * phase).sin()
            }
            Plan::Held(s) => {
                let i = s.partition_point(|p| p.0 <= t);
                s[i.saturating_sub(1)].1
            }
        })
    }

    pub fn duration(&self) -> f64 {
        match self {
            Plan::Knots(k) | Plan::Held(k) => k.last().map_or(0.0, |p| p.0),
            Plan::Sweep { duration, .. } => *duration,
        }
    }

    /// The largest command the plan asks for.
    pub fn peak(&self) -> f64 {
        match self {
            Plan::Knots(k) | Plan::Held(k) => k.iter().map(|p| p.1).fold(0.0, f64::max),
            Plan::Sweep { offset, amplitude, .. } => offset + amplitude,
        }
    }
}

/// A loaded profile, its scenario and the ESCs it tests.
#[derive(Debug, Clone)]
pub struct Profile {
    pub path: PathBuf,
    pub name: String,
    pub scenario: Scenario,
    pub escs: Vec<u8>,
    pub command_rate_hz: f64,
    pub test: Test,
    pub cutoff: CutOffs,
    pub load_cell: Option<LoadCellConfig>,
    /// Where `[test]` starts, for errors found when the plan is made (a replay's recording).
    text: String,
}

fn invalid(path: &Path, text: &str, field: &str, message: String) -> ProfileError {
    ProfileError::Invalid { at: locate(path, text, field), field: field.to_string(), message }
}

fn in_range(v: f64, lo: f64, hi: f64) -> bool {
    v.is_finite() && v >= lo && v <= hi
}

impl Profile {
    /// `scenario`: instead of the profile's (`bench esc-test --scenario`).
    pub fn load(path: &Path, scenario: Option<&Path>) -> Result<Self, ProfileError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ProfileError::Read { path: path.to_path_buf(), source })?;
        Self::from_toml(path, &text, scenario)
    }

    pub fn from_toml(path: &Path, text: &str, scenario: Option<&Path>) -> Result<Self, ProfileError> {
        let mut raw: ProfileToml = from_toml_str(path, text)?;
        let bad = |field: &str, message: String| invalid(path, text, field, message);
        let base = path.parent().unwrap_or(Path::new("."));
        let scenario_path = match scenario {
            Some(s) => {
                raw.scenario = s.display().to_string();
                s.to_path_buf()
            }
            None => base.join(&raw.scenario),
        };
        let scenario = Scenario::load(&scenario_path).map_err(|e| ProfileError::Scenario {
            path: path.to_path_buf(),
            scenario: raw.scenario.clone(),
            source: Box::new(e),
        })?;
        let Some(can) = &scenario.can else {
            return Err(bad("scenario", format!("{} has no [can] table (the ESCs' bus and map)", raw.scenario)));
        };
        let escs = raw.escs.unwrap_or_else(|| vec![can.motors[0].esc_index]);
        if escs.is_empty() {
            return Err(bad("escs", "list at least one ESC index".into()));
        }
        for (i, e) in escs.iter().enumerate() {
            if can.rotor_of_esc(*e).is_none() {
                return Err(bad(&format!("escs[{i}]"), format!("ESC {e} is not in {}'s [can] table", raw.scenario)));
            }
            if escs[..i].contains(e) {
                return Err(bad(&format!("escs[{i}]"), format!("ESC {e} listed twice")));
            }
        }
        let command_rate_hz = raw.command_rate_hz.unwrap_or(can.command_rate_hz);
        if !in_range(command_rate_hz, 1.0, 2000.0) {
            return Err(bad("command_rate_hz", format!("{command_rate_hz} outside 1..=2000")));
        }
        check_test(&raw.test, &bad)?;
        check_cutoffs(&raw.cutoff, &bad)?;
        if let Some(lc) = &raw.load_cell {
            lc.validate().map_err(|(f, m)| bad(&f, m))?;
        }
        let name = path.file_stem().map_or_else(|| "esc-test".into(), |s| s.to_string_lossy().into_owned());
        Ok(Profile {
            path: path.to_path_buf(),
            name,
            scenario,
            escs,
            command_rate_hz,
            test: raw.test,
            cutoff: raw.cutoff,
            load_cell: raw.load_cell,
            text: text.to_string(),
        })
    }

    pub fn kind(&self) -> &'static str {
        match self.test {
            Test::Step { .. } => "step",
            Test::Ramp { .. } => "ramp",
            Test::Sweep { .. } => "sweep",
            Test::Endurance { .. } => "endurance",
            Test::Settling { .. } => "settling",
            Test::Replay { .. } => "replay",
        }
    }

    fn invalid(&self, field: &str, message: String) -> ProfileError {
        invalid(&self.path, &self.text, field, message)
    }

    /// The command plan. A replay reads its recording here and maps each thrust through
    /// `thrust_to_command` (the first tested ESC's curve).
    pub fn plan(&self, thrust_to_command: &Curve) -> Result<Plan, ProfileError> {
        Ok(match &self.test {
            Test::Step { levels, settle_s, sample_s } => Plan::Knots(holds(levels, settle_s + sample_s)),
            Test::Settling { levels, hold_s } => Plan::Knots(holds(levels, *hold_s)),
            Test::Endurance { level, duration_s } => Plan::Knots(vec![(0.0, *level), (*duration_s, *level)]),
            Test::Sweep { shape, offset, amplitude, f0_hz, f1_hz, duration_s } => Plan::Sweep {
                shape: *shape,
                offset: *offset,
                amplitude: *amplitude,
                f0: *f0_hz,
                f1: f1_hz.unwrap_or(*f0_hz),
                duration: *duration_s,
            },
            Test::Ramp { from, to, rate_per_s, down, pause_at, pause_s } => {
                Plan::Knots(ramp(*from, *to, *rate_per_s, *down, pause_at, *pause_s))
            }
            Test::Replay { recording, rotor, stream, from_s, to_s } => {
                let path = self.path.parent().unwrap_or(Path::new(".")).join(recording);
                let src = replay_source(&path, *rotor, *stream, *from_s, *to_s)
                    .map_err(|m| self.invalid("test.recording", format!("{}: {m}", path.display())))?;
                if src.len() < 2 {
                    return Err(self.invalid(
                        "test.from_s",
                        format!("fewer than 2 samples between from_s and to_s in {}", path.display()),
                    ));
                }
                Plan::Held(src.into_iter().map(|(t, f)| (t, thrust_to_command.eval(f))).collect())
            }
        })
    }

    /// The steady-state windows (steps, ramp pauses, the endurance hold).
    pub fn windows(&self) -> Vec<Window> {
        match &self.test {
            Test::Step { levels, settle_s, sample_s } => {
                let d = settle_s + sample_s;
                levels
                    .iter()
                    .enumerate()
                    .map(|(i, &l)| {
                        let t0 = i as f64 * d;
                        Window { level: l, t0, w0: t0 + settle_s, t1: t0 + d }
                    })
                    .collect()
            }
            Test::Settling { levels, hold_s } => levels
                .iter()
                .enumerate()
                .map(|(i, &l)| {
                    let t0 = i as f64 * hold_s;
                    // The final RPM: the last quarter of the hold.
                    Window { level: l, t0, w0: t0 + 0.75 * hold_s, t1: t0 + hold_s }
                })
                .collect(),
            Test::Endurance { level, duration_s } => {
                vec![Window { level: *level, t0: 0.0, w0: duration_s.min(1.0) * 0.5, t1: *duration_s }]
            }
            Test::Ramp { from, to, rate_per_s, down, pause_at, pause_s } if *pause_s > 0.0 => {
                let k = ramp(*from, *to, *rate_per_s, *down, pause_at, *pause_s);
                k.windows(2)
                    .filter(|w| w[0].1 == w[1].1 && w[1].0 - w[0].0 >= *pause_s * 0.999)
                    .map(|w| Window { level: w[0].1, t0: w[0].0, w0: w[0].0 + 0.5 * pause_s, t1: w[1].0 })
                    .collect()
            }
            _ => Vec::new(),
        }
    }
}

/// Knots holding each level for `d` s, stepping at once between them.
fn holds(levels: &[f64], d: f64) -> Vec<(f64, f64)> {
    let mut k = Vec::with_capacity(2 * levels.len());
    for (i, &l) in levels.iter().enumerate() {
        k.push((i as f64 * d, l));
        k.push(((i + 1) as f64 * d, l));
    }
    k
}

fn ramp(from: f64, to: f64, rate: f64, down: bool, pause_at: &[f64], pause_s: f64) -> Vec<(f64, f64)> {
    let mut k = vec![(0.0, from)];
    let go = |target: f64, k: &mut Vec<(f64, f64)>| {
        let (t, c) = k[k.len() - 1];
        k.push((t + (target - c).abs() / rate, target));
        if pause_s > 0.0 {
            k.push((t + (target - c).abs() / rate + pause_s, target));
        }
    };
    let mut up: Vec<f64> = pause_at.iter().copied().filter(|p| *p > from && *p < to).collect();
    up.sort_by(f64::total_cmp);
    for &p in &up {
        go(p, &mut k);
    }
    let (t, c) = k[k.len() - 1];
    k.push((t + (to - c).abs() / rate, to));
    if down {
        for &p in up.iter().rev() {
            go(p, &mut k);
        }
        let (t, c) = k[k.len() - 1];
        k.push((t + (c - from).abs() / rate, from));
    }
    k
}

fn check_levels(levels: &[f64], field: &str, bad: &dyn Fn(&str, String) -> ProfileError) -> Result<(), ProfileError> {
    if levels.is_empty() || levels.len() > MAX_LEVELS {
        return Err(bad(field, format!("give 1..={MAX_LEVELS} levels, got {}", levels.len())));
    }
    for (i, l) in levels.iter().enumerate() {
        if !in_range(*l, 0.0, 1.0) {
            return Err(bad(&format!("{field}[{i}]"), format!("{l} outside [0, 1] (fraction of full scale)")));
        }
    }
    Ok(())
}

fn check_test(t: &Test, bad: &dyn Fn(&str, String) -> ProfileError) -> Result<(), ProfileError> {
    let positive = |f: &str, v: f64, max: f64| {
        if v.is_finite() && v > 0.0 && v <= max { Ok(()) } else { Err(bad(f, format!("{v} outside (0, {max}]"))) }
    };
    let command = |f: &str, v: f64| {
        if in_range(v, 0.0, 1.0) { Ok(()) } else { Err(bad(f, format!("{v} outside [0, 1] (fraction of full scale)"))) }
    };
    let total = match t {
        Test::Step { levels, settle_s, sample_s } => {
            check_levels(levels, "test.levels", bad)?;
            positive("test.settle_s", *settle_s, 3600.0)?;
            positive("test.sample_s", *sample_s, 3600.0)?;
            levels.len() as f64 * (settle_s + sample_s)
        }
        Test::Settling { levels, hold_s } => {
            check_levels(levels, "test.levels", bad)?;
            positive("test.hold_s", *hold_s, MAX_SETTLING_HOLD_S)?;
            levels.len() as f64 * hold_s
        }
        Test::Endurance { level, duration_s } => {
            command("test.level", *level)?;
            positive("test.duration_s", *duration_s, MAX_DURATION_S)?;
            *duration_s
        }
        Test::Sweep { offset, amplitude, f0_hz, f1_hz, duration_s, .. } => {
            command("test.offset", *offset)?;
            positive("test.f0_hz", *f0_hz, 200.0)?;
            if let Some(f1) = f1_hz {
                positive("test.f1_hz", *f1, 200.0)?;
            }
            positive("test.duration_s", *duration_s, MAX_DURATION_S)?;
            if !(amplitude.is_finite() && *amplitude >= 0.0 && offset - amplitude >= 0.0 && offset + amplitude <= 1.0) {
                return Err(bad("test.amplitude", format!("offset ± {amplitude} leaves [0, 1]")));
            }
            *duration_s
        }
        Test::Ramp { from, to, rate_per_s, pause_at, pause_s, .. } => {
            command("test.from", *from)?;
            command("test.to", *to)?;
            if to <= from {
                return Err(bad("test.to", format!("{to} must be above from = {from}")));
            }
            positive("test.rate_per_s", *rate_per_s, 1000.0)?;
            if pause_at.len() > MAX_LEVELS {
                return Err(bad("test.pause_at", format!("at most {MAX_LEVELS} pauses")));
            }
            for (i, p) in pause_at.iter().enumerate() {
                command(&format!("test.pause_at[{i}]"), *p)?;
            }
            if !in_range(*pause_s, 0.0, 3600.0) {
                return Err(bad("test.pause_s", format!("{pause_s} outside [0, 3600]")));
            }
            2.0 * ((to - from) / rate_per_s + pause_at.len() as f64 * pause_s)
        }
        Test::Replay { rotor, from_s, to_s, .. } => {
            if !(1..=hil_harness::MAX_ROTORS).contains(rotor) {
                return Err(bad(
                    "test.rotor",
                    format!("{rotor} outside 1..={} (rotors count from 1)", hil_harness::MAX_ROTORS),
                ));
            }
            if !in_range(*from_s, 0.0, MAX_DURATION_S) {
                return Err(bad("test.from_s", format!("{from_s} outside [0, {MAX_DURATION_S}]")));
            }
            if let Some(to) = to_s
                && !(to.is_finite() && to > from_s)
            {
                return Err(bad("test.to_s", format!("{to} must be after from_s = {from_s}")));
            }
            to_s.map_or(0.0, |to| to - from_s)
        }
    };
    if total > MAX_DURATION_S {
        return Err(bad("test", format!("the test would last {total:.0} s, more than {MAX_DURATION_S} s")));
    }
    Ok(())
}

fn check_cutoffs(c: &CutOffs, bad: &dyn Fn(&str, String) -> ProfileError) -> Result<(), ProfileError> {
    for (f, v, lo, hi) in [
        ("cutoff.max_current_a", c.max_current_a, 0.0, 1000.0),
        ("cutoff.max_temperature_c", c.max_temperature_c, -50.0, 200.0),
        ("cutoff.min_voltage_v", c.min_voltage_v, 0.0, 200.0),
        ("cutoff.rpm_band", c.rpm_band, 0.0, 1.0),
        ("cutoff.rpm_band_s", c.rpm_band_s, 0.0, 60.0),
        ("cutoff.telemetry_loss_s", c.telemetry_loss_s, 0.0, 10.0),
    ] {
        if !in_range(v, lo, hi) || (v == 0.0 && f != "cutoff.min_voltage_v") {
            return Err(bad(f, format!("{v} outside ({lo}, {hi}]")));
        }
    }
    Ok(())
}

/// (t from `from_s`, thrust N) of rotor `rotor` (from 1) in a recording's stream.
fn replay_source(
    path: &Path,
    rotor: usize,
    stream: Stream,
    from_s: f64,
    to_s: Option<f64>,
) -> Result<Vec<(f64, f64)>, String> {
    let start = bench_record::record::run_start_ns(path).map_err(|e| format!("{e:#}"))?;
    let (topic, field) = match stream {
        Stream::EscCommand => ("/esc/command", "thrust_n"),
        Stream::Plant => ("/plant", "f_cmd"),
    };
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    let mut out = Vec::new();
    let messages = mcap::MessageStream::new(&bytes).map_err(|e| format!("not an MCAP file: {e}"))?;
    for m in messages {
        let m = m.map_err(|e| format!("corrupt message: {e}"))?;
        if m.channel.topic != topic {
            continue;
        }
        let t = m.log_time.saturating_sub(start) as f64 * 1e-9;
        if t < from_s || to_s.is_some_and(|to| t > to) {
            continue;
        }
        let body: serde_json::Value =
            serde_json::from_slice(&m.data).map_err(|e| format!("bad JSON on {topic}: {e}"))?;
        if body["header"]["preroll"].as_bool() == Some(true) {
            continue;
        }
        let f = body[field]
            .get(rotor - 1)
            .and_then(serde_json::Value::as_f64)
            .ok_or_else(|| format!("{topic} has no {field}[{}] (rotor {rotor})", rotor - 1))?;
        if !f.is_finite() {
            return Err(format!("{topic} {field}[{}] at t = {t} s is not finite", rotor - 1));
        }
        out.push((t - from_s, f));
    }
    if out.is_empty() {
        return Err(format!("no {topic} messages between {from_s} s and {to_s:?} s"));
    }
    // Messages are in file order; a replay needs them in time order.
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knots_step_and_interpolate() {
        let p = Plan::Knots(holds(&[0.2, 0.5], 1.0));
        assert_eq!(p.command_at(0.5), Some(0.2));
        assert_eq!(p.command_at(1.5), Some(0.5));
        assert_eq!(p.command_at(2.5), None);
        assert_eq!(p.peak(), 0.5);
        let r = Plan::Knots(ramp(0.0, 0.5, 0.5, true, &[0.25], 1.0));
        // Up to 0.25 in 0.5 s, pause 1 s, on to 0.5 in 0.5 s, down with the pause again.
        assert_eq!(r.duration(), 4.0);
        assert_eq!(r.command_at(1.0), Some(0.25));
        assert!((r.command_at(1.75).expect("on") - 0.375).abs() < 1e-12);
    }

    #[test]
    fn chirp_starts_at_the_offset() {
        let p = Plan::Sweep { shape: Shape::Chirp, offset: 0.4, amplitude: 0.1, f0: 1.0, f1: 5.0, duration: 2.0 };
        assert_eq!(p.command_at(0.0), Some(0.4));
        assert!((p.peak() - 0.5).abs() < 1e-12);
    }
}
