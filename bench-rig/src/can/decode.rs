//! `bench can decode`: candump logs → one JSON object per DroneCAN transfer.

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use serde::Serialize;

use crate::can::node::tools::ProtocolArg;
use crate::exit::{CliError, terminal_safe};
use dronecan::{DecodedLog, LogDecoder, LoggedNode, LoggedTransfer, Message, Route};

#[derive(Debug, Args)]
pub struct CanArgs {
    #[command(subcommand)]
    pub command: CanCommand,
}

#[derive(Debug, Subcommand)]
pub enum CanCommand {
    /// Decode a candump log (`candump -L` lines or bare `ID#DATA`) into JSON lines.
    Decode(DecodeArgs),
    /// The nodes on a bus: node ID, name, versions, unique ID, health, mode, uptime and ESC
    /// index; node IDs allocated to nodes that ask (DNA), from a table kept across runs.
    Nodes(crate::can::node::tools::NodesArgs),
    /// A node's parameters: all of them, one by name, or set one (`--save` stores them).
    Param(crate::can::node::tools::ParamArgs),
    /// Restart a node (uavcan.protocol.RestartNode).
    Restart(crate::can::node::tools::RestartArgs),
}

#[derive(Debug, Args)]
pub struct DecodeArgs {
    /// The log file; `-` or nothing reads standard input.
    pub file: Option<PathBuf>,
    /// Exit 0 even when some lines were bad (they are still reported and counted). By
    /// default any bad line makes the exit status 1.
    #[arg(long)]
    pub lenient: bool,
    /// The default since bad lines fail the command; kept so old scripts still run.
    #[arg(long, hide = true, conflicts_with = "lenient")]
    pub strict: bool,
    /// Multi-frame transfer timeout, ms (timestamped logs only).
    #[arg(long, default_value_t = 2000)]
    pub timeout_ms: u64,
    /// The log's protocol: DroneCAN, or Cyphal/CAN (each transfer with its type where its
    /// port says it: the node services' fixed ports and the UDRAL subjects of `--scenario`).
    #[arg(long, value_enum, default_value_t = ProtocolArg::Dronecan)]
    pub protocol: ProtocolArg,
    /// Cyphal: the scenario whose `[can.cyphal]` and `[[can.motor]]` subjects name the UDRAL
    /// subjects (default: the default plan, setpoint 1100, readiness 1101, drives from 1200).
    #[arg(long, value_name = "FILE", requires = "protocol")]
    pub scenario: Option<PathBuf>,
}

/// One decoded transfer as printed: the message's own fields under `fields`.
#[derive(Debug, Serialize)]
pub struct TransferJson<'a> {
    /// Full DSDL name, e.g. `uavcan.equipment.esc.RawCommand`.
    #[serde(rename = "type")]
    pub type_name: &'static str,
    pub data_type_id: u16,
    pub source_node: u8,
    pub transfer_id: u8,
    pub priority: u8,
    /// 1-based line of the frame that completed the transfer.
    pub line: usize,
    /// Timestamp of that frame, ns since the epoch (`candump -L` lines only).
    pub timestamp_ns: Option<u64>,
    pub fields: &'a Message,
}

impl<'a> From<&'a LoggedTransfer> for TransferJson<'a> {
    fn from(t: &'a LoggedTransfer) -> Self {
        TransferJson {
            type_name: t.type_name,
            data_type_id: t.fields.kind().data_type_id(),
            source_node: t.source_node,
            transfer_id: t.transfer_id,
            priority: t.priority,
            line: t.line,
            timestamp_ns: t.timestamp_ns,
            fields: &t.fields,
        }
    }
}

/// The JSON lines of a decoded log (what `bench can decode` prints on stdout).
/// A node-service transfer as a line of `bench can decode`: the cycle's keys, plus its route
/// (broadcast, anonymous, request or response) and the node it is for.
#[derive(Debug, Serialize)]
pub struct NodeJson<'a> {
    #[serde(rename = "type")]
    pub type_name: &'static str,
    pub route: &'static str,
    pub source_node: u8,
    pub destination_node: Option<u8>,
    pub transfer_id: u8,
    pub priority: u8,
    pub line: usize,
    pub timestamp_ns: Option<u64>,
    pub fields: &'a serde_json::Value,
}

impl<'a> From<&'a LoggedNode> for NodeJson<'a> {
    fn from(t: &'a LoggedNode) -> Self {
        let (route, destination_node) = match t.route {
            Route::Broadcast => ("broadcast", None),
            Route::Anonymous { .. } => ("anonymous", None),
            Route::Request { destination } => ("request", Some(destination)),
            Route::Response { destination } => ("response", Some(destination)),
        };
        NodeJson {
            type_name: t.type_name,
            route,
            source_node: t.source_node,
            destination_node,
            transfer_id: t.transfer_id,
            priority: t.priority,
            line: t.line,
            timestamp_ns: t.timestamp_ns,
            fields: &t.fields,
        }
    }
}

pub fn json_lines(d: &DecodedLog) -> Result<String, serde_json::Error> {
    let mut out = String::new();
    for t in &d.transfers {
        out.push_str(&serde_json::to_string(&TransferJson::from(t))?);
        out.push('\n');
    }
    Ok(out)
}

pub fn run(args: &CanArgs) -> Result<ExitCode, CliError> {
    match &args.command {
        CanCommand::Decode(a) => decode(a),
        CanCommand::Nodes(a) if a.bus.protocol == ProtocolArg::Cyphal => crate::can::cyphal::tools::nodes(a),
        CanCommand::Param(a) if a.bus.protocol == ProtocolArg::Cyphal => crate::can::cyphal::tools::param(a),
        CanCommand::Restart(a) if a.bus.protocol == ProtocolArg::Cyphal => crate::can::cyphal::tools::restart(a),
        CanCommand::Nodes(a) => crate::can::node::tools::nodes(a),
        CanCommand::Param(a) => crate::can::node::tools::param(a),
        CanCommand::Restart(a) => crate::can::node::tools::restart(a),
    }
}

/// Longest line kept; a longer one is a bad line (a candump line is under 60 bytes).
const MAX_LINE: usize = 4096;
/// How much of a bad line an error message quotes.
const QUOTE: usize = 80;

fn decode(args: &DecodeArgs) -> Result<ExitCode, CliError> {
    let (name, input): (String, Box<dyn BufRead>) = match args.file.as_deref() {
        None => ("<stdin>".into(), Box::new(std::io::stdin().lock())),
        Some(p) if p.as_os_str() == "-" => ("<stdin>".into(), Box::new(std::io::stdin().lock())),
        Some(p) => {
            let f = std::fs::File::open(p)
                .with_context(|| format!("cannot read candump log {}", p.display()))
                .map_err(CliError::usage)?;
            (terminal_safe(&p.display().to_string()), Box::new(std::io::BufReader::new(f)))
        }
    };
    if args.protocol == ProtocolArg::Cyphal {
        return decode_cyphal(&name, input, args);
    }
    if args.scenario.is_some() {
        return Err(CliError::usage(anyhow::anyhow!("--scenario names Cyphal subjects: give --protocol cyphal")));
    }
    decode_stream(&name, input, args)
}

fn decode_cyphal(name: &str, mut input: Box<dyn BufRead>, args: &DecodeArgs) -> Result<ExitCode, CliError> {
    let scenario = match &args.scenario {
        Some(p) => Some(hil_harness::Scenario::load(p).map_err(|e| CliError::usage(e.into()))?),
        None => None,
    };
    let plan = crate::can::cyphal::decode::Plan::new(scenario.as_ref().and_then(|s| s.can.as_ref()));
    let (_, _, bad) = crate::can::cyphal::decode::decode_stream(name, &mut *input, &plan, next_line)
        .with_context(|| format!("reading {name}"))?;
    Ok(if bad > 0 && !args.lenient { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

/// Streams the log: each transfer is printed as its last frame is read, memory stays bounded
/// by [`MAX_LINE`] whatever the log's length.
fn decode_stream(name: &str, mut input: Box<dyn BufRead>, args: &DecodeArgs) -> Result<ExitCode, CliError> {
    let mut d = LogDecoder::new(args.timeout_ms.saturating_mul(1_000_000));
    let mut stdout = std::io::BufWriter::new(std::io::stdout().lock());
    let mut stderr = std::io::stderr().lock();
    let (mut buf, mut line_no, mut bad) = (Vec::with_capacity(MAX_LINE), 0usize, 0u64);
    while let Some(len) = next_line(&mut input, &mut buf).with_context(|| format!("reading {name}"))? {
        line_no += 1;
        let result = if len > MAX_LINE {
            Err(format!("line of {len} bytes, longer than {MAX_LINE}: {}", quote(&buf, len)))
        } else {
            d.line(line_no, &String::from_utf8_lossy(&buf))
                // The error quotes the token it choked on: raw input, escaped like the quote.
                .map_err(|e| format!("{}: {}", terminal_safe(&shorten(&e.to_string())), quote(&buf, len)))
        };
        match result {
            Ok(Some(t)) => {
                let json = serde_json::to_string(&TransferJson::from(&t)).map_err(anyhow::Error::from)?;
                // A closed pipe (`| head`) is not an error worth a message.
                if writeln!(stdout, "{json}").is_err() {
                    return Ok(ExitCode::SUCCESS);
                }
            }
            Ok(None) => {
                if let Some(n) = d.take_node() {
                    let json = serde_json::to_string(&NodeJson::from(&n)).map_err(anyhow::Error::from)?;
                    if writeln!(stdout, "{json}").is_err() {
                        return Ok(ExitCode::SUCCESS);
                    }
                }
            }
            Err(e) => {
                bad += 1;
                let _ = writeln!(stderr, "{name}:{line_no}: {e}");
            }
        }
    }
    if stdout.flush().is_err() {
        return Ok(ExitCode::SUCCESS);
    }
    let s = d.stats();
    let _ = writeln!(
        stderr,
        "{name}: {line_no} lines, {} frames, {} transfers, {bad} bad lines ({} frame errors: {} bad CRC, {} toggle, {} transfer ID, {} missed start, {} timeout, {} unknown type; {} frames of transfers under way when the log began)",
        s.frames,
        s.transfers,
        s.errors(),
        s.bad_crc,
        s.wrong_toggle,
        s.unexpected_transfer_id,
        s.missed_start,
        s.timeout,
        s.unknown_data_type,
        d.joined_mid_transfer()
    );
    Ok(if bad > 0 && !args.lenient { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

/// Reads one line into `buf` (without its newline), keeping at most [`MAX_LINE`] + 1 bytes of
/// it; returns the line's full length, or None at the end of the input.
fn next_line(r: &mut dyn BufRead, buf: &mut Vec<u8>) -> std::io::Result<Option<usize>> {
    buf.clear();
    let mut len = 0;
    loop {
        let chunk = r.fill_buf()?;
        if chunk.is_empty() {
            return Ok((len > 0).then_some(len));
        }
        let (take, end) = match chunk.iter().position(|&b| b == b'\n') {
            Some(i) => (i, true),
            None => (chunk.len(), false),
        };
        let room = (MAX_LINE + 1).saturating_sub(buf.len());
        buf.extend_from_slice(&chunk[..take.min(room)]);
        len += take;
        r.consume(take + usize::from(end));
        if end {
            if buf.last() == Some(&b'\r') {
                buf.pop();
                len -= 1;
            }
            return Ok(Some(len));
        }
    }
}

/// A parse error quotes the token it choked on, which can be most of a 4-KB line.
fn shorten(msg: &str) -> String {
    match msg.char_indices().nth(2 * QUOTE) {
        Some((i, _)) => format!("{}…", &msg[..i]),
        None => msg.to_owned(),
    }
}

/// The start of a bad line of `len` bytes, printable: at most [`QUOTE`] bytes, control bytes
/// escaped.
fn quote(line: &[u8], len: usize) -> String {
    let shown: String = String::from_utf8_lossy(&line[..line.len().min(QUOTE)]).escape_debug().collect();
    if len > QUOTE { format!("\"{shown}\"… ({len} bytes)") } else { format!("\"{shown}\"") }
}
