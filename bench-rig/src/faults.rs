//! The fault client: how `bench inject`, the console's keys, a Foxglove client and the
//! Zenoh gateway check a fault against a running bench and hand it to the run's fault
//! injector, which stamps it with the cycle it applies at.

use std::time::Duration;

use anyhow::{Context, bail};
use hil_harness::bus::{Backpressure, BusConfig, RecvError, RoleNode, SubscriberOptions, WaitStrategy};
use hil_harness::config::scenario::{FaultKind, validate_fault};
use hil_harness::wire::{FaultCommand, OperatorCommand, Role};

use crate::registry::RunEntry;

/// A client's fault: JSON with the fields of a scenario `[[fault]]` table, `at_s` left out.
pub fn parse_fault(payload: &[u8]) -> anyhow::Result<FaultKind> {
    let text = std::str::from_utf8(payload).context("the message is not UTF-8 JSON")?;
    serde_json::from_str::<FaultKind>(text).with_context(|| format!("`{}` is not a fault", text.trim()))
}

/// The checks a scenario file's fault gets, against the running bench: the same for
/// `bench inject`, the console's keys and a Foxglove client.
pub fn validate(entry: &RunEntry, kind: &FaultKind) -> anyhow::Result<()> {
    validate_fault(kind, entry.n_rotors).map_err(|(field, msg)| {
        anyhow::anyhow!("{field}: {msg} (run {} has {} rotors)", entry.run_id, entry.n_rotors)
    })?;
    if kind.acts_on_escs() && !entry.can {
        bail!("{kind:?}: run {} has no [can] table, so no virtual ESC to act on", entry.run_id);
    }
    Ok(())
}

/// A requested application time: finite, not negative, and before the run's end.
pub fn validate_at(entry: &RunEntry, t_s: f64) -> anyhow::Result<()> {
    let end = entry.cycles as f64 / f64::from(entry.rate_hz.max(1));
    if !(t_s.is_finite() && t_s >= 0.0) {
        bail!("--at-s {t_s}: must be a finite time ≥ 0 s");
    }
    if entry.cycles > 0 && t_s >= end {
        bail!("--at-s {t_s}: run {} ends at t = {end} s", entry.run_id);
    }
    Ok(())
}

/// Send the command and wait until the fault injector has stamped it with a cycle: the
/// publisher must outlive the delivery, and the operator learns when the fault lands.
/// Validate `kind` against the run first ([`validate_fault`]).
pub fn send(run_id: &str, kind: &FaultKind) -> anyhow::Result<u64> {
    send_at(run_id, kind, None)
}

/// [`send`], to apply at simulated time `at_s` (the cycle a scenario file's `at_s` would
/// give) or, if that has passed or is `None`, at the next cycle. Check `at_s` with
/// [`validate_at`] first.
pub fn send_at(run_id: &str, kind: &FaultKind, at_s: Option<f64>) -> anyhow::Result<u64> {
    let b = BusConfig::for_run(run_id)?;
    let node = RoleNode::create(&b, Role::Operator)?;
    let stamped = node.subscriber::<FaultCommand>(SubscriberOptions::default())?;
    let publisher = node.publisher::<OperatorCommand>(Backpressure::default())?;
    publisher.wait_for_subscribers(1, Duration::from_secs(2)).context("the run's fault injector does not listen")?;
    let mut cmd = FaultCommand::from_kind(0, kind);
    // The injector reads a requested time from t_sim_ns; 0 is "next cycle".
    cmd.header.t_sim_ns = at_s.map_or(0, |t| (t * 1e9).round() as u64);
    let delivered = publisher.publish(&mut OperatorCommand { fault: cmd })?;
    if delivered == 0 {
        bail!("the fault injector of run {run_id} did not take the command");
    }
    let deadline = std::time::Instant::now() + Duration::from_secs(3);
    while std::time::Instant::now() < deadline {
        match stamped.recv(WaitStrategy::Block, Duration::from_millis(100)) {
            Ok(f) if f.kind == cmd.kind && f.index == cmd.index && f.values == cmd.values && f.header.cycle > 0 => {
                return Ok(f.header.cycle);
            }
            Ok(_) | Err(RecvError::Timeout { .. }) => {}
            Err(e) => return Err(e.into()),
        }
    }
    bail!("run {run_id}: the fault injector did not confirm the command within 3 s (is the run still going?)")
}
