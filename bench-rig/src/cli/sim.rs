//! `bench sim`: the closed loop in one process, with a human or JSON summary and a CSV log.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use hil_harness::Scenario;
use hil_harness::wire::{FaultCommand, HEADER_FINAL, Role, SampleHeader};
use sim_plant::closed_loop::cycle_samples;

use crate::run::orchestrator::resolve_scenario;
use sim_plant::{CycleRecord, run_scenario};

use bench_record::record::{Recorder, RunInfo};

use crate::exit::CliError;

#[derive(Debug, Args)]
pub struct SimArgs {
    /// Scenario TOML, or the name of a shipped scenario (as `bench run` takes it).
    pub scenario: String,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Write every cycle to this CSV file.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Override the scenario's control allocation: pinv (seed eq. 2), qp (clarabel) or pinv-qp (the QP where pinv saturates).
    #[arg(long, value_parser = ["pinv", "qp", "pinv-qp"])]
    pub allocation: Option<String>,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Also write a run folder (run.mcap, summary.json) laid out as `bench run` writes it.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// As `bench run --overwrite`: an --out folder's earlier run is renamed to <name>.<UTC time>.old.
    #[arg(long, requires = "out")]
    pub overwrite: bool,
}

/// Apply the command-line overrides shared by `sim` and `run`.
/// The CSV header; one row per cycle follows.
pub fn csv_header(n: usize) -> String {
    let mut h = vec![
        "cycle",
        "t_s",
        "x_m",
        "y_m",
        "z_m",
        "vx_mps",
        "vy_mps",
        "vz_mps",
        "roll_rad",
        "pitch_rad",
        "yaw_rad",
        "p_radps",
        "q_radps",
        "r_radps",
        "h_meas_m",
        "roll_meas_rad",
        "pitch_meas_rad",
        "yaw_meas_rad",
    ]
    .into_iter()
    .map(String::from)
    .collect::<Vec<_>>();
    h.extend((1..=n).map(|i| format!("f_cmd{i}_n")));
    h.extend((1..=n).map(|i| format!("f{i}_n")));
    h.extend(
        ["d1_n", "d2_nm", "d3_nm", "d4_nm", "sigma1", "sigma2", "sigma3", "s1", "s2", "s3", "mode", "valid"]
            .map(String::from),
    );
    h.join(",")
}

/// One CSV row. `{}` prints the shortest representation that round-trips, so equal rows
/// mean bit-identical values.
pub fn csv_row(r: &CycleRecord, n: usize) -> String {
    let p = &r.plant;
    let mut v: Vec<String> = vec![p.cycle.to_string(), p.t_s.to_string()];
    v.extend(p.position_ned.iter().chain(&p.velocity_ned).chain(&p.euler).chain(&p.rates).map(f64::to_string));
    v.push(p.sensed.altitude_m.to_string());
    v.extend(p.sensed.euler.iter().map(f64::to_string));
    v.extend(p.command.f_cmd.iter().take(n).map(f64::to_string));
    v.extend(p.thrust.iter().take(n).map(f64::to_string));
    v.extend(r.estimate.d_hat.iter().map(f64::to_string));
    v.extend(r.verdict.models.iter().map(|m| m.sigma.to_string()));
    v.extend(r.verdict.models.iter().map(|m| m.s.to_string()));
    v.push(p.mode.name().to_string());
    v.push((r.verdict.validity == monitor::Validity::Valid).to_string());
    v.join(",")
}

pub fn run(args: &SimArgs) -> Result<ExitCode, CliError> {
    let path = resolve_scenario(Some(&args.scenario)).map_err(CliError::usage)?;
    let mut scenario = Scenario::load(&path).map_err(|e| CliError::usage(e.into()))?;
    crate::exit::warn_config(&scenario.warnings);
    scenario.apply_overrides(args.allocation.as_deref(), args.seed);
    let n = scenario.airframe.n_rotors();
    let mut csv = match &args.csv {
        Some(path) => {
            let f =
                std::fs::File::create(path).with_context(|| format!("cannot create CSV file {}", path.display()))?;
            let mut w = std::io::BufWriter::new(f);
            writeln!(w, "{}", csv_header(n)).context("writing CSV")?;
            Some((w, path.clone()))
        }
        None => None,
    };
    // The run folder's lock, held while the recording is written.
    let mut _folder_lock = None;
    let mut recorder = match &args.out {
        Some(dir) => {
            _folder_lock = Some(crate::run::orchestrator::run_folder(Some(dir), PathBuf::new, args.overwrite)?.1);
            let mut rec = Recorder::create(&dir.join("run.mcap"), &scenario, &RunInfo::now("sim", "sim", &scenario))?;
            // The fault timeline as the fault injector publishes it, end marker included.
            for (cycle, kind) in scenario.fault_schedule() {
                let mut f = FaultCommand::from_kind(cycle, &kind);
                f.header.source = Role::FaultInjector as u32;
                rec.fault(&f)?;
            }
            let mut end = FaultCommand {
                header: SampleHeader { flags: HEADER_FINAL, ..Default::default() },
                ..Default::default()
            };
            end.header.source = Role::FaultInjector as u32;
            rec.fault(&end)?;
            Some(rec)
        }
        None => None,
    };
    let mut io_error = None;
    let mut rec_error = None;
    let last = scenario.cycles().saturating_sub(1);
    let summary = run_scenario(&scenario, |r| {
        if let Some((w, _)) = csv.as_mut()
            && io_error.is_none()
            && let Err(e) = writeln!(w, "{}", csv_row(r, n))
        {
            io_error = Some(e);
        }
        if let Some(rec) = recorder.as_mut()
            && rec_error.is_none()
        {
            let (mut p, mut e, mut v) = cycle_samples(&scenario, r);
            if r.plant.cycle == last {
                for h in [&mut p.header, &mut e.header, &mut v.header] {
                    h.flags |= HEADER_FINAL;
                }
            }
            if let Err(err) = rec.plant(&p).and_then(|_| rec.estimate(&e)).and_then(|_| rec.verdict(&v)) {
                rec_error = Some(err);
            }
        }
    })
    .map_err(|e| CliError::usage(anyhow::Error::from(e).context(format!("scenario {}", path.display()))))?;
    if let Some((mut w, path)) = csv {
        if let Some(e) = io_error {
            return Err(anyhow::Error::from(e).context(format!("writing {}", path.display())).into());
        }
        w.flush().with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(e) = rec_error {
        return Err(e.into());
    }
    if let (Some(rec), Some(dir)) = (recorder, &args.out) {
        rec.finish()?;
        let json = serde_json::to_vec_pretty(&summary).map_err(anyhow::Error::from)?;
        bench_record::folder::write_new(&dir.join("summary.json"), &json)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary).map_err(anyhow::Error::from)?);
    } else {
        crate::run::summary::print_summary(&summary);
    }
    Ok(if summary.passed() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
