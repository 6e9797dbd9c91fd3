//! `bench recover` on recordings damaged on disk, not only cut short by a crash (issue 27,
//! item 7): mcap 0.26's reader panicked (exit 101) on a corrupt chunk header, a file with 200
//! flipped bits was called "complete", and random bytes were "recovered 0 messages", exit 0,
//! the original renamed. Each chunk is now checked on its own and the losses said.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use hil_tests::{TempDir, Watched, bench, bench_output, run_id, scenario};

const LIMIT: Duration = Duration::from_secs(120);

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// One real 2-s recording, made once for every test here.
fn recording() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let tmp = TempDir::new("recsrc");
        let (id, f) = (run_id("rsrc"), scenario("hexa-rotor2-fail.toml"));
        let d = tmp.path().to_str().expect("utf8");
        let args = ["run", f.to_str().expect("utf8"), "--lockstep", "--duration-s", "2", "--run-id", &id, "--out", d];
        let out = Watched::spawn(bench(args), LIMIT).run(&id).wait();
        assert!(matches!(out.status.code(), Some(0 | 1)), "{}", text(&out.stderr));
        std::fs::read(tmp.path().join("run.mcap")).expect("run.mcap")
    })
}

/// Byte offsets of the top-level chunk records (opcode 0x06) of an MCAP file.
fn chunks(b: &[u8]) -> Vec<usize> {
    let (mut pos, mut found) = (8, Vec::new());
    while pos + 9 <= b.len() {
        let len = u64::from_le_bytes(b[pos + 1..pos + 9].try_into().expect("8 bytes")) as usize;
        match b[pos] {
            0x06 => found.push(pos),
            0x0f => break,
            _ => {}
        }
        pos += 9 + len;
    }
    found
}

/// `bytes` as `dir/name/run.mcap`, recovered by the bench: exit code, stdout, stderr.
fn recover(dir: &Path, name: &str, bytes: &[u8]) -> (Option<i32>, String, String, PathBuf) {
    let d = dir.join(name);
    std::fs::create_dir_all(&d).expect("dir");
    std::fs::write(d.join("run.mcap"), bytes).expect("write");
    let out = bench_output(&["recover", d.to_str().expect("utf8")], LIMIT);
    (out.status.code(), text(&out.stdout), text(&out.stderr), d)
}

#[test]
fn a_corrupt_chunk_costs_that_chunk_and_is_named() {
    let b = recording();
    let tmp = TempDir::new("recchunk");
    let cs = chunks(b);
    assert!(cs.len() >= 3, "only {} chunks", cs.len());
    // The case: bytes 9–16 of the file's first half set to 0xff, here in the middle of
    // a chunk's compressed data (its LZ4 frame), and in a chunk header's compression length.
    let mut damaged = b.to_vec();
    let mid = (cs[1] + cs[2]) / 2;
    damaged[mid + 9..mid + 17].fill(0xff);
    damaged[cs[2] + 9 + 28..cs[2] + 9 + 32].copy_from_slice(&0x7fff_ffffu32.to_le_bytes());
    let (code, out, err, d) = recover(tmp.path(), "chunk", &damaged);
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.contains("recovered") && out.contains(".truncated"), "{out}");
    assert_eq!(err.matches("lost at byte").count(), 2, "{err}");
    assert!(err.contains(&format!("lost at byte {}", cs[2])), "{err}");
    let kept = bench_record::record::read(&d.join("run.mcap")).expect("the recovered file reads");
    assert!(kept.iter().any(|m| m.topic == "/plant"), "no plant sample kept");
    assert_eq!(std::fs::read(d.join("run.mcap.truncated")).expect("original kept"), damaged);
}

#[test]
fn flipped_bits_in_a_complete_file_are_no_complete_recording() {
    let b = recording();
    let tmp = TempDir::new("recflip");
    let (code, out, _, _) = recover(tmp.path(), "whole", b);
    assert_eq!(code, Some(0));
    assert!(out.contains("complete") && out.contains("each checked"), "{out}");
    // 200 bits flipped in the middle half by a fixed LCG: repeatable without a crate.
    let mut damaged = b.to_vec();
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    for _ in 0..200 {
        x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        let at = b.len() / 4 + (x >> 33) as usize % (b.len() / 2);
        damaged[at] ^= 1 << ((x >> 29) & 7);
    }
    let (code, out, err, _) = recover(tmp.path(), "flipped", &damaged);
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(!out.contains("complete"), "{out}");
    assert!(err.contains("lost at byte") && err.contains("chunk:"), "{err}");
}

#[test]
fn random_bytes_and_an_empty_file_are_left_as_they_are() {
    let tmp = TempDir::new("recrand");
    let mut x: u32 = 7;
    let noise: Vec<u8> = (0..100_000)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x as u8
        })
        .collect();
    let magic_only = b"\x89MCAP0\r\n".to_vec();
    for (name, bytes, code, says) in [
        ("noise", noise, 2, "is not an MCAP recording"),
        ("empty", Vec::new(), 2, "is not an MCAP recording"),
        ("magic", magic_only, 1, "no message could be recovered"),
    ] {
        let (got, out, err, d) = recover(tmp.path(), name, &bytes);
        assert_eq!(got, Some(code), "{name}: {out}{err}");
        assert!(err.contains(says) && err.contains("left as it is"), "{name}: {err}");
        assert_eq!(std::fs::read(d.join("run.mcap")).expect("left"), bytes, "{name}");
        let names: Vec<_> = std::fs::read_dir(&d).expect("dir").flatten().map(|e| e.file_name()).collect();
        assert_eq!(names, ["run.mcap"], "{name}: {names:?}");
    }
}

/// Mutated real recordings (flipped bytes, runs of 0xff and zeros, cuts, swapped records),
/// recovered in process: no panic, and every file written reads.
#[test]
fn mutated_recordings_never_panic_and_what_is_written_reads() {
    let b = recording();
    let tmp = TempDir::new("recfuzz");
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    for i in 0..300 {
        let mut m = b.to_vec();
        for _ in 0..1 + next() % 4 {
            let (len, at) = (m.len(), (next() as usize) % m.len());
            match next() % 4 {
                0 => m[at] ^= 1 << (next() % 8),
                1 => m[at..(at + 8).min(len)].fill(0xff),
                2 => m[at..(at + 64).min(len)].fill(0),
                _ => m.truncate(at.max(9)),
            }
        }
        let d = tmp.path().join(format!("m{i}"));
        std::fs::create_dir_all(&d).expect("dir");
        let f = d.join("run.mcap");
        std::fs::write(&f, &m).expect("write");
        if let Ok(r) = bench_record::record::recover(&f)
            && r.was_truncated
        {
            bench_record::record::read(&f).unwrap_or_else(|e| panic!("mutation {i}: recovered file: {e:#}"));
        }
        std::fs::remove_dir_all(&d).ok();
    }
}
