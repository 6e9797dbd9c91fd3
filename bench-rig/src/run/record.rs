//! Run recording: one MCAP channel per sample type, JSON messages with a JSON Schema so
//! Foxglove plots every field. Log time is the simulated time of the cycle (deterministic);
//! publish time is CLOCK_MONOTONIC at publish. The message body carries `t_pub_ns = 0`, so
//! two runs of one scenario record byte-identical bodies.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::Context;
use hil_harness::wire::{
    DisturbanceEstimate, EscCommand, EscTelemetry, FaultCommand, PlantSample, SafetyVerdict, Topic,
};
use serde::Serialize;
use serde_json::{Value, json};

/// The channels of a run recording, by topic. The /esc ones carry messages only in runs
/// with a `[can]` table (commands to the bridge and the telemetry it answers with).
pub const TOPICS: [&str; 6] = ["/plant", "/estimate", "/verdict", "/fault", "/esc/command", "/esc/telemetry"];

/// JSON Schema of a serialised sample, derived from its shape.
pub(crate) fn schema_of(v: &Value) -> Value {
    match v {
        Value::Object(m) => {
            let props: serde_json::Map<String, Value> = m.iter().map(|(k, v)| (k.clone(), schema_of(v))).collect();
            json!({"type": "object", "properties": props})
        }
        Value::Array(a) => json!({"type": "array", "items": a.first().map_or(json!({}), schema_of)}),
        Value::Number(_) => json!({"type": "number"}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Null => json!({}),
    }
}

#[derive(Debug, Clone, Copy)]
enum Chan {
    Plant = 0,
    Estimate = 1,
    Verdict = 2,
    Fault = 3,
    EscCommand = 4,
    EscTelemetry = 5,
}

pub struct Recorder {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: [u16; 6],
    sequence: u32,
    messages: u64,
    last_flush: std::time::Instant,
}

/// A closed chunk reaches the file at least this often, so a recorder killed mid-run loses
/// at most this much (`bench recover` restores the rest).
pub const FLUSH_EVERY: std::time::Duration = std::time::Duration::from_millis(500);

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").field("path", &self.path).field("messages", &self.messages).finish()
    }
}

fn add<T: Topic + Serialize>(w: &mut mcap::Writer<BufWriter<File>>, topic: &str) -> anyhow::Result<u16> {
    let name = std::any::type_name::<T>().rsplit("::").next().unwrap_or("sample");
    let schema = serde_json::to_vec(&schema_of(&serde_json::to_value(T::default())?))?;
    let sid = w.add_schema(&format!("hil.{name}"), "jsonschema", &schema)?;
    let mut meta = BTreeMap::new();
    meta.insert("service".to_string(), T::SERVICE.to_string());
    Ok(w.add_channel(sid, topic, "json", &meta)?)
}

impl Recorder {
    pub fn create(path: &Path) -> anyhow::Result<Self> {
        let file = File::create(path).with_context(|| format!("cannot create recording {}", path.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library("hil-bench")
            .compression(Some(mcap::Compression::Lz4))
            .create(BufWriter::new(file))
            .context("starting the MCAP recording")?;
        let channels = [
            add::<PlantSample>(&mut writer, TOPICS[0])?,
            add::<DisturbanceEstimate>(&mut writer, TOPICS[1])?,
            add::<SafetyVerdict>(&mut writer, TOPICS[2])?,
            add::<FaultCommand>(&mut writer, TOPICS[3])?,
            add::<EscCommand>(&mut writer, TOPICS[4])?,
            add::<EscTelemetry>(&mut writer, TOPICS[5])?,
        ];
        Ok(Recorder {
            path: path.to_path_buf(),
            writer,
            channels,
            sequence: 0,
            messages: 0,
            last_flush: std::time::Instant::now(),
        })
    }

    fn write<T: Topic + Serialize>(&mut self, chan: Chan, sample: &T) -> anyhow::Result<()> {
        let mut body = *sample;
        let publish_time = body.header().t_pub_ns;
        body.header_mut().t_pub_ns = 0;
        let data = serde_json::to_vec(&body)?;
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: self.channels[chan as usize],
                sequence: self.sequence,
                log_time: body.header().t_sim_ns,
                publish_time,
            },
            &data,
        )?;
        self.messages += 1;
        if self.messages.is_multiple_of(256) && self.last_flush.elapsed() >= FLUSH_EVERY {
            self.writer.flush().with_context(|| format!("writing {}", self.path.display()))?;
            self.last_flush = std::time::Instant::now();
        }
        Ok(())
    }

    pub fn plant(&mut self, s: &PlantSample) -> anyhow::Result<()> {
        self.write(Chan::Plant, s)
    }
    pub fn estimate(&mut self, s: &DisturbanceEstimate) -> anyhow::Result<()> {
        self.write(Chan::Estimate, s)
    }
    pub fn verdict(&mut self, s: &SafetyVerdict) -> anyhow::Result<()> {
        self.write(Chan::Verdict, s)
    }
    pub fn fault(&mut self, s: &FaultCommand) -> anyhow::Result<()> {
        self.write(Chan::Fault, s)
    }
    pub fn esc_command(&mut self, s: &EscCommand) -> anyhow::Result<()> {
        self.write(Chan::EscCommand, s)
    }
    pub fn esc_telemetry(&mut self, s: &EscTelemetry) -> anyhow::Result<()> {
        self.write(Chan::EscTelemetry, s)
    }

    /// Write the summary section and close the file. Readable afterwards.
    pub fn finish(mut self) -> anyhow::Result<u64> {
        self.writer.finish().with_context(|| format!("finishing {}", self.path.display()))?;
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

/// Read every message of a recording in file order.
pub fn read(path: &Path) -> anyhow::Result<Vec<Recorded>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read recording {}", path.display()))?;
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).with_context(|| format!("{} is not an MCAP file", path.display()))? {
        let m = m.with_context(|| format!("corrupt message in {}", path.display()))?;
        out.push(Recorded {
            topic: m.channel.topic.clone(),
            log_time: m.log_time,
            publish_time: m.publish_time,
            body: serde_json::from_slice(&m.data).with_context(|| format!("bad JSON in {}", path.display()))?,
        });
    }
    Ok(out)
}

/// What [`recover`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recovery {
    pub messages: u64,
    /// The file had no summary section (its writer died) and was rewritten.
    pub was_truncated: bool,
}

/// Rewrites a recording whose writer died (no summary, a half-written last chunk) as a
/// complete MCAP file with every message that reached the disk. The original is kept beside
/// it as `<name>.truncated`. A complete file is left as it is.
pub fn recover(path: &Path) -> anyhow::Result<Recovery> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read recording {}", path.display()))?;
    // A file with its summary section is complete: its statistics count the messages.
    if let Ok(Some(mcap::Summary { stats: Some(s), .. })) = mcap::Summary::read(&bytes) {
        return Ok(Recovery { messages: s.message_count, was_truncated: false });
    }
    let stream = mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .with_context(|| format!("{} is not an MCAP file", path.display()))?;
    let tmp = path.with_extension("mcap.recovering");
    let mut w = mcap::WriteOptions::new()
        .profile("")
        .library("hil-bench (recovered)")
        .compression(Some(mcap::Compression::Lz4))
        .create(BufWriter::new(File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?))?;
    let mut messages = 0;
    // Stops at the first record that did not reach the disk whole.
    for m in stream.map_while(Result::ok) {
        w.write(&m)?;
        messages += 1;
    }
    w.finish()?;
    drop(w);
    let kept = path.with_extension("mcap.truncated");
    std::fs::rename(path, &kept).with_context(|| format!("cannot keep the original as {}", kept.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(Recovery { messages, was_truncated: true })
}
