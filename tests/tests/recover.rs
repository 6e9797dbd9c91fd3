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

/// A message record outside any chunk (no CRC covers it) whose body is not JSON, as the
/// record fuzzer below made by damaging a record's length: recover kept it, and the file it
/// wrote did not read ('bad JSON … on /plant', so `bench report` failed on it). It is left
/// out and said; the rest is kept and reads.
#[test]
fn a_message_no_crc_covers_that_is_not_json_is_left_out() {
    let b = recording();
    let tmp = TempDir::new("recjson");
    let summary = mcap::Summary::read(b).expect("summary").expect("a summary section");
    let plant = summary.channels.values().find(|c| c.topic == "/plant").expect("/plant").id;
    let mut body = plant.to_le_bytes().to_vec();
    body.extend_from_slice(&7u32.to_le_bytes());
    body.extend_from_slice(&[0; 16]);
    body.extend_from_slice(b"\0not json");
    let mut record = vec![0x05];
    record.extend_from_slice(&(body.len() as u64).to_le_bytes());
    record.extend_from_slice(&body);
    let after_first = chunks(b)[1];
    let mut damaged = b.to_vec();
    damaged.splice(after_first..after_first, record);
    let (code, out, err, d) = recover(tmp.path(), "json", &damaged);
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(err.contains("a message on /plant whose body is not JSON"), "{err}");
    let kept = bench_record::record::read(&d.join("run.mcap")).expect("the recovered file reads");
    assert!(kept.iter().filter(|m| m.topic == "/plant").count() > 1000, "the good messages kept");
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

/// Top-level records of an MCAP file after its magic: (offset, opcode, body length), up to
/// the footer.
fn records(b: &[u8]) -> Vec<(usize, u8, usize)> {
    let (mut pos, mut found) = (8, Vec::new());
    while pos + 9 <= b.len() {
        let len = u64::from_le_bytes(b[pos + 1..pos + 9].try_into().expect("8 bytes"));
        // A damaged length is cut at the file's end, so the damage below stays inside it.
        let left = b.len() - pos - 9;
        found.push((pos, b[pos], left.min(usize::try_from(len).unwrap_or(usize::MAX))));
        if b[pos] == 0x0f || len > left as u64 {
            break;
        }
        pos += 9 + len as usize;
    }
    found
}

/// The recording rewritten by mcap's own writer with uncompressed 64-KiB chunks: the same
/// messages, metadata and attachments, so damage inside a chunk's records reaches the record
/// parser instead of the LZ4 frame (with the chunk's CRC zeroed, which MCAP reads as none).
fn uncompressed(b: &[u8]) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .chunk_size(Some(64 << 10))
        .create(&mut out)
        .expect("an mcap writer");
    for m in mcap::MessageStream::new(b).expect("the recording reads") {
        w.write(&m.expect("a message")).expect("written");
    }
    for r in mcap::read::LinearReader::new(b).expect("the recording reads") {
        match r.expect("a record") {
            mcap::records::Record::Metadata(m) => w.write_metadata(&m).expect("metadata"),
            mcap::records::Record::Attachment { header, data, .. } => w
                .attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .expect("attachment"),
            _ => {}
        }
    }
    w.finish().expect("finished");
    drop(w);
    out.into_inner()
}

/// splitmix64: input `i` of a fuzz run is the same on every machine, so a saved one is also
/// a number to rerun.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// One damage of many kinds, placed by the file's own framing: bits, runs of bytes, cuts, a
/// record's length or opcode, a chunk header's fields (times, sizes, CRC, compression),
/// records swapped, repeated, dropped or spliced, garbage between records.
fn damage(m: &mut Vec<u8>, rng: &mut Rng) {
    let recs = records(m);
    let Some(&(off, _, len)) = recs.get(rng.below(recs.len())) else {
        // Nothing but the magic is left (cut, or its records dropped): garbage after it.
        m.extend((0..1 + rng.below(64)).map(|_| rng.next() as u8));
        return;
    };
    let at = |rng: &mut Rng, m: &Vec<u8>| rng.below(m.len());
    let huge = [u64::MAX, 1 << 40, u32::MAX as u64, 0, 1, 9, m.len() as u64];
    match rng.below(12) {
        0 => {
            for _ in 0..1 + rng.below(200) {
                let i = at(rng, m);
                m[i] ^= 1 << rng.below(8);
            }
        }
        1 => {
            let i = at(rng, m);
            let v = [0u8, 0xff, rng.next() as u8][rng.below(3)];
            let end = (i + 1 + rng.below(64)).min(m.len());
            m[i..end].fill(v);
        }
        2 => m.truncate(9.max(at(rng, m))),
        3 => {
            let v = huge[rng.below(huge.len())].wrapping_add(rng.below(3) as u64);
            m[off + 1..off + 9].copy_from_slice(&v.to_le_bytes());
        }
        4 => m[off] = rng.next() as u8,
        // A chunk header's fields: start, end, uncompressed size (u64), CRC (u32), the
        // compression string's length (u32) and bytes, the records' length (u64).
        5 if len > 45 && off + 9 + 45 <= m.len() => {
            let body = off + 9;
            match rng.below(6) {
                0 => m[body..body + 16].copy_from_slice(&rng.next().to_le_bytes().repeat(2)),
                1 => {
                    let v = huge[rng.below(huge.len())];
                    m[body + 16..body + 24].copy_from_slice(&v.to_le_bytes());
                }
                2 => m[body + 24..body + 28].copy_from_slice(&(rng.next() as u32).to_le_bytes()),
                3 => m[body + 28..body + 32].copy_from_slice(&(huge[rng.below(huge.len())] as u32).to_le_bytes()),
                4 => m[body + 32..body + 35].copy_from_slice([b"zst", b"lz5", b"\0\0\0"][rng.below(3)]),
                _ => {
                    let v = huge[rng.below(huge.len())];
                    m[body + 35..body + 43].copy_from_slice(&v.to_le_bytes());
                }
            }
        }
        6 if recs.len() > 2 => {
            let (o2, _, l2) = recs[rng.below(recs.len())];
            let (a, b) = if off < o2 { ((off, len), (o2, l2)) } else { ((o2, l2), (off, len)) };
            if a.0 + 9 + a.1 <= b.0 && b.0 + 9 + b.1 <= m.len() {
                let mut v = m[..a.0].to_vec();
                v.extend_from_slice(&m[b.0..b.0 + 9 + b.1]);
                v.extend_from_slice(&m[a.0 + 9 + a.1..b.0]);
                v.extend_from_slice(&m[a.0..a.0 + 9 + a.1]);
                v.extend_from_slice(&m[b.0 + 9 + b.1..]);
                *m = v;
            }
        }
        7 if off + 9 + len <= m.len() => {
            let rec = m[off..off + 9 + len].to_vec();
            if rng.below(2) == 0 {
                m.splice(off..off, rec);
            } else {
                m.drain(off..off + 9 + len);
            }
        }
        8 => {
            let (from, to) = (at(rng, m), at(rng, m));
            let n = (1 + rng.below(4096)).min(m.len() - from).min(m.len() - to);
            let piece = m[from..from + n].to_vec();
            m[to..to + n].copy_from_slice(&piece);
        }
        9 => {
            let garbage: Vec<u8> = (0..1 + rng.below(32)).map(|_| rng.next() as u8).collect();
            m.splice(off..off, garbage);
        }
        // Inside a chunk's records (the uncompressed copy): its CRC zeroed, so the damage is
        // found by the record parser or the body's check, not the CRC.
        10 if len > 60 && off + 9 + len <= m.len() && m[off] == 0x06 && m[off + 9 + 28..off + 9 + 32] == [0; 4] => {
            m[off + 9 + 24..off + 9 + 28].fill(0);
            for _ in 0..1 + rng.below(8) {
                let i = off + 9 + 40 + rng.below(len - 40);
                m[i] = [0u8, 0xff, rng.next() as u8, m[i] ^ 0x80][rng.below(4)];
            }
        }
        _ => {
            // The file's end: footer, summary offsets, the closing magic.
            let n = m.len();
            let i = n - 1 - rng.below(64.min(n.saturating_sub(9)));
            m[i] = rng.next() as u8;
        }
    }
}

/// `FUZZ_RECOVER_INPUTS` (default 600, under a minute here) damaged copies of real lockstep
/// recordings, LZ4-chunked as the recorder writes them and rewritten uncompressed, each
/// recovered in process as `bench recover` does: a panic is counted, named by its input
/// number and saved under `target/tmp/fuzz-recover/` for a repro; a file recover rewrote must
/// read (`bench_record::record::read`, as `bench report` does).
/// `FUZZ_SHARD=k/n` takes every n-th input from k (two processes for two cores),
/// `FUZZ_WORK_DIR` says where inputs are written (default beside the saved ones).
#[test]
#[ignore = "fuzzing: FUZZ_RECOVER_INPUTS damaged recordings (default 600, under a minute); run with --ignored"]
fn recover_survives_damaged_recordings() {
    let inputs: u64 = std::env::var("FUZZ_RECOVER_INPUTS").ok().and_then(|v| v.parse().ok()).unwrap_or(600);
    let (shard, shards) = std::env::var("FUZZ_SHARD")
        .ok()
        .and_then(|s| s.split_once('/').and_then(|(k, n)| Some((k.parse().ok()?, n.parse().ok()?))))
        .unwrap_or((0u64, 1u64));
    let lz4 = recording().to_vec();
    let plain = uncompressed(&lz4);
    assert!(chunks(&plain).len() > 20, "{} uncompressed chunks", chunks(&plain).len());
    let saved = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-recover");
    // FUZZ_WORK_DIR: where each input is written and recovered (a tmpfs spares the disk the
    // recovered copies and their fsync).
    let work = std::env::var_os("FUZZ_WORK_DIR").map_or_else(|| saved.clone(), PathBuf::from);
    let work = work.join(format!("fuzz-recover-work-{}-{shard}", std::process::id()));
    std::fs::create_dir_all(&work).expect("work folder");
    let f = work.join("run.mcap");
    let mut outcomes: std::collections::BTreeMap<String, u64> = Default::default();
    let mut failures = Vec::new();
    for i in (shard..inputs).step_by(shards as usize) {
        let mut rng = Rng(0x6675_7a7a_7265_636f ^ i.wrapping_mul(0x2545_f491_4f6c_dd1d));
        let mut m = if i % 2 == 0 { lz4.clone() } else { plain.clone() };
        for _ in 0..1 + rng.below(4) {
            damage(&mut m, &mut rng);
        }
        for name in ["run.mcap.truncated", "run.mcap.recovering"] {
            std::fs::remove_file(work.join(name)).ok();
        }
        std::fs::write(&f, &m).expect("write the input");
        let r = std::panic::catch_unwind(|| bench_record::record::recover(&f));
        let outcome = match r {
            Err(p) => {
                let why = p.downcast_ref::<String>().cloned().or(p.downcast_ref::<&str>().map(|s| s.to_string()));
                let path = saved.join(format!("panic-{i}.mcap"));
                std::fs::write(&path, &m).expect("save the input");
                failures.push(format!("input {i} panicked ({why:?}), saved as {}", path.display()));
                "panicked".to_string()
            }
            Ok(Ok(r)) if r.was_truncated => match bench_record::record::read(&f) {
                Ok(_) => "recovered".into(),
                Err(e) => {
                    let path = saved.join(format!("unreadable-{i}.mcap"));
                    std::fs::write(&path, &m).expect("save the input");
                    failures.push(format!(
                        "input {i}: the recovered file does not read ({e:#}), saved as {}",
                        path.display()
                    ));
                    "unreadable".into()
                }
            },
            Ok(Ok(_)) => "whole".into(),
            Ok(Err(e)) => match e.downcast_ref::<bench_record::recover::Unrecoverable>() {
                Some(bench_record::recover::Unrecoverable::NotMcap { .. }) => "not mcap".into(),
                Some(_) => "nothing to save".into(),
                None => format!("error: {}", e.root_cause().to_string().chars().take(40).collect::<String>()),
            },
        };
        *outcomes.entry(outcome).or_default() += 1;
        if (i + 1) % (inputs / 10).max(1) < shards {
            eprintln!("{} of {inputs} inputs", i + 1);
        }
    }
    std::fs::remove_dir_all(&work).ok();
    println!("{inputs} inputs (shard {shard}/{shards}): {outcomes:?}");
    assert!(failures.is_empty(), "{} failures:\n{}", failures.len(), failures.join("\n"));
}
