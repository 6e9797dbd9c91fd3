//! `bench load-cell-sim`: a thrust stand's load cell for a virtual ESC. It listens to one
//! ESC's Status frames on the CAN bus and prints `t_ms,thrust_n,torque_nm` lines to a serial
//! port (a pty's slave in tests) at `--rate-hz`: thrust from the reported RPM through the
//! rotor's `rpm_to_thrust` curve, torque Q = k_μ · T (the airframe's `torque_ratio_m`, the
//! paper's yaw model). It sees only the bus, so with esc-sim's wrong or stuck telemetry it
//! follows the reported RPM, not the motor's.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use hil_harness::Scenario;
use hil_harness::bus;
use hil_harness::config::can::Curve;

use crate::can::io::{BusFrame, CanBus};
use dronecan::{self, Message, Receiver};

#[derive(Debug, Clone, Args)]
pub struct LoadCellSimArgs {
    /// CAN interface the ESC is on, or the DroneCAN SITL bus `mcast:N[:IFACE]` (IFACE: lo when
    /// not given, never the default route's interface).
    #[arg(long, default_value = "vcan0")]
    pub iface: String,
    /// Serial port to print to (e.g. a pty's slave, /dev/pts/N).
    #[arg(long)]
    pub port: String,
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// ESC index whose Status drives the stand.
    #[arg(long, default_value_t = 0)]
    pub esc: u8,
    /// Lines per second.
    #[arg(long, default_value_t = 80.0)]
    pub rate_hz: f64,
    /// Scenario whose `[[can.motor]]` curve and airframe k_μ give thrust and torque (else the
    /// default curve: thrust = max_thrust · (rpm/max_rpm)²).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Without a scenario: RPM at full command.
    #[arg(long, default_value_t = 10_000.0)]
    pub max_rpm: f64,
    /// Without a scenario: thrust at max RPM, N.
    #[arg(long, default_value_t = 6.0)]
    pub max_thrust_n: f64,
    /// Without a scenario: torque per newton of thrust, m (10" props: about 0.016).
    #[arg(long, default_value_t = 0.016)]
    pub torque_per_thrust_m: f64,
}

/// The stand's model of one rotor: thrust from RPM, torque from thrust.
#[derive(Debug, Clone)]
pub struct StandModel {
    pub rpm_to_thrust: Curve,
    pub torque_per_thrust_m: f64,
}

impl StandModel {
    /// (thrust N, torque N·m) at a reported RPM.
    pub fn at(&self, rpm: f64) -> (f64, f64) {
        let t = self.rpm_to_thrust.eval(rpm.abs());
        (t, t * self.torque_per_thrust_m)
    }

    fn from_args(a: &LoadCellSimArgs) -> anyhow::Result<StandModel> {
        let Some(path) = &a.scenario else {
            for (what, v) in [("--max-rpm", a.max_rpm), ("--max-thrust-n", a.max_thrust_n)] {
                if !(v.is_finite() && v > 0.0) {
                    bail!("load-cell-sim: {what} must be > 0, got {v}");
                }
            }
            if !(a.torque_per_thrust_m.is_finite() && a.torque_per_thrust_m >= 0.0) {
                bail!("load-cell-sim: --torque-per-thrust-m must be ≥ 0, got {}", a.torque_per_thrust_m);
            }
            let (k, max) = (a.max_thrust_n, a.max_rpm);
            return Ok(StandModel {
                rpm_to_thrust: Curve::sampled(max, 21, |r| k * (r / max).powi(2)),
                torque_per_thrust_m: a.torque_per_thrust_m,
            });
        };
        let s = Scenario::load(path)?;
        let can = s.can.as_ref().with_context(|| format!("{}: no [can] table", path.display()))?;
        let rotor = can
            .rotor_of_esc(a.esc)
            .with_context(|| format!("{}: no [[can.motor]] drives ESC {}", path.display(), a.esc))?;
        Ok(StandModel {
            rpm_to_thrust: can.motors[rotor].rpm_to_thrust.clone(),
            torque_per_thrust_m: s.airframe.rotors[rotor].torque_ratio_m,
        })
    }
}

/// One line as a stand prints it.
pub fn format_line(t_ms: u64, thrust_n: f64, torque_nm: f64) -> String {
    format!("{t_ms},{thrust_n:.4},{torque_nm:.5}\n")
}

pub fn load_cell_sim(a: &LoadCellSimArgs) -> anyhow::Result<ExitCode> {
    // Supervised like a role: its parent's death sends SIGTERM, which (like SIGINT) ends the
    // loop with exit 0. It holds no shared memory.
    rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM))
        .context("load-cell-sim: PR_SET_PDEATHSIG")?;
    bus::stop_on_signals().context("load-cell-sim: signal handlers")?;
    if !(a.rate_hz.is_finite() && a.rate_hz > 0.0 && a.rate_hz <= 10_000.0) {
        bail!("load-cell-sim: --rate-hz must be in (0, 10000], got {}", a.rate_hz);
    }
    let model = StandModel::from_args(a)?;
    let can = CanBus::open(&a.iface, false).context("load-cell-sim")?;
    let mut port = serialport::new(&a.port, a.baud)
        .timeout(Duration::from_millis(200))
        .open()
        .with_context(|| format!("load-cell-sim: serial port {} at {} baud", a.port, a.baud))?;
    let mut rx = Receiver::new(dronecan::DEFAULT_TRANSFER_TIMEOUT_NS);
    let period = (1e9 / a.rate_hz) as u64;
    let start = bus::monotonic_ns();
    let mut next = start;
    let mut rpm = 0.0;
    port.write_all(b"t_ms,thrust_n,torque_nm\n").context("load-cell-sim: write")?;
    tracing::info!(iface = a.iface, port = a.port, esc = a.esc, "load-cell-sim up");
    while !bus::stop_requested() {
        while let Some(r) = can.recv()? {
            if let BusFrame::Extended(f) = r.frame
                && let Ok(Some(t)) = rx.push(&f, r.wall_ns)
                && let Message::EscStatus(s) = t.message
                && s.esc_index == a.esc
            {
                rpm = f64::from(s.rpm);
            }
        }
        let now = bus::monotonic_ns();
        if now >= next {
            let (thrust, torque) = model.at(rpm);
            port.write_all(format_line((now - start) / 1_000_000, thrust, torque).as_bytes())
                .with_context(|| format!("load-cell-sim: write to {}", a.port))?;
            next = (next + period).max(now);
        }
        can.wait_readable(Duration::from_nanos(next.saturating_sub(bus::monotonic_ns())))?;
    }
    tracing::info!("load-cell-sim stopped");
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::loadcell::{LineParser, LoadCellConfig};

    #[test]
    fn lines_follow_the_curve_and_read_back() {
        let m = StandModel {
            rpm_to_thrust: Curve::sampled(10_000.0, 21, |r| 6.0 * (r / 1e4).powi(2)),
            torque_per_thrust_m: 0.016,
        };
        let (t, q) = m.at(5000.0);
        assert!((t - 1.5).abs() < 0.02 && (q - 0.016 * t).abs() < 1e-12, "{t} {q}");
        let mut p = LineParser::new(LoadCellConfig::new("x"));
        let s = p.push(format_line(1234, t, q).as_bytes(), 0).expect("parses");
        assert_eq!(s.t_device_s, Some(1.234));
        assert!((s.thrust_n - t).abs() < 1e-4);
    }
}
