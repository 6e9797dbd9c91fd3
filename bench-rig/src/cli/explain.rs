//! `bench explain`: one case of a campaign's output folder flown again (`bench sim`'s path,
//! deterministic) and analysed: explain.md, explain.json and a figure of d̂ against the true
//! lumped disturbance, ρ and σ per model, the allocation per rotor, yaw rate, tilt, altitude,
//! the modes, and the campaign's verdict with its written cause.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, anyhow};
use bench_campaign::results::CaseResult;
use bench_campaign::spec::Campaign;
use clap::Args;
use hil_harness::Scenario;

use crate::exit::CliError;
use crate::run::campaign::{FolderMeta, read_folder};

#[derive(Debug, Args)]
pub struct ExplainArgs {
    /// A campaign's output folder (then CASE names the case), or one case's folder in it
    /// (FOLDER/cases/NNNNNN).
    pub folder: PathBuf,
    /// The case: its index (12 or 000012) or its key (shipped/monitor/r1+2/eta0/t4).
    pub case: Option<String>,
    /// The campaign file, when the folder does not name it (an older folder) or it moved.
    #[arg(long, value_name = "FILE")]
    pub campaign_file: Option<PathBuf>,
    /// Where to write the analysis (default: the case's folder, FOLDER/cases/NNNNNN).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// The campaign folder and the case named, from either form of the arguments.
fn locate(a: &ExplainArgs) -> anyhow::Result<(PathBuf, String)> {
    let f = &a.folder;
    if !f.is_dir() {
        return Err(anyhow!("{}: no such folder", f.display()));
    }
    if f.join("campaign.json").exists() {
        let case = a.case.clone().with_context(|| {
            format!("{} is a campaign folder: name the case too (its index or key, as in campaign.csv)", f.display())
        })?;
        return Ok((f.clone(), case));
    }
    let name = f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let parent = f.parent().filter(|p| p.file_name().is_some_and(|n| n == "cases")).and_then(Path::parent);
    match (parent, a.case.as_ref()) {
        (Some(dir), None) if dir.join("campaign.json").exists() => Ok((dir.to_path_buf(), name)),
        (Some(_), Some(_)) => {
            Err(anyhow!("{}: give a case folder alone, or a campaign folder and a case", f.display()))
        }
        _ => Err(anyhow!(
            "{}: not a campaign folder (no campaign.json) nor a case folder in one (FOLDER/cases/NNNNNN)",
            f.display()
        )),
    }
}

/// The flown case `want` names (an index or a key).
fn find<'a>(dir: &Path, results: &'a [CaseResult], want: &str) -> anyhow::Result<&'a CaseResult> {
    let found = match want.parse::<usize>() {
        Ok(i) => results.iter().find(|r| r.index == i),
        Err(_) => results.iter().find(|r| r.key == want),
    };
    found.with_context(|| {
        let example = results.first().map_or(String::new(), |r| format!(" (e.g. {} or {})", r.index, r.key));
        format!("no case `{want}` among the {} cases flown in {}{example}", results.len(), dir.display())
    })
}

/// The case's scenario: its file in the folder, or rebuilt from the campaign file (which must
/// still be the campaign the folder holds).
fn scenario(a: &ExplainArgs, dir: &Path, fm: &FolderMeta, r: &CaseResult) -> anyhow::Result<Scenario> {
    let written = dir.join("cases").join(format!("{:06}", r.index)).join("scenario.toml");
    if written.exists() {
        return Ok(Scenario::load(&written)?);
    }
    let file = a.campaign_file.clone().or_else(|| fm.campaign_file.clone()).with_context(|| {
        format!(
            "{} has no scenario.toml for case {} and the folder names no campaign file: give it with --campaign-file",
            dir.display(),
            r.index
        )
    })?;
    let mut c = Campaign::load(&file)?;
    if c.fingerprint != fm.meta.fingerprint {
        return Err(anyhow!(
            "{}: not the campaign {} holds (fingerprint {} against {}): the campaign, its base scenario or airframe changed since",
            file.display(),
            dir.display(),
            c.fingerprint,
            fm.meta.fingerprint
        ));
    }
    let never = std::sync::atomic::AtomicBool::new(false);
    c.prepare(dir, &never)?;
    let case = c.cases.get(r.index).filter(|k| k.key == r.key).with_context(|| {
        format!("{}: case {} is not `{}` there: the campaign changed since", file.display(), r.index, r.key)
    })?;
    let p = bench_campaign::engine::write_case(&c, case, dir)?;
    Ok(Scenario::load(&p)?)
}

pub fn run(a: &ExplainArgs) -> Result<ExitCode, CliError> {
    let (dir, want) = locate(a).map_err(CliError::usage)?;
    let (fm, results) = read_folder(&dir).map_err(CliError::usage)?;
    let r = find(&dir, &results, &want).map_err(CliError::usage)?;
    let s = scenario(a, &dir, &fm, r).map_err(CliError::usage)?;
    let out = a.out.clone().unwrap_or_else(|| dir.join("cases").join(format!("{:06}", r.index)));
    let (an, files) = bench_campaign::explain::write(&s, Some(r), &out)?;
    println!("case {} {}: {} ({})", r.index, r.key, r.verdict.name(), r.outcome);
    if let Some(c) = &r.miss_cause {
        println!("  miss cause: {c}");
    }
    let mut timeline: Vec<String> = an.faults.iter().map(|(t, f)| format!("{f} at {t:.3} s")).collect();
    timeline.extend(an.mode_switches.iter().map(|m| format!("{} → {} at {:.3} s", m.from, m.to, m.t_s)));
    if let Some(t) = an.ground_contact_s {
        timeline.push(format!("ground contact at {t:.3} s"));
    }
    println!("  {}", timeline.join("; "));
    if let Some(d) = &an.rerun_differs {
        eprintln!("warning: {d}");
    }
    for f in &files {
        println!("wrote {}", f.display());
    }
    Ok(ExitCode::SUCCESS)
}
