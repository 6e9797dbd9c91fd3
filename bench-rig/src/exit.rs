//! The ground floor of the app: [`CliError`] and the exit code every command ends with
//! (0 success, 1 failure, 2 bad input, 130 interrupted). Only `main` turns it into a status.

/// An error with the exit code it deserves: 2 for bad input (arguments, files), 1 otherwise.
#[derive(Debug)]
pub struct CliError {
    pub error: anyhow::Error,
    pub usage: bool,
}

impl CliError {
    pub fn usage(error: anyhow::Error) -> Self {
        CliError { error, usage: true }
    }

    pub fn exit_code(&self) -> u8 {
        if self.usage { 2 } else { 1 }
    }
}

impl std::fmt::Display for CliError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if f.alternate() { f.write_str(&error_line(&self.error)) } else { write!(f, "{}", self.error) }
    }
}

/// An error and its causes on one line, each said once: many errors (ours, io, iceoryx2)
/// already quote their source in their own message, so a cause already shown is skipped.
pub fn error_line(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let msg = cause.to_string();
        if !out.contains(&msg) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&msg);
        }
    }
    out
}

impl From<anyhow::Error> for CliError {
    fn from(error: anyhow::Error) -> Self {
        // A file in the way (the bench never overwrites one) is the user's to move: bad input.
        let usage = error.chain().any(|c| c.is::<bench_record::folder::Exists>());
        CliError { error, usage }
    }
}

/// A campaign that does not load is bad input (exit 2): its file, the base scenario or
/// airframe it names, or a value in it. Listed so that a new kind is a choice made here.
impl From<bench_campaign::spec::CampaignError> for CliError {
    fn from(error: bench_campaign::spec::CampaignError) -> Self {
        use bench_campaign::spec::CampaignError as E;
        let usage = match &error {
            E::Read { .. } | E::Toml(_) | E::Invalid { .. } => true,
            E::Scenario { .. } | E::ReadBase { .. } | E::ReadAirframe { .. } => true,
            E::AirframeToml { .. } | E::Airframe { .. } => true,
        };
        CliError { error: error.into(), usage }
    }
}

/// A flag the first Ctrl-C (or SIGTERM, SIGHUP) sets, for a tool that then finishes what is
/// in flight and writes its partial result; a second one exits 130 at once.
pub fn cancel_on_ctrl_c() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let cancel = std::sync::Arc::new(AtomicBool::new(false));
    let flag = cancel.clone();
    let handler = move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    };
    if let Err(e) = ctrlc::set_handler(handler) {
        tracing::warn!("cannot install the Ctrl-C handler: {e}");
    }
    cancel
}
