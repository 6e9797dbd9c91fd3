//! `bench inject` (an operator fails a propulsor on a running bench) and `bench list`.

use std::process::ExitCode;

use clap::{Args, Subcommand};
use hil_harness::config::scenario::{FaultKind, SensorChannel};

use crate::exit::CliError;
use crate::faults::{send_at, validate, validate_at};
use crate::registry::{pick_run, running};

#[derive(Debug, Args)]
pub struct InjectArgs {
    /// Run id (see `bench list`); may be left out when exactly one bench is running.
    #[arg(long, value_parser = hil_harness::bus::parse_run_id)]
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
