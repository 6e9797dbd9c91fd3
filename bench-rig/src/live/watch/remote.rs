//! `bench watch --connect`: the console fed by a rig's Zenoh gateway instead of the local bus.

use std::process::ExitCode;
use std::time::Duration;

use zenoh::Wait;

use super::{Injector, console, run_info, schedule};
use crate::exit::CliError;
use crate::net::remote::{Refusal, pick, send, session};
use crate::net::{self, RunInfo, key};

/// `bench watch --connect`: the console on a run of another host, fed by its gateway.
pub fn watch(args: &super::WatchArgs) -> Result<ExitCode, CliError> {
    let target = pick(&args.zenoh, args.rig.as_deref(), args.run.as_deref())?;
    // The rig's paths, for the screen: the texts came with the answer.
    let dir = target.run.scenario_path.parent().map(std::path::Path::to_path_buf).unwrap_or_default();
    let s = target.scenario(&dir)?;
    let info = run_info(&target.run, &s);
    let mut model =
        super::model::Model::new(info, &schedule(&target.run, &s), args.window_s).map_err(anyhow::Error::from)?;
    let session = session(&args.zenoh)?;
    let selector = key(&target.rig, &target.run.run_id, "**");
    let sub = session
        .declare_subscriber(&selector)
        .with(zenoh::handlers::FifoChannel::new(1 << 15))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to {selector}: {e}"))?;
    let mut feed = Remote {
        sub: Some(sub),
        target: target.clone(),
        heard: std::time::Instant::now(),
        received: 0,
        lost: 0,
        next: None,
    };
    let (s2, t2) = (session.clone(), target.clone());
    let injector = Injector::spawn(move |kind, at_s| {
        send(&s2, &t2, &kind, at_s).map_err(|r| match r {
            Refusal::Refused(w) | Refusal::NoAnswer(w) => w,
        })
    });
    let r = console(&mut model, &mut feed, &injector);
    // The subscriber goes first: samples that reach a closing session are logged as errors.
    drop(feed);
    let _ = session.close().wait();
    r
}

/// A run on another host, heard through its gateway.
struct Remote {
    sub: Option<zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>>,
    target: RunInfo,
    heard: std::time::Instant,
    received: u64,
    /// Plant cycles that never arrived (a slow link drops at the gateway).
    lost: u64,
    next: Option<u64>,
}

impl super::Feed for Remote {
    fn drain(&mut self, m: &mut super::model::Model, now: std::time::Instant) -> anyhow::Result<()> {
        use hil_harness::wire::{EscTelemetry, PlantSample, SafetyVerdict};
        let Some(sub) = &self.sub else { return Ok(()) };
        // A frame's worth at most: a flood must not stop the screen and the keys.
        for _ in 0..4 * hil_harness::bus::LIVE_BUFFER {
            let Ok(Some(s)) = sub.try_recv() else { break };
            let k = s.key_expr().as_str();
            let topic = net::parts(k).map_or("", |(_, _, t)| t);
            let bytes = s.payload().to_bytes();
            self.heard = now;
            // A sample that does not decode is counted and skipped, not the console's end.
            let ok = match topic {
                "plant" => net::decode::<PlantSample>(&bytes).map(|p| {
                    if let Some(n) = self.next {
                        self.lost += p.header.cycle.saturating_sub(n);
                    }
                    self.next = Some(p.header.cycle.saturating_add(1));
                    m.on_plant(&p, now);
                }),
                "verdict" => net::decode::<SafetyVerdict>(&bytes).map(|v| m.on_verdict(&v)),
                "fault" => net::decode(&bytes).map(|f| m.on_fault(&f)),
                "esc/telemetry" => net::decode::<EscTelemetry>(&bytes).map(|t| m.on_esc(&t)),
                _ => continue,
            };
            match ok {
                Ok(()) => self.received += 1,
                Err(_) => self.lost += 1,
            }
        }
        m.lost_and_received(self.lost, self.received);
        Ok(())
    }

    fn over(&self, m: &super::model::Model) -> Option<String> {
        let rig = &self.target.rig;
        if m.final_seen {
            return Some(format!(
                "completed (last sample seen); its summary is on rig {rig} in {}",
                m.info.out.display()
            ));
        }
        (self.heard.elapsed() > Duration::from_secs(3)).then(|| format!("rig {rig}'s gateway went silent for 3 s"))
    }

    fn leave(&mut self) {
        self.sub = None;
    }

    fn summary(&self, _: &super::model::Model) -> Option<serde_json::Value> {
        None
    }

    fn summary_lost(&self, _: &super::model::Model) -> bool {
        false
    }

    fn stop(&self, _: &mut super::model::Model, ui: &mut super::keys::Ui) {
        ui.status = Some((
            format!("stopping is the rig's ({}): Ctrl-C there; a remote console injects faults only", self.target.rig),
            true,
        ));
    }
}
