//! After the motors stop: `summary.json`, the figures, the steady-state table and the fit on
//! the terminal, and the exit code the ending gives.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;
use serde_json::json;

use super::setup::Setup;
use super::{EscTestArgs, figures, fit};
use crate::can::esc_test::driver::Ending;
use crate::can::esc_test::outputs::{Outputs, Settling, StepRow};
use crate::exit::CliError;

/// What a test that ran leaves behind, whatever its ending.
pub(super) struct Report {
    ending: Ending,
    settled: Vec<Settling>,
    steps: Vec<StepRow>,
    fits: Option<Vec<fit::MotorFit>>,
    /// A fit that fails still leaves the summary and figures behind; it fails the run after.
    fit_error: Option<anyhow::Error>,
    run_start_wall_ns: u64,
    bus: BusNotes,
}

/// What the bus side of the test counted and found.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct BusNotes {
    /// Frames the bus refused.
    pub tx_dropped: u64,
    /// Status messages from an unexpected node or index (each named once on stderr).
    pub unexpected_status: u64,
    /// The node each tested ESC turned out to be, by `esc_index`.
    pub esc_nodes: Vec<(u8, Option<u8>)>,
    /// `--esc-speed`: the ESCs' time over wall time.
    pub esc_speed: f64,
}

impl Report {
    /// Fits only a completed test, and only with `--fit`.
    pub fn new(
        ending: Ending,
        settled: Vec<Settling>,
        outputs: &Outputs,
        want_fit: bool,
        run_start_wall_ns: u64,
        bus: BusNotes,
    ) -> Self {
        let steps = outputs.steps();
        let fits = match (&ending, want_fit) {
            (Ending::Completed, true) => Some(fit::fit(&steps)),
            _ => None,
        };
        let (fits, fit_error) = match fits {
            Some(Ok(f)) => (Some(f), None),
            Some(Err(e)) => (None, Some(e)),
            None => (None, None),
        };
        Report { ending, settled, steps, fits, fit_error, run_start_wall_ns, bus }
    }

    pub fn write_summary(&self, setup: &Setup, outputs: &Outputs, out: &Path) -> Result<(), CliError> {
        let summary = self.summary(setup, outputs);
        let sp = out.join("summary.json");
        std::fs::write(&sp, serde_json::to_vec_pretty(&summary).map_err(anyhow::Error::from)?)
            .with_context(|| format!("writing {}", sp.display()))?;
        Ok(())
    }

    fn summary(&self, setup: &Setup, outputs: &Outputs) -> serde_json::Value {
        let (profile, can, c) = (&setup.profile, &setup.can, &setup.profile.cutoff);
        let ending = &self.ending;
        json!({
            "profile": profile.path.display().to_string(),
            "kind": profile.kind(),
            "scenario": profile.scenario.path.display().to_string(),
            "iface": can.iface,
            "escs": profile.escs,
            "command_rate_hz": profile.command_rate_hz,
            "command_period_s": 1.0 / profile.command_rate_hz,
            "peak_command": setup.peak,
            "planned_duration_s": setup.plan.duration(),
            "run_start_wall_ns": self.run_start_wall_ns,
            "rows": outputs.rows(),
            "thrust_source": outputs.thrust_source(),
            "load_cell_lines": outputs.load_cell_lines().map(|(good, bad, first)| json!({"good": good, "bad": bad, "first_error": first})),
            "ending": match ending { Ending::Completed => "completed", Ending::CutOff(_) => "cut-off", Ending::Signal => "signal" },
            "cutoff": match ending { Ending::CutOff(c) => serde_json::to_value(c).unwrap_or_default(), _ => serde_json::Value::Null },
            "cutoffs": {
                "max_current_a": c.max_current_a,
                "max_temperature_c": c.max_temperature_c,
                "min_voltage_v": c.min_voltage_v,
                "rpm_band_rpm": c.rpm_band * can.max_rpm,
                "rpm_band_s": c.rpm_band_s,
                "telemetry_loss_s": c.telemetry_loss_s,
            },
            "steps": self.steps,
            "settling": self.settled,
            "endurance": if setup.endurance() { serde_json::to_value(outputs.trends()).unwrap_or_default() } else { serde_json::Value::Null },
            "fit": self.fits.as_ref().map(|f| f.iter().map(|m| json!({
                "esc": m.esc,
                "thrust_to_command": m.thrust_to_command.points(),
                "rpm_to_thrust": m.rpm_to_thrust.points(),
            })).collect::<Vec<_>>()),
            "fit_error": self.fit_error.as_ref().map(|e| format!("{e:#}")),
            "tx_dropped": self.bus.tx_dropped,
            "unexpected_status": self.bus.unexpected_status,
            "esc_nodes": self.bus.esc_nodes.iter().map(|(e, n)| json!({"esc": e, "node": n})).collect::<Vec<_>>(),
            "esc_speed": self.bus.esc_speed,
        })
    }

    /// Figures, the table and the fit; then the exit code (a failed fit is an error).
    pub fn finish(self, args: &EscTestArgs, outputs: &Outputs, out: &Path) -> Result<ExitCode, CliError> {
        let figs = figures::draw(out, &self.steps, outputs.thrust_source())?;
        eprintln!("esc-test: {} samples, {} figures, in {}", outputs.rows(), figs.len() / 2, out.display());
        print_steps(&self.steps);
        if let Some(f) = &self.fits {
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
        } else if let Some(e) = self.fit_error {
            return Err(e.into());
        } else if args.fit {
            eprintln!("esc-test: no fit: the test did not complete");
        }
        Ok(exit_code(self.ending, out))
    }
}

fn exit_code(ending: Ending, out: &Path) -> ExitCode {
    match ending {
        Ending::Completed => ExitCode::SUCCESS,
        Ending::CutOff(c) => {
            eprintln!("esc-test: {c}; ESCs zeroed; outputs in {}", out.display());
            ExitCode::from(1)
        }
        Ending::Signal => {
            eprintln!("esc-test: interrupted; ESCs zeroed; outputs in {}", out.display());
            ExitCode::from(130)
        }
    }
}

fn print_steps(steps: &[StepRow]) {
    if steps.is_empty() {
        return;
    }
    println!("esc  command      rpm  current_a  power_w  temp_c  thrust_n  g/W");
    for s in steps {
        println!(
            "{:>3}  {:>7.3}  {:>7.0}  {:>9.2}  {:>7.1}  {:>6}  {:>8.3}  {}",
            s.esc,
            s.command,
            s.rpm,
            s.current_a,
            s.power_w,
            // NaN: the ESC does not report it.
            if s.temperature_c.is_nan() { "n/a".to_string() } else { format!("{:.1}", s.temperature_c) },
            s.thrust_n,
            s.efficiency_g_per_w.map_or("-".into(), |e| format!("{e:.2}"))
        );
    }
}
