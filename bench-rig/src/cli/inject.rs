//! `bench inject` (an operator fails a propulsor on a running bench) and `bench list`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use hil_harness::bus::{self, Backpressure, BusConfig, RecvError, RoleNode, SubscriberOptions, WaitStrategy};
use hil_harness::config::scenario::{FaultKind, SensorChannel, validate_fault};
use hil_harness::wire::{FaultCommand, OperatorCommand, Role};

use crate::cli::CliError;
use crate::run::orchestrator::{RunEntry, registry_dir};

#[derive(Debug, Args)]
pub struct InjectArgs {
    /// Run id (see `bench list`); may be left out when exactly one bench is running.
    #[arg(long, value_parser = crate::cli::args::parse_run_id)]
    pub run: Option<String>,
    /// Apply at this simulated time, s, instead of the next cycle (a time already past
    /// applies at once).
    #[arg(long, value_name = "T")]
    pub at_s: Option<f64>,
    /// With --connect: the rig the run is on (needed when two rigs have the same run id).
    #[arg(long)]
    pub rig: Option<String>,
    #[command(flatten)]
    pub zenoh: crate::net::ZenohArgs,
    #[command(subcommand)]
    pub fault: InjectFault,
}

#[derive(Debug, Args)]
pub struct ListArgs {
    /// With --connect: only this rig's runs.
    #[arg(long)]
    pub rig: Option<String>,
    #[command(flatten)]
    pub zenoh: crate::net::ZenohArgs,
}

impl crate::net::ZenohArgs {
    /// True when the command goes to a rig's gateway rather than to this host's benches.
    pub fn remote(&self) -> bool {
        !self.connect.is_empty() || self.zenoh_config.is_some()
    }
}

fn vec3(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<&str> = s.split(',').map(str::trim).collect();
    if v.len() != 3 {
        return Err(format!("expected X,Y,Z, got `{s}`"));
    }
    let mut out = [0.0; 3];
    for (o, p) in out.iter_mut().zip(v) {
        *o = p.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| format!("`{p}` is not a finite number"))?;
    }
    Ok(out)
}

#[derive(Debug, Subcommand)]
pub enum InjectFault {
    /// Rotor ROTOR (1-based) at efficiency η: 1 healthy, 0 failed.
    Rotor {
        rotor: usize,
        #[arg(long)]
        efficiency: f64,
    },
    /// Attach a payload (total mass) at an offset from the CoG, or detach it.
    Payload {
        #[arg(long, default_value_t = 0.0)]
        mass_kg: f64,
        #[arg(long, value_parser = vec3, default_value = "0,0,0", allow_hyphen_values = true)]
        offset_m: [f64; 3],
        #[arg(long)]
        detach: bool,
    },
    /// Battery sag: thrust per command falls by this fraction per second.
    Battery {
        #[arg(long)]
        drain_per_s: f64,
        #[arg(long, default_value_t = 0.0)]
        min_scale: f64,
    },
    /// Wind: mean NED velocity plus gusts.
    Wind {
        #[arg(long, value_parser = vec3, allow_hyphen_values = true)]
        velocity_mps: [f64; 3],
        #[arg(long, default_value_t = 0.0)]
        gust_mps: f64,
        #[arg(long, default_value_t = 1.0)]
        gust_tau_s: f64,
    },
    /// Sensor fault on one channel: altitude, roll, pitch or yaw.
    Sensor {
        #[arg(value_parser = ["altitude", "roll", "pitch", "yaw"])]
        channel: String,
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        bias: f64,
        #[arg(long, default_value_t = 1.0)]
        noise_scale: f64,
    },
    /// HIL: the virtual ESC of ROTOR reports its RPM with this 1σ noise (0 ends it).
    EscNoise {
        rotor: usize,
        #[arg(long)]
        rpm_sigma: f64,
    },
    /// HIL: thermal runaway in the virtual ESC of ROTOR: HEAT_W watts of extra heat (0 ends it).
    EscThermal {
        rotor: usize,
        #[arg(long, default_value_t = 60.0)]
        heat_w: f64,
    },
    /// HIL: the virtual motor of ROTOR stalls (`--off` frees it).
    EscStall {
        rotor: usize,
        #[arg(long)]
        off: bool,
    },
    /// HIL: the virtual ESC of ROTOR reports RPM·scale+bias and current·scale+bias (defaults: true values).
    EscWrong {
        rotor: usize,
        #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
        rpm_scale: f64,
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        rpm_bias: f64,
        #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
        current_scale: f64,
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        current_bias: f64,
    },
    /// HIL: the virtual ESC of ROTOR freezes its telemetry at the last Status (`--off` thaws it).
    EscStuck {
        rotor: usize,
        #[arg(long)]
        off: bool,
    },
    /// Constant external wrench in body axes.
    Disturbance {
        #[arg(long, value_parser = vec3, default_value = "0,0,0", allow_hyphen_values = true)]
        force_n: [f64; 3],
        #[arg(long, value_parser = vec3, default_value = "0,0,0", allow_hyphen_values = true)]
        torque_nm: [f64; 3],
    },
}

impl InjectFault {
    pub fn kind(&self) -> FaultKind {
        match *self {
            InjectFault::Rotor { rotor, efficiency } => FaultKind::Rotor { rotor, efficiency },
            InjectFault::Payload { mass_kg, offset_m, detach } => {
                FaultKind::Payload { mass_kg, offset_m, attach: !detach }
            }
            InjectFault::Battery { drain_per_s, min_scale } => FaultKind::Battery { drain_per_s, min_scale },
            InjectFault::Wind { velocity_mps, gust_mps, gust_tau_s } => {
                FaultKind::Wind { velocity_mps, gust_mps, gust_tau_s }
            }
            InjectFault::Sensor { ref channel, bias, noise_scale } => {
                let channel = match channel.as_str() {
                    "altitude" => SensorChannel::Altitude,
                    "roll" => SensorChannel::Roll,
                    "pitch" => SensorChannel::Pitch,
                    _ => SensorChannel::Yaw,
                };
                FaultKind::Sensor { channel, bias, noise_scale }
            }
            InjectFault::Disturbance { force_n, torque_nm } => FaultKind::Disturbance { force_n, torque_nm },
            InjectFault::EscNoise { rotor, rpm_sigma } => FaultKind::EscNoise { rotor, rpm_sigma },
            InjectFault::EscThermal { rotor, heat_w } => FaultKind::EscThermal { rotor, heat_w },
            InjectFault::EscStall { rotor, off } => FaultKind::EscStall { rotor, stalled: !off },
            InjectFault::EscWrong { rotor, rpm_scale, rpm_bias, current_scale, current_bias } => {
                FaultKind::EscWrong { rotor, rpm_scale, rpm_bias, current_scale, current_bias }
            }
            InjectFault::EscStuck { rotor, off } => FaultKind::EscStuck { rotor, stuck: !off },
        }
    }
}

/// Runs whose orchestrator is alive (stale registry entries are removed).
/// The benches running on this host, from the registry `bench run` keeps under the root
/// path. Another user's benches are not readable: that is a clear error, not "none running".
pub fn running() -> Result<Vec<RunEntry>, CliError> {
    let mut out = Vec::new();
    let reg = registry_dir();
    let dir = match std::fs::read_dir(&reg) {
        Ok(d) => d,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
            return Err(not_yours(&format!("the bench root {}", bus::DEFAULT_ROOT), Path::new(bus::DEFAULT_ROOT)));
        }
        Err(e) => return Err(anyhow::Error::from(e).context(format!("reading {}", reg.display())).into()),
    };
    for e in dir.flatten() {
        let p: PathBuf = e.path();
        let bytes = match std::fs::read(&p) {
            Ok(b) => b,
            Err(err) if err.kind() == std::io::ErrorKind::PermissionDenied => {
                let id = p.file_stem().map_or_else(String::new, |s| s.to_string_lossy().into_owned());
                return Err(not_yours(&format!("bench run {id}"), &p));
            }
            Err(_) => continue,
        };
        let Ok(entry) = serde_json::from_slice::<RunEntry>(&bytes) else { continue };
        if PathBuf::from(format!("/proc/{}", entry.pid)).exists() {
            out.push(entry);
        } else {
            std::fs::remove_file(&p).ok();
        }
    }
    out.sort_by(|a, b| a.run_id.cmp(&b.run_id));
    Ok(out)
}

/// "permission denied: bench run X is owned by root".
fn not_yours(what: &str, path: &Path) -> CliError {
    use std::os::unix::fs::MetadataExt;
    let owner = std::fs::metadata(path).map_or_else(|_| "another user".into(), |m| user_name(m.uid()));
    CliError::usage(anyhow::anyhow!("permission denied: {what} is owned by {owner}; run this as {owner}"))
}

/// The login name of `uid` from /etc/passwd, else `uid N`.
fn user_name(uid: u32) -> String {
    std::fs::read_to_string("/etc/passwd")
        .ok()
        .and_then(|p| {
            p.lines().find_map(|l| {
                let mut f = l.split(':');
                let name = f.next()?;
                (f.nth(1)?.parse::<u32>().ok()? == uid).then(|| name.to_owned())
            })
        })
        .unwrap_or_else(|| format!("uid {uid}"))
}

/// The running bench `run` names, or the only one running.
pub fn pick_run(run: Option<&str>) -> Result<RunEntry, CliError> {
    let runs = running()?;
    Ok(match run {
        Some(id) => runs.iter().find(|r| r.run_id == id).cloned().ok_or_else(|| {
            CliError::usage(anyhow::anyhow!("no running bench with run id `{id}` (see `bench list`)"))
        })?,
        None => match runs.as_slice() {
            [one] => one.clone(),
            [] => return Err(CliError::usage(anyhow::anyhow!("no bench is running (start one with `bench run`)"))),
            many => {
                let ids: Vec<&str> = many.iter().map(|r| r.run_id.as_str()).collect();
                return Err(CliError::usage(anyhow::anyhow!(
                    "{} benches are running ({}): pick one with --run",
                    ids.len(),
                    ids.join(", ")
                )));
            }
        },
    })
}

pub fn inject(args: &InjectArgs) -> Result<ExitCode, CliError> {
    let kind = args.fault.kind();
    if args.zenoh.remote() {
        if let Some(t) = args.at_s
            && !(t.is_finite() && t >= 0.0)
        {
            return Err(CliError::usage(anyhow::anyhow!("--at-s {t}: must be a finite time ≥ 0 s")));
        }
        return crate::net::remote::inject(&args.zenoh, args.rig.as_deref(), args.run.as_deref(), &kind, args.at_s);
    }
    if args.rig.is_some() {
        return Err(CliError::usage(anyhow::anyhow!("--rig names a rig behind --connect")));
    }
    let entry = pick_run(args.run.as_deref())?;
    validate(&entry, &kind).map_err(CliError::usage)?;
    if let Some(t) = args.at_s {
        validate_at(&entry, t).map_err(CliError::usage)?;
    }
    let cycle = send_at(&entry.run_id, &kind, args.at_s)?;
    println!("run {}: {kind:?} applies at plant cycle {cycle}", entry.run_id);
    Ok(ExitCode::SUCCESS)
}

/// The checks a scenario file's fault gets, against the running bench: the same for
/// `bench inject`, the console's keys and a Foxglove client.
pub fn validate(entry: &RunEntry, kind: &FaultKind) -> anyhow::Result<()> {
    validate_fault(kind, entry.n_rotors).map_err(|(field, msg)| {
        anyhow::anyhow!("{field}: {msg} (run {} has {} rotors)", entry.run_id, entry.n_rotors)
    })?;
    if kind.acts_on_escs() && !entry.can {
        bail!("{kind:?}: run {} has no [can] table, so no virtual ESC to act on", entry.run_id);
    }
    Ok(())
}

/// A requested application time: finite, not negative, and before the run's end.
pub fn validate_at(entry: &RunEntry, t_s: f64) -> anyhow::Result<()> {
    let end = entry.cycles as f64 / f64::from(entry.rate_hz.max(1));
    if !(t_s.is_finite() && t_s >= 0.0) {
        bail!("--at-s {t_s}: must be a finite time ≥ 0 s");
    }
    if entry.cycles > 0 && t_s >= end {
        bail!("--at-s {t_s}: run {} ends at t = {end} s", entry.run_id);
    }
    Ok(())
}

/// Send the command and wait until the fault injector has stamped it with a cycle: the
/// publisher must outlive the delivery, and the operator learns when the fault lands.
/// Validate `kind` against the run first ([`validate_fault`]).
pub fn send(run_id: &str, kind: &FaultKind) -> anyhow::Result<u64> {
    send_at(run_id, kind, None)
}

/// [`send`], to apply at simulated time `at_s` (the cycle a scenario file's `at_s` would
/// give) or, if that has passed or is `None`, at the next cycle. Check `at_s` with
/// [`validate_at`] first.
pub fn send_at(run_id: &str, kind: &FaultKind, at_s: Option<f64>) -> anyhow::Result<u64> {
    let b = BusConfig::for_run(run_id)?;
    let node = RoleNode::create(&b, Role::Operator)?;
    let stamped = node.subscriber::<FaultCommand>(SubscriberOptions::default())?;
    let publisher = node.publisher::<OperatorCommand>(Backpressure::default())?;
    publisher.wait_for_subscribers(1, Duration::from_secs(2)).context("the run's fault injector does not listen")?;
    let mut cmd = FaultCommand::from_kind(0, kind);
    // The injector reads a requested time from t_sim_ns; 0 is "next cycle".
    cmd.header.t_sim_ns = at_s.map_or(0, |t| (t * 1e9).round() as u64);
    let delivered = publisher.publish(&mut OperatorCommand { fault: cmd })?;
    if delivered == 0 {
        bail!("the fault injector of run {run_id} did not take the command");
    }
    let deadline = std::time::Instant::now() + Duration::from_secs(3);
    while std::time::Instant::now() < deadline {
        match stamped.recv(WaitStrategy::Block, Duration::from_millis(100)) {
            Ok(f) if f.kind == cmd.kind && f.index == cmd.index && f.values == cmd.values && f.header.cycle > 0 => {
                return Ok(f.header.cycle);
            }
            Ok(_) | Err(RecvError::Timeout { .. }) => {}
            Err(e) => return Err(e.into()),
        }
    }
    bail!("run {run_id}: the fault injector did not confirm the command within 3 s (is the run still going?)")
}

pub fn list(args: &ListArgs) -> Result<ExitCode, CliError> {
    if args.zenoh.remote() {
        return crate::net::remote::list(&args.zenoh, args.rig.as_deref());
    }
    if args.rig.is_some() {
        return Err(CliError::usage(anyhow::anyhow!("--rig names a rig behind --connect")));
    }
    let runs = running()?;
    if runs.is_empty() {
        println!("no bench is running");
    }
    for r in runs {
        let roles: Vec<String> = r.roles.iter().map(|(n, pid)| format!("{n} ({pid})")).collect();
        println!(
            "{}  scenario {}  orchestrator pid {}  roles: {}  folder {}",
            r.run_id,
            r.scenario,
            r.pid,
            roles.join(", "),
            r.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
