//! `bench acai`: the control-authority picture of an airframe at one disturbance.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use hil_harness::{Airframe, MAX_ROTORS};
use monitor::{Authority, Model};
use nalgebra::Vector4;
use serde::Serialize;

use crate::cli::args::{parse_efficiency, parse_vec4};
use crate::exit::CliError;

#[derive(Debug, Args)]
pub struct AcaiArgs {
    /// Airframe TOML (see configs/airframes/).
    #[arg(long, value_name = "FILE")]
    pub airframe: PathBuf,
    /// Lumped disturbance [thrust N, τx, τy, τz N·m]; default hover [m g, 0, 0, 0].
    #[arg(long, value_name = "T,TX,TY,TZ", value_parser = parse_vec4, allow_hyphen_values = true)]
    pub d: Option<[f64; 4]>,
    /// m1, m2, m3 or all.
    #[arg(long, default_value = "all")]
    pub model: String,
    /// Rotor efficiency, 1-based: `2=0` failed, `2=0.5` half thrust. Repeatable.
    #[arg(long = "efficiency", value_name = "I=ETA", value_parser = parse_efficiency)]
    pub efficiency: Vec<(usize, f64)>,
    /// Print a JSON array instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// One model's result, as printed by `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct AcaiRow {
    pub model: String,
    pub rho: f64,
    pub rho_max: f64,
    pub sigma: f64,
    pub sigma_th: f64,
    pub s: f64,
    /// Exact Euclidean distance to Ω when d lies outside it; null inside.
    pub exact_distance: Option<f64>,
    /// Ω has zero volume for this model (an axis cannot be produced at all).
    pub flat: bool,
}

fn parse_models(s: &str) -> Result<Vec<Model>, String> {
    if s.eq_ignore_ascii_case("all") {
        Ok(Model::ALL.to_vec())
    } else {
        s.parse::<Model>().map(|m| vec![m]).map_err(|e| format!("--model: {e} or all"))
    }
}

/// Evaluate the requested models; also used by tests and other commands.
pub fn evaluate(
    airframe: &Airframe,
    d: &[f64; 4],
    models: &[Model],
    efficiency: &[(usize, f64)],
) -> anyhow::Result<Vec<AcaiRow>> {
    let mut eta = [1.0; MAX_ROTORS];
    for &(i, e) in efficiency {
        anyhow::ensure!(
            i <= airframe.n_rotors(),
            "--efficiency {i}={e}: airframe `{}` has only {} rotors",
            airframe.name,
            airframe.n_rotors()
        );
        eta[i - 1] = e;
    }
    let authority = Authority::new(airframe, &eta)?;
    let d = Vector4::from(*d);
    models
        .iter()
        .map(|&m| {
            let sigma_th = airframe.sigma_th[m.index()];
            let a = authority.evaluate(m, &d, sigma_th);
            let exact_distance = if a.rho > 0.0 {
                None
            } else {
                Some(authority.exterior_distance(m, &d).with_context(|| format!("exact distance for {m}"))?)
            };
            let flat = match m {
                Model::M1 => authority.m1.is_flat(),
                Model::M2 => authority.m2.is_flat(),
                Model::M3 => authority.m3.is_flat(),
            };
            Ok(AcaiRow {
                model: m.name().into(),
                rho: a.rho,
                rho_max: a.rho_max,
                sigma: a.sigma,
                sigma_th,
                s: a.s,
                exact_distance,
                flat,
            })
        })
        .collect()
}

pub fn run(args: &AcaiArgs) -> Result<ExitCode, CliError> {
    let models = parse_models(&args.model).map_err(|e| CliError::usage(anyhow::anyhow!(e)))?;
    let airframe = Airframe::load(&args.airframe).map_err(|e| CliError::usage(e.into()))?;
    crate::exit::warn_config(&airframe.warnings);
    let d = args.d.unwrap_or_else(|| airframe.hover_disturbance());
    let rows = evaluate(&airframe, &d, &models, &args.efficiency).map_err(CliError::usage)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows).map_err(anyhow::Error::from)?);
        return Ok(ExitCode::SUCCESS);
    }
    let failed: Vec<String> = args.efficiency.iter().map(|(i, e)| format!("rotor {i} at η={e}")).collect();
    println!(
        "airframe {} ({} rotors), d = [{:.3}, {:.3}, {:.3}, {:.3}]{}",
        airframe.name,
        airframe.n_rotors(),
        d[0],
        d[1],
        d[2],
        d[3],
        if failed.is_empty() { String::new() } else { format!(", {}", failed.join(", ")) }
    );
    println!("model        rho    rho_max   sigma  sigma_th        s   exact_dist  verdict");
    for r in &rows {
        let verdict = if r.flat {
            "uncontrollable: an axis is lost (Ω has zero volume)"
        } else if r.rho <= 0.0 {
            "uncontrollable (ρ ≤ 0)"
        } else if r.s >= 0.0 {
            "safe (s ≥ 0)"
        } else {
            "controllable, below threshold"
        };
        let exact = r.exact_distance.map_or("-".to_string(), |x| format!("{x:.4}"));
        println!(
            "{:<5} {:>10.4} {:>10.4} {:>7.4} {:>9.3} {:>8.4} {:>12}  {}",
            r.model, r.rho, r.rho_max, r.sigma, r.sigma_th, r.s, exact, verdict
        );
    }
    Ok(ExitCode::SUCCESS)
}
