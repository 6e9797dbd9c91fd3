//! End to end over CAN: `bench run` with can-bridge and esc-sim on a real vcan0 (tools/test
//! runs every `vcan::` test under tools/vcan-run with HIL_VCAN=1; in a UML guest every
//! process of the run is inside the guest). One test at a time: they share vcan0.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use bench_rig::can::io::decode_capture;
use dronecan::Message;
use hil_tests::{TempDir, Watched, bench, bench_output, role_pid, run_id, scenario, streams, vcan_gate};
use serde_json::Value;

const LIMIT: Duration = Duration::from_secs(900);

fn vcan() -> bool {
    vcan_gate("vcan0")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// RawCommands of the bridge (node 100) in the run's bus capture: (wall ns, commands).
fn bridge_commands(dir: &Path) -> Vec<(u64, Vec<i16>)> {
    let d = decode_capture(&dir.join("can-bus.log")).expect("can-bus.log in the run folder");
    d.transfers
        .iter()
        .filter(|t| t.source_node == 100)
        .filter_map(|t| match t.fields {
            Message::RawCommand(c) => Some((t.timestamp_ns.unwrap_or(0), c.cmd().to_vec())),
            _ => None,
        })
        .collect()
}

/// Every command after the last non-zero one is zero, for at least `hold_s`.
fn assert_zeroed_at_the_end(raw: &[(u64, Vec<i16>)], hold_s: f64) {
    let last_nz = raw.iter().rposition(|(_, c)| c.iter().any(|v| *v != 0)).expect("some non-zero command");
    let zeros = &raw[last_nz + 1..];
    assert!(zeros.len() >= 2, "the bridge sent no zero commands at the end");
    let span = (zeros[zeros.len() - 1].0 - zeros[0].0) as f64 * 1e-9;
    // Half the hold at least: a guest with one CPU may starve the bridge near the end of the
    // hold, so no tighter timing claim here (the interlock unit tests check the hold itself).
    assert!(span >= hold_s / 2.0, "zero commands for only {span:.3} s");
}

fn run_can_scenario(dir: &Path, id: &str) -> std::process::Output {
    let f = scenario("hexa-rotor2-fail-can.toml");
    let (f, dir) = (f.to_str().expect("utf8"), dir.to_str().expect("utf8"));
    Watched::spawn(bench(["run", f, "--lockstep", "--json", "--out", dir, "--run-id", id]), LIMIT).run(id).wait()
}

fn bridge_commands_exist(dir: &Path) -> bool {
    std::fs::metadata(dir.join("can-bus.log")).is_ok_and(|m| m.len() > 200_000)
}

/// Every test here needs a CAN-capable kernel with vcan0 up.
mod vcan {
    use super::*;

    /// The CAN scenario in real time, as on a rig: the switch to M2 after rotor 2's ESC goes
    /// silent, every expectation, the zero hold at the end, and the plant's real-time metrics.
    /// At 250 Hz, the bridge sending at 250 Hz and the ESCs reporting at 125 Hz (400 and
    /// 200 by default): a UML guest has one CPU for eight processes and traps each system
    /// call. At 1 kHz it missed most deadlines (8,531 late verdicts of 12,000 in one run); on
    /// a 2.0-GHz EPYC host, 250 Hz at the default bus rates crashed (1,802 late verdicts of
    /// 3,000), and with these rates had 450. For the same reason the hang bound is 1 s
    /// instead of 100 ms, and an estimate counts as stale after 250 ms instead of 50 ms: one
    /// CI run saw a 68-ms stall, and its one stale verdict (no s, so s_sign fails on it)
    /// failed the run.
    #[test]
    fn the_can_scenario_flies_in_real_time() {
        if !vcan() {
            return;
        }
        let tmp = TempDir::new("canrt");
        let id = run_id("canrt");
        let f = hil_tests::edited_scenario(
            tmp.path(),
            "hexa-rotor2-fail-can.toml",
            "can-250.toml",
            &[
                ("rate_hz = 1000", "rate_hz = 250"),
                ("[observer]", "[monitor]\nstale_after_s = 0.25\n\n[observer]"),
                ("status_timeout_s = 0.3", "status_timeout_s = 0.3\ncommand_rate_hz = 250.0"),
                ("time_constant_s = 0.02", "time_constant_s = 0.02\nstatus_rate_hz = 125.0"),
            ],
        );
        let dir = tmp.path().join("run");
        let args = ["run", f.to_str().expect("utf8"), "--realtime", "--hang-ms", "1000", "--json", "--out"];
        let args: Vec<&str> = args.into_iter().chain([dir.to_str().expect("utf8"), "--run-id", &id]).collect();
        let out = Watched::spawn(bench(args), LIMIT).run(&id).wait();
        assert!(out.status.success(), "stdout {}\nstderr {}", text(&out.stdout), text(&out.stderr));
        let v: Value = serde_json::from_slice(&out.stdout).expect("json summary");
        assert_eq!(v["clock"], "Realtime");
        assert_eq!(v["mode_switches"][0]["to"], "M2", "{v}");
        assert!(v["expectations"].as_array().expect("e").iter().all(|e| e["passed"] == true), "{v}");
        assert_eq!(v["plant_timing"]["cycles"], 3_000, "{v}");
        assert_eq!(v["plant_timing"]["rate_hz"], 250, "{v}");
        assert!(v["wall_s"].as_f64().expect("wall") >= 12.0, "{v}");
        println!(
            "late verdicts {}, deadline misses {}",
            v["plant_timing"]["late_verdicts"], v["plant_timing"]["deadline_misses"]
        );
        assert_zeroed_at_the_end(&bridge_commands(&dir), 0.5);
    }

    #[test]
    fn rotor_2_esc_fails_monitor_switches_to_m2_bridge_zeroes_and_a_rerun_is_identical() {
        if !vcan() {
            return;
        }
        let tmp = TempDir::new("cane2e");
        let id = run_id("can");
        let out = run_can_scenario(tmp.path(), &id);
        assert!(out.status.success(), "stdout {}\nstderr {}", text(&out.stdout), text(&out.stderr));
        let v: Value = serde_json::from_slice(&out.stdout).expect("json summary");
        let sw = v["mode_switches"].as_array().expect("switches");
        assert!(!sw.is_empty() && sw[0]["to"] == "M2", "{v}");
        assert!(v["min_s"][0].as_f64().expect("s1") < 0.0, "s1 < 0 after the ESC failed: {v}");
        assert!(v["expectations"].as_array().expect("e").iter().all(|e| e["passed"] == true), "{v}");
        assert_eq!(v["crashed"], false);

        // The recording has the ESC side too: every command and the telemetry that answered it.
        let a = streams(&tmp.path().join("run.mcap"));
        let count = |topic: &str| a.get(topic).map_or(0, Vec::len);
        let (cmds, tels, plants) = (count("/esc/command"), count("/esc/telemetry"), count("/plant"));
        assert!(
            plants == 12_000 && cmds >= plants && tels >= plants,
            "plant {plants}, commands {cmds}, telemetry {tels}"
        );
        // Rotor 2's ESC (bit 1) went silent at 5 s: online before, offline at the end; rotor 1 stays.
        let online = |t_ns| hil_tests::online_at(&a, t_ns);
        assert_eq!(online(4_000_000_000) & 0b11, 0b11, "both ESCs online before the failure");
        assert_eq!(online(12_000_000_000) & 0b11, 0b01, "rotor 2's ESC offline after it went silent");
        assert!(
            a["/log"].iter().any(|(_, l)| l["message"] == "ESC of rotor 2 OFFLINE"),
            "the log tells the ESC went offline"
        );
        // Kelvin from the bus to the recording: an ESC near room temperature, not near 0.
        let t = &a["/esc/telemetry"].last().expect("telemetry").1["temperature_k"][0];
        assert!(t.as_f64().is_some_and(|k| (250.0..400.0).contains(&k)), "temperature_k {t}");
        // A CAN run's report has the ESC figure.
        let rep = bench_output(&["report", tmp.path().to_str().expect("utf8")], LIMIT);
        assert!(rep.status.success(), "{}", text(&rep.stderr));
        hil_tests::assert_png_drawn(&tmp.path().join("esc-telemetry.png"));

        let raw = bridge_commands(tmp.path());
        assert!(raw.len() > 12_000, "one RawCommand per cycle and spin-up step: {}", raw.len());
        assert_zeroed_at_the_end(&raw, 0.5);
        // ESC 1 (rotor 2) went silent at t = 5 s: its Status stops, the others' carry on.
        let d = decode_capture(&tmp.path().join("can-bus.log")).expect("capture");
        assert!(d.errors.is_empty(), "{:?}", &d.errors[..d.errors.len().min(5)]);
        let status_of = |esc: u8| {
            d.transfers.iter().filter(|t| matches!(t.fields, Message::EscStatus(s) if s.esc_index == esc)).count()
        };
        let (s1, s0) = (status_of(1), status_of(0));
        assert!(s1 > 5_000 && s0 > s1 + 5_000, "Status of ESC 1: {s1}, of ESC 0: {s0}");

        // Lockstep over CAN repeats itself, the ESC going silent included: every stream of a
        // second run, the ESC commands and telemetry too, equals the first message by message.
        let tmp2 = TempDir::new("cane2e2");
        let out2 = run_can_scenario(tmp2.path(), &run_id("canb"));
        assert!(out2.status.success(), "second run: {}", text(&out2.stderr));
        let b = streams(&tmp2.path().join("run.mcap"));
        let parted = hil_tests::first_differences(&a, &b);
        // The roles' warnings are on the run's stderr (roles.log is the console's).
        let warnings = |o: &std::process::Output| {
            let e = text(&o.stderr);
            e.lines().filter(|l| l.contains("WARN") || l.contains("ERROR")).take(20).collect::<Vec<_>>().join("\n")
        };
        assert!(
            parted.is_empty(),
            "the rerun differs:\n{parted}\nfirst run's warnings:\n{}\nsecond run's:\n{}",
            warnings(&out),
            warnings(&out2)
        );
    }

    /// HIL safety on every failure path: a crashed observer, a hung plant and a killed
    /// orchestrator each end with zero throttle on the bus, held, soon after the failure; no
    /// process and no shared memory is left, and the recording reads (or recovers).
    #[test]
    fn every_failure_path_ends_at_zero_throttle() {
        if !vcan() {
            return;
        }
        for (target, sig) in [("observer", "-9"), ("plant", "-STOP"), ("orchestrator", "-9")] {
            let tmp = TempDir::new(&format!("canfail{target}"));
            let id = run_id(&format!("cf{}", &target[..2]));
            let f = scenario("hexa-rotor2-fail-can.toml");
            let args = ["run", f.to_str().expect("utf8"), "--out", tmp.path().to_str().expect("utf8"), "--run-id", &id];
            let child = Watched::spawn(bench(args), LIMIT).run(&id);
            for r in ["plant", "observer", "monitor", "fault-injector", "can-bridge", "esc-sim"] {
                role_pid(&id, r, Duration::from_secs(60));
            }
            // Let it arm and fly: wait until the capture shows commands.
            let start = Instant::now();
            while !bridge_commands_exist(tmp.path()) {
                assert!(start.elapsed() < Duration::from_secs(120), "{target}: the run never commanded the motors");
                std::thread::sleep(Duration::from_millis(200));
            }
            std::thread::sleep(Duration::from_millis(500));
            let pid =
                if target == "orchestrator" { child.pid() } else { role_pid(&id, target, Duration::from_secs(1)) };
            let at = bench_record::time::utc_now_ns();
            let ok = Command::new("kill").args([sig, &pid.to_string()]).status().expect("kill");
            assert!(ok.success());
            let out = child.wait();
            if sig == "-STOP" {
                // Usually already gone (the run killed it): that is not an error.
                let _ =
                    Command::new("kill").args(["-CONT", &pid.to_string()]).stderr(std::process::Stdio::null()).status();
            }
            // The wait checked every process of the run gone (the bridge after its zero hold)
            // and every file of it, within 3 s.
            if target != "orchestrator" {
                assert!(!out.status.success());
                let err = text(&out.stderr);
                let named = if sig == "-9" { format!("role {target} died") } else { format!("role {target} hung") };
                assert!(err.contains(&named), "{target}: {err}");
            }
            let raw = bridge_commands(tmp.path());
            assert_zeroed_at_the_end(&raw, 0.5);
            let last_nz = raw.iter().rposition(|(_, c)| c.iter().any(|v| *v != 0)).expect("non-zero commands");
            let first_zero = raw[last_nz + 1].0;
            let delay = first_zero.saturating_sub(at) as f64 * 1e-9;
            println!("{target} {sig}: zero throttle {delay:.3} s after the signal");
            // The plant's hang is a hang once the lockstep bound (1 s) has passed.
            assert!(delay < 3.0, "{target}: zero throttle only {delay:.3} s after the failure");
            let mcap = tmp.path().join("run.mcap");
            if target == "orchestrator" {
                let r = bench_output(&["recover", tmp.path().to_str().expect("utf8")], LIMIT);
                assert!(r.status.success(), "{}", text(&r.stderr));
            }
            assert!(!bench_record::record::read(&mcap).expect("recording reads").is_empty());
        }
    }

    /// `bench inject` of the new ESC faults on a running CAN bench reaches esc-sim: rotor 1's
    /// ESC heats up (thermal runaway) and rotor 4's telemetry freezes (stuck), in run.mcap.
    /// The ESCs report RPM with noise: a steady hover can hold a live rotor's RPM constant to
    /// the unit, and only a stuck ESC repeats its reading whatever the motor does.
    #[test]
    fn bench_inject_thermal_runaway_and_stuck_telemetry_reach_esc_sim() {
        if !vcan() {
            return;
        }
        let tmp = TempDir::new("caninj");
        let af = hil_tests::repo().join("configs/airframes/hexa-du2015-pnpnpn.toml");
        let f = tmp.path().join("inj.toml");
        let toml = format!(
            "airframe = {af:?}\nduration_s = 4.0\nrate_hz = 250\n[initial]\naltitude_m = 1.0\n[observer]\nq_torque = 1.0\n\
             [can]\niface = \"vcan0\"\nstatus_timeout_s = 0.3\ntelemetry_timeout_s = 1.0\ncommand_timeout_s = 2.0\n\
             zero_hold_s = 0.5\nspinup_s = 0.5\n[can.esc_sim]\nrpm_noise = 20.0\n"
        );
        std::fs::write(&f, toml).expect("write scenario");
        let id = run_id("caninj");
        let dir = tmp.path().join("run");
        let args = ["run", f.to_str().expect("utf8"), "--realtime", "--hang-ms", "1000", "--json", "--out"];
        let args: Vec<&str> = args.into_iter().chain([dir.to_str().expect("utf8"), "--run-id", &id]).collect();
        let child = Watched::spawn(bench(args), LIMIT).run(&id);
        role_pid(&id, "fault-injector", Duration::from_secs(30));
        std::thread::sleep(Duration::from_millis(1000));
        for inj in [&["esc-thermal", "1", "--heat-w", "1000"][..], &["esc-stuck", "4"][..]] {
            let args: Vec<&str> = ["inject", "--run", &id].into_iter().chain(inj.iter().copied()).collect();
            let out = bench_output(&args, LIMIT);
            assert!(out.status.success(), "{inj:?}: {}", text(&out.stderr));
        }
        let out = child.wait();
        assert!(out.status.success(), "stdout {}\nstderr {}", text(&out.stdout), text(&out.stderr));
        let a = streams(&dir.join("run.mcap"));
        let tel = &a["/esc/telemetry"];
        let col = |row: &Value, key: &str, i: usize| row[key][i].as_f64().expect("number");
        let first = &tel.first().expect("telemetry").1;
        let last = &tel.last().expect("telemetry").1;
        // 1 kW into 20 J/K is 50 K/s; the others barely warm.
        let rise = |i| col(last, "temperature_k", i) - col(first, "temperature_k", i);
        assert!(rise(0) > 30.0, "rotor 1 +{} K", rise(0));
        assert!(rise(1) < 10.0, "rotor 2 +{} K", rise(1));
        // The last second: rotor 4's RPM frozen while rotor 1's, flying, moves.
        let tail: Vec<&Value> = tel.iter().filter(|(t, _)| *t > 3_000_000_000).map(|(_, v)| v).collect();
        assert!(tail.len() > 10, "{} rows", tail.len());
        let distinct = |i| {
            let mut v: Vec<i64> = tail.iter().map(|r| col(r, "rpm", i) as i64).collect();
            v.sort_unstable();
            v.dedup();
            v.len()
        };
        assert_eq!(distinct(3), 1, "rotor 4 stuck");
        assert!(distinct(0) > 3, "rotor 1 live");
    }
}
