//! The bench root (`/tmp/hil/`), checked before it is trusted, as OpenSSH's StrictModes checks
//! a user's files: a folder, not a symlink, owned by this user, writable by nobody else. In a
//! world-writable `/tmp` anyone can make that folder first: a root made by another user could
//! have a run's sockets and service files removed or replaced under it, a symlink would take
//! the run elsewhere, and a plain file there broke every start after a segment was made.

use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The folders iceoryx2 and the registry make under the root; checked like the root.
const SUBFOLDERS: [&str; 3] = ["runs", "nodes", "services"];

/// Why the bench does not use a root; each says what to do about it.
#[derive(Debug, thiserror::Error)]
pub enum RootError {
    #[error(
        "the bench root {path} is a symlink (to {target}), which the bench does not follow; remove it (rm {path}) and start again"
    )]
    Symlink { path: PathBuf, target: String },
    #[error("the bench root {path} is not a folder ({kind}); remove it and start again")]
    NotAFolder { path: PathBuf, kind: &'static str },
    #[error(
        "permission denied: the bench root {path} is owned by {owner}, not by {me}; run this as {owner}, or remove the folder if {owner} did not make it for the bench"
    )]
    Owner { path: PathBuf, owner: String, me: String },
    #[error(
        "the bench root {path} is writable by others (mode {mode:04o}): anyone could remove or replace a run's files; chmod go-w {path} (or remove it) and start again"
    )]
    Writable { path: PathBuf, mode: u32 },
    #[error("the bench root {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

/// Checks the root (and the folders under it) before a run uses it; a missing root is made,
/// owner-only. Call it before the first node or clean-up of a run.
pub fn secure_root(root: &str) -> Result<(), RootError> {
    let path = Path::new(root.trim_end_matches('/'));
    // `mkdir` fails on anything already there, so a root someone makes meanwhile is checked.
    match std::fs::DirBuilder::new().mode(0o700).create(path) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(source) => return Err(RootError::Io { path: path.to_owned(), source }),
    }
    check_root(root)
}

/// Checks the root as [`secure_root`] does, without making it: for the tools that only read
/// it (`bench list`, `inject`, `watch`). A missing root is no error (no run is there).
pub fn check_root(root: &str) -> Result<(), RootError> {
    let path = Path::new(root.trim_end_matches('/'));
    if !check_folder(path)? {
        return Ok(());
    }
    for sub in SUBFOLDERS {
        check_folder(&path.join(sub))?;
    }
    Ok(())
}

/// One folder's type, owner and mode; false if it does not exist.
fn check_folder(path: &Path) -> Result<bool, RootError> {
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(source) => return Err(RootError::Io { path: path.to_owned(), source }),
    };
    let kind = meta.file_type();
    if kind.is_symlink() {
        let target = std::fs::read_link(path).map_or_else(|_| "?".into(), |t| t.display().to_string());
        return Err(RootError::Symlink { path: path.to_owned(), target });
    }
    if !kind.is_dir() {
        let kind = if kind.is_file() { "a file" } else { "not a regular file or folder" };
        return Err(RootError::NotAFolder { path: path.to_owned(), kind });
    }
    let me = rustix::process::geteuid().as_raw();
    if meta.uid() != me {
        return Err(RootError::Owner { path: path.to_owned(), owner: user_name(meta.uid()), me: user_name(me) });
    }
    let mode = meta.permissions().mode() & 0o7777;
    if mode & 0o022 != 0 {
        return Err(RootError::Writable { path: path.to_owned(), mode });
    }
    Ok(true)
}

/// The login name of `uid` from /etc/passwd, else `uid N`.
pub fn user_name(uid: u32) -> String {
    std::fs::read_to_string("/etc/passwd")
        .ok()
        .and_then(|p| {
            p.lines().find_map(|l| {
                let mut f = l.split(':');
                let name = f.next()?;
                (f.nth(1)?.parse::<u32>().ok()? == uid).then(|| name.to_owned())
            })
        })
        .unwrap_or_else(|| format!("uid {uid}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hil-root-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let _ = std::fs::remove_file(&d);
        d
    }

    #[test]
    fn a_root_is_made_owner_only_and_a_loose_one_refused() {
        let d = tmp("made");
        let root = format!("{}/", d.display());
        secure_root(&root).expect("made");
        let mode = std::fs::metadata(&d).expect("root").permissions().mode() & 0o777;
        assert_eq!(mode & 0o077, 0, "{mode:o}");
        std::fs::create_dir(d.join("runs")).expect("runs");
        std::fs::set_permissions(d.join("runs"), std::fs::Permissions::from_mode(0o777)).expect("chmod");
        let e = check_root(&root).expect_err("runs/ 0777");
        assert!(e.to_string().contains("chmod go-w") && e.to_string().contains("runs"), "{e}");
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn symlinks_and_files_are_refused_and_a_missing_root_is_no_run() {
        let (d, target) = (tmp("link"), tmp("target"));
        assert!(check_root(&d.display().to_string()).is_ok(), "missing: nothing to check");
        std::fs::create_dir(&target).expect("target");
        std::os::unix::fs::symlink(&target, &d).expect("symlink");
        let e = secure_root(&d.display().to_string()).expect_err("symlink");
        assert!(matches!(e, RootError::Symlink { .. }), "{e}");
        std::fs::remove_file(&d).expect("unlink");
        std::fs::write(&d, b"x").expect("file");
        let e = secure_root(&d.display().to_string()).expect_err("file");
        assert!(e.to_string().contains("not a folder (a file)"), "{e}");
        let _ = (std::fs::remove_file(&d), std::fs::remove_dir_all(&target));
    }
}
