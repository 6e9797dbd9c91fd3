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
/// Terminal-safe: errors quote file names, tokens, frames and peers' answers (input).
pub fn error_line(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let msg = terminal_safe(&cause.to_string());
        if !out.contains(&msg) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&msg);
        }
    }
    out
}

/// Text from input (a file, a CAN frame, a node's name, an argument) as a terminal may show
/// it: control characters (C0, DEL, C1: escape sequences, bells, carriage returns) and the
/// invisible bidi and format controls are written as `\u{1b}`, `\n`, …, so no input can
/// recolour, retitle or rewrite the screen, or reorder what it shows. Everything else, quotes
/// included, is left as it is.
pub fn terminal_safe(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        if c.is_control() || is_format_control(c) {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// A config's odd values (loaded as given), one line each on stderr: said by the command that
/// loads the file for its user, not by the roles that load it again.
pub fn warn_config(warnings: &[hil_harness::config::ranges::Warning]) {
    for w in warnings {
        eprintln!("warning: {}", terminal_safe(&w.to_string()));
    }
}

/// Unicode's bidi embeddings, overrides, isolates and marks, and the zero-width characters:
/// shown as they are they reorder or hide what follows ("Trojan Source").
fn is_format_control(c: char) -> bool {
    matches!(c, '\u{061c}' | '\u{200b}'..='\u{200f}' | '\u{202a}'..='\u{202e}' | '\u{2060}'..='\u{2069}' | '\u{feff}')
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

#[cfg(test)]
mod tests {
    use super::terminal_safe;

    #[test]
    fn terminal_safe_escapes_every_control_and_keeps_the_rest() {
        assert_eq!(terminal_safe("\u{1b}]0;pwned\u{7}"), "\\u{1b}]0;pwned\\u{7}");
        assert_eq!(terminal_safe("a\nb\rc\td"), "a\\nb\\rc\\td");
        assert_eq!(terminal_safe("\u{9b}31m \u{7f}"), "\\u{9b}31m \\u{7f}");
        assert_eq!(terminal_safe("x\u{202e}y\u{2066}"), "x\\u{202e}y\\u{2066}");
        assert_eq!(terminal_safe("CAN ID 'G0' \"é\" 30°"), "CAN ID 'G0' \"é\" 30°");
    }
}
