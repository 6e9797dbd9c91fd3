//! What `bench run` records: its taps on every topic, and where each tapped sample goes (the
//! MCAP recording, then the live copy onlookers read).

use hil_harness::bus::{self, RoleNode};
use hil_harness::wire::{DisturbanceEstimate, EscCommand, EscTelemetry, FaultCommand, PlantSample, SafetyVerdict};

use bench_record::record::Recorder;

/// Samples each recorder tap holds; a full tap blocks its publisher.
pub(super) const TAP_BUFFER: usize = 1024;

/// Live copies of everything recorded, for onlookers ([`bus::LivePublisher`]).
pub(super) struct Live {
    plant: bus::LivePublisher<PlantSample>,
    estimate: bus::LivePublisher<DisturbanceEstimate>,
    verdict: bus::LivePublisher<SafetyVerdict>,
    fault: bus::LivePublisher<FaultCommand>,
    esc_command: bus::LivePublisher<EscCommand>,
    esc_telemetry: bus::LivePublisher<EscTelemetry>,
}

impl Live {
    pub(super) fn create(node: &RoleNode) -> Result<Self, bus::PortError> {
        Ok(Live {
            plant: bus::LivePublisher::create(node)?,
            estimate: bus::LivePublisher::create(node)?,
            verdict: bus::LivePublisher::create(node)?,
            fault: bus::LivePublisher::create(node)?,
            esc_command: bus::LivePublisher::create(node)?,
            esc_telemetry: bus::LivePublisher::create(node)?,
        })
    }
}

/// The orchestrator's taps, and where every tapped sample goes: the recording, then the
/// live tap.
pub(super) struct Capture<'a> {
    pub(super) taps: &'a Taps,
    pub(super) rec: &'a mut Recorder,
    pub(super) live: &'a mut Live,
}

impl Capture<'_> {
    pub(super) fn plant(&mut self, s: &PlantSample) -> anyhow::Result<()> {
        self.rec.plant(s)?;
        Ok(self.live.plant.publish(s)?)
    }
    pub(super) fn estimate(&mut self, s: &DisturbanceEstimate) -> anyhow::Result<()> {
        self.rec.estimate(s)?;
        Ok(self.live.estimate.publish(s)?)
    }
    pub(super) fn verdict(&mut self, s: &SafetyVerdict) -> anyhow::Result<()> {
        self.rec.verdict(s)?;
        Ok(self.live.verdict.publish(s)?)
    }
    pub(super) fn fault(&mut self, s: &FaultCommand) -> anyhow::Result<()> {
        self.rec.fault(s)?;
        Ok(self.live.fault.publish(s)?)
    }
    pub(super) fn esc_command(&mut self, s: &EscCommand) -> anyhow::Result<()> {
        self.rec.esc_command(s)?;
        Ok(self.live.esc_command.publish(s)?)
    }
    pub(super) fn esc_telemetry(&mut self, s: &EscTelemetry) -> anyhow::Result<()> {
        self.rec.esc_telemetry(s)?;
        Ok(self.live.esc_telemetry.publish(s)?)
    }
}

/// The orchestrator's subscriptions: everything it records.
pub(super) struct Taps {
    pub(super) plant: bus::TopicTap<PlantSample>,
    pub(super) estimate: bus::TopicTap<DisturbanceEstimate>,
    pub(super) verdict: bus::TopicTap<SafetyVerdict>,
    pub(super) fault: bus::TopicTap<FaultCommand>,
    /// Runs with a `[can]` table: the plant's commands and the bridge's telemetry.
    pub(super) esc: Option<(bus::TopicTap<EscCommand>, bus::TopicTap<EscTelemetry>)>,
}

impl Taps {
    /// The taps of a run, with the ESC topics when it has a `[can]` table.
    pub(super) fn open(node: &RoleNode, can: bool) -> Result<Self, bus::PortError> {
        Ok(Taps {
            plant: node.tap(TAP_BUFFER)?,
            estimate: node.tap(TAP_BUFFER)?,
            verdict: node.tap(TAP_BUFFER)?,
            fault: node.tap(TAP_BUFFER)?,
            esc: match can {
                true => Some((node.tap(TAP_BUFFER)?, node.tap(TAP_BUFFER)?)),
                false => None,
            },
        })
    }

    pub(super) fn attach(&self) -> Result<(), bus::RecvError> {
        self.plant.update_connections()?;
        self.estimate.update_connections()?;
        self.verdict.update_connections()?;
        self.fault.update_connections()?;
        if let Some((c, t)) = &self.esc {
            c.update_connections()?;
            t.update_connections()?;
        }
        Ok(())
    }
}
