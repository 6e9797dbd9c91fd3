//! A seeded mutation fuzzer for the config loaders (issue 27): every shipped file under
//! `configs/` (airframes, scenarios, campaigns, esc-test profiles, the budgets) is mutated
//! (bit flips, byte overwrites, insertions, deletions, truncation, lines swapped or
//! repeated, splices of other files' TOML fragments, keys renamed, huge and non-finite numbers,
//! odd strings, deep nesting, huge arrays, repeated tables) and loaded in process by the
//! loader the bench uses for it. A panic is counted, named by its input number and saved under
//! `target/tmp/fuzz-configs/` for a repro (the input is also reproducible from its number).
//! `FUZZ_CONFIG_INPUTS` sets the count (default 20,000, under a minute here), `FUZZ_THREADS`
//! the threads (default 1: CI runs it beside nothing, a shared VM may build meanwhile).

use std::cell::RefCell;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use bench_campaign::spec::Campaign;
use bench_rig::can::esc_test::profile::Profile;
use hil_harness::config::budgets::Budgets;
use hil_harness::{Airframe, Scenario};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;

/// Real inputs never exceed this: `read_config` refuses a larger file before a loader sees it.
const MAX_INPUT: usize = 1 << 20;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Airframe,
    Scenario,
    Campaign,
    Profile,
    Budgets,
}

/// A shipped file, and for a scenario its airframe's path and text.
struct Seed {
    kind: Kind,
    path: PathBuf,
    text: String,
    airframe: Option<(PathBuf, String)>,
}

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

fn toml_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir).expect("configs").flatten().map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            toml_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "toml") {
            out.push(p);
        }
    }
}

fn seeds() -> Vec<Seed> {
    let mut files = Vec::new();
    toml_files(&configs(), &mut files);
    files
        .into_iter()
        .map(|path| {
            let text = std::fs::read_to_string(&path).expect("a shipped config");
            let rel = path.strip_prefix(configs()).expect("under configs/").to_string_lossy().into_owned();
            let kind = match rel.split('/').next() {
                Some("airframes") => Kind::Airframe,
                Some("scenarios") => Kind::Scenario,
                Some("campaigns") => Kind::Campaign,
                Some("esc-tests") => Kind::Profile,
                _ if rel == "budgets.toml" => Kind::Budgets,
                _ => panic!("{rel}: which loader reads it?"),
            };
            let airframe = (kind == Kind::Scenario).then(|| {
                let s = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
                let t = std::fs::read_to_string(&s.airframe_path).expect("its airframe");
                (s.airframe_path, t)
            });
            Seed { kind, path, text, airframe }
        })
        .collect()
}

/// What mutations draw from: the shipped files' lines, keys and table headers.
struct Dict {
    lines: Vec<String>,
    keys: Vec<String>,
    tables: Vec<String>,
}

impl Dict {
    fn new(seeds: &[Seed]) -> Self {
        let mut d = Dict { lines: Vec::new(), keys: Vec::new(), tables: Vec::new() };
        for s in seeds {
            for l in s.text.lines().filter(|l| !l.trim().is_empty() && !l.starts_with('#')) {
                d.lines.push(l.to_string());
                if l.starts_with('[') {
                    d.tables.push(l.to_string());
                } else if let Some((k, _)) = l.split_once('=') {
                    d.keys.push(k.trim().to_string());
                }
            }
        }
        for v in [&mut d.lines, &mut d.keys, &mut d.tables] {
            v.sort();
            v.dedup();
        }
        d
    }
}

const NUMBERS: &[&str] = &[
    "1e300",
    "-1e300",
    "1e-300",
    "-1e-300",
    "nan",
    "+nan",
    "-nan",
    "inf",
    "+inf",
    "-inf",
    "0",
    "-0.0",
    "0.0",
    "1e308",
    "1.7976931348623157e308",
    "4.9e-324",
    "2.2250738585072014e-308",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "0x7fffffffffffffff",
    "0o777",
    "0b1",
    "1_000_000",
    "255",
    "256",
    "65535",
    "65536",
    "4294967295",
    "4294967296",
    "-1",
    "1e9",
    "1e12",
    "0.5",
    "1e99999",
    "99999999999999999999999999999999",
    "1979-05-27T07:32:00Z",
    "true",
    "false",
];

const STRINGS: &[&str] = &[
    "\"\"",
    "\"x\"",
    "\"\\u0000\"",
    "\"\\u001b[31m\"",
    "\"\\u202e\"",
    "\"..\"",
    "\"/\"",
    "\"cw\"",
    "\"ccw\"",
    "\"rotor\"",
    "\"wind\"",
    "\"payload\"",
    "\"esc_noise\"",
    "\"M1\"",
    "\"M2\"",
    "\"LAND\"",
    "\"m3\"",
    "\"lz4\"",
    "\"mcast:0\"",
    "\"mcast:9:lo\"",
    "\"vcan0\"",
    "\"singles\"",
    "\"pairs\"",
    "\"none\"",
    "\"qp\"",
    "'literal'",
    "'''multi\nline'''",
    "\"\"\"multi\nline\"\"\"",
    "[]",
    "{}",
    "[[]]",
    "{ from = 0.0, to = 1e300, step = 1e-300 }",
    "{ from = 0.0, to = 1.0, step = 0.0 }",
    "[1, \"a\", {b = 2}]",
    "[[1.0, 2.0], [3.0]]",
];

/// Text nested `depth` deep: arrays, inline tables, or a dotted key.
fn nested(rng: &mut Pcg64, depth: usize) -> String {
    match rng.random_range(0..3) {
        0 => format!("x = {}1{}", "[".repeat(depth), "]".repeat(depth)),
        1 => format!("x = {}1{}", "{a = ".repeat(depth), "}".repeat(depth)),
        _ => format!("{} = 1", vec!["a"; depth].join(".")),
    }
}

/// The byte offsets of a number's or a string's start in `t` (a value after `= `).
fn value_spans(t: &str) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut pos = 0;
    for line in t.split_inclusive('\n') {
        if let Some(eq) = line.find("= ") {
            let start = pos + eq + 2;
            let end = pos + line.trim_end().len();
            if start < end {
                spans.push((start, end));
            }
        }
        pos += line.len();
    }
    spans
}

/// One mutation of `t`; `other` is another shipped file's text.
fn mutate_once(rng: &mut Pcg64, t: String, other: &str, d: &Dict) -> String {
    match rng.random_range(0..14) {
        op @ (0..=5 | 12) => String::from_utf8_lossy(&mutate_bytes(rng, t.into_bytes(), other, op)).into_owned(),
        op => mutate_text(rng, t, other, d, op),
    }
}

/// Byte-level damage: a bit, a byte, an insertion, a deletion, a cut, another file's lines
/// spliced in, a long run of one character.
fn mutate_bytes(rng: &mut Pcg64, mut b: Vec<u8>, other: &str, op: u32) -> Vec<u8> {
    let n = b.len();
    match op {
        0 if n > 0 => {
            let i = rng.random_range(0..n);
            b[i] ^= 1 << rng.random_range(0..8);
        }
        1 if n > 0 => {
            let i = rng.random_range(0..n);
            b[i] = *b"[]{}=,.\n\"'#\\ 0123456789e+-_nai".get(rng.random_range(0..31)).unwrap_or(&b'0');
        }
        2 => {
            let i = rng.random_range(0..=n);
            b.insert(i, rng.random());
        }
        3 if n > 0 => {
            let i = rng.random_range(0..n);
            let j = (i + rng.random_range(1..64)).min(n);
            b.drain(i..j);
        }
        4 => b.truncate(rng.random_range(0..=n)),
        5 => {
            // A fragment of another file: some of its lines in place of some of ours.
            let ours: Vec<&[u8]> = b.split_inclusive(|&c| c == b'\n').collect();
            let theirs: Vec<&str> = other.split_inclusive('\n').collect();
            let (i, j) = (rng.random_range(0..=ours.len()), rng.random_range(0..=theirs.len()));
            let (k, l) = (rng.random_range(0..8), rng.random_range(1..16));
            let mut v: Vec<u8> = ours[..i].concat();
            v.extend(theirs[j..(j + l).min(theirs.len())].concat().bytes());
            v.extend(ours[(i + k).min(ours.len())..].concat());
            b = v;
        }
        12 => {
            // A long run of digits or of one character.
            let i = rng.random_range(0..=n);
            let c = [b'9', b'[', b'{', b'"', b'\\', b'.', b'='][rng.random_range(0..7)];
            let run = vec![c; [2, 300, 5_000][rng.random_range(0..3)]];
            b.splice(i..i, run);
        }
        _ => {}
    }
    b
}

/// Text-level damage: a value replaced by an odd number or string, a key or line of another
/// file added, deep nesting, a huge array or a repeated table, lines swapped, repeated or
/// dropped, another file's table added whole.
fn mutate_text(rng: &mut Pcg64, t: String, other: &str, d: &Dict, op: u32) -> String {
    let pick = |rng: &mut Pcg64, v: &[String]| v[rng.random_range(0..v.len())].clone();
    match op {
        6 | 7 => {
            let spans = value_spans(&t);
            if spans.is_empty() {
                return t;
            }
            let (s, e) = spans[rng.random_range(0..spans.len())];
            let v = if rng.random_bool(0.6) {
                NUMBERS[rng.random_range(0..NUMBERS.len())]
            } else {
                STRINGS[rng.random_range(0..STRINGS.len())]
            };
            format!("{}{v}{}", &t[..s], &t[e..])
        }
        8 => {
            // A key renamed to another file's key, or a line of any file added.
            let line = if rng.random_bool(0.5) {
                format!("{} = {}\n", pick(rng, &d.keys), NUMBERS[rng.random_range(0..NUMBERS.len())])
            } else {
                format!("{}\n", pick(rng, &d.lines))
            };
            let at = t.match_indices('\n').map(|(i, _)| i + 1).nth(rng.random_range(0..t.lines().count().max(1)));
            let at = at.unwrap_or(t.len());
            format!("{}{line}{}", &t[..at], &t[at..])
        }
        9 => {
            let depth = [8, 64, 1_000, 10_000, 100_000][rng.random_range(0..5)];
            format!("{}\n{}\n", nested(rng, depth), t)
        }
        10 => {
            // A huge array, or a table repeated many times.
            let items = [4, 1_000, 100_000][rng.random_range(0..3)];
            let extra = if rng.random_bool(0.5) {
                format!("{} = [{}]\n", pick(rng, &d.keys), vec!["1.0"; items].join(","))
            } else {
                let header = pick(rng, &d.tables);
                format!("{header}\n{}\n", format!("{header}\n").repeat(items.min(20_000)))
            };
            format!("{t}\n{extra}")
        }
        11 => {
            // Lines swapped, repeated or dropped.
            let mut lines: Vec<&str> = t.lines().collect();
            if lines.len() > 1 {
                let (i, j) = (rng.random_range(0..lines.len()), rng.random_range(0..lines.len()));
                match rng.random_range(0..3) {
                    0 => lines.swap(i, j),
                    1 => {
                        let l = lines[i];
                        lines.insert(j, l);
                    }
                    _ => {
                        lines.remove(i);
                    }
                }
            }
            lines.join("\n")
        }
        _ => {
            // A table from another file, whole.
            let starts: Vec<usize> = other.match_indices("\n[").map(|(i, _)| i + 1).collect();
            match starts.get(rng.random_range(0..starts.len().max(1))) {
                Some(&s) => {
                    let end = other[s + 1..].find("\n[").map_or(other.len(), |e| s + 1 + e);
                    format!("{t}\n{}", &other[s..end])
                }
                None => t,
            }
        }
    }
}

/// Input `i`: a shipped file and one to four mutations of it (the first input of every
/// eight left whole, so the loaders' success paths run too).
fn input(i: u64, seeds: &[Seed], d: &Dict) -> (usize, String, Option<String>, u8) {
    let mut rng = Pcg64::seed_from_u64(0x6669_6c5f_6675_7a7a ^ i.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let s = rng.random_range(0..seeds.len());
    let mut t = seeds[s].text.clone();
    let mut airframe = seeds[s].airframe.as_ref().map(|(_, a)| a.clone());
    if !i.is_multiple_of(8) {
        for _ in 0..rng.random_range(1..=4) {
            let other = &seeds[rng.random_range(0..seeds.len())].text;
            t = mutate_once(&mut rng, t, other, d);
        }
        if let Some(a) = airframe.as_mut().filter(|_| rng.random_bool(0.2)) {
            *a = mutate_once(&mut rng, std::mem::take(a), &seeds[0].text, d);
        }
    }
    if t.len() > MAX_INPUT {
        let cut = (0..=MAX_INPUT).rev().find(|&i| t.is_char_boundary(i)).unwrap_or(0);
        t.truncate(cut);
    }
    (s, t, airframe, rng.random())
}

/// The loader of a seed's kind on a text, as the bench calls it: what it loaded, or its
/// error as the command line shows it.
fn load(seed: &Seed, text: &str, airframe: Option<&str>, how: u8) -> Result<String, String> {
    let p = &seed.path;
    let shown = |e: &dyn std::fmt::Display| e.to_string();
    match seed.kind {
        Kind::Airframe => Airframe::from_toml(p, text).map(|a| format!("{a:?}")).map_err(|e| shown(&e)),
        Kind::Scenario => {
            let r = match (&seed.airframe, airframe) {
                // One in four reads the airframe the text names, from disk.
                (Some((ap, _)), Some(at)) if !how.is_multiple_of(4) => {
                    Scenario::from_toml_with_airframe(p, text, ap, at)
                }
                _ => Scenario::from_toml(p, text),
            };
            r.map(|s| format!("{} {:?} {}", s.cycles(), s.warnings, fly(&s))).map_err(|e| shown(&e))
        }
        Kind::Campaign => Campaign::from_toml(p, text.to_string())
            .map(|c| format!("{} {:?}", c.cases.len(), c.warnings))
            .map_err(|e| shown(&e)),
        Kind::Profile => Profile::from_toml(p, text, None).map(|_| String::new()).map_err(|e| shown(&e)),
        Kind::Budgets => Budgets::parse(p, text).map(|_| String::new()).map_err(|e| shown(&e)),
    }
}

/// What loads must fly: its first cycles, every fault applied from the start (so a value the
/// loader let through reaches the plant, observer and monitor).
fn fly(s: &Scenario) -> String {
    let mut s = s.clone();
    for f in &mut s.faults {
        f.at_s = hil_harness::config::Finite(0.0);
    }
    match sim_plant::ClosedLoop::new(&s) {
        Ok(mut c) => (0..s.cycles().min(20)).map(|_| c.step().plant.position_ned[2]).sum::<f64>().to_string(),
        Err(e) => e.to_string(),
    }
}

thread_local! {
    /// The message and place of this thread's last panic (the hook keeps it, quietly).
    static PANIC: RefCell<Option<String>> = const { RefCell::new(None) };
}

#[derive(Debug, Default)]
struct Tally {
    inputs: u64,
    loaded: u64,
    refused: u64,
    panics: Vec<String>,
    slowest: (Duration, u64),
}

impl Tally {
    fn merge(mut self, o: Tally) -> Tally {
        self.inputs += o.inputs;
        self.loaded += o.loaded;
        self.refused += o.refused;
        self.panics.extend(o.panics);
        self.slowest = self.slowest.max(o.slowest);
        self
    }
}

/// Inputs `range` of the run: each loaded under `catch_unwind`.
fn run(range: std::ops::Range<u64>, seeds: &[Seed], d: &Dict, saved: &Path) -> Tally {
    let mut t = Tally::default();
    for i in range {
        let (s, text, airframe, how) = input(i, seeds, d);
        let started = Instant::now();
        let r = catch_unwind(AssertUnwindSafe(|| load(&seeds[s], &text, airframe.as_deref(), how)));
        t.slowest = t.slowest.max((started.elapsed(), i));
        t.inputs += 1;
        match r {
            Ok(Ok(_)) => t.loaded += 1,
            Ok(Err(_)) => t.refused += 1,
            Err(_) => {
                let why = PANIC.with(|p| p.borrow_mut().take()).unwrap_or_default();
                let path = saved.join(format!("panic-{i}.toml"));
                std::fs::write(&path, &text).expect("save the input");
                let of = seeds[s].path.display();
                t.panics.push(format!("input {i} (from {of}) panicked: {why}; saved as {}", path.display()));
            }
        }
    }
    t
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

#[test]
#[ignore = "fuzzing: FUZZ_CONFIG_INPUTS mutated configs (default 20000, under a minute); run with --ignored"]
fn config_loaders_never_panic() {
    let inputs = env_u64("FUZZ_CONFIG_INPUTS", 20_000);
    let threads = env_u64("FUZZ_THREADS", 1).max(1);
    let seeds = seeds();
    let d = Dict::new(&seeds);
    let saved = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-configs");
    std::fs::create_dir_all(&saved).expect("target/tmp/fuzz-configs");
    std::panic::set_hook(Box::new(|info| {
        let msg = info.payload().downcast_ref::<&str>().map(|s| s.to_string());
        let msg = msg.or_else(|| info.payload().downcast_ref::<String>().cloned()).unwrap_or_default();
        let at = info.location().map(|l| format!("{}:{}", l.file(), l.line())).unwrap_or_default();
        PANIC.with(|p| *p.borrow_mut() = Some(format!("{msg} at {at}")));
    }));
    let started = Instant::now();
    let chunk = inputs.div_ceil(threads * 64).max(1);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads as usize).build().expect("threads");
    let progress = Mutex::new(0u64);
    let tally = pool.install(|| {
        (0..inputs.div_ceil(chunk))
            .into_par_iter()
            .map(|k| {
                let t = run(k * chunk..((k + 1) * chunk).min(inputs), &seeds, &d, &saved);
                let mut done = progress.lock().expect("progress");
                *done += t.inputs;
                if *done % (inputs / 10).max(1) < t.inputs {
                    eprintln!("{done} of {inputs} inputs, {:.0} s", started.elapsed().as_secs_f64());
                }
                t
            })
            .reduce(Tally::default, Tally::merge)
    });
    let _ = std::panic::take_hook();
    println!(
        "{} inputs from {} shipped files in {:.1} s on {threads} thread(s): {} loaded, {} refused, {} panics; slowest input {} ({:.1} ms)",
        tally.inputs,
        seeds.len(),
        started.elapsed().as_secs_f64(),
        tally.loaded,
        tally.refused,
        tally.panics.len(),
        tally.slowest.1,
        tally.slowest.0.as_secs_f64() * 1e3
    );
    assert_eq!(tally.inputs, inputs);
    assert!(tally.loaded > inputs / 20 && tally.refused > inputs / 4, "the mutations missed the loaders");
    assert!(tally.panics.is_empty(), "{} panics:\n{}", tally.panics.len(), tally.panics.join("\n"));
}
