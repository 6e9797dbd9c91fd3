//! `bench budgets`: check criterion's results against `configs/budgets.toml` and fail on
//! any excess. Absolute budgets are medians (and optionally the 99th percentile of
//! criterion's per-sample means), scaled by the machine's speed: a reference bench that runs
//! no project code, against its median on the machine the budgets were set on. Cross-process
//! figures are budgeted as a ratio to a baseline measured in the same run, because this
//! machine's noise moves both together.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use serde::Deserialize;

use crate::exit::CliError;

#[derive(Debug, Args)]
pub struct BudgetsArgs {
    /// Criterion's output folder.
    #[arg(long, default_value = "target/criterion")]
    pub criterion_dir: PathBuf,
    /// Budget file.
    #[arg(long, default_value = "configs/budgets.toml")]
    pub budgets: PathBuf,
    /// Also gate a real-time run against the machine's floor, by `[realtime]`: DIR holds
    /// `floor.json` (`bench floor --out`) and `run/summary.json` (`bench run --realtime
    /// --out DIR/run`), measured back to back.
    #[arg(long, value_name = "DIR")]
    pub realtime: Option<PathBuf>,
    /// Also gate a lockstep run against the unpaced raw chain, by `[lockstep]`: DIR holds
    /// `floor.json` (`bench floor --lockstep --out`) and `run/summary.json` (`bench run
    /// --lockstep --out DIR/run`), measured back to back.
    #[arg(long, value_name = "DIR")]
    pub lockstep: Option<PathBuf>,
}

pub use hil_harness::config::budgets::{Budget, Budgets, Calibration, LockstepBudget, RealtimeBudget};

/// Median and p99 of one criterion bench, ns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    pub median_ns: f64,
    pub p99_ns: f64,
}

#[derive(Deserialize)]
struct Estimate {
    point_estimate: f64,
}
#[derive(Deserialize)]
struct Estimates {
    median: Estimate,
}
#[derive(Deserialize)]
struct Sample {
    iters: Vec<f64>,
    times: Vec<f64>,
}

pub fn measured(dir: &Path, bench: &str) -> anyhow::Result<Measured> {
    let base = dir.join(bench).join("new");
    let est_path = base.join("estimates.json");
    let est: Estimates = serde_json::from_slice(
        &std::fs::read(&est_path)
            .with_context(|| format!("no criterion result for `{bench}` ({})", est_path.display()))?,
    )
    .with_context(|| format!("{} is not a criterion estimates file", est_path.display()))?;
    let sample_path = base.join("sample.json");
    let s: Sample = serde_json::from_slice(
        &std::fs::read(&sample_path).with_context(|| format!("reading {}", sample_path.display()))?,
    )
    .with_context(|| format!("{} is not a criterion sample file", sample_path.display()))?;
    let mut per: Vec<f64> = s.iters.iter().zip(&s.times).filter(|(i, _)| **i > 0.0).map(|(i, t)| t / i).collect();
    per.sort_by(f64::total_cmp);
    let p99 = per.get(((per.len() as f64 * 0.99).ceil() as usize).saturating_sub(1)).copied().unwrap_or(f64::NAN);
    Ok(Measured { median_ns: est.median.point_estimate, p99_ns: p99 })
}

/// One row of the table.
#[derive(Debug, Clone)]
pub struct Row {
    pub bench: String,
    pub what: String,
    pub measured: f64,
    pub budget: f64,
    pub unit: &'static str,
}

impl Row {
    pub fn ok(&self) -> bool {
        self.measured <= self.budget
    }
    pub fn headroom(&self) -> f64 {
        self.budget / self.measured
    }
}

/// This machine's speed against the one the budgets were set on: the reference bench's
/// median here ÷ there (2 means half as fast, so every absolute budget doubles).
pub fn speed_factor(dir: &Path, c: &Calibration) -> anyhow::Result<f64> {
    let m = measured(dir, &c.bench).context("[calibration]")?;
    anyhow::ensure!(
        m.median_ns.is_finite() && m.median_ns > 0.0,
        "[calibration]: `{}` measured {} ns",
        c.bench,
        m.median_ns
    );
    Ok(m.median_ns / c.median_ns)
}

/// The rows of the criterion budgets; `scale` multiplies the absolute ones (see
/// [`speed_factor`]), not the ratios.
pub fn check(dir: &Path, budgets: &[Budget], scale: f64) -> anyhow::Result<Vec<Row>> {
    let mut rows = Vec::new();
    for b in budgets {
        let m = measured(dir, &b.bench)?;
        let mut row = |what: &str, measured: f64, budget: Option<f64>, unit: &'static str| {
            if let Some(budget) = budget {
                rows.push(Row { bench: b.bench.clone(), what: what.into(), measured, budget, unit });
            }
        };
        row("median", m.median_ns, b.median_ns.map(|v| v * scale), "ns");
        row("p99", m.p99_ns, b.p99_ns.map(|v| v * scale), "ns");
        if let Some(base) = &b.baseline {
            let bm = measured(dir, base)?;
            row(&format!("median / {base}"), m.median_ns / bm.median_ns, b.median_ratio, "×");
            row(&format!("p99 / {base}"), m.p99_ns / bm.p99_ns, b.p99_ratio, "×");
        }
    }
    Ok(rows)
}

/// `floor.json` and `run/summary.json` of a gate's DIR, the run checked to have completed on
/// `clock` with the floor's wait.
fn gate_pair(dir: &Path, clock: &str) -> anyhow::Result<(serde_json::Value, serde_json::Value)> {
    let read = |p: PathBuf| -> anyhow::Result<serde_json::Value> {
        serde_json::from_slice(&std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?)
            .with_context(|| format!("{} is not JSON", p.display()))
    };
    let (floor, run) = (read(dir.join("floor.json"))?, read(dir.join("run/summary.json"))?);
    anyhow::ensure!(run["clock"] == clock, "{}: not a {} run", dir.join("run").display(), clock.to_lowercase());
    anyhow::ensure!(run["ended"] == "completed", "{}: the run ended {}", dir.join("run").display(), run["ended"]);
    anyhow::ensure!(
        run["wait"] == floor["wait"],
        "the run waits with {}, the floor with {}",
        run["wait"],
        floor["wait"]
    );
    Ok((floor, run))
}

fn num(dir: &Path, v: &serde_json::Value, path: &str) -> anyhow::Result<f64> {
    v.pointer(path).and_then(serde_json::Value::as_f64).with_context(|| format!("no {path} in {}", dir.display()))
}

/// The row of the lockstep gate: how much slower the run's chain cycles than the unpaced raw
/// chain measured beside it.
pub fn check_lockstep(dir: &Path, b: &LockstepBudget) -> anyhow::Result<Row> {
    let (floor, run) = gate_pair(dir, "Lockstep")?;
    anyhow::ensure!(
        floor["lockstep"] == serde_json::Value::Bool(true),
        "{}: a paced floor; the lockstep gate needs `bench floor --lockstep`",
        dir.join("floor.json").display()
    );
    let (raw, bench) = (num(dir, &floor, "/cycles_per_s")?, num(dir, &run, "/cycles_per_s")?);
    anyhow::ensure!(bench > 0.0, "{}: the run made no cycles", dir.join("run").display());
    Ok(Row {
        bench: format!("lockstep, --wait {}", run["wait"].as_str().unwrap_or("?")),
        // Constant text: CI matches a figure over budget in two measurements by it.
        what: "raw chain / run cycles/s".into(),
        measured: raw / bench,
        budget: b.slowdown,
        unit: "×",
    })
}

/// The rows of the real-time gate: the monitor path's p99 against the raw chain's, and the
/// late verdicts against the periods the VM's stalls took in the same run.
pub fn check_realtime(dir: &Path, b: &RealtimeBudget) -> anyhow::Result<Vec<Row>> {
    let (floor, run) = gate_pair(dir, "Realtime")?;
    let num = |v: &serde_json::Value, path: &str| num(dir, v, path);
    anyhow::ensure!(
        floor["lockstep"] != serde_json::Value::Bool(true),
        "{}: an unpaced floor (bench floor --lockstep), not the paced chain",
        dir.join("floor.json").display()
    );
    // Like against like: the same rate (and the same wait, above).
    let (rate, floor_rate) = (num(&run, "/plant_timing/rate_hz")?, num(&floor, "/rate_hz")?);
    anyhow::ensure!(rate == floor_rate, "the run is at {rate} Hz, the floor at {floor_rate} Hz");
    let (run_p99, raw_p99) = (num(&run, "/latency/p99_us")?, num(&floor, "/latency/p99_us")?);
    let late = num(&run, "/plant_timing/late_verdicts")?;
    let lost = num(&run, "/vm_floor/periods_lost")?;
    let fifo =
        if run.pointer("/vm_floor/fifo") == Some(&serde_json::Value::Bool(true)) { "" } else { " (probe not FIFO)" };
    let name = format!("realtime {rate} Hz, --wait {}{fifo}", run["wait"].as_str().unwrap_or("?"));
    Ok(vec![
        Row {
            bench: name.clone(),
            what: "p99 / raw chain p99".into(),
            measured: run_p99 / raw_p99,
            budget: b.p99_ratio,
            unit: "×",
        },
        Row {
            bench: name,
            what: format!("late verdicts ({lost} lost)"),
            measured: late,
            budget: b.late_per_period_lost * lost + b.late_slack as f64,
            unit: "",
        },
    ])
}

pub fn load(path: &Path) -> Result<Budgets, CliError> {
    hil_harness::config::budgets::Budgets::load(path).map_err(|e| CliError::usage(e.into()))
}

pub fn run(args: &BudgetsArgs) -> Result<ExitCode, CliError> {
    let budgets = load(&args.budgets)?;
    let scale = match &budgets.calibration {
        Some(c) => {
            let f = speed_factor(&args.criterion_dir, c).map_err(CliError::usage)?;
            println!(
                "machine speed: `{}` took {:.1} ns here, {:.1} ns where the budgets were set: absolute budgets ×{f:.2}",
                c.bench,
                f * c.median_ns,
                c.median_ns
            );
            f
        }
        None => 1.0,
    };
    let mut rows = check(&args.criterion_dir, &budgets.budget, scale).map_err(CliError::usage)?;
    if let Some(dir) = &args.realtime {
        let b = budgets.realtime.as_ref().ok_or_else(|| {
            CliError::usage(anyhow::anyhow!("--realtime: {} has no [realtime] table", args.budgets.display()))
        })?;
        rows.extend(check_realtime(dir, b).map_err(CliError::usage)?);
    }
    if let Some(dir) = &args.lockstep {
        let b = budgets.lockstep.as_ref().ok_or_else(|| {
            CliError::usage(anyhow::anyhow!("--lockstep: {} has no [lockstep] table", args.budgets.display()))
        })?;
        rows.push(check_lockstep(dir, b).map_err(CliError::usage)?);
    }
    println!("{:<34} {:<26} {:>12} {:>12} {:>9}", "bench", "figure", "measured", "budget", "headroom");
    let fmt = |v: f64, unit: &str| match unit {
        "ns" => format!("{v:.1} ns"),
        "" => format!("{v:.0}"),
        _ => format!("{v:.3}{unit}"),
    };
    for r in &rows {
        println!(
            "{:<34} {:<26} {:>12} {:>12} {:>9} {}",
            r.bench,
            r.what,
            fmt(r.measured, r.unit),
            fmt(r.budget, r.unit),
            if r.measured > 0.0 { format!("{:.2}×", r.headroom()) } else { "–".into() },
            if r.ok() { "" } else { "OVER BUDGET" }
        );
    }
    let over = rows.iter().filter(|r| !r.ok()).count();
    if over > 0 {
        println!("{over} of {} figures over budget", rows.len());
        return Ok(ExitCode::from(1));
    }
    println!("all {} figures within budget", rows.len());
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fake(dir: &Path, bench: &str, median: f64, per_sample: &[f64]) {
        let d = dir.join(bench).join("new");
        std::fs::create_dir_all(&d).expect("dir");
        std::fs::write(
            d.join("estimates.json"),
            format!(r#"{{"median":{{"point_estimate":{median}}},"mean":{{"point_estimate":{median}}}}}"#),
        )
        .expect("write");
        let iters: Vec<String> = per_sample.iter().map(|_| "10".to_string()).collect();
        let times: Vec<String> = per_sample.iter().map(|t| (t * 10.0).to_string()).collect();
        std::fs::write(
            d.join("sample.json"),
            format!(r#"{{"iters":[{}],"times":[{}]}}"#, iters.join(","), times.join(",")),
        )
        .expect("write");
    }

    #[test]
    fn excess_and_ratio_are_caught() {
        let dir = std::env::temp_dir().join(format!("budgets-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        fake(&dir, "a", 100.0, &[90.0, 100.0, 200.0]);
        fake(&dir, "g/raw", 10.0, &[10.0, 11.0]);
        fake(&dir, "g/bench", 16.0, &[16.0, 30.0]);
        let b = |bench: &str| Budget {
            bench: bench.into(),
            median_ns: None,
            p99_ns: None,
            baseline: None,
            median_ratio: None,
            p99_ratio: None,
            note: String::new(),
        };
        let budgets = vec![
            Budget { median_ns: Some(150.0), p99_ns: Some(150.0), ..b("a") },
            Budget { baseline: Some("g/raw".into()), median_ratio: Some(1.5), ..b("g/bench") },
        ];
        let rows = check(&dir, &budgets, 1.0).expect("check");
        assert_eq!(rows.len(), 3);
        assert!(rows[0].ok(), "median 100 within 150");
        assert!(!rows[1].ok(), "p99 200 over 150");
        assert!(!rows[2].ok() && (rows[2].measured - 1.6).abs() < 1e-12, "ratio 1.6 over 1.5");
        assert!(check(&dir, &[b("missing")], 1.0).expect_err("missing").to_string().contains("missing"));

        // A machine half as fast (its reference took 2× as long) doubles the absolute budgets
        // and leaves the ratios alone; one twice as fast halves them.
        fake(&dir, "cal/ref", 80.0, &[80.0]);
        let slow = speed_factor(&dir, &Calibration { bench: "cal/ref".into(), median_ns: 40.0 }).expect("factor");
        assert!((slow - 2.0).abs() < 1e-12, "{slow}");
        let rows = check(&dir, &budgets, slow).expect("check");
        assert!(rows[0].ok() && rows[1].ok(), "p99 200 within 150 × 2");
        assert!(!rows[2].ok() && rows[2].budget == 1.5, "the ratio budget does not scale");
        let fast = speed_factor(&dir, &Calibration { bench: "cal/ref".into(), median_ns: 160.0 }).expect("factor");
        assert!(!check(&dir, &budgets, fast).expect("check")[0].ok(), "median 100 over 150 / 2");
        let e = speed_factor(&dir, &Calibration { bench: "cal/none".into(), median_ns: 40.0 }).expect_err("missing");
        assert!(format!("{e:#}").contains("[calibration]") && format!("{e:#}").contains("cal/none"), "{e:#}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_realtime_gate_takes_only_a_paced_floor_of_the_same_rate_and_wait() {
        let dir = std::env::temp_dir().join(format!("budgets-rt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("run")).expect("dir");
        let floor = |extra: &str| {
            let f = format!(r#"{{"rate_hz":1000,"wait":"yield",{extra}"latency":{{"p99_us":20.0}}}}"#);
            std::fs::write(dir.join("floor.json"), f).expect("write");
        };
        std::fs::write(
            dir.join("run/summary.json"),
            r#"{"clock":"Realtime","ended":"completed","wait":"yield","plant_timing":{"rate_hz":1000,"late_verdicts":3},
               "latency":{"p99_us":30.0},"vm_floor":{"periods_lost":4,"fifo":true}}"#,
        )
        .expect("write");
        let b = RealtimeBudget { p99_ratio: 2.0, late_per_period_lost: 1.5, late_slack: 20 };
        floor("");
        let rows = check_realtime(&dir, &b).expect("paced floor");
        assert!((rows[0].measured - 1.5).abs() < 1e-12 && rows[0].ok(), "{:?}", rows[0].measured);
        assert!(rows[1].measured == 3.0 && rows[1].budget == 26.0, "{} of {}", rows[1].measured, rows[1].budget);
        floor(r#""lockstep":true,"#);
        let e = check_realtime(&dir, &b).expect_err("lockstep floor").to_string();
        assert!(e.contains("bench floor --lockstep"), "{e}");
        std::fs::write(dir.join("floor.json"), r#"{"rate_hz":4000,"wait":"yield","latency":{"p99_us":20.0}}"#)
            .expect("write");
        let e = check_realtime(&dir, &b).expect_err("other rate").to_string();
        assert!(e.contains("the floor at 4000 Hz"), "{e}");

        // Lockstep: the unpaced floor's cycles/s over the run's.
        let l = LockstepBudget { slowdown: 2.0 };
        let e = check_lockstep(&dir, &l).expect_err("a real-time run").to_string();
        assert!(e.contains("not a lockstep run"), "{e}");
        std::fs::write(
            dir.join("run/summary.json"),
            r#"{"clock":"Lockstep","ended":"completed","wait":"yield","cycles_per_s":40000.0}"#,
        )
        .expect("write");
        let e = check_lockstep(&dir, &l).expect_err("a paced floor").to_string();
        assert!(e.contains("needs `bench floor --lockstep`"), "{e}");
        std::fs::write(dir.join("floor.json"), r#"{"wait":"yield","lockstep":true,"cycles_per_s":100000.0}"#)
            .expect("write");
        let row = check_lockstep(&dir, &l).expect("lockstep pair");
        assert!(row.measured == 2.5 && !row.ok(), "{}", row.measured);
        std::fs::write(dir.join("floor.json"), r#"{"wait":"block","lockstep":true,"cycles_per_s":100000.0}"#)
            .expect("write");
        let e = check_lockstep(&dir, &l).expect_err("other wait").to_string();
        assert!(e.contains("the floor with \"block\""), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
