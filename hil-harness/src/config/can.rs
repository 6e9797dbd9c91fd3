//! The scenario's `[can]` table: HIL over DroneCAN. The bridge, the virtual ESCs and the
//! plant all read the same table, so the rotor ↔ ESC map and the curves agree.

use std::net::Ipv4Addr;

use serde::Deserialize;

pub use super::cyphal::{CyphalConfig, DriveSubjects, MAX_SUBJECT_ID, Protocol};
use super::cyphal::{CyphalToml, DriveSubjectsToml};

use crate::MAX_ROTORS;
use crate::config::Exactly;
use crate::config::airframe::Airframe;
use crate::config::ranges::{self, Checks, MAX_CURVE_POINTS, Range};

/// A piecewise-linear curve through `(x, y)` points, x strictly increasing, y not
/// decreasing. Outside the points it holds the end values.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(try_from = "Vec<Exactly<f64, 2>>")]
pub struct Curve(Vec<[f64; 2]>);

/// Each point exactly `[x, y]`: serde's own pairs dropped a third number silently.
impl TryFrom<Vec<Exactly<f64, 2>>> for Curve {
    type Error = String;
    fn try_from(points: Vec<Exactly<f64, 2>>) -> Result<Self, String> {
        Curve::try_from(points.into_iter().map(|Exactly(p)| p).collect::<Vec<_>>())
    }
}

impl TryFrom<Vec<[f64; 2]>> for Curve {
    type Error = String;
    fn try_from(points: Vec<[f64; 2]>) -> Result<Self, String> {
        if !(2..=MAX_CURVE_POINTS).contains(&points.len()) {
            return Err(format!("a curve needs 2 to {MAX_CURVE_POINTS} [x, y] points, got {}", points.len()));
        }
        for (i, p) in points.iter().enumerate() {
            if !(p[0].is_finite() && p[1].is_finite()) {
                return Err(format!("point {i} {p:?} is not finite"));
            }
            if i > 0 && !(p[0] > points[i - 1][0] && p[1] >= points[i - 1][1]) {
                return Err(format!(
                    "point {i} {p:?}: x must increase and y must not decrease (previous {:?})",
                    points[i - 1]
                ));
            }
        }
        Ok(Curve(points))
    }
}

impl Curve {
    pub fn points(&self) -> &[[f64; 2]] {
        &self.0
    }

    /// y(x); NaN gives the first y.
    pub fn eval(&self, x: f64) -> f64 {
        interp(&self.0, x, 0, 1)
    }

    /// The smallest x with y(x) = y (the curve's inverse, clamped to its range).
    pub fn inverse(&self, y: f64) -> f64 {
        interp(&self.0, y, 1, 0)
    }

    /// Sampled from a function at `n` x values evenly spaced over [0, x_max].
    pub fn sampled(x_max: f64, n: usize, f: impl Fn(f64) -> f64) -> Curve {
        Curve(
            (0..n)
                .map(|j| {
                    let x = x_max * j as f64 / (n - 1) as f64;
                    [x, f(x)]
                })
                .collect(),
        )
    }
}

fn interp(p: &[[f64; 2]], v: f64, from: usize, to: usize) -> f64 {
    if v.is_nan() || v <= p[0][from] {
        return p[0][to];
    }
    for w in p.windows(2) {
        let (a, b) = (w[0], w[1]);
        if v <= b[from] {
            let span = b[from] - a[from];
            if span <= 0.0 {
                return a[to];
            }
            return a[to] + (b[to] - a[to]) * (v - a[from]) / span;
        }
    }
    p[p.len() - 1][to]
}

fn d_bridge_node() -> u8 {
    100
}
fn d_esc_node_base() -> u8 {
    20
}
fn d_command_rate() -> f64 {
    400.0
}
fn d_node_timeout() -> f64 {
    3.0
}
fn d_status_timeout() -> f64 {
    0.1
}
fn d_telemetry_timeout() -> f64 {
    0.25
}
fn d_command_timeout() -> f64 {
    0.5
}
fn d_zero_hold() -> f64 {
    0.5
}
fn d_max_command() -> f64 {
    1.0
}
fn d_ramp() -> f64 {
    20.0
}
fn d_spinup() -> f64 {
    1.0
}
fn d_max_rpm() -> f64 {
    10_000.0
}
fn d_ready_timeout() -> f64 {
    10.0
}
fn d_on() -> bool {
    true
}
/// AM32 arms after about 1 s of zero input in its own time; 1.5 s leaves it room.
fn d_arm_hold() -> f64 {
    1.5
}

/// `[can.esc_sim]`: the virtual ESCs' motor, electrical and thermal model. The defaults are a
/// 10" prop on a ~920 KV motor and a 4S pack: about 18 A per motor at full RPM.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EscSimParams {
    /// First-order motor lag from command to RPM, s.
    pub time_constant_s: f64,
    /// Status rate per ESC in real time, Hz (in lockstep each RawCommand gets one Status).
    pub status_rate_hz: f64,
    /// 1σ noise on the reported RPM of every ESC.
    pub rpm_noise: f64,
    /// Seed of the noise.
    pub seed: u64,
    /// Current of a spinning-free ESC and motor, A.
    pub idle_current_a: f64,
    /// Current above idle at max RPM, A: I = idle + full · (rpm / max_rpm)³ (prop power ∝ n³).
    pub full_current_a: f64,
    /// Current of a stalled motor at full command, A (∝ the command).
    pub stall_current_a: f64,
    /// Open-circuit pack voltage, V; every ESC of one esc-sim shares the pack.
    pub pack_voltage_v: f64,
    /// Pack internal resistance, Ω: V = pack_voltage − R · ΣI.
    pub pack_resistance_ohm: f64,
    /// ESC + winding loss resistance, Ω: P_loss = R · I².
    pub loss_resistance_ohm: f64,
    /// Thermal resistance to ambient, K/W.
    pub thermal_resistance_k_per_w: f64,
    /// Thermal capacitance, J/K: dT/dt = (P_loss − (T − T_amb)/R_th) / C_th.
    pub thermal_capacitance_j_per_k: f64,
    /// Ambient (and start) temperature, K.
    pub ambient_k: f64,
    /// false: temperature is sent as NaN, as by an ESC without a sensor (old Sapog).
    pub temperature_sensor: bool,
}

impl Default for EscSimParams {
    fn default() -> Self {
        EscSimParams {
            time_constant_s: 0.02,
            status_rate_hz: 200.0,
            rpm_noise: 0.0,
            seed: 1,
            idle_current_a: 0.5,
            full_current_a: 18.0,
            stall_current_a: 30.0,
            pack_voltage_v: 16.0,
            pack_resistance_ohm: 0.02,
            loss_resistance_ohm: 0.03,
            thermal_resistance_k_per_w: 2.0,
            thermal_capacitance_j_per_k: 20.0,
            ambient_k: 298.15,
            temperature_sensor: true,
        }
    }
}

impl EscSimParams {
    /// Each value with its range (`config::ranges`).
    fn ranges(&self) -> [(&'static str, f64, Range); 12] {
        [
            ("time_constant_s", self.time_constant_s, ranges::MOTOR_TIME_CONSTANT_S),
            ("status_rate_hz", self.status_rate_hz, ranges::STATUS_RATE_HZ),
            ("rpm_noise", self.rpm_noise, ranges::RPM_NOISE),
            ("idle_current_a", self.idle_current_a, ranges::CURRENT_A),
            ("full_current_a", self.full_current_a, ranges::CURRENT_A),
            ("stall_current_a", self.stall_current_a, ranges::CURRENT_A),
            ("pack_voltage_v", self.pack_voltage_v, ranges::PACK_VOLTAGE_V),
            ("pack_resistance_ohm", self.pack_resistance_ohm, ranges::RESISTANCE_OHM),
            ("loss_resistance_ohm", self.loss_resistance_ohm, ranges::RESISTANCE_OHM),
            ("thermal_resistance_k_per_w", self.thermal_resistance_k_per_w, ranges::THERMAL_RESISTANCE),
            ("thermal_capacitance_j_per_k", self.thermal_capacitance_j_per_k, ranges::THERMAL_CAPACITANCE),
            ("ambient_k", self.ambient_k, ranges::AMBIENT_K),
        ]
    }

    /// The checks of a `[can.esc_sim]` table (or esc-sim's flags): the first bad field and why.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        for (f, v, r) in self.ranges() {
            r.check(v).map_err(|m| (f, m))?;
        }
        Ok(())
    }

    /// The odd values of a valid table, as (field, warning).
    fn warnings(&self) -> impl Iterator<Item = (&'static str, String)> {
        self.ranges().into_iter().filter_map(|(f, v, r)| r.check(v).ok().flatten().map(|w| (f, w)))
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct MotorToml {
    esc_index: u8,
    node_id: Option<u8>,
    unique_id: Option<UniqueId>,
    /// Cyphal: this drive's subjects, over the plan of `[can.cyphal] drive_subject_base`.
    feedback_subject: Option<u16>,
    status_subject: Option<u16>,
    power_subject: Option<u16>,
    dynamics_subject: Option<u16>,
    thrust_to_command: Option<Curve>,
    rpm_to_thrust: Option<Curve>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct CanToml {
    iface: String,
    #[serde(default)]
    protocol: Protocol,
    #[serde(default)]
    cyphal: Option<CyphalToml>,
    #[serde(default)]
    esc_sim: Option<EscSimParams>,
    #[serde(default = "d_bridge_node")]
    bridge_node_id: u8,
    #[serde(default = "d_esc_node_base")]
    esc_node_id_base: u8,
    #[serde(default = "d_command_rate")]
    command_rate_hz: f64,
    #[serde(default = "d_node_timeout")]
    node_timeout_s: f64,
    #[serde(default = "d_status_timeout")]
    status_timeout_s: f64,
    #[serde(default = "d_telemetry_timeout")]
    telemetry_timeout_s: f64,
    #[serde(default = "d_command_timeout")]
    command_timeout_s: f64,
    #[serde(default = "d_zero_hold")]
    zero_hold_s: f64,
    #[serde(default = "d_max_command")]
    max_command: f64,
    #[serde(default = "d_ramp")]
    ramp_per_s: f64,
    #[serde(default = "d_spinup")]
    spinup_s: f64,
    #[serde(default = "d_max_rpm")]
    max_rpm: f64,
    #[serde(default = "d_ready_timeout")]
    ready_timeout_s: f64,
    #[serde(default = "d_on")]
    arming_status: bool,
    #[serde(default = "d_on")]
    safety_state: bool,
    #[serde(default = "d_arm_hold")]
    arm_hold_s: f64,
    #[serde(default = "d_on")]
    dna: bool,
    #[serde(default)]
    command: CommandMode,
    #[serde(default)]
    rpm_time_constant_s: Option<f64>,
    #[serde(default)]
    motor: Vec<MotorToml>,
}

/// What the bench commands: a fraction of full scale (`RawCommand`, what most ESCs take), or
/// a speed (`RPMCommand`, for ESCs that close the speed loop themselves).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum CommandMode {
    #[default]
    Raw,
    Rpm,
}

/// A DroneCAN node's 16-byte unique ID, written as 32 hex digits (as `bench can nodes`
/// shows it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct UniqueId(pub [u8; 16]);

impl UniqueId {
    pub fn parse(s: &str) -> Option<Self> {
        if s.len() != 32 || !s.is_ascii() {
            return None;
        }
        let mut out = [0u8; 16];
        for (i, b) in out.iter_mut().enumerate() {
            *b = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
        }
        Some(Self(out))
    }
}

impl std::fmt::Display for UniqueId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.iter().try_for_each(|b| write!(f, "{b:02x}"))
    }
}

impl<'de> Deserialize<'de> for UniqueId {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::parse(&s).ok_or_else(|| {
            serde::de::Error::custom(format!("{s:?} is not 32 hex digits (a unique ID as `bench can nodes` shows it)"))
        })
    }
}

/// One rotor's ESC.
#[derive(Debug, Clone, PartialEq)]
pub struct CanMotor {
    /// Index into RawCommand.cmd and ESC Status.esc_index.
    pub esc_index: u8,
    /// The node that sends this ESC's NodeStatus and Status (esc-sim's node ID; with DNA the
    /// ESC may have another: ESCs are found by `esc_index`).
    pub node_id: u8,
    /// `node_id` was given in the table: a Status with this index from another node is not
    /// this ESC.
    pub node_pinned: bool,
    /// `unique_id` was given: only the node with this unique ID (GetNodeInfo) is this ESC,
    /// whatever node ID an allocator gave it.
    pub unique_id: Option<UniqueId>,
    /// Cyphal: the drive's feedback, status, power and dynamics subjects (planned for
    /// DroneCAN too, unused there).
    pub subjects: DriveSubjects,
    /// Thrust (N) → command (fraction of full scale, 0..1).
    pub thrust_to_command: Curve,
    /// Measured RPM → thrust (N).
    pub rpm_to_thrust: Curve,
}

/// The resolved `[can]` table; `motors[i]` drives rotor i + 1.
#[derive(Debug, Clone, PartialEq)]
pub struct CanConfig {
    pub iface: String,
    /// DroneCAN or Cyphal/UDRAL.
    pub protocol: Protocol,
    /// `[can.cyphal]` (its defaults with DroneCAN, unused there).
    pub cyphal: CyphalConfig,
    /// `Some`: `bench run` starts `bench esc-sim` with these parameters (virtual ESCs).
    pub esc_sim: Option<EscSimParams>,
    pub bridge_node_id: u8,
    pub command_rate_hz: f64,
    pub node_timeout_s: f64,
    pub status_timeout_s: f64,
    pub telemetry_timeout_s: f64,
    pub command_timeout_s: f64,
    pub zero_hold_s: f64,
    pub max_command: f64,
    pub ramp_per_s: f64,
    pub spinup_s: f64,
    pub max_rpm: f64,
    pub ready_timeout_s: f64,
    /// Broadcast `uavcan.equipment.safety.ArmingStatus` (AM32's `REQUIRE_ARMING`).
    pub arming_status: bool,
    /// Broadcast `ardupilot.indication.SafetyState` (AP_Periph with a safety switch).
    pub safety_state: bool,
    /// Armed at zero throttle this long before the first command (ESCs that arm only then).
    pub arm_hold_s: f64,
    /// Allocate node IDs to ESCs that ask (dynamic node ID allocation).
    pub dna: bool,
    /// `command = "raw"` or `"rpm"`.
    pub command: CommandMode,
    /// The motors' RPM time constant, s: real-time HIL carries an RPM forward with it between
    /// two Status messages. Default: `[can.esc_sim]`'s, else 0.05.
    pub rpm_time_constant_s: f64,
    pub motors: Vec<CanMotor>,
}

/// Largest RawCommand index (RawCommand carries at most 20 commands, ESC Status 5 bits).
pub const MAX_ESC_INDEX: u8 = 19;

/// A `[can]` error: the field (`can.` included) and why.
type CanFieldError = (String, String);

fn bad<T>(field: &str, message: String) -> Result<T, CanFieldError> {
    Err((format!("can.{field}"), message))
}

fn node_ok(v: u8) -> bool {
    (1..=127).contains(&v)
}

// ---- the SITL bus `mcast:N[:IFACE]`, as a `[can] iface` and every `--iface` name it ----

/// The interface of `mcast:N`.
pub const DEFAULT_IFACE: &str = "lo";

/// Where `mcast:N[:IFACE]` points.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct McastUri {
    pub bus: u8,
    pub iface: Iface,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Iface {
    Name(String),
    Addr(Ipv4Addr),
}

impl McastUri {
    pub fn group(&self) -> Ipv4Addr {
        Ipv4Addr::new(239, 65, 82, self.bus)
    }
}

/// Whether `iface` names the SITL bus rather than a SocketCAN interface.
pub fn is_mcast(iface: &str) -> bool {
    iface.starts_with("mcast:")
}

/// Parses `mcast:N` or `mcast:N:IFACE` (N one digit, IFACE an interface name or an IPv4
/// address); the error says what is wrong, without the URI (the caller names it).
pub fn parse_uri(uri: &str) -> Result<McastUri, String> {
    let rest = uri.strip_prefix("mcast:").ok_or("it does not start with mcast:")?;
    let (bus, iface) = match rest.split_once(':') {
        Some((b, i)) => (b, Some(i)),
        None => (rest, None),
    };
    let bus = match bus.as_bytes() {
        [d @ b'0'..=b'9'] => d - b'0',
        [] => return Err("no bus number (mcast:0 .. mcast:9)".into()),
        _ => return Err(format!("bus `{bus}` is not one of 0..=9")),
    };
    let iface = match iface {
        None => Iface::Name(DEFAULT_IFACE.into()),
        Some("") => return Err("empty interface after the second colon".into()),
        Some(i) => match i.parse::<Ipv4Addr>() {
            Ok(a) if a.is_unspecified() || a.is_multicast() || a.is_broadcast() => {
                return Err(format!("{a} is not an interface's address"));
            }
            Ok(a) => Iface::Addr(a),
            Err(_) if i.len() >= 16 || i.contains(['/', ':']) => return Err(format!("`{i}` is not an interface name")),
            Err(_) => Iface::Name(i.into()),
        },
    };
    Ok(McastUri { bus, iface })
}

impl CanToml {
    /// Resolves defaults against the airframe; errors are (field, message), odd values go to
    /// `checks`.
    pub(crate) fn resolve(self, airframe: &Airframe, checks: &mut Checks) -> Result<CanConfig, CanFieldError> {
        self.check_link()?;
        for (f, w) in self.esc_sim.iter().flat_map(EscSimParams::warnings) {
            checks.warn(&format!("can.esc_sim.{f}"), w);
        }
        if self.protocol != Protocol::Cyphal && self.cyphal.is_some() {
            return bad("cyphal", "[can.cyphal] is for protocol = \"cyphal\"".into());
        }
        let cyphal = self.cyphal.unwrap_or_default().resolve()?;
        let motors = self.resolve_motors(airframe, &cyphal)?;
        debug_assert!(motors.len() <= MAX_ROTORS);
        Ok(CanConfig {
            iface: self.iface,
            protocol: self.protocol,
            cyphal,
            esc_sim: self.esc_sim,
            bridge_node_id: self.bridge_node_id,
            command_rate_hz: self.command_rate_hz,
            node_timeout_s: self.node_timeout_s,
            status_timeout_s: self.status_timeout_s,
            telemetry_timeout_s: self.telemetry_timeout_s,
            command_timeout_s: self.command_timeout_s,
            zero_hold_s: self.zero_hold_s,
            max_command: self.max_command,
            ramp_per_s: self.ramp_per_s,
            spinup_s: self.spinup_s,
            max_rpm: self.max_rpm,
            ready_timeout_s: self.ready_timeout_s,
            arming_status: self.arming_status,
            safety_state: self.safety_state,
            arm_hold_s: self.arm_hold_s,
            dna: self.dna,
            command: self.command,
            rpm_time_constant_s: self.rpm_time_constant_s.or(self.esc_sim.map(|p| p.time_constant_s)).unwrap_or(0.05),
            motors,
        })
    }

    /// The interface, the rates and timeouts, the command limits and `[can.esc_sim]`.
    fn check_link(&self) -> Result<(), CanFieldError> {
        if is_mcast(&self.iface) {
            // Whether its interface exists is checked where the bus opens (`bench run` does it
            // before any role starts).
            if let Err(why) = parse_uri(&self.iface) {
                return bad("iface", format!("`{}` is not a SITL bus mcast:N[:IFACE]: {why}", self.iface));
            }
        } else if !(!self.iface.is_empty()
            && self.iface.len() < 16
            && self.iface.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-'))
        {
            return bad("iface", format!("`{}` is not an interface name (1–15 letters, digits, _ or -)", self.iface));
        }
        for (f, v, r) in [
            ("command_rate_hz", self.command_rate_hz, ranges::STATUS_RATE_HZ),
            ("node_timeout_s", self.node_timeout_s, ranges::TIMEOUT_S),
            ("status_timeout_s", self.status_timeout_s, ranges::TIMEOUT_S),
            ("telemetry_timeout_s", self.telemetry_timeout_s, ranges::TIMEOUT_S),
            ("command_timeout_s", self.command_timeout_s, ranges::TIMEOUT_S),
            ("ramp_per_s", self.ramp_per_s, ranges::RAMP_PER_S),
            ("ready_timeout_s", self.ready_timeout_s, ranges::TIMEOUT_S),
        ] {
            r.check(v).or_else(|m| bad(f, m))?;
        }
        if !(self.max_rpm.is_finite() && self.max_rpm > 0.0) {
            return bad("max_rpm", format!("must be finite and > 0, got {}", self.max_rpm));
        }
        if !(1.0..=2000.0).contains(&self.command_rate_hz) {
            return bad("command_rate_hz", format!("{} outside 1..=2000", self.command_rate_hz));
        }
        // The orchestrator gives a role 5 s after SIGTERM before it kills it.
        if !(0.0..=4.0).contains(&self.zero_hold_s) {
            return bad("zero_hold_s", format!("{} outside [0, 4] s", self.zero_hold_s));
        }
        if let Some(t) = self.rpm_time_constant_s
            && !(t > 0.0 && t <= 2.0)
        {
            return bad("rpm_time_constant_s", format!("{t} outside (0, 2] s"));
        }
        if !(0.0..=10.0).contains(&self.arm_hold_s) {
            return bad("arm_hold_s", format!("{} outside [0, 10] s", self.arm_hold_s));
        }
        if !(0.0..=30.0).contains(&self.spinup_s) {
            return bad("spinup_s", format!("{} outside [0, 30] s", self.spinup_s));
        }
        // ESC Status carries RPM as int18.
        if self.max_rpm > 131_071.0 {
            return bad("max_rpm", format!("{} exceeds 131071, the largest RPM ESC Status carries", self.max_rpm));
        }
        if !(self.max_command > 0.0 && self.max_command <= 1.0) {
            return bad("max_command", format!("{} outside (0, 1]", self.max_command));
        }
        if let Some(p) = &self.esc_sim {
            p.validate().map_err(|(f, m)| (format!("can.esc_sim.{f}"), m))?;
        }
        Ok(())
    }

    /// One ESC per rotor: the `[[can.motor]]` tables (all or none) over the defaults, checked
    /// against the bridge's node id and each other.
    fn resolve_motors(&self, airframe: &Airframe, cyphal: &CyphalConfig) -> Result<Vec<CanMotor>, CanFieldError> {
        let n = airframe.n_rotors();
        if !self.motor.is_empty() && self.motor.len() != n {
            return bad(
                "motor",
                format!("{} [[can.motor]] tables for {n} rotors: give one per rotor or none", self.motor.len()),
            );
        }
        if !node_ok(self.bridge_node_id) {
            return bad("bridge_node_id", format!("{} outside 1..=127", self.bridge_node_id));
        }
        let mut motors = Vec::with_capacity(n);
        for i in 0..n {
            let m = self.rotor_esc(i, airframe.rotors[i].max_thrust_n, cyphal)?;
            self.check_motor(i, &m, &motors)?;
            if self.protocol == Protocol::Cyphal {
                check_subjects(i, &m, &motors, cyphal)?;
            }
            motors.push(m);
        }
        Ok(motors)
    }

    /// Rotor i's ESC: its `[[can.motor]]` table, else the i-th ESC from `esc_node_id_base`.
    fn rotor_esc(&self, i: usize, max_thrust_n: f64, cyphal: &CyphalConfig) -> Result<CanMotor, CanFieldError> {
        let k = max_thrust_n;
        let max_rpm = self.max_rpm;
        // Defaults: command ∝ RPM (what esc-sim does), thrust ∝ RPM².
        let default_rpm_to_thrust = Curve::sampled(max_rpm, 21, |r| k * (r / max_rpm).powi(2));
        let default_thrust_to_command =
            Curve(default_rpm_to_thrust.points().iter().map(|p| [p[1], p[0] / max_rpm]).collect::<Vec<_>>());
        let plan = |e: u8| DriveSubjects::planned(cyphal.drive_subject_base, e);
        Ok(match self.motor.get(i) {
            Some(m) => CanMotor {
                subjects: {
                    let given = DriveSubjectsToml {
                        feedback: m.feedback_subject,
                        status: m.status_subject,
                        power: m.power_subject,
                        dynamics: m.dynamics_subject,
                    };
                    if given.any() && self.protocol != Protocol::Cyphal {
                        return bad(&format!("motor[{i}]"), "the *_subject keys are for protocol = \"cyphal\"".into());
                    }
                    given.over(plan(m.esc_index)).or_else(|(what, e)| bad(&format!("motor[{i}].{what}_subject"), e))?
                },
                esc_index: m.esc_index,
                node_id: m.node_id.unwrap_or(self.esc_node_id_base.saturating_add(m.esc_index)),
                node_pinned: m.node_id.is_some(),
                unique_id: m.unique_id,
                thrust_to_command: m.thrust_to_command.clone().unwrap_or(default_thrust_to_command),
                rpm_to_thrust: m.rpm_to_thrust.clone().unwrap_or(default_rpm_to_thrust),
            },
            None => CanMotor {
                subjects: DriveSubjectsToml::default()
                    .over(plan(i as u8))
                    .or_else(|(_, e)| bad("cyphal.drive_subject_base", format!("rotor {}: {e}", i + 1)))?,
                esc_index: i as u8,
                node_id: self.esc_node_id_base.saturating_add(i as u8),
                node_pinned: false,
                unique_id: None,
                thrust_to_command: default_thrust_to_command,
                rpm_to_thrust: default_rpm_to_thrust,
            },
        })
    }

    /// Rotor i's ESC against the limits of the protocol and the ESCs before it.
    fn check_motor(&self, i: usize, m: &CanMotor, before: &[CanMotor]) -> Result<(), CanFieldError> {
        let f = |x: &str| format!("motor[{i}].{x}");
        if m.esc_index > MAX_ESC_INDEX {
            return bad(&f("esc_index"), format!("{} outside 0..={MAX_ESC_INDEX}", m.esc_index));
        }
        if !node_ok(m.node_id) || m.node_id == self.bridge_node_id {
            return bad(
                &f("node_id"),
                format!("{} must be in 1..=127 and differ from bridge_node_id {}", m.node_id, self.bridge_node_id),
            );
        }
        if before.iter().any(|o| o.esc_index == m.esc_index) {
            return bad(&f("esc_index"), format!("ESC index {} is used by two rotors", m.esc_index));
        }
        let c = m.thrust_to_command.points();
        if c[0][1] < 0.0 || c[c.len() - 1][1] > 1.0 {
            return bad(&f("thrust_to_command"), "commands must lie in [0, 1] (fraction of full scale)".into());
        }
        Ok(())
    }
}

/// Cyphal: rotor i's drive subjects in range and apart from the group's and every other drive's.
fn check_subjects(i: usize, m: &CanMotor, before: &[CanMotor], c: &CyphalConfig) -> Result<(), CanFieldError> {
    for (what, s) in m.subjects.all() {
        let field = format!("motor[{i}].{what}_subject");
        if s > MAX_SUBJECT_ID {
            return bad(&field, format!("{s} outside 0..={MAX_SUBJECT_ID}"));
        }
        if s == c.setpoint_subject || s == c.readiness_subject {
            return bad(&field, format!("{s} is the group's setpoint or readiness subject"));
        }
        let twice = m.subjects.all().iter().filter(|(_, o)| *o == s).count() > 1;
        if twice || before.iter().any(|o| o.subjects.all().iter().any(|(_, x)| *x == s)) {
            return bad(&field, format!("subject {s} is used twice (each drive publishes on subjects of its own)"));
        }
    }
    Ok(())
}

impl CanMotor {
    /// The RPM a command should give: through the rotor's curves (command → thrust → RPM).
    pub fn rpm_for_command(&self, command: f64) -> f64 {
        self.rpm_to_thrust.inverse(self.thrust_to_command.inverse(command))
    }
}

impl CanConfig {
    /// Thrust (N) of rotor `i` at a measured RPM, within [0, max].
    pub fn thrust_from_rpm(&self, i: usize, rpm: f64, max_thrust_n: f64) -> f64 {
        self.motors[i].rpm_to_thrust.eval(rpm.abs()).clamp(0.0, max_thrust_n)
    }

    /// Rotor index of an ESC index.
    pub fn rotor_of_esc(&self, esc_index: u8) -> Option<usize> {
        self.motors.iter().position(|m| m.esc_index == esc_index)
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn uris_parse_or_say_why() {
        let lo = parse_uri("mcast:0").expect("mcast:0");
        assert_eq!((lo.bus, lo.group()), (0, Ipv4Addr::new(239, 65, 82, 0)));
        assert_eq!(lo.iface, Iface::Name("lo".into()));
        assert_eq!(parse_uri("mcast:9:eth1").expect("name").iface, Iface::Name("eth1".into()));
        assert_eq!(parse_uri("mcast:3:127.0.0.1").expect("addr").iface, Iface::Addr(Ipv4Addr::LOCALHOST));
        for (bad, why) in [
            ("mcast:", "no bus"),
            ("mcast:12", "0..=9"),
            ("mcast:x", "0..=9"),
            ("mcast:-1", "0..=9"),
            ("mcast:0:", "empty"),
            ("mcast:0:0.0.0.0", "not an interface's address"),
            ("mcast:0:a/b", "not an interface name"),
            ("mcast:0:lo:1", "not an interface name"),
            ("can0", "mcast:"),
        ] {
            let e = parse_uri(bad).expect_err(bad);
            assert!(e.contains(why), "{bad}: {e}");
        }
    }
    use super::*;

    #[test]
    fn esc_sim_params_name_the_bad_field() {
        assert_eq!(EscSimParams::default().validate(), Ok(()));
        let p = EscSimParams { thermal_capacitance_j_per_k: 0.0, ..Default::default() };
        assert_eq!(p.validate().expect_err("C_th").0, "thermal_capacitance_j_per_k");
        let p = EscSimParams { pack_resistance_ohm: -0.1, ..Default::default() };
        assert_eq!(p.validate().expect_err("R").0, "pack_resistance_ohm");
        let e = toml::from_str::<EscSimParams>("pack_voltage = 16").expect_err("unknown field");
        assert!(e.to_string().contains("pack_voltage"), "{e}");
    }

    #[test]
    fn curves_interpolate_invert_and_clamp() {
        let c = Curve::try_from(vec![[0.0, 0.0], [1.0, 2.0], [3.0, 4.0]]).expect("valid");
        assert_eq!(c.eval(0.5), 1.0);
        assert_eq!(c.eval(2.0), 3.0);
        assert_eq!(c.eval(-1.0), 0.0);
        assert_eq!(c.eval(10.0), 4.0);
        assert_eq!(c.eval(f64::NAN), 0.0);
        assert_eq!(c.inverse(3.0), 2.0);
        assert_eq!(c.inverse(9.0), 3.0);
        assert!(Curve::try_from(vec![[0.0, 0.0]]).is_err());
        assert!(Curve::try_from(vec![[0.0, 1.0], [1.0, 0.5]]).expect_err("decreasing").contains("point 1"));
        assert!(Curve::try_from(vec![[0.0, 0.0], [0.0, 1.0]]).is_err());
        assert!(Curve::try_from(vec![[0.0, 0.0], [f64::NAN, 1.0]]).is_err());
    }
}
