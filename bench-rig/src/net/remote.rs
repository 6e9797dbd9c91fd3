//! `bench list --connect` and `bench inject --connect`: the same commands from another host,
//! through the rig's gateway.

use std::process::ExitCode;
use std::time::Duration;

use hil_harness::config::scenario::FaultKind;
use hil_harness::wire::FaultCommand;
use zenoh::Wait;

use super::{RunInfo, ZenohArgs, key};
use crate::cli::CliError;

/// How long a client waits for the gateways' answers.
const ANSWER: Duration = Duration::from_secs(3);

fn session(z: &ZenohArgs) -> Result<zenoh::Session, CliError> {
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

/// Why a remote fault did not apply.
enum Refusal {
    /// The gateway's checks said no (bad input).
    Refused(String),
    /// Nobody answered, or Zenoh failed.
    NoAnswer(String),
}

/// Sends `kind` to the run's gateway and waits for the cycle it applies at.
fn send(s: &zenoh::Session, target: &RunInfo, kind: &FaultKind, at_s: Option<f64>) -> Result<u64, Refusal> {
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

/// `bench watch --connect`: the console on a run of another host, fed by its gateway.
pub fn watch(args: &crate::live::watch::WatchArgs) -> Result<ExitCode, CliError> {
    use crate::live::watch::{Injector, console, run_info, schedule};
    let target = pick(&args.zenoh, args.rig.as_deref(), args.run.as_deref())?;
    // The rig's paths, for the screen: the texts came with the answer.
    let dir = target.run.scenario_path.parent().map(std::path::Path::to_path_buf).unwrap_or_default();
    let s = target.scenario(&dir)?;
    let info = run_info(&target.run, &s);
    let mut model = crate::live::watch::model::Model::new(info, &schedule(&target.run, &s), args.window_s)
        .map_err(anyhow::Error::from)?;
    let session = session(&args.zenoh)?;
    let selector = key(&target.rig, &target.run.run_id, "**");
    let sub = session
        .declare_subscriber(&selector)
        .with(zenoh::handlers::FifoChannel::new(1 << 15))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to {selector}: {e}"))?;
    let mut feed = Remote {
        sub: Some(sub),
        target: target.clone(),
        heard: std::time::Instant::now(),
        received: 0,
        lost: 0,
        next: None,
    };
    let (s2, t2) = (session.clone(), target.clone());
    let injector = Injector::spawn(move |kind, at_s| {
        send(&s2, &t2, &kind, at_s).map_err(|r| match r {
            Refusal::Refused(w) | Refusal::NoAnswer(w) => w,
        })
    });
    let r = console(&mut model, &mut feed, &injector);
    // The subscriber goes first: samples that reach a closing session are logged as errors.
    drop(feed);
    let _ = session.close().wait();
    r
}

/// A run on another host, heard through its gateway.
struct Remote {
    sub: Option<zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>>,
    target: RunInfo,
    heard: std::time::Instant,
    received: u64,
    /// Plant cycles that never arrived (a slow link drops at the gateway).
    lost: u64,
    next: Option<u64>,
}

impl crate::live::watch::Feed for Remote {
    fn drain(&mut self, m: &mut crate::live::watch::model::Model, now: std::time::Instant) -> anyhow::Result<()> {
        use hil_harness::wire::{EscTelemetry, PlantSample, SafetyVerdict};
        let Some(sub) = &self.sub else { return Ok(()) };
        // A frame's worth at most: a flood must not stop the screen and the keys.
        for _ in 0..4 * hil_harness::bus::LIVE_BUFFER {
            let Ok(Some(s)) = sub.try_recv() else { break };
            let k = s.key_expr().as_str();
            let topic = super::parts(k).map_or("", |(_, _, t)| t);
            let bytes = s.payload().to_bytes();
            self.heard = now;
            // A sample that does not decode is counted and skipped, not the console's end.
            let ok = match topic {
                "plant" => super::decode::<PlantSample>(&bytes).map(|p| {
                    if let Some(n) = self.next {
                        self.lost += p.header.cycle.saturating_sub(n);
                    }
                    self.next = Some(p.header.cycle.saturating_add(1));
                    m.on_plant(&p, now);
                }),
                "verdict" => super::decode::<SafetyVerdict>(&bytes).map(|v| m.on_verdict(&v)),
                "fault" => super::decode(&bytes).map(|f| m.on_fault(&f)),
                "esc/telemetry" => super::decode::<EscTelemetry>(&bytes).map(|t| m.on_esc(&t)),
                _ => continue,
            };
            match ok {
                Ok(()) => self.received += 1,
                Err(_) => self.lost += 1,
            }
        }
        m.lost_and_received(self.lost, self.received);
        Ok(())
    }

    fn over(&self, m: &crate::live::watch::model::Model) -> Option<String> {
        let rig = &self.target.rig;
        if m.final_seen {
            return Some(format!(
                "completed (last sample seen); its summary is on rig {rig} in {}",
                m.info.out.display()
            ));
        }
        (self.heard.elapsed() > Duration::from_secs(3)).then(|| format!("rig {rig}'s gateway went silent for 3 s"))
    }

    fn leave(&mut self) {
        self.sub = None;
    }

    fn summary(&self, _: &crate::live::watch::model::Model) -> Option<serde_json::Value> {
        None
    }

    fn summary_lost(&self, _: &crate::live::watch::model::Model) -> bool {
        false
    }

    fn stop(&self, _: &mut crate::live::watch::model::Model, ui: &mut crate::live::watch::keys::Ui) {
        ui.status = Some((
            format!("stopping is the rig's ({}): Ctrl-C there; a remote console injects faults only", self.target.rig),
            true,
        ));
    }
}
