//! `bench foxglove`: serves a running bench over the Foxglove WebSocket protocol with the
//! official SDK, so the Foxglove app plots it live and shows it in 3D. It is an onlooker: it
//! reads the run's live tap ([`bus::LiveSubscriber`]), which loses samples rather than wait,
//! and the SDK drops a slow client's oldest messages, so no client can slow the bench.
//! Clients may publish faults on `/inject` (JSON, the fields of a scenario `[[fault]]` table
//! without `at_s`); they get the same checks as `bench inject` and apply at once.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use clap::Args;
use foxglove::websocket::{Capability, Client, ClientChannel, ServerListener, Status};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use hil_harness::Scenario;
use hil_harness::bus::{BusConfig, LiveSubscriber, RoleNode};
use hil_harness::wire::{
    DisturbanceEstimate, EscCommand, EscTelemetry, FaultCommand, PlantSample, Role, SafetyVerdict,
};

use crate::exit::CliError;
use crate::faults::{parse_fault, send, validate};
use crate::registry::RunEntry;
use crate::registry::pick_run;
use bench_record::channels::{self, Channel, RunClock, RunStream};
use bench_record::wellknown::{self, Level};

/// Foxglove's usual port, on loopback: opening the bench to a network is explicit.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:8765";
/// The topic clients publish faults on.
pub const INJECT_TOPIC: &str = "/inject";
/// Messages queued per client before the SDK drops the oldest (about 2 s at 1 kHz).
const CLIENT_BACKLOG: usize = 8192;

#[derive(Debug, Args)]
pub struct FoxgloveArgs {
    /// Run id (see `bench list`); may be left out when exactly one bench is running.
    #[arg(long, value_parser = hil_harness::bus::parse_run_id)]
    pub run: Option<String>,
    /// Address to listen on, HOST:PORT. Another machine reaches it only on a non-loopback
    /// address such as 0.0.0.0:8765.
    #[arg(long, default_value = DEFAULT_LISTEN)]
    pub listen: String,
}

/// `--listen` checked: an IP address and a port.
pub fn parse_listen(s: &str) -> Result<SocketAddr, String> {
    s.parse::<SocketAddr>().map_err(|_| format!("`{s}` is not HOST:PORT with an IP address (e.g. {DEFAULT_LISTEN})"))
}

/// The run's live tap, one subscriber per recorded topic.
struct Tap {
    plant: LiveSubscriber<PlantSample>,
    estimate: LiveSubscriber<DisturbanceEstimate>,
    verdict: LiveSubscriber<SafetyVerdict>,
    fault: LiveSubscriber<FaultCommand>,
    esc_command: LiveSubscriber<EscCommand>,
    esc_telemetry: LiveSubscriber<EscTelemetry>,
}

impl Tap {
    fn attach(node: &RoleNode) -> anyhow::Result<Self> {
        Ok(Tap {
            plant: LiveSubscriber::create(node)?,
            estimate: LiveSubscriber::create(node)?,
            verdict: LiveSubscriber::create(node)?,
            fault: LiveSubscriber::create(node)?,
            esc_command: LiveSubscriber::create(node)?,
            esc_telemetry: LiveSubscriber::create(node)?,
        })
    }

    /// Turns what is queued into the recording's messages; the per-cycle topics count their
    /// gaps as lost. Returns the samples read and whether the plant's last one was among them.
    fn drain(&mut self, stream: &mut RunStream, out: &mut Vec<channels::Message>) -> anyhow::Result<(usize, bool)> {
        let (mut n, mut last) = (0, false);
        while let Some(p) = self.plant.try_recv_cycle()? {
            stream.plant(&p, out);
            last |= p.header.is_final();
            n += 1;
        }
        while let Some(e) = self.estimate.try_recv_cycle()? {
            stream.estimate(&e, out);
            n += 1;
        }
        while let Some(v) = self.verdict.try_recv_cycle()? {
            stream.verdict(&v, out);
            n += 1;
        }
        while let Some(f) = self.fault.try_recv()? {
            stream.fault(&f, out);
            n += 1;
        }
        while let Some(c) = self.esc_command.try_recv_cycle()? {
            stream.esc_command(&c, out);
            n += 1;
        }
        while let Some(t) = self.esc_telemetry.try_recv()? {
            stream.esc_telemetry(&t, out);
            n += 1;
        }
        Ok((n, last))
    }

    fn lost(&self) -> u64 {
        self.plant.lost() + self.estimate.lost() + self.verdict.lost() + self.esc_command.lost()
    }
}

/// Client publishes, handed from the SDK's tasks to the injecting thread.
struct Inbox {
    tx: std::sync::Mutex<mpsc::Sender<(Client, Vec<u8>)>>,
    refused: Arc<AtomicU64>,
}

impl ServerListener for Inbox {
    fn on_message_data(&self, client: Client, channel: &ClientChannel, payload: &[u8]) {
        if channel.topic != INJECT_TOPIC {
            self.refused.fetch_add(1, Ordering::Relaxed);
            client.send_status(Status::error(format!(
                "refused: topic {} is not {INJECT_TOPIC}; this bench takes faults only there",
                channel.topic
            )));
            return;
        }
        if let Ok(tx) = self.tx.lock() {
            let _ = tx.send((client, payload.to_vec()));
        }
    }
}

/// Turns client publishes into faults, one at a time (each waits for the injector's stamp).
fn injector(entry: RunEntry, rx: mpsc::Receiver<(Client, Vec<u8>)>, log: Arc<RawChannel>, refused: Arc<AtomicU64>) {
    let line = |level, m: &str| {
        let now = bench_record::time::utc_now_ns();
        (wellknown::log(now, level, "foxglove", m).to_string().into_bytes(), now)
    };
    for (client, payload) in rx {
        let outcome = parse_fault(&payload).and_then(|kind| {
            validate(&entry, &kind)?;
            let cycle = send(&entry.run_id, &kind)?;
            Ok((kind, cycle))
        });
        let (status, line) = match outcome {
            Ok((kind, cycle)) => {
                let m =
                    format!("fault from Foxglove client {:?}: {kind:?} applies at plant cycle {cycle}", client.id());
                (Status::info(m.clone()), line(Level::Info, &m))
            }
            Err(e) => {
                refused.fetch_add(1, Ordering::Relaxed);
                let m = format!("refused a fault from Foxglove client {:?}: {e:#}", client.id());
                tracing::warn!("{m}");
                (Status::error(m.clone()), line(Level::Error, &m))
            }
        };
        client.send_status(status);
        log.log_with_meta(&line.0, PartialMetadata { log_time: Some(line.1) });
    }
}

pub fn run(args: &FoxgloveArgs) -> Result<ExitCode, CliError> {
    let addr = parse_listen(&args.listen).map_err(|e| CliError::usage(anyhow::anyhow!("--listen {e}")))?;
    if std::env::var_os(hil_harness::bus::PARENT_PID_ENV).is_some() {
        hil_harness::bus::die_with_parent(Role::Foxglove).map_err(anyhow::Error::from)?;
    }
    let entry = pick_run(args.run.as_deref())?;
    crate::onlooker::keep_off_chain_cpu(&entry);
    let scenario = Scenario::load(&entry.scenario_path)
        .with_context(|| format!("run {}: reading its scenario", entry.run_id))
        .map_err(CliError::from)?;
    let r = serve(&entry, &scenario, addr);
    // The last process of a run whose orchestrator died removes the run's files.
    hil_harness::bus::clean_up_if_orphaned(&entry.run_id);
    r?;
    Ok(ExitCode::SUCCESS)
}

fn serve(entry: &RunEntry, scenario: &Scenario, addr: SocketAddr) -> anyhow::Result<()> {
    let node = RoleNode::create(&BusConfig::for_run(&entry.run_id)?, Role::Foxglove)?;
    let ctx = Context::new();
    // The recording's channels, schemas, bodies and log times: one RunStream makes both.
    let clock = RunClock { start_utc_ns: entry.started_utc_ns, dt_ns: scenario.dt_ns() };
    let mut stream = RunStream::new(&scenario.airframe, clock);
    let mut chans = BTreeMap::new();
    for c in channels::channels(entry.n_rotors) {
        if matches!(c.channel, Channel::EscCommand | Channel::EscTelemetry) && !entry.can {
            continue;
        }
        let raw = ChannelBuilder::new(c.topic)
            .message_encoding(c.message_encoding)
            .schema(Schema::new(c.schema_name, c.schema_encoding, c.schema))
            .context(&ctx)
            .build_raw()?;
        chans.insert(c.channel, raw);
    }
    let log = chans.get(&Channel::Log).cloned().context("no /log channel")?;
    let mut tap = Tap::attach(&node)?;

    let (tx, rx) = mpsc::channel();
    let refused = Arc::new(AtomicU64::new(0));
    let inbox = Arc::new(Inbox { tx: std::sync::Mutex::new(tx), refused: refused.clone() });
    let server = WebSocketServer::new()
        .name(format!("hil-bench run {}", entry.run_id))
        .bind(addr.ip().to_string(), addr.port())
        .capabilities([Capability::ClientPublish])
        .supported_encodings(["json"])
        .message_backlog_size(CLIENT_BACKLOG)
        .listener(inbox)
        .context(&ctx)
        .start_blocking()
        .with_context(|| format!("cannot serve Foxglove on {addr}"))?;
    {
        let (entry, log, refused) = (entry.clone(), log.clone(), refused.clone());
        std::thread::Builder::new().name("inject".into()).spawn(move || injector(entry, rx, log, refused))?;
    }
    println!(
        "Foxglove: ws://{}:{} serves run {} (Foxglove app: Open connection → Foxglove WebSocket)",
        addr.ip(),
        server.port(),
        entry.run_id
    );

    let mut out = Vec::new();
    let mut ended = None::<Instant>;
    let mut read = 0u64;
    loop {
        out.clear();
        let (n, last) = tap.drain(&mut stream, &mut out)?;
        read += n as u64;
        for m in &out {
            if let Some(c) = chans.get(&m.channel) {
                c.log_with_meta(&m.data, PartialMetadata { log_time: Some(m.log_time_ns) });
            }
        }
        if last {
            ended.get_or_insert_with(Instant::now);
        }
        // A run that ended (or whose orchestrator is gone) has nothing more to show.
        if crate::onlooker::onlooker_done(entry, ended) {
            break;
        }
        if n == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    println!(
        "Foxglove server of run {}: {read} samples read, {} lost to a slow server, {} client faults refused",
        entry.run_id,
        tap.lost(),
        refused.load(Ordering::Relaxed)
    );
    server.stop().detach_all();
    Ok(())
}
