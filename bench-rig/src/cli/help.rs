//! How the command line presents itself: `bench --help` in groups, `bench help roles`, shell
//! completions (clap_complete) and the man page (clap_mangen), all from the one clap table.

use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches};

use super::Cli;
use crate::exit::CliError;

/// The groups of `bench --help`, in order. Every visible command is in exactly one (a test
/// checks it), so a new command has to be placed.
pub const GROUPS: &[(&str, &[&str])] = &[
    ("Fly", &["run", "sim", "acai", "threshold"]),
    ("Watch and drive", &["watch", "foxglove", "inject", "list", "gateway", "record"]),
    ("CAN and motors", &["esc-test", "esc-sim", "load-cell-sim", "can"]),
    ("Analysis", &["report", "recover", "campaign", "explain"]),
    ("CI", &["budgets", "floor"]),
    ("Shell", &["completions", "man", "help"]),
];

/// What `bench help roles` says.
pub const ROLES: &str = "The internal roles. `bench run` starts one process per role and `bench floor` its hops; \
they are not meant to be started by hand, and `bench --help` does not list them.

  plant            the plant simulator and flight controller: the cycle clock
  observer         the Kalman disturbance observer
  monitor          the safety monitor (ACAI ρ, σ, s; modes)
  fault-injector   scripted and live faults, stamped with the cycle they apply at
  can-bridge       the DroneCAN bridge to the ESCs, with the safety interlocks
  floor-hop        one hop of `bench floor`'s raw iceoryx2 chain

Each takes --scenario, --run and the clock the orchestrator chose; `bench help ROLE` shows its flags.";

#[derive(Debug, clap::Args)]
pub struct CompletionsArgs {
    /// The shell to complete for.
    #[arg(value_enum)]
    pub shell: clap_complete::Shell,
}

/// The clap command with its grouped help.
pub fn command() -> clap::Command {
    let cmd = Cli::command();
    let groups = grouped(&cmd);
    cmd.help_template(format!(
        "{{about-with-newline}}\n{{usage-heading}} {{usage}}\n\n{groups}\nOptions:\n{{options}}{{after-help}}"
    ))
    .after_help("The roles `bench run` starts: `bench help roles`.")
}

/// Parses the process's arguments; on bad ones, clap prints why and exits 2.
pub fn parse() -> Cli {
    let matches = command().get_matches();
    Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
}

fn grouped(cmd: &clap::Command) -> String {
    let width = GROUPS.iter().flat_map(|(_, names)| names.iter()).map(|n| n.len()).max().unwrap_or(0);
    let mut out = String::new();
    for (title, names) in GROUPS {
        out.push_str(title);
        out.push_str(":\n");
        for name in *names {
            let about = cmd.find_subcommand(name).and_then(|c| c.get_about()).map(|a| a.to_string());
            let about = about.unwrap_or_else(|| "Print this message or the help of the given command(s)".into());
            out.push_str(&format!("  {name:width$}  {}\n", first_sentence(&about)));
        }
        out.push('\n');
    }
    out
}

/// The help line: the first line up to its first full stop outside parentheses, so a group
/// reads as a list (`bench help CMD` has the rest).
fn first_sentence(about: &str) -> &str {
    let one_line = about.lines().next().unwrap_or("");
    let mut depth = 0i32;
    for (i, c) in one_line.char_indices() {
        match c {
            '(' => depth += 1,
            ')' => depth -= 1,
            '.' if depth == 0 && one_line[i + 1..].starts_with(' ') => return &one_line[..=i],
            _ => {}
        }
    }
    one_line
}

pub fn completions(args: &CompletionsArgs) -> Result<ExitCode, CliError> {
    // Into a buffer first: clap_complete panics when stdout is closed early (`| head`).
    let mut buf = Vec::new();
    clap_complete::generate(args.shell, &mut command(), "bench", &mut buf);
    print_all(&buf)
}

pub fn man() -> Result<ExitCode, CliError> {
    let mut buf = Vec::new();
    clap_mangen::Man::new(Cli::command()).render(&mut buf).map_err(anyhow::Error::from)?;
    print_all(&buf)
}

/// Writes `bytes` to stdout; a reader that stopped early (`| head`) is no failure.
fn print_all(bytes: &[u8]) -> Result<ExitCode, CliError> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(bytes).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(anyhow::Error::from(e).context("writing to stdout").into())
        }
        _ => Ok(ExitCode::SUCCESS),
    }
}

pub fn roles() -> Result<ExitCode, CliError> {
    println!("{ROLES}");
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_visible_command_is_in_one_group() {
        let cmd = command();
        let visible: Vec<String> =
            cmd.get_subcommands().filter(|c| !c.is_hide_set()).map(|c| c.get_name().to_string()).collect();
        let listed: Vec<&str> = GROUPS.iter().flat_map(|(_, n)| n.iter().copied()).collect();
        for name in &visible {
            assert_eq!(listed.iter().filter(|l| *l == name).count(), 1, "{name} must be in exactly one group");
        }
        for name in listed.iter().filter(|n| **n != "help") {
            assert!(visible.iter().any(|v| v == name), "{name} is grouped but is not a visible command");
        }
        for role in ["plant", "observer", "monitor", "fault-injector", "can-bridge", "floor-hop"] {
            assert!(cmd.find_subcommand(role).is_some_and(|c| c.is_hide_set()), "{role} is hidden");
            assert!(ROLES.contains(role), "bench help roles lists {role}");
        }
    }

    #[test]
    fn first_sentence_stops_at_the_first_full_stop() {
        assert_eq!(first_sentence("Send a fault. Then more."), "Send a fault.");
        assert_eq!(first_sentence("One line\nanother"), "One line");
        assert_eq!(first_sentence("Figures (a; b. c) and CSV. More."), "Figures (a; b. c) and CSV.");
    }
}
