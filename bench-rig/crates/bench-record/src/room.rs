//! Room on disk for what a run writes: the recording's expected size (rate × duration × bytes a
//! cycle, measured on the shipped scenarios) checked against its folder's free space before
//! anything starts, and the same for `bench recover`'s rewritten copy. A disk that fills
//! anyway is the recorder's [`crate::record::WriteFailed`].

use std::path::{Path, PathBuf};

use hil_harness::Scenario;
use hil_harness::bus::{Bytes, Room};

/// LZ4-compressed MCAP a cycle: the plant sample, estimate and verdict of the run's `n`
/// rotors (850 + 40·n bytes), and per second of flight the derived channels (/tf at 100 Hz,
/// /scene at 30 Hz, /log: 35 000 + 4000·n). Measured at 250 Hz–10 kHz on the hexacopter,
/// quadcopter and octocopter scenarios; `tests/tests/fullness.rs` checks that a run stays
/// under it.
const PER_CYCLE: (u64, u64) = (850, 40);
const PER_SECOND: (u64, u64) = (35_000, 4000);
/// `[can]`: the ESC commands and telemetry in the recording, and `can-bus.log` (each ESC's
/// command and status frames), per rotor and cycle.
const CAN_PER_ROTOR_CYCLE: u64 = 60 + 200;
/// The attachments, the summary section and the small files (summary.json, plant-timing.json).
const FIXED: u64 = 1 << 20;
/// The check asks this much more than the estimate.
const MARGIN_PERCENT: u64 = 25;

/// A run's expected bytes on disk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Expected {
    pub bytes: u64,
    pub cycles: u64,
    /// Why it is only a guess (then a run that may not fit is warned about, not refused).
    pub guess: Option<&'static str>,
}

/// What `s` will write in its run folder.
pub fn expected(s: &Scenario) -> Expected {
    let n = s.airframe.n_rotors() as u64;
    let cycles = s.cycles();
    let seconds = s.duration_s.max(0.0).ceil() as u64;
    let mut bytes = cycles.saturating_mul(PER_CYCLE.0 + PER_CYCLE.1 * n)
        + seconds.saturating_mul(PER_SECOND.0 + PER_SECOND.1 * n)
        + FIXED;
    let mut guess = None;
    if s.can.is_some() {
        bytes = bytes.saturating_add(cycles.saturating_mul(CAN_PER_ROTOR_CYCLE * n));
        guess = Some("a guess: the ESCs' telemetry and the CAN capture go at the ESCs' own rates");
    }
    Expected { bytes, cycles, guess }
}

/// A folder without the room something needs; says the numbers and what to do.
#[derive(Debug)]
pub struct NoRoom {
    pub dir: PathBuf,
    /// What needs it, as said: "this run: its recording".
    pub what: String,
    pub need: Bytes,
    /// How `need` was found, as said.
    pub how: String,
    pub room: Room,
    pub hint: &'static str,
}

impl std::fmt::Display for NoRoom {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "not enough room in {} for {} needs about {} ({}), and the disk has {}; {}",
            self.dir.display(),
            self.what,
            self.need,
            self.how,
            self.room,
            self.hint
        )
    }
}

impl std::error::Error for NoRoom {}

/// Whether `dir` has room for run `s`: Ok(None) if so (or the room cannot be asked),
/// Ok(Some(warning)) if it may not and the size is a guess, [`NoRoom`] if it has not.
pub fn check_run(dir: &Path, s: &Scenario) -> Result<Option<String>, NoRoom> {
    let Ok(room) = Room::of(dir) else { return Ok(None) };
    let e = expected(s);
    let need = e.bytes + e.bytes * MARGIN_PERCENT / 100;
    if room.free >= need {
        return Ok(None);
    }
    let per_cycle = e.bytes / e.cycles.max(1);
    let how = format!(
        "{} cycles at {} Hz, about {per_cycle} bytes a cycle, and a {MARGIN_PERCENT} % margin",
        e.cycles, s.rate_hz
    );
    if let Some(guess) = e.guess {
        return Ok(Some(format!(
            "the run in {} may fill its disk: it may write about {} ({guess}; {how}), and the disk has {room}",
            dir.display(),
            Bytes(need)
        )));
    }
    Err(NoRoom {
        dir: dir.to_owned(),
        what: "this run: its recording".into(),
        need: Bytes(need),
        how,
        room,
        hint: "make room, record elsewhere (--out) or shorten the run (--duration-s); nothing was started",
    })
}

/// Whether `dir` has room for a rewritten copy of the `len`-byte recording `path` (recover
/// writes it beside the original before the original is renamed).
pub fn check_copy(path: &Path, len: u64) -> Result<(), NoRoom> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let Ok(room) = Room::of(dir) else { return Ok(()) };
    let need = len + len / 10;
    if room.free >= need {
        return Ok(());
    }
    Err(NoRoom {
        dir: dir.to_owned(),
        what: format!("a recovered copy of {}: it", path.display()),
        need: Bytes(need),
        how: "the original's size and a 10 % margin".into(),
        room,
        hint: "the original is left as it is; make room, or copy the folder to a disk with room and recover the copy there",
    })
}
