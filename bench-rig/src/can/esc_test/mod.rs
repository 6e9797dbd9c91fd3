//! `bench esc-test PROFILE.toml`: one ESC and motor (or a few) on the bench, on their own.
//! The profile says what to command (step, ramp, sweep, endurance, settling, replay); the
//! commands go through the bridge's interlocks; cut-offs stop the motor; the run folder gets
//! `esc-test.csv`, `run.mcap`, `can-bus.log`, `summary.json` and figures; `--fit` turns the
//! steady steps into `[[can.motor]]` curves and `--write` puts them into a scenario.

pub mod driver;
pub mod figures;
pub mod fit;
pub mod outputs;
pub mod profile;

use std::io::{BufRead, IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use anyhow::Context;
use clap::Args;
use hil_harness::bus::monotonic_ns;
use serde_json::json;

use crate::can::esc_test::driver::{Controls, Driver, Ending};
use crate::can::esc_test::outputs::Outputs;
use crate::can::esc_test::profile::{Profile, Test};
use crate::exit::CliError;

#[derive(Debug, Clone, Args)]
pub struct EscTestArgs {
    /// Test profile (see configs/esc-tests/).
    pub profile: PathBuf,
    /// CAN interface, or the DroneCAN SITL bus `mcast:N[:IFACE]` (IFACE: lo when not given, never
    /// the default route's interface). Default: the profile's scenario's `[can] iface`.
    #[arg(long)]
    pub iface: Option<String>,
    /// ESC index to test; repeatable (default: the profile's `escs`).
    #[arg(long = "esc", value_name = "I")]
    pub escs: Vec<u8>,
    /// Run folder; default runs/<timestamp>-esc-test-<profile>/.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Spin without asking (otherwise a terminal must confirm).
    #[arg(long)]
    pub yes: bool,
    /// Run only while a line arrives on stdin at least every second; a missing line zeroes
    /// the ESCs and ends the test (exit 1).
    #[arg(long)]
    pub deadman: bool,
    /// Fit `thrust_to_command` and `rpm_to_thrust` from the steady steps and print them as
    /// `[[can.motor]]` tables.
    #[arg(long)]
    pub fit: bool,
    /// Put the fitted curves into this scenario file (comments kept).
    #[arg(long, value_name = "SCENARIO", requires = "fit")]
    pub write: Option<PathBuf>,
    /// A live line on stderr twice a second: t, command, RPM, current, temperature per ESC.
    #[arg(long)]
    pub watch: bool,
}

fn usage(e: impl Into<anyhow::Error>) -> CliError {
    CliError::usage(e.into())
}

/// Asks on the terminal; `Err` (exit 2) when there is none and no `--yes`.
fn confirm(args: &EscTestArgs, plan_text: &str) -> Result<bool, CliError> {
    if args.yes {
        return Ok(true);
    }
    let stdin = std::io::stdin();
    if !stdin.is_terminal() {
        return Err(usage(anyhow::anyhow!(
            "refusing to spin motors: no --yes and stdin is not a terminal to confirm on ({plan_text})"
        )));
    }
    eprint!("Props off or guarded, stand clear. Type yes to spin: ");
    let _ = std::io::stderr().flush();
    let mut line = String::new();
    stdin.lock().read_line(&mut line).map_err(|e| usage(anyhow::anyhow!("reading the confirmation: {e}")))?;
    Ok(line.trim().eq_ignore_ascii_case("yes"))
}

/// A thread that stamps every stdin line; EOF stops stamping (the dead-man is released).
fn deadman_thread() -> Arc<AtomicU64> {
    let last = Arc::new(AtomicU64::new(monotonic_ns()));
    let l = last.clone();
    std::thread::spawn(move || {
        let stdin = std::io::stdin();
        let mut line = String::new();
        while stdin.lock().read_line(&mut line).is_ok_and(|n| n > 0) {
            l.store(monotonic_ns(), Ordering::Relaxed);
            line.clear();
        }
    });
    last
}

pub fn run(args: &EscTestArgs) -> Result<ExitCode, CliError> {
    let mut profile = Profile::load(&args.profile).map_err(usage)?;
    let mut can = profile.scenario.can.clone().context("no [can] table")?;
    if let Some(i) = &args.iface {
        can.iface.clone_from(i);
    }
    if !args.escs.is_empty() {
        for (k, e) in args.escs.iter().enumerate() {
            if can.rotor_of_esc(*e).is_none() {
                let have: Vec<String> = can.motors.iter().map(|m| m.esc_index.to_string()).collect();
                return Err(usage(anyhow::anyhow!(
                    "--esc {e}: no such ESC in {}'s [can] table (ESCs {})",
                    profile.scenario.path.display(),
                    have.join(", ")
                )));
            }
            if args.escs[..k].contains(e) {
                return Err(usage(anyhow::anyhow!("--esc {e} given twice")));
            }
        }
        profile.escs.clone_from(&args.escs);
    }
    if args.fit && profile.windows().iter().filter(|w| w.level > 0.0).count() < 2 {
        return Err(usage(anyhow::anyhow!(
            "--fit needs two steady steps above zero: a step, settling, or paused ramp profile ({} is of kind {})",
            profile.path.display(),
            profile.kind()
        )));
    }
    crate::can::io::check_interface(&can.iface).map_err(|e| usage(anyhow::anyhow!("--iface / [can] iface: {e}")))?;
    let first = can.rotor_of_esc(profile.escs[0]).map(|i| can.motors[i].clone()).context("ESC map")?;
    let plan = profile.plan(&first.thrust_to_command).map_err(usage)?;
    let peak = plan.peak();
    if peak > can.max_command {
        return Err(usage(anyhow::anyhow!(
            "{}: the test's peak command {peak:.3} exceeds the scenario's max_command {} (lower the profile, or raise max_command in {})",
            profile.path.display(),
            can.max_command,
            profile.scenario.path.display()
        )));
    }
    let escs: Vec<String> = profile
        .escs
        .iter()
        .map(|e| {
            let m = &can.motors[can.rotor_of_esc(*e).unwrap_or(0)];
            format!("ESC {e} (node {})", m.node_id)
        })
        .collect();
    let c = &profile.cutoff;
    let plan_text = format!(
        "{} test `{}` on {}: {}, peak command {:.1} %, {:.1} s at {} Hz",
        profile.kind(),
        profile.name,
        can.iface,
        escs.join(", "),
        100.0 * peak,
        plan.duration(),
        profile.command_rate_hz
    );
    eprintln!("esc-test: {plan_text}");
    eprintln!(
        "esc-test: cut-offs: current > {} A, temperature > {} °C, voltage < {} V, RPM off by > {:.0} for > {} s, no Status for {} s{}",
        c.max_current_a,
        c.max_temperature_c,
        c.min_voltage_v,
        c.rpm_band * can.max_rpm,
        c.rpm_band_s,
        c.telemetry_loss_s,
        if args.deadman { "; dead-man: a line on stdin every second" } else { "" }
    );
    if !confirm(args, &plan_text)? {
        eprintln!("esc-test: not confirmed; nothing spun");
        return Ok(ExitCode::from(2));
    }

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing the signal handler")?;
    }
    let controls = Controls { stop, deadman: args.deadman.then(deadman_thread) };
    let stamp = bench_record::time::timestamp();
    let out =
        args.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(format!("{stamp}-esc-test-{}", profile.name)));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create run folder {}", out.display()))?;

    let load_cell = match &profile.load_cell {
        Some(c) => Some(crate::can::loadcell::LoadCell::open(c).map_err(usage)?),
        None => None,
    };
    let mut driver = Driver::open(&can, &profile.escs, &out).map_err(usage)?;
    let windows = profile.windows();
    let settling = matches!(profile.test, Test::Settling { .. });
    if !driver.wait_for_escs(&controls)? {
        eprintln!("esc-test: interrupted before the ESCs were online; nothing spun");
        return Ok(ExitCode::from(130));
    }
    let mut outputs = Outputs::create(
        &out,
        &profile.scenario,
        driver.motors(),
        windows,
        settling,
        &format!("esc-test-{stamp}"),
        load_cell,
    )?;
    let run_start_wall_ns = bench_record::time::utc_now_ns();
    outputs.watch(args.watch);
    let ending = driver.run(&plan, &profile.cutoff, profile.command_rate_hz, &controls, &mut outputs);
    // Everything recorded so far is written, whatever the ending.
    let settled = outputs.finish();
    let ending = ending?;
    let settled = settled?;
    let steps = outputs.steps();
    let fits = match (&ending, args.fit) {
        (Ending::Completed, true) => Some(fit::fit(&steps)),
        _ => None,
    };
    // A fit that fails still leaves the summary and figures behind; it fails the run after.
    let (fits, fit_error) = match fits {
        Some(Ok(f)) => (Some(f), None),
        Some(Err(e)) => (None, Some(e)),
        None => (None, None),
    };
    let summary = json!({
        "profile": profile.path.display().to_string(),
        "kind": profile.kind(),
        "scenario": profile.scenario.path.display().to_string(),
        "iface": can.iface,
        "escs": profile.escs,
        "command_rate_hz": profile.command_rate_hz,
        "command_period_s": 1.0 / profile.command_rate_hz,
        "peak_command": peak,
        "planned_duration_s": plan.duration(),
        "run_start_wall_ns": run_start_wall_ns,
        "rows": outputs.rows(),
        "thrust_source": outputs.thrust_source(),
        "load_cell_lines": outputs.load_cell_lines().map(|(good, bad, first)| json!({"good": good, "bad": bad, "first_error": first})),
        "ending": match &ending { Ending::Completed => "completed", Ending::CutOff(_) => "cut-off", Ending::Signal => "signal" },
        "cutoff": match &ending { Ending::CutOff(c) => serde_json::to_value(c).unwrap_or_default(), _ => serde_json::Value::Null },
        "cutoffs": {
            "max_current_a": c.max_current_a,
            "max_temperature_c": c.max_temperature_c,
            "min_voltage_v": c.min_voltage_v,
            "rpm_band_rpm": c.rpm_band * can.max_rpm,
            "rpm_band_s": c.rpm_band_s,
            "telemetry_loss_s": c.telemetry_loss_s,
        },
        "steps": steps,
        "settling": settled,
        "endurance": if matches!(profile.test, Test::Endurance { .. }) { serde_json::to_value(outputs.trends()).unwrap_or_default() } else { serde_json::Value::Null },
        "fit": fits.as_ref().map(|f| f.iter().map(|m| json!({
            "esc": m.esc,
            "thrust_to_command": m.thrust_to_command.points(),
            "rpm_to_thrust": m.rpm_to_thrust.points(),
        })).collect::<Vec<_>>()),
        "fit_error": fit_error.as_ref().map(|e| format!("{e:#}")),
        "tx_dropped": driver.tx_dropped,
    });
    drop(driver);
    let sp = out.join("summary.json");
    std::fs::write(&sp, serde_json::to_vec_pretty(&summary).map_err(anyhow::Error::from)?)
        .with_context(|| format!("writing {}", sp.display()))?;
    let figs = figures::draw(&out, &steps, outputs.thrust_source())?;
    eprintln!("esc-test: {} samples, {} figures, in {}", outputs.rows(), figs.len() / 2, out.display());
    print_steps(&steps);
    if let Some(f) = &fits {
        let from = if outputs.thrust_source() == "load-cell" {
            "the load cell"
        } else {
            "the scenario's rpm_to_thrust (derived)"
        };
        println!("# fitted from {}, thrust from {from}", out.display());
        print!("{}", fit::as_toml(f));
        if let Some(w) = &args.write {
            fit::write(w, f)?;
            eprintln!("esc-test: wrote the fitted curves into {}", w.display());
        }
    } else if let Some(e) = fit_error {
        return Err(e.into());
    } else if args.fit {
        eprintln!("esc-test: no fit: the test did not complete");
    }
    match ending {
        Ending::Completed => Ok(ExitCode::SUCCESS),
        Ending::CutOff(c) => {
            eprintln!("esc-test: {c}; ESCs zeroed; outputs in {}", out.display());
            Ok(ExitCode::from(1))
        }
        Ending::Signal => {
            eprintln!("esc-test: interrupted; ESCs zeroed; outputs in {}", out.display());
            Ok(ExitCode::from(130))
        }
    }
}

fn print_steps(steps: &[outputs::StepRow]) {
    if steps.is_empty() {
        return;
    }
    println!("esc  command      rpm  current_a  power_w  temp_c  thrust_n  g/W");
    for s in steps {
        println!(
            "{:>3}  {:>7.3}  {:>7.0}  {:>9.2}  {:>7.1}  {:>6.1}  {:>8.3}  {}",
            s.esc,
            s.command,
            s.rpm,
            s.current_a,
            s.power_w,
            s.temperature_c,
            s.thrust_n,
            s.efficiency_g_per_w.map_or("-".into(), |e| format!("{e:.2}"))
        );
    }
}
