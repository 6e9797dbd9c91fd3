//! Shared test helpers: an isolated run per test, and re-executing the test binary as a child
//! role.

#![allow(dead_code)]

use std::process::Command;
use std::time::Duration;

use hil_harness::bus::{self, BusConfig, RUN_ID_ENV};
use hil_harness::testkit::Watched;

/// Env var that turns a test binary into a child role: value = child mode.
pub const CHILD_ENV: &str = "HIL_TEST_CHILD";

/// One isolated iceoryx2 instance; removes the run's files when dropped.
pub struct TestRun {
    pub bus: BusConfig,
}

impl TestRun {
    pub fn new(tag: &str) -> Self {
        let id = BusConfig::new_run_id(tag);
        Self { bus: BusConfig::for_run(&id).expect("valid run id") }
    }
}

impl Drop for TestRun {
    fn drop(&mut self) {
        if let Err(e) = bus::remove_run_files(&self.bus) {
            eprintln!("cleanup of {} failed: {e}", self.bus.prefix());
        }
    }
}

/// If this process was started as a child, runs `body(mode, bus)` and exits with its code.
pub fn child_entry(body: impl FnOnce(&str, BusConfig) -> i32) {
    if let Ok(mode) = std::env::var(CHILD_ENV) {
        let bus = BusConfig::from_env().expect("child got a run id");
        let code = body(&mode, bus);
        std::process::exit(code);
    }
}

/// Re-executes this test binary, running only `test_name`, in child `mode`, under the
/// watchdog every process-level test uses (its process group killed after `limit`).
pub fn spawn_child(test_name: &str, mode: &str, bus: &BusConfig, limit: Duration) -> Watched {
    let exe = std::env::current_exe().expect("test binary path");
    let mut cmd = Command::new(exe);
    cmd.args(["--exact", test_name, "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, mode)
        .env(RUN_ID_ENV, bus.run_id());
    Watched::spawn(cmd, limit)
}
