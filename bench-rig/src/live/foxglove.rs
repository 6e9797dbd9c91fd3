//! `bench foxglove`: serves a running bench over the Foxglove WebSocket protocol with the
//! official SDK, so the Foxglove app plots it live and shows it in 3D. It is an onlooker: it
//! reads the run's live tap ([`bus::LiveSubscriber`]), which loses samples rather than wait,
//! and the SDK drops a slow client's oldest messages, so no client can slow the bench.
//! Clients may publish faults on `/inject` (JSON, the fields of a scenario `[[fault]]` table
//! without `at_s`); they get the same checks as `bench inject` and apply at once.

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
use hil_harness::bus::{self, BusConfig, LiveSubscriber, RoleNode};
use hil_harness::config::scenario::FaultKind;
use hil_harness::wire::{
    DisturbanceEstimate, EscCommand, EscTelemetry, FaultCommand, PlantSample, Role, SafetyVerdict, Topic,
};

use crate::cli::CliError;
use crate::cli::inject::{pick_run, send, validate};
use crate::run::channels::{self, Recordable, RunClock};
use crate::run::orchestrator::RunEntry;

/// Foxglove's usual port, on loopback: opening the bench to a network is explicit.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:8765";
/// The topic clients publish faults on.
pub const INJECT_TOPIC: &str = "/inject";
/// Messages queued per client before the SDK drops the oldest (about 1 s at 1 kHz).
const CLIENT_BACKLOG: usize = 8192;

#[derive(Debug, Args)]
pub struct FoxgloveArgs {
    /// Run id (see `bench list`); may be left out when exactly one bench is running.
    #[arg(long)]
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

/// One recorded topic, forwarded as the recording writes it ([`crate::run::channels`]).
struct Forward<T: Topic> {
    live: LiveSubscriber<T>,
    channel: Arc<RawChannel>,
}

impl<T: Recordable> Forward<T> {
    fn new(node: &RoleNode, ctx: &Arc<Context>, n_rotors: usize) -> anyhow::Result<Self> {
        let c = T::CHANNEL;
        let channel = ChannelBuilder::new(c.topic())
            .message_encoding(channels::MESSAGE_ENCODING)
            .schema(Schema::new(c.schema_name(), channels::SCHEMA_ENCODING, c.schema(n_rotors)))
            .context(ctx)
            .build_raw()?;
        Ok(Forward { live: LiveSubscriber::create(node)?, channel })
    }

    /// Forwards what is queued; `per_cycle` topics count their gaps as lost.
    fn pump(
        &mut self,
        clock: &RunClock,
        n_rotors: usize,
        per_cycle: bool,
        mut each: impl FnMut(&T),
    ) -> anyhow::Result<usize> {
        let mut n = 0;
        loop {
            let s = if per_cycle { self.live.try_recv_cycle()? } else { self.live.try_recv()? };
            let Some(s) = s else { return Ok(n) };
            n += 1;
            self.channel.log_with_meta(
                &channels::encode(&s, n_rotors),
                PartialMetadata { log_time: Some(channels::log_time(&s, clock)) },
            );
            each(&s);
        }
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

/// A client's fault: JSON with the fields of a scenario `[[fault]]` table, `at_s` left out.
pub fn parse_fault(payload: &[u8]) -> anyhow::Result<FaultKind> {
    let text = std::str::from_utf8(payload).context("the message is not UTF-8 JSON")?;
    serde_json::from_str::<FaultKind>(text).with_context(|| format!("`{}` is not a fault", text.trim()))
}

/// Turns client publishes into faults, one at a time (each waits for the injector's stamp).
fn injector(entry: RunEntry, rx: mpsc::Receiver<(Client, Vec<u8>)>, log: Arc<RawChannel>, refused: Arc<AtomicU64>) {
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
                (Status::info(m.clone()), log_line(2, &m))
            }
            Err(e) => {
                refused.fetch_add(1, Ordering::Relaxed);
                let m = format!("refused a fault from Foxglove client {:?}: {e:#}", client.id());
                tracing::warn!("{m}");
                (Status::error(m.clone()), log_line(4, &m))
            }
        };
        client.send_status(status);
        log.log(&line);
    }
}

/// A `foxglove.Log` message (levels: 2 info, 3 warning, 4 error), stamped now.
fn log_line(level: u8, message: &str) -> Vec<u8> {
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    serde_json::to_vec(&serde_json::json!({
        "timestamp": {"sec": now.as_secs(), "nsec": now.subsec_nanos()},
        "level": level,
        "message": message,
        "name": "bench",
        "file": "",
        "line": 0,
    }))
    .unwrap_or_default()
}

pub fn run(args: &FoxgloveArgs) -> Result<ExitCode, CliError> {
    let addr = parse_listen(&args.listen).map_err(|e| CliError::usage(anyhow::anyhow!("--listen {e}")))?;
    if std::env::var_os(crate::roles::PARENT_PID_ENV).is_some() {
        crate::roles::die_with_parent(Role::Foxglove)?;
    }
    let entry = pick_run(args.run.as_deref())?;
    crate::live::keep_off_chain_cpu(&entry);
    let scenario = Scenario::load(&entry.scenario_path)
        .with_context(|| format!("run {}: reading its scenario", entry.run_id))
        .map_err(CliError::from)?;
    let r = serve(&entry, &scenario, addr);
    // The last process of a run whose orchestrator died removes the run's files.
    crate::roles::clean_up_if_orphaned(&entry.run_id);
    r?;
    Ok(ExitCode::SUCCESS)
}

fn serve(entry: &RunEntry, scenario: &Scenario, addr: SocketAddr) -> anyhow::Result<()> {
    let node = RoleNode::create(&BusConfig::for_run(&entry.run_id)?, Role::Foxglove)?;
    let ctx = Context::new();
    let n = entry.n_rotors;
    let clock = RunClock { start_utc_ns: entry.started_utc_ns, dt_ns: scenario.dt_ns() };
    let mut plant = Forward::<PlantSample>::new(&node, &ctx, n)?;
    let mut estimate = Forward::<DisturbanceEstimate>::new(&node, &ctx, n)?;
    let mut verdict = Forward::<SafetyVerdict>::new(&node, &ctx, n)?;
    let mut fault = Forward::<FaultCommand>::new(&node, &ctx, n)?;
    let mut esc = if entry.can {
        Some((Forward::<EscCommand>::new(&node, &ctx, n)?, Forward::<EscTelemetry>::new(&node, &ctx, n)?))
    } else {
        None
    };
    let log = ChannelBuilder::new("/log")
        .message_encoding("json")
        .schema(Schema::new("foxglove.Log", "jsonschema", crate::live::LOG_SCHEMA.as_bytes()))
        .context(&ctx)
        .build_raw()?;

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

    let mut last_mode = None;
    let mut ended = None::<Instant>;
    loop {
        let mut got = plant.pump(&clock, n, true, |p| {
            if last_mode != Some(p.mode) {
                if last_mode.is_some() {
                    let m = format!(
                        "mode {} at t = {:.3} s",
                        hil_harness::wire::Mode::from_code(p.mode)
                            .map_or_else(|| p.mode.to_string(), |m| m.to_string()),
                        p.header.t_sim_ns as f64 * 1e-9
                    );
                    log.log_with_meta(
                        &log_line(2, &m),
                        PartialMetadata { log_time: Some(clock.at(p.header.t_sim_ns)) },
                    );
                }
                last_mode = Some(p.mode);
            }
            if p.header.is_final() {
                ended.get_or_insert_with(Instant::now);
            }
        })?;
        got += estimate.pump(&clock, n, true, |_| {})?;
        got += verdict.pump(&clock, n, true, |_| {})?;
        got += fault.pump(&clock, n, false, |_| {})?;
        if let Some((c, t)) = &mut esc {
            got += c.pump(&clock, n, true, |_| {})?;
            got += t.pump(&clock, n, false, |_| {})?;
        }
        if bus::stop_requested() {
            break;
        }
        // A run that ended (or whose orchestrator is gone) has nothing more to show.
        let orchestrator_gone = !std::path::Path::new(&format!("/proc/{}", entry.pid)).exists();
        if orchestrator_gone || ended.is_some_and(|t| t.elapsed() > Duration::from_secs(1)) {
            break;
        }
        if got == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let lost = plant.live.lost() + estimate.live.lost() + verdict.live.lost();
    println!(
        "Foxglove server of run {}: {} plant samples forwarded, {lost} lost to a slow server, {} client faults refused",
        entry.run_id,
        plant.live.received(),
        refused.load(Ordering::Relaxed)
    );
    server.stop().detach_all();
    Ok(())
}
