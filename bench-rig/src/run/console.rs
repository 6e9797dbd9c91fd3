//! `bench run --watch`: the live console (`bench watch --run ID`) as a child in this
//! terminal. It is an onlooker: its end, however it comes (a key, kill -9, SIGTERM), is noted
//! on stderr and the run goes on; it dies with the orchestrator, like the roles.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::Duration;

use hil_harness::bus::{self, BusConfig};

use super::orchestrator::{describe, is_stopped};

#[derive(Debug, Default)]
pub enum Console {
    /// No `--watch`, or the console has gone.
    #[default]
    Off,
    /// To start once the roles are up.
    Pending {
        exe: PathBuf,
        run_id: String,
    },
    On(Watcher),
}

#[derive(Debug)]
pub struct Watcher {
    child: Child,
    run_id: String,
    /// The terminal's settings before the console put it in raw mode.
    termios: Option<rustix::termios::Termios>,
    stop_noted: bool,
}

impl Console {
    pub fn pending(exe: &Path, run_id: &str) -> Self {
        Console::Pending { exe: exe.to_path_buf(), run_id: run_id.to_owned() }
    }

    /// Starts the console in this terminal (stdio inherited). A console that cannot start
    /// is noted; the run goes on without it.
    pub fn start(&mut self) {
        let Console::Pending { exe, run_id } = std::mem::take(self) else { return };
        let termios = rustix::termios::tcgetattr(std::io::stdin()).ok();
        let spawned = Command::new(&exe)
            .args(["watch", "--run", &run_id])
            .env(hil_harness::bus::PARENT_PID_ENV, std::process::id().to_string())
            .spawn();
        match spawned {
            Ok(child) => *self = Console::On(Watcher { child, run_id, termios, stop_noted: false }),
            Err(e) => eprintln!("watcher did not start ({e}); the run goes on"),
        }
    }

    /// Cheap (one waitpid, one /proc read): notes a console that exited or was stopped.
    pub fn poll(&mut self) {
        let Console::On(w) = self else { return };
        match w.child.try_wait() {
            Ok(Some(st)) => {
                if !st.success() {
                    w.restore_terminal();
                }
                eprintln!("watcher (pid {}) exited ({}); the run goes on", w.child.id(), describe(&st));
                *self = Console::Off;
            }
            Ok(None) if !w.stop_noted && is_stopped(w.child.id()) => {
                w.stop_noted = true;
                eprintln!("watcher (pid {}) stopped (SIGSTOP); the run goes on", w.child.id());
            }
            Ok(None) => {}
            Err(e) => {
                eprintln!("watcher (pid {}): cannot wait for it ({e}); the run goes on", w.child.id());
                *self = Console::Off;
            }
        }
    }

    /// The run is over: a stopped console cannot leave the bus by itself, so it goes now,
    /// before the run's files are removed.
    pub fn run_over(&mut self) {
        if let Console::On(w) = self
            && is_stopped(w.child.id())
        {
            eprintln!("watcher (pid {}) still stopped at the end of the run; ending it", w.child.id());
            w.kill();
            *self = Console::Off;
        }
    }

    /// After the summary is written: waits until the operator closes the console (it shows
    /// the summary), then hands the terminal back. A stop request does not cut this short:
    /// the console's own `s` key ends the run with one, and its operator reads the summary.
    pub fn finish(&mut self) {
        let Console::On(w) = self else { return };
        let status = loop {
            match w.child.try_wait() {
                Ok(Some(st)) => break Some(st),
                Ok(None) if is_stopped(w.child.id()) => {
                    w.kill();
                    break None;
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                Err(_) => break None,
            }
        };
        if !status.is_some_and(|s| s.success()) {
            w.restore_terminal();
            // Its node, if it was killed, is dead now: remove what it left.
            if let Ok(b) = BusConfig::for_run(&w.run_id) {
                let _ = bus::remove_run_files(&b);
            }
        }
        *self = Console::Off;
    }
}

impl Watcher {
    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        self.restore_terminal();
    }

    /// A console that died without restoring the terminal (kill -9) left it in raw mode on
    /// the alternate screen: put the settings back, leave that screen and show the cursor.
    fn restore_terminal(&mut self) {
        use std::io::Write;
        if let Some(t) = self.termios.take() {
            let _ = rustix::termios::tcsetattr(std::io::stdin(), rustix::termios::OptionalActions::Now, &t);
            let mut out = std::io::stdout();
            let _ = out.write_all(b"\x1b[?1049l\x1b[?25h");
            let _ = out.flush();
        }
    }
}

impl Drop for Watcher {
    fn drop(&mut self) {
        // The orchestrator is leaving on an error: the console goes too.
        if matches!(self.child.try_wait(), Ok(None)) {
            self.kill();
        }
    }
}
