//! Room in /dev/shm for a run. iceoryx2 sizes its segments with `ftruncate`, which on tmpfs
//! reserves nothing: a page is found when first touched, and a full /dev/shm then kills the
//! process that touches it with SIGBUS (the orchestrator too: exit 135, the run's files left).
//! So `bench run` checks the room before anything exists ([`check_shm_room`] against
//! [`expected_shm_bytes`]), and once the run's segments exist it gives each one all its pages
//! with `posix_fallocate` ([`ShmReservation`]): a full /dev/shm is then an error at the start,
//! not a signal in flight.

use std::collections::HashSet;
use std::ffi::OsString;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::{BusConfig, LIVE_MAX_SUBSCRIBERS, SHM_DIR};

/// A size in bytes, shown as `df -h` would (KiB, MiB, GiB).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Bytes(pub u64);

impl std::fmt::Display for Bytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let b = self.0 as f64;
        match self.0 {
            0..1024 => write!(f, "{} bytes", self.0),
            1024..0x10_0000 => write!(f, "{:.0} KiB", b / 1024.0),
            0x10_0000..0x4000_0000 => write!(f, "{:.1} MiB", b / f64::from(1 << 20)),
            _ => write!(f, "{:.1} GiB", b / f64::from(1 << 30)),
        }
    }
}

/// The free and total bytes of a file system (free: what a user other than root may take,
/// as `df` shows it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Room {
    pub free: u64,
    pub total: u64,
}

impl Room {
    /// The room of the file system that holds `path` (statvfs).
    pub fn of(path: &Path) -> std::io::Result<Room> {
        let s = rustix::fs::statvfs(path)?;
        Ok(Room { free: s.f_bavail.saturating_mul(s.f_frsize), total: s.f_blocks.saturating_mul(s.f_frsize) })
    }
}

impl std::fmt::Display for Room {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} free of {}", Bytes(self.free), Bytes(self.total))
    }
}

/// The shared memory of one run's nodes (roles and orchestrator), each segment rounded up to
/// whole pages, as iceoryx2 0.10 makes it for the bench's services. The samples have fixed
/// sizes, so neither the airframe nor the rate changes it; a `[can]` run adds the bridge,
/// esc-sim and two topics. Measured on the shipped scenarios (25.7 MB and 35.6 MB);
/// `tests/tests/fullness.rs` checks that a run stays within [`expected_shm_bytes`].
const RUN_SHM: u64 = 26_500_000;
const CAN_SHM: u64 = 36_500_000;
/// One onlooker (console, Foxglove server, gateway): its node and a connection per live topic.
const ONLOOKER_SHM: u64 = 200_000;
/// The check before anything exists asks this much more than the estimate.
const SHM_MARGIN_PERCENT: u64 = 10;
/// tmpfs gives memory in pages.
const PAGE: u64 = 4096;

/// The shared memory a run takes at most, with room for every onlooker it admits.
pub fn expected_shm_bytes(can: bool) -> u64 {
    (if can { CAN_SHM } else { RUN_SHM }) + LIVE_MAX_SUBSCRIBERS as u64 * ONLOOKER_SHM
}

/// /dev/shm cannot hold the run.
#[derive(Debug, thiserror::Error)]
pub enum ShmError {
    /// Before anything exists: less room than the run will take.
    #[error(
        "not enough room in {SHM_DIR} for this run: its shared memory takes about {need} ({expected} and a {SHM_MARGIN_PERCENT} % margin), and {SHM_DIR} has {room}; make room there (ls -la {SHM_DIR}) or mount it larger (Docker: --shm-size); nothing was started"
    )]
    NoRoom { need: Bytes, expected: Bytes, room: Room },
    /// A segment of the run could not be given its pages.
    #[error(
        "{SHM_DIR} is full: the run's segment {} ({size}) could not be given its memory: {source}; the run's {segments} segments take {total}, {reserved} of it reserved, and {SHM_DIR} has {room}",
        path.display()
    )]
    Full {
        path: PathBuf,
        size: Bytes,
        segments: usize,
        total: Bytes,
        reserved: Bytes,
        room: Room,
        source: std::io::Error,
    },
    #[error("cannot reserve the run's segment {}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

/// Whether /dev/shm has room for `expected` bytes and the margin; Ok(None) when it cannot be
/// asked (no /dev/shm: iceoryx2 then fails on its own, with its own message).
pub fn check_shm_room(expected: u64) -> Result<Option<Room>, ShmError> {
    let Ok(room) = Room::of(Path::new(SHM_DIR)) else { return Ok(None) };
    let need = expected + expected * SHM_MARGIN_PERCENT / 100;
    if room.free < need {
        return Err(ShmError::NoRoom { need: Bytes(need), expected: Bytes(expected), room });
    }
    Ok(Some(room))
}

/// The run's segments in /dev/shm, each given all its pages once ([`Self::reserve_new`]).
#[derive(Debug)]
pub struct ShmReservation {
    prefix: String,
    done: HashSet<OsString>,
    reserved: u64,
    last: Option<Instant>,
}

impl ShmReservation {
    pub fn new(bus: &BusConfig) -> Self {
        ShmReservation { prefix: bus.prefix().to_owned(), done: HashSet::new(), reserved: 0, last: None }
    }

    /// Bytes reserved so far (whole pages).
    pub fn reserved(&self) -> u64 {
        self.reserved
    }

    /// Gives every segment of the run not reserved yet all its pages. One still of size zero
    /// (being made) is left for the next call. Returns the bytes newly reserved.
    pub fn reserve_new(&mut self) -> Result<u64, ShmError> {
        self.last = Some(Instant::now());
        let mut added = 0;
        for e in std::fs::read_dir(SHM_DIR).into_iter().flatten().flatten() {
            let name = e.file_name();
            if !name.as_encoded_bytes().starts_with(self.prefix.as_bytes()) || self.done.contains(&name) {
                continue;
            }
            let path = e.path();
            let Some(size) = self.reserve(&path)? else { continue };
            self.done.insert(name);
            let pages = size.div_ceil(PAGE) * PAGE;
            self.reserved += pages;
            added += pages;
        }
        Ok(added)
    }

    /// [`Self::reserve_new`] if `every` has passed since it last ran (the segments of an
    /// onlooker that joins later); Ok otherwise.
    pub fn poll(&mut self, every: Duration) -> Result<(), ShmError> {
        if self.last.is_some_and(|t| t.elapsed() < every) {
            return Ok(());
        }
        self.reserve_new().map(|_| ())
    }

    /// One segment: its size, once its pages are its own; None if it is gone or not sized yet.
    fn reserve(&self, path: &Path) -> Result<Option<u64>, ShmError> {
        let io = |source| ShmError::Io { path: path.to_owned(), source };
        let f = match std::fs::OpenOptions::new().read(true).write(true).custom_flags(libc::O_NOFOLLOW).open(path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io(e)),
        };
        let size = f.metadata().map_err(io)?.len();
        if size == 0 {
            return Ok(None);
        }
        match allocate(&f, size) {
            Ok(()) => Ok(Some(size)),
            Err(source) if source.raw_os_error() == Some(libc::ENOSPC) => {
                let (segments, total) = self.segments();
                Err(ShmError::Full {
                    path: path.to_owned(),
                    size: Bytes(size),
                    segments,
                    total: Bytes(total),
                    reserved: Bytes(self.reserved),
                    room: Room::of(Path::new(SHM_DIR)).unwrap_or(Room { free: 0, total: 0 }),
                    source,
                })
            }
            Err(e) => Err(io(e)),
        }
    }

    /// The run's segments in /dev/shm now, and the pages they take in all.
    fn segments(&self) -> (usize, u64) {
        let sizes = std::fs::read_dir(SHM_DIR).into_iter().flatten().flatten().filter_map(|e| {
            let ours = e.file_name().as_encoded_bytes().starts_with(self.prefix.as_bytes());
            ours.then(|| e.metadata().map_or(0, |m| m.len().div_ceil(PAGE) * PAGE))
        });
        sizes.fold((0, 0), |(n, t), s| (n + 1, t + s))
    }
}

/// Gives the first `len` bytes of `file` their blocks (or pages) now (fallocate, its size
/// unchanged where it is larger already): writing there later cannot find the disk full.
pub fn allocate(file: &std::fs::File, len: u64) -> std::io::Result<()> {
    loop {
        match rustix::fs::fallocate(file, rustix::fs::FallocateFlags::empty(), 0, len) {
            Err(rustix::io::Errno::INTR) => continue,
            r => return r.map_err(std::io::Error::from),
        }
    }
}

/// Gives an unnamed file (opened with O_TMPFILE) the name `path`, which must be free: a file
/// there, or a symlink, is `AlreadyExists`, never replaced or followed.
pub fn name_unnamed(file: &std::fs::File, path: &Path) -> std::io::Result<()> {
    let fd = format!("/proc/self/fd/{}", std::os::fd::AsRawFd::as_raw_fd(file));
    let (cwd, follow) = (rustix::fs::CWD, rustix::fs::AtFlags::SYMLINK_FOLLOW);
    // The /proc link is followed to the open file; the new name is made, never followed.
    rustix::fs::linkat(cwd, fd.as_str(), cwd, path, follow).map_err(std::io::Error::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_read_as_df_shows_them() {
        assert_eq!(Bytes(812).to_string(), "812 bytes");
        assert_eq!(Bytes(64 << 10).to_string(), "64 KiB");
        assert_eq!(Bytes(26_500_000).to_string(), "25.3 MiB");
        assert_eq!(Bytes(3 << 30).to_string(), "3.0 GiB");
    }

    #[test]
    fn a_segment_gets_every_page_it_has() {
        let bus = BusConfig::for_run("reservetest1").unwrap_or_else(|e| panic!("{e}"));
        let path = Path::new(SHM_DIR).join(format!("{}seg.data", bus.prefix()));
        let f = std::fs::File::create(&path).expect("segment");
        f.set_len(3 * PAGE + 1).expect("sized");
        let blocks = |p: &Path| std::os::unix::fs::MetadataExt::blocks(&std::fs::metadata(p).expect("stat"));
        assert_eq!(blocks(&path), 0, "ftruncate reserves nothing on tmpfs");
        let mut r = ShmReservation::new(&bus);
        assert_eq!(r.reserve_new().expect("reserved"), 4 * PAGE);
        assert!(blocks(&path) * 512 >= 4 * PAGE, "{} blocks", blocks(&path));
        // Once only.
        assert_eq!(r.reserve_new().expect("again"), 0);
        assert_eq!(r.reserved(), 4 * PAGE);
        std::fs::remove_file(&path).expect("removed");
    }
}
