//! `bench gateway`: a running bench on Zenoh. An onlooker like the Foxglove server: it reads
//! the run's live tap ([`LiveSubscriber`]: lossy, no wake-up to anyone), so neither a slow
//! network nor a dead gateway can hold up the chain; Zenoh's puts drop under congestion.
//! Faults from Zenoh get the checks of `bench inject` and go through the fault injector.

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use clap::Args;
use hil_harness::bus::{self, BusConfig, LiveSubscriber, RoleNode};
use hil_harness::config::scenario::FaultKind;
use hil_harness::wire::{
    DisturbanceEstimate, EscCommand, EscTelemetry, FaultCommand, PlantSample, Role, SafetyVerdict,
};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use super::{RunInfo, Wire, check_rig, default_rig, encoding, key};
use crate::exit::CliError;
use crate::faults::{send_at, validate, validate_at};
use crate::registry::RunEntry;
use crate::registry::pick_run;

/// How long, at most, the gateway holds a real-time run's first samples for a first subscriber.
const FIRST_SUBSCRIBER: Duration = Duration::from_secs(1);

#[derive(Debug, Args)]
pub struct GatewayArgs {
    /// Run id (see `bench list`); may be left out when exactly one bench is running.
    #[arg(long, value_parser = hil_harness::bus::parse_run_id)]
    pub run: Option<String>,
    /// Rig name, the second part of every key (default: this host's name).
    #[arg(long)]
    pub rig: Option<String>,
    /// Zenoh endpoint to listen on (repeatable; default tcp/127.0.0.1:7447, loopback only).
    /// Another host reaches the rig only on an address such as tcp/0.0.0.0:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    #[command(flatten)]
    pub zenoh: super::ZenohArgs,
}

/// One topic: the run's live tap in, a Zenoh publisher out.
struct Forward<T: Wire> {
    tap: LiveSubscriber<T>,
    out: zenoh::pubsub::Publisher<'static>,
    /// The first cycle put (a gateway started beside a running bench joins it there).
    first: Option<u64>,
}

impl<T: Wire> Forward<T> {
    fn new(node: &RoleNode, session: &zenoh::Session, rig: &str, run_id: &str) -> anyhow::Result<Self> {
        let out = session
            .declare_publisher(key(rig, run_id, T::KEY))
            .encoding(encoding::<T>())
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring {}: {e}", key(rig, run_id, T::KEY)))?;
        Ok(Forward { tap: LiveSubscriber::create(node)?, out, first: None })
    }

    /// Puts what is queued; returns how many, and whether the run's last sample was one.
    fn pump(&mut self) -> anyhow::Result<(u64, bool)> {
        let (mut n, mut last) = (0, false);
        loop {
            let next = if T::PER_CYCLE { self.tap.try_recv_cycle()? } else { self.tap.try_recv()? };
            let Some(s) = next else { break };
            self.out.put(bytemuck::bytes_of(&s).to_vec()).wait().map_err(|e| anyhow::anyhow!("zenoh put: {e}"))?;
            last |= s.header().is_final();
            self.first.get_or_insert(s.header().cycle);
            n += 1;
        }
        Ok((n, last))
    }
}

struct Forwards {
    plant: Forward<PlantSample>,
    estimate: Forward<DisturbanceEstimate>,
    verdict: Forward<SafetyVerdict>,
    fault: Forward<FaultCommand>,
    esc_command: Forward<EscCommand>,
    esc_telemetry: Forward<EscTelemetry>,
}

impl Forwards {
    fn new(node: &RoleNode, session: &zenoh::Session, rig: &str, id: &str) -> anyhow::Result<Self> {
        Ok(Forwards {
            plant: Forward::new(node, session, rig, id)?,
            estimate: Forward::new(node, session, rig, id)?,
            verdict: Forward::new(node, session, rig, id)?,
            fault: Forward::new(node, session, rig, id)?,
            esc_command: Forward::new(node, session, rig, id)?,
            esc_telemetry: Forward::new(node, session, rig, id)?,
        })
    }

    /// Returns the samples put and whether the plant's last one was among them.
    fn pump(&mut self) -> anyhow::Result<(u64, bool)> {
        let (n, last) = self.plant.pump()?;
        let mut total = n;
        total += self.estimate.pump()?.0;
        total += self.verdict.pump()?.0;
        total += self.fault.pump()?.0;
        total += self.esc_command.pump()?.0;
        total += self.esc_telemetry.pump()?.0;
        Ok((total, last))
    }

    /// Samples the tap lost: cycle gaps on the per-cycle topics.
    fn lost(&self) -> u64 {
        self.plant.tap.lost() + self.estimate.tap.lost() + self.verdict.tap.lost() + self.esc_command.tap.lost()
    }
}

/// A fault from Zenoh: a FaultCommand in its layout (its `t_sim_ns` the time to apply at, 0
/// for the next cycle), or JSON with the fields of a scenario `[[fault]]` table.
pub fn parse_inject(entry: &RunEntry, payload: &[u8]) -> anyhow::Result<(FaultKind, Option<f64>)> {
    if payload.first() == Some(&b'{') {
        return Ok((crate::faults::parse_fault(payload)?, None));
    }
    let cmd = super::decode::<FaultCommand>(payload)
        .context("a fault is a hil/FaultCommand/v1 in its layout, or a JSON [[fault]] table")?;
    let kind = cmd.to_kind(entry.n_rotors).map_err(|e| anyhow::anyhow!("{e}"))?;
    let at_s = (cmd.header.t_sim_ns > 0).then_some(cmd.header.t_sim_ns as f64 * 1e-9);
    Ok((kind, at_s))
}

/// Checks and sends one fault: the cycle it applies at.
fn inject(entry: &RunEntry, payload: &[u8]) -> anyhow::Result<(FaultKind, u64)> {
    let (kind, at_s) = parse_inject(entry, payload)?;
    validate(entry, &kind)?;
    if let Some(t) = at_s {
        validate_at(entry, t)?;
    }
    Ok((kind, send_at(&entry.run_id, &kind, at_s)?))
}

/// Faults from Zenoh, queried or put, taken one at a time (each waits for the injector's
/// stamp): the outcome is logged, a refusal counted.
struct Faults {
    entry: RunEntry,
    counts: Arc<Counts>,
    one: Mutex<()>,
}

impl Faults {
    /// The fault and the cycle it applies at, or the refusal's line.
    fn take(&self, payload: &[u8]) -> Result<(FaultKind, u64), String> {
        let r = {
            let _one = self.one.lock();
            inject(&self.entry, payload)
        };
        match r {
            Ok((kind, cycle)) => {
                println!("gateway: fault from Zenoh: {kind:?} applies at plant cycle {cycle}");
                Ok((kind, cycle))
            }
            Err(e) => {
                self.counts.refused.fetch_add(1, Ordering::Relaxed);
                let m = format!("refused a fault from Zenoh: {}", crate::exit::error_line(&e));
                eprintln!("gateway: {m}");
                Err(m)
            }
        }
    }
}

/// The gateway's shared counts, for `…/info` and the last line.
struct Counts {
    published: AtomicU64,
    lost: AtomicU64,
    refused: AtomicU64,
    ended: AtomicBool,
    /// `…/info` as of the start; the counts are filled in on each answer.
    base: RunInfo,
}

impl Counts {
    fn new(rig: &str, entry: &RunEntry) -> anyhow::Result<Self> {
        let read = |p: &std::path::Path| std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()));
        let s = hil_harness::Scenario::load(&entry.scenario_path)
            .with_context(|| format!("run {}: its scenario {}", entry.run_id, entry.scenario_path.display()))?;
        let name = |p: &std::path::Path| p.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let base = RunInfo {
            rig: rig.to_string(),
            status: String::new(),
            published: 0,
            lost: 0,
            refused: 0,
            run: entry.clone(),
            scenario_file: name(&s.path),
            scenario_toml: read(&s.path)?,
            airframe_file: name(&s.airframe_path),
            airframe_toml: read(&s.airframe_path)?,
        };
        Ok(Counts {
            published: AtomicU64::new(0),
            lost: AtomicU64::new(0),
            refused: AtomicU64::new(0),
            ended: AtomicBool::new(false),
            base,
        })
    }

    fn info(&self) -> RunInfo {
        RunInfo {
            status: if self.ended.load(Ordering::Relaxed) { "ended" } else { "running" }.into(),
            published: self.published.load(Ordering::Relaxed),
            lost: self.lost.load(Ordering::Relaxed),
            refused: self.refused.load(Ordering::Relaxed),
            ..self.base.clone()
        }
    }
}

pub fn run(args: &GatewayArgs) -> Result<ExitCode, CliError> {
    if std::env::var_os(hil_harness::bus::PARENT_PID_ENV).is_some() {
        hil_harness::bus::die_with_parent(Role::Gateway).map_err(anyhow::Error::from)?;
    }
    let rig = args.rig.clone().unwrap_or_else(default_rig);
    check_rig(&rig).map_err(CliError::usage)?;
    // Loopback unless told otherwise: by --listen, or by the config file's own endpoints.
    let listen = match (args.listen.is_empty(), &args.zenoh.zenoh_config) {
        (true, None) => vec![super::DEFAULT_LISTEN.to_string()],
        _ => args.listen.clone(),
    };
    let config =
        super::config(args.zenoh.zenoh_config.as_deref(), &listen, &args.zenoh.connect).map_err(CliError::usage)?;
    let entry = pick_run(args.run.as_deref())?;
    crate::onlooker::keep_off_chain_cpu(&entry);
    let r = serve(&entry, &rig, config, &listen);
    // The last process of a run whose orchestrator died removes the run's files.
    hil_harness::bus::clean_up_if_orphaned(&entry.run_id);
    r?;
    Ok(ExitCode::SUCCESS)
}

fn serve(entry: &RunEntry, rig: &str, config: zenoh::Config, listen: &[String]) -> anyhow::Result<()> {
    let on = if listen.is_empty() { "the config file's endpoints".to_string() } else { listen.join(", ") };
    let session = super::open(config).with_context(|| format!("listening on {on}"))?;
    let node = RoleNode::create(&BusConfig::for_run(&entry.run_id)?, Role::Gateway)?;
    let id = entry.run_id.as_str();
    let mut fw = Forwards::new(&node, &session, rig, id)?;
    let counts = Arc::new(Counts::new(rig, entry)?);
    let _info = answer_info(&session, &key(rig, id, "info"), &counts)?;
    take_faults(&session, &key(rig, id, "inject"), entry, &counts)?;
    println!("gateway: run {id} on Zenoh as hil/{rig}/{id}/* (listening on {on})");
    wait_for_first_subscriber(entry, &fw.plant.out);
    forward(entry, &mut fw, &counts)?;
    let c = counts.info();
    let first = fw.plant.first.map_or_else(|| "-".into(), |c| c.to_string());
    println!(
        "gateway of run {id} (rig {rig}): {} samples published from plant cycle {first}, {} lost to a slow gateway, {} \
         faults refused",
        c.published, c.lost, c.refused
    );
    let _ = session.close().wait();
    Ok(())
}

fn zerr(what: &str) -> impl FnOnce(zenoh::Error) -> anyhow::Error + '_ {
    move |e| anyhow::anyhow!("declaring {what}: {e}")
}

/// `…/info` answered from the counts as they are; kept while the returned queryable lives.
fn answer_info(
    session: &zenoh::Session,
    info_key: &str,
    counts: &Arc<Counts>,
) -> anyhow::Result<zenoh::query::Queryable<()>> {
    let (counts, k) = (counts.clone(), info_key.to_string());
    session
        .declare_queryable(info_key)
        .callback(move |q| {
            let body = serde_json::to_vec(&counts.info()).expect("info serialises");
            let _ = q.reply(&k, body).encoding(zenoh::bytes::Encoding::APPLICATION_JSON).wait();
        })
        .wait()
        .map_err(zerr(info_key))
}

/// Faults wait seconds for the injector's stamp: one thread takes them in turn, off Zenoh's
/// own threads. A query hears the cycle or why not; a put is answered in the log.
fn take_faults(
    session: &zenoh::Session,
    inject_key: &str,
    entry: &RunEntry,
    counts: &Arc<Counts>,
) -> anyhow::Result<()> {
    let queries = session.declare_queryable(inject_key).wait().map_err(zerr(inject_key))?;
    let puts = session.declare_subscriber(inject_key).wait().map_err(zerr(inject_key))?;
    let faults = Arc::new(Faults { entry: entry.clone(), counts: counts.clone(), one: Mutex::new(()) });
    {
        let (faults, k) = (faults.clone(), inject_key.to_string());
        std::thread::Builder::new().name("inject-query".into()).spawn(move || {
            while let Ok(q) = queries.recv() {
                let payload = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
                let _ = match faults.take(&payload) {
                    Ok((kind, cycle)) => {
                        let body = serde_json::json!({ "cycle": cycle, "fault": format!("{kind:?}") }).to_string();
                        q.reply(&k, body).encoding(zenoh::bytes::Encoding::APPLICATION_JSON).wait()
                    }
                    Err(m) => q.reply_err(m).wait(),
                };
            }
        })?;
    }
    std::thread::Builder::new().name("inject-put".into()).spawn(move || {
        while let Ok(s) = puts.recv() {
            let _ = faults.take(&s.payload().to_bytes());
        }
    })?;
    Ok(())
}

/// In real time a recorder or console that reconnects as the run begins hears it from
/// cycle 0: the tap holds the first samples while a subscriber's interest arrives (for
/// 80 % of what its queue holds). Lockstep outruns any queue: no wait.
fn wait_for_first_subscriber(entry: &RunEntry, plant: &zenoh::pubsub::Publisher<'static>) {
    let hold = match entry.clock {
        Some(crate::roles::Clock::Realtime) => FIRST_SUBSCRIBER
            .min(Duration::from_secs_f64(0.8 * bus::LIVE_BUFFER as f64 / f64::from(entry.rate_hz.max(1)))),
        _ => Duration::ZERO,
    };
    let t = Instant::now();
    while t.elapsed() < hold && !plant.matching_status().wait().is_ok_and(|m| m.matching()) {
        if bus::stop_requested() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Puts what the taps hold until the run is over for an onlooker.
fn forward(entry: &RunEntry, fw: &mut Forwards, counts: &Counts) -> anyhow::Result<()> {
    let mut ended = None::<Instant>;
    loop {
        let (n, last) = fw.pump()?;
        counts.published.fetch_add(n, Ordering::Relaxed);
        counts.lost.store(fw.lost(), Ordering::Relaxed);
        if last {
            counts.ended.store(true, Ordering::Relaxed);
            ended.get_or_insert_with(Instant::now);
        }
        if crate::onlooker::onlooker_done(entry, ended) {
            // What the tap still holds goes out first (a run's last samples, at SIGTERM).
            counts.published.fetch_add(fw.pump()?.0, Ordering::Relaxed);
            return Ok(());
        }
        if n == 0 {
            // Off the chain's CPU; 0.2 ms keeps the tap's delay small against a 1-ms cycle.
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}
