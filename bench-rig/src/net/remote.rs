//! `bench list --connect` and `bench inject --connect`: the same commands from another host,
//! through the rig's gateway.

use std::process::ExitCode;
use std::time::Duration;

use hil_harness::config::scenario::FaultKind;
use hil_harness::wire::FaultCommand;
use zenoh::Wait;

use super::{RunInfo, ZenohArgs, key};
use crate::exit::CliError;

/// How long a client waits for the gateways' answers.
const ANSWER: Duration = Duration::from_secs(3);

pub fn session(z: &ZenohArgs) -> Result<zenoh::Session, CliError> {
    let c = super::config(z.zenoh_config.as_deref(), &[], &z.connect).map_err(CliError::usage)?;
    Ok(super::open(c).map_err(|e| {
        anyhow::anyhow!(
            "connecting to {}: {e:#} (is a rig's gateway running there? `bench run --zenoh` listens on \
             tcp/127.0.0.1:7447, its own host only, unless given an address such as tcp/0.0.0.0:7447)",
            z.connect.join(", ")
        )
    })?)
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
                Err(e) => eprintln!(
                    "ignoring an answer on {} that is not a run: {}",
                    crate::exit::terminal_safe(sample.key_expr().as_str()),
                    crate::exit::terminal_safe(&e.to_string())
                ),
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
pub fn pick(z: &ZenohArgs, rig: Option<&str>, run: Option<&str>) -> Result<RunInfo, CliError> {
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

/// Why a remote fault did not apply.
#[derive(Debug)]
pub enum Refusal {
    /// The gateway's checks said no (bad input).
    Refused(String),
    /// Nobody answered, or Zenoh failed.
    NoAnswer(String),
}

/// Sends `kind` to the run's gateway and waits for the cycle it applies at.
pub fn send(s: &zenoh::Session, target: &RunInfo, kind: &FaultKind, at_s: Option<f64>) -> Result<u64, Refusal> {
    let mut cmd = FaultCommand::from_kind(0, kind);
    cmd.header.t_sim_ns = at_s.map_or(0, |t| (t * 1e9).round() as u64);
    let k = key(&target.rig, &target.run.run_id, "inject");
    let replies = s
        .get(&k)
        .payload(bytemuck::bytes_of(&cmd).to_vec())
        .encoding(super::encoding::<FaultCommand>())
        .timeout(Duration::from_secs(6))
        .wait()
        .map_err(|e| Refusal::NoAnswer(format!("querying {k}: {e}")))?;
    match replies.recv().ok().as_ref().map(|r| r.result()) {
        Some(Ok(sample)) => {
            let v: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap_or_default();
            v["cycle"].as_u64().ok_or_else(|| Refusal::NoAnswer(format!("{k}: an answer without a cycle: {v}")))
        }
        Some(Err(e)) => Err(Refusal::Refused(
            e.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_else(|_| "refused".into()),
        )),
        None => Err(Refusal::NoAnswer(format!(
            "no answer on {k} within 6 s (the run may have ended, or an access-control rule refuses this \
             client's inject)"
        ))),
    }
}

pub fn inject(
    z: &ZenohArgs,
    rig: Option<&str>,
    run: Option<&str>,
    kind: &FaultKind,
    at_s: Option<f64>,
) -> Result<ExitCode, CliError> {
    let target = pick(z, rig, run)?;
    let s = session(z)?;
    let r = send(&s, &target, kind, at_s);
    let _ = s.close().wait();
    let (id, rig) = (&target.run.run_id, &target.rig);
    match r {
        Ok(cycle) => {
            println!("run {id} (rig {rig}): {kind:?} applies at plant cycle {cycle}");
            Ok(ExitCode::SUCCESS)
        }
        Err(Refusal::Refused(why)) => Err(CliError::usage(anyhow::anyhow!("run {id} (rig {rig}): {why}"))),
        Err(Refusal::NoAnswer(why)) => Err(anyhow::anyhow!("run {id} (rig {rig}): {why}").into()),
    }
}
