//! Argument types, the subcommand table and the dispatch; each tool in its own file.

pub mod acai;
pub mod args;
pub mod budgets;
pub mod explain;
pub mod help;
pub mod inject;
pub mod sim;
pub mod threshold;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::exit::CliError;

/// Multicopter hardware-in-the-loop bench: control-authority safety monitoring.
#[derive(Debug, Parser)]
#[command(name = "bench", version, about, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// The commands, in the groups `bench --help` shows them in ([`GROUPS`]); the roles that
/// `bench run` starts are hidden there and listed by `bench help roles`.
#[derive(Debug, Subcommand)]
pub enum Command {
    // ---- fly
    /// Run a scenario on the bench: every role a separate process over iceoryx2.
    Run(crate::run::orchestrator::RunArgs),
    /// Run a scenario's closed loop (plant, controller, observer, monitor) in one process.
    Sim(sim::SimArgs),
    /// Control authority (ACAI ρ, σ, s) of an airframe at one disturbance.
    Acai(acai::AcaiArgs),
    /// Find σ_th by the seed's Algorithm 1: closed loop over a disturbance grid, binned by σ.
    Threshold(threshold::ThresholdArgs),
    // ---- watch and drive
    /// Live console of a running bench: safety measures, mode, flight, rotors, faults; keys
    /// inject faults and stop the run. Needs a terminal.
    Watch(crate::live::watch::WatchArgs),
    /// Serve a running bench to the Foxglove app over WebSocket (live plots, 3D, fault
    /// injection); `bench run --foxglove` starts it with the run.
    Foxglove(crate::live::foxglove::FoxgloveArgs),
    /// Send a fault to a running bench, applied at its next cycle.
    Inject(inject::InjectArgs),
    /// Show the running benches, their run ids and roles (with --connect: those a rig's
    /// gateway answers for).
    List(inject::ListArgs),
    /// Put a running bench on Zenoh for other hosts (`hil/<rig>/<run-id>/...`) and take
    /// faults from them; `bench run --zenoh` starts it with the run.
    Gateway(crate::net::gateway::GatewayArgs),
    /// Record every run the gateways behind --connect put on Zenoh, each in its own run
    /// folder (run.mcap, summary.json), until stopped.
    Record(crate::net::record::RecordArgs),
    // ---- CAN and motors
    /// Bench-test ESCs and motors on their own: a profile's commands through the bridge's
    /// interlocks, cut-offs, CSV, figures and fitted `[[can.motor]]` curves.
    EscTest(crate::can::esc_test::EscTestArgs),
    /// Virtual DroneCAN ESCs on a CAN interface (started by `bench run` for `[can.esc_sim]`).
    EscSim(crate::can::esc_sim::EscSimArgs),
    /// A thrust stand's load cell for a virtual ESC: thrust and torque from the ESC's RPM on
    /// the bus, printed as `t_ms,thrust_n,torque_nm` lines to a serial port (or pty).
    LoadCellSim(crate::can::loadcell_sim::LoadCellSimArgs),
    /// DroneCAN tools: decode candump logs; the nodes on a bus, their parameters, a restart.
    Can(crate::can::decode::CanArgs),
    // ---- analysis
    /// Draw a run's figures (states, measures and mode; rotor thrusts; latency) and export CSV.
    Report(crate::run::report::ReportArgs),
    /// Rewrite a run's `run.mcap` that a crash left without its summary (the original is kept
    /// as `run.mcap.truncated`).
    Recover(RecoverArgs),
    /// Fly a campaign: a base scenario over a sweep of failures, payloads, wind, sensor errors
    /// and thresholds; each case judged against the ground truth; JUnit, failure matrix,
    /// confusion matrices, baseline comparison, shards (`bench campaign merge`).
    Campaign(crate::run::campaign::CampaignArgs),
    /// One case of a campaign's output folder flown again and analysed: d̂ against the true
    /// disturbance, ρ and σ per model, the allocation per rotor, yaw rate, tilt, altitude, the
    /// modes and the written cause, as explain.md, explain.json and a figure.
    Explain(explain::ExplainArgs),
    // ---- CI
    /// Check criterion results against configs/budgets.toml; non-zero exit on any excess.
    Budgets(budgets::BudgetsArgs),
    /// The machine's real-time floor: a paced raw iceoryx2 chain (the three hops, sizes, CPU
    /// and timer of `bench run --realtime`, no bench code) and a timer probe counting the
    /// VM's stalls.
    Floor(crate::run::floor::FloorArgs),
    // ---- the shell
    /// Shell completions for bash, zsh, fish, elvish or PowerShell, on stdout
    /// (e.g. `bench completions bash > ~/.local/share/bash-completion/completions/bench`).
    Completions(help::CompletionsArgs),
    /// The man page (roff) on stdout: `bench man | man -l -`.
    Man,
    // ---- roles (hidden)
    /// The internal roles `bench run` and `bench floor` start; `bench help roles` lists them.
    #[command(hide = true, long_about = help::ROLES)]
    Roles,
    /// Role: the plant simulator and flight controller (started by `bench run`).
    #[command(hide = true)]
    Plant(crate::roles::RoleArgs),
    /// Role: the Kalman disturbance observer (started by `bench run`).
    #[command(hide = true)]
    Observer(crate::roles::RoleArgs),
    /// Role: the safety monitor (started by `bench run`).
    #[command(hide = true)]
    Monitor(crate::roles::RoleArgs),
    /// Role: the fault injector (started by `bench run`).
    #[command(hide = true)]
    FaultInjector(crate::roles::RoleArgs),
    /// Role: the DroneCAN bridge to the ESCs, with the safety interlocks (started by
    /// `bench run` when the scenario has a `[can]` table).
    #[command(hide = true)]
    CanBridge(crate::can::bridge::CanBridgeArgs),
    /// Role: one hop of `bench floor`'s raw chain (started by `bench floor`).
    #[command(hide = true)]
    FloorHop(crate::run::floor::HopArgs),
}

#[derive(Debug, clap::Args)]
pub struct RecoverArgs {
    /// A run folder (holding run.mcap) or an .mcap file.
    pub run_dir: std::path::PathBuf,
}

fn recover(args: &RecoverArgs) -> Result<ExitCode, CliError> {
    let path = if args.run_dir.is_dir() { args.run_dir.join("run.mcap") } else { args.run_dir.clone() };
    if !path.exists() {
        return Err(CliError::usage(anyhow::anyhow!("{}: no such recording", path.display())));
    }
    // A live run's recording is still being written: never renamed under it.
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    let _lock = bench_record::folder::lock(dir).map_err(|e| {
        let live = e.downcast_ref::<bench_record::folder::InUse>().is_some();
        let e = e.context(format!("{}: not recovering", path.display()));
        if live { CliError::usage(e) } else { CliError::from(e) }
    })?;
    let r = bench_record::record::recover(&path).map_err(|e| {
        let not_mcap = matches!(e.downcast_ref(), Some(bench_record::record::Unrecoverable::NotMcap { .. }));
        // Refused before anything was written, like a file in the way.
        let no_room = e.downcast_ref::<bench_record::room::NoRoom>().is_some();
        if not_mcap || no_room { CliError::usage(e) } else { CliError::from(e) }
    })?;
    let shown = path.display();
    if !r.was_truncated {
        println!("{shown}: complete ({} messages, {} chunks, each checked), left as it is", r.messages, r.chunks);
        return Ok(ExitCode::SUCCESS);
    }
    println!("{shown}: recovered {} messages from {} chunks; the original is {shown}.truncated", r.messages, r.chunks);
    if let Some((at, why)) = &r.cut {
        eprintln!("{shown}: the original stops at byte {at}: {why}");
    }
    for l in r.lost.iter().take(20) {
        let span = match (l.log_time, r.run_start_ns) {
            ((0, 0), _) => String::new(),
            ((a, b), Some(t0)) if a >= t0 && b >= a => {
                format!(", t = {:.2}..{:.2} s", (a - t0) as f64 * 1e-9, (b - t0) as f64 * 1e-9)
            }
            ((a, b), _) => format!(", log time {a}..{b} ns"),
        };
        eprintln!("{shown}: lost at byte {}{span}: {}", l.offset, crate::exit::terminal_safe(&l.why));
    }
    if r.lost.len() > 20 {
        eprintln!("{shown}: … {} more lost", r.lost.len() - 20);
    }
    if r.orphaned > 0 {
        eprintln!(
            "{shown}: {} messages left out: on a lost channel, or not JSON (the first is named above)",
            r.orphaned
        );
    }
    // A crash's cut tail is what recover is for; a damaged chunk is data lost, said by the code.
    Ok(if r.lost.is_empty() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

pub fn run(cli: Cli) -> Result<ExitCode, CliError> {
    let run_id = match &cli.command {
        Command::Plant(a) | Command::Observer(a) | Command::Monitor(a) | Command::FaultInjector(a) => {
            Some(a.run.clone())
        }
        Command::CanBridge(a) => Some(a.role.run.clone()),
        Command::EscSim(a) => a.run.clone(),
        Command::FloorHop(a) => Some(a.run.clone()),
        // Started by `bench run --watch`, the console too cleans up after a dead orchestrator.
        Command::Watch(a) if std::env::var_os(hil_harness::bus::PARENT_PID_ENV).is_some() => a.run.clone(),
        _ => None,
    };
    let r = dispatch(cli);
    if let Some(id) = run_id {
        hil_harness::bus::clean_up_if_orphaned(&id);
    }
    r
}

fn dispatch(cli: Cli) -> Result<ExitCode, CliError> {
    match cli.command {
        Command::Acai(args) => acai::run(&args),
        Command::Sim(args) => sim::run(&args),
        Command::Run(args) => crate::run::orchestrator::run(&args),
        Command::Inject(args) => inject::inject(&args),
        Command::List(args) => inject::list(&args),
        Command::Watch(args) => crate::live::watch::watch(&args),
        Command::Report(args) => crate::run::report::run(&args),
        Command::Recover(args) => recover(&args),
        Command::Budgets(args) => budgets::run(&args),
        Command::Can(args) => crate::can::decode::run(&args),
        Command::Plant(args) => Ok(crate::roles::plant(&args)?),
        Command::Observer(args) => Ok(crate::roles::observer(&args)?),
        Command::Monitor(args) => Ok(crate::roles::monitor(&args)?),
        Command::FaultInjector(args) => Ok(crate::roles::fault_injector(&args)?),
        Command::Threshold(args) => threshold::run(&args),
        Command::Campaign(args) => crate::run::campaign::run(&args),
        Command::Explain(args) => explain::run(&args),
        Command::CanBridge(args) => Ok(crate::can::bridge::can_bridge(&args)?),
        Command::EscSim(args) => Ok(crate::can::esc_sim::esc_sim(&args)?),
        Command::EscTest(args) => crate::can::esc_test::run(&args),
        Command::LoadCellSim(args) => Ok(crate::can::loadcell_sim::load_cell_sim(&args)?),
        Command::Foxglove(args) => crate::live::foxglove::run(&args),
        Command::Gateway(args) => crate::net::gateway::run(&args),
        Command::Record(args) => crate::net::record::run(&args),
        Command::Floor(args) => crate::run::floor::floor(&args),
        Command::FloorHop(args) => Ok(crate::run::floor::hop(&args)?),
        Command::Completions(args) => help::completions(&args),
        Command::Man => help::man(),
        Command::Roles => help::roles(),
    }
}

/// Logs to stderr, filtered by RUST_LOG (default: warnings).
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        // Zenoh's connect loop warns at every retry while a rig is down: `bench record`
        // waits for rigs on purpose, and says itself what it records.
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,zenoh::net::runtime::orchestrator=error"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}
