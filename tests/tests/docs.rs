//! The documentation: the README stays short, every relative link of the README and of the
//! guide (`bench-rig/doc/`) resolves, headings included (`tools/check-doc-links`), and what
//! the long README of before the split said is still findable in the README or the guide.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// At most this many lines: the README says what the bench is, its two commands, a short
/// walk-through, the commands and the map of the guide; everything else is in the guide.
const README_MAX_LINES: usize = 300;

/// Section headings of the README before it was split into the guide: each must still be (part
/// of) a heading of the README or of a guide chapter.
const HEADINGS: &[&str] = &[
    "Two commands",
    "A walk through the default scenario",
    "Command line",
    "Run summary (`--json`, `summary.json`)",
    "`bench acai`",
    "Configs",
    "Airframes (`configs/airframes/`)",
    "Scenarios (`configs/scenarios/`)",
    "What the bench computes",
    "Control authority",
    "Plant, controller, observer",
    "The seed's results, reproduced",
    "Watching a run live",
    "The console (`bench watch`)",
    "Foxglove",
    "Several machines (Zenoh)",
    "Keys and wire format",
    "Security on a lab network",
    "What the gateway costs",
    "Limits",
    "Failure handling",
    "Where things are",
    "Performance",
    "Per-stage compute (criterion)",
    "The bench over iceoryx2 (`bench run`)",
    "Gates that fail the build",
    "Wait strategy and CPU placement",
    "Determinism",
    "Fuzzing the decoders",
    "DroneCAN and real ESCs",
    "Wiring, bitrate, node IDs",
    "Arming and interlocks",
    "`[can]` keys (scenario files)",
    "`bench esc-sim`",
    "Thrust-stand load cell and `bench load-cell-sim`",
    "Lockstep over CAN: what is and is not deterministic",
    "Testing a motor (`bench esc-test`)",
    "Safety checklist",
    "Cut-offs",
    "Profiles (`configs/esc-tests/`)",
    "On vcan with esc-sim",
    "Curves back into the simulation",
    "Thresholds (`bench threshold`)",
    "Stability criterion",
    "Results beside the seed's Table 2",
    "Thresholds judged by campaigns",
    "A threshold for a new airframe",
    "Fault campaigns (`bench campaign`)",
    "The campaign file (`configs/campaigns/`)",
    "What a case says",
    "Engines",
    "Regression in CI",
    "Several machines: shards",
];

/// Phrases of the README before the split, from sections whose text moved: each must be
/// somewhere in the README or the guide.
const PHRASES: &[&str] = &[
    "== tools/test: done: 0 skipped",
    "cargo run --release -p bench-rig -- run",
    "expectations: 7 passed, 0 failed",
    "The chain's turns in lockstep",
    "The VM's own stalls",
    "**Recordings survive a crash.**",
    "**HIL safety on every path**",
    "**Shared memory for its owner only.**",
    "PR_SET_PDEATHSIG",
    "calibration/reference",
    "Kubernetes Indexed Job",
    "Slurm job array",
    "7,470 cases per minute",
    "80,300–87,600",
    "hil/SafetyVerdict/v1",
];

fn root() -> PathBuf {
    PathBuf::from(ROOT)
}

fn check_doc_links(args: &[&str]) -> Output {
    Command::new("python3")
        .arg(root().join("tools/check-doc-links"))
        .args(args)
        .current_dir(root())
        .output()
        .unwrap_or_else(|e| panic!("python3 tools/check-doc-links: {e} (the docs test needs python3)"))
}

fn markdown_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .flatten()
        .map(|e| e.path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            markdown_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "md") {
            out.push(p);
        }
    }
}

/// The README and every guide chapter, as (path, text).
fn docs() -> Vec<(PathBuf, String)> {
    let mut files = vec![root().join("README.md")];
    markdown_files(&root().join("bench-rig/doc"), &mut files);
    files
        .into_iter()
        .map(|p| {
            let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            (p, text)
        })
        .collect()
}

/// The ATX headings of a Markdown text, outside fenced code blocks, without their `#`s.
fn headings(text: &str) -> Vec<String> {
    let mut fenced = false;
    let mut out = Vec::new();
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with("```") || t.starts_with("~~~") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        let level = t.chars().take_while(|&c| c == '#').count();
        if (1..=6).contains(&level) && t[level..].starts_with(' ') {
            out.push(t[level..].trim().to_string());
        }
    }
    out
}

#[test]
fn every_relative_link_resolves() {
    let out = check_doc_links(&[]);
    assert!(
        out.status.success(),
        "tools/check-doc-links found broken links ({}):\n{}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_link_checker_fails_on_a_broken_link() {
    let dir = std::env::temp_dir().join(format!("hil-docs-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let md = dir.join("broken.md");
    std::fs::write(
        &md,
        "# A heading\n\n[fine](#a-heading)\n[gone](no-such-file.md)\n[wrong anchor](#no-such-heading)\n",
    )
    .expect("write");
    let out = check_doc_links(&[md.to_str().expect("utf8")]);
    std::fs::remove_dir_all(&dir).expect("remove temp dir");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.lines().any(|l| l.ends_with("broken.md:4: no-such-file.md")), "{stdout}");
    assert!(stdout.lines().any(|l| l.ends_with("broken.md:5: #no-such-heading")), "{stdout}");
    assert_eq!(stdout.lines().count(), 2, "only the two broken links:\n{stdout}");
}

#[test]
fn the_readme_is_short() {
    let text = std::fs::read_to_string(root().join("README.md")).expect("README.md");
    let n = text.lines().count();
    assert!(
        n <= README_MAX_LINES,
        "README.md has {n} lines, at most {README_MAX_LINES}: move detail into bench-rig/doc/"
    );
    assert!(text.contains("\n## Two commands\n"), "README.md keeps its section \"## Two commands\"");
}

#[test]
fn what_the_long_readme_said_is_still_there() {
    let docs = docs();
    let all_headings: Vec<String> = docs.iter().flat_map(|(_, t)| headings(t)).collect();
    let missing: Vec<&str> = HEADINGS.iter().copied().filter(|h| !all_headings.iter().any(|x| x.contains(h))).collect();
    assert!(
        missing.is_empty(),
        "headings of the old README found in no heading of the README or the guide: {missing:?}"
    );
    let missing: Vec<&str> = PHRASES.iter().copied().filter(|p| !docs.iter().any(|(_, t)| t.contains(p))).collect();
    assert!(missing.is_empty(), "phrases of the old README found nowhere in the README or the guide: {missing:?}");
}
