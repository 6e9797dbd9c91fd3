//! `bench can decode` as a user runs it: files, stdin, bad lines with their numbers.

use std::io::Write;
use std::process::{Output, Stdio};
use std::time::Duration;

use hil_tests::{Watched, bench, bench_output};

const LIMIT: Duration = Duration::from_secs(60);

fn bench_stdin(args: &[&str], input: &str) -> Output {
    let mut cmd = bench(args);
    cmd.stdin(Stdio::piped());
    let mut child = Watched::spawn(cmd, LIMIT);
    let mut stdin = child.stdin();
    // A writer thread: the child's output pipes drain only once wait() runs.
    let input = input.to_owned();
    let writer = std::thread::spawn(move || stdin.write_all(input.as_bytes()));
    let out = child.wait();
    writer.join().expect("writer").expect("write stdin");
    out
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

// pydronecan 1.0.27 vectors (issue 5): RawCommand [1000, 2000, 3000, -8192] from node 10,
// priority 0, TID 0; NodeStatus uptime 100 s, OK, operational, node 10, priority 24, TID 3.
const RAW: &str = "0004060A#E80F407B82C020C0";
const NODE_STATUS: &str = "1801550A#64000000000000C3";
// ESC Status (3 frames) from node 20, TID 5.
const STATUS: [&str; 3] = ["10040A14#B628070000002085", "10040A14#4C80C0B05CC7CF25", "10040A14#D50C45"];

#[test]
fn decodes_candump_l_and_bare_lines_from_a_file() {
    let dir = std::env::temp_dir().join(format!("bench-can-decode-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let f = dir.join("bus.log");
    let log = format!(
        "(1700000000.000000) vcan0 {RAW}\n{NODE_STATUS}\n(1700000000.001000) vcan0 {}\n(1700000000.001100) vcan0 {}\n(1700000000.001200) vcan0 {}\n",
        STATUS[0], STATUS[1], STATUS[2]
    );
    std::fs::write(&f, log).expect("write");
    let out = bench_output(&["can", "decode", f.to_str().expect("utf8"), "--strict"], LIMIT);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let lines: Vec<serde_json::Value> =
        text(&out.stdout).lines().map(|l| serde_json::from_str(l).expect("one JSON object per line")).collect();
    assert_eq!(lines.len(), 3);
    assert_eq!(lines[0]["type"], "uavcan.equipment.esc.RawCommand");
    assert_eq!(lines[0]["source_node"], 10);
    assert_eq!(lines[0]["transfer_id"], 0);
    assert_eq!(lines[0]["priority"], 0);
    assert_eq!(lines[0]["fields"]["cmd"], serde_json::json!([1000, 2000, 3000, -8192]));
    assert_eq!(lines[1]["type"], "uavcan.protocol.NodeStatus");
    assert_eq!((lines[1]["transfer_id"].as_u64(), lines[1]["priority"].as_u64()), (Some(3), Some(24)));
    assert_eq!(lines[1]["fields"]["uptime_sec"], 100);
    assert_eq!(lines[1]["fields"]["health"], 0);
    assert_eq!(lines[1]["fields"]["mode"], 0);
    assert_eq!(lines[2]["type"], "uavcan.equipment.esc.Status");
    assert_eq!(lines[2]["data_type_id"], 1034);
    assert_eq!(lines[2]["line"], 5);
    assert_eq!(lines[2]["timestamp_ns"], 1_700_000_000_001_200_000u64);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_lines_are_reported_with_their_numbers_from_stdin() {
    // Line 5 is the rest of a Status transfer under way when the log began: skipped, not bad.
    // Line 6 is a later transfer (TID 0) whose start is missing.
    let input = format!("{RAW}\nnot a frame\n\n123#00\n{}\n10040A14#4C80C0B05CC7CF00\n", STATUS[1]);
    // Any bad line fails the command; --lenient reports them and exits 0.
    let out = bench_stdin(&["can", "decode", "-"], &input);
    assert_eq!(out.status.code(), Some(1), "bad lines fail the command");
    assert_eq!(text(&out.stdout).lines().count(), 1);
    let err = text(&out.stderr);
    assert!(err.contains("<stdin>:2:") && err.contains("no '#'"), "{err}");
    assert!(err.contains("<stdin>:4:") && err.contains("standard 11-bit"), "{err}");
    assert!(!err.contains("<stdin>:5:"), "{err}");
    assert!(err.contains("<stdin>:6:") && err.contains("without start-of-transfer (transfer ID 0)"), "{err}");
    assert!(err.contains("1 transfers") && err.contains("3 bad lines"), "{err}");
    assert!(err.contains("1 frames of transfers under way when the log began"), "{err}");
    let lenient = bench_stdin(&["can", "decode", "--lenient"], &input);
    assert!(lenient.status.success());
    assert_eq!(text(&lenient.stdout), text(&out.stdout));
    let strict = bench_stdin(&["can", "decode", "--strict"], &input);
    assert_eq!(strict.status.code(), Some(1));
}

#[test]
fn a_corrupted_transfer_is_rejected_by_its_crc() {
    // Flip one payload bit in the middle frame: same toggle and TID, wrong CRC at the end.
    let input = format!("{}\n10040A14#4C80C0B05CC7CE25\n{}\n", STATUS[0], STATUS[2]);
    let out = bench_stdin(&["can", "decode"], &input);
    assert_eq!(text(&out.stdout), "");
    let err = text(&out.stderr);
    assert!(err.contains("<stdin>:3:") && err.contains("CRC"), "{err}");
}

#[test]
fn a_missing_file_is_bad_input() {
    let out = bench_output(&["can", "decode", "/nonexistent/bus.log"], LIMIT);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("/nonexistent/bus.log"));
}

/// Nothing the input holds reaches the terminal raw (issue 27, item 4): a bad CAN ID's error
/// quoted the ID's bytes unescaped, so an OSC title, a CSI colour, a C1 CSI or a bidi
/// override in a capture (or in a file name) acted on the terminal.
#[test]
fn no_input_byte_reaches_the_terminal_unescaped() {
    let hostile = ["\u{1b}]0;pwned\u{7}", "\u{1b}[31m", "\u{9b}2J", "\u{202e}", "\r"];
    let input: String = hostile.iter().map(|h| format!("0004G60A{h}#C0\n{h}123#00\n")).collect();
    let out = bench_stdin(&["can", "decode"], &input);
    assert_eq!(out.status.code(), Some(1));
    let err = text(&out.stderr);
    // Two bad IDs for each but the carriage return, which is white space to the parser.
    assert_eq!(err.lines().filter(|l| l.contains("is not hexadecimal")).count(), 8, "{err}");
    assert!(err.contains("CAN ID '0004G60A\\u{1b}]0;pwned\\u{7}' is not hexadecimal"), "{err}");
    let dir = std::env::temp_dir().join(format!("bench-can-decode-esc-{}", std::process::id()));
    let missing = dir.join("\u{1b}]0;pwned\u{7}bus.log");
    let named = bench_output(&["can", "decode", missing.to_str().expect("utf8")], LIMIT);
    assert_eq!(named.status.code(), Some(2));
    let named_err = text(&named.stderr);
    assert!(named_err.contains("\\u{1b}]0;pwned\\u{7}bus.log"), "{named_err}");
    for (what, bytes) in [("decode", &out.stderr), ("a missing file", &named.stderr)] {
        let raw = text(bytes);
        let bad: Vec<char> = raw.chars().filter(|&c| (c.is_control() && c != '\n') || c == '\u{202e}').collect();
        assert!(bad.is_empty(), "{what}: raw control characters {bad:?} on stderr: {raw:?}");
    }
}

/// A huge line, raw binary and many lines stream through: the error quotes at most 80 bytes,
/// escaped, and every bad line is counted.
#[test]
fn long_and_binary_lines_are_quoted_short_and_counted() {
    let mut input = format!("{RAW}\n");
    input.push_str(&"A".repeat(200_000));
    input.push('\n');
    input.push_str("\u{1}\u{2}binary\u{7f}#zz\n");
    input.push_str(&format!("{}#00\n", "B".repeat(4000)));
    for _ in 0..1000 {
        input.push_str(&format!("{NODE_STATUS}\n"));
    }
    let out = bench_stdin(&["can", "decode"], &input);
    assert_eq!(out.status.code(), Some(1));
    let err = text(&out.stderr);
    assert!(
        err.contains("<stdin>:2: line of 200000 bytes, longer than 4096") && err.contains("… (200000 bytes)"),
        "{}",
        &err[..err.len().min(500)]
    );
    assert!(err.lines().all(|l| l.len() < 400), "an error line quotes too much");
    assert!(err.contains("<stdin>:3:") && err.contains("\\u{1}"), "{err}");
    assert!(err.contains("1004 lines") && err.contains("3 bad lines"), "{err}");
    assert_eq!(text(&out.stdout).lines().count(), 1001);
}

/// AM32's SITL (firmware we did not write) asking for a node ID, and our allocator's answers,
/// as the bus capture of an esc-test holds them: anonymous requests and broadcast answers
/// decode with their unique-ID parts, and the capture's `#` note of a bad SITL packet is no
/// error.
#[test]
fn node_service_frames_decode_with_their_route_and_fields() {
    let log = "\
# (1798050620.492185) mcast:0:lo BadPacket(Short) frame id 0 len 0
(1798050620.492305) mcast:0:lo 1837E100#018A31E17E672AC0
(1798050620.492380) mcast:0:lo 1E000164#008A31E17E672AC0
(1798050621.254701) mcast:0:lo 18523900#00C288E84DE47BC1
(1798050621.254818) mcast:0:lo 1E000164#3FA8008A31E17E81
(1798050621.254825) mcast:0:lo 1E000164#672AC288E84DE421
(1798050621.254831) mcast:0:lo 1E000164#7B41
(1798050621.426735) mcast:0:lo 18DD5D00#00AD7654ABC2
(1798050621.428338) mcast:0:lo 1E000164#58F5FA8A31E17E82
(1798050621.428351) mcast:0:lo 1E000164#672AC288E84DE422
(1798050621.428359) mcast:0:lo 1E000164#7BAD7654AB42
";
    let out = bench_stdin(&["can", "decode"], log);
    assert!(out.status.success(), "{}{}", text(&out.stdout), text(&out.stderr));
    let rows: Vec<serde_json::Value> =
        text(&out.stdout).lines().map(|l| serde_json::from_str(l).expect("a JSON line")).collect();
    assert_eq!(rows.len(), 6, "{rows:?}");
    let routes: Vec<&str> = rows.iter().map(|r| r["route"].as_str().expect("route")).collect();
    assert_eq!(routes, ["anonymous", "broadcast", "anonymous", "broadcast", "anonymous", "broadcast"]);
    assert!(rows.iter().all(|r| r["type"] == "uavcan.protocol.dynamic_node_id.Allocation"));
    assert_eq!(rows[0]["fields"]["first_part_of_unique_id"], true);
    assert_eq!(rows[0]["fields"]["unique_id"], serde_json::json!([0x8A, 0x31, 0xE1, 0x7E, 0x67, 0x2A]));
    let last = &rows[5]["fields"];
    assert_eq!((last["node_id"].as_u64(), last["unique_id"].as_array().map(Vec::len)), (Some(125), Some(16)));
    assert!(text(&out.stderr).contains(" 0 bad lines"), "{}", text(&out.stderr));
}
