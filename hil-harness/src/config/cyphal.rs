//! `[can] protocol = "cyphal"`: the UDRAL ESC service's subject IDs. The group shares a
//! setpoint and a readiness subject; each drive publishes feedback, status, power and
//! dynamics on subjects of its own (registers `uavcan.pub.*.id` on the drive).

use serde::Deserialize;

/// Which protocol the ESC bus speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// DroneCAN (UAVCAN v0): RawCommand / RPMCommand, ESC Status.
    #[default]
    Dronecan,
    /// Cyphal (UAVCAN v1) with UDRAL: a setpoint array, readiness, per-drive feedback.
    Cyphal,
}

impl Protocol {
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Dronecan => "DroneCAN",
            Protocol::Cyphal => "Cyphal",
        }
    }
}

/// The largest subject ID a config may give: 0..=6143 is the integrator's; 6144..=8191 are
/// fixed IDs (vendors' and the standard's: Heartbeat 7509, esc-sim's answers 6200).
pub const MAX_SUBJECT_ID: u16 = 6143;

/// A drive's four subjects, in UDRAL's order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveSubjects {
    pub feedback: u16,
    pub status: u16,
    pub power: u16,
    pub dynamics: u16,
}

impl DriveSubjects {
    /// Drive `esc_index`'s default: `base + 4 × esc_index`, then +1, +2, +3.
    pub fn planned(base: u16, esc_index: u8) -> Option<DriveSubjects> {
        let f = base.checked_add(4 * u16::from(esc_index))?;
        (f.checked_add(3)? <= MAX_SUBJECT_ID).then_some(DriveSubjects {
            feedback: f,
            status: f + 1,
            power: f + 2,
            dynamics: f + 3,
        })
    }

    pub fn all(&self) -> [(&'static str, u16); 4] {
        [("feedback", self.feedback), ("status", self.status), ("power", self.power), ("dynamics", self.dynamics)]
    }
}

/// `[can.cyphal]` as written.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct CyphalToml {
    #[serde(default = "d_setpoint")]
    setpoint_subject: u16,
    #[serde(default = "d_readiness")]
    readiness_subject: u16,
    #[serde(default = "d_drive_base")]
    drive_subject_base: u16,
    #[serde(default = "d_readiness_rate")]
    readiness_rate_hz: f64,
}

fn d_setpoint() -> u16 {
    1100
}
fn d_readiness() -> u16 {
    1101
}
fn d_drive_base() -> u16 {
    1200
}
fn d_readiness_rate() -> f64 {
    10.0
}

impl Default for CyphalToml {
    fn default() -> Self {
        CyphalToml {
            setpoint_subject: d_setpoint(),
            readiness_subject: d_readiness(),
            drive_subject_base: d_drive_base(),
            readiness_rate_hz: d_readiness_rate(),
        }
    }
}

/// The resolved `[can.cyphal]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CyphalConfig {
    pub setpoint_subject: u16,
    pub readiness_subject: u16,
    /// Drive i's subjects default to `drive_subject_base + 4 × esc_index` (+0 … +3).
    pub drive_subject_base: u16,
    /// Readiness is published this often (UDRAL: never under 1 Hz; a drive stops after 1 s
    /// without it), and at once on a change.
    pub readiness_rate_hz: f64,
}

impl CyphalToml {
    /// Checked: subjects in range, readiness at 2–100 Hz (at least twice per UDRAL's 1-s
    /// timeout).
    pub(crate) fn resolve(self) -> Result<CyphalConfig, (String, String)> {
        let bad = |f: &str, m: String| Err((format!("can.cyphal.{f}"), m));
        for (f, v) in [("setpoint_subject", self.setpoint_subject), ("readiness_subject", self.readiness_subject)] {
            if v > MAX_SUBJECT_ID {
                return bad(f, format!("{v} outside 0..={MAX_SUBJECT_ID}"));
            }
        }
        if self.setpoint_subject == self.readiness_subject {
            return bad("readiness_subject", format!("{} is the setpoint's subject too", self.readiness_subject));
        }
        if self.drive_subject_base > MAX_SUBJECT_ID {
            return bad("drive_subject_base", format!("{} outside 0..={MAX_SUBJECT_ID}", self.drive_subject_base));
        }
        if !(2.0..=100.0).contains(&self.readiness_rate_hz) {
            return bad(
                "readiness_rate_hz",
                format!(
                    "{} outside 2..=100 Hz (a drive disengages after 1 s without readiness)",
                    self.readiness_rate_hz
                ),
            );
        }
        Ok(CyphalConfig {
            setpoint_subject: self.setpoint_subject,
            readiness_subject: self.readiness_subject,
            drive_subject_base: self.drive_subject_base,
            readiness_rate_hz: self.readiness_rate_hz,
        })
    }
}

/// `[[can.motor]]`'s subject overrides, as written.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct DriveSubjectsToml {
    pub feedback: Option<u16>,
    pub status: Option<u16>,
    pub power: Option<u16>,
    pub dynamics: Option<u16>,
}

impl DriveSubjectsToml {
    /// Any given.
    pub(crate) fn any(&self) -> bool {
        self.feedback.or(self.status).or(self.power).or(self.dynamics).is_some()
    }

    /// Over the plan for `esc_index`; where the plan runs past 6143 and nothing is given, the
    /// subject's name and why.
    pub(crate) fn over(self, plan: Option<DriveSubjects>) -> Result<DriveSubjects, (&'static str, String)> {
        let pick = |given: Option<u16>, planned: Option<u16>, what: &'static str| {
            given.or(planned).ok_or((what, format!("the plan puts {what} past {MAX_SUBJECT_ID}: give it")))
        };
        Ok(DriveSubjects {
            feedback: pick(self.feedback, plan.map(|p| p.feedback), "feedback")?,
            status: pick(self.status, plan.map(|p| p.status), "status")?,
            power: pick(self.power, plan.map(|p| p.power), "power")?,
            dynamics: pick(self.dynamics, plan.map(|p| p.dynamics), "dynamics")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plan_gives_four_subjects_a_drive_and_stops_at_8191() {
        let p = DriveSubjects::planned(1200, 2).expect("fits");
        assert_eq!((p.feedback, p.status, p.power, p.dynamics), (1208, 1209, 1210, 1211));
        assert_eq!(DriveSubjects::planned(6141, 0), None);
        let given = DriveSubjectsToml { feedback: Some(5), ..Default::default() };
        assert_eq!(given.over(Some(p)).expect("over").feedback, 5);
        assert_eq!(given.over(None).expect_err("past").0, "status");
    }

    #[test]
    fn bad_subjects_and_rates_name_their_field() {
        let t = CyphalToml { readiness_subject: 9000, ..Default::default() };
        assert_eq!(t.resolve().expect_err("range").0, "can.cyphal.readiness_subject");
        let t = CyphalToml { readiness_subject: 1100, ..Default::default() };
        assert!(t.resolve().expect_err("same").1.contains("setpoint"));
        let t = CyphalToml { readiness_rate_hz: 0.5, ..Default::default() };
        assert_eq!(t.resolve().expect_err("rate").0, "can.cyphal.readiness_rate_hz");
    }
}
