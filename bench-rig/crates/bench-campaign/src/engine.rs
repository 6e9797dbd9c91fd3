//! The two engines. `sim` flies each case in this process (rayon); `run` flies each as a real
//! multi-process lockstep `bench run`, N at a time, so the IPC path is in the regression too.
//! Both hand every finished case to `done` as it finishes.

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use rayon::prelude::*;
use serde::Deserialize;
use sim_plant::Summary;

use crate::results::CaseResult;
use crate::spec::{Campaign, Case};

/// The case's scenario file, for a rerun by hand (`bench sim` or `bench run` it).
pub fn write_case(c: &Campaign, case: &Case, dir: &Path) -> anyhow::Result<std::path::PathBuf> {
    let p = Campaign::case_path(dir, case);
    let parent = p.parent().context("case path")?;
    std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    std::fs::write(&p, c.scenario_text(case)?).with_context(|| format!("cannot write {}", p.display()))?;
    Ok(p)
}

/// The case flown again and analysed into its folder (`explain.md`, `.json`, the figure),
/// from the scenario file `write_case` writes: what `bench explain` reruns too.
pub fn explain_case(
    c: &Campaign,
    case: &Case,
    result: Option<&CaseResult>,
    dir: &Path,
) -> anyhow::Result<(crate::explain::Analysis, Vec<std::path::PathBuf>)> {
    let p = write_case(c, case, dir)?;
    let s = hil_harness::Scenario::load(&p)?;
    crate::explain::write(&s, result, p.parent().context("case dir")?)
}

/// One case in this process, through the same summariser as `bench sim`.
pub fn sim_case(c: &Campaign, case: &Case, dir: &Path) -> anyhow::Result<CaseResult> {
    let s = c.scenario(case, dir)?;
    let summary = sim_plant::run_scenario(&s, |_| {})?;
    let r = CaseResult::judge(c, case, &summary, None);
    if !r.failed.is_empty() {
        write_case(c, case, dir)?;
    }
    Ok(r)
}

pub fn run_sim(
    c: &Campaign,
    todo: &[&Case],
    dir: &Path,
    cancel: &AtomicBool,
    done: &(dyn Fn(CaseResult) -> anyhow::Result<()> + Sync),
) -> anyhow::Result<()> {
    todo.par_iter().try_for_each(|case| {
        if cancel.load(Ordering::Relaxed) {
            return Ok(());
        }
        done(sim_case(c, case, dir)?)
    })
}

/// What the run engine reads of `bench run`'s summary.json.
#[derive(Debug, Deserialize)]
struct RunSummaryIn {
    #[serde(flatten)]
    summary: Summary,
    latency: LatencyIn,
    ended: String,
}

#[derive(Debug, Deserialize)]
struct LatencyIn {
    p50_us: Option<f64>,
    p99_us: Option<f64>,
}

/// The run id of a case's `bench run`: the campaign's pid and the case index, so that two
/// campaigns never share one and a test can find every run's files.
pub fn run_id(case: &Case) -> String {
    format!("c{}x{}", std::process::id(), case.index)
}

/// One case as a real `bench run --lockstep`, its roles on `cpu`. `None`: the case was cut
/// short by a stop, and `--resume` flies it again.
fn run_case(
    c: &Campaign,
    case: &Case,
    dir: &Path,
    cpu: usize,
    cancel: &AtomicBool,
) -> anyhow::Result<Option<CaseResult>> {
    let scenario = write_case(c, case, dir)?;
    let case_dir = scenario.parent().context("case dir")?.to_path_buf();
    let log = std::fs::File::create(case_dir.join("bench.log")).context("bench.log")?;
    let exe = std::env::current_exe().context("the bench executable")?;
    let mut cmd = Command::new(exe);
    cmd.arg("run")
        .arg(&scenario)
        // Blocking: the runs of `--jobs` share the cores with each other's recorders, and a
        // polling chain would take half of a core from the recorder beside it.
        .args([
            "--lockstep",
            "--wait",
            "block",
            "--json",
            "--cpu",
            &cpu.to_string(),
            "--run-id",
            &run_id(case),
            // A case cut short and flown again (`--resume`) finds its earlier, partial run.
            "--overwrite",
            "--out",
        ])
        .arg(&case_dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log);
    // Its own process group: a Ctrl-C in the terminal reaches only the campaign, which starts
    // no new case and lets the ones in flight finish (a lockstep case takes about a second).
    // The run dies with the campaign (PR_SET_PDEATHSIG, SIGTERM: it stops its roles), as
    // roles die with their orchestrator.
    use std::os::unix::process::CommandExt;
    cmd.process_group(0).env(hil_harness::bus::PARENT_PID_ENV, std::process::id().to_string());
    let status = cmd.spawn().context("cannot start bench run")?.wait().context("waiting for bench run")?;
    let stopped = || cancel.load(Ordering::SeqCst);
    if status.code() == Some(130) {
        return Ok(None);
    }
    let path = case_dir.join("summary.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(_) if stopped() => return Ok(None),
        Err(e) => {
            let why = format!(
                "bench run exited with {status} and wrote no summary ({e}); see {}/bench.log",
                case_dir.display()
            );
            return Ok(Some(CaseResult::error(c, case, why)));
        }
    };
    let r: RunSummaryIn = serde_json::from_str(&text).with_context(|| format!("reading {}", path.display()))?;
    if r.ended != "completed" {
        if stopped() {
            return Ok(None);
        }
        return Ok(Some(CaseResult::error(c, case, format!("the run ended early: {}", r.ended))));
    }
    // Every cycle summarised, or the result is not the case's.
    let want = c.scenario(case, dir)?.cycles();
    if r.summary.cycles != want {
        let why = format!("the run summarised {} of its {want} cycles; see {}", r.summary.cycles, case_dir.display());
        return Ok(Some(CaseResult::error(c, case, why)));
    }
    let latency = (r.latency.p50_us.unwrap_or(f64::NAN), r.latency.p99_us.unwrap_or(f64::NAN));
    Ok(Some(CaseResult::judge(c, case, &r.summary, Some(latency))))
}

pub fn run_run(
    c: &Campaign,
    todo: &[&Case],
    dir: &Path,
    jobs: usize,
    cancel: &AtomicBool,
    done: &(dyn Fn(CaseResult) -> anyhow::Result<()> + Sync),
) -> anyhow::Result<()> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    std::thread::scope(|s| {
        let workers: Vec<_> = (0..jobs)
            .map(|j| {
                let next = &next;
                s.spawn(move || -> anyhow::Result<()> {
                    // Job j's chains on CPU j (mod the CPUs): one lockstep chain a core.
                    let cpu = (cpus - 1 - j % cpus) % cpus;
                    loop {
                        if cancel.load(Ordering::Relaxed) {
                            return Ok(());
                        }
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(case) = todo.get(i) else { return Ok(()) };
                        match run_case(c, case, dir, cpu, cancel)? {
                            Some(r) => done(r)?,
                            None => return Ok(()),
                        }
                    }
                })
            })
            .collect();
        let mut first_err = None;
        for w in workers {
            let r = w.join().unwrap_or_else(|_| Err(anyhow::anyhow!("a campaign worker panicked")));
            if let Err(e) = r {
                cancel.store(true, Ordering::SeqCst);
                first_err.get_or_insert(e);
            }
        }
        first_err.map_or(Ok(()), Err)
    })
}
