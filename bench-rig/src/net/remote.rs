//! `bench list --connect` and `bench inject --connect`: the same commands from another host,
//! through the rig's gateway.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context as _;
use hil_harness::config::scenario::FaultKind;
use hil_harness::wire::FaultCommand;
use zenoh::Wait;

use super::{RunInfo, ZenohArgs, key};
use crate::cli::CliError;

/// How long a client waits for the gateways' answers.
const ANSWER: Duration = Duration::from_secs(3);

fn session(z: &ZenohArgs) -> Result<zenoh::Session, CliError> {
    let c = super::config(z.zenoh_config.as_deref(), &[], &z.connect).map_err(CliError::usage)?;
    Ok(super::open(c).with_context(|| format!("connecting to {}", z.connect.join(", ")))?)
}

/// The runs the gateways behind `z` answer for (of `rig`, or of every rig), by rig and run id.
pub fn runs(z: &ZenohArgs, rig: Option<&str>) -> Result<Vec<RunInfo>, CliError> {
    if let Some(r) = rig {
        super::check_rig(r).map_err(CliError::usage)?;
    }
    let s = session(z)?;
    let selector = key(rig.unwrap_or("*"), "*", "info");
    let replies = s.get(&selector).timeout(ANSWER).wait().map_err(|e| anyhow::anyhow!("querying {selector}: {e}"))?;
    let mut out = Vec::new();
    while let Ok(r) = replies.recv() {
        if let Ok(sample) = r.result() {
            match serde_json::from_slice::<RunInfo>(&sample.payload().to_bytes()) {
                Ok(info) => out.push(info),
                Err(e) => eprintln!("ignoring an answer on {} that is not a run: {e}", sample.key_expr()),
            }
        }
    }
    out.sort_by(|a, b| (&a.rig, &a.run.run_id).cmp(&(&b.rig, &b.run.run_id)));
    let _ = s.close().wait();
    Ok(out)
}

pub fn list(z: &ZenohArgs, rig: Option<&str>) -> Result<ExitCode, CliError> {
    let runs = runs(z, rig)?;
    if runs.is_empty() {
        println!("no gateway answered on {} within {} s", key(rig.unwrap_or("*"), "*", "info"), ANSWER.as_secs());
    }
    for r in runs {
        println!(
            "{}  rig {}  scenario {}  {}  {} samples published, {} lost, {} faults refused",
            r.run.run_id, r.rig, r.run.scenario, r.status, r.published, r.lost, r.refused
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The run `run` names on `rig`, or the only one the gateways answer for.
fn pick(z: &ZenohArgs, rig: Option<&str>, run: Option<&str>) -> Result<RunInfo, CliError> {
    let runs = runs(z, rig)?;
    let usage = |m: String| CliError::usage(anyhow::anyhow!(m));
    match run {
        Some(id) => {
            let mut found: Vec<RunInfo> = runs.into_iter().filter(|r| r.run.run_id == id).collect();
            match found.len() {
                0 => Err(usage(format!("no gateway behind {} answers for run `{id}`", z.connect.join(", ")))),
                1 => Ok(found.remove(0)),
                _ => Err(usage(format!("run `{id}` is on several rigs: pick one with --rig"))),
            }
        }
        None => match runs.len() {
            0 => Err(usage(format!(
                "no gateway behind {} answers (is `bench run --zenoh` running?)",
                z.connect.join(", ")
            ))),
            1 => Ok(runs.into_iter().next().expect("one")),
            n => {
                let ids: Vec<String> = runs.iter().map(|r| format!("{}/{}", r.rig, r.run.run_id)).collect();
                Err(usage(format!("{n} runs answer ({}): pick one with --run (and --rig)", ids.join(", "))))
            }
        },
    }
}

/// Sends `kind` to the run's gateway and waits for the cycle it applies at.
pub fn inject(
    z: &ZenohArgs,
    rig: Option<&str>,
    run: Option<&str>,
    kind: &FaultKind,
    at_s: Option<f64>,
) -> Result<ExitCode, CliError> {
    let target = pick(z, rig, run)?;
    let mut cmd = FaultCommand::from_kind(0, kind);
    cmd.header.t_sim_ns = at_s.map_or(0, |t| (t * 1e9).round() as u64);
    let s = session(z)?;
    let k = key(&target.rig, &target.run.run_id, "inject");
    let replies = s
        .get(&k)
        .payload(bytemuck::bytes_of(&cmd).to_vec())
        .encoding(super::encoding::<FaultCommand>())
        .timeout(Duration::from_secs(6))
        .wait()
        .map_err(|e| anyhow::anyhow!("querying {k}: {e}"))?;
    let answer = replies.recv().ok();
    let _ = s.close().wait();
    match answer.as_ref().map(|r| r.result()) {
        Some(Ok(sample)) => {
            let v: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap_or_default();
            println!("run {} (rig {}): {kind:?} applies at plant cycle {}", target.run.run_id, target.rig, v["cycle"]);
            Ok(ExitCode::SUCCESS)
        }
        Some(Err(e)) => {
            let why = e.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_else(|_| "refused".into());
            Err(CliError::usage(anyhow::anyhow!("run {} (rig {}): {why}", target.run.run_id, target.rig)))
        }
        None => Err(anyhow::anyhow!(
            "run {} (rig {}): no answer on {k} within 6 s (the run may have ended, or an access-control rule \
             refuses this client's inject)",
            target.run.run_id,
            target.rig
        )
        .into()),
    }
}
