//! Foxglove well-known messages (JSON encoding) drawn from the run's samples, so the 3D panel
//! shows the vehicle fly and the log panel tells what happened: the recording and the live
//! server send these same messages on /tf, /scene and /log.
//!
//! Foxglove expects ENU world axes and FLU body axes; the bench is NED/FRD. The world frame
//! is `world`, the vehicle's `body`, and the scene is drawn in `body`, so it follows /tf.

use hil_harness::wire::{EscTelemetry, FaultCommand, PlantSample, fault_kind};
use hil_harness::{Airframe, MAX_ROTORS};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde_json::{Value, json};

use crate::channels::{bridge_state_name, describe_fault, mode_name};

// The three schemas are the Foxglove SDK's generated JSON Schemas
// (github.com/foxglove/foxglove-sdk, schemas/jsonschema/), vendored unchanged.
// Copyright (c) Foxglove Technologies Inc, MIT License.
pub const FRAME_TRANSFORM_SCHEMA: &str = include_str!("foxglove-schemas/FrameTransform.json");
pub const SCENE_UPDATE_SCHEMA: &str = include_str!("foxglove-schemas/SceneUpdate.json");
pub const LOG_SCHEMA: &str = include_str!("foxglove-schemas/Log.json");

pub const WORLD_FRAME: &str = "world";
pub const BODY_FRAME: &str = "body";

/// /tf is sent every this much simulated time (100 Hz): smooth in the 3D panel at a tenth of
/// the plant's messages at 1 kHz.
pub const TF_PERIOD_NS: u64 = 10_000_000;
/// /scene every this much simulated time (~30 Hz): the rotor discs change no faster.
pub const SCENE_PERIOD_NS: u64 = 33_333_333;

/// A Foxglove `time` from ns since the epoch.
pub fn timestamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn vec3(v: &Vector3<f64>) -> Value {
    json!({"x": v.x, "y": v.y, "z": v.z})
}

fn quat(q: &UnitQuaternion<f64>) -> Value {
    json!({"x": q.i, "y": q.j, "z": q.k, "w": q.w})
}

/// A `foxglove.Pose` at (x, y, z) with the frame's orientation.
fn pose_at(x: f64, y: f64, z: f64) -> Value {
    json!({"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}})
}

/// The plant pose as Foxglove wants it: position in ENU, attitude body (FLU) → ENU.
/// A non-finite or zero quaternion gives the identity (input, never a panic).
pub fn enu_flu_pose(p: &PlantSample) -> (Vector3<f64>, UnitQuaternion<f64>) {
    let [n, e, d] = p.position_ned;
    let [w, x, y, z] = p.attitude;
    let raw = Quaternion::new(w, x, y, z);
    let q_ned_frd = if raw.coords.iter().all(|c| c.is_finite()) && raw.norm() > 1e-9 {
        UnitQuaternion::from_quaternion(raw)
    } else {
        UnitQuaternion::identity()
    };
    // NED → ENU swaps north and east and flips down: 180° about (1, 1, 0)/√2.
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let q_ned2enu = UnitQuaternion::new_unchecked(Quaternion::new(0.0, h, h, 0.0));
    // FLU → FRD flips y and z: 180° about x (its own inverse).
    let q_frd2flu = UnitQuaternion::new_unchecked(Quaternion::new(0.0, 1.0, 0.0, 0.0));
    (Vector3::new(e, n, -d), q_ned2enu * q_ned_frd * q_frd2flu)
}

/// `foxglove.FrameTransform` world → body at `log_time_ns`.
pub fn frame_transform(p: &PlantSample, log_time_ns: u64) -> Value {
    let (t, q) = enu_flu_pose(p);
    json!({
        "timestamp": timestamp(log_time_ns),
        "parent_frame_id": WORLD_FRAME,
        "child_frame_id": BODY_FRAME,
        "translation": vec3(&t),
        "rotation": quat(&q),
    })
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

/// A rotor is drawn failed when its efficiency is ~0, or when it gives ~no thrust although
/// commanded (an ESC gone silent in HIL has efficiency 1 but no thrust).
pub fn rotor_failed(f_cmd: f64, f_actual: f64, max_thrust: f64, efficiency: f64) -> bool {
    efficiency < 0.05 || (f_cmd > 0.05 * max_thrust && f_actual < 0.02 * max_thrust)
}

/// `foxglove.SceneUpdate` of the airframe in the body frame: arms from the centre to each
/// rotor, a nose line, and each rotor as a disc whose diameter and colour follow its actual
/// thrust relative to hover (grey at 0, green at hover, orange at twice hover); a failed
/// rotor is a small red disc. `efficiency` per rotor (1-based order, missing = 1) comes from
/// the faults applied so far ([`Narrator::efficiency`]).
pub fn scene_update(p: &PlantSample, airframe: &Airframe, log_time_ns: u64, efficiency: &[f64]) -> Value {
    let n = airframe.n_rotors().min(MAX_ROTORS);
    let hover = airframe.weight_n() / n.max(1) as f64;
    // Discs of neighbouring rotors on a regular frame never overlap at hover.
    let min_arm = airframe.rotors.iter().map(|r| r.arm_m).fold(f64::INFINITY, f64::min);
    let prop = if n >= 2 { 1.6 * min_arm * (std::f64::consts::PI / n as f64).sin() } else { min_arm };
    // Body FRD (x fwd, y right) → FLU (x fwd, y left).
    let at = |i: usize| {
        let [x, y] = airframe.rotors[i].position();
        (x, -y)
    };
    let mut arms = Vec::with_capacity(2 * n);
    let mut discs = Vec::with_capacity(n);
    let mut labels = Vec::with_capacity(n);
    for i in 0..n {
        let (x, y) = at(i);
        arms.push(json!({"x": 0.0, "y": 0.0, "z": 0.0}));
        arms.push(json!({"x": x, "y": y, "z": 0.0}));
        let (cmd, act) = (p.f_cmd[i], p.f_actual[i]);
        let eff = efficiency.get(i).copied().unwrap_or(1.0);
        let ratio = if act.is_finite() { (act / hover).clamp(0.0, 2.0) } else { 0.0 };
        let (d, c) = if rotor_failed(cmd, act, airframe.rotors[i].max_thrust_n, eff) || !act.is_finite() {
            (0.5 * prop, [0.9, 0.1, 0.1])
        } else if ratio <= 1.0 {
            (prop * (0.5 + 0.5 * ratio), lerp([0.6, 0.6, 0.6], [0.2, 0.75, 0.2], ratio))
        } else {
            (prop * (1.0 + 0.2 * (ratio - 1.0)), lerp([0.2, 0.75, 0.2], [1.0, 0.55, 0.0], ratio - 1.0))
        };
        discs.push(json!({
            "pose": pose_at(x, y, 0.03),
            "size": {"x": d, "y": d, "z": 0.01},
            "bottom_scale": 1.0,
            "top_scale": 1.0,
            "color": color(c[0], c[1], c[2], 0.85),
        }));
        labels.push(json!({
            "pose": pose_at(x, y, 0.08),
            "billboard": true,
            "font_size": 14.0,
            "scale_invariant": true,
            "color": color(1.0, 1.0, 1.0, 1.0),
            "text": format!("{}", i + 1),
        }));
    }
    let line = |points: Vec<Value>, thickness: f64, c: Value| {
        json!({
            "type": 2, // LINE_LIST
            "pose": pose_at(0.0, 0.0, 0.0),
            "thickness": thickness,
            "scale_invariant": false,
            "points": points,
            "color": c,
            "colors": [],
            "indices": [],
        })
    };
    let nose = vec![json!({"x": 0.0, "y": 0.0, "z": 0.0}), json!({"x": 0.7 * min_arm, "y": 0.0, "z": 0.0})];
    json!({
        "deletions": [],
        "entities": [{
            "timestamp": timestamp(log_time_ns),
            "frame_id": BODY_FRAME,
            "id": "airframe",
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": true,
            "metadata": [{"key": "airframe", "value": airframe.name}, {"key": "mode", "value": mode_name(p.mode)}],
            "arrows": [],
            "cubes": [{
                "pose": pose_at(0.0, 0.0, 0.0),
                "size": {"x": 0.12, "y": 0.12, "z": 0.05},
                "color": color(0.25, 0.25, 0.3, 1.0),
            }],
            "spheres": [],
            "cylinders": discs,
            "lines": [
                line(arms, 0.015, color(0.3, 0.3, 0.3, 1.0)),
                line(nose, 0.02, color(0.1, 0.4, 1.0, 1.0)),
            ],
            "triangles": [],
            "texts": labels,
            "models": [],
        }],
    })
}

/// `foxglove.LogLevel` codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Debug = 1,
    Info = 2,
    Warning = 3,
    Error = 4,
}

/// `foxglove.Log` at `log_time_ns`.
pub fn log(log_time_ns: u64, level: Level, name: &str, message: &str) -> Value {
    json!({
        "timestamp": timestamp(log_time_ns),
        "level": level as u8,
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    })
}

/// One event of the run in words, at simulated time `t_sim_ns`.
#[derive(Debug, Clone, PartialEq)]
pub struct LogLine {
    pub t_sim_ns: u64,
    pub level: Level,
    /// Who tells it: "monitor", "fault-injector" or "can-bridge".
    pub name: &'static str,
    pub message: String,
}

/// Turns the sample stream into log lines: the mode the plant flies and its switches, each
/// fault when it applies (kind, rotor, value), ESCs going offline or online and the bridge's
/// interlock changes. It also follows rotor efficiency for [`scene_update`].
#[derive(Debug, Clone)]
pub struct Narrator {
    n_rotors: usize,
    dt_ns: u64,
    mode: Option<u32>,
    /// Faults received, waiting for the plant to reach their cycle.
    pending: Vec<FaultCommand>,
    efficiency: [f64; MAX_ROTORS],
    online: Option<u32>,
    bridge: Option<u32>,
    /// Per field of `EscTelemetry::fields`, the rotors already said to send it as NaN.
    unreported: [u32; 4],
}

/// Operator faults queue here until they apply; a flood beyond this drops the oldest.
const MAX_PENDING: usize = 4096;

impl Narrator {
    pub fn new(n_rotors: usize, dt_ns: u64) -> Self {
        Narrator {
            n_rotors: n_rotors.min(MAX_ROTORS),
            dt_ns,
            mode: None,
            pending: Vec::new(),
            efficiency: [1.0; MAX_ROTORS],
            online: None,
            bridge: None,
            unreported: [0; 4],
        }
    }

    /// Efficiency of each rotor after the faults applied so far (rotor 1 first).
    pub fn efficiency(&self) -> &[f64] {
        &self.efficiency[..self.n_rotors]
    }

    /// A fault command as published: told when the plant reaches its cycle.
    pub fn fault(&mut self, f: &FaultCommand) {
        if f.kind == 0 {
            return; // the end-of-timeline marker
        }
        if self.pending.len() >= MAX_PENDING {
            self.pending.remove(0);
        }
        self.pending.push(*f);
    }

    pub fn plant(&mut self, p: &PlantSample, out: &mut Vec<LogLine>) {
        // Most cycles apply nothing: no allocation then.
        if self.pending.iter().any(|f| f.header.cycle <= p.header.cycle) {
            self.apply_due(p.header.cycle, out);
        }
        if self.mode != Some(p.mode) {
            let level = match mode_name(p.mode) {
                "M1" => Level::Info,
                "M2" | "M3" => Level::Warning,
                _ => Level::Error,
            };
            let message = match self.mode {
                None => format!("mode {}", mode_name(p.mode)),
                Some(m) => format!(
                    "mode switch {} → {} at t = {:.3} s",
                    mode_name(m),
                    mode_name(p.mode),
                    p.header.t_sim_ns as f64 * 1e-9
                ),
            };
            out.push(LogLine { t_sim_ns: p.header.t_sim_ns, level, name: "monitor", message });
            self.mode = Some(p.mode);
        }
    }

    /// The pending faults due at cycle `k`, in cycle order: efficiencies updated, lines told.
    fn apply_due(&mut self, k: u64, out: &mut Vec<LogLine>) {
        let mut due: Vec<FaultCommand> = Vec::new();
        self.pending.retain(|f| {
            let now = f.header.cycle <= k;
            if now {
                due.push(*f);
            }
            !now
        });
        due.sort_by_key(|f| f.header.cycle);
        for f in due {
            if f.kind == fault_kind::ROTOR
                && let Some(e) = (f.index as usize).checked_sub(1).and_then(|i| self.efficiency.get_mut(i))
            {
                *e = f.values[0];
            }
            let t = f.header.cycle.saturating_mul(self.dt_ns);
            out.push(LogLine {
                t_sim_ns: t,
                level: Level::Warning,
                name: "fault-injector",
                message: format!(
                    "fault at cycle {} (t = {:.3} s): {}",
                    f.header.cycle,
                    t as f64 * 1e-9,
                    describe_fault(&f)
                ),
            });
        }
    }

    pub fn esc_telemetry(&mut self, t: &EscTelemetry, out: &mut Vec<LogLine>) {
        let at = t.header.t_sim_ns;
        let was = self.online.unwrap_or(0);
        for i in 0..self.n_rotors {
            let (before, now) = (was & (1 << i) != 0, t.online & (1 << i) != 0);
            if before != now {
                let (level, what) = if now { (Level::Info, "online") } else { (Level::Warning, "OFFLINE") };
                out.push(LogLine {
                    t_sim_ns: at,
                    level,
                    name: "can-bridge",
                    message: format!("ESC of rotor {} {what}", i + 1),
                });
            }
        }
        self.online = Some(t.online);
        for (k, (field, _, mask)) in t.fields().into_iter().enumerate() {
            // Said once per rotor and field, from its first Status without it.
            let new = t.rpm_reported
                & !mask
                & !self.unreported[k]
                & 1u32.checked_shl(self.n_rotors as u32).map_or(u32::MAX, |b| b - 1);
            self.unreported[k] |= new;
            for i in (0..self.n_rotors).filter(|i| new & (1 << i) != 0) {
                out.push(LogLine {
                    t_sim_ns: at,
                    level: Level::Warning,
                    name: "can-bridge",
                    message: format!("ESC of rotor {}: {field} n/a (NaN in its Status: not measured)", i + 1),
                });
            }
        }
        if self.bridge != Some(t.bridge_state) {
            let now = bridge_state_name(t.bridge_state);
            let level = if matches!(now, "ZERO_HOLD" | "STOPPED") { Level::Warning } else { Level::Info };
            let message = match self.bridge {
                None => format!("interlock {now}"),
                Some(b) => format!("interlock {} → {now}", bridge_state_name(b)),
            };
            out.push(LogLine { t_sim_ns: at, level, name: "can-bridge", message });
            self.bridge = Some(t.bridge_state);
        }
    }
}

/// Emits once per `period_ns` of simulated time, on the first sample at or after each
/// multiple: the same samples in every run.
#[derive(Debug, Clone, Copy)]
pub struct Every {
    period_ns: u64,
    next_ns: u64,
}

impl Every {
    pub const fn new(period_ns: u64) -> Self {
        Every { period_ns, next_ns: 0 }
    }

    pub fn due(&mut self, t_sim_ns: u64) -> bool {
        if t_sim_ns < self.next_ns {
            return false;
        }
        let p = self.period_ns.max(1);
        self.next_ns = (t_sim_ns / p + 1) * p;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose_of(q_ned_frd: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        let p = PlantSample { attitude: [q_ned_frd.w, q_ned_frd.i, q_ned_frd.j, q_ned_frd.k], ..Default::default() };
        enu_flu_pose(&p).1
    }

    #[test]
    fn position_ned_becomes_enu() {
        let p = PlantSample { position_ned: [1.0, 2.0, -3.0], attitude: [1.0, 0.0, 0.0, 0.0], ..Default::default() };
        assert_eq!(enu_flu_pose(&p).0, Vector3::new(2.0, 1.0, 3.0));
    }

    #[test]
    fn yaw_east_in_ned_heads_along_enu_x_and_nose_down_stays_down() {
        let fwd = Vector3::x();
        // Level, nose north: forward is ENU +y, up is ENU +z.
        let q = pose_of(UnitQuaternion::identity());
        assert!((q * fwd - Vector3::y()).norm() < 1e-12, "{}", q * fwd);
        assert!((q * Vector3::z() - Vector3::z()).norm() < 1e-12);
        // 90° yaw to the east (about NED down): forward is ENU +x, the identity in ENU/FLU.
        let q = pose_of(UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        assert!((q * fwd - Vector3::x()).norm() < 1e-12, "{}", q * fwd);
        assert!(q.angle() < 1e-12);
        // 10° nose down (negative pitch in NED): forward points below the horizon in ENU.
        let q = pose_of(UnitQuaternion::from_euler_angles(0.0, -10f64.to_radians(), 0.0));
        let f = q * fwd;
        assert!(f.z < 0.0 && (f.z + 10f64.to_radians().sin()).abs() < 1e-12, "{f}");
        // Right wing down (positive roll in NED): FLU's left (+y) points up.
        let q = pose_of(UnitQuaternion::from_euler_angles(10f64.to_radians(), 0.0, 0.0));
        assert!((q * Vector3::y()).z > 0.0);
    }

    #[test]
    fn a_bad_quaternion_gives_the_level_pose_not_a_panic() {
        let p = PlantSample { attitude: [f64::NAN, 0.0, 0.0, 0.0], ..Default::default() };
        let q = enu_flu_pose(&p).1;
        assert!(q.coords.iter().all(|c| c.is_finite()));
        let p = PlantSample::default(); // all-zero quaternion
        assert!(enu_flu_pose(&p).1.coords.iter().all(|c| c.is_finite()));
    }

    fn hexa() -> Airframe {
        let p =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../configs/airframes/hexa-du2015-pnpnpn.toml");
        Airframe::load(&p).expect("shipped airframe")
    }

    #[test]
    fn the_narrator_tells_a_fault_when_it_applies_and_the_switch_after_it() {
        let fault = FaultCommand::from_kind(
            5000,
            &hil_harness::config::scenario::FaultKind::Rotor { rotor: 2, efficiency: 0.0 },
        );
        let mut n = Narrator::new(6, 1_000_000);
        n.fault(&fault);
        n.fault(&FaultCommand::default()); // the end marker: nothing to tell
        let plant = |k: u64, mode: hil_harness::wire::Mode| PlantSample {
            header: hil_harness::wire::SampleHeader::new(k, (k + 1) * 1_000_000),
            mode: mode.code(),
            ..Default::default()
        };
        let mut lines = Vec::new();
        n.plant(&plant(4999, hil_harness::wire::Mode::M1), &mut lines);
        assert_eq!(lines.len(), 1, "{lines:?}"); // the mode at the start
        assert_eq!(n.efficiency()[1], 1.0);
        n.plant(&plant(5000, hil_harness::wire::Mode::M1), &mut lines);
        assert_eq!(lines[1].t_sim_ns, 5_000_000_000);
        assert!(lines[1].message.contains("rotor 2 efficiency 0"), "{:?}", lines[1]);
        assert_eq!(n.efficiency()[1], 0.0);
        n.plant(&plant(5140, hil_harness::wire::Mode::M2), &mut lines);
        assert!(lines[2].message.contains("M1 → M2") && lines[2].level == Level::Warning, "{:?}", lines[2]);
        let mut t =
            EscTelemetry { online: 0b11, bridge_state: hil_harness::wire::bridge_state::ARMED, ..Default::default() };
        let mut esc = Vec::new();
        n.esc_telemetry(&t, &mut esc);
        t.online = 0b01;
        n.esc_telemetry(&t, &mut esc);
        assert_eq!(esc.last().map(|l| l.message.as_str()), Some("ESC of rotor 2 OFFLINE"));
        // A field an ESC sends as NaN is said once, as n/a.
        t.set_status(0, 3000.0, 16.0, 2.0, f64::NAN);
        esc.clear();
        n.esc_telemetry(&t, &mut esc);
        n.esc_telemetry(&t, &mut esc);
        let said: Vec<_> = esc.iter().map(|l| l.message.as_str()).collect();
        assert_eq!(said, ["ESC of rotor 1: temperature_k n/a (NaN in its Status: not measured)"]);
    }

    #[test]
    fn a_failed_rotor_is_drawn_red_and_the_others_by_thrust() {
        let af = hexa();
        let hover = af.weight_n() / 6.0;
        let mut p = PlantSample { n_rotors: 6, ..Default::default() };
        for i in 0..6 {
            (p.f_cmd[i], p.f_actual[i]) = (hover, hover);
        }
        p.f_actual[1] = 0.0; // commanded, gives nothing
        let v = scene_update(&p, &af, 7, &[]);
        let discs = v["entities"][0]["cylinders"].as_array().expect("discs");
        assert_eq!(discs.len(), 6);
        assert_eq!(v["entities"][0]["lines"][0]["points"].as_array().map(Vec::len), Some(12));
        let rgb = |i: usize| (discs[i]["color"]["r"].as_f64(), discs[i]["color"]["g"].as_f64());
        assert_eq!(rgb(1), (Some(0.9), Some(0.1)), "rotor 2 red");
        assert_eq!(rgb(0), (Some(0.2), Some(0.75)), "rotor 1 at hover green");
        // Failed by efficiency even before its thrust has decayed.
        p.f_actual[1] = hover;
        let v = scene_update(&p, &af, 7, &[1.0, 0.0]);
        assert_eq!(v["entities"][0]["cylinders"][1]["color"]["r"].as_f64(), Some(0.9));
        let schema: Value = serde_json::from_str(SCENE_UPDATE_SCHEMA).expect("schema");
        for k in schema["properties"]["entities"]["items"]["required"].as_array().expect("required") {
            assert!(v["entities"][0].get(k.as_str().expect("key")).is_some(), "entity lacks {k}");
        }
    }

    #[test]
    fn every_emits_once_per_period_of_sim_time() {
        let mut e = Every::new(TF_PERIOD_NS);
        let n = (0..1000u64).filter(|k| e.due(k * 1_000_000)).count();
        assert_eq!(n, 100);
    }
}
