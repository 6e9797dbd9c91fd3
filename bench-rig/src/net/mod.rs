//! Several hosts over Zenoh. `bench gateway` puts a running bench's samples on Zenoh and
//! takes faults from it; `--connect` makes `bench list` and `bench inject` work from another
//! host. No protocol of our own: Zenoh carries the samples as they are.
//!
//! Keys name the rig and the run, so two rigs on one network never cross:
//! - `hil/<rig>/<run-id>/{plant,estimate,verdict,fault,esc/command,esc/telemetry}`: one
//!   sample a put, its fixed layout (little-endian `#[repr(C)]`, no padding), encoding
//!   `application/octet-stream;<type name>` (e.g. `hil/SafetyVerdict/v1`);
//! - `hil/<rig>/<run-id>/info`: a queryable answering with the run (JSON, [`RunInfo`]);
//! - `hil/<rig>/<run-id>/inject`: a queryable (and subscriber) taking a FaultCommand in its
//!   layout, or a scenario `[[fault]]` table as JSON; a query is answered with the cycle.

pub mod gateway;
pub mod record;
pub mod remote;

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use hil_harness::wire::Topic;
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::registry::RunEntry;

/// Zenoh's usual port, on loopback: opening the rig to the network is explicit.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// Where a Zenoh session listens and connects, and the config file that says the rest (TLS,
/// users, access control).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh endpoint to connect to, e.g. tcp/192.168.1.20:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// A Zenoh JSON5 config file (TLS, users, access control); --connect and --listen, when
    /// given, replace its endpoints.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

impl ZenohArgs {
    /// True when the command goes to a rig's gateway rather than to this host's benches.
    pub fn remote(&self) -> bool {
        !self.connect.is_empty() || self.zenoh_config.is_some()
    }
}

/// What `…/info` answers: the run as its registry entry says, and the gateway's counts.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunInfo {
    pub rig: String,
    /// `running`, or `ended` once the plant's last sample went out.
    pub status: String,
    pub published: u64,
    /// Samples the gateway's tap lost because it fell behind (the chain never waits for it).
    pub lost: u64,
    /// Faults from Zenoh that did not parse or failed their checks.
    pub refused: u64,
    pub run: RunEntry,
    /// The scenario and airframe files as the run read them: another host needs no copy.
    pub scenario_file: String,
    pub scenario_toml: String,
    pub airframe_file: String,
    pub airframe_toml: String,
}

impl RunInfo {
    /// Where the scenario and airframe files go under `dir` (`<dir>/<file name>`).
    fn input_paths(&self, dir: &Path) -> anyhow::Result<(PathBuf, PathBuf)> {
        let file = |name: &str| {
            let name = Path::new(name).file_name().map(|n| n.to_owned()).context("a file name")?;
            Ok::<_, anyhow::Error>(dir.join(name))
        };
        Ok((file(&self.scenario_file)?, file(&self.airframe_file)?))
    }

    /// Keeps the scenario and airframe files under `dir`, the scenario's `airframe` pointing
    /// at the copy beside it (so the folder loads on its own); returns the run's scenario.
    pub fn write_inputs(&self, dir: &Path) -> anyhow::Result<hil_harness::Scenario> {
        let (sp, ap) = self.input_paths(dir)?;
        if sp == ap {
            bail!("run {}: its scenario and airframe files have one name", self.run.run_id);
        }
        let mut doc: toml_edit::DocumentMut =
            self.scenario_toml.parse().with_context(|| format!("run {}: its scenario", self.run.run_id))?;
        let name = ap.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        doc["airframe"] = toml_edit::value(name);
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::write(&sp, doc.to_string()).with_context(|| format!("writing {}", sp.display()))?;
        std::fs::write(&ap, &self.airframe_toml).with_context(|| format!("writing {}", ap.display()))?;
        self.scenario(dir)
    }

    /// The run's scenario from the texts, as if its files were under `dir`, with the run's
    /// rate and length (a command line's overrides).
    pub fn scenario(&self, dir: &Path) -> anyhow::Result<hil_harness::Scenario> {
        let (sp, ap) = self.input_paths(dir)?;
        let mut s = hil_harness::Scenario::from_toml_with_airframe(&sp, &self.scenario_toml, &ap, &self.airframe_toml)
            .with_context(|| format!("run {}: its scenario", self.run.run_id))?;
        if self.run.rate_hz > 0 {
            s.rate_hz = self.run.rate_hz;
        }
        if self.run.cycles > 0 {
            s.duration_s = self.run.cycles as f64 / f64::from(s.rate_hz);
        }
        Ok(s)
    }
}

/// The key of `topic` of run `run_id` on rig `rig`.
pub fn key(rig: &str, run_id: &str, topic: &str) -> String {
    format!("hil/{rig}/{run_id}/{topic}")
}

/// A sample type the gateway carries: its key's last part and its layout as bytes.
pub trait Wire: Topic + bytemuck::Pod {
    const KEY: &'static str;
    /// One sample a plant cycle: a gap in the cycles is a lost sample.
    const PER_CYCLE: bool;
}

macro_rules! wire {
    ($($t:ty => $k:literal, $c:literal);* $(;)?) => {
        $(impl Wire for $t { const KEY: &'static str = $k; const PER_CYCLE: bool = $c; })*
    };
}
wire! {
    hil_harness::wire::PlantSample => "plant", true;
    hil_harness::wire::DisturbanceEstimate => "estimate", true;
    hil_harness::wire::SafetyVerdict => "verdict", true;
    hil_harness::wire::FaultCommand => "fault", false;
    hil_harness::wire::EscCommand => "esc/command", true;
    hil_harness::wire::EscTelemetry => "esc/telemetry", false;
}

/// The encoding a sample of `T` travels with.
pub fn encoding<T: Wire>() -> zenoh::bytes::Encoding {
    zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(T::TYPE_NAME)
}

/// A sample of `T` from its bytes: the size must be the layout's.
pub fn decode<T: Wire>(bytes: &[u8]) -> anyhow::Result<T> {
    bytemuck::try_pod_read_unaligned::<T>(bytes)
        .map_err(|_| anyhow::anyhow!("{} bytes is not a {} ({} bytes)", bytes.len(), T::TYPE_NAME, size_of::<T>()))
}

/// A rig name fit for a key and a folder: letters, digits, `-`, `_`, `.` (not dots alone);
/// 1 to 64 of them.
pub fn check_rig(rig: &str) -> anyhow::Result<()> {
    let ok = !rig.is_empty()
        && rig.len() <= 64
        && rig.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'))
        && !rig.bytes().all(|b| b == b'.');
    if !ok {
        bail!("--rig `{rig}`: a rig name is 1 to 64 letters, digits, `-`, `_` or `.` (it is a part of every key)");
    }
    Ok(())
}

/// `hil/<rig>/<run-id>/<topic>` → (rig, run id, topic), with the rig and the run id fit for a
/// folder (a key from the network names one on disk).
pub fn parts(k: &str) -> Option<(&str, &str, &str)> {
    let rest = k.strip_prefix("hil/")?;
    let (rig, rest) = rest.split_once('/')?;
    let (run, topic) = rest.split_once('/')?;
    let run_ok = hil_harness::bus::BusConfig::for_run(run).is_ok();
    (check_rig(rig).is_ok() && run_ok).then_some((rig, run, topic))
}

/// This host's name, the default rig name (`rig` if it is not fit for a key).
pub fn default_rig() -> String {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default().trim().to_string();
    if check_rig(&name).is_ok() { name } else { "rig".into() }
}

/// The Zenoh links this build has (the zenoh crate's features).
#[cfg(not(feature = "zenoh-tls"))]
const LINKS: [&str; 1] = ["tcp"];
#[cfg(feature = "zenoh-tls")]
const LINKS: [&str; 2] = ["tcp", "tls"];

/// An endpoint as Zenoh reads it (`tcp/HOST:PORT`), checked before any session opens.
/// Zenoh's own parse takes any `proto/address`; a port that is no number, an IPv4 address
/// out of range or a link not built in (only TCP is) would fail later, in the gateway of a
/// run already flying.
fn check_endpoint(flag: &str, e: &str) -> anyhow::Result<()> {
    let ep = e
        .parse::<zenoh::config::EndPoint>()
        .map_err(|err| anyhow::anyhow!("{flag} `{e}`: not a Zenoh endpoint such as {DEFAULT_LISTEN} ({err})"))?;
    let proto = ep.protocol().as_str().to_owned();
    if !LINKS.contains(&proto.as_str()) {
        let links = LINKS.map(|l| format!("{l}/HOST:PORT")).join(" or ");
        bail!("{flag} `{e}`: protocol `{proto}` is not built in; {links} only, such as {DEFAULT_LISTEN}");
    }
    check_tcp_address(ep.address().as_str()).map_err(|why| anyhow::anyhow!("{flag} `{e}`: {why}"))
}

/// `HOST:PORT` with an IP address or a host name, and a port number.
fn check_tcp_address(a: &str) -> Result<(), String> {
    if a.parse::<std::net::SocketAddr>().is_ok() {
        return Ok(());
    }
    let Some((host, port)) = a.rsplit_once(':') else { return Err(format!("`{a}` has no port (HOST:PORT)")) };
    if port.parse::<u16>().is_err() {
        return Err(format!("port `{port}` is not a number from 0 to 65535"));
    }
    let numeric = host.bytes().all(|b| b.is_ascii_digit() || b == b'.');
    if host.starts_with('[') || (numeric && !host.is_empty()) {
        return Err(format!("`{host}` is not an IP address"));
    }
    let name = |l: &str| !l.is_empty() && l.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-');
    if host.len() > 253 || !host.split('.').all(name) {
        return Err(format!("`{host}` is not a host name or an IP address"));
    }
    Ok(())
}

/// A session's config: the file's (if any), else a peer that listens (the gateway) or a
/// client that connects, multicast scouting off (a session meets only the endpoints it is
/// given, so tests and rigs stay apart); then the endpoints.
pub fn config(file: Option<&Path>, listen: &[String], connect: &[String]) -> anyhow::Result<zenoh::Config> {
    config_as(file, listen, connect, false)
}

/// [`config`] for a session that outlives its peers (`bench record`): a peer that keeps
/// trying its endpoints, so it starts before a rig's gateway and follows it from run to run.
pub fn persistent_config(file: Option<&Path>, connect: &[String]) -> anyhow::Result<zenoh::Config> {
    config_as(file, &[], connect, true)
}

fn config_as(
    file: Option<&Path>,
    listen: &[String],
    connect: &[String],
    persistent: bool,
) -> anyhow::Result<zenoh::Config> {
    for e in listen {
        check_endpoint("--listen", e)?;
    }
    for e in connect {
        check_endpoint("--connect", e)?;
    }
    let mut c = match file {
        Some(f) => {
            if !f.exists() {
                bail!("--zenoh-config {}: no such file", f.display());
            }
            zenoh::Config::from_file(f).map_err(|e| anyhow::anyhow!("--zenoh-config {}: {e}", f.display()))?
        }
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v).map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"))
    };
    if file.is_none() {
        // A gateway is a peer others connect to; a remote command is a client of it.
        let mode = if listen.is_empty() && !persistent { "\"client\"" } else { "\"peer\"" };
        set(&mut c, "mode", mode.into())?;
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
        if persistent {
            // No port of its own.
            set(&mut c, "listen/endpoints", "[]".into())?;
        }
    }
    if persistent {
        // Open returns at once and the links come when they can, again after each run. A
        // gateway holds a real-time run's first samples for 0.8 s at most (1 kHz): a retry
        // every 200 ms at most leaves room for the link and the subscription under load (at
        // 500 ms, a loaded CI run once joined 72 cycles late).
        set(&mut c, "connect/timeout_ms", "-1".into())?;
        set(&mut c, "connect/exit_on_failure", "false".into())?;
        let retry = "{period_init_ms: 100, period_max_ms: 200, period_increase_factor: 2}";
        set(&mut c, "connect/retry", retry.into())?;
    }
    let list = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
    if !listen.is_empty() {
        set(&mut c, "listen/endpoints", list(listen))?;
    }
    if !connect.is_empty() {
        set(&mut c, "connect/endpoints", list(connect))?;
    }
    Ok(c)
}

pub fn open(c: zenoh::Config) -> anyhow::Result<zenoh::Session> {
    zenoh::open(c).wait().map_err(|e| anyhow::anyhow!("opening the Zenoh session: {}", reason(&e.to_string())))
}

/// Zenoh's error text without the source location it appends (` at <file>:<line>.`), which
/// names a path on the build machine and nothing the user can act on.
fn reason(text: &str) -> &str {
    text.rfind(" at /").map_or(text, |i| text[..i].trim_end())
}

#[cfg(test)]
mod reason_tests {
    use super::reason;

    #[test]
    fn zenoh_errors_lose_their_source_location() {
        let e = "Unable to connect to any of [Single(tcp/10.77.0.1:7447)]!  at /root/.cargo/registry/src/zenoh-1.10.2/src/net/runtime/orchestrator.rs:447.";
        assert_eq!(reason(e), "Unable to connect to any of [Single(tcp/10.77.0.1:7447)]!");
        assert_eq!(reason("no location"), "no location");
    }
}

#[cfg(test)]
mod tests {
    use super::check_endpoint;

    #[test]
    fn endpoints_are_checked_to_the_port() {
        for ok in ["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/0.0.0.0:0", "tcp/localhost:7447", "tcp/rig-1.lab:7447"]
        {
            check_endpoint("--listen", ok).unwrap_or_else(|e| panic!("{ok}: {e:#}"));
        }
        for (bad, says) in [
            ("tcp/127.0.0.1:notaport", "port `notaport` is not a number"),
            ("tcp/127.0.0.1:65536", "port `65536`"),
            ("tcp/300.1.1.1:7447", "`300.1.1.1` is not an IP address"),
            ("tcp/[::g]:7447", "`[::g]` is not an IP address"),
            ("tcp/127.0.0.1", "has no port"),
            ("tcp/a_b:7447", "`a_b` is not a host name"),
            ("udp/127.0.0.1:7447", "protocol `udp` is not built in"),
            ("bogus/endpoint", "protocol `bogus` is not built in"),
        ] {
            let e = check_endpoint("--listen", bad).expect_err(bad).to_string();
            assert!(e.starts_with(&format!("--listen `{bad}`: ")) && e.contains(says), "{bad}: {e}");
        }
    }
}
