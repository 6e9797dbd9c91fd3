//! AM32's SITL, a third-party ESC firmware (`../shared/third_party/am32`, GPL-3.0), built into
//! `target/am32-src` and run as a separate program, a peer on a [`NetNs`]'s `mcast:0:lo` bus.
//! Never copied into the project tree, never linked.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use crate::netns::NetNs;
use crate::{repo, skip};

/// The AM32 source: `$HIL_AM32_SRC`, else `<workspace>/../shared/third_party/am32`.
pub fn source() -> PathBuf {
    std::env::var_os("HIL_AM32_SRC").map_or_else(|| repo().join("../shared/third_party/am32"), PathBuf::from)
}

/// Cargo's target folder: `$CARGO_TARGET_DIR`, else `<workspace>/target`.
pub fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| repo().join("target"), PathBuf::from)
}

/// FNV-1a 64 over every file's relative path and bytes, in path order: the build's stamp.
fn tree_hash(root: &Path) -> std::io::Result<u64> {
    let mut files = Vec::new();
    walk(root, Path::new(""), &mut files)?;
    files.sort();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h = (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
        }
    };
    for f in &files {
        eat(f.to_string_lossy().as_bytes());
        eat(&[0]);
        eat(&std::fs::read(root.join(f))?);
        eat(&[0]);
    }
    Ok(h)
}

/// The regular files under `root/rel`, relative to `root` (symlinks are not followed).
fn walk(root: &Path, rel: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for e in std::fs::read_dir(root.join(rel))? {
        let e = e?;
        let (ty, r) = (e.file_type()?, rel.join(e.file_name()));
        if ty.is_dir() {
            walk(root, &r, out)?;
        } else if ty.is_file() {
            out.push(r);
        }
    }
    Ok(())
}

/// Copies `src`'s files to `dst`, writable (the source is read-only where CI lays it).
fn copy_tree(src: &Path, dst: &Path) -> std::io::Result<()> {
    use std::os::unix::fs::PermissionsExt;
    let mut files = Vec::new();
    walk(src, Path::new(""), &mut files)?;
    for f in files {
        let to = dst.join(&f);
        if let Some(dir) = to.parent() {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::copy(src.join(&f), &to)?;
        let mode = std::fs::metadata(&to)?.permissions().mode();
        std::fs::set_permissions(&to, std::fs::Permissions::from_mode(mode | 0o200))?;
    }
    Ok(())
}

/// Removes `dir`, read-only sub-folders included (an earlier hand-made `cp -r` keeps them so).
fn remove_tree(dir: &Path) {
    if !dir.exists() {
        return;
    }
    let _ = Command::new("chmod").args(["-R", "u+w"]).arg(dir).status();
    std::fs::remove_dir_all(dir).unwrap_or_else(|e| panic!("removing {}: {e}", dir.display()));
}

fn have(tool: &str) -> bool {
    Command::new(tool).arg("--version").stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success())
}

/// `obj/AM32_AM32_SITL_CAN_*.elf` under `dir`, if built.
fn elf_in(dir: &Path) -> Option<PathBuf> {
    let mut elfs: Vec<PathBuf> = std::fs::read_dir(dir.join("obj"))
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let n = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            n.starts_with("AM32_AM32_SITL_CAN_") && n.ends_with(".elf")
        })
        .collect();
    elfs.sort();
    elfs.pop()
}

/// The AM32 SITL executable, built once per source (a stamp of its bytes) into
/// `target/am32-src`; `None` after a [`skip`] when the source, gcc or make is missing (under
/// CI=true a failure). Test processes building at once wait for each other (a lock file).
pub fn build() -> Option<PathBuf> {
    let src = source();
    if !src.join("Makefile").is_file() {
        skip(&format!("no AM32 source at {} (set HIL_AM32_SRC)", src.display()));
        return None;
    }
    if !have("gcc") || !have("make") {
        skip("AM32's SITL needs gcc and make (apt-get install gcc make)");
        return None;
    }
    let target = target_dir();
    std::fs::create_dir_all(&target).expect("target folder");
    let lock = File::create(target.join("am32-src.lock")).expect("the AM32 build lock file");
    lock.lock().expect("locking the AM32 build");
    let dst = target.join("am32-src");
    let stamp = format!("{:016x} {}\n", tree_hash(&src).expect("reading the AM32 source"), src.display());
    let stamp_file = dst.join(".hil-build-stamp");
    if std::fs::read_to_string(&stamp_file).is_ok_and(|s| s == stamp)
        && let Some(elf) = elf_in(&dst)
    {
        return Some(elf);
    }
    remove_tree(&dst);
    copy_tree(&src, &dst).unwrap_or_else(|e| panic!("copying {} to {}: {e}", src.display(), dst.display()));
    let log = dst.join("hil-build.log");
    let out = File::create(&log).expect("build log");
    let status = Command::new("make")
        .arg("-C")
        .arg(&dst)
        .args(["AM32_SITL_CAN", "-j2"])
        .stdin(Stdio::null())
        .stdout(out.try_clone().expect("log"))
        .stderr(out)
        .status()
        .expect("make runs");
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let tail: String = text.lines().rev().take(30).collect::<Vec<_>>().into_iter().rev().collect::<Vec<_>>().join("\n");
    assert!(status.success(), "make -C {} AM32_SITL_CAN failed ({status}):\n{tail}", dst.display());
    let elf = elf_in(&dst).unwrap_or_else(|| panic!("make built no obj/AM32_AM32_SITL_CAN_*.elf:\n{tail}"));
    std::fs::write(&stamp_file, stamp).expect("build stamp");
    Some(elf)
}

/// How to start one ESC.
#[derive(Debug, Clone, Default)]
pub struct EscOptions {
    /// `--node-id N`; without it the ESC asks for one (dynamic node ID allocation).
    pub node_id: Option<u8>,
    /// `--speedup X`: its simulated time against wall time (this VM holds about 0.22 at 0.25).
    pub speedup: Option<f64>,
}

/// One AM32 SITL ESC running inside a [`NetNs`] on `mcast:0:lo`, killed on drop. Its EEPROM
/// (`escN.eeprom`) and its stderr (`escN.log`) are in the folder it was started with.
#[derive(Debug)]
pub struct Am32Esc {
    child: Child,
    log: PathBuf,
}

impl Am32Esc {
    /// ESC `n`: `--uid escN`, EEPROM `dir/escN.eeprom` (fresh unless an earlier ESC `n` left
    /// one there). Its PWM/DShot and state UDP ports are off, so several ESCs share a namespace.
    pub fn start(ns: &NetNs, elf: &Path, dir: &Path, n: u32, o: &EscOptions) -> Self {
        let log = dir.join(format!("esc{n}.log"));
        let out = File::create(&log).expect("ESC log");
        let mut c = ns.command(elf);
        c.args(["--can-uri", "mcast:0:lo", "--eeprom"]).arg(dir.join(format!("esc{n}.eeprom")));
        c.args(["--uid", &format!("esc{n}"), "--input-port", "0", "--state-port", "0", "--verbose"]);
        if let Some(id) = o.node_id {
            c.args(["--node-id", &id.to_string()]);
        }
        if let Some(x) = o.speedup {
            c.args(["--speedup", &x.to_string()]);
        }
        c.stdout(out.try_clone().expect("log")).stderr(out);
        let child = c.spawn().unwrap_or_else(|e| panic!("starting {}: {e}", elf.display()));
        Am32Esc { child, log }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether it still runs (a reboot re-execs the same process).
    pub fn running(&mut self) -> bool {
        self.child.try_wait().is_ok_and(|s| s.is_none())
    }

    /// What it printed so far (`--verbose`: a state line a second with its speed, `x0.22`).
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Am32Esc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The 16-byte unique ID AM32's SITL derives from `--uid` (`sys_can_getUniqueID`: FNV-1a over
/// four lanes, each stored little endian).
pub fn unique_id(uid: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    for lane in 0..4u32 {
        let mut h = 2_166_136_261u32.wrapping_add(lane.wrapping_mul(16_777_619));
        for &b in uid.as_bytes() {
            h = (h ^ u32::from(b)).wrapping_mul(16_777_619);
        }
        id[lane as usize * 4..][..4].copy_from_slice(&h.to_le_bytes());
    }
    id
}
