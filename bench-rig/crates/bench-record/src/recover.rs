//! `bench recover`: a recording whose writer died (no summary, a half-written last chunk), or
//! one damaged on disk, rewritten from every record that can be checked, with what was lost
//! and why. The file's framing is walked here, bounds checked, rather than by mcap 0.26's
//! linear reader, which panics on some corrupt chunk headers; each chunk is decompressed and
//! its CRC checked on its own (a bad one costs that chunk only), and a panic in the parser of
//! one record is caught there and reported as that record lost.

use std::collections::HashMap;
use std::io::BufWriter;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use mcap::records::{Record, op};

use crate::record::VERSION;

const MAGIC: &[u8] = b"\x89MCAP0\r\n";
/// Opcode and length before each record's body.
const FRAME: usize = 1 + 8;
/// No chunk of ours inflates past this; a larger claim is a damaged header, not a reason to
/// allocate it.
const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// Why [`recover`] wrote nothing: the file is not a recording, or holds no message to save.
/// The original is left as it is.
#[derive(Debug)]
pub enum Unrecoverable {
    NotMcap { path: PathBuf },
    Empty { path: PathBuf, why: String },
}

impl std::fmt::Display for Unrecoverable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Unrecoverable::NotMcap { path } => write!(
                f,
                "{} is not an MCAP recording (it does not begin with the MCAP magic); nothing recovered, the file is left as it is",
                path.display()
            ),
            Unrecoverable::Empty { path, why } => {
                write!(f, "{}: no message could be recovered ({why}); the file is left as it is", path.display())
            }
        }
    }
}

impl std::error::Error for Unrecoverable {}

/// A chunk (or record) that did not survive, with where it was and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lost {
    /// Its byte offset in the file.
    pub offset: usize,
    /// Log times it covered (a chunk's header says), ns; 0 when not known.
    pub log_time: (u64, u64),
    pub why: String,
}

/// What [`recover`] found and did.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Recovery {
    pub messages: u64,
    /// Chunks whose every record was checked and kept.
    pub chunks: u64,
    /// Chunks or records that were damaged and left out.
    pub lost: Vec<Lost>,
    /// Messages left out: their channel (or its schema) was lost, or their body is not JSON.
    pub orphaned: u64,
    /// The run's start (UTC ns, from the metadata `bench`), to say lost spans in run time.
    pub run_start_ns: Option<u64>,
    /// Where and why the walk stopped before the data section's end (a crash's cut, or a
    /// record whose framing is damaged); None when the data section ended as it should.
    pub cut: Option<(usize, String)>,
    /// The file was rewritten (the original kept as `<name>.truncated`); false: it was whole
    /// and every chunk checked, left as it is.
    pub was_truncated: bool,
}

/// The records as checked, one after another, up to the data section's end (or, inside a
/// chunk, the end of its records).
struct Walk<'a> {
    bytes: &'a [u8],
    pos: usize,
    in_chunk: bool,
}

enum Step<'a> {
    Record {
        offset: usize,
        opcode: u8,
        body: &'a [u8],
    },
    /// The data section ended (DataEnd, or a Footer).
    End,
    Cut(usize, String),
}

impl<'a> Walk<'a> {
    fn next_step(&mut self) -> Step<'a> {
        let (offset, left) = (self.pos, self.bytes.len() - self.pos);
        if left == 0 && self.in_chunk {
            return Step::End;
        }
        if left == 0 {
            return Step::Cut(offset, "the file ends here, without its data section's end (the writer died)".into());
        }
        if left < FRAME {
            return Step::Cut(offset, format!("the file ends {left} bytes into a record (the writer died)"));
        }
        let opcode = self.bytes[offset];
        let mut len = [0u8; 8];
        len.copy_from_slice(&self.bytes[offset + 1..offset + FRAME]);
        let len = u64::from_le_bytes(len);
        if !(op::HEADER..=op::DATA_END).contains(&opcode) {
            return Step::Cut(offset, format!("unknown record type 0x{opcode:02x}: the file is damaged from here"));
        }
        if len > (left - FRAME) as u64 {
            return Step::Cut(
                offset,
                format!("a record of {len} bytes, {} left in the file (cut short, or a damaged length)", left - FRAME),
            );
        }
        let body = &self.bytes[offset + FRAME..offset + FRAME + len as usize];
        self.pos = offset + FRAME + len as usize;
        match opcode {
            op::DATA_END | op::FOOTER => Step::End,
            _ => Step::Record { offset, opcode, body },
        }
    }
}

/// mcap's parser of one record, a panic in it caught and named (the default hook is silenced
/// meanwhile, so nothing reaches stderr).
fn parse(opcode: u8, body: &[u8]) -> Result<Record<'static>, String> {
    match catch_unwind(AssertUnwindSafe(|| mcap::read::parse_record(opcode, body).map(Record::into_owned))) {
        Ok(Ok(r)) => Ok(r),
        Ok(Err(e)) => Err(e.to_string()),
        Err(_) => Err("its parser gave up (a malformed record)".into()),
    }
}

/// The log times a chunk covers (its header's), ns.
type Span = (u64, u64);

/// A chunk's records: inflated into at most the size its header gives, CRC-checked whole, then
/// parsed; any fault loses the whole chunk. The records inside are parsed only once the CRC
/// holds (their lengths are then the writer's, not damage).
fn chunk_records(body: &[u8]) -> Result<(Vec<Record<'static>>, Span), (String, Span)> {
    let Record::Chunk { header, data } = parse(op::CHUNK, body).map_err(|e| (e, (0, 0)))? else {
        return Err(("not a chunk".into(), (0, 0)));
    };
    let times = (header.message_start_time, header.message_end_time);
    let limit = header.compressed_size.saturating_mul(256).clamp(1 << 20, MAX_CHUNK_BYTES);
    if header.uncompressed_size > limit {
        let why = format!("its header claims {} bytes from {} compressed", header.uncompressed_size, data.len());
        return Err((why, times));
    }
    if !matches!(header.compression.as_str(), "" | "lz4") {
        return Err((format!("unknown compression {:?}", header.compression), times));
    }
    let plain = inflate(&header, &data).map_err(|e| (e, times))?;
    if header.uncompressed_crc != 0 && crc32fast::hash(&plain) != header.uncompressed_crc {
        return Err(("its CRC does not match its contents (damaged)".into(), times));
    }
    let mut walk = Walk { bytes: &plain, pos: 0, in_chunk: true };
    let mut records = Vec::new();
    loop {
        match walk.next_step() {
            Step::Record { opcode, body, .. } => records.push(parse(opcode, body).map_err(|e| (e, times))?),
            Step::End => return Ok((records, times)),
            Step::Cut(at, why) => return Err((format!("byte {at} of its records: {why}"), times)),
        }
    }
}

/// A chunk's records as stored: copied, or LZ4-inflated into no more than the header's size.
fn inflate(header: &mcap::records::ChunkHeader, data: &[u8]) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let size = header.uncompressed_size;
    let mut plain = Vec::with_capacity(usize::try_from(size).unwrap_or(0));
    match header.compression.as_str() {
        "" => plain.extend_from_slice(data),
        _ => {
            let decoder = lz4::Decoder::new(data).map_err(|e| format!("its LZ4 frame: {e}"))?;
            // One byte past the size says the header is wrong.
            decoder.take(size + 1).read_to_end(&mut plain).map_err(|e| format!("its LZ4 data: {e}"))?;
        }
    }
    if plain.len() as u64 != size {
        return Err(format!("{} bytes inflated, its header says {size}", plain.len()));
    }
    Ok(plain)
}

/// The schemas and channels seen so far, as the writer takes them.
#[derive(Default)]
struct Channels {
    schemas: HashMap<u16, Arc<mcap::Schema<'static>>>,
    channels: HashMap<u16, Arc<mcap::Channel<'static>>>,
}

/// The output, made on the first thing worth keeping; none on a dry pass (a check).
struct Out<'p> {
    tmp: Option<&'p Path>,
    writer: Option<mcap::Writer<BufWriter<std::fs::File>>>,
}

impl Out<'_> {
    fn writer(&mut self) -> anyhow::Result<Option<&mut mcap::Writer<BufWriter<std::fs::File>>>> {
        let Some(tmp) = self.tmp else { return Ok(None) };
        if self.writer.is_none() {
            let w = mcap::WriteOptions::new()
                .profile("")
                .library(format!("hil-bench {VERSION} (recovered)"))
                .compression(Some(mcap::Compression::Lz4))
                .create(BufWriter::new(crate::folder::create_new(tmp)?))?;
            self.writer = Some(w);
        }
        Ok(self.writer.as_mut())
    }
}

/// Keeps one record: schemas and channels are remembered, messages, attachments and
/// metadata written. A message whose channel was lost is lost with it (an error).
fn keep(
    r: Record<'static>,
    ch: &mut Channels,
    out: &mut Out,
    rec: &mut Recovery,
) -> anyhow::Result<Result<(), String>> {
    match r {
        Record::Schema { header, data } => {
            let s = mcap::Schema { id: header.id, name: header.name, encoding: header.encoding, data };
            ch.schemas.insert(s.id, Arc::new(s));
        }
        Record::Channel(c) => {
            let schema = ch.schemas.get(&c.schema_id).cloned();
            if schema.is_none() && c.schema_id != 0 {
                return Ok(Err(format!("channel {} ({}) names schema {}, which was lost", c.id, c.topic, c.schema_id)));
            }
            let channel = mcap::Channel {
                id: c.id,
                topic: c.topic,
                schema,
                message_encoding: c.message_encoding,
                metadata: c.metadata,
            };
            ch.channels.insert(c.id, Arc::new(channel));
        }
        Record::Message { header, data } => {
            let Some(channel) = ch.channels.get(&header.channel_id).cloned() else {
                return Ok(Err(format!("a message on channel {}, which was lost", header.channel_id)));
            };
            // A body the readers cannot parse is damage no CRC covered (a record outside any
            // chunk, or a chunk without a CRC): left out, so that what is written reads.
            if channel.message_encoding == crate::channels::MESSAGE_ENCODING
                && serde_json::from_slice::<serde_json::Value>(&data).is_err()
            {
                return Ok(Err(format!("a message on {} whose body is not JSON", channel.topic)));
            }
            let m = mcap::Message {
                channel,
                sequence: header.sequence,
                log_time: header.log_time,
                publish_time: header.publish_time,
                data,
            };
            if let Some(w) = out.writer()? {
                w.write(&m)?;
            }
            rec.messages += 1;
        }
        Record::Attachment { header, data, .. } => {
            let a = mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name,
                media_type: header.media_type,
                data,
            };
            if let Some(w) = out.writer()? {
                w.attach(&a)?;
            }
        }
        Record::Metadata(m) => {
            if m.name == crate::record::METADATA {
                rec.run_start_ns = m.metadata.get("run_start_utc_ns").and_then(|v| v.parse().ok());
            }
            if let Some(w) = out.writer()? {
                w.write_metadata(&m)?;
            }
        }
        _ => {}
    }
    Ok(Ok(()))
}

/// Walks the whole data section, keeping every record that checks out.
fn salvage(bytes: &[u8], out: &mut Out) -> anyhow::Result<Recovery> {
    let mut rec = Recovery::default();
    let mut ch = Channels::default();
    let mut walk = Walk { bytes, pos: MAGIC.len(), in_chunk: false };
    loop {
        let (offset, opcode, body) = match walk.next_step() {
            Step::Record { offset, opcode, body } => (offset, opcode, body),
            Step::End => break,
            Step::Cut(at, why) => {
                rec.cut = Some((at, why));
                break;
            }
        };
        let records = match opcode {
            op::CHUNK => match chunk_records(body) {
                Ok((records, _)) => {
                    rec.chunks += 1;
                    records
                }
                Err((why, log_time)) => {
                    rec.lost.push(Lost { offset, log_time, why: format!("chunk: {why}") });
                    continue;
                }
            },
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::ATTACHMENT | op::METADATA => match parse(opcode, body) {
                Ok(r) => vec![r],
                Err(why) => {
                    rec.lost.push(Lost { offset, log_time: (0, 0), why: format!("record 0x{opcode:02x}: {why}") });
                    continue;
                }
            },
            _ => continue,
        };
        for r in records {
            if let Err(why) = keep(r, &mut ch, out, &mut rec)? {
                rec.orphaned += 1;
                if rec.orphaned == 1 {
                    rec.lost.push(Lost { offset, log_time: (0, 0), why });
                }
            }
        }
    }
    Ok(rec)
}

/// Rewrites the recording at `path` from every record that checks out, keeping the original
/// as `<name>.truncated` (which must not exist yet: [`crate::folder::Exists`]). A whole file
/// whose every chunk checks out is left as it is. A file that is no recording, or holds no
/// message that can be saved, is [`Unrecoverable`] and left as it is.
pub fn recover(path: &Path) -> anyhow::Result<Recovery> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read recording {}", path.display()))?;
    if !bytes.starts_with(MAGIC) {
        return Err(Unrecoverable::NotMcap { path: path.to_owned() }.into());
    }
    let kept = path.with_extension("mcap.truncated");
    let tmp = path.with_extension("mcap.recovering");
    // Ours, left by a recovery that failed (a symlink there is removed, not followed).
    match std::fs::remove_file(&tmp) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(anyhow::Error::from(e).context(format!("cannot remove {}", tmp.display())));
        }
        _ => {}
    }
    // A check first, writing nothing: a whole file whose every chunk checks out stays as it is.
    let checked = quietly(|| salvage(&bytes, &mut Out { tmp: None, writer: None }))?;
    if checked.cut.is_none() && checked.lost.is_empty() && bytes.ends_with(MAGIC) {
        return Ok(checked);
    }
    if kept.symlink_metadata().is_ok() {
        let hint = "move it away first: recover keeps the original under that name and never overwrites";
        return Err(crate::folder::Exists { path: kept, hint }.into());
    }
    if checked.messages == 0 {
        let why = checked.cut.map_or_else(|| "every chunk was damaged".into(), |(at, w)| format!("at byte {at}: {w}"));
        return Err(Unrecoverable::Empty { path: path.to_owned(), why }.into());
    }
    // The copy is written beside the original: a disk without room for it is said before.
    crate::room::check_copy(path, bytes.len() as u64)?;
    let mut out = Out { tmp: Some(&tmp), writer: None };
    let written = quietly(|| salvage(&bytes, &mut out)).and_then(|rec| {
        if let Some(mut w) = out.writer.take() {
            w.finish()?;
            // On the disk before the names change: a crash then leaves one whole file or the other.
            w.into_inner().into_inner().map_err(std::io::IntoInnerError::into_error)?.sync_all()?;
        }
        Ok(rec)
    });
    drop(out);
    let mut rec = written.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        e.context(format!("writing {} (removed again; {} is left as it is)", tmp.display(), path.display()))
    })?;
    swap_in(path, &kept, &tmp)?;
    rec.was_truncated = true;
    Ok(rec)
}

/// The original renamed to `kept`, then the copy `tmp` to the original's name. A step that
/// fails undoes the ones before and removes the copy: the original is never lost.
fn swap_in(path: &Path, kept: &Path, tmp: &Path) -> anyhow::Result<()> {
    if let Err(e) = crate::folder::rename_noreplace(path, kept) {
        let _ = std::fs::remove_file(tmp);
        return Err(anyhow::Error::from(e).context(format!("cannot keep the original as {}", kept.display())));
    }
    if let Err(e) = std::fs::rename(tmp, path) {
        let back = crate::folder::rename_noreplace(kept, path);
        let _ = std::fs::remove_file(tmp);
        let left = match back {
            Ok(()) => format!("{} is left as it was", path.display()),
            Err(_) => format!("the original is {}", kept.display()),
        };
        return Err(anyhow::Error::from(e).context(format!("cannot write {} ({left})", path.display())));
    }
    Ok(())
}

/// Runs `f` with the panic hook silenced: a panic in a parser is caught and reported as a
/// lost record, and its message must not reach the terminal.
fn quietly<T>(f: impl FnOnce() -> T) -> T {
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let r = f();
    std::panic::set_hook(hook);
    r
}
