//! The channels of a run, shared by the MCAP recording and the live Foxglove server so that
//! both carry the same topics, schemas and message bodies.
//!
//! - Bodies are JSON with a JSON Schema per channel. Enumerations travel as names (`"M2"`,
//!   `"STALE_ESTIMATE"`), units are in the schema's descriptions and in field names where a
//!   plain name would be ambiguous (`temperature_k`), and per-rotor arrays hold exactly the
//!   airframe's rotors.
//! - The publish clock (CLOCK_MONOTONIC) is the message's publish time, never part of the body,
//!   so two lockstep runs of one scenario give byte-identical bodies.
//! - Log time is the run's start (UTC, ns since the epoch, taken once) plus the simulated time
//!   of the sample; a fault's is its apply cycle's, so Foxglove shows it where it happened.

use hil_harness::wire::{
    DisturbanceEstimate, EscCommand, EscTelemetry, FaultCommand, HEADER_FINAL, HEADER_PREROLL, PLANT_CRASHED,
    PLANT_ESC_IN_LOOP, PLANT_LANDED, PlantSample, SafetyVerdict, SampleHeader, Topic, verdict_model_valid,
};
use hil_harness::{Airframe, MAX_ROTORS};
use serde::Serialize;
use serde_json::{Value, json};

use crate::wellknown::{self, Every, LogLine, Narrator};

mod names;
mod schemas;
use names::role_name;
pub use names::{MODE_NAMES, bridge_state_name, describe_fault, fault_name, mode_name, reason_name};
use schemas::{esc_command_schema, esc_telemetry_schema, estimate_schema, fault_schema, plant_schema, verdict_schema};

/// Schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";

/// Every channel of a run. The /esc ones carry messages only in runs with a `[can]` table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Channel {
    Plant,
    Estimate,
    Verdict,
    Fault,
    EscCommand,
    EscTelemetry,
    /// `foxglove.FrameTransform` world → body (ENU/FLU), from the plant pose.
    Tf,
    /// `foxglove.SceneUpdate`: the airframe, rotors sized and coloured by thrust.
    Scene,
    /// `foxglove.Log`: mode switches, faults, ESC and interlock events.
    Log,
}

impl Channel {
    pub const ALL: [Channel; 9] = [
        Channel::Plant,
        Channel::Estimate,
        Channel::Verdict,
        Channel::Fault,
        Channel::EscCommand,
        Channel::EscTelemetry,
        Channel::Tf,
        Channel::Scene,
        Channel::Log,
    ];

    pub const fn topic(self) -> &'static str {
        match self {
            Channel::Plant => "/plant",
            Channel::Estimate => "/estimate",
            Channel::Verdict => "/verdict",
            Channel::Fault => "/fault",
            Channel::EscCommand => "/esc/command",
            Channel::EscTelemetry => "/esc/telemetry",
            Channel::Tf => "/tf",
            Channel::Scene => "/scene",
            Channel::Log => "/log",
        }
    }

    pub const fn schema_name(self) -> &'static str {
        match self {
            Channel::Plant => "hil.PlantSample",
            Channel::Estimate => "hil.DisturbanceEstimate",
            Channel::Verdict => "hil.SafetyVerdict",
            Channel::Fault => "hil.FaultCommand",
            Channel::EscCommand => "hil.EscCommand",
            Channel::EscTelemetry => "hil.EscTelemetry",
            Channel::Tf => "foxglove.FrameTransform",
            Channel::Scene => "foxglove.SceneUpdate",
            Channel::Log => "foxglove.Log",
        }
    }

    /// The iceoryx2 service the channel's samples come from (none for the derived channels).
    pub const fn service(self) -> Option<&'static str> {
        match self {
            Channel::Plant => Some(PlantSample::SERVICE),
            Channel::Estimate => Some(DisturbanceEstimate::SERVICE),
            Channel::Verdict => Some(SafetyVerdict::SERVICE),
            Channel::Fault => Some(FaultCommand::SERVICE),
            Channel::EscCommand => Some(EscCommand::SERVICE),
            Channel::EscTelemetry => Some(EscTelemetry::SERVICE),
            Channel::Tf | Channel::Scene | Channel::Log => None,
        }
    }

    /// The JSON Schema of the channel's messages for an airframe with `n_rotors` rotors.
    pub fn schema(self, n_rotors: usize) -> Vec<u8> {
        let n = rotors(n_rotors);
        let s = match self {
            Channel::Plant => plant_schema(n),
            Channel::Estimate => estimate_schema(),
            Channel::Verdict => verdict_schema(),
            Channel::Fault => fault_schema(),
            Channel::EscCommand => esc_command_schema(n),
            Channel::EscTelemetry => esc_telemetry_schema(n),
            Channel::Tf => return wellknown::FRAME_TRANSFORM_SCHEMA.as_bytes().to_vec(),
            Channel::Scene => return wellknown::SCENE_UPDATE_SCHEMA.as_bytes().to_vec(),
            Channel::Log => return wellknown::LOG_SCHEMA.as_bytes().to_vec(),
        };
        s.to_string().into_bytes()
    }
}

/// What a recorder or server needs to announce one channel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    pub channel: Channel,
    pub topic: &'static str,
    pub schema_name: &'static str,
    pub schema_encoding: &'static str,
    pub schema: Vec<u8>,
    pub message_encoding: &'static str,
}

/// Every channel of a run of an airframe with `n_rotors` rotors, in [`Channel::ALL`] order.
pub fn channels(n_rotors: usize) -> Vec<ChannelInfo> {
    Channel::ALL
        .iter()
        .map(|&c| ChannelInfo {
            channel: c,
            topic: c.topic(),
            schema_name: c.schema_name(),
            schema_encoding: SCHEMA_ENCODING,
            schema: c.schema(n_rotors),
            message_encoding: MESSAGE_ENCODING,
        })
        .collect()
}

/// The run's time base: log time = `start_utc_ns` + simulated time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunClock {
    /// UTC at the start of the run, ns since the Unix epoch (taken once).
    pub start_utc_ns: u64,
    /// One plant cycle, ns.
    pub dt_ns: u64,
}

impl RunClock {
    /// A clock starting now.
    pub fn starting_now(dt_ns: u64) -> Self {
        RunClock { start_utc_ns: crate::time::utc_now_ns(), dt_ns }
    }

    /// Log time of simulated time `t_sim_ns`.
    pub const fn at(&self, t_sim_ns: u64) -> u64 {
        self.start_utc_ns.saturating_add(t_sim_ns)
    }
}

/// A sample that has a channel: its JSON body and its place on the run's time line.
pub trait Recordable: Topic {
    const CHANNEL: Channel;
    /// The message body as JSON text, per-rotor arrays trimmed to `n_rotors`.
    fn write_body(&self, n_rotors: usize, out: &mut Vec<u8>);
    /// Simulated time the sample belongs to, ns.
    fn sim_time_ns(&self, _dt_ns: u64) -> u64 {
        self.header().t_sim_ns
    }
}

/// The JSON body of `sample` (no publish clock in it), per-rotor arrays trimmed to `n_rotors`.
pub fn encode<T: Recordable>(sample: &T, n_rotors: usize) -> Vec<u8> {
    // A plant body is about 1 kB: one allocation, no regrowth copies.
    let mut out = Vec::with_capacity(1536);
    sample.write_body(n_rotors, &mut out);
    out
}

/// JSON of a body that serialises directly (no `Value` per message on the per-cycle
/// topics). Fields are declared in key order: the text equals a `Value`'s, whose map sorts.
fn write_json(body: &impl Serialize, out: &mut Vec<u8>) {
    serde_json::to_writer(out, body).expect("a body of numbers, bools and names serialises");
}

/// Log time of `sample`: run start + its simulated time (a fault: its apply cycle × dt).
pub fn log_time<T: Recordable>(sample: &T, clock: &RunClock) -> u64 {
    clock.at(sample.sim_time_ns(clock.dt_ns))
}

/// Per-rotor arrays hold this many entries: the airframe's rotors, at most [`MAX_ROTORS`].
fn rotors(n_rotors: usize) -> usize {
    n_rotors.min(MAX_ROTORS)
}

#[derive(Serialize)]
struct HeaderJson {
    cycle: u64,
    #[serde(rename = "final")]
    is_final: bool,
    preroll: bool,
    source: &'static str,
    t_sim_ns: u64,
}

fn header_json(h: &SampleHeader) -> HeaderJson {
    HeaderJson {
        cycle: h.cycle,
        is_final: h.flags & HEADER_FINAL != 0,
        preroll: h.flags & HEADER_PREROLL != 0,
        source: role_name(h.source),
        t_sim_ns: h.t_sim_ns,
    }
}

fn header(h: &SampleHeader) -> Value {
    serde_json::to_value(header_json(h)).expect("a header serialises")
}

#[derive(Serialize)]
struct PlantJson<'a> {
    attitude: &'a [f64; 4],
    body_rates: &'a [f64; 3],
    f_actual: &'a [f64],
    f_cmd: &'a [f64],
    header: HeaderJson,
    mode: &'static str,
    n_rotors: u32,
    position_ned: &'a [f64; 3],
    rates_meas: &'a [f64; 3],
    status: PlantStatusJson,
    u_cmd: &'a [f64; 4],
    velocity_ned: &'a [f64; 3],
    y_meas: &'a [f64; 4],
}

#[derive(Serialize)]
struct PlantStatusJson {
    crashed: bool,
    esc_in_loop: bool,
    landed: bool,
}

#[derive(Serialize)]
struct EstimateJson<'a> {
    d_hat: &'a [f64; 4],
    header: HeaderJson,
    measured_cycle: u64,
    p_dd: &'a [f64; 16],
    valid: bool,
}

#[derive(Serialize)]
struct VerdictJson<'a> {
    header: HeaderJson,
    mode: &'static str,
    model_valid: [bool; 3],
    reason: &'static str,
    rho: &'a [f64; 3],
    rho_max: &'a [f64; 3],
    s: &'a [f64; 3],
    s_lower: &'a [f64; 3],
    sigma: &'a [f64; 3],
}

/// Each telemetry field of the first `n` rotors (in [`EscTelemetry::fields`] order), `null`
/// where the ESC did not report it.
fn reported(t: &EscTelemetry, n: usize) -> [Vec<Option<f64>>; 4] {
    t.fields().map(|(_, v, mask)| (0..n).map(|i| EscTelemetry::reported(v, mask, i)).collect())
}

/// Why each `null` of [`reported`] is one: no Status yet (`field` "all"), or NaN in the
/// ESC's Status.
fn not_reported(t: &EscTelemetry, n: usize) -> Vec<serde_json::Value> {
    let mut out = Vec::new();
    for i in 0..n {
        if t.rpm_reported & (1 << i) == 0 {
            out.push(json!({"rotor": i + 1, "field": "all", "reason": NO_STATUS}));
            continue;
        }
        for (field, _, _) in t.fields().into_iter().filter(|f| f.2 & (1 << i) == 0) {
            out.push(json!({"rotor": i + 1, "field": field, "reason": NOT_MEASURED}));
        }
    }
    out
}

/// `not_reported` reasons.
pub const NO_STATUS: &str = "no Status from this ESC yet";
pub const NOT_MEASURED: &str = "NaN in the ESC's Status (not measured)";

fn bits(mask: u32, n: usize) -> Vec<bool> {
    (0..n).map(|i| mask & (1 << i) != 0).collect()
}

fn plant_json<'a>(s: &'a PlantSample, n_rotors: usize) -> PlantJson<'a> {
    let n = rotors(n_rotors);
    PlantJson {
        attitude: &s.attitude,
        body_rates: &s.body_rates,
        f_actual: &s.f_actual[..n],
        f_cmd: &s.f_cmd[..n],
        header: header_json(&s.header),
        mode: mode_name(s.mode),
        n_rotors: s.n_rotors,
        position_ned: &s.position_ned,
        rates_meas: &s.rates_meas,
        status: PlantStatusJson {
            crashed: s.status & PLANT_CRASHED != 0,
            esc_in_loop: s.status & PLANT_ESC_IN_LOOP != 0,
            landed: s.status & PLANT_LANDED != 0,
        },
        u_cmd: &s.u_cmd,
        velocity_ned: &s.velocity_ned,
        y_meas: &s.y_meas,
    }
}

impl Recordable for PlantSample {
    const CHANNEL: Channel = Channel::Plant;
    fn write_body(&self, n_rotors: usize, out: &mut Vec<u8>) {
        write_json(&plant_json(self, n_rotors), out);
    }
}

fn estimate_json<'a>(s: &'a DisturbanceEstimate) -> EstimateJson<'a> {
    EstimateJson {
        d_hat: &s.d_hat,
        header: header_json(&s.header),
        measured_cycle: s.measured_cycle,
        p_dd: &s.p_dd,
        valid: s.valid != 0,
    }
}

impl Recordable for DisturbanceEstimate {
    const CHANNEL: Channel = Channel::Estimate;
    fn write_body(&self, _: usize, out: &mut Vec<u8>) {
        write_json(&estimate_json(self), out);
    }
}

fn verdict_json<'a>(s: &'a SafetyVerdict) -> VerdictJson<'a> {
    VerdictJson {
        header: header_json(&s.header),
        mode: mode_name(s.mode),
        model_valid: std::array::from_fn(|i| s.valid & verdict_model_valid(i) != 0),
        reason: reason_name(s.reason),
        rho: &s.rho,
        rho_max: &s.rho_max,
        s: &s.s,
        s_lower: &s.s_lower,
        sigma: &s.sigma,
    }
}

impl Recordable for SafetyVerdict {
    const CHANNEL: Channel = Channel::Verdict;
    fn write_body(&self, _: usize, out: &mut Vec<u8>) {
        write_json(&verdict_json(self), out);
    }
}

impl Recordable for FaultCommand {
    const CHANNEL: Channel = Channel::Fault;
    fn write_body(&self, _: usize, out: &mut Vec<u8>) {
        write_json(
            &json!({
                "header": header(&self.header),
                "kind": fault_name(self.kind),
                "index": self.index,
                "values": self.values,
                "text": describe_fault(self),
            }),
            out,
        );
    }
    /// A fault belongs to the cycle it applies at; its `t_sim_ns` is not stamped.
    fn sim_time_ns(&self, dt_ns: u64) -> u64 {
        self.header.cycle.saturating_mul(dt_ns)
    }
}

impl Recordable for EscCommand {
    const CHANNEL: Channel = Channel::EscCommand;
    fn write_body(&self, n_rotors: usize, out: &mut Vec<u8>) {
        let n = rotors(n_rotors);
        write_json(
            &json!({
                "header": header(&self.header),
                "throttle": &self.throttle[..n],
                "thrust_n": &self.thrust_n[..n],
                "seq": self.seq,
                "armed": self.armed != 0,
                "n_rotors": self.n_rotors,
            }),
            out,
        );
    }
}

impl Recordable for EscTelemetry {
    const CHANNEL: Channel = Channel::EscTelemetry;
    fn write_body(&self, n_rotors: usize, out: &mut Vec<u8>) {
        let n = rotors(n_rotors);
        let [rpm, voltage, current, temperature] = reported(self, n);
        write_json(
            &json!({
                "header": header(&self.header),
                "rpm": rpm,
                "voltage_v": voltage,
                "current_a": current,
                "temperature_k": temperature,
                "not_reported": not_reported(self, n),
                "error_count": &self.error_count[..n],
                "command_seq": self.command_seq,
                "online": bits(self.online, n),
                "fresh": bits(self.fresh, n),
                "bridge_state": bridge_state_name(self.bridge_state),
                "n_rotors": self.n_rotors,
            }),
            out,
        );
    }
}

/// One message of a channel, ready to write to MCAP or send to a Foxglove client.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Message {
    pub channel: Channel,
    pub log_time_ns: u64,
    /// CLOCK_MONOTONIC at publish of the sample it comes from, ns (0 outside a bench run).
    pub publish_time_ns: u64,
    pub data: Vec<u8>,
}

/// Turns the run's samples into the messages of every channel: the sample's own, and the
/// well-known ones drawn from it (/tf at 100 Hz and /scene at ~30 Hz of simulated time from
/// each plant sample, /log lines from the [`Narrator`]). The recorder and the live server
/// each feed one, so both carry the same messages.
#[derive(Debug, Clone)]
pub struct RunStream {
    clock: RunClock,
    airframe: Airframe,
    narrator: Narrator,
    tf: Every,
    scene: Every,
    lines: Vec<LogLine>,
}

impl RunStream {
    pub fn new(airframe: &Airframe, clock: RunClock) -> Self {
        RunStream {
            clock,
            airframe: airframe.clone(),
            narrator: Narrator::new(airframe.n_rotors(), clock.dt_ns),
            tf: Every::new(wellknown::TF_PERIOD_NS),
            scene: Every::new(wellknown::SCENE_PERIOD_NS),
            lines: Vec::new(),
        }
    }

    pub fn clock(&self) -> RunClock {
        self.clock
    }

    pub fn n_rotors(&self) -> usize {
        self.airframe.n_rotors()
    }

    /// The sample's own message.
    fn own<T: Recordable>(&self, s: &T, out: &mut Vec<Message>) -> (u64, u64) {
        let (log_time_ns, publish_time_ns) = (log_time(s, &self.clock), s.header().t_pub_ns);
        out.push(Message { channel: T::CHANNEL, log_time_ns, publish_time_ns, data: encode(s, self.n_rotors()) });
        (log_time_ns, publish_time_ns)
    }

    fn derived(&self, channel: Channel, log_time_ns: u64, publish_time_ns: u64, v: &Value) -> Message {
        Message { channel, log_time_ns, publish_time_ns, data: v.to_string().into_bytes() }
    }

    fn flush_lines(&mut self, publish_time_ns: u64, out: &mut Vec<Message>) {
        for l in std::mem::take(&mut self.lines) {
            let t = self.clock.at(l.t_sim_ns);
            out.push(self.derived(Channel::Log, t, publish_time_ns, &wellknown::log(t, l.level, l.name, &l.message)));
        }
    }

    pub fn plant(&mut self, p: &PlantSample, out: &mut Vec<Message>) {
        let (t, pub_ns) = self.own(p, out);
        if self.tf.due(p.header.t_sim_ns) {
            out.push(self.derived(Channel::Tf, t, pub_ns, &wellknown::frame_transform(p, t)));
        }
        self.narrator.plant(p, &mut self.lines);
        if self.scene.due(p.header.t_sim_ns) {
            let v = wellknown::scene_update(p, &self.airframe, t, self.narrator.efficiency());
            out.push(self.derived(Channel::Scene, t, pub_ns, &v));
        }
        self.flush_lines(pub_ns, out);
    }

    pub fn estimate(&mut self, e: &DisturbanceEstimate, out: &mut Vec<Message>) {
        self.own(e, out);
    }

    pub fn verdict(&mut self, v: &SafetyVerdict, out: &mut Vec<Message>) {
        self.own(v, out);
    }

    /// A fault as published; its /log line follows when the plant reaches its cycle.
    pub fn fault(&mut self, f: &FaultCommand, out: &mut Vec<Message>) {
        self.own(f, out);
        self.narrator.fault(f);
    }

    pub fn esc_command(&mut self, c: &EscCommand, out: &mut Vec<Message>) {
        self.own(c, out);
    }

    pub fn esc_telemetry(&mut self, t: &EscTelemetry, out: &mut Vec<Message>) {
        let (_, pub_ns) = self.own(t, out);
        self.narrator.esc_telemetry(t, &mut self.lines);
        self.flush_lines(pub_ns, out);
    }
}

#[cfg(test)]
mod tests {
    use super::names::{BRIDGE_NAMES, FAULT_NAMES, REASON_NAMES};
    use super::*;
    use hil_harness::wire::{Mode, verdict_reason};

    /// Checks `v` against the subset of JSON Schema the channels use (type, enum, required,
    /// additionalProperties, items with min/maxItems); returns the first mismatch.
    fn check(schema: &Value, v: &Value, at: &str) -> Result<(), String> {
        if let Some(t) = schema.get("type") {
            let ok = |t: &str| match t {
                "object" => v.is_object(),
                "array" => v.is_array(),
                "number" => v.is_number(),
                "integer" => v.is_u64() || v.is_i64(),
                "boolean" => v.is_boolean(),
                "string" => v.is_string(),
                "null" => v.is_null(),
                _ => false,
            };
            let fits = match t {
                Value::String(s) => ok(s),
                Value::Array(a) => a.iter().filter_map(Value::as_str).any(ok),
                _ => false,
            };
            if !fits {
                return Err(format!("{at}: {v} is not {t}"));
            }
        }
        if let Some(e) = schema.get("enum").and_then(Value::as_array)
            && !e.contains(v)
        {
            return Err(format!("{at}: {v} not in {e:?}"));
        }
        if let Some(props) = schema.get("properties").and_then(Value::as_object) {
            let obj = v.as_object().ok_or(format!("{at}: not an object"))?;
            for r in schema["required"].as_array().into_iter().flatten().filter_map(Value::as_str) {
                if !obj.contains_key(r) {
                    return Err(format!("{at}: `{r}` missing"));
                }
            }
            for (k, x) in obj {
                match props.get(k) {
                    Some(s) => check(s, x, &format!("{at}.{k}"))?,
                    None if schema["additionalProperties"] == false => return Err(format!("{at}: `{k}` unexpected")),
                    None => {}
                }
            }
        }
        if let Some(items) = schema.get("items") {
            let a = v.as_array().ok_or(format!("{at}: not an array"))?;
            let len = a.len() as u64;
            if schema.get("minItems").and_then(Value::as_u64).is_some_and(|m| len < m)
                || schema.get("maxItems").and_then(Value::as_u64).is_some_and(|m| len > m)
            {
                return Err(format!("{at}: {len} items"));
            }
            for (i, x) in a.iter().enumerate() {
                check(items, x, &format!("{at}[{i}]"))?;
            }
        }
        Ok(())
    }

    fn conforms<T: Recordable>(s: &T, n: usize) {
        let schema: Value = serde_json::from_slice(&T::CHANNEL.schema(n)).expect("schema is JSON");
        let body: Value = serde_json::from_slice(&encode(s, n)).expect("body is JSON");
        check(&schema, &body, T::CHANNEL.topic()).unwrap_or_else(|e| panic!("{e}\n{body}"));
    }

    #[test]
    fn every_body_matches_its_schema() {
        let mut p = PlantSample { n_rotors: 6, mode: Mode::M2.code(), status: PLANT_LANDED, ..Default::default() };
        p.f_actual[7] = f64::NAN; // past the airframe's rotors: trimmed away
        p.y_meas[0] = f64::NAN; // carried as null
        conforms(&p, 6);
        let body: Value = serde_json::from_slice(&encode(&p, 6)).expect("json");
        assert_eq!(body["mode"], "M2");
        assert_eq!(body["status"]["landed"], true);
        assert_eq!(body["f_actual"].as_array().map(Vec::len), Some(6));
        conforms(&DisturbanceEstimate::default(), 6);
        let v = SafetyVerdict { reason: verdict_reason::STALE_ESTIMATE, valid: 0b101, ..Default::default() };
        conforms(&v, 6);
        let body: Value = serde_json::from_slice(&encode(&v, 6)).expect("json");
        assert_eq!((body["mode"].as_str(), body["reason"].as_str()), (Some("INVALID"), Some("STALE_ESTIMATE")));
        assert_eq!(body["model_valid"], json!([true, false, true]));
        let f = FaultCommand::from_kind(
            5000,
            &hil_harness::config::scenario::FaultKind::Rotor { rotor: 2, efficiency: 0.0 },
        );
        conforms(&f, 6);
        conforms(&FaultCommand { kind: 99, ..Default::default() }, 6);
        conforms(&EscCommand::default(), 4);
        conforms(&EscTelemetry { online: 0b1101, bridge_state: 7, ..Default::default() }, 4);
        // A bad rotor count never indexes past the arrays.
        conforms(&EscTelemetry::default(), 8);
        let _ = encode(&EscTelemetry::default(), 99);
    }

    #[test]
    fn unreported_esc_values_are_null_with_their_reason() {
        let mut t = EscTelemetry { n_rotors: 3, ..Default::default() };
        t.set_status(0, 4100.0, 16.2, 3.5, f64::NAN); // Sapog without a sensor
        t.set_status(1, 4000.0, f64::NAN, 3.0, 310.0);
        conforms(&t, 3);
        let b: Value = serde_json::from_slice(&encode(&t, 3)).expect("json");
        assert_eq!(b["rpm"], json!([4100.0, 4000.0, null]));
        assert_eq!(b["temperature_k"], json!([null, 310.0, null]));
        assert_eq!(b["voltage_v"], json!([16.2, null, null]));
        let why = |r: u64, f: &str| {
            b["not_reported"].as_array().into_iter().flatten().find(|e| e["rotor"] == r && e["field"] == f).cloned()
        };
        assert_eq!(why(1, "temperature_k").map(|e| e["reason"].clone()), Some(json!(NOT_MEASURED)));
        assert_eq!(why(2, "voltage_v").map(|e| e["reason"].clone()), Some(json!(NOT_MEASURED)));
        assert_eq!(why(3, "all").map(|e| e["reason"].clone()), Some(json!(NO_STATUS)));
        assert_eq!(b["not_reported"].as_array().map(Vec::len), Some(3), "{b}");
        // A later Status that carries the value makes it data again.
        t.set_status(0, 4200.0, 16.2, 3.5, 300.0);
        assert_eq!(EscTelemetry::reported(&t.temperature, t.temperature_reported, 0), Some(300.0));
    }

    /// The per-cycle bodies serialise directly; their text must stay what a `Value` writes
    /// (sorted keys, the same numbers), which recordings made before rely on.
    fn same_as_value<T: Recordable>(s: &T, n: usize, body: impl Serialize) {
        let value = serde_json::to_value(body).expect("a body serialises");
        assert_eq!(String::from_utf8_lossy(&encode(s, n)), value.to_string());
    }

    proptest::proptest! {
        #[test]
        fn direct_bodies_equal_value_bodies(
            x in proptest::array::uniform16(proptest::num::f64::ANY),
            bits in proptest::num::u32::ANY,
            cycle in proptest::num::u64::ANY,
            n in 0usize..=MAX_ROTORS,
        ) {
            let mut header = SampleHeader::new(cycle, cycle / 3);
            header.flags = bits;
            header.source = bits % 16;
            let x4 = [x[0], x[1], x[2], x[3]];
            let x3 = [x[4], x[5], x[6]];
            let mut p = PlantSample {
                header, position_ned: x3, velocity_ned: [x[7], x[8], x[9]], attitude: x4,
                body_rates: x3, y_meas: x4, rates_meas: x3, u_cmd: x4, n_rotors: n as u32,
                mode: bits % 7, status: bits, ..Default::default()
            };
            p.f_cmd.copy_from_slice(&x[..MAX_ROTORS]);
            p.f_actual.copy_from_slice(&x[16 - MAX_ROTORS..]);
            same_as_value(&p, n, plant_json(&p, n));
            let e = DisturbanceEstimate { header, d_hat: x4, p_dd: x, measured_cycle: cycle, valid: bits % 2, ..Default::default() };
            same_as_value(&e, n, estimate_json(&e));
            let v = SafetyVerdict {
                header, rho: x3, rho_max: [x[10], x[11], x[12]], sigma: [x[13], x[14], x[15]], s: x3,
                s_lower: x3, mode: bits % 7, valid: bits, reason: bits % 9, ..Default::default()
            };
            same_as_value(&v, n, verdict_json(&v));
        }
    }

    #[test]
    fn log_time_is_run_start_plus_sim_time_and_a_fault_its_apply_cycle() {
        let clock = RunClock { start_utc_ns: 1_700_000_000_000_000_000, dt_ns: 1_000_000 };
        let p = PlantSample { header: SampleHeader::new(42, 42_000_000), ..Default::default() };
        assert_eq!(log_time(&p, &clock), clock.start_utc_ns + 42_000_000);
        let f = FaultCommand { header: SampleHeader::new(5000, 0), ..Default::default() };
        assert_eq!(log_time(&f, &clock), clock.start_utc_ns + 5_000_000_000);
    }

    /// Each schema's enum lists exactly the names its function gives (over every code).
    #[test]
    fn enum_names_and_their_schemas_agree() {
        type Names = (&'static [&'static str], fn(u32) -> &'static str);
        let cases: [Names; 4] = [
            (&MODE_NAMES, mode_name),
            (&REASON_NAMES, reason_name),
            (&FAULT_NAMES, fault_name),
            (&BRIDGE_NAMES, bridge_state_name),
        ];
        for (names, f) in cases {
            let mut given: Vec<&str> = (0..64).map(f).collect();
            given.sort_unstable();
            given.dedup();
            let mut listed = names.to_vec();
            listed.sort_unstable();
            assert_eq!(given, listed);
        }
    }

    #[test]
    fn every_channel_has_a_json_schema_named_as_announced() {
        let all = channels(6);
        assert_eq!(all.len(), Channel::ALL.len());
        for c in all {
            let s: Value = serde_json::from_slice(&c.schema).unwrap_or_else(|e| panic!("{}: {e}", c.topic));
            assert_eq!(s["title"], c.schema_name, "{}", c.topic);
        }
    }
}
