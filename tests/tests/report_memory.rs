//! `bench report` streams its recording (issue 27, item 19): its peak memory does not grow
//! with the flight. It took about 14 KB a cycle before (4.4 GB for 308,891 cycles), all the
//! recording's messages held at once. The streaming reader caps a record's length at the
//! file's, so a damaged one is an error where mcap's reader panicked.

use std::process::Stdio;
use std::time::{Duration, Instant};

use hil_tests::{TempDir, bench, bench_output, run_id, scenario};

const LIMIT: Duration = Duration::from_secs(120);
/// What the guide promises for a recording of any length.
const CAP_KB: i64 = 200 * 1024;
/// How much more the long flight may take: a few MB of allocator slack, far below the old
/// growth (14 KB a cycle: ~420 MB for the 30,000 cycles more).
const MARGIN_KB: i64 = 16 * 1024;
/// Cycles of the short flight (hexa-rotor2-fail flies at 1 kHz); the long one has four times
/// as many.
const N: u64 = 10_000;

/// Runs `bench report DIR` to its end: whether it succeeded, its stderr, and its peak resident
/// set (KiB) as the kernel reports it for that one child (wait4).
#[allow(unsafe_code)]
fn report_peak_kb(dir: &std::path::Path) -> (bool, String, i64) {
    let err = dir.join("report.stderr");
    let mut cmd = bench([std::ffi::OsStr::new("report"), dir.as_os_str()]);
    cmd.stdout(Stdio::null()).stderr(std::fs::File::create(&err).expect("stderr file"));
    let child = cmd.spawn().expect("spawn bench report");
    let pid = child.id() as libc::pid_t;
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let watchdog = {
        let done = done.clone();
        std::thread::spawn(move || {
            let start = Instant::now();
            while !done.load(std::sync::atomic::Ordering::SeqCst) {
                if start.elapsed() > LIMIT {
                    // Our own child, not reaped yet (done is set after wait4).
                    if let Some(p) = rustix::process::Pid::from_raw(pid) {
                        let _ = rustix::process::kill_process(p, rustix::process::Signal::KILL);
                    }
                    return;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        })
    };
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value for wait4 to fill in.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: wait4 on our own child's pid with valid pointers to a status and a rusage;
    // std's Child is then dropped without waiting (it does not reap on drop).
    let reaped = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    watchdog.join().expect("watchdog");
    drop(child);
    assert_eq!(reaped, pid, "wait4: {}", std::io::Error::last_os_error());
    let ok = libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0;
    (ok, std::fs::read_to_string(&err).unwrap_or_default(), usage.ru_maxrss)
}

/// Reports of a flight of N and of 4N cycles (lockstep runs of 10 s and 40 s) take the same
/// memory, under the cap, and export every cycle.
#[test]
fn report_memory_does_not_grow_with_the_flight() {
    let tmp = TempDir::new("report-memory");
    let f = scenario("hexa-rotor2-fail.toml");
    let mut peaks = Vec::new();
    for (name, cycles) in [("short", N), ("long", 4 * N)] {
        let dir = tmp.path().join(name);
        let secs = (cycles / 1000).to_string();
        let args = ["run", f.to_str().expect("utf8"), "--lockstep", "--duration-s", &secs, "--run-id", &run_id(name)];
        let out = bench_output(&[&args[..], &["--out", dir.to_str().expect("utf8")]].concat(), LIMIT);
        assert!(out.status.success(), "bench run: {}", String::from_utf8_lossy(&out.stderr));
        let (ok, stderr, kb) = report_peak_kb(&dir);
        assert!(ok, "bench report on {cycles} cycles failed: {stderr}");
        let csv = std::fs::read_to_string(dir.join("cycles.csv")).expect("cycles.csv");
        assert_eq!(csv.lines().count() as u64, cycles + 1, "every cycle exported, with a header");
        for fig in ["fig6-states-and-measures.png", "fig7-rotor-thrusts.png", "latency-histogram.png"] {
            hil_tests::assert_png_drawn(&dir.join(fig));
        }
        eprintln!("bench report, {cycles} cycles: peak RSS {} MB", kb / 1024);
        peaks.push(kb);
    }
    let (short, long) = (peaks[0], peaks[1]);
    assert!(long < CAP_KB, "{} MB for {} cycles: over the 200-MB cap", long / 1024, 4 * N);
    assert!(
        long - short < MARGIN_KB,
        "memory grows with the flight: {} MB for {N} cycles, {} MB for {}",
        short / 1024,
        long / 1024,
        4 * N
    );
}

/// A record whose length field is damaged (bytes 9–16, the header record's, set to 0xff) is
/// an error that names the file, not a panic in mcap's reader (exit 101 before: the length
/// overflowed a slice index in linear_reader.rs), and leaves no partial CSV behind.
#[test]
fn a_damaged_record_length_is_an_error_not_a_panic() {
    let tmp = TempDir::new("report-damaged");
    let dir = tmp.path().join("run");
    let f = scenario("octo-climb.toml");
    let out = bench_output(&["sim", f.to_str().expect("utf8"), "--out", dir.to_str().expect("utf8")], LIMIT);
    assert!(out.status.success(), "bench sim: {}", String::from_utf8_lossy(&out.stderr));
    let mcap = dir.join("run.mcap");
    let mut bytes = std::fs::read(&mcap).expect("run.mcap");
    bytes[9..17].fill(0xff);
    std::fs::write(&mcap, &bytes).expect("damaged");
    let out = bench_output(&["report", dir.to_str().expect("utf8")], LIMIT);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("corrupt message in") && stderr.contains("run.mcap"), "{stderr}");
    let left: Vec<_> = std::fs::read_dir(&dir).expect("dir").flatten().map(|e| e.file_name()).collect();
    assert_eq!(left.len(), 2, "only run.mcap and summary.json: {left:?}");
}
