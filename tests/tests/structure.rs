//! The layout keeps: inside the app (`bench-rig/src`) every arrow between folders points
//! down the layer order below; the crates under `bench-rig/crates/` depend on no app crate
//! (`dronecan` on no bench crate at all); no source file is over 800 lines and no function
//! over 100, tests beside their code counted apart.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The app's folders (and ground-floor files), top down. A module may use those of a later
/// layer only; two in one layer may not use each other.
const LAYERS: &[&[&str]] = &[
    &["main", "lib", "cli"],
    &["run"],
    &["live"],
    &["net", "can"],
    &["faults", "onlooker"],
    &["registry"],
    &["roles"],
    &["exit"],
];

const MAX_FILE_LINES: usize = 800;
const MAX_FN_LINES: usize = 100;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn rank(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else { return };
    for e in rd.flatten() {
        let p = e.path();
        if p.is_dir() {
            if p.file_name().is_some_and(|n| n != "target") {
                rust_files(&p, out);
            }
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The text before the file's test module (`#[cfg(test)]` at the start of a line).
fn code_part(text: &str) -> &str {
    let mut at = 0;
    for line in text.split_inclusive('\n') {
        if line.starts_with("#[cfg(test)]") {
            return &text[..at];
        }
        at += line.len();
    }
    text
}

/// The app modules a file names through `crate::`, each once.
fn crate_uses(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let before = rest[..i].chars().next_back();
        rest = &rest[i + "crate::".len()..];
        // `bench_crate::` or `$crate::` is not ours.
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '$') {
            continue;
        }
        let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
        if !name.is_empty() {
            out.insert(name);
        }
    }
    out
}

/// Every arrow from `module` (a file's top folder under src) that runs up or sideways.
fn back_arrows(module: &str, code: &str) -> Vec<String> {
    let Some(from) = rank(module) else { return vec![format!("{module}: not in the layer table")] };
    crate_uses(code)
        .into_iter()
        .filter(|to| to != module)
        .filter_map(|to| match rank(&to) {
            Some(r) if r > from => None,
            Some(_) => Some(format!("{module} -> {to}")),
            None => Some(format!("{module} -> {to} (not in the layer table)")),
        })
        .collect()
}

/// Functions of `code` longer than `max` lines, as (name, lines): from the `fn` line to the
/// brace that closes its body, strings and line comments left out of the brace count.
fn long_functions(code: &str, max: usize) -> Vec<(String, usize)> {
    let lines: Vec<&str> = code.lines().collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        let t = l.trim_start();
        // `pub`, `pub(crate)`, `pub(super)`, `pub(in …)`: any visibility.
        let t = match t.strip_prefix("pub") {
            Some(rest) if rest.starts_with('(') => rest.split_once(") ").map_or(t, |(_, r)| r),
            Some(rest) if rest.starts_with(' ') => rest.trim_start(),
            _ => t,
        };
        let t = t.strip_prefix("const ").unwrap_or(t);
        let Some(sig) = t.strip_prefix("fn ") else { continue };
        let name: String = sig.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
        let (mut depth, mut opened) = (0i64, false);
        for (j, l) in lines.iter().enumerate().skip(i) {
            let code = strip_strings(l);
            if !opened && code.contains(';') && !code.contains('{') {
                break;
            }
            for c in code.chars() {
                match c {
                    '{' => (depth, opened) = (depth + 1, true),
                    '}' => depth -= 1,
                    _ => {}
                }
            }
            if opened && depth <= 0 {
                if j - i + 1 > max {
                    out.push((name.clone(), j - i + 1));
                }
                break;
            }
        }
    }
    out
}

fn strip_strings(line: &str) -> String {
    let line = line.split("//").next().unwrap_or("");
    let (mut out, mut in_str, mut esc) = (String::new(), false, false);
    for c in line.chars() {
        match (in_str, esc, c) {
            (true, true, _) => esc = false,
            (true, false, '\\') => esc = true,
            (true, false, '"') => in_str = false,
            (true, false, _) => {}
            (false, _, '"') => in_str = true,
            (false, _, '\'') => {}
            (false, _, c) => out.push(c),
        }
    }
    out
}

#[test]
fn app_arrows_all_point_down() {
    let src = root().join("bench-rig/src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    assert!(files.len() > 40, "found only {} files under {}", files.len(), src.display());
    let mut bad = Vec::new();
    for f in &files {
        let rel = f.strip_prefix(&src).expect("under src");
        let first = rel.components().next().expect("a component").as_os_str().to_string_lossy().into_owned();
        let module = first.trim_end_matches(".rs").to_string();
        let text = std::fs::read_to_string(f).expect("readable");
        for a in back_arrows(&module, code_part(&text)) {
            bad.push(format!("{}: {a}", rel.display()));
        }
    }
    assert!(bad.is_empty(), "arrows that run back up (layers: {LAYERS:?}):\n{}", bad.join("\n"));
}

#[test]
fn the_checker_sees_a_back_arrow() {
    assert_eq!(back_arrows("can", "use crate::cli::CliError;"), ["can -> cli"]);
    assert_eq!(back_arrows("net", "x = crate::can::io::open();"), ["net -> can"]);
    assert!(back_arrows("cli", "use crate::run::x; use crate::exit::CliError; bench_crate::y").is_empty());
    let long = format!("fn f() {{\n{}}}\n", "    let x = \"}\";\n".repeat(120));
    assert_eq!(long_functions(&long, MAX_FN_LINES), [("f".to_string(), 122)]);
    assert!(long_functions("fn g() {\n}\nfn h();\n", MAX_FN_LINES).is_empty());
    let hidden = format!("pub(super) fn s() {{\n{}}}\n", "    x();\n".repeat(120));
    assert_eq!(long_functions(&hidden, MAX_FN_LINES), [("s".to_string(), 122)]);
}

#[test]
fn no_file_or_function_past_reading_size() {
    let mut files = Vec::new();
    for d in ["bench-rig/src", "bench-rig/crates", "bench-rig/benches", "hil-harness", "monitor", "sim-plant", "tests"]
    {
        rust_files(&root().join(d), &mut files);
    }
    let mut bad = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).expect("readable");
        let code = code_part(&text);
        let n = code.lines().count();
        let rel = f.strip_prefix(root()).unwrap_or(f).display().to_string();
        if n > MAX_FILE_LINES {
            bad.push(format!("{rel}: {n} lines (at most {MAX_FILE_LINES} before its tests)"));
        }
        // Test files are scripts of steps: their length is the scenario's.
        if !rel.starts_with("tests/tests/") && !rel.contains("/tests/") && !rel.contains("/benches/") {
            for (name, len) in long_functions(code, MAX_FN_LINES) {
                bad.push(format!("{rel}: fn {name} is {len} lines (at most {MAX_FN_LINES})"));
            }
        }
    }
    assert!(bad.is_empty(), "past reading size:\n{}", bad.join("\n"));
}

/// Each package's dependencies (all kinds), from `cargo metadata`.
fn dependencies() -> Vec<(String, String, Vec<String>)> {
    let out = std::process::Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline"])
        .current_dir(root())
        .output()
        .expect("cargo metadata runs");
    assert!(out.status.success(), "cargo metadata: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let pkgs = v["packages"].as_array().expect("packages");
    pkgs.iter()
        .map(|p| {
            let deps = p["dependencies"].as_array().expect("deps");
            (
                p["name"].as_str().expect("name").to_string(),
                p["manifest_path"].as_str().expect("path").to_string(),
                deps.iter().map(|d| d["name"].as_str().expect("dep name").to_string()).collect(),
            )
        })
        .collect()
}

#[test]
fn leaf_crates_depend_on_no_app() {
    let pkgs = dependencies();
    let ours: BTreeSet<&str> = pkgs.iter().map(|(n, _, _)| n.as_str()).collect();
    let leaves: Vec<_> = pkgs.iter().filter(|(_, m, _)| m.contains("/bench-rig/crates/")).collect();
    assert!(leaves.len() >= 4, "bench-rig/crates/ holds {} crates", leaves.len());
    let mut bad = Vec::new();
    for (name, _, deps) in &leaves {
        for d in deps {
            let app = d == "bench-rig" || d == "hil-tests";
            let any_bench = ours.contains(d.as_str());
            if app || (name == "dronecan" && any_bench) {
                bad.push(format!("{name} depends on {d}"));
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}
