//! `bench esc-test` on a real vcan against a real `bench esc-sim` (one virtual ESC, index 0,
//! node 20): every shipped profile kind, every cut-off firing within one command period as the
//! bus capture shows it, `--fit` recovering esc-sim's own curve, replay against its source,
//! the refusal without `--yes`, the dead-man and SIGTERM. tools/test runs them under
//! tools/vcan-run with HIL_VCAN=1; they share vcan0, so one at a time.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use bench_rig::can::io::{BusFrame, CanBus, decode_capture};
use dronecan::{DEFAULT_TRANSFER_TIMEOUT_NS, Message, Receiver};
use hil_harness::Scenario;
use hil_tests::{Watched, bench, repo, vcan_gate};
use serde_json::Value;

const IFACE: &str = "vcan0";
const LIMIT: Duration = Duration::from_secs(90);
/// The tests' command rate: a 20 ms period, so a one-CPU UML guest's late wake-ups stay
/// inside it.
const RATE_HZ: f64 = 50.0;
const PERIOD_NS: u64 = 20_000_000;
const BRIDGE_NODE: u8 = 100;
const ESC_NODE: u8 = 20;

/// A folder of its own per test.
fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("esc-test-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("dir");
    d
}

/// The shipped hexa-rotor2-fail-can scenario in `d`, airframe path made absolute, without the
/// arm hold: esc-sim arms at once, and its faults are timed from its start (the hold is
/// tested against AM32, which needs it: am32_esc_test.rs).
fn scenario(d: &Path) -> PathBuf {
    let p = d.join("hexa-rotor2-fail-can.toml");
    let text = hil_tests::scenario_text("hexa-rotor2-fail-can.toml");
    assert!(text.contains("spinup_s = 1.0\n"), "the scenario's [can] table has no spinup_s to edit");
    std::fs::write(&p, text.replace("spinup_s = 1.0\n", "spinup_s = 1.0\narm_hold_s = 0.0\n")).expect("write scenario");
    p
}

/// Shipped profile `name` in `d`: its scenario the copy in `d`, the test rate, and each
/// (from, to) edit applied (an edit that matches nothing fails the test).
fn profile(d: &Path, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let sc = scenario(d);
    let mut text = std::fs::read_to_string(repo().join("configs/esc-tests").join(name)).expect("shipped profile");
    let from = "scenario = \"../scenarios/hexa-rotor2-fail-can.toml\"";
    assert!(text.contains(from), "{name}: no scenario line");
    text = text.replace(from, &format!("scenario = {:?}\ncommand_rate_hz = {RATE_HZ}", sc.to_str().expect("utf8")));
    for (a, b) in edits {
        assert!(text.contains(a), "{name} has no `{a}` to edit");
        text = text.replace(a, b);
    }
    let p = d.join(name);
    std::fs::write(&p, text).expect("write profile");
    p
}

/// One virtual ESC (index 0, node 20) with `faults`.
fn esc_sim(faults: &[&str]) -> Watched {
    let mut args = vec!["esc-sim", "--iface", IFACE, "--escs", "1", "--clock", "realtime"];
    for f in faults {
        args.extend(["--fault", f]);
    }
    Watched::spawn(bench(args), LIMIT)
}

fn esc_test(profile: &Path, out: &Path, extra: &[&str]) -> Watched {
    let mut args = vec!["esc-test", profile.to_str().expect("utf8"), "--out", out.to_str().expect("utf8")];
    args.extend(extra);
    Watched::spawn(bench(args), LIMIT)
}

fn stop(esc: Watched) {
    let mut esc = esc;
    if esc.try_exit().is_none() {
        esc.signal("-TERM");
    }
    esc.wait();
}

fn summary(out: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary.json")).expect("JSON")
}

/// The capture's RawCommands from the test (kernel time ns, ESC 0's command) and ESC 0's
/// Status (time, current, temperature K, voltage, rpm).
struct Bus {
    raw: Vec<(u64, i16)>,
    status: Vec<(u64, [f64; 4])>,
}

fn bus(out: &Path) -> Bus {
    let log = decode_capture(&out.join("can-bus.log")).expect("can-bus.log");
    assert!(log.errors.is_empty(), "capture errors: {:?}", &log.errors[..log.errors.len().min(3)]);
    let mut b = Bus { raw: Vec::new(), status: Vec::new() };
    for t in log.transfers {
        let ts = t.timestamp_ns.expect("timestamp");
        match t.fields {
            Message::RawCommand(c) if t.source_node == BRIDGE_NODE => b.raw.push((ts, c.cmd()[0])),
            Message::EscStatus(s) if t.source_node == ESC_NODE => {
                b.status.push((
                    ts,
                    [f64::from(s.current), f64::from(s.temperature), f64::from(s.voltage), f64::from(s.rpm)],
                ));
            }
            _ => {}
        }
    }
    assert!(!b.raw.is_empty(), "no RawCommand in the capture");
    b
}

impl Bus {
    /// The first zero command at or after `t`: it comes within one command period, and
    /// every command after it is zero too (the zero hold). Returns its delay.
    fn zeroed_within_a_period_after(&self, t: u64) -> u64 {
        assert!(self.raw.iter().any(|(ts, c)| *ts < t && *c != 0), "no non-zero command before the cut-off");
        let k = self.raw.iter().position(|(ts, c)| *ts >= t && *c == 0).expect("a zero command after the cut-off");
        let delay = self.raw[k].0 - t;
        assert!(
            delay <= PERIOD_NS,
            "zeroed {:.1} ms after the cut-off, one period is {} ms",
            delay as f64 * 1e-6,
            PERIOD_NS / 1_000_000
        );
        assert!(self.raw[k..].iter().all(|(_, c)| *c == 0), "a non-zero command after the zero");
        assert!(self.raw.len() - k >= 3, "the zero hold sent {} commands", self.raw.len() - k);
        eprintln!("zeroed {:.2} ms after the cut-off", delay as f64 * 1e-6);
        delay
    }

    /// The run ends in the zero hold: the last commands are zero.
    fn ends_at_zero(&self) {
        let last_nz = self.raw.iter().rposition(|(_, c)| *c != 0).expect("a non-zero command");
        assert!(self.raw.len() - last_nz > 3, "fewer than 3 zero commands at the end");
    }
}

fn csv_rows(out: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(out.join("esc-test.csv")).expect("esc-test.csv");
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(bench_rig::can::esc_test::outputs::CSV_HEADER));
    lines.map(|l| l.split(',').map(str::to_string).collect()).collect()
}

/// Runs `profile` to completion against a healthy ESC; the run folder's summary.
fn complete(tag: &str, name: &str, edits: &[(&str, &str)], extra: &[&str]) -> (PathBuf, Value) {
    let d = dir(tag);
    let p = profile(&d, name, edits);
    let out = d.join("run");
    let esc = esc_sim(&[]);
    let mut args = vec!["--yes"];
    args.extend(extra);
    let r = esc_test(&p, &out, &args).wait();
    stop(esc);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(0), "{name}: {err}\n{}", String::from_utf8_lossy(&r.stdout));
    assert!(!err.contains("panicked"), "{err}");
    for f in [
        "esc-test.csv",
        "run.mcap",
        "can-bus.log",
        "summary.json",
        "esc-test-timeseries.png",
        "esc-test-vs-command.png",
        "esc-test-thrust-vs-rpm.png",
    ] {
        assert!(out.join(f).is_file(), "{name}: no {f}");
    }
    let s = summary(&out);
    assert_eq!(s["ending"], "completed");
    assert!(s["cutoff"].is_null());
    bus(&out).ends_at_zero();
    // The recording carries what went out and what came back.
    let topics: Vec<String> =
        bench_record::record::read(&out.join("run.mcap")).expect("mcap").into_iter().map(|m| m.topic).collect();
    assert!(topics.iter().any(|t| t == "/esc/command") && topics.iter().any(|t| t == "/esc/telemetry"));
    (out, s)
}

/// Runs a 0.9 endurance hold against an ESC with `faults` and `cutoff` lines; the test must
/// end by the cut-off `name`, exit 1, with its outputs written.
fn cut_off(tag: &str, faults: &[&str], cutoff: &str, name: &str) -> (PathBuf, Value) {
    let d = dir(tag);
    let p = profile(
        &d,
        "endurance.toml",
        &[("level = 0.5", "level = 0.9"), ("duration_s = 2.0", &format!("duration_s = 8.0\n\n[cutoff]\n{cutoff}"))],
    );
    let out = d.join("run");
    let esc = esc_sim(faults);
    let r = esc_test(&p, &out, &["--yes"]).wait();
    stop(esc);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{err}");
    assert!(err.contains(&format!("cut-off {name}")), "{err}");
    let s = summary(&out);
    assert_eq!(s["ending"], "cut-off");
    assert_eq!(s["cutoff"]["name"], name);
    assert!(out.join("esc-test.csv").is_file() && out.join("run.mcap").is_file());
    assert!(!csv_rows(&out).is_empty());
    (out, s)
}

/// A Status-fired cut-off: the frame named in the summary is in the capture with the value
/// reported beyond the limit, and the commands are zero within one period of it.
fn check_status_cut_off(out: &Path, s: &Value, field: usize, beyond: fn(f64, f64) -> bool, to_value: fn(f64) -> f64) {
    let b = bus(out);
    let t = s["cutoff"]["trigger_wall_ns"].as_u64().expect("trigger time");
    let (_, v) = b.status.iter().find(|(ts, _)| ts.abs_diff(t) < 1_000).expect("the firing Status is in the capture");
    let value = to_value(v[field]);
    let limit = s["cutoff"]["limit"].as_f64().expect("limit");
    assert!((value - s["cutoff"]["value"].as_f64().expect("value")).abs() < 1e-3, "{value} vs {}", s["cutoff"]);
    assert!(beyond(value, limit), "{value} is not beyond {limit}");
    b.zeroed_within_a_period_after(t);
}

mod vcan {
    use super::*;

    #[test]
    fn step_fit_recovers_esc_sims_curve_and_writes_the_scenario() {
        if !vcan_gate(IFACE) {
            return;
        }
        let d = dir("fit");
        let target = scenario(&d).with_file_name("target.toml");
        std::fs::write(&target, hil_tests::scenario_text("hexa-rotor2-fail-can.toml")).expect("target");
        let p = profile(&d, "step.toml", &[]);
        let out = d.join("run");
        let esc = esc_sim(&[]);
        let r = esc_test(&p, &out, &["--yes", "--fit", "--write", target.to_str().expect("utf8")]).wait();
        stop(esc);
        let stdout = String::from_utf8_lossy(&r.stdout);
        assert_eq!(r.status.code(), Some(0), "{}\n{stdout}", String::from_utf8_lossy(&r.stderr));
        assert!(stdout.contains("[[can.motor]]\nesc_index = 0\nthrust_to_command = [[0, 0], ["), "{stdout}");
        let s = summary(&out);
        let steps = s["steps"].as_array().expect("steps");
        assert_eq!(steps.len(), 9, "{steps:?}");
        // esc-sim: RPM = command · max_rpm; the scenario's default map is the same motor.
        let sc = Scenario::load(&d.join("hexa-rotor2-fail-can.toml")).expect("scenario");
        let truth = &sc.can.as_ref().expect("can").motors[0];
        let fitted = Scenario::load(&target).expect("the written scenario loads");
        let text = std::fs::read_to_string(&target).expect("target");
        assert!(text.contains("# Generous timeouts"), "comments kept");
        let motors = &fitted.can.as_ref().expect("can").motors;
        assert_eq!(motors.len(), 6, "one table per rotor");
        let k = sc.airframe.rotors[0].max_thrust_n;
        for m in motors {
            assert_eq!(m.thrust_to_command, motors[0].thrust_to_command, "the same motor on every arm");
        }
        let m = &motors[0];
        // Tolerance: at the measured steps 0.005 of full scale (command) and 0.5 % of the
        // rotor's maximum thrust; over the whole range (between the steps the fit is linear,
        // the motor quadratic) 0.03 of full scale.
        for st in steps {
            let thrust = st["thrust_n"].as_f64().expect("thrust");
            let rpm = st["rpm"].as_f64().expect("rpm");
            let want_c = truth.thrust_to_command.eval(thrust);
            assert!(
                (m.thrust_to_command.eval(thrust) - want_c).abs() <= 0.005,
                "at {thrust} N: {} vs {want_c}",
                m.thrust_to_command.eval(thrust)
            );
            assert!((m.rpm_to_thrust.eval(rpm) - truth.rpm_to_thrust.eval(rpm)).abs() <= 0.005 * k);
            // esc-sim's own map: the step's command gives command · 10000 RPM.
            assert!((rpm - st["command"].as_f64().expect("command") * 10_000.0).abs() <= 30.0, "{st}");
        }
        let max_t = steps.iter().filter_map(|s| s["thrust_n"].as_f64()).fold(0.0, f64::max);
        for i in 0..=100 {
            let thrust = max_t * f64::from(i) / 100.0;
            let err = (m.thrust_to_command.eval(thrust) - truth.thrust_to_command.eval(thrust)).abs();
            assert!(err <= 0.03, "at {thrust} N the fit is off by {err}");
        }
        let rows = csv_rows(&out);
        assert!(rows.len() > 100, "{} rows", rows.len());
        assert!(rows.iter().all(|r| r[9] == "derived"), "no load cell: thrust derived");
        bus(&out).ends_at_zero();

        // And fly it: hexa-rotor2-fail-can with the fitted motor map through the failure and
        // the switch to M2 (7 s of its 12), its expectations met.
        let id = hil_tests::run_id("escfit");
        let fly = d.join("fly");
        let args = [
            "run",
            target.to_str().expect("utf8"),
            "--lockstep",
            "--duration-s",
            "7",
            "--json",
            "--out",
            fly.to_str().expect("utf8"),
            "--run-id",
            &id,
        ];
        let r = Watched::spawn(bench(args), Duration::from_secs(180)).run(&id).wait();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        let v: Value = serde_json::from_slice(&r.stdout).expect("run summary");
        assert_eq!(v["mode_switches"][0]["to"], "M2", "{v}");
        assert!(v["expectations"].as_array().expect("expectations").iter().all(|e| e["passed"] == true), "{v}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn ramp_sweep_endurance_and_settling_run_and_tabulate() {
        if !vcan_gate(IFACE) {
            return;
        }
        let (out, s) = complete("ramp", "ramp.toml", &[], &[]);
        assert_eq!(s["steps"].as_array().expect("steps").len(), 2, "the pause up and the pause down");
        let peak = bus(&out).raw.iter().map(|r| r.1).max().expect("commands");
        // The ticks sample the ramp's top: at most rate · period = 0.012 below 0.6.
        assert!((4915 - 99..=4915).contains(&i32::from(peak)), "ramp peak {peak}, 0.6 of 8191 is 4915");

        let (out, s) = complete("sweep", "sweep.toml", &[], &[]);
        let b = bus(&out);
        let (lo, hi) = b.raw.iter().filter(|r| r.1 != 0).fold((i16::MAX, 0), |m, r| (m.0.min(r.1), m.1.max(r.1)));
        assert!(hi as f64 / 8191.0 > 0.5 && hi as f64 / 8191.0 <= 0.5501, "sweep high {hi}");
        assert!((lo as f64 / 8191.0) < 0.3, "sweep low {lo}");
        assert!(s["steps"].as_array().expect("steps").is_empty());

        let (_, s) = complete("endurance", "endurance.toml", &[], &[]);
        let e = &s["endurance"][0];
        assert!(e["temperature_c_per_min"].is_number() && e["current_a_per_min"].is_number(), "{e}");
        // esc-sim at 0.5: 0.5 + 18 · 0.5³ = 2.75 A.
        assert!((e["current_a_last"].as_f64().expect("current") - 2.75).abs() < 0.2, "{e}");

        let (_, s) = complete("settling", "settling.toml", &[], &[]);
        let st = s["settling"].as_array().expect("settling");
        assert_eq!(st.len(), 4, "{st:?}");
        for x in st {
            let rise = x["rise_10_90_s"].as_f64().expect("rise");
            let settle = x["settle_5pct_s"].as_f64().expect("settle");
            // esc-sim's lag is 20 ms (10–90 %: 2.2 τ = 44 ms), plus the ramp limit.
            assert!(rise > 0.0 && rise < 0.2, "{x}");
            assert!(settle >= rise && settle < 0.4, "{x}");
        }
    }

    #[test]
    fn replay_sends_the_source_rotors_commands() {
        if !vcan_gate(IFACE) {
            return;
        }
        let d = dir("replay");
        let rec = d.join("source");
        let sim = Watched::spawn(
            bench([
                "sim",
                hil_tests::scenario("hexa-rotor2-fail.toml").to_str().expect("utf8"),
                "--out",
                rec.to_str().expect("utf8"),
            ]),
            LIMIT,
        )
        .wait();
        assert!(sim.status.success(), "{}", String::from_utf8_lossy(&sim.stderr));
        let mcap = rec.join("run.mcap");
        let p = profile(
            &d,
            "replay.toml",
            &[(
                "recording = \"../../runs/hexa-rotor2-fail/run.mcap\"",
                &format!("recording = {:?}", mcap.to_str().expect("utf8")),
            )],
        );
        let out = d.join("run");
        let esc = esc_sim(&[]);
        let r = esc_test(&p, &out, &["--yes"]).wait();
        stop(esc);
        assert_eq!(r.status.code(), Some(0), "{}", String::from_utf8_lossy(&r.stderr));
        let s = summary(&out);
        // The source: rotor 1's f_cmd from 4.5 s to 6.5 s, through ESC 0's thrust_to_command.
        let sc = Scenario::load(&d.join("hexa-rotor2-fail-can.toml")).expect("scenario");
        let curve = &sc.can.as_ref().expect("can").motors[0].thrust_to_command;
        let start = bench_record::record::run_start_ns(&mcap).expect("start");
        let mut src: Vec<(f64, f64)> = bench_record::record::read(&mcap)
            .expect("source")
            .into_iter()
            .filter(|m| m.topic == "/plant")
            .map(|m| ((m.log_time - start) as f64 * 1e-9 - 4.5, m.body["f_cmd"][0].as_f64().expect("f_cmd")))
            .filter(|(t, _)| (0.0..=2.0).contains(t))
            .map(|(t, f)| (t, curve.eval(f)))
            .collect();
        src.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (lo, hi) = src.iter().fold((1.0f64, 0.0f64), |m, p| (m.0.min(p.1), m.1.max(p.1)));
        assert!(hi - lo > 0.05, "the window has something to replay: {lo}..{hi}");
        let at = |t: f64| src[src.partition_point(|p| p.0 <= t).saturating_sub(1)].1;
        let t0 = s["run_start_wall_ns"].as_u64().expect("start");
        let b = bus(&out);
        let mut checked = 0;
        let mut matched = 0;
        let mut ramping = 0;
        let mut misses = Vec::new();
        let lsb = 1.0 / 8191.0;
        let mut prev: Option<f64> = None;
        for (ts, c) in &b.raw {
            let t = ts.saturating_sub(t0) as f64 * 1e-9;
            let c = f64::from(*c) / 8191.0;
            let before = prev.replace(c);
            if !(0.1..=1.9).contains(&t) {
                continue;
            }
            checked += 1;
            // Sent at a tick up to a period after the source sample (UML's clock jitters).
            let targets: Vec<f64> = (0..=10).map(|k| at(t - f64::from(k) * 0.005)).collect();
            if targets.iter().any(|s| (c - s).abs() <= 2.0 * lsb) {
                matched += 1;
            } else if let Some(p) = before
                // Mid-ramp: the interlock's ramp limit moves the last command toward the source.
                && targets.iter().any(|s| (c - p) * (s - p) > 0.0 && (s - c).abs() < (s - p).abs())
            {
                ramping += 1;
            } else {
                let (lo, hi) = targets.iter().fold((f64::MAX, f64::MIN), |m, s| (m.0.min(*s), m.1.max(*s)));
                misses.push(format!("t={t:.3} s: {c:.4}, source within {lo:.4}..{hi:.4} over the look-back"));
            }
        }
        assert!(checked > 50, "{checked} commands in the window");
        // The ramp limit is 10/s: only the failure's jumps take a few ticks.
        assert!(ramping * 10 <= checked, "{ramping} of {checked} commands mid-ramp");
        assert!(misses.is_empty(), "{matched} match, {ramping} ramp, off the source: {misses:#?}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn status_cut_offs_zero_within_one_command_period() {
        if !vcan_gate(IFACE) {
            return;
        }
        // esc-sim (defaults) at 0.9: 0.5 + 18 · 0.9³ = 13.6 A from a 16 V pack of 0.02 Ω:
        // 15.73 V; 25 °C ambient, and with thermal runaway about 3 K/s more from esc-sim's
        // start (idle or not): 32 °C comes seconds into the test, not before it.
        let (out, s) = cut_off("current", &[], "max_current_a = 10.0", "over-current");
        check_status_cut_off(&out, &s, 0, |v, l| v > l, |v| v);
        let (out, s) = cut_off("temperature", &["0=thermal-runaway"], "max_temperature_c = 32.0", "over-temperature");
        check_status_cut_off(&out, &s, 1, |v, l| v > l, |k| k - 273.15);
        let (out, s) = cut_off("voltage", &[], "min_voltage_v = 15.8", "under-voltage");
        check_status_cut_off(&out, &s, 2, |v, l| v < l, |v| v);
        // A stalled motor: expected 9000 RPM at 0.9, it gives none.
        let (out, s) = cut_off("rpm", &["0=stall"], "rpm_band = 0.1\nrpm_band_s = 0.2", "rpm-not-following");
        let b = bus(&out);
        let t = s["cutoff"]["trigger_wall_ns"].as_u64().expect("trigger");
        let (_, v) = b.status.iter().find(|(ts, _)| ts.abs_diff(t) < 1_000).expect("the firing Status");
        assert!((9000.0 - v[3]).abs() > 1000.0, "{v:?}");
        // Out of the band (stalled, expected ≥ 4000 once the command passed 0.4) for longer
        // than rpm_band_s before it fired.
        let window: Vec<f64> = b
            .status
            .iter()
            .filter(|(ts, _)| *ts + 200_000_000 <= t + 1_000 && *ts + 250_000_000 >= t)
            .map(|x| x.1[3])
            .collect();
        assert!(!window.is_empty() && window.iter().all(|r| *r <= 3001.0), "{window:?}");
        b.zeroed_within_a_period_after(t);
    }

    #[test]
    fn telemetry_loss_cut_off_zeroes_within_one_period_of_the_timeout() {
        if !vcan_gate(IFACE) {
            return;
        }
        let d = dir("loss");
        let p = profile(&d, "endurance.toml", &[("duration_s = 2.0", "duration_s = 5.0")]);
        let out = d.join("run");
        let sniff = CanBus::open(IFACE, false).expect("sniffer");
        let mut rx = Receiver::new(DEFAULT_TRANSFER_TIMEOUT_NS);
        let esc = esc_sim(&[]);
        let t = esc_test(&p, &out, &["--yes"]);
        // Kill the ESC once the motor is spinning: a dead ESC, no more Status.
        let start = Instant::now();
        'spin: loop {
            assert!(start.elapsed() < LIMIT, "the test never commanded");
            let _ = sniff.wait_readable(Duration::from_millis(20));
            while let Some(r) = sniff.recv().expect("sniff") {
                if let BusFrame::Extended(f) = r.frame
                    && let Ok(Some(x)) = rx.push(&f, r.wall_ns)
                    && let Message::RawCommand(c) = x.message
                    && c.cmd()[0] > 2000
                {
                    break 'spin;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(300));
        esc.signal("-KILL");
        let r = t.wait();
        let _ = esc.wait();
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{err}");
        assert!(err.contains("cut-off telemetry-loss: ESC 0"), "{err}");
        let s = summary(&out);
        let b = bus(&out);
        let last = b.status.last().expect("Status before the kill").0;
        let loss = (s["cutoffs"]["telemetry_loss_s"].as_f64().expect("loss") * 1e9) as u64;
        b.zeroed_within_a_period_after(last + loss);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn refuses_to_spin_without_yes_and_without_a_terminal() {
        if !vcan_gate(IFACE) {
            return;
        }
        let d = dir("refuse");
        let p = profile(&d, "step.toml", &[]);
        let sniff = CanBus::open(IFACE, false).expect("sniffer");
        while sniff.recv().expect("drain").is_some() {}
        let r = esc_test(&p, &d.join("run"), &[]).wait();
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{err}");
        assert_eq!(err.matches("refusing to spin motors: no --yes and stdin is not a terminal").count(), 1, "{err}");
        assert!(err.contains("ESC 0, peak command 90.0 %, 4.5 s"), "the plan is shown first: {err}");
        assert!(sniff.recv().expect("sniff").is_none(), "nothing went on the bus");
        assert!(!d.join("run").exists(), "no run folder");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn deadman_released_zeroes_and_sigterm_zeroes() {
        if !vcan_gate(IFACE) {
            return;
        }
        let d = dir("deadman");
        let p = profile(&d, "endurance.toml", &[("duration_s = 2.0", "duration_s = 30.0")]);
        let out = d.join("run");
        let esc = esc_sim(&[]);
        let mut cmd =
            bench(["esc-test", p.to_str().expect("utf8"), "--out", out.to_str().expect("utf8"), "--yes", "--deadman"]);
        cmd.stdin(Stdio::piped());
        let mut t = Watched::spawn(cmd, LIMIT);
        let mut stdin = t.stdin();
        let mut released = 0;
        for _ in 0..10 {
            std::thread::sleep(Duration::from_millis(200));
            // Taken before the write: the line cannot count from earlier than this.
            released = bench_record::time::utc_now_ns();
            writeln!(stdin, "alive").expect("dead-man line");
        }
        // Released: the pipe stays open, no more lines.
        let r = t.wait();
        drop(stdin);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{err}");
        assert!(err.contains("cut-off deadman"), "{err}");
        let b = bus(&out);
        let zero = b.raw.iter().find(|(ts, c)| *ts > released && *c == 0).expect("zeroed").0;
        let after = (zero - released) as f64 * 1e-9;
        assert!((1.0..1.5).contains(&after), "zeroed {after:.3} s after the last line, the dead-man allows 1 s");
        b.zeroed_within_a_period_after(zero);

        // SIGTERM: zero hold, outputs written, exit 130.
        let out = d.join("run-term");
        let mut t = esc_test(&p, &out, &["--yes"]);
        let start = Instant::now();
        while !out.join("can-bus.log").exists() {
            assert!(start.elapsed() < LIMIT && t.try_exit().is_none(), "never started");
            std::thread::sleep(Duration::from_millis(50));
        }
        std::thread::sleep(Duration::from_millis(1500));
        t.signal("-TERM");
        let r = t.wait();
        stop(esc);
        assert_eq!(r.status.code(), Some(130), "{}", String::from_utf8_lossy(&r.stderr));
        assert_eq!(summary(&out)["ending"], "signal");
        bus(&out).ends_at_zero();
        assert!(!csv_rows(&out).is_empty());
        let _ = std::fs::remove_dir_all(&d);
    }

    /// A thrust stand: `bench load-cell-sim` on one pty, the test as the cable to a second pty
    /// that esc-test's `[load_cell]` reads. Thrust and torque reach the CSV measured, the step
    /// table and the fit use them.
    #[test]
    fn load_cell_thrust_and_torque_reach_the_csv_and_the_fit() {
        use serialport::SerialPort;
        use std::io::Read;
        use std::sync::Arc;
        use std::sync::atomic::{AtomicBool, Ordering};
        if !vcan_gate(IFACE) {
            return;
        }
        let d = dir("loadcell");
        let (mut stand, stand_slave) = serialport::TTYPort::pair().expect("openpty");
        let (mut cable, test_slave) = serialport::TTYPort::pair().expect("openpty");
        let stand_path = stand_slave.name().expect("pty path");
        let test_path = test_slave.name().expect("pty path");
        let p = profile(
            &d,
            "step.toml",
            &[
                ("levels = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]", "levels = [0.3, 0.6, 0.9]"),
                ("telemetry_loss_s = 0.25", &format!("telemetry_loss_s = 0.25\n\n[load_cell]\nport = {test_path:?}")),
            ],
        );
        let sc = d.join("hexa-rotor2-fail-can.toml");
        let done = Arc::new(AtomicBool::new(false));
        let relay = {
            let done = done.clone();
            std::thread::spawn(move || {
                let mut buf = [0u8; 4096];
                while !done.load(Ordering::Relaxed) {
                    let n = stand.bytes_to_read().unwrap_or(0) as usize;
                    if n > 0
                        && let Ok(n) = stand.read(&mut buf[..n.min(4096)])
                    {
                        let _ = cable.write_all(&buf[..n]);
                    }
                    std::thread::sleep(Duration::from_millis(2));
                }
            })
        };
        let esc = esc_sim(&[]);
        let cell = Watched::spawn(
            bench([
                "load-cell-sim",
                "--iface",
                IFACE,
                "--port",
                &stand_path,
                "--esc",
                "0",
                "--scenario",
                sc.to_str().expect("utf8"),
            ]),
            LIMIT,
        );
        let out = d.join("run");
        let r = esc_test(&p, &out, &["--yes", "--fit"]).wait();
        done.store(true, Ordering::Relaxed);
        relay.join().expect("relay");
        for w in [cell, esc] {
            stop(w);
        }
        drop((stand_slave, test_slave));
        let stdout = String::from_utf8_lossy(&r.stdout);
        assert_eq!(r.status.code(), Some(0), "{}\n{stdout}", String::from_utf8_lossy(&r.stderr));
        assert!(stdout.contains("thrust from the load cell"), "{stdout}");
        let s = summary(&out);
        assert_eq!(s["thrust_source"], "load-cell");
        assert_eq!(s["load_cell_lines"]["bad"], 0, "{}", s["load_cell_lines"]);
        let scen = Scenario::load(&sc).expect("scenario");
        let truth = &scen.can.as_ref().expect("can").motors[0].rpm_to_thrust;
        let k_mu = scen.airframe.rotors[0].torque_ratio_m;
        let rows = csv_rows(&out);
        let measured: Vec<&Vec<String>> = rows.iter().filter(|r| r[9] == "load-cell").collect();
        assert!(measured.len() * 10 >= rows.len() * 9, "{} of {} rows measured", measured.len(), rows.len());
        for r in &measured {
            let thrust: f64 = r[8].parse().expect("thrust");
            let torque: f64 = r[10].parse().expect("torque measured");
            assert!((torque - k_mu * thrust).abs() < 1e-3, "torque {torque} for {thrust} N");
            assert!(r[11].parse::<f64>().is_ok(), "mechanical power with a torque: {r:?}");
        }
        let steps = s["steps"].as_array().expect("steps");
        assert_eq!(steps.len(), 3);
        for st in steps {
            assert_eq!(st["thrust_source"], "load-cell", "{st}");
            let rpm = st["rpm"].as_f64().expect("rpm");
            let want = truth.eval(rpm);
            let got = st["thrust_n"].as_f64().expect("thrust");
            assert!((got - want).abs() <= 0.02 * want, "{got} N at {rpm} rpm, the stand's curve says {want}");
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    /// On a terminal, `yes` typed spins and anything else does not (exit 2, nothing sent).
    #[test]
    fn a_terminal_confirms_or_declines() {
        use serialport::SerialPort;
        if !vcan_gate(IFACE) {
            return;
        }
        let d = dir("tty");
        let p = profile(&d, "endurance.toml", &[("duration_s = 2.0", "duration_s = 0.5")]);
        let esc = esc_sim(&[]);
        for (answer, code) in [("no", 2), ("yes", 0)] {
            let (mut master, slave) = serialport::TTYPort::pair().expect("openpty");
            let tty = std::fs::OpenOptions::new().read(true).write(true).open(slave.name().expect("pty")).expect("tty");
            let out = d.join(format!("run-{answer}"));
            let mut cmd = bench(["esc-test", p.to_str().expect("utf8"), "--out", out.to_str().expect("utf8")]);
            cmd.stdin(Stdio::from(tty));
            let t = Watched::spawn(cmd, LIMIT);
            writeln!(master, "{answer}").expect("type the answer");
            let r = t.wait();
            let err = String::from_utf8_lossy(&r.stderr);
            assert_eq!(r.status.code(), Some(code), "{answer}: {err}");
            assert!(err.contains("Type yes to spin"), "{err}");
            if code == 2 {
                assert!(err.contains("not confirmed; nothing spun") && !out.exists(), "{err}");
            } else {
                bus(&out).ends_at_zero();
            }
            drop(slave);
        }
        stop(esc);
        let _ = std::fs::remove_dir_all(&d);
    }
}
