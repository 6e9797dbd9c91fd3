//! `bench can nodes`, `bench can param` and `bench can restart`: what DroneCAN GUI Tool gives
//! a user bringing an ESC up, on SocketCAN or `mcast:`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Args;
use dronecan::node::{self, GetSetRequest, GetSetResponse, NodeInfo, NodeKind, ParamValue};
use serde::Serialize;

use super::{NodeBus, dna, terminal_safe};
use crate::can::io::CanBus;
use crate::exit::CliError;

#[derive(Debug, Clone, Args)]
pub struct NodeBusArgs {
    /// The bus: a SocketCAN interface (can0, vcan0) or the SITL multicast bus
    /// `mcast:N[:IFACE]` (N 0..=9; IFACE defaults to lo, never the default route's).
    #[arg(long)]
    pub iface: String,
    /// The bus's protocol: DroneCAN (params, RestartNode) or Cyphal (registers,
    /// ExecuteCommand, plug-and-play allocation).
    #[arg(long, value_enum, default_value_t = ProtocolArg::Dronecan)]
    pub protocol: ProtocolArg,
    /// The bench's own node ID on the bus.
    #[arg(long, default_value_t = 127, value_parser = clap::value_parser!(u8).range(1..=127))]
    pub node_id: u8,
    /// Do not allocate node IDs to nodes that ask (another allocator runs on the bus).
    #[arg(long)]
    pub no_dna: bool,
    /// The allocation table (default: $XDG_STATE_HOME/hil-bench/dna.json).
    #[arg(long)]
    pub dna_table: Option<PathBuf>,
    /// The nodes' time over wall time: a SITL's --speedup (0.25: every time-out applied to
    /// the nodes is four times as long).
    #[arg(long, default_value_t = 1.0, value_parser = parse_speed)]
    pub esc_speed: f64,
    /// Time-out of one service request, ms of the nodes' time.
    #[arg(long, default_value_t = 1000)]
    pub timeout_ms: u64,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ProtocolArg {
    Dronecan,
    Cyphal,
}

pub fn parse_speed(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (0.01..=100.0).contains(&v) => Ok(v),
        _ => Err(format!("{s:?}: give a number in 0.01..=100")),
    }
}

impl NodeBusArgs {
    /// Wall time for `d` of the nodes' time.
    pub fn scaled(&self, d: Duration) -> Duration {
        d.div_f64(self.esc_speed)
    }

    fn open(&self) -> Result<NodeBus, CliError> {
        let bus = CanBus::open(&self.iface, false).map_err(|e| CliError::usage(e.into()))?;
        let dna = if self.no_dna {
            None
        } else {
            let path = self.dna_table.clone().unwrap_or_else(dna::default_table);
            Some(dna::Dna::open(&path, self.node_id, self.esc_speed).map_err(CliError::usage)?)
        };
        Ok(NodeBus::new(bus, self.node_id, dna))
    }

    fn request_timeout(&self) -> Duration {
        self.scaled(Duration::from_millis(self.timeout_ms))
    }
}

#[derive(Debug, Args)]
pub struct NodesArgs {
    #[command(flatten)]
    pub bus: NodeBusArgs,
    /// How long to listen for NodeStatus (and allocate) before asking each node who it is,
    /// s of the nodes' time (NodeStatus comes at 1 Hz).
    #[arg(long, default_value_t = 3.0)]
    pub listen_s: f64,
}

impl NodesArgs {
    /// `--listen-s` checked, in wall time.
    pub fn listen(&self) -> Result<Duration, CliError> {
        if !(self.listen_s.is_finite() && self.listen_s > 0.0 && self.listen_s <= 3600.0) {
            return Err(CliError::usage(anyhow::anyhow!("--listen-s {}: give 0 < s <= 3600", self.listen_s)));
        }
        Ok(self.bus.scaled(Duration::from_secs_f64(self.listen_s)))
    }
}

#[derive(Debug, Args)]
pub struct ParamArgs {
    #[command(flatten)]
    pub bus: NodeBusArgs,
    /// The node's ID.
    #[arg(value_parser = clap::value_parser!(u8).range(1..=127))]
    pub node: u8,
    /// A parameter's name; without it, every parameter is listed.
    pub name: Option<String>,
    /// A new value (integer, real, true/false or text, as the parameter's type is; on Cyphal,
    /// as the register's kind is, its elements separated by spaces or commas).
    pub value: Option<String>,
    /// Save the parameters to the node's non-volatile memory (param.ExecuteOpcode SAVE; on
    /// Cyphal, ExecuteCommand STORE_PERSISTENT_STATES).
    #[arg(long)]
    pub save: bool,
}

#[derive(Debug, Args)]
pub struct RestartArgs {
    #[command(flatten)]
    pub bus: NodeBusArgs,
    /// The node's ID.
    #[arg(value_parser = clap::value_parser!(u8).range(1..=127))]
    pub node: u8,
}

/// One row of `bench can nodes`.
#[derive(Debug, Serialize)]
pub struct NodeRow {
    pub node_id: u8,
    pub name: Option<String>,
    pub software_version: Option<String>,
    pub hardware_version: Option<String>,
    pub unique_id: Option<String>,
    pub health: &'static str,
    pub mode: &'static str,
    pub uptime_s: u32,
    pub esc_index: Option<u8>,
}

fn fail(e: super::RequestError) -> CliError {
    anyhow::Error::from(e).into()
}

fn health(h: u8) -> &'static str {
    ["OK", "WARNING", "ERROR", "CRITICAL"].get(usize::from(h)).copied().unwrap_or("?")
}

fn mode(m: u8) -> &'static str {
    match m {
        0 => "OPERATIONAL",
        1 => "INITIALIZATION",
        2 => "MAINTENANCE",
        3 => "SOFTWARE_UPDATE",
        7 => "OFFLINE",
        _ => "?",
    }
}

pub fn nodes(args: &NodesArgs) -> Result<ExitCode, CliError> {
    let listen = args.listen()?;
    let mut nb = args.bus.open()?;
    nb.listen(listen).map_err(fail)?;
    let ids: Vec<u8> = nb.sv.nodes.keys().copied().filter(|&id| id != nb.sv.local_id).collect();
    let mut rows = Vec::new();
    for id in ids {
        let info = nb
            .request(id, NodeKind::GetNodeInfo, &[], args.bus.request_timeout(), 3)
            .ok()
            .and_then(|p| NodeInfo::decode(&p).ok());
        if let (Some(i), Some(d)) = (&info, nb.sv.dna.as_mut())
            && let Some(note) = d.check_node(id, &i.unique_id, &i.name)
        {
            eprintln!("{note}");
        }
        let seen = &nb.sv.nodes[&id];
        rows.push(NodeRow {
            node_id: id,
            name: info.as_ref().map(|i| terminal_safe(&i.name)),
            software_version: info.as_ref().map(|i| format!("{}.{}", i.software_major, i.software_minor)),
            hardware_version: info.as_ref().map(|i| format!("{}.{}", i.hardware_major, i.hardware_minor)),
            unique_id: info.as_ref().map(|i| dna::hex(&i.unique_id)),
            health: health(seen.status.health),
            mode: mode(seen.status.mode),
            uptime_s: seen.status.uptime_sec,
            esc_index: seen.esc_index,
        });
    }
    print_nodes(&rows, args.bus.json)?;
    Ok(ExitCode::SUCCESS)
}

pub fn print_nodes(rows: &[NodeRow], json: bool) -> Result<(), CliError> {
    if json {
        println!("{}", serde_json::to_string_pretty(rows).map_err(anyhow::Error::from)?);
        return Ok(());
    }
    if rows.is_empty() {
        println!("no node heard (is the bus right, and are the nodes powered?)");
        return Ok(());
    }
    println!(
        "{:>4}  {:<24} {:<8} {:<8} {:<32}  {:<8} {:<14} {:>8}  esc",
        "node", "name", "software", "hardware", "unique ID", "health", "mode", "uptime"
    );
    let dash = || "-".to_string();
    for r in rows {
        println!(
            "{:>4}  {:<24} {:<8} {:<8} {:<32}  {:<8} {:<14} {:>6} s  {}",
            r.node_id,
            r.name.clone().unwrap_or_else(|| "(no GetNodeInfo answer)".into()),
            r.software_version.clone().unwrap_or_else(dash),
            r.hardware_version.clone().unwrap_or_else(dash),
            r.unique_id.clone().unwrap_or_else(dash),
            r.health,
            r.mode,
            r.uptime_s,
            r.esc_index.map_or_else(dash, |i| i.to_string())
        );
    }
    Ok(())
}

/// One parameter as printed.
#[derive(Debug, Serialize)]
struct ParamRow {
    index: Option<u16>,
    name: String,
    value: ParamValue,
    default_value: ParamValue,
    min_value: ParamValue,
    max_value: ParamValue,
}

fn get_set(nb: &mut NodeBus, a: &ParamArgs, req: &GetSetRequest) -> Result<GetSetResponse, CliError> {
    let p = nb.request(a.node, NodeKind::ParamGetSet, &req.encode(), a.bus.request_timeout(), 3).map_err(fail)?;
    GetSetResponse::decode(&p).map_err(|e| anyhow::anyhow!("node {}: param.GetSet response: {e}", a.node).into())
}

fn row(index: Option<u16>, r: GetSetResponse) -> ParamRow {
    ParamRow {
        index,
        name: terminal_safe(&r.name),
        value: r.value,
        default_value: r.default_value,
        min_value: r.min_value,
        max_value: r.max_value,
    }
}

/// `text` as a value of the type `like` has.
fn typed(like: &ParamValue, name: &str, text: &str) -> Result<ParamValue, CliError> {
    let bad = |what: &str| CliError::usage(anyhow::anyhow!("{name} = {text:?}: the parameter takes {what}"));
    Ok(match like {
        ParamValue::Integer(_) => ParamValue::Integer(text.parse().map_err(|_| bad("an integer"))?),
        ParamValue::Real(_) => {
            let v: f32 = text.parse().map_err(|_| bad("a real number"))?;
            if !v.is_finite() {
                return Err(bad("a finite real number"));
            }
            ParamValue::Real(v)
        }
        ParamValue::Boolean(_) => match text {
            "true" | "1" => ParamValue::Boolean(true),
            "false" | "0" => ParamValue::Boolean(false),
            _ => return Err(bad("true or false")),
        },
        ParamValue::String(_) if text.len() <= 128 => ParamValue::String(text.to_string()),
        ParamValue::String(_) => return Err(bad("text of at most 128 bytes")),
        ParamValue::Empty => return Err(bad("no value (the node reports it empty)")),
    })
}

pub fn param(a: &ParamArgs) -> Result<ExitCode, CliError> {
    let mut nb = a.bus.open()?;
    let mut rows = Vec::new();
    let mut code = ExitCode::SUCCESS;
    match (&a.name, &a.value) {
        (None, _) => {
            for index in 0..1024u16 {
                let r = get_set(&mut nb, a, &GetSetRequest { index, value: ParamValue::Empty, name: String::new() })?;
                if r.name.is_empty() {
                    break;
                }
                rows.push(row(Some(index), r));
            }
        }
        (Some(name), value) => {
            let by_name = GetSetRequest { index: 0, value: ParamValue::Empty, name: name.clone() };
            let r = get_set(&mut nb, a, &by_name)?;
            if r.name.is_empty() {
                return Err(CliError::usage(anyhow::anyhow!(
                    "node {} has no parameter {:?}",
                    a.node,
                    terminal_safe(name)
                )));
            }
            let r = match value {
                None => r,
                Some(text) => {
                    let v = typed(&r.value, name, text)?;
                    let set = get_set(&mut nb, a, &GetSetRequest { index: 0, value: v.clone(), name: name.clone() })?;
                    if set.value != v {
                        eprintln!(
                            "node {}: {name} is {} after setting {} (the node refused or clamped it)",
                            a.node, set.value, v
                        );
                        code = ExitCode::from(1);
                    }
                    set
                }
            };
            rows.push(row(None, r));
        }
    }
    print_params(&rows, a.bus.json)?;
    if a.save {
        let p = nb
            .request(
                a.node,
                NodeKind::ParamExecuteOpcode,
                &node::execute_opcode_request(node::OPCODE_SAVE),
                a.bus.request_timeout(),
                3,
            )
            .map_err(fail)?;
        match node::execute_opcode_ok(&p) {
            Ok(true) => eprintln!("node {}: parameters saved", a.node),
            _ => {
                eprintln!("node {}: saving the parameters failed (the node said no: is it armed or spinning?)", a.node);
                code = ExitCode::from(1);
            }
        }
    }
    Ok(code)
}

fn print_params(rows: &[ParamRow], json: bool) -> Result<(), CliError> {
    if json {
        println!("{}", serde_json::to_string_pretty(rows).map_err(anyhow::Error::from)?);
        return Ok(());
    }
    for r in rows {
        let range = match (&r.min_value, &r.max_value) {
            (ParamValue::Empty, ParamValue::Empty) => String::new(),
            (lo, hi) => format!(", {lo}..={hi}"),
        };
        let index = r.index.map_or_else(String::new, |i| format!("{i:>3}  "));
        println!("{index}{} = {} (default {}{range})", r.name, r.value, r.default_value);
    }
    Ok(())
}

/// RestartNode. AM32 reboots at once and never answers, so a restart is also seen in the
/// node itself: its NodeStatus uptime falling back, or its NodeStatus stopping.
pub fn restart(a: &RestartArgs) -> Result<ExitCode, CliError> {
    let mut nb = a.bus.open()?;
    nb.listen(a.bus.scaled(Duration::from_millis(1500))).map_err(fail)?;
    let before = nb.sv.nodes.get(&a.node).map(|n| (n.status.uptime_sec, n.last_ns));
    let tid = nb.send_request(a.node, NodeKind::RestartNode, &node::restart_request()).map_err(fail)?;
    let deadline = std::time::Instant::now() + 5 * a.bus.request_timeout();
    while std::time::Instant::now() < deadline {
        if let Some(p) =
            nb.await_response(a.node, NodeKind::RestartNode, tid, Duration::from_millis(100)).map_err(fail)?
        {
            if node::restart_response_ok(&p).unwrap_or(false) {
                println!("node {}: restarting", a.node);
                return Ok(ExitCode::SUCCESS);
            }
            eprintln!("node {}: refused to restart", a.node);
            return Ok(ExitCode::from(1));
        }
        let now = nb.sv.nodes.get(&a.node).map(|n| (n.status.uptime_sec, n.last_ns));
        if let (Some((up0, _)), Some((up1, seen))) = (before, now)
            && up1 < up0
            && before.is_some_and(|(_, t0)| seen > t0)
        {
            println!("node {}: restarting (no response; its uptime went from {up0} s to {up1} s)", a.node);
            return Ok(ExitCode::SUCCESS);
        }
    }
    let silent = before.is_some() && nb.sv.nodes.get(&a.node).map(|n| n.last_ns) == before.map(|b| b.1);
    if silent {
        println!("node {}: restarting (no response; its NodeStatus stopped)", a.node);
        return Ok(ExitCode::SUCCESS);
    }
    Err(anyhow::anyhow!("node {}: no RestartNode response and no sign of a restart (is the node on the bus?)", a.node)
        .into())
}
