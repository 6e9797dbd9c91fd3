//! Run recording: every channel of [`crate::channels`] in one MCAP file, with the
//! scenario and airframe TOML attached and the run described in metadata `bench`. Log time is
//! the run's start (UTC) plus simulated time, so lockstep runs differ only by that offset
//! ([`run_start_ns`]); publish time is CLOCK_MONOTONIC at publish.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::Context;
use hil_harness::Scenario;
use hil_harness::wire::{DisturbanceEstimate, EscCommand, EscTelemetry, FaultCommand, PlantSample, SafetyVerdict};
use serde_json::Value;

use crate::channels::{self, Message, RunClock, RunStream};

/// Name of the MCAP metadata record that describes the run.
pub const METADATA: &str = "bench";
/// The bench's version as the recording names it.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// What a recording says about its run, besides the scenario.
#[derive(Debug, Clone)]
pub struct RunInfo {
    pub run_id: String,
    /// "lockstep", "realtime" (`bench run`) or "sim" (`bench sim --out`).
    pub clock: String,
    /// The command line that started the run.
    pub command_line: String,
    pub time: RunClock,
}

impl RunInfo {
    /// This process's command line, its run starting now.
    pub fn now(run_id: &str, clock: &str, s: &Scenario) -> Self {
        RunInfo {
            run_id: run_id.to_string(),
            clock: clock.to_string(),
            command_line: std::env::args().map(|a| shell_word(&a)).collect::<Vec<_>>().join(" "),
            time: RunClock::starting_now(s.dt_ns()),
        }
    }
}

/// `a` as a shell would need it typed (quoted when it has anything but plain characters).
fn shell_word(a: &str) -> String {
    if !a.is_empty() && a.bytes().all(|b| b.is_ascii_alphanumeric() || b"-_./=:,+@%".contains(&b)) {
        a.to_string()
    } else {
        format!("'{}'", a.replace('\'', "'\\''"))
    }
}

pub struct Recorder {
    path: PathBuf,
    /// None once a write failed: nothing more goes to the file.
    writer: Option<mcap::Writer<BufWriter<File>>>,
    /// The file again (one open file, one length) and its length at the last flush: a record
    /// boundary, where a failed write cuts it back to.
    file: File,
    flushed: u64,
    /// MCAP channel id per [`Channel`], in [`Channel::ALL`] order.
    ids: [u16; 9],
    stream: RunStream,
    out: Vec<Message>,
    sequence: u32,
    messages: u64,
    last_flush: std::time::Instant,
}

/// The recording could not be written (a full disk, an I/O error): the run must stop. The file
/// keeps what was flushed before (`bench recover` rewrites it). Found as the context of the
/// error ([`anyhow::Error::downcast_ref`]).
#[derive(Debug)]
pub struct WriteFailed {
    pub path: PathBuf,
}

impl std::fmt::Display for WriteFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cannot write {}", self.path.display())
    }
}

/// A closed chunk reaches the file at least this often, so a recorder killed mid-run loses
/// at most this much (`bench recover` restores the rest).
pub const FLUSH_EVERY: std::time::Duration = std::time::Duration::from_millis(500);

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").field("path", &self.path).field("messages", &self.messages).finish()
    }
}

/// The metadata `bench` of a run.
fn metadata(s: &Scenario, info: &RunInfo) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    let mut put = |k: &str, v: String| {
        m.insert(k.to_string(), v);
    };
    put("version", VERSION.to_string());
    put("command_line", info.command_line.clone());
    put("run_id", info.run_id.clone());
    put("clock", info.clock.clone());
    put("run_start_utc_ns", info.time.start_utc_ns.to_string());
    put("run_start_utc", crate::time::utc_iso8601(info.time.start_utc_ns));
    put("scenario", s.name.clone());
    put("scenario_file", s.path.display().to_string());
    put("airframe", s.airframe.name.clone());
    put("airframe_file", s.airframe_path.display().to_string());
    put("n_rotors", s.airframe.n_rotors().to_string());
    put("rate_hz", s.rate_hz.to_string());
    put("dt_ns", info.time.dt_ns.to_string());
    put("duration_s", s.duration_s.to_string());
    put("seed", s.seed.to_string());
    put("can", s.can.is_some().to_string());
    m
}

impl Recorder {
    /// Starts `path` with every channel announced, the scenario and airframe files attached
    /// (as read now: the command line's overrides are in the metadata) and the metadata.
    pub fn create(path: &Path, s: &Scenario, info: &RunInfo) -> anyhow::Result<Self> {
        // New only: never a planted symlink, never an earlier run's recording.
        let file = crate::folder::create_new(path)?;
        let again = file.try_clone().with_context(|| format!("{}", path.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(format!("hil-bench {VERSION}"))
            .compression(Some(mcap::Compression::Lz4))
            .create(BufWriter::new(file))
            .context("starting the MCAP recording")?;
        let n = s.airframe.n_rotors();
        let mut ids = [0u16; 9];
        for (id, c) in ids.iter_mut().zip(channels::channels(n)) {
            let sid = writer.add_schema(c.schema_name, c.schema_encoding, &c.schema)?;
            let mut meta = BTreeMap::new();
            if let Some(service) = c.channel.service() {
                meta.insert("service".to_string(), service.to_string());
            }
            *id = writer.add_channel(sid, c.topic, c.message_encoding, &meta)?;
        }
        let t = info.time.start_utc_ns;
        for (what, file) in [("scenario", &s.path), ("airframe", &s.airframe_path)] {
            let data = std::fs::read(file).with_context(|| format!("attaching the {what} {}", file.display()))?;
            let name = file.file_name().map_or_else(|| what.to_string(), |f| f.to_string_lossy().into_owned());
            writer.attach(&mcap::Attachment {
                log_time: t,
                create_time: t,
                name: format!("{what}/{name}"),
                media_type: "application/toml".into(),
                data: data.into(),
            })?;
        }
        writer.write_metadata(&mcap::records::Metadata { name: METADATA.into(), metadata: metadata(s, info) })?;
        writer.flush().with_context(|| WriteFailed { path: path.to_owned() })?;
        Ok(Recorder {
            path: path.to_path_buf(),
            writer: Some(writer),
            flushed: again.metadata().with_context(|| format!("{}", path.display()))?.len(),
            file: again,
            ids,
            stream: RunStream::new(&s.airframe, info.time),
            out: Vec::new(),
            sequence: 0,
            messages: 0,
            last_flush: std::time::Instant::now(),
        })
    }

    /// Writes what the stream made of the last sample; a failure stops the recording
    /// ([`Self::cut_back`]).
    fn write_out(&mut self) -> anyhow::Result<()> {
        let written = self.write_pending();
        if written.is_err() {
            self.cut_back();
        }
        written.with_context(|| WriteFailed { path: self.path.clone() })
    }

    fn write_pending(&mut self) -> anyhow::Result<()> {
        let w = self.writer.as_mut().context("it stopped at an earlier failure")?;
        for m in self.out.drain(..) {
            self.sequence = self.sequence.wrapping_add(1);
            let header = mcap::records::MessageHeader {
                channel_id: self.ids[m.channel as usize],
                sequence: self.sequence,
                log_time: m.log_time_ns,
                publish_time: m.publish_time_ns,
            };
            w.write_to_known_channel(&header, &m.data)?;
            self.messages += 1;
        }
        if self.messages >= 256 && self.last_flush.elapsed() >= FLUSH_EVERY {
            w.flush()?;
            self.flushed = self.file.metadata()?.len();
            self.last_flush = std::time::Instant::now();
        }
        Ok(())
    }

    /// After a failed write: the writer let go without writing another byte (its buffers are
    /// dropped), and the file cut back to its last flush, a record boundary, so that all it
    /// keeps reads (`bench recover` finds it cut there, as by a crash).
    fn cut_back(&mut self) {
        if let Some(w) = self.writer.take() {
            drop(w.into_inner().into_parts());
        }
        let _ = self.file.set_len(self.flushed);
    }

    pub fn plant(&mut self, s: &PlantSample) -> anyhow::Result<()> {
        self.stream.plant(s, &mut self.out);
        self.write_out()
    }
    pub fn estimate(&mut self, s: &DisturbanceEstimate) -> anyhow::Result<()> {
        self.stream.estimate(s, &mut self.out);
        self.write_out()
    }
    pub fn verdict(&mut self, s: &SafetyVerdict) -> anyhow::Result<()> {
        self.stream.verdict(s, &mut self.out);
        self.write_out()
    }
    pub fn fault(&mut self, s: &FaultCommand) -> anyhow::Result<()> {
        self.stream.fault(s, &mut self.out);
        self.write_out()
    }
    pub fn esc_command(&mut self, s: &EscCommand) -> anyhow::Result<()> {
        self.stream.esc_command(s, &mut self.out);
        self.write_out()
    }
    pub fn esc_telemetry(&mut self, s: &EscTelemetry) -> anyhow::Result<()> {
        self.stream.esc_telemetry(s, &mut self.out);
        self.write_out()
    }

    /// Write the summary section and close the file. Readable afterwards.
    pub fn finish(mut self) -> anyhow::Result<u64> {
        let finished = match self.writer.as_mut() {
            Some(w) => w.finish().map(|_| ()).map_err(anyhow::Error::from),
            None => Err(anyhow::anyhow!("it stopped at byte {} after a failed write", self.flushed)),
        };
        if finished.is_err() {
            self.cut_back();
        }
        finished.with_context(|| WriteFailed { path: self.path.clone() })?;
        Ok(self.messages)
    }
}

/// One recorded message, for reports and comparisons.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    pub topic: String,
    pub log_time: u64,
    pub publish_time: u64,
    pub body: Value,
}

/// Every message of a recording in file order, read as the file streams by: one chunk in
/// memory at a time, so a reader that keeps what it needs takes bounded memory for a flight of
/// any length (`bench report`).
pub struct Messages {
    path: PathBuf,
    reader: mcap::io::MessageReader<std::io::BufReader<File>>,
    /// Messages yielded so far, to say where a corrupt one was.
    count: u64,
}

impl std::fmt::Debug for Messages {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Messages").field("path", &self.path).field("count", &self.count).finish()
    }
}

/// A recording, opened to stream its messages ([`Messages`]).
pub fn messages(path: &Path) -> anyhow::Result<Messages> {
    let (file, len) = open(path)?;
    // No record is longer than the file: a damaged length is an error, not an allocation.
    let options = mcap::sans_io::LinearReaderOptions::default().with_record_length_limit(len);
    let reader = mcap::io::MessageReader::new_with_options(std::io::BufReader::new(file), options);
    Ok(Messages { path: path.to_path_buf(), reader, count: 0 })
}

fn open(path: &Path) -> anyhow::Result<(File, usize)> {
    let cannot = || format!("cannot read recording {}", path.display());
    let file = File::open(path).with_context(cannot)?;
    let len = file.metadata().with_context(cannot)?.len();
    Ok((file, usize::try_from(len).unwrap_or(usize::MAX)))
}

impl Iterator for Messages {
    type Item = anyhow::Result<mcap::Message<'static>>;

    fn next(&mut self) -> Option<Self::Item> {
        let m = self.reader.next()?;
        let at = self.count;
        self.count += 1;
        Some(m.with_context(|| format!("corrupt message in {} (after {at} messages)", self.path.display())))
    }
}

impl Messages {
    /// A message's JSON body.
    pub fn body(&self, m: &mcap::Message) -> anyhow::Result<Value> {
        serde_json::from_slice(&m.data).with_context(|| {
            format!("bad JSON in {} (message {} on {})", self.path.display(), self.count, m.channel.topic)
        })
    }
}

/// Read every message of a recording in file order.
pub fn read(path: &Path) -> anyhow::Result<Vec<Recorded>> {
    let mut stream = messages(path)?;
    let mut out = Vec::new();
    while let Some(m) = stream.next() {
        let m = m?;
        out.push(Recorded {
            body: stream.body(&m)?,
            topic: m.channel.topic.clone(),
            log_time: m.log_time,
            publish_time: m.publish_time,
        });
    }
    Ok(out)
}

/// What a recording carries besides its messages: its metadata records by name and its
/// attachments.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Embedded {
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub attachments: Vec<Attachment>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Attachment {
    pub name: String,
    pub media_type: String,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// The metadata and attachments of a recording, complete or truncated, read as the file
/// streams by (chunks are framed, not inflated).
pub fn embedded(path: &Path) -> anyhow::Result<Embedded> {
    let (mut file, len) = open(path)?;
    embedded_of(&mut file, len).with_context(|| format!("cannot read recording {}", path.display()))
}

fn embedded_of(file: &mut impl std::io::Read, len: usize) -> std::io::Result<Embedded> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut c = Embedded::default();
    let options =
        LinearReaderOptions::default().with_record_length_limit(len).with_skip_end_magic(true).with_emit_chunks(true);
    let mut reader = LinearReader::new_with_options(options);
    // Attachments and metadata are top-level records; a truncated tail or a damaged record
    // ends the scan.
    while let Some(Ok(event)) = reader.next_event() {
        let (opcode, data) = match event {
            LinearReadEvent::ReadRequest(need) => {
                let n = loop {
                    match file.read(reader.insert(need)) {
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        r => break r?,
                    }
                };
                reader.notify_read(n);
                continue;
            }
            LinearReadEvent::Record { opcode, data } => (opcode, data),
        };
        match mcap::parse_record(opcode, data) {
            Ok(mcap::records::Record::Metadata(m)) => {
                c.metadata.insert(m.name, m.metadata);
            }
            Ok(mcap::records::Record::Attachment { header, data, .. }) => c.attachments.push(Attachment {
                name: header.name,
                media_type: header.media_type,
                log_time: header.log_time,
                data: data.into_owned(),
            }),
            Ok(_) => {}
            Err(_) => break,
        }
    }
    Ok(c)
}

impl Embedded {
    /// The run's start, UTC ns since the epoch: log time minus this is simulated time.
    pub fn run_start_ns(&self) -> Option<u64> {
        self.metadata.get(METADATA)?.get("run_start_utc_ns")?.parse().ok()
    }
}

/// The run's start of a recording (UTC ns since the epoch), from its metadata `bench`;
/// 0 for a recording without it (written before the bench recorded its start).
pub fn run_start_ns(path: &Path) -> anyhow::Result<u64> {
    Ok(embedded(path)?.run_start_ns().unwrap_or(0))
}

pub use crate::recover::{Lost, Recovery, Unrecoverable, recover};
