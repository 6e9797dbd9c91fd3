//! Run folders: created, never clobbered. A folder that holds a run is refused (or its files
//! are moved aside under a dated name first), and every file of a run is created new, never
//! through a symlink a user planted there (`fs.protected_symlinks` is 0 on many containers).

use std::fs::File;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

/// The files whose presence says a folder holds a run.
pub const RUN_FILES: [&str; 3] = ["run.mcap", "summary.json", "plant-timing.json"];

/// What `--overwrite` moves aside: a run's files and what `bench recover` and the console
/// left beside them, so nothing of the old run is taken for the new one's.
const MOVED: [&str; 6] =
    ["run.mcap", "summary.json", "plant-timing.json", "roles.log", "run.mcap.truncated", "run.mcap.recovering"];

/// A file is in the way: the bench would have to overwrite it.
#[derive(Debug)]
pub struct Exists {
    pub path: PathBuf,
    /// What to do about it, said to the user.
    pub hint: &'static str,
}

impl std::fmt::Display for Exists {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} already exists; {}", self.path.display(), self.hint)
    }
}

impl std::error::Error for Exists {}

/// Whether something (a file, a folder, a symlink, dangling or not) is at `path`.
fn present(path: &Path) -> bool {
    path.symlink_metadata().is_ok()
}

/// The first of [`RUN_FILES`] in `dir`, if it holds a run.
pub fn holds_run(dir: &Path) -> Option<PathBuf> {
    RUN_FILES.iter().map(|f| dir.join(f)).find(|p| present(p))
}

/// Moves a run's files in `dir` aside as `<name>.<stamp>.old` (`.1.old`, `.2.old`, … if that
/// is taken), never replacing anything. Returns the (old, new) names moved.
pub fn move_aside(dir: &Path, stamp: &str) -> std::io::Result<Vec<(PathBuf, PathBuf)>> {
    let mut moved = Vec::new();
    for name in MOVED {
        let from = dir.join(name);
        if !present(&from) {
            continue;
        }
        let to = (0..1000)
            .map(|n| if n == 0 { format!("{name}.{stamp}.old") } else { format!("{name}.{stamp}.{n}.old") })
            .map(|n| dir.join(n))
            .find(|p| !present(p))
            .ok_or_else(|| std::io::Error::other(format!("{}: no free dated name", from.display())))?;
        rename_noreplace(&from, &to)?;
        moved.push((from, to));
    }
    Ok(moved)
}

/// `from` renamed to `to` only if nothing is at `to`: a hard link (which fails on an existing
/// name and links a symlink itself, not its target), then the old name removed.
pub fn rename_noreplace(from: &Path, to: &Path) -> std::io::Result<()> {
    let named =
        |e: std::io::Error| std::io::Error::new(e.kind(), format!("{} to {}: {e}", from.display(), to.display()));
    std::fs::hard_link(from, to).map_err(named)?;
    std::fs::remove_file(from).map_err(named)
}

/// Creates `path` for writing: `O_CREAT | O_EXCL | O_NOFOLLOW`, so an existing file is an
/// error (named [`Exists`]) and a symlink is never followed.
pub fn create_new(path: &Path) -> anyhow::Result<File> {
    let f = std::fs::OpenOptions::new().write(true).create_new(true).custom_flags(libc::O_NOFOLLOW).open(path);
    match f {
        Ok(f) => Ok(f),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists || e.raw_os_error() == Some(libc::ELOOP) => {
            Err(Exists { path: path.to_owned(), hint: "the bench writes a run's files only as new files" }.into())
        }
        Err(e) => Err(anyhow::Error::from(e).context(format!("cannot create {}", path.display()))),
    }
}

/// Whether files can be made in `dir`, found by making one (a read-only mount, an immutable
/// folder or another user's says so only when tried, and root passes every mode check): a
/// hidden probe, created new and removed at once.
pub fn check_writable(dir: &Path) -> std::io::Result<()> {
    let probe = dir.join(format!(".bench-write-check-{}", std::process::id()));
    let f = std::fs::OpenOptions::new().write(true).create_new(true).custom_flags(libc::O_NOFOLLOW).open(&probe)?;
    drop(f);
    std::fs::remove_file(&probe)
}

/// A run folder in use: the process recording into it holds this lock on the folder.
#[derive(Debug)]
pub struct InUse {
    pub dir: PathBuf,
}

impl std::fmt::Display for InUse {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} is the folder of a live run, which is still recording there; wait until it ends",
            self.dir.display()
        )
    }
}

impl std::error::Error for InUse {}

/// Takes the run folder `dir` for this process: an exclusive `flock` on the folder itself,
/// held while the returned handle lives and dropped by the kernel when the process dies (a
/// `kill -9` too), so a live run's folder is never recovered or moved aside under it.
/// [`InUse`] if another process holds it.
pub fn lock(dir: &Path) -> anyhow::Result<File> {
    let f = File::open(dir).map_err(|e| anyhow::Error::from(e).context(format!("cannot open {}", dir.display())))?;
    match f.try_lock() {
        Ok(()) => Ok(f),
        Err(std::fs::TryLockError::WouldBlock) => Err(InUse { dir: dir.to_owned() }.into()),
        Err(std::fs::TryLockError::Error(e)) => {
            Err(anyhow::Error::from(e).context(format!("cannot lock {}", dir.display())))
        }
    }
}

/// Writes `bytes` to `path` as a new file ([`create_new`]).
pub fn write_new(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    use std::io::Write;
    let mut f = create_new(path)?;
    f.write_all(bytes).map_err(|e| anyhow::Error::from(e).context(format!("writing {}", path.display())))
}

/// A file written at a run's end whose room is taken at its start: an unnamed file (O_TMPFILE)
/// in the folder, `room` bytes allocated, named only once written ([`Reserved::write`]). A disk
/// that fills during the run still has room for it, and a run killed before leaves nothing.
#[derive(Debug)]
pub struct Reserved {
    path: PathBuf,
    /// None where the file system has no O_TMPFILE: then it is written as any new file.
    file: Option<File>,
}

impl Reserved {
    /// Takes `room` bytes in `path`'s folder for `path`. An error only if the disk has no room
    /// for them.
    pub fn new(path: &Path, room: u64) -> anyhow::Result<Self> {
        let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let file = std::fs::OpenOptions::new().write(true).mode(0o666).custom_flags(libc::O_TMPFILE).open(dir);
        let Ok(file) = file else { return Ok(Reserved { path: path.to_owned(), file: None }) };
        match hil_harness::bus::allocate(&file, room) {
            Ok(()) => Ok(Reserved { path: path.to_owned(), file: Some(file) }),
            Err(e) if e.raw_os_error() == Some(libc::ENOSPC) => {
                anyhow::bail!("{}: its disk has no room left for {room} bytes", path.display())
            }
            // No fallocate on that file system: no room taken, as without O_TMPFILE.
            Err(_) => Ok(Reserved { path: path.to_owned(), file: None }),
        }
    }

    /// Writes `bytes` into the room taken and gives the file its name, new only ([`Exists`]
    /// if something is there, a symlink included).
    pub fn write(self, bytes: &[u8]) -> anyhow::Result<()> {
        use std::io::Write;
        let Some(mut f) = self.file else { return write_new(&self.path, bytes) };
        let writing = |e: std::io::Error| anyhow::Error::from(e).context(format!("writing {}", self.path.display()));
        f.write_all(bytes).map_err(writing)?;
        f.set_len(bytes.len() as u64).map_err(writing)?;
        match hil_harness::bus::name_unnamed(&f, &self.path) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                Err(Exists { path: self.path, hint: "the bench writes a run's files only as new files" }.into())
            }
            Err(e) => Err(anyhow::Error::from(e).context(format!("cannot create {}", self.path.display()))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reserved_file_is_named_only_once_written() {
        let d = tmp("reserved");
        let path = d.join("summary.json");
        let r = Reserved::new(&path, 64 << 10).expect("reserved");
        assert!(!present(&path));
        r.write(b"{}").expect("written");
        assert_eq!(std::fs::read(&path).expect("read"), b"{}");
        // Never over something already there.
        let again = Reserved::new(&path, 1024).expect("reserved");
        let e = again.write(b"[]").expect_err("exists");
        assert!(e.downcast_ref::<Exists>().is_some(), "{e:#}");
        assert_eq!(std::fs::read(&path).expect("read"), b"{}");
        std::fs::remove_dir_all(&d).ok();
    }

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hil-folder-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("temp dir");
        d
    }

    #[test]
    fn a_planted_symlink_is_never_followed() {
        let d = tmp("symlink");
        let target = d.join("owned-by-someone-else");
        std::fs::write(&target, b"keep me").expect("target");
        for name in RUN_FILES {
            std::os::unix::fs::symlink(&target, d.join(name)).expect("symlink");
            let e = write_new(&d.join(name), b"run").expect_err("a symlink is in the way");
            assert!(e.downcast_ref::<Exists>().is_some(), "{e:#}");
            assert!(e.to_string().contains(name), "{e:#}");
        }
        // Dangling: O_EXCL refuses it too, so nothing is created where it points.
        std::os::unix::fs::symlink(d.join("nowhere"), d.join("dangling")).expect("symlink");
        assert!(write_new(&d.join("dangling"), b"run").is_err());
        assert!(!present(&d.join("nowhere")));
        assert_eq!(std::fs::read(&target).expect("target"), b"keep me");
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn a_locked_folder_is_in_use_until_its_lock_goes() {
        let d = tmp("lock");
        let held = lock(&d).expect("first");
        let e = lock(&d).expect_err("held");
        assert!(e.downcast_ref::<InUse>().is_some(), "{e:#}");
        drop(held);
        lock(&d).expect("free again");
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn moving_aside_keeps_every_old_file() {
        let d = tmp("aside");
        std::fs::write(d.join("run.mcap"), b"first").expect("write");
        std::fs::write(d.join("summary.json"), b"{}").expect("write");
        std::os::unix::fs::symlink("/nonexistent", d.join("plant-timing.json")).expect("symlink");
        // The dated name is taken already: the next free one is used.
        std::fs::write(d.join("run.mcap.T.old"), b"older").expect("write");
        assert_eq!(holds_run(&d), Some(d.join("run.mcap")));
        let moved = move_aside(&d, "T").expect("moved");
        assert_eq!(moved.len(), 3, "{moved:?}");
        assert_eq!(holds_run(&d), None);
        assert_eq!(std::fs::read(d.join("run.mcap.T.old")).expect("kept"), b"older");
        assert_eq!(std::fs::read(d.join("run.mcap.T.1.old")).expect("moved"), b"first");
        assert_eq!(std::fs::read(d.join("summary.json.T.old")).expect("moved"), b"{}");
        assert!(d.join("plant-timing.json.T.old").symlink_metadata().expect("moved").file_type().is_symlink());
        std::fs::remove_dir_all(&d).ok();
    }
}
