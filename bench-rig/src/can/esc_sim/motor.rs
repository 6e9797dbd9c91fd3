//! What one virtual ESC is: its motor, its battery share and the faults it can be given
//! (esc-sim's model, apart from the bus and the run it serves).

use dronecan::EscStatus;
use hil_harness::config::can::{Curve, EscSimParams};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

/// Telemetry that lies: reported = true · scale + bias.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WrongTelemetry {
    pub rpm_scale: f64,
    pub rpm_bias: f64,
    pub current_scale: f64,
    pub current_bias: f64,
}

impl WrongTelemetry {
    pub const TRUE: WrongTelemetry =
        WrongTelemetry { rpm_scale: 1.0, rpm_bias: 0.0, current_scale: 1.0, current_bias: 0.0 };
}

/// A fault of one virtual ESC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EscFault {
    /// No frames at all (a dead ESC): its motor stops.
    Silent,
    /// The motor cannot exceed this RPM (degraded motor).
    MaxRpm(f64),
    /// 1σ noise added to the reported RPM.
    Noise(f64),
    /// Ends `Silent` and `MaxRpm` (a rotor back at η = 1); the others end with their own
    /// off value.
    Healthy,
    /// Thermal runaway: this many W of extra heat in the ESC (0 ends it).
    Thermal(f64),
    /// The motor stops though commanded and draws stall current (`false` frees it).
    Stall(bool),
    /// Scaled/biased RPM and current in the Status (`WrongTelemetry::TRUE` ends it).
    Wrong(WrongTelemetry),
    /// The Status freezes at the last one sent (`false` thaws it).
    Stuck(bool),
}

/// Extra heat of `thermal-runaway` without a value, W: 3 K/s with the default 20 J/K.
pub const RUNAWAY_HEAT_W: f64 = 60.0;

/// `I=FAULT` with I the ESC index and FAULT one of `silent`, `healthy`, `max-rpm:RPM`,
/// `noise:SIGMA`, `thermal-runaway[:W]`, `stall`, `stuck`,
/// `wrong:rpm_scale=S,rpm_bias=B,current_scale=S,current_bias=A` (any of the four keys; the
/// others keep the true value).
pub fn parse_fault(s: &str) -> Result<(u8, EscFault), String> {
    let (i, f) = s.split_once('=').ok_or_else(|| format!("expected ESC=FAULT such as 2=silent, got `{s}`"))?;
    let i: u8 = i.trim().parse().map_err(|_| format!("ESC index `{i}` is not a number 0..=19"))?;
    if i > hil_harness::config::can::MAX_ESC_INDEX {
        return Err(format!("ESC index {i} outside 0..=19"));
    }
    let num = |v: &str, what: &str| -> Result<f64, String> {
        v.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && *x >= 0.0)
            .ok_or_else(|| format!("{what} `{v}` must be a number ≥ 0"))
    };
    let fault = match f.trim().split_once(':') {
        None if f.trim() == "silent" => EscFault::Silent,
        None if f.trim() == "healthy" => EscFault::Healthy,
        None if f.trim() == "thermal-runaway" => EscFault::Thermal(RUNAWAY_HEAT_W),
        None if f.trim() == "stall" => EscFault::Stall(true),
        None if f.trim() == "stuck" => EscFault::Stuck(true),
        Some(("max-rpm", v)) => EscFault::MaxRpm(num(v, "max-rpm")?),
        Some(("noise", v)) => EscFault::Noise(num(v, "noise")?),
        Some(("thermal-runaway", v)) => EscFault::Thermal(num(v, "thermal-runaway heat W")?),
        Some(("wrong", v)) => EscFault::Wrong(parse_wrong(v)?),
        _ => {
            return Err(format!(
                "fault `{f}`: use silent, healthy, max-rpm:RPM, noise:SIGMA, thermal-runaway[:W], stall, stuck \
                 or wrong:rpm_scale=S,rpm_bias=B,current_scale=S,current_bias=A"
            ));
        }
    };
    Ok((i, fault))
}

fn parse_wrong(v: &str) -> Result<WrongTelemetry, String> {
    let mut w = WrongTelemetry::TRUE;
    for kv in v.split(',') {
        let (k, x) = kv.split_once('=').ok_or_else(|| format!("wrong: `{kv}` is not KEY=VALUE"))?;
        let x: f64 = x
            .trim()
            .parse()
            .ok()
            .filter(|x: &f64| x.is_finite())
            .ok_or_else(|| format!("wrong: {k} `{x}` is not a finite number"))?;
        match k.trim() {
            "rpm_scale" => w.rpm_scale = x,
            "rpm_bias" => w.rpm_bias = x,
            "current_scale" => w.current_scale = x,
            "current_bias" => w.current_bias = x,
            k => return Err(format!("wrong: unknown key `{k}` (rpm_scale, rpm_bias, current_scale, current_bias)")),
        }
    }
    Ok(w)
}

/// One virtual ESC and its motor: first-order lag from command to RPM, current from RPM,
/// first-order ESC temperature.
#[derive(Debug, Clone)]
pub struct Motor {
    pub esc_index: u8,
    pub node_id: u8,
    pub rpm: f64,
    /// Command, fraction of full scale.
    pub command: f64,
    pub max_rpm: f64,
    pub cap_rpm: Option<f64>,
    pub silent: bool,
    pub noise: f64,
    /// Drawn from the pack, A.
    pub current_a: f64,
    /// ESC temperature, K.
    pub temperature_k: f64,
    /// Thermal-runaway heat, W.
    pub extra_heat_w: f64,
    pub stalled: bool,
    pub wrong: WrongTelemetry,
    pub stuck: bool,
    /// Reports its temperature (else NaN, as an ESC without a sensor).
    sensor: bool,
    /// The last Status sent: what a stuck ESC keeps sending.
    last: Option<EscStatus>,
    rng: Pcg64Mcg,
}

impl Motor {
    pub fn new(esc_index: u8, node_id: u8, max_rpm: f64, p: &EscSimParams) -> Self {
        Motor {
            esc_index,
            node_id,
            rpm: 0.0,
            command: 0.0,
            max_rpm,
            cap_rpm: None,
            silent: false,
            noise: p.rpm_noise,
            current_a: 0.0,
            temperature_k: p.ambient_k,
            extra_heat_w: 0.0,
            stalled: false,
            wrong: WrongTelemetry::TRUE,
            stuck: false,
            sensor: p.temperature_sensor,
            last: None,
            rng: Pcg64Mcg::seed_from_u64(p.seed ^ (u64::from(esc_index) << 32)),
        }
    }

    pub fn apply(&mut self, f: EscFault) {
        match f {
            EscFault::Silent => self.silent = true,
            EscFault::MaxRpm(r) => self.cap_rpm = Some(r),
            EscFault::Noise(s) => self.noise = s,
            EscFault::Healthy => {
                self.silent = false;
                self.cap_rpm = None;
            }
            EscFault::Thermal(w) => self.extra_heat_w = w,
            EscFault::Stall(on) => self.stalled = on,
            EscFault::Wrong(w) => self.wrong = w,
            EscFault::Stuck(on) => self.stuck = on,
        }
    }

    /// Advances the motor, its current and its temperature by `dt_s`. A silent ESC is dead:
    /// its motor winds down and draws nothing.
    pub fn step(&mut self, dt_s: f64, p: &EscSimParams) {
        let dt_s = dt_s.max(0.0);
        let cmd = self.command.clamp(0.0, 1.0);
        let target = if self.silent || self.stalled {
            0.0
        } else {
            let t = cmd * self.max_rpm;
            self.cap_rpm.map_or(t, |c| t.min(c))
        };
        let alpha = 1.0 - (-dt_s / p.time_constant_s).exp();
        self.rpm += alpha * (target - self.rpm);
        self.current_a = if self.silent {
            0.0
        } else if self.stalled {
            p.idle_current_a + p.stall_current_a * cmd
        } else {
            p.idle_current_a + p.full_current_a * (self.rpm / self.max_rpm).clamp(0.0, 1.0).powi(3)
        };
        // Exact for a loss held over the step, so stable at any dt (lockstep or a late wake-up).
        let loss = p.loss_resistance_ohm * self.current_a * self.current_a + self.extra_heat_w;
        let t_inf = p.ambient_k + loss * p.thermal_resistance_k_per_w;
        let decay = (-dt_s / (p.thermal_resistance_k_per_w * p.thermal_capacitance_j_per_k)).exp();
        self.temperature_k = t_inf + (self.temperature_k - t_inf) * decay;
    }

    /// The ESC Status it reports now, at pack voltage `voltage`: the truth, noisy, then as
    /// a wrong or stuck ESC tells it.
    pub fn status(&mut self, voltage: f64) -> EscStatus {
        if self.stuck
            && let Some(s) = self.last
        {
            return s;
        }
        let noise = if self.noise > 0.0 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            self.noise * n
        } else {
            0.0
        };
        let w = self.wrong;
        let s = EscStatus {
            error_count: 0,
            voltage: voltage as f32,
            current: (self.current_a * w.current_scale + w.current_bias) as f32,
            temperature: if self.sensor { self.temperature_k as f32 } else { f32::NAN },
            rpm: ((self.rpm + noise) * w.rpm_scale + w.rpm_bias).round().clamp(0.0, 131_071.0) as i32,
            power_rating_pct: (self.command.clamp(0.0, 1.0) * 100.0).round() as u8,
            esc_index: self.esc_index,
        };
        self.last = Some(s);
        s
    }
}

/// The pack's terminal voltage when its ESCs draw `currents`, A.
pub fn pack_voltage(p: &EscSimParams, currents: impl Iterator<Item = f64>) -> f64 {
    (p.pack_voltage_v - p.pack_resistance_ohm * currents.sum::<f64>()).max(0.0)
}

/// A rotor fault of the scenario timeline or `bench inject`, as an ESC fault: η = 0 stops
/// responding, η = 1 heals, anything between caps the RPM where the rotor's curve gives η of
/// its full-command thrust.
pub fn rotor_fault(efficiency: f64, rpm_to_thrust: &Curve, max_rpm: f64) -> EscFault {
    if efficiency <= 0.0 {
        EscFault::Silent
    } else if efficiency >= 1.0 {
        EscFault::Healthy
    } else {
        EscFault::MaxRpm(rpm_to_thrust.inverse(efficiency * rpm_to_thrust.eval(max_rpm)))
    }
}
