//! esc-sim's ESCs as UDRAL drives (`[can] protocol = "cyphal"`): each its own node, taking
//! its element of the group's setpoint array while readiness says ENGAGED (STANDBY after 1 s
//! without it, as UDRAL says), and publishing feedback, power and dynamics after each step,
//! status at 1 Hz, Heartbeat at 1 Hz.

use cyphal::node::Heartbeat;
use cyphal::sim::{ESC_SIM_ANSWERED_SUBJECT, EscSimAnswered};
use cyphal::udral::{self, Dynamics, Feedback, Power, Readiness, Status};
use cyphal::{Decoder, Encoder, Frame, Port, ports, priority};
use dronecan::EscStatus;
use hil_harness::config::can::{CanConfig, CommandMode, DriveSubjects};

use super::{ANSWER_NODE, Motor};

/// One setpoint array heard from the bench: each ESC's command (fraction of full scale).
#[derive(Debug)]
pub struct Setpoint {
    pub transfer_id: u8,
    values: Vec<f32>,
}

#[derive(Debug)]
pub struct CyphalEscs {
    dec: Decoder,
    /// One encoder per ESC node (its transfer IDs), and esc-sim's answer node's.
    encs: Vec<Encoder>,
    answer: Encoder,
    subjects: Vec<DriveSubjects>,
    setpoint_subject: u16,
    readiness_subject: u16,
    mode: CommandMode,
    engaged_until_ns: u64,
    /// Status goes at 1 Hz of the ESCs' time, feedback and power at 50 Hz: every this many
    /// reports.
    status_every: u64,
    feedback_every: u64,
    reports: u64,
    out: Vec<Frame>,
}

impl CyphalEscs {
    /// `reports_per_s`: how often the ESCs report (the plant rate in lockstep).
    pub fn new(can: &CanConfig, motors: &[Motor], reports_per_s: f64) -> anyhow::Result<Self> {
        let mut dec = Decoder::new(None, false)?;
        dec.subscribe(Port::Message { subject: can.cyphal.setpoint_subject }, udral::SETPOINT_EXTENT)?;
        dec.subscribe(Port::Message { subject: can.cyphal.readiness_subject }, 1)?;
        let subjects = motors
            .iter()
            .map(|m| {
                can.motors.iter().find(|c| c.esc_index == m.esc_index).map(|c| c.subjects).ok_or_else(|| {
                    anyhow::anyhow!("esc-sim: ESC {} has no [[can.motor]] (its Cyphal subjects)", m.esc_index)
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(CyphalEscs {
            dec,
            encs: motors.iter().map(|m| Encoder::new(Some(m.node_id))).collect(),
            answer: Encoder::new(Some(ANSWER_NODE)),
            subjects,
            setpoint_subject: can.cyphal.setpoint_subject,
            readiness_subject: can.cyphal.readiness_subject,
            mode: can.command,
            engaged_until_ns: 0,
            status_every: reports_per_s.round().max(1.0) as u64,
            feedback_every: (reports_per_s / 50.0).round().max(1.0) as u64,
            reports: 0,
            out: Vec::new(),
        })
    }

    fn engaged(&self, now: u64) -> bool {
        now < self.engaged_until_ns
    }

    /// A frame: the setpoint array it completed, if any (readiness is taken here).
    pub fn hear(&mut self, f: &dronecan::CanFrame, wall_ns: u64, now: u64, own: &[u8]) -> Option<Setpoint> {
        if own.contains(&((f.id() & 0x7F) as u8)) {
            return None;
        }
        let t = self.dec.push(&Frame::new(f.id(), f.data())?, wall_ns / 1000)?;
        match t.port {
            Port::Message { subject } if subject == self.readiness_subject => {
                let r = Readiness::decode(&t.payload).ok()?;
                let timeout = (udral::CONTROL_TIMEOUT_S * 1e9) as u64;
                self.engaged_until_ns = if r == Readiness::Engaged { now.saturating_add(timeout) } else { 0 };
                None
            }
            Port::Message { subject } if subject == self.setpoint_subject => {
                Some(Setpoint { transfer_id: t.transfer_id, values: udral::decode_setpoint(&t.payload) })
            }
            _ => None,
        }
    }

    /// Motor `m`'s command from `s`: zero unless ENGAGED, past the array's end, or not
    /// finite; a ratiometric value saturated at 1, a speed as its fraction of `max_rpm`.
    pub fn command(&self, s: &Setpoint, m: &Motor, now: u64) -> f64 {
        let v = f64::from(s.values.get(usize::from(m.esc_index)).copied().unwrap_or(0.0));
        if !self.engaged(now) || !v.is_finite() || v <= 0.0 {
            return 0.0;
        }
        match self.mode {
            CommandMode::Raw => v.min(1.0),
            CommandMode::Rpm => v * 60.0 / std::f64::consts::TAU / m.max_rpm,
        }
    }

    /// ESC `i`'s report of `s`: dynamics (the speed) every time; feedback and power at 50 Hz
    /// of the ESCs' time, as UDRAL allows over classic CAN (every report below 50 Hz); status
    /// at 1 Hz, before the dynamics it goes with.
    pub fn report(&mut self, i: usize, s: &EscStatus, now: u64) {
        let subj = self.subjects[i];
        let readiness = if self.engaged(now) { Readiness::Engaged } else { Readiness::Standby };
        let e = &mut self.encs[i];
        if self.reports.is_multiple_of(self.status_every) {
            let st = Status {
                motor_temperature_k: f32::NAN,
                controller_temperature_k: s.temperature,
                error_count: s.error_count,
                fault_flags: 0,
            };
            let _ = e.message(subj.status, priority::NOMINAL, &st.encode(), &mut self.out);
        }
        if self.reports.is_multiple_of(self.feedback_every) {
            let fb = Feedback { readiness, health: 0, demand_factor_pct: s.power_rating_pct.min(100) as i8 };
            let _ = e.message(subj.feedback, priority::FAST, &fb.encode(), &mut self.out);
            let p = Power { timestamp_us: 0, current_a: s.current, voltage_v: s.voltage };
            let _ = e.message(subj.power, priority::NOMINAL, &p.encode(), &mut self.out);
        }
        let y = Dynamics {
            timestamp_us: 0,
            angular_position_rad: f32::NAN,
            angular_velocity_rad_s: (f64::from(s.rpm) * std::f64::consts::TAU / 60.0) as f32,
            angular_acceleration_rad_s2: f32::NAN,
            torque_nm: f32::NAN,
        };
        let _ = e.message(subj.dynamics, priority::NOMINAL, &y.encode(), &mut self.out);
    }

    /// One round of reports is over (status counts rounds).
    pub fn reported(&mut self) {
        self.reports += 1;
    }

    pub fn heartbeat(&mut self, i: usize, uptime_s: u32) {
        let h = Heartbeat {
            uptime_s,
            health: Heartbeat::HEALTH_NOMINAL,
            mode: Heartbeat::MODE_OPERATIONAL,
            vendor_specific_status_code: 0,
        };
        let _ = self.encs[i].message(ports::HEARTBEAT, priority::SLOW, &h.encode(), &mut self.out);
    }

    /// The end of the answer to the setpoint `transfer_id` (lockstep).
    pub fn answered(&mut self, transfer_id: u8, answered: u32) {
        let a = EscSimAnswered { command_transfer_id: transfer_id, answered };
        let _ = self.answer.message(ESC_SIM_ANSWERED_SUBJECT, priority::NOMINAL, &a.encode(), &mut self.out);
    }

    /// The frames queued since the last call, as the bus takes them.
    pub fn frames(&mut self) -> impl Iterator<Item = dronecan::CanFrame> + '_ {
        self.out.drain(..).filter_map(|f| dronecan::CanFrame::new(f.id, f.data()).ok())
    }
}
