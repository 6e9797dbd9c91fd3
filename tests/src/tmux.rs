//! A terminal for the console tests: tmux with a server of its own per test.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use crate::{bench_exe, skip};

/// A tmux server of its own (`-L`), one session of `cmd` in a 160×50 window; killed on drop.
#[derive(Debug)]
pub struct Tmux {
    socket: String,
    /// The server's socket file, which kill-server leaves behind.
    path: Option<PathBuf>,
}

impl Tmux {
    /// `None` (after a [`skip`]) when tmux is not installed.
    pub fn start(tag: &str, cmd: &str) -> Option<Self> {
        if Command::new("tmux").arg("-V").output().map_or(true, |o| !o.status.success()) {
            skip("tmux is not installed (apt-get install tmux; .ci/run does)");
            return None;
        }
        let mut t = Tmux { socket: format!("hilwatch-{tag}-{}", std::process::id()), path: None };
        let ok = t.tmux(&["-f", "/dev/null", "new-session", "-d", "-x", "160", "-y", "50", cmd]);
        assert!(ok.status.success(), "tmux new-session: {}", String::from_utf8_lossy(&ok.stderr));
        let path = t.tmux(&["display-message", "-p", "#{socket_path}"]).stdout;
        t.path = Some(PathBuf::from(String::from_utf8_lossy(&path).trim()));
        Some(t)
    }

    pub fn tmux(&self, args: &[&str]) -> std::process::Output {
        Command::new("tmux").arg("-L").arg(&self.socket).args(args).output().expect("tmux")
    }

    pub fn screen(&self) -> String {
        String::from_utf8_lossy(&self.tmux(&["capture-pane", "-p"]).stdout).into_owned()
    }

    /// Types `keys` (tmux key names: "q", "Enter", "Left").
    pub fn keys(&self, keys: &[&str]) {
        for k in keys {
            let out = self.tmux(&["send-keys", k]);
            assert!(out.status.success(), "send-keys {k}");
            // One key per frame or so, as a person types.
            std::thread::sleep(Duration::from_millis(60));
        }
    }

    /// The screen once `want` holds, or a panic with the last screen after `within`.
    pub fn wait_for(&self, what: &str, within: Duration, want: impl Fn(&str) -> bool) -> String {
        let t = Instant::now();
        loop {
            let s = self.screen();
            if want(&s) {
                return s;
            }
            assert!(t.elapsed() < within, "no {what} on screen within {within:?}:\n{s}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Tmux {
    /// On a console of a running flight past 1.5 s, fails `rotor` with its keys (`N`, `f`);
    /// returns the cycle the console echoes it applies at.
    pub fn fail_rotor(&self, rotor: usize, within: Duration) -> u64 {
        self.wait_for("a running flight past 1.5 s", within, |s| {
            s.contains("running")
                && s.split("  t ")
                    .nth(1)
                    .and_then(|r| r.split(' ').next()?.parse::<f64>().ok())
                    .is_some_and(|t| t > 1.5)
        });
        self.keys(&[&rotor.to_string(), "f"]);
        let failed = self.wait_for(&format!("the echo of rotor {rotor} failing"), Duration::from_secs(10), |s| {
            s.contains("applies at cycle")
        });
        failed
            .split(&format!("rotor {rotor} η 0.00 applies at cycle "))
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|c| c.parse().ok())
            .unwrap_or_else(|| panic!("no echoed cycle in\n{failed}"))
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.tmux(&["kill-server"]);
        if let Some(p) = self.path.take().filter(|p| p.file_name().is_some()) {
            let _ = std::fs::remove_file(p);
        }
    }
}

pub fn sh_quote(p: &Path) -> String {
    format!("'{}'", p.to_str().expect("utf8").replace('\'', r"'\''"))
}

/// A shell line that runs `bench ARGS`, its stderr to `dir/err.txt` and its exit code to
/// `dir/rc`, then keeps the pane open for `capture-pane`.
pub fn shell<S: AsRef<str>>(dir: &Path, args: &[S]) -> String {
    let args: Vec<String> = args.iter().map(|a| sh_quote(Path::new(a.as_ref()))).collect();
    format!(
        "{} {} 2>{}; echo $? >{}; sleep 600",
        sh_quote(&bench_exe()),
        args.join(" "),
        sh_quote(&dir.join("err.txt")),
        sh_quote(&dir.join("rc"))
    )
}
