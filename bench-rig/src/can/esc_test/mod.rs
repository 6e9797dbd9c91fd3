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
pub mod report;
mod setup;

use std::io::{BufRead, IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use anyhow::Context;
use clap::Args;
use hil_harness::bus::monotonic_ns;

use crate::can::esc_test::driver::{Controls, Driver};
use crate::can::esc_test::outputs::Outputs;
use crate::exit::CliError;
use report::Report;
use setup::Setup;

#[derive(Debug, Clone, Args)]
pub struct EscTestArgs {
    /// Test profile (see configs/esc-tests/).
    pub profile: PathBuf,
    /// CAN interface, or the DroneCAN SITL bus `mcast:N[:IFACE]` (IFACE: lo when not given, never
    /// the default route's interface). Default: the profile's scenario's `[can] iface`.
    #[arg(long)]
    pub iface: Option<String>,
    /// The scenario whose `[can]` table maps and limits the ESCs, instead of the profile's.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// The ESCs' time over wall time: a SITL's --speedup (0.25: the plan and every time-out
    /// run four times as long; times in the outputs are the ESCs').
    #[arg(long, default_value_t = 1.0, value_parser = crate::can::node::tools::parse_speed)]
    pub esc_speed: f64,
    /// Do not allocate node IDs to ESCs that ask (another allocator runs on the bus).
    #[arg(long)]
    pub no_dna: bool,
    /// The allocation table (default: $XDG_STATE_HOME/hil-bench/dna.json).
    #[arg(long, value_name = "FILE")]
    pub dna_table: Option<PathBuf>,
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

/// The files of a test in its folder (and a run's summary): any of them there, the folder
/// holds an earlier test.
const ESC_TEST_FILES: [&str; 4] = ["esc-test.csv", "summary.json", "run.mcap", crate::can::bridge::CAPTURE_FILE];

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
    let mut setup = Setup::check(args)?;
    let stamp = bench_record::time::timestamp();
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("{stamp}-esc-test-{}", setup.profile.name)));
    // Never over an earlier test's (or run's) files: refused before anything is asked or spun.
    if let Some(held) = ESC_TEST_FILES.iter().map(|f| out.join(f)).find(|p| p.symlink_metadata().is_ok()) {
        let hint = "give another --out (esc-test never writes over an earlier test)";
        return Err(usage(bench_record::folder::Exists { path: held, hint }));
    }
    if !confirm(args, &setup.announce(args.deadman))? {
        eprintln!("esc-test: not confirmed; nothing spun");
        return Ok(ExitCode::from(2));
    }
    let controls = Controls { stop: stop_on_signals()?, deadman: args.deadman.then(deadman_thread) };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create run folder {}", out.display()))?;

    let profile = &setup.profile;
    let load_cell = match &profile.load_cell {
        Some(c) => Some(crate::can::loadcell::LoadCell::open(c).map_err(usage)?),
        None => None,
    };
    let mut driver = Driver::open(&setup.can, &profile.escs, &out, setup.dna.take(), args.esc_speed).map_err(usage)?;
    if !driver.wait_for_escs(&controls)? || !driver.arm(&controls)? {
        eprintln!("esc-test: interrupted before the ESCs were armed; nothing spun");
        return Ok(ExitCode::from(130));
    }
    let mut outputs = Outputs::create(
        &out,
        &profile.scenario,
        driver.motors(),
        profile.windows(),
        setup.settling(),
        &format!("esc-test-{stamp}"),
        load_cell,
    )?;
    let run_start_wall_ns = bench_record::time::utc_now_ns();
    outputs.watch(args.watch);
    let ending = driver.run(&setup.plan, &profile.cutoff, profile.command_rate_hz, &controls, &mut outputs);
    // Everything recorded so far is written, whatever the ending.
    let settled = outputs.finish();
    let ending = ending?;
    let report = Report::new(ending, settled?, &outputs, args.fit, run_start_wall_ns, driver.notes());
    drop(driver);
    report.write_summary(&setup, &outputs, &out)?;
    report.finish(args, &outputs, &out)
}

/// SIGINT, SIGTERM, SIGHUP (the terminal closed) and SIGQUIT set the flag the test loop
/// polls: each ends at zero and disarmed, outputs written (SIGHUP's default killed esc-test
/// with the motors at their last command until the ESCs' own time-out).
fn stop_on_signals() -> Result<Arc<AtomicBool>, CliError> {
    let stop = Arc::new(AtomicBool::new(false));
    use signal_hook::consts::{SIGHUP, SIGINT, SIGQUIT, SIGTERM};
    for sig in [SIGINT, SIGTERM, SIGHUP, SIGQUIT] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("installing the signal handler")?;
    }
    Ok(stop)
}
