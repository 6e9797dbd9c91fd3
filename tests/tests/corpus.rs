//! The invalid-config corpus: every file in `tests/corpus/invalid/` must be refused by
//! `bench sim` with exit code 2 and the error its first line names (`# expect: …`), said
//! exactly once, and without a panic.

use std::time::Duration;

use hil_tests::{bench_output, repo};

#[test]
fn every_invalid_config_gives_its_error_once() {
    let dir = repo().join("tests/corpus/invalid");
    let mut files: Vec<_> = std::fs::read_dir(&dir).expect("corpus").flatten().map(|e| e.path()).collect();
    files.sort();
    assert!(files.len() >= 16, "corpus has {} files", files.len());
    for f in files {
        let text = std::fs::read_to_string(&f).expect("read");
        let expect = text
            .lines()
            .next()
            .and_then(|l| l.strip_prefix("# expect: "))
            .unwrap_or_else(|| panic!("{}: the first line must be `# expect: <error text>`", f.display()));
        let out = bench_output(&["sim", f.to_str().expect("utf8")], Duration::from_secs(60));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{}: {err}", f.display());
        assert!(!err.contains("panicked"), "{}: {err}", f.display());
        assert_eq!(err.matches(expect).count(), 1, "{}: expected `{expect}` once in:\n{err}", f.display());
        assert_eq!(err.lines().count(), 1, "{}: one line, got:\n{err}", f.display());
    }
}
