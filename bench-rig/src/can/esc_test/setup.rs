//! Before anything spins: the profile with the command line's `--iface` and `--esc` in,
//! checked against its scenario's `[can]` table, its plan, and the lines that announce it.

use anyhow::Context;
use hil_harness::config::can::CanConfig;

use super::{EscTestArgs, usage};
use crate::can::esc_test::profile::{Plan, Profile, Test};
use crate::can::node::dna::Dna;
use crate::exit::CliError;

/// A test that passed every check: what the rest of the run reads.
pub(super) struct Setup {
    pub profile: Profile,
    /// The scenario's `[can]` table, `--iface` applied.
    pub can: CanConfig,
    pub plan: Plan,
    pub peak: f64,
    /// The allocator's table, unless `[can] dna = false` or `--no-dna`.
    pub dna: Option<Dna>,
}

impl Setup {
    /// Bad input is a usage error (exit 2): nothing is opened before all of it is checked.
    pub fn check(args: &EscTestArgs) -> Result<Self, CliError> {
        let mut profile = Profile::load(&args.profile, args.scenario.as_deref()).map_err(usage)?;
        let mut can = profile.scenario.can.clone().context("no [can] table")?;
        if let Some(i) = &args.iface {
            can.iface.clone_from(i);
        }
        if !args.escs.is_empty() {
            check_escs(&args.escs, &profile, &can)?;
            profile.escs.clone_from(&args.escs);
        }
        if args.fit && profile.windows().iter().filter(|w| w.level > 0.0).count() < 2 {
            return Err(usage(anyhow::anyhow!(
                "--fit needs two steady steps above zero: a step, settling, or paused ramp profile ({} is of kind {})",
                profile.path.display(),
                profile.kind()
            )));
        }
        crate::can::io::check_interface(&can.iface)
            .map_err(|e| usage(anyhow::anyhow!("--iface / [can] iface: {e}")))?;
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
        let dna = if can.dna && !args.no_dna {
            let path = args.dna_table.clone().unwrap_or_else(crate::can::node::dna::default_table);
            Some(Dna::open(&path, can.bridge_node_id, args.esc_speed).map_err(usage)?)
        } else {
            None
        };
        Ok(Setup { profile, can, plan, peak, dna })
    }

    /// Prints the plan and its cut-offs; returns the plan's line for the confirmation.
    pub fn announce(&self, deadman: bool) -> String {
        let (profile, can) = (&self.profile, &self.can);
        let escs: Vec<String> = profile
            .escs
            .iter()
            .map(|e| {
                let m = &can.motors[can.rotor_of_esc(*e).unwrap_or(0)];
                match (m.node_pinned, m.unique_id) {
                    (true, Some(u)) => format!("ESC {e} (node {}, unique ID {u})", m.node_id),
                    (true, None) => format!("ESC {e} (node {})", m.node_id),
                    (false, Some(u)) => format!("ESC {e} (unique ID {u})"),
                    (false, None) => format!("ESC {e}"),
                }
            })
            .collect();
        let c = &profile.cutoff;
        let plan_text = format!(
            "{} test `{}` on {}: {}, peak command {:.1} %, {:.1} s at {} Hz",
            profile.kind(),
            profile.name,
            can.iface,
            escs.join(", "),
            100.0 * self.peak,
            self.plan.duration(),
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
            if deadman { "; dead-man: a line on stdin every second" } else { "" }
        );
        plan_text
    }

    pub fn settling(&self) -> bool {
        matches!(self.profile.test, Test::Settling { .. })
    }

    pub fn endurance(&self) -> bool {
        matches!(self.profile.test, Test::Endurance { .. })
    }
}

/// Every `--esc` must be in the table, and only once.
fn check_escs(escs: &[u8], profile: &Profile, can: &CanConfig) -> Result<(), CliError> {
    for (k, e) in escs.iter().enumerate() {
        if can.rotor_of_esc(*e).is_none() {
            let have: Vec<String> = can.motors.iter().map(|m| m.esc_index.to_string()).collect();
            return Err(usage(anyhow::anyhow!(
                "--esc {e}: no such ESC in {}'s [can] table (ESCs {})",
                profile.scenario.path.display(),
                have.join(", ")
            )));
        }
        if escs[..k].contains(e) {
            return Err(usage(anyhow::anyhow!("--esc {e} given twice")));
        }
    }
    Ok(())
}
