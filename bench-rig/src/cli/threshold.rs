//! `bench threshold`: the seed's Algorithm 1 over a disturbance grid, in parallel, with a
//! Table-2-style result and optionally the threshold written into the airframe file.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use std::time::Instant;

use anyhow::Context;
use clap::Args;
use hil_harness::{Airframe, Scenario};
use indicatif::{ProgressBar, ProgressStyle};
use monitor::Model;
use serde::Serialize;
use sim_plant::algorithm1::{
    BinTally, Grid, Outcome, PlantModel, Progress, StabilityCriterion, ThresholdError, ThresholdRun, ThresholdSetup,
    Walk, axis_names, bounding_box, default_base, exact_sensors, run_algorithm1,
};

use crate::exit::CliError;

/// Default plant and controller rate of threshold runs: a quarter of `bench sim`'s 1000 Hz,
/// a quarter of the cost, and the same verdict at every point (README, "Thresholds").
pub const DEFAULT_RATE_HZ: u32 = 250;

/// `LO..HI,LO..HI,...`: one finite range per axis of the model.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxArg(pub Vec<(f64, f64)>);

pub fn parse_box(s: &str) -> Result<BoxArg, String> {
    let mut v = Vec::new();
    for (i, part) in s.split(',').map(str::trim).enumerate() {
        let (lo, hi) = part
            .split_once("..")
            .ok_or_else(|| format!("axis {}: expected LO..HI such as -1.5..1.5, got `{part}`", i + 1))?;
        let num = |x: &str| -> Result<f64, String> {
            let v: f64 = x.trim().parse().map_err(|_| format!("axis {}: `{}` is not a number", i + 1, x.trim()))?;
            if v.is_finite() { Ok(v) } else { Err(format!("axis {}: `{}` is not finite", i + 1, x.trim())) }
        };
        let (lo, hi) = (num(lo)?, num(hi)?);
        if lo > hi {
            return Err(format!("axis {}: LO {lo} is above HI {hi}", i + 1));
        }
        v.push((lo, hi));
    }
    Ok(BoxArg(v))
}

fn parse_model(s: &str) -> Result<Model, String> {
    s.parse()
}

#[derive(Debug, Args)]
pub struct ThresholdArgs {
    /// Airframe TOML (see configs/airframes/).
    #[arg(long, value_name = "FILE")]
    pub airframe: PathBuf,
    /// Model whose threshold to find: m1 (4-DoF), m2 (yaw given up), m3 (level only).
    #[arg(long, default_value = "m1", value_parser = parse_model)]
    pub model: Model,
    /// Grid points per axis, endpoints included.
    #[arg(long, default_value_t = 21)]
    pub nd: usize,
    /// Bin width Δσ, in (0, 1].
    #[arg(long, default_value_t = 0.1)]
    pub dsigma: f64,
    /// Disturbance box, one LO..HI per model axis (M1: thrust,τx,τy,τz; M2: thrust,τx,τy;
    /// M3: τx,τy). Default: the bounding box of Ω.
    #[arg(long = "box", value_name = "LO..HI,...", value_parser = parse_box, allow_hyphen_values = true)]
    pub bounds: Option<BoxArg>,
    /// Simulated time per point, s (points stop earlier once clearly stable or diverging).
    #[arg(long, default_value_t = 30.0)]
    pub horizon_s: f64,
    /// Take plant, sensor, controller and initial-condition settings from this scenario
    /// (its faults, expectations and rate are not used).
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Plant: nonlinear (as `bench sim`) or linear (the seed's model (3)).
    #[arg(long, default_value = "nonlinear", value_parser = ["nonlinear", "linear"])]
    pub plant: String,
    /// Plant and controller rate of the threshold runs, Hz.
    #[arg(long, default_value_t = DEFAULT_RATE_HZ)]
    pub rate_hz: u32,
    /// Worker threads (default: all cores, or RAYON_NUM_THREADS).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Simulate every point to the end of the horizon (checks the early exit).
    #[arg(long)]
    pub no_early_exit: bool,
    /// The whole of Table 2: every point with σ > 0. Without it, the bins are walked from the
    /// top and the walk stops in the first bin with an unstable point, which decides σ_th.
    #[arg(long)]
    pub table: bool,
    /// Write every grid point (disturbance, σ, bin, verdict, cycles) to this CSV file.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write σ_th into the airframe file's `sigma_th` entry for the model.
    #[arg(long)]
    pub write: bool,
}

#[derive(Debug, Serialize)]
struct JsonBin {
    lo: f64,
    hi: f64,
    total: u64,
    stable: u64,
    sigma_zero: u64,
    decided: u64,
}

#[derive(Debug, Serialize)]
struct JsonReport<'a> {
    airframe: &'a str,
    model: &'a str,
    nd: usize,
    dsigma: f64,
    #[serde(rename = "box")]
    bounds: &'a [(f64, f64)],
    plant: &'a str,
    rate_hz: u32,
    /// "table" (every point) or "decide" (down to the bin that decides σ_th).
    walk: &'a str,
    criterion: StabilityCriterion,
    bins: Vec<JsonBin>,
    sigma_th: Option<f64>,
    /// Definition 2: sup σ over the points judged unstable, and where it lies.
    definition2: Option<JsonDefinition2>,
    points: usize,
    simulated: u64,
    sigma_zero: u64,
    cycles: u64,
    unstable: std::collections::BTreeMap<&'static str, u64>,
    interrupted: bool,
    seconds: f64,
    written: bool,
}

#[derive(Debug, Serialize)]
struct JsonDefinition2 {
    sigma_th: f64,
    /// Grid index and the lumped disturbance d = [thrust N, τx, τy, τz N·m] of that point.
    index: usize,
    d: [f64; 4],
    /// Every point with σ > 0 judged (`--table`); else a lower bound from the points flown.
    complete: bool,
}

fn definition2_json(grid: &Grid, setup: &ThresholdSetup, run: &ThresholdRun) -> Option<JsonDefinition2> {
    let (index, sigma_th, complete) = run.definition2()?;
    let d = grid.disturbance(index, &setup.base.airframe);
    Some(JsonDefinition2 { sigma_th, index, d: [d[0], d[1], d[2], d[3]], complete })
}

fn usage(e: impl Into<anyhow::Error>) -> CliError {
    CliError::usage(e.into())
}

/// The flag that sets a field of the threshold setup or grid.
fn flag(field: &str) -> &str {
    match field {
        "nd" => "--nd",
        "dsigma" => "--dsigma",
        "bounds" => "--box",
        "model" => "--model",
        "horizon_s" => "--horizon-s",
        "rate_hz" => "--rate-hz",
        other => other,
    }
}

/// The library's error with the flag in place of the field it names.
fn flagged(e: ThresholdError) -> anyhow::Error {
    match e.field() {
        Some(field) => anyhow::anyhow!(e.describe(flag(field))),
        None => e.into(),
    }
}

/// The setup, grid and Δσ from the arguments; every error here is bad input.
pub fn prepare(args: &ThresholdArgs) -> Result<(ThresholdSetup, Grid), CliError> {
    let airframe = Airframe::load(&args.airframe).map_err(usage)?;
    crate::exit::warn_config(&airframe.warnings);
    if !(args.dsigma > 0.0 && args.dsigma <= 1.0) {
        return Err(usage(flagged(ThresholdError::Dsigma(args.dsigma))));
    }
    let mut base = match &args.scenario {
        Some(p) => {
            let mut s = Scenario::load(p).map_err(usage)?;
            // Its own airframe's are not this run's: --airframe replaces it.
            crate::exit::warn_config(&s.warnings.iter().filter(|w| w.file == "scenario").cloned().collect::<Vec<_>>());
            s.airframe = airframe.clone();
            s.airframe_path = args.airframe.clone();
            s
        }
        None => {
            let mut s = default_base(airframe.clone(), args.airframe.clone(), args.rate_hz);
            s.sensors = exact_sensors();
            s
        }
    };
    base.rate_hz = args.rate_hz;
    let plant_model = if args.plant == "linear" { PlantModel::Linear } else { PlantModel::Nonlinear };
    let criterion =
        StabilityCriterion { horizon_s: args.horizon_s, early_exit: !args.no_early_exit, ..Default::default() };
    let setup = ThresholdSetup::new(base, args.model, plant_model, criterion).map_err(|e| match e {
        ThresholdError::Sim(_) => {
            usage(anyhow::Error::from(e).context(format!("airframe {}", args.airframe.display())))
        }
        e => usage(flagged(e)),
    })?;
    let bounds = args.bounds.clone().map_or_else(|| bounding_box(&airframe, args.model), |b| b.0);
    let grid = Grid::new(args.model, args.nd, bounds).map_err(|e| usage(flagged(e)))?;
    Ok((setup, grid))
}

fn percentage(b: &BinTally) -> String {
    if b.decided == 0 {
        return "-".into();
    }
    let p = 100.0 * b.stable as f64 / b.decided as f64;
    // Never print 100% for a bin that has an unstable point.
    let p = if b.stable < b.decided { p.min(99.9) } else { p };
    if b.stable == b.decided { "100%".into() } else { format!("{p:.1}%") }
}

fn fmt_edge(x: f64) -> String {
    let s = format!("{x:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s.is_empty() || s == "-0" { "0".into() } else { s.into() }
}

/// The top bin is closed: it holds σ = 1.
fn bin_label(k: usize, b: &BinTally) -> String {
    let close = if k == 0 { ']' } else { ')' };
    format!("[{}, {}{close}", fmt_edge(b.lo), fmt_edge(b.hi))
}

fn print_table(args: &ThresholdArgs, setup: &ThresholdSetup, run: &ThresholdRun, airframe: &Airframe, secs: f64) {
    let m = args.model;
    let n = m.index() + 1;
    println!(
        "threshold: airframe {}, model {} ({} axes), n_d = {}, Δσ = {}",
        airframe.name,
        m,
        run.grid.axes(),
        run.grid.nd,
        args.dsigma
    );
    let names = axis_names(m);
    let bx: Vec<String> = run
        .grid
        .bounds
        .iter()
        .zip(names)
        .map(|((lo, hi), name)| format!("{name} [{}, {}]", fmt_edge(*lo), fmt_edge(*hi)))
        .collect();
    println!("box: {}", bx.join(", "));
    println!(
        "closed loop: {} plant, {} Hz, horizon {} s, {} controller forced",
        args.plant,
        setup.base.rate_hz,
        setup.criterion.horizon_s,
        m.mode()
    );
    println!();
    println!("{:<14} {:>9} {:>9} {:>11}", format!("σ{n}"), "N_total", "N_stable", "Percentage");
    // Deciding σ_th walks down to its bin; the bins below it were not needed.
    let walked = if args.table { run.bins.len() } else { deciding_bin(run).map_or(run.bins.len(), |k| k + 1) };
    for (k, b) in run.bins.iter().enumerate().take(walked) {
        let partial =
            if b.decided < b.total { format!("  ({} of {} decided)", b.decided, b.total) } else { String::new() };
        println!("{:<14} {:>9} {:>9} {:>11}{partial}", bin_label(k, b), b.total, b.stable, percentage(b));
    }
    if walked < run.bins.len() {
        let rest: u64 = run.bins[walked..].iter().map(|b| b.total).sum();
        println!("{:<14} {rest:>9}  not simulated: σ_th is decided above (--table for every bin)", "below");
    }
    let zero: u64 = run.bins.iter().map(|b| b.sigma_zero).sum();
    if let Some((k, b)) = run.bins.iter().enumerate().take(walked).find(|(_, b)| b.sigma_zero > 0) {
        println!(
            "  {zero} points with σ = 0 (outside Ω: uncontrollable by Theorem 1) are counted unstable in {} without simulation",
            bin_label(k, b)
        );
    }
    println!();
    match run.sigma_th {
        Some(th) if th < 1.0 => println!("σ{n},th = {}  (Algorithm 1, Δσ = {})", fmt_edge(th), args.dsigma),
        Some(th) => println!("σ{n},th = {}: even the top bin has an unstable point; no usable threshold", fmt_edge(th)),
        None => println!("σ{n},th: not determined (interrupted before Algorithm 1 could stop)"),
    }
    if let Some((i, sup, complete)) = run.definition2() {
        let d = run.grid.disturbance(i, &setup.base.airframe);
        println!(
            "σ{n},th = {sup:.4} by Definition 2 (sup σ over the unstable points{}), at d = [{:.3} N, {:.3}, {:.3}, {:.3} N·m]",
            if complete { "" } else { " flown: a lower bound; --table flies them all" },
            d[0],
            d[1],
            d[2],
            d[3]
        );
    }
    let reasons: Vec<String> = run.unstable_reasons().iter().map(|(u, c)| format!("{} {c}", u.name())).collect();
    if !reasons.is_empty() {
        println!("unstable: {}", reasons.join(", "));
    }
    println!(
        "points {}, simulated {} ({} plant cycles) in {:.1} s{}",
        run.points.len(),
        run.simulated,
        run.cycles(),
        secs,
        if run.interrupted {
            format!(", INTERRUPTED after {} of {}", run.simulated, run.to_simulate)
        } else {
            String::new()
        }
    );
}

/// The bin whose unstable point decided σ_th (the first from the top with one).
fn deciding_bin(run: &ThresholdRun) -> Option<usize> {
    run.bins.iter().position(|b| b.stable < b.decided)
}

/// One row per grid point, in grid order.
pub fn write_points_csv(path: &Path, run: &ThresholdRun) -> anyhow::Result<()> {
    use std::io::Write;
    let f = std::fs::File::create(path).with_context(|| format!("cannot create CSV file {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    let names = axis_names(run.grid.model);
    let werr = |e: std::io::Error| anyhow::Error::from(e).context(format!("writing {}", path.display()));
    writeln!(w, "index,{},sigma,bin_lo,bin_hi,verdict,cycles", names.join(",")).map_err(werr)?;
    for (i, p) in run.points.iter().enumerate() {
        let d = run.grid.point(i);
        let coords: Vec<String> = d[..run.grid.axes()].iter().map(f64::to_string).collect();
        let b = &run.bins[p.bin as usize];
        let verdict = match p.outcome {
            Outcome::Stable => "stable",
            Outcome::Unstable(u) => u.name(),
            Outcome::Skipped => "skipped",
        };
        writeln!(w, "{i},{},{},{},{},{verdict},{}", coords.join(","), p.sigma, b.lo, b.hi, p.cycles).map_err(werr)?;
    }
    w.flush().map_err(werr)?;
    Ok(())
}

/// Set entry `index` of the file's `sigma_th` array to `value`, keeping the rest of the file
/// (comments, layout) as it is. The edited text must still load as an airframe.
pub fn write_threshold(path: &Path, index: usize, value: f64) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read airframe file {}", path.display()))?;
    let current = Airframe::from_toml(path, &text)?.sigma_th;
    let mut doc: toml_edit::DocumentMut =
        text.parse().with_context(|| format!("airframe {}: not valid TOML", path.display()))?;
    match doc.get_mut("sigma_th") {
        Some(item) => {
            let arr = item
                .as_array_mut()
                .with_context(|| format!("airframe {}: field `sigma_th` is not an inline array", path.display()))?;
            anyhow::ensure!(
                arr.len() == 3,
                "airframe {}: field `sigma_th` has {} entries, expected 3",
                path.display(),
                arr.len()
            );
            arr.replace(index, value);
        }
        None => {
            let mut th = current;
            th[index] = value;
            let mut arr = toml_edit::Array::new();
            for v in th {
                arr.push(v);
            }
            doc.insert("sigma_th", toml_edit::value(arr));
        }
    }
    let out = doc.to_string();
    Airframe::from_toml(path, &out).context("the edited airframe does not load")?;
    // Write beside and rename: an interrupted write never leaves half a file.
    let tmp = path.with_extension("toml.threshold-tmp");
    std::fs::write(&tmp, &out).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot replace {}", path.display()))?;
    Ok(())
}

pub fn run(args: &ThresholdArgs) -> Result<ExitCode, CliError> {
    let (setup, grid) = prepare(args)?;
    if args.threads == Some(0) {
        return Err(usage(anyhow::anyhow!("--threads: must be at least 1")));
    }
    // First Ctrl-C: finish the points in flight and print the partial table. Second: quit.
    let cancel = crate::exit::cancel_on_ctrl_c();
    let pool = match args.threads {
        Some(n) => Some(rayon::ThreadPoolBuilder::new().num_threads(n).build().context("thread pool")?),
        None => None,
    };
    let (run, secs) = simulate(args, &setup, &grid, pool.as_ref(), &cancel).map_err(|e| CliError::from(flagged(e)))?;

    if let Some(path) = &args.csv {
        write_points_csv(path, &run)?;
    }
    let written = write_sigma_th(args, &run)?;
    if args.json {
        let report = json_report(args, &setup, &grid, &run, secs, written);
        println!("{}", serde_json::to_string_pretty(&report).map_err(anyhow::Error::from)?);
    } else {
        print_table(args, &setup, &run, &setup.base.airframe, secs);
    }
    Ok(if run.interrupted { ExitCode::from(130) } else { ExitCode::SUCCESS })
}

/// Algorithm 1 over the grid, on the pool if there is one, with a progress bar on stderr;
/// and the seconds it took.
fn simulate(
    args: &ThresholdArgs,
    setup: &ThresholdSetup,
    grid: &Grid,
    pool: Option<&rayon::ThreadPool>,
    cancel: &std::sync::atomic::AtomicBool,
) -> Result<(ThresholdRun, f64), ThresholdError> {
    eprintln!(
        "threshold: {} grid points ({} per axis on {} axes); Ctrl-C prints the partial table",
        grid.len(),
        grid.nd,
        grid.axes()
    );
    let bar = ProgressBar::hidden();
    let progress = |p: Progress| match p {
        Progress::Planned(n) => {
            bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
            bar.set_length(n);
            bar.set_style(
                ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} points simulated, ETA {eta}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar())
                    .progress_chars("=> "),
            );
        }
        Progress::Done(n) => bar.inc(n),
    };
    let start = Instant::now();
    let walk = if args.table { Walk::Table } else { Walk::Decide };
    let work = || run_algorithm1(setup, grid, args.dsigma, walk, &progress, cancel);
    let result = match pool {
        Some(p) => p.install(work),
        None => work(),
    };
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    Ok((result?, secs))
}

/// `--write`: σ_th into the airframe file, only from a finished run and inside [0, 1).
/// Whether it was written.
fn write_sigma_th(args: &ThresholdArgs, run: &ThresholdRun) -> Result<bool, CliError> {
    if !args.write {
        return Ok(false);
    }
    match run.sigma_th {
        _ if run.interrupted => {
            eprintln!("--write: not writing a threshold from an interrupted run");
            Ok(false)
        }
        Some(th) if (0.0..1.0).contains(&th) => {
            write_threshold(&args.airframe, args.model.index(), th)?;
            eprintln!("wrote sigma_th[{}] = {} into {}", args.model.index(), th, args.airframe.display());
            Ok(true)
        }
        th => Err(anyhow::anyhow!(
            "--write: Algorithm 1 gave σ_th = {th:?}, outside [0, 1): nothing written to {}",
            args.airframe.display()
        )
        .into()),
    }
}

fn json_report<'a>(
    args: &'a ThresholdArgs,
    setup: &'a ThresholdSetup,
    grid: &'a Grid,
    run: &ThresholdRun,
    secs: f64,
    written: bool,
) -> JsonReport<'a> {
    let bins = run
        .bins
        .iter()
        .map(|b| JsonBin {
            lo: b.lo,
            hi: b.hi,
            total: b.total,
            stable: b.stable,
            sigma_zero: b.sigma_zero,
            decided: b.decided,
        })
        .collect();
    JsonReport {
        airframe: &setup.base.airframe.name,
        model: args.model.name(),
        nd: grid.nd,
        dsigma: args.dsigma,
        bounds: &grid.bounds,
        plant: &args.plant,
        rate_hz: setup.base.rate_hz,
        walk: if args.table { "table" } else { "decide" },
        criterion: setup.criterion,
        bins,
        sigma_th: run.sigma_th,
        definition2: definition2_json(grid, setup, run),
        points: run.points.len(),
        simulated: run.simulated,
        sigma_zero: run.bins.iter().map(|b| b.sigma_zero).sum(),
        cycles: run.cycles(),
        unstable: run.unstable_reasons().into_iter().map(|(u, c)| (u.name(), c)).collect(),
        interrupted: run.interrupted,
        seconds: secs,
        written,
    }
}
