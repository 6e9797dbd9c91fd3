//! A mount namespace of the test's own (`unshare --mount --propagation private`) with small
//! tmpfs mounts over chosen folders (a run folder's disk, /dev/shm, /tmp/hil), so a full disk
//! or a full /dev/shm is made for the benches started inside alone. A holder process keeps
//! the namespace; commands enter it with `nsenter`, and the test reads its files through
//! `/proc/<holder>/root`. The mounts go with the holder, killed on drop.

use std::ffi::OsStr;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

use crate::{is_root, skip};

#[derive(Debug)]
pub struct MountNs {
    holder: Child,
}

impl MountNs {
    /// A namespace with a tmpfs of `options` (`size=8m`, `mode=0700`) on each folder (made if
    /// missing), or `None` after a [`skip`] when this process may not make one (not root).
    pub fn new(mounts: &[(&Path, &str)]) -> Option<Self> {
        if !is_root() {
            skip("a private mount namespace needs root (unshare --mount)");
            return None;
        }
        let mut script = String::from("set -e;");
        for (i, _) in mounts.iter().enumerate() {
            let (dir, opt) = (2 * i + 1, 2 * i + 2);
            script.push_str(&format!(r#" mkdir -p "${dir}"; mount -t tmpfs -o "${opt}" tmpfs "${dir}";"#));
        }
        script.push_str(" echo ready; exec sleep 3600");
        let mut c = Command::new("unshare");
        c.args(["--mount", "--propagation", "private", "sh", "-c", &script, "sh"]);
        for (dir, options) in mounts {
            c.arg(dir).arg(options);
        }
        c.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
        let mut holder = c.spawn().expect("unshare starts");
        let mut line = String::new();
        let stdout = holder.stdout.take().expect("piped");
        std::io::BufReader::new(stdout).read_line(&mut line).expect("the holder's first line");
        if line.trim() != "ready" {
            let _ = holder.kill();
            let out = holder.wait_with_output().expect("holder");
            panic!("mount namespace {mounts:?}: {}", String::from_utf8_lossy(&out.stderr));
        }
        Some(MountNs { holder })
    }

    /// `program` run inside (`nsenter --mount=…`, which execs it: its pid is the program's);
    /// add its arguments.
    pub fn command(&self, program: impl AsRef<OsStr>) -> Command {
        let mut c = Command::new("nsenter");
        c.arg(format!("--mount=/proc/{}/ns/mnt", self.holder.id())).arg("--").arg(program);
        c.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
        c
    }

    /// `sh -c script` inside, to its end; panics if it fails.
    pub fn sh(&self, script: &str) -> Output {
        let out = self.command("sh").args(["-c", script]).output().expect("nsenter sh");
        assert!(out.status.success(), "{script}: {}", String::from_utf8_lossy(&out.stderr));
        out
    }

    /// `path` as seen inside, for reading from the test.
    pub fn path(&self, path: &Path) -> PathBuf {
        Path::new(&format!("/proc/{}/root", self.holder.id())).join(path.strip_prefix("/").unwrap_or(path))
    }

    /// Takes every free byte of the file system that holds `dir` (inside) into `dir/filler`.
    pub fn fill(&self, dir: &Path) {
        let d = dir.to_str().expect("utf8");
        // fallocate of all that df says is free can miss by a page: dd takes the rest.
        self.sh(&format!(
            r#"a=$(df -B1 --output=avail "{d}" | tail -1); fallocate -l "$a" "{d}/filler" 2>/dev/null || true; dd if=/dev/zero of="{d}/filler2" bs=4k 2>/dev/null || true"#
        ));
    }

    /// Every file of run `id` inside: in /dev/shm, and under /tmp/hil its iceoryx2 files and
    /// its registry entry.
    pub fn run_files(&self, id: &str) -> Vec<PathBuf> {
        fn walk(dir: &Path, want: &dyn Fn(&str) -> bool, found: &mut Vec<PathBuf>) {
            for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
                if e.file_name().to_str().is_some_and(want) {
                    found.push(e.path());
                } else if e.file_type().is_ok_and(|t| t.is_dir()) {
                    walk(&e.path(), want, found);
                }
            }
        }
        let (prefix, entry) = (format!("hil_{id}_"), format!("{id}.json"));
        let want = |n: &str| n.starts_with(&prefix) || n.starts_with(&entry);
        let mut found = Vec::new();
        walk(&self.path(Path::new("/dev/shm")), &want, &mut found);
        walk(&self.path(Path::new("/tmp/hil")), &want, &mut found);
        found
    }
}

impl Drop for MountNs {
    fn drop(&mut self) {
        let _ = self.holder.kill();
        let _ = self.holder.wait();
    }
}
