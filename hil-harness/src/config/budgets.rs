//! `configs/budgets.toml`: criterion time budgets (checked by `bench budgets`) and
//! instruction-count limits (enforced by the gungraun benches). One parser for both readers.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::config::{TomlError, from_toml_str};

#[derive(Debug, thiserror::Error)]
pub enum BudgetError {
    #[error("cannot read budget file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error(transparent)]
    Toml(#[from] TomlError),
    #[error("{at}: budget for `{bench}` needs median_ns/p99_ns, or baseline with median_ratio/p99_ratio")]
    Incomplete { at: String, bench: String },
    #[error("{at}: [realtime] {field} must be finite and ≥ 0")]
    Realtime { at: String, field: &'static str },
    #[error("{at}: [lockstep] slowdown must be finite and > 0")]
    Lockstep { at: String },
    #[error("{at}: [calibration] median_ns must be finite and > 0")]
    Calibration { at: String },
    #[error("{path}: [instructions] has no `{name}`")]
    NoInstructionLimit { path: PathBuf, name: String },
    #[error("{at}: [instructions] limit `{name}` names no [[budget]] bench (they share names)")]
    UnknownInstructionBench { at: String, name: String },
}

/// The `[instructions]` limit `name` from the text of `configs/budgets.toml`: the number a
/// gungraun bench sets as its hard limit. The benches embed the file (`include_str!`), so the
/// limit is the one the binary was built with; the path only names the file in errors.
pub fn instruction_limit(text: &str, name: &str) -> Result<u64, BudgetError> {
    Budgets::parse(Path::new("configs/budgets.toml"), text)?.instruction_limit(name)
}

/// One criterion budget.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Budget {
    /// `group/function` or `function`, as criterion names it.
    pub bench: String,
    pub median_ns: Option<f64>,
    pub p99_ns: Option<f64>,
    /// For ratio budgets: the bench measured in the same run to divide by.
    pub baseline: Option<String>,
    pub median_ratio: Option<f64>,
    pub p99_ratio: Option<f64>,
    /// Why this number (kept in the file for the reader).
    #[serde(default)]
    pub note: String,
}

/// The real-time gate (`bench budgets --realtime DIR`): a `bench run --realtime` against
/// `bench floor`'s paced raw chain and the run's own VM stall probe, measured back to back.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeBudget {
    /// The run's monitor-path p99 ÷ the raw chain's.
    pub p99_ratio: f64,
    /// Late verdicts ≤ this × the periods the VM's stalls took + `late_slack`.
    pub late_per_period_lost: f64,
    pub late_slack: u64,
}

/// The lockstep gate (`bench budgets --lockstep DIR`): a `bench run --lockstep` against
/// `bench floor --lockstep`'s unpaced raw chain, measured back to back.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LockstepBudget {
    /// The raw chain's cycles/s ÷ the run's.
    pub slowdown: f64,
}

/// The machine the absolute budgets were set on, by a reference bench that runs no project
/// code: each absolute budget is scaled by this run's reference median ÷ `median_ns`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub bench: String,
    pub median_ns: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Budgets {
    pub budget: Vec<Budget>,
    pub calibration: Option<Calibration>,
    pub realtime: Option<RealtimeBudget>,
    pub lockstep: Option<LockstepBudget>,
    /// Instructions per call (callgrind Ir), by the name of the criterion bench (a
    /// `[[budget]]`) whose work the gungraun bench counts.
    #[serde(default)]
    pub instructions: BTreeMap<String, u64>,
    #[serde(skip)]
    path: PathBuf,
}

impl Budgets {
    pub fn load(path: &Path) -> Result<Self, BudgetError> {
        let text = crate::config::read_config(path)
            .map_err(|source| BudgetError::Read { path: path.to_path_buf(), source })?;
        Self::parse(path, &text)
    }

    /// `path` only names the file in errors (the gungraun benches embed the text).
    pub fn parse(path: &Path, text: &str) -> Result<Self, BudgetError> {
        let mut b: Budgets = from_toml_str(path, text)?;
        b.path = path.to_path_buf();
        let at = |field: &str| crate::config::locate(path, text, field);
        if let Some(r) = &b.realtime {
            let ok = |v: f64| v.is_finite() && v >= 0.0;
            for (field, v) in [("p99_ratio", r.p99_ratio), ("late_per_period_lost", r.late_per_period_lost)] {
                if !ok(v) {
                    return Err(BudgetError::Realtime { at: at(&format!("realtime.{field}")), field });
                }
            }
        }
        if b.lockstep.is_some_and(|l| !(l.slowdown.is_finite() && l.slowdown > 0.0)) {
            return Err(BudgetError::Lockstep { at: at("lockstep.slowdown") });
        }
        if b.calibration.as_ref().is_some_and(|c| !(c.median_ns.is_finite() && c.median_ns > 0.0)) {
            return Err(BudgetError::Calibration { at: at("calibration.median_ns") });
        }
        for (i, x) in b.budget.iter().enumerate() {
            let any = x.median_ns.or(x.p99_ns).or(x.median_ratio).or(x.p99_ratio).is_some();
            let ratio_without_base = (x.median_ratio.is_some() || x.p99_ratio.is_some()) && x.baseline.is_none();
            if !any || ratio_without_base {
                return Err(BudgetError::Incomplete { at: at(&format!("budget[{i}]")), bench: x.bench.clone() });
            }
        }
        // An instruction limit mirrors a criterion bench and carries its name, so a misspelt
        // key is an error here rather than a limit no bench ever reads.
        if let Some(name) = b.instructions.keys().find(|n| !b.budget.iter().any(|x| &x.bench == *n)) {
            return Err(BudgetError::UnknownInstructionBench {
                at: at(&format!("instructions.{name}")),
                name: name.clone(),
            });
        }
        Ok(b)
    }

    pub fn instruction_limit(&self, name: &str) -> Result<u64, BudgetError> {
        self.instructions
            .get(name)
            .copied()
            .ok_or_else(|| BudgetError::NoInstructionLimit { path: self.path.clone(), name: name.to_string() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_file_parses_and_names_what_is_missing() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/budgets.toml");
        let b = Budgets::load(&path).expect("configs/budgets.toml");
        assert!(b.calibration.is_some(), "the absolute budgets name the machine they were set on");
        // Every bench the gungraun benches read: one with a deterministic path per criterion
        // bench, ipc_cycle (three processes) aside.
        for name in [
            "authority/hexa-du2015-pnpnpn",
            "authority/octo-flat-1000",
            "observer_step",
            "monitor_step",
            "plant_step/pinv",
            "plant_step/qp",
            "closed_loop_cycle",
            "dronecan/raw_command_encode",
            "dronecan/status_decode",
        ] {
            assert!(b.instruction_limit(name).is_ok_and(|n| n > 0), "{name}");
        }
        let text = std::fs::read_to_string(&path).expect("read");
        assert_eq!(
            instruction_limit(&text, "closed_loop_cycle").ok(),
            b.instructions.get("closed_loop_cycle").copied()
        );
        let e = b.instruction_limit("nope").expect_err("no such limit").to_string();
        assert!(e.contains("budgets.toml") && e.contains("`nope`"), "{e}");
        let e = instruction_limit(&text, "ipc_cycle/bench").expect_err("not counted").to_string();
        assert!(e.contains("configs/budgets.toml") && e.contains("`ipc_cycle/bench`"), "{e}");
    }

    #[test]
    fn an_instruction_limit_must_name_a_budgeted_bench() {
        let p = Path::new("b.toml");
        let ok = "[[budget]]\nbench = \"plant_step/qp\"\nmedian_ns = 1\n[instructions]\n\"plant_step/qp\" = 10\n";
        assert_eq!(instruction_limit(ok, "plant_step/qp").ok(), Some(10));
        let typo = ok.replace("\"plant_step/qp\" = 10", "\"plant_step/pq\" = 10");
        let e = Budgets::parse(p, &typo).expect_err("misspelt key").to_string();
        assert!(e.contains("b.toml:5:") && e.contains("`plant_step/pq`"), "{e}");
        let e = Budgets::parse(p, &ok.replace("= 10", "= \"10\"")).expect_err("not a number").to_string();
        assert!(e.contains("b.toml:5"), "{e}");
    }

    #[test]
    fn a_ratio_without_baseline_and_an_unknown_key_are_rejected() {
        let p = Path::new("b.toml");
        let two = "[[budget]]\nbench = \"a\"\nmedian_ns = 1\n[[budget]]\nbench = \"x\"\nmedian_ratio = 1.5\n";
        let e = Budgets::parse(p, two).expect_err("no baseline").to_string();
        assert!(e.starts_with("b.toml:4:1: budget for `x`"), "{e}");
        let e = Budgets::parse(p, "[[budget]]\nbench = \"x\"\nmedian_nss = 1\n").expect_err("typo");
        assert!(e.to_string().contains("b.toml:3"), "{e}");
        let cal = "[[budget]]\nbench = \"x\"\nmedian_ns = 1\n[calibration]\nbench = \"c\"\nmedian_ns = 0\n";
        let e = Budgets::parse(p, cal).expect_err("zero reference").to_string();
        assert!(e.contains("b.toml:6:13") && e.contains("[calibration] median_ns"), "{e}");
        let rt = "[[budget]]\nbench = \"x\"\nmedian_ns = 1\n[realtime]\np99_ratio = 1.2\nlate_per_period_lost = -1\nlate_slack = 0\n";
        let e = Budgets::parse(p, rt).expect_err("negative").to_string();
        assert_eq!(e, "b.toml:6:24: [realtime] late_per_period_lost must be finite and ≥ 0");
        let ls = "[[budget]]\nbench = \"x\"\nmedian_ns = 1\n[lockstep]\nslowdown = 0\n";
        let e = Budgets::parse(p, ls).expect_err("zero").to_string();
        assert_eq!(e, "b.toml:5:12: [lockstep] slowdown must be finite and > 0");
        let b = Budgets::parse(p, &ls.replace("= 0", "= 2.5")).expect("valid");
        assert_eq!(b.lockstep.map(|l| l.slowdown), Some(2.5));
    }
}
