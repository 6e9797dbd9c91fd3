//! `bench campaign`: a base scenario flown over a sweep of failures, payloads, wind, sensor
//! errors, observer tunings, seeds and thresholds; each case judged against the ground truth,
//! with JUnit, a failure matrix, confusion matrices, a baseline comparison, shards and merge.

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use crate::exit::CliError;
use bench_campaign::engine;
use bench_campaign::output::{self, CampaignSummary, Meta};
use bench_campaign::results::{CaseResult, Verdict, compare};
use bench_campaign::spec::{self, Campaign};

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct CampaignArgs {
    #[command(subcommand)]
    pub cmd: Option<CampaignCmd>,
    #[command(flatten)]
    pub run: RunCampaign,
}

#[derive(Debug, Subcommand)]
pub enum CampaignCmd {
    /// Join shard folders (`--shard K/N`) into the outputs of one run.
    Merge(MergeArgs),
}

#[derive(Debug, Args)]
pub struct RunCampaign {
    /// Campaign TOML (see configs/campaigns/).
    #[arg(required = true)]
    pub campaign: Option<PathBuf>,
    /// Cases at a time (default: one per CPU).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Output folder; default runs/campaign-<timestamp>-<name>/.
    #[arg(long, value_name = "DIR", conflicts_with = "resume")]
    pub out: Option<PathBuf>,
    /// Also write the JUnit XML here (the folder always gets junit.xml).
    #[arg(long, value_name = "FILE")]
    pub junit: Option<PathBuf>,
    /// Print summary.json instead of the table.
    #[arg(long)]
    pub json: bool,
    /// sim: each case in this process (fast, the default); run: each a real lockstep `bench
    /// run`. With --resume, the folder's engine unless given.
    #[arg(long, value_parser = ["sim", "run"])]
    pub engine: Option<String>,
    /// Compare with an earlier summary.json: list changed cases, exit 1 on any change of
    /// outcome.
    #[arg(long, value_name = "SUMMARY")]
    pub baseline: Option<PathBuf>,
    /// After listing the changes, write this run's summary.json over the baseline (an
    /// intended change; a baseline that does not exist yet is created).
    #[arg(long, requires = "baseline")]
    pub update_baseline: bool,
    /// Finish an interrupted campaign in its folder, skipping the cases it has.
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// Fly only shard K of N (cases with index ≡ K−1 mod N); join with `bench campaign merge`.
    #[arg(long, value_name = "K/N", value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// Shard folders of one campaign.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Output folder for the joined outputs.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Also write the JUnit XML here.
    #[arg(long, value_name = "FILE")]
    pub junit: Option<PathBuf>,
    /// Print summary.json instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Compare with an earlier summary.json, as for a campaign run.
    #[arg(long, value_name = "SUMMARY")]
    pub baseline: Option<PathBuf>,
}

pub fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (k, n) = s.split_once('/').ok_or_else(|| format!("expected K/N such as 2/3, got `{s}`"))?;
    let k: usize = k.trim().parse().map_err(|_| format!("K `{k}` is not a whole number"))?;
    let n: usize = n.trim().parse().map_err(|_| format!("N `{n}` is not a whole number"))?;
    if n == 0 || k == 0 || k > n {
        return Err(format!("{k}/{n}: need 1 ≤ K ≤ N"));
    }
    Ok((k, n))
}

/// The folder's record of what it holds: `campaign.json` (meta and shard) and `cases.jsonl`
/// (one result a line, appended as each case finishes, so a crash or Ctrl-C loses none).
const META_FILE: &str = "campaign.json";
const CASES_FILE: &str = "cases.jsonl";

#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub(crate) struct FolderMeta {
    #[serde(flatten)]
    pub meta: Meta,
    pub shard: Option<(usize, usize)>,
    /// The campaign file, absolute: `bench explain` rebuilds a case's scenario from it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub campaign_file: Option<PathBuf>,
}

pub(crate) fn read_folder(dir: &Path) -> anyhow::Result<(FolderMeta, Vec<CaseResult>)> {
    let mp = dir.join(META_FILE);
    let text = std::fs::read_to_string(&mp)
        .with_context(|| format!("{} is not a campaign folder: cannot read {}", dir.display(), mp.display()))?;
    let meta: FolderMeta = serde_json::from_str(&text).with_context(|| format!("reading {}", mp.display()))?;
    let cp = dir.join(CASES_FILE);
    let mut results = Vec::new();
    if cp.exists() {
        let f = std::fs::File::open(&cp).with_context(|| format!("cannot read {}", cp.display()))?;
        for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
            let line = line.with_context(|| format!("reading {}", cp.display()))?;
            if line.trim().is_empty() {
                continue;
            }
            match serde_json::from_str::<CaseResult>(&line) {
                Ok(r) => results.push(r),
                // A crash can cut the last line short; that case is flown again.
                Err(e) => eprintln!("{}:{}: skipping a partial line ({e})", cp.display(), i + 1),
            }
        }
    }
    Ok((meta, results))
}

/// Results in case order, one per case (a later line wins).
fn ordered(results: Vec<CaseResult>) -> Vec<CaseResult> {
    let mut by: BTreeMap<usize, CaseResult> = BTreeMap::new();
    for r in results {
        by.insert(r.index, r);
    }
    by.into_values().collect()
}

fn timestamp() -> String {
    let ns = bench_record::time::utc_now_ns();
    bench_record::time::utc_iso8601(ns).replace([':', '-'], "").replace('.', "-")
}

/// Where and how a campaign's results are reported.
#[derive(Clone, Copy)]
struct Report<'a> {
    junit: Option<&'a Path>,
    json: bool,
    baseline: Option<&'a Path>,
    update_baseline: bool,
}

/// The outputs, the report, the baseline; the exit code.
fn finish(
    dir: &Path,
    meta: &Meta,
    results: &[CaseResult],
    report: &Report,
    seconds: f64,
    flown: usize,
    interrupted: bool,
) -> Result<ExitCode, CliError> {
    let Report { junit, json, baseline, update_baseline: update } = *report;
    let (summary, files) = output::write_all(dir, meta, results, junit)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&summary).map_err(anyhow::Error::from)?);
    } else {
        output::print(&summary, seconds, flown);
        println!();
        for f in &files {
            println!("wrote {}", f.display());
        }
    }
    let mut changed = false;
    if let (Some(b), true) = (baseline, update) {
        if !summary.complete {
            return Err(anyhow::anyhow!("--update-baseline: the run is incomplete; {} not written", b.display()).into());
        }
        if !b.exists() {
            std::fs::copy(dir.join("summary.json"), b).with_context(|| format!("cannot write {}", b.display()))?;
            println!("baseline {} written", b.display());
            return Ok(if summary.counts.expectations_failed > 0 { ExitCode::from(1) } else { ExitCode::SUCCESS });
        }
    }
    if let Some(b) = baseline {
        let old = read_baseline(b)?;
        let changes = compare(&summary.cases, &old.cases, summary.complete);
        let failing = changes.iter().filter(|c| c.fails).count();
        // To stderr under --json, so that stdout stays one JSON document.
        let mut out: Box<dyn Write> = if json { Box::new(std::io::stderr()) } else { Box::new(std::io::stdout()) };
        writeln!(out, "\nbaseline {}: {} changes, {failing} of outcome", b.display(), changes.len()).ok();
        for c in &changes {
            writeln!(out, "  {} {}: {}", if c.fails { "CHANGED" } else { "moved  " }, c.key, c.what).ok();
        }
        changed = failing > 0;
        if update {
            std::fs::copy(dir.join("summary.json"), b).with_context(|| format!("cannot write {}", b.display()))?;
            writeln!(out, "baseline {} updated", b.display()).ok();
            changed = false;
        }
    }
    if interrupted {
        return Ok(ExitCode::from(130));
    }
    let failed = summary.counts.expectations_failed > 0;
    Ok(if failed || changed { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

/// The baseline's campaign summary; bad input (exit 2).
fn read_baseline(b: &Path) -> Result<CampaignSummary, CliError> {
    let text = std::fs::read_to_string(b)
        .with_context(|| format!("cannot read baseline {}", b.display()))
        .map_err(CliError::usage)?;
    serde_json::from_str(&text)
        .with_context(|| format!("baseline {}: not a campaign summary.json", b.display()))
        .map_err(CliError::usage)
}

/// `--baseline` read before anything flies: a broken one said after a whole campaign wastes
/// it. One that `--update-baseline` will create need not exist yet.
fn check_baseline(baseline: Option<&Path>, update: bool) -> Result<(), CliError> {
    match baseline {
        Some(b) if !update || b.exists() => read_baseline(b).map(|_| ()),
        _ => Ok(()),
    }
}

pub fn run(args: &CampaignArgs) -> Result<ExitCode, CliError> {
    if let Some(CampaignCmd::Merge(m)) = &args.cmd {
        return merge(m);
    }
    let a = &args.run;
    // First Ctrl-C (or SIGTERM): no new case; the ones in flight finish and everything done
    // is written. Second: quit at once (cases.jsonl has every finished case).
    let cancel = crate::exit::cancel_on_ctrl_c();
    let path = a.campaign.as_ref().context("a campaign file is required").map_err(CliError::usage)?;
    let mut campaign = Campaign::load(path)?;
    if a.jobs == Some(0) {
        return Err(CliError::usage(anyhow::anyhow!("--jobs: must be at least 1")));
    }
    check_baseline(a.baseline.as_deref(), a.update_baseline)?;
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let resumed = match &a.resume {
        Some(dir) => Some(read_folder(dir).map_err(CliError::usage)?),
        None => None,
    };
    let engine = a
        .engine
        .clone()
        .or_else(|| resumed.as_ref().map(|(fm, _)| fm.meta.engine.clone()))
        .unwrap_or_else(|| "sim".into());
    let meta = meta_of(&campaign, engine);
    let (dir, mut have) = folder(a, resumed, &meta, &campaign.name)?;
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    campaign.prepare(&dir, &cancel).map_err(CliError::usage)?;
    crate::exit::warn_config(&campaign.warnings);
    if cancel.load(Ordering::SeqCst) {
        eprintln!("interrupted while checking the cases; nothing flown");
        return Ok(ExitCode::from(130));
    }
    let fm = FolderMeta { meta: meta.clone(), shard: a.shard, campaign_file: std::fs::canonicalize(path).ok() };
    std::fs::write(dir.join(META_FILE), serde_json::to_vec_pretty(&fm).map_err(anyhow::Error::from)?)
        .with_context(|| format!("cannot write {}", dir.join(META_FILE).display()))?;
    let (todo, in_shard) = todo_list(&campaign, &mut have, a.shard);
    eprintln!(
        "campaign {}: {} cases{}, {} to fly ({} engine, {jobs} at a time) into {}; Ctrl-C writes what is done",
        campaign.name,
        campaign.cases.len(),
        a.shard.map_or(String::new(), |(k, n)| format!(", shard {k}/{n} has {in_shard}")),
        todo.len(),
        meta.engine,
        dir.display()
    );
    let flight = fly(&campaign, &todo, &dir, &meta.engine, jobs, &cancel)?;
    explain_missed(&campaign, &flight.new, &dir);
    report(a, path, &dir, &meta, have, flight, cancel.load(Ordering::SeqCst))
}

/// At most this many missed alarms of one run are analysed as they are flown; `bench explain`
/// does the others.
const MAX_EXPLAINED: usize = 20;

/// Each missed alarm just flown is flown again in this process and analysed into its case
/// folder (explain.md, .json, the figure): a failed case says why where it is written.
fn explain_missed(campaign: &Campaign, new: &[CaseResult], dir: &Path) {
    let missed: Vec<&CaseResult> = new.iter().filter(|r| r.verdict == Verdict::MissedAlarm).collect();
    for r in missed.iter().take(MAX_EXPLAINED) {
        let Some(case) = campaign.cases.get(r.index) else { continue };
        match engine::explain_case(campaign, case, Some(r), dir) {
            Ok((_, files)) => eprintln!("missed alarm {} ({}): analysed in {}", r.index, r.key, files[0].display()),
            Err(e) => eprintln!("missed alarm {} ({}): not analysed: {e:#}", r.index, r.key),
        }
    }
    if missed.len() > MAX_EXPLAINED {
        eprintln!(
            "{} more missed alarms not analysed: `bench explain {} CASE` for each",
            missed.len() - MAX_EXPLAINED,
            dir.display()
        );
    }
}

/// What a campaign's outputs say about it.
fn meta_of(campaign: &Campaign, engine: String) -> Meta {
    Meta {
        campaign: campaign.name.clone(),
        base: campaign.base_as_written.clone(),
        description: campaign.description.clone(),
        engine,
        fingerprint: campaign.fingerprint.clone(),
        cases_total: campaign.cases.len(),
        variants: campaign.variants.clone(),
        ground_truth: campaign.ground_truth,
        expect: campaign.expect.clone(),
    }
}

/// The output folder and the results it has: the `--resume` folder (of this campaign and
/// shard), or a new one that holds no campaign yet.
fn folder(
    a: &RunCampaign,
    resumed: Option<(FolderMeta, Vec<CaseResult>)>,
    meta: &Meta,
    name: &str,
) -> Result<(PathBuf, Vec<CaseResult>), CliError> {
    match (&a.resume, resumed) {
        (Some(dir), Some((fm, results))) => {
            if fm.meta.fingerprint != meta.fingerprint || fm.meta.engine != meta.engine {
                return Err(CliError::usage(anyhow::anyhow!(
                    "--resume {}: that folder holds campaign `{}` ({} engine, fingerprint {}), not this one ({} engine, fingerprint {}); the campaign, its base scenario or airframe changed",
                    dir.display(),
                    fm.meta.campaign,
                    fm.meta.engine,
                    fm.meta.fingerprint,
                    meta.engine,
                    meta.fingerprint
                )));
            }
            if fm.shard != a.shard {
                return Err(CliError::usage(anyhow::anyhow!(
                    "--resume {}: that folder is shard {:?}, this is {:?}",
                    dir.display(),
                    fm.shard,
                    a.shard
                )));
            }
            Ok((dir.clone(), results))
        }
        _ => {
            let dir =
                a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(format!("campaign-{}-{name}", timestamp())));
            if dir.join(CASES_FILE).exists() {
                return Err(CliError::usage(anyhow::anyhow!(
                    "--out {}: it already holds a campaign; use --resume {0} to finish it, or another folder",
                    dir.display()
                )));
            }
            Ok((dir, Vec::new()))
        }
    }
}

/// The cases still to fly (this shard's, less those `have` holds) and how many the shard
/// has. `have` keeps only results of this campaign's cases.
fn todo_list<'a>(
    campaign: &'a Campaign,
    have: &mut Vec<CaseResult>,
    shard: Option<(usize, usize)>,
) -> (Vec<&'a spec::Case>, usize) {
    // Results of another campaign's cases cannot be in a folder with our fingerprint; a key
    // that does not match its index would mean a changed expansion.
    have.retain(|r| campaign.cases.get(r.index).is_some_and(|c| c.key == r.key));
    let done_ix: std::collections::BTreeSet<usize> = have.iter().map(|r| r.index).collect();
    let in_shard = |c: &&spec::Case| shard.is_none_or(|(k, n)| c.index % n == k - 1);
    let todo: Vec<&spec::Case> =
        campaign.cases.iter().filter(in_shard).filter(|c| !done_ix.contains(&c.index)).collect();
    (todo, campaign.cases.iter().filter(in_shard).count())
}

/// What flying the todo list gave: the error that stopped it, if one did, and the results.
struct Flight {
    stopped: anyhow::Result<()>,
    new: Vec<CaseResult>,
    seconds: f64,
}

/// Fly `todo` on the engine, each result appended to cases.jsonl as it finishes.
fn fly(
    campaign: &Campaign,
    todo: &[&spec::Case],
    dir: &Path,
    engine: &str,
    jobs: usize,
    cancel: &AtomicBool,
) -> anyhow::Result<Flight> {
    let cases_path = dir.join(CASES_FILE);
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&cases_path)
        .with_context(|| format!("cannot open {}", cases_path.display()))?;
    let sink = Mutex::new((std::io::BufWriter::new(log), Vec::<CaseResult>::new()));
    let bar = ProgressBar::new(todo.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} cases, {per_sec}, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let done = |r: CaseResult| -> anyhow::Result<()> {
        let line = serde_json::to_string(&r)?;
        let mut g = sink.lock().unwrap_or_else(|e| e.into_inner());
        writeln!(g.0, "{line}")
            .and_then(|_| g.0.flush())
            .with_context(|| format!("writing {}", cases_path.display()))?;
        g.1.push(r);
        bar.inc(1);
        Ok(())
    };
    let start = Instant::now();
    let stopped = match engine {
        "run" => engine::run_run(campaign, todo, dir, jobs, cancel, &done),
        _ => {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(jobs).build().context("thread pool")?;
            pool.install(|| engine::run_sim(campaign, todo, dir, cancel, &done))
        }
    };
    bar.finish_and_clear();
    let seconds = start.elapsed().as_secs_f64();
    let (_, new) = sink.into_inner().unwrap_or_else(|e| e.into_inner());
    Ok(Flight { stopped, new, seconds })
}

/// The outputs of what the folder had and what was flown, the report, the exit code. A
/// case that failed to run still has what is done written.
fn report(
    a: &RunCampaign,
    path: &Path,
    dir: &Path,
    meta: &Meta,
    mut have: Vec<CaseResult>,
    flight: Flight,
    interrupted: bool,
) -> Result<ExitCode, CliError> {
    let n_new = flight.new.len();
    have.extend(flight.new);
    let results = ordered(have);
    if let Err(e) = flight.stopped {
        output::write_all(dir, meta, &results, a.junit.as_deref()).ok();
        return Err(e.context(format!("campaign stopped; {} cases are in {}", results.len(), dir.display())).into());
    }
    let rate = if n_new > 0 { flight.seconds } else { 0.0 };
    let report = Report {
        junit: a.junit.as_deref(),
        json: a.json,
        baseline: a.baseline.as_deref(),
        update_baseline: a.update_baseline,
    };
    let code = finish(dir, meta, &results, &report, rate, n_new, interrupted)?;
    if interrupted {
        eprintln!(
            "interrupted: {} of {} cases written; finish with `bench campaign {}{} --resume {}`",
            results.len(),
            meta.cases_total,
            path.display(),
            if meta.engine == "run" { " --engine run" } else { "" },
            dir.display()
        );
    }
    Ok(code)
}

fn merge(m: &MergeArgs) -> Result<ExitCode, CliError> {
    check_baseline(m.baseline.as_deref(), false)?;
    let mut meta: Option<Meta> = None;
    let mut campaign_file = None;
    let mut all = Vec::new();
    let mut shards = Vec::new();
    for d in &m.dirs {
        let (fm, results) = read_folder(d).map_err(CliError::usage)?;
        match &meta {
            None => meta = Some(fm.meta.clone()),
            Some(first) if first != &fm.meta => {
                return Err(CliError::usage(anyhow::anyhow!(
                    "{} holds campaign `{}` (fingerprint {}, {} engine), not `{}` (fingerprint {}, {} engine) like {}",
                    d.display(),
                    fm.meta.campaign,
                    fm.meta.fingerprint,
                    fm.meta.engine,
                    first.campaign,
                    first.fingerprint,
                    first.engine,
                    m.dirs[0].display()
                )));
            }
            Some(_) => {}
        }
        shards.push(fm.shard);
        campaign_file = campaign_file.or(fm.campaign_file);
        all.extend(results);
    }
    let meta = meta.context("no folders")?;
    let mut seen = std::collections::BTreeSet::new();
    for r in &all {
        if !seen.insert(r.index) {
            return Err(CliError::usage(anyhow::anyhow!(
                "case {} ({}) is in more than one folder: merge each shard once",
                r.index,
                r.key
            )));
        }
    }
    let results = ordered(all);
    let out_abs = std::fs::canonicalize(&m.out).ok();
    if out_abs.is_some() && m.dirs.iter().any(|d| std::fs::canonicalize(d).ok() == out_abs) {
        return Err(CliError::usage(anyhow::anyhow!("--out {} is one of the folders to merge", m.out.display())));
    }
    let shards: Vec<String> = shards.iter().map(|s| s.map_or("whole".into(), |(k, n)| format!("{k}/{n}"))).collect();
    let incomplete = results.len() < meta.cases_total;
    if incomplete {
        eprintln!(
            "merge: {} of {} cases (shards {}): a shard is missing or unfinished; the merged outputs are incomplete (exit 1)",
            results.len(),
            meta.cases_total,
            shards.join(", ")
        );
    }
    std::fs::create_dir_all(&m.out).with_context(|| format!("cannot create {}", m.out.display()))?;
    let fm = FolderMeta { meta: meta.clone(), shard: None, campaign_file };
    std::fs::write(m.out.join(META_FILE), serde_json::to_vec_pretty(&fm).map_err(anyhow::Error::from)?)
        .context("campaign.json")?;
    let mut text = String::new();
    for r in &results {
        text.push_str(&serde_json::to_string(r).map_err(anyhow::Error::from)?);
        text.push('\n');
    }
    std::fs::write(m.out.join(CASES_FILE), text).context("cases.jsonl")?;
    let report =
        Report { junit: m.junit.as_deref(), json: m.json, baseline: m.baseline.as_deref(), update_baseline: false };
    let code = finish(&m.out, &meta, &results, &report, 0.0, 0, false)?;
    Ok(if incomplete { ExitCode::from(1) } else { code })
}
