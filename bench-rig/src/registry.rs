//! The run registry: one owner-only JSON entry per live run under the bench root, which
//! `bench list`, `inject`, `watch`, `foxglove` and the gateway read to find a run.

use std::path::{Path, PathBuf};

use hil_harness::bus;
use serde::{Deserialize, Serialize};

use crate::exit::CliError;
use crate::roles::Clock;

/// What `bench list` shows; written to <root>/runs/<id>.json while a run is alive.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunEntry {
    pub run_id: String,
    pub pid: u32,
    pub scenario: String,
    /// The scenario file (absolute), so an onlooker knows the airframe and thresholds.
    #[serde(default)]
    pub scenario_path: PathBuf,
    pub out: PathBuf,
    /// When the run started, ns since the Unix epoch: live log time is this + simulated time.
    #[serde(default)]
    pub started_utc_ns: u64,
    pub n_rotors: usize,
    pub roles: Vec<(String, u32)>,
    /// The run has a `[can]` table (ESC faults apply).
    #[serde(default)]
    pub can: bool,
    /// The CPU the roles are pinned to (`--cpu`), which onlookers keep off.
    #[serde(default)]
    pub chain_cpu: Option<usize>,
    /// The run's clock, plant rate and length, overrides applied (0 and `None`: not known).
    #[serde(default)]
    pub clock: Option<Clock>,
    #[serde(default)]
    pub rate_hz: u32,
    #[serde(default)]
    pub cycles: u64,
}

pub fn registry_dir() -> PathBuf {
    Path::new(bus::DEFAULT_ROOT).join("runs")
}

/// Writes the run's registry entry, owner-only like the run's shared memory: another user
/// learns nothing of the run. Renamed into place, so a reader never sees half of it.
pub fn register(file: &Path, entry: &RunEntry) -> anyhow::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let tmp = file.with_extension("json.new");
    let f = std::fs::OpenOptions::new().write(true).create(true).truncate(true).mode(0o600).open(&tmp);
    if let Ok(mut f) = f
        && f.write_all(&serde_json::to_vec_pretty(entry)?).is_ok()
    {
        std::fs::rename(&tmp, file).ok();
    }
    Ok(())
}

/// The benches running on this host, from the registry `bench run` keeps under the root
/// path. Another user's benches are not readable: that is a clear error, not "none running".
pub fn running() -> Result<Vec<RunEntry>, CliError> {
    // A root another user made or loosened may hold entries planted to mislead (exit 2).
    bus::check_root(bus::DEFAULT_ROOT).map_err(|e| CliError::usage(e.into()))?;
    let mut out = Vec::new();
    let reg = registry_dir();
    let dir = match std::fs::read_dir(&reg) {
        Ok(d) => d,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
            return Err(not_yours(&format!("the bench root {}", bus::DEFAULT_ROOT), Path::new(bus::DEFAULT_ROOT)));
        }
        Err(e) => return Err(anyhow::Error::from(e).context(format!("reading {}", reg.display())).into()),
    };
    for e in dir.flatten() {
        let p: PathBuf = e.path();
        let bytes = match std::fs::read(&p) {
            Ok(b) => b,
            Err(err) if err.kind() == std::io::ErrorKind::PermissionDenied => {
                let id = p.file_stem().map_or_else(String::new, |s| s.to_string_lossy().into_owned());
                return Err(not_yours(&format!("bench run {id}"), &p));
            }
            Err(_) => continue,
        };
        if p.extension().is_none_or(|x| x != "json") {
            continue;
        }
        let Ok(entry) = serde_json::from_slice::<RunEntry>(&bytes) else { continue };
        if orchestrator_alive(&entry) {
            out.push(entry);
        } else {
            std::fs::remove_file(&p).ok();
        }
    }
    out.sort_by(|a, b| a.run_id.cmp(&b.run_id));
    Ok(out)
}

/// Removes the entries of runs whose orchestrator is gone (a `kill -9`, a power cut), and
/// the half-written `<id>.json.new` of one killed while it registered. `bench run` calls it
/// at start, so a dead run is never listed. Returns the run ids removed.
pub fn sweep_dead() -> Vec<String> {
    let mut gone = Vec::new();
    for e in std::fs::read_dir(registry_dir()).into_iter().flatten().flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(id) = name.strip_suffix(".json").or_else(|| name.strip_suffix(".json.new")) else { continue };
        let entry = std::fs::read(&p).ok().and_then(|b| serde_json::from_slice::<RunEntry>(&b).ok());
        let dead = match entry {
            Some(entry) => !orchestrator_alive(&entry),
            // Unreadable: another user's (left alone), or cut short by a kill mid-write.
            None => e.metadata().is_ok_and(|m| is_own(&m) && m.modified().is_ok_and(older_than_a_minute)),
        };
        if dead && std::fs::remove_file(&p).is_ok() {
            gone.push(id.to_owned());
        }
    }
    gone
}

fn is_own(m: &std::fs::Metadata) -> bool {
    std::os::unix::fs::MetadataExt::uid(m) == rustix::process::geteuid().as_raw()
}

fn older_than_a_minute(t: std::time::SystemTime) -> bool {
    t.elapsed().is_ok_and(|d| d > std::time::Duration::from_secs(60))
}

/// The run's orchestrator still runs: its pid exists and was not taken by a later process (a
/// pid is reused once its owner is gone, and a process that started after the run did is not
/// its orchestrator).
fn orchestrator_alive(entry: &RunEntry) -> bool {
    match process_start_utc_ns(entry.pid) {
        None => false,
        // Two seconds of slack: /proc gives boot time in seconds and start times in ticks.
        Some(start) => entry.started_utc_ns == 0 || start <= entry.started_utc_ns.saturating_add(2_000_000_000),
    }
}

/// When process `pid` started, ns since the Unix epoch (from /proc); None if it is gone.
fn process_start_utc_ns(pid: u32) -> Option<u64> {
    // USER_HZ, the unit of /proc's start times: 100 on every Linux architecture's ABI.
    const TICKS_PER_S: u64 = 100;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Field 22 (starttime) counts from after the command name, which may hold spaces.
    let after_name = &stat[stat.rfind(')')? + 1..];
    let ticks: u64 = after_name.split_whitespace().nth(19)?.parse().ok()?;
    let boot_s: u64 = std::fs::read_to_string("/proc/stat")
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix("btime "))
        .and_then(|v| v.trim().parse().ok())?;
    Some(boot_s * 1_000_000_000 + ticks * (1_000_000_000 / TICKS_PER_S))
}

/// "permission denied: bench run X is owned by root".
fn not_yours(what: &str, path: &Path) -> CliError {
    use std::os::unix::fs::MetadataExt;
    let owner = std::fs::metadata(path).map_or_else(|_| "another user".into(), |m| bus::user_name(m.uid()));
    CliError::usage(anyhow::anyhow!("permission denied: {what} is owned by {owner}; run this as {owner}"))
}

/// The running bench `run` names, or the only one running.
pub fn pick_run(run: Option<&str>) -> Result<RunEntry, CliError> {
    let runs = running()?;
    Ok(match run {
        Some(id) => runs.iter().find(|r| r.run_id == id).cloned().ok_or_else(|| {
            CliError::usage(anyhow::anyhow!("no running bench with run id `{id}` (see `bench list`)"))
        })?,
        None => match runs.as_slice() {
            [one] => one.clone(),
            [] => return Err(CliError::usage(anyhow::anyhow!("no bench is running (start one with `bench run`)"))),
            many => {
                let ids: Vec<&str> = many.iter().map(|r| r.run_id.as_str()).collect();
                return Err(CliError::usage(anyhow::anyhow!(
                    "{} benches are running ({}): pick one with --run",
                    ids.len(),
                    ids.join(", ")
                )));
            }
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(pid: u32, started_utc_ns: u64) -> RunEntry {
        serde_json::from_value(serde_json::json!({"run_id": "t", "pid": pid, "scenario": "x", "out": "/x",
            "started_utc_ns": started_utc_ns, "n_rotors": 6, "roles": []}))
        .expect("entry")
    }

    #[test]
    fn an_orchestrator_is_alive_only_if_its_pid_is_the_process_that_started_the_run() {
        let now = bench_record::time::utc_now_ns();
        assert!(orchestrator_alive(&entry(std::process::id(), now)));
        // The pid is this test now, which started long after a run of 1970: reused.
        assert!(!orchestrator_alive(&entry(std::process::id(), 1_000_000_000)));
        assert!(!orchestrator_alive(&entry(u32::MAX, now)));
        let started = process_start_utc_ns(std::process::id()).expect("this process");
        assert!(started <= now && now - started < 600_000_000_000, "{started} vs {now}");
    }
}
