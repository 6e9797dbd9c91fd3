//! The command line presents itself: `bench --help` in groups with the roles hidden, `bench
//! help roles` listing them, shell completions and the man page, each whole even when the
//! reader stops early.

use std::io::Read;
use std::process::Stdio;

use hil_tests::bench;

fn stdout_of(args: &[&str]) -> String {
    let out = bench(args).output().expect("bench runs");
    assert!(out.status.success(), "bench {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).expect("UTF-8")
}

#[test]
fn help_is_grouped_and_the_roles_are_hidden_but_listed() {
    let help = stdout_of(&["--help"]);
    for group in ["Fly:", "Watch and drive:", "CAN and motors:", "Analysis:", "CI:", "Shell:"] {
        assert!(help.contains(group), "{group} in:\n{help}");
    }
    let listed = |name: &str| help.lines().any(|l| l.trim_start().starts_with(&format!("{name} ")));
    assert!(listed("run") && listed("esc-test") && listed("completions"), "{help}");
    for role in ["plant", "observer", "monitor", "fault-injector", "can-bridge", "floor-hop"] {
        assert!(!listed(role), "{role} is hidden from --help:\n{help}");
    }
    let roles = stdout_of(&["help", "roles"]);
    for role in ["plant", "observer", "monitor", "fault-injector", "can-bridge", "floor-hop"] {
        assert!(roles.contains(role), "bench help roles lists {role}:\n{roles}");
    }
    // A hidden role still runs as before: its own help.
    assert!(stdout_of(&["plant", "--help"]).contains("--scenario"));
}

#[test]
fn completions_and_man_page_are_generated_and_survive_a_closed_pipe() {
    assert!(stdout_of(&["completions", "bash"]).contains("_bench()"));
    assert!(stdout_of(&["completions", "zsh"]).contains("#compdef bench"));
    assert!(stdout_of(&["man"]).contains(".TH bench 1"));
    let bad = bench(["completions", "nosh"]).output().expect("bench runs");
    assert_eq!(bad.status.code(), Some(2), "an unknown shell is a usage error");
    // `| head -c 10`: the reader leaves after 10 bytes; no panic, exit 0.
    for args in [&["completions", "bash"][..], &["man"][..]] {
        let mut child = bench(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("spawn");
        let mut first = [0u8; 10];
        child.stdout.take().expect("stdout").read_exact(&mut first).expect("10 bytes");
        let out = child.wait_with_output().expect("wait");
        assert!(out.status.success(), "bench {args:?} with a closed pipe: {}", String::from_utf8_lossy(&out.stderr));
        assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
    }
}
