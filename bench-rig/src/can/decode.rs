//! `bench can decode`: candump logs → one JSON object per DroneCAN transfer.

use std::io::{Read, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use serde::Serialize;

use crate::can::dronecan::{self, DecodedLog, LoggedTransfer, Message};
use crate::cli::CliError;

#[derive(Debug, Args)]
pub struct CanArgs {
    #[command(subcommand)]
    pub command: CanCommand,
}

#[derive(Debug, Subcommand)]
pub enum CanCommand {
    /// Decode a candump log (`candump -L` lines or bare `ID#DATA`) into JSON lines.
    Decode(DecodeArgs),
}

#[derive(Debug, Args)]
pub struct DecodeArgs {
    /// The log file; `-` or nothing reads standard input.
    pub file: Option<PathBuf>,
    /// Exit with status 1 when any line was bad (default: report bad lines, exit 0).
    #[arg(long)]
    pub strict: bool,
    /// Multi-frame transfer timeout, ms (timestamped logs only).
    #[arg(long, default_value_t = 2000)]
    pub timeout_ms: u64,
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
    }
}

fn decode(args: &DecodeArgs) -> Result<ExitCode, CliError> {
    let (name, text) = match args.file.as_deref() {
        None => ("<stdin>".to_string(), read_stdin()?),
        Some(p) if p.as_os_str() == "-" => ("<stdin>".to_string(), read_stdin()?),
        Some(p) => {
            let bytes = std::fs::read(p)
                .with_context(|| format!("cannot read candump log {}", p.display()))
                .map_err(CliError::usage)?;
            (p.display().to_string(), String::from_utf8_lossy(&bytes).into_owned())
        }
    };
    let d = dronecan::decode_log(&text, args.timeout_ms.saturating_mul(1_000_000));
    let out = json_lines(&d).map_err(anyhow::Error::from)?;
    let mut stdout = std::io::stdout().lock();
    // A closed pipe (`| head`) is not an error worth a message.
    if stdout.write_all(out.as_bytes()).and_then(|()| stdout.flush()).is_err() {
        return Ok(ExitCode::SUCCESS);
    }
    let mut stderr = std::io::stderr().lock();
    for (line, e) in &d.errors {
        let _ = writeln!(stderr, "{name}:{line}: {e}");
    }
    let s = &d.stats;
    let _ = writeln!(
        stderr,
        "{name}: {} frames, {} transfers, {} bad lines ({} frame errors: {} bad CRC, {} toggle, {} transfer ID, {} missed start, {} timeout, {} unknown type)",
        s.frames,
        s.transfers,
        d.errors.len(),
        s.errors(),
        s.bad_crc,
        s.wrong_toggle,
        s.unexpected_transfer_id,
        s.missed_start,
        s.timeout,
        s.unknown_data_type
    );
    Ok(if args.strict && !d.errors.is_empty() { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

fn read_stdin() -> Result<String, CliError> {
    let mut bytes = Vec::new();
    std::io::stdin().read_to_end(&mut bytes).context("cannot read standard input").map_err(CliError::usage)?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}
