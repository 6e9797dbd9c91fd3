//! `bench record --connect`: a lab server's recorder. Every run a gateway puts on Zenoh
//! becomes a run folder here (`<out>/<rig>/<run-id>/`: `run.mcap` and `summary.json`, with
//! the scenario and airframe files in `inputs/`), written by the same recorder as on the rig.
//! It joins a run at the first sample it hears; cycle gaps (a slow network, a late start)
//! are counted, never waited for: the rig does not know it is there.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use clap::Args;
use hil_harness::wire::{
    DisturbanceEstimate, EscCommand, EscTelemetry, FaultCommand, PlantSample, SafetyVerdict, verdict_reason,
};
use serde::Serialize;
use sim_plant::closed_loop::{Summariser, Summary, TracePoint, contact_of};
use zenoh::Wait;

use super::{RunInfo, Wire, ZenohArgs, decode, key, parts};
use crate::exit::CliError;
use bench_record::channels::RunClock;
use bench_record::record::{self, Recorder};

#[derive(Debug, Args)]
pub struct RecordArgs {
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Only this rig's runs (default: every rig behind --connect).
    #[arg(long)]
    pub rig: Option<String>,
    /// Where the run folders go: <OUT>/<rig>/<run-id>/.
    #[arg(long, default_value = "runs/remote")]
    pub out: PathBuf,
    /// Stop once this many runs are recorded (default: record until stopped).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub runs: Option<u64>,
}

/// A run that ends without its last sample (the rig or the network went away) is closed
/// after this much silence.
const SILENCE: Duration = Duration::from_secs(3);
/// How long a closed run's stragglers are ignored (then it is forgotten: the set stays small).
const FORGET: Duration = Duration::from_secs(60);
/// Samples kept for pairing plant with verdict (4 s at 1 kHz).
const PAIRING: usize = 4096;

/// `summary.json` of a remote recording: the run's summary as the samples say, and what
/// reached this host.
#[derive(Debug, Serialize)]
struct RemoteSummary {
    #[serde(flatten)]
    summary: Summary,
    run_id: String,
    rig: String,
    recorded_by: &'static str,
    /// The first plant cycle heard, and the plant cycles missing after it.
    first_cycle: Option<u64>,
    lost: u64,
    /// Estimate and verdict samples missing (their own cycle gaps).
    lost_samples: u64,
    messages: u64,
    /// "completed" (the plant's last sample arrived) or "silent" (it stopped arriving).
    ended: &'static str,
    /// Verdicts: arrival here − publish on the rig (CLOCK_MONOTONIC of both), the gateway's
    /// end-to-end latency. Meaningful only when both share one clock (one machine, or its
    /// network namespaces); across machines the clocks differ.
    publish_to_here: bench_record::summary::Latency,
}

/// One run being recorded.
struct Active {
    info: RunInfo,
    scenario: hil_harness::Scenario,
    dir: PathBuf,
    recorder: Recorder,
    trace: Summariser,
    plants: VecDeque<PlantSample>,
    verdicts: VecDeque<SafetyVerdict>,
    last_plant: Option<PlantSample>,
    invalid: u64,
    /// The next cycle expected per per-cycle topic (plant, estimate, verdict, ESC command).
    next: [Option<u64>; 4],
    first_cycle: Option<u64>,
    /// Cycle gaps per topic, as `next`.
    gaps: [u64; 4],
    heard: Instant,
    done: bool,
    latency: hdrhistogram::Histogram<u64>,
}

impl Active {
    fn start(info: RunInfo, out: &std::path::Path) -> anyhow::Result<Self> {
        let dir = out.join(&info.rig).join(&info.run.run_id);
        let scenario = info.write_inputs(&dir.join("inputs"))?;
        let clock = match info.run.clock {
            Some(crate::roles::Clock::Lockstep) => "lockstep",
            _ => "realtime",
        };
        let ri = record::RunInfo {
            run_id: info.run.run_id.clone(),
            clock: clock.into(),
            command_line: std::env::args().collect::<Vec<_>>().join(" "),
            time: RunClock { start_utc_ns: info.run.started_utc_ns, dt_ns: scenario.dt_ns() },
        };
        let recorder = Recorder::create(&dir.join("run.mcap"), &scenario, &ri)?;
        let trace = Summariser::new(&scenario);
        Ok(Active {
            info,
            scenario,
            dir,
            recorder,
            trace,
            plants: VecDeque::new(),
            verdicts: VecDeque::new(),
            last_plant: None,
            invalid: 0,
            next: [None; 4],
            first_cycle: None,
            gaps: [0; 4],
            heard: Instant::now(),
            done: false,
            // 1 ns to 60 s, as a run's monitor path.
            latency: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("static bounds"),
        })
    }

    /// Counts the cycles skipped on per-cycle topic `i` (a cycle from the network may be
    /// anything: no overflow).
    fn gap(&mut self, i: usize, cycle: u64) {
        if let Some(n) = self.next[i] {
            self.gaps[i] += cycle.saturating_sub(n);
        }
        self.next[i] = Some(cycle.saturating_add(1));
    }

    fn sample(&mut self, topic: &str, bytes: &[u8]) -> anyhow::Result<()> {
        self.heard = Instant::now();
        match topic {
            PlantSample::KEY => {
                let p: PlantSample = decode(bytes)?;
                self.first_cycle.get_or_insert(p.header.cycle);
                self.gap(0, p.header.cycle);
                self.recorder.plant(&p)?;
                self.done |= p.header.is_final();
                self.plants.push_back(p);
                // Verdicts that never come must not make the queue grow with the run.
                if self.plants.len() > PAIRING {
                    self.plants.pop_front();
                }
                self.last_plant = Some(p);
                self.pair();
            }
            DisturbanceEstimate::KEY => {
                let e: DisturbanceEstimate = decode(bytes)?;
                self.gap(1, e.header.cycle);
                self.recorder.estimate(&e)?;
            }
            SafetyVerdict::KEY => {
                let v: SafetyVerdict = decode(bytes)?;
                let arrived = hil_harness::bus::monotonic_ns();
                self.latency.saturating_record(arrived.saturating_sub(v.header.t_pub_ns).max(1));
                self.gap(2, v.header.cycle);
                self.recorder.verdict(&v)?;
                self.invalid += u64::from(v.reason != verdict_reason::OK);
                self.verdicts.push_back(v);
                if self.verdicts.len() > PAIRING {
                    self.verdicts.pop_front();
                }
                self.pair();
            }
            FaultCommand::KEY => self.recorder.fault(&decode(bytes)?)?,
            EscCommand::KEY => {
                let c: EscCommand = decode(bytes)?;
                self.gap(3, c.header.cycle);
                self.recorder.esc_command(&c)?;
            }
            EscTelemetry::KEY => self.recorder.esc_telemetry(&decode(bytes)?)?,
            _ => {}
        }
        Ok(())
    }

    /// The summary pairs each verdict with its plant sample, as the rig does; Zenoh keeps
    /// the order within a key, not across keys.
    fn pair(&mut self) {
        while let (Some(p), Some(v)) = (self.plants.front(), self.verdicts.front()) {
            match p.header.cycle.cmp(&v.header.cycle) {
                std::cmp::Ordering::Equal => {
                    self.trace.push(&TracePoint::of(p, v));
                    self.plants.pop_front();
                    self.verdicts.pop_front();
                }
                std::cmp::Ordering::Less => {
                    self.plants.pop_front();
                }
                std::cmp::Ordering::Greater => {
                    self.verdicts.pop_front();
                }
            }
        }
    }

    /// Closes the recording (readable) and writes the summary; returns the line to print.
    fn finish(self) -> anyhow::Result<String> {
        let ended = if self.done { "completed" } else { "silent" };
        let contact = self.last_plant.as_ref().map_or(Default::default(), contact_of);
        let messages = self.recorder.finish()?;
        let summary = RemoteSummary {
            summary: self.trace.finish(&self.scenario, contact, self.invalid),
            run_id: self.info.run.run_id.clone(),
            rig: self.info.rig.clone(),
            recorded_by: "bench record",
            first_cycle: self.first_cycle,
            lost: self.gaps[0],
            lost_samples: self.gaps[1] + self.gaps[2] + self.gaps[3],
            messages,
            ended,
            publish_to_here: bench_record::summary::latency_of(&self.latency),
        };
        let path = self.dir.join("summary.json");
        std::fs::write(&path, serde_json::to_vec_pretty(&summary)?)
            .with_context(|| format!("writing {}", path.display()))?;
        let l = &summary.publish_to_here;
        Ok(format!(
            "recorded run {} (rig {}): {messages} messages from cycle {}, {} cycles lost, {ended}; verdict publish → \
             here p50 {:.1} µs, p99 {:.1} µs (one clock only on one machine); {}",
            summary.run_id,
            summary.rig,
            self.first_cycle.map_or_else(|| "-".into(), |c| c.to_string()),
            self.gaps[0],
            l.p50_us,
            l.p99_us,
            self.dir.display()
        ))
    }
}

pub fn run(args: &RecordArgs) -> Result<ExitCode, CliError> {
    if !args.zenoh.remote() {
        return Err(CliError::usage(anyhow::anyhow!(
            "bench record needs --connect ENDPOINT (a rig's gateway, e.g. tcp/192.168.1.20:7447) or --zenoh-config"
        )));
    }
    if let Some(r) = &args.rig {
        super::check_rig(r).map_err(CliError::usage)?;
    }
    let cancel = crate::exit::cancel_on_ctrl_c();
    let c =
        super::persistent_config(args.zenoh.zenoh_config.as_deref(), &args.zenoh.connect).map_err(CliError::usage)?;
    let session = super::open(c)?;
    let selector = key(args.rig.as_deref().unwrap_or("*"), "*", "**");
    // A deep queue: a slow disk makes Zenoh drop at the gateway, not here.
    let sub = session
        .declare_subscriber(&selector)
        .with(zenoh::handlers::FifoChannel::new(1 << 16))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to {selector}: {e}"))?;
    println!("bench record: recording every run on {selector} into {}", args.out.display());
    let mut runs = Runs::default();
    while !cancel.load(Ordering::Relaxed) {
        match sub.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(s)) => {
                if !runs.take(&session, &args.out, &s) {
                    continue;
                }
            }
            Ok(None) => {}
            Err(_) => break,
        }
        runs.close_ended();
        if args.runs.is_some_and(|n| runs.recorded >= n) {
            break;
        }
    }
    // Undeclared before the recordings close and well before the session does: closing a
    // session that samples still arrive for logs an ERROR from Zenoh for each of them.
    let _ = sub.undeclare().wait();
    runs.close_open();
    let _ = session.close().wait();
    if cancel.load(Ordering::Relaxed) {
        return Ok(ExitCode::from(130));
    }
    Ok(if runs.failed { ExitCode::FAILURE } else { ExitCode::SUCCESS })
}

/// The runs heard so far, by (rig, run id).
#[derive(Default)]
struct Runs {
    active: BTreeMap<(String, String), Active>,
    /// Runs closed (or refused) here, and when: a straggling sample must not open them again.
    closed: BTreeMap<(String, String), Instant>,
    recorded: u64,
    /// A recording could not be closed readable.
    failed: bool,
}

impl Runs {
    /// Records one sample, opening its run at the first one heard. False: the sample was
    /// skipped (not a run's, a closed run's, or one that cannot be recorded).
    fn take(&mut self, session: &zenoh::Session, out: &std::path::Path, s: &zenoh::sample::Sample) -> bool {
        let k = s.key_expr().as_str().to_string();
        let Some((rig, run, topic)) = parts(&k) else { return false };
        if matches!(topic, "info" | "inject") {
            return false;
        }
        let id = (rig.to_string(), run.to_string());
        if self.closed.contains_key(&id) {
            return false;
        }
        if !self.active.contains_key(&id) {
            let answer = info(session, rig, run).and_then(|i| {
                // The folder is named by the key; the answer must be about that run.
                anyhow::ensure!(
                    i.rig == rig && i.run.run_id == run,
                    "{k}: the answer is about run {} of rig {}",
                    i.run.run_id,
                    i.rig
                );
                Active::start(i, out)
            });
            match answer {
                Ok(a) => {
                    println!("bench record: run {run} (rig {rig}) → {}", a.dir.display());
                    self.active.insert(id.clone(), a);
                }
                Err(e) => {
                    eprintln!("bench record: cannot record run {run} (rig {rig}): {}", crate::exit::error_line(&e));
                    self.closed.insert(id, Instant::now());
                    return false;
                }
            }
        }
        let a = self.active.get_mut(&id).expect("inserted");
        if let Err(e) = a.sample(topic, &s.payload().to_bytes()) {
            eprintln!("bench record: run {run} (rig {rig}): {k}: {}", crate::exit::error_line(&e));
        }
        true
    }

    /// Closes the runs that are over: the plant's last sample came (and a moment for its
    /// verdict), or the run went silent.
    fn close_ended(&mut self) {
        let over: Vec<(String, String)> = self
            .active
            .iter()
            .filter(|(_, a)| {
                let quiet = a.heard.elapsed();
                (a.done && quiet > Duration::from_millis(300)) || quiet > SILENCE
            })
            .map(|(k, _)| k.clone())
            .collect();
        for id in over {
            let a = self.active.remove(&id).expect("listed");
            self.closed.insert(id, Instant::now());
            match a.finish() {
                Ok(line) => println!("bench record: {line}"),
                Err(e) => {
                    eprintln!("bench record: {}", crate::exit::error_line(&e));
                    self.failed = true;
                }
            }
            self.recorded += 1;
        }
        self.closed.retain(|_, at| at.elapsed() < FORGET);
    }

    /// Stopped: what is open is closed readable.
    fn close_open(&mut self) {
        for (_, a) in std::mem::take(&mut self.active) {
            match a.finish() {
                Ok(line) => println!("bench record: {line} (stopped)"),
                Err(e) => eprintln!("bench record: {}", crate::exit::error_line(&e)),
            }
        }
    }
}

/// The run's `…/info`, from its gateway.
fn info(session: &zenoh::Session, rig: &str, run: &str) -> anyhow::Result<RunInfo> {
    let k = key(rig, run, "info");
    let replies =
        session.get(&k).timeout(Duration::from_secs(3)).wait().map_err(|e| anyhow::anyhow!("querying {k}: {e}"))?;
    let r = replies.recv().map_err(|_| anyhow::anyhow!("no answer on {k}"))?;
    let sample = r.result().map_err(|e| anyhow::anyhow!("{k}: {:?}", e.payload().try_to_string()))?;
    serde_json::from_slice::<RunInfo>(&sample.payload().to_bytes()).with_context(|| format!("{k}: not a run"))
}
