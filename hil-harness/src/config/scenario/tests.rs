use super::*;

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios")
}

fn parse(text: &str) -> Result<Scenario, ScenarioError> {
    Scenario::from_toml(&dir().join("test.toml"), text)
}

const OK: &str = r#"
airframe = "../airframes/hexa-du2015-pnpnpn.toml"
duration_s = 2.0
[[fault]]
at_s = 1.0
kind = "rotor"
rotor = 2
efficiency = 0.0
[[expect]]
kind = "mode_at"
t_s = 1.5
mode = "M2"
"#;

#[test]
fn minimal_scenario_loads_with_defaults() {
    let s = parse(OK).expect("valid");
    assert_eq!(s.rate_hz, 1000);
    assert_eq!(s.cycles(), 2000);
    assert_eq!(s.cycle_at(1.0), 1000);
    assert_eq!(s.faults[0].kind, FaultKind::Rotor { rotor: 2, efficiency: 0.0 });
    assert_eq!(s.initial.altitude_m, 1.0);
}

#[test]
fn esc_faults_parse_with_defaults_and_need_a_can_table() {
    let faults = "[[fault]]\nat_s = 1.0\nkind = \"esc_wrong\"\nrotor = 3\nrpm_scale = 0.8\n\
                  [[fault]]\nat_s = 1.0\nkind = \"esc_thermal\"\nrotor = 1\n\
                  [[fault]]\nat_s = 1.0\nkind = \"esc_stuck\"\nrotor = 2\nstuck = false\n";
    let s = parse(&format!("{OK}\n{faults}[can]\niface = \"vcan0\"\n[can.esc_sim]\npack_voltage_v = 25.2\n"))
        .expect("valid");
    let kinds: Vec<FaultKind> = s.faults.iter().map(|f| f.kind).collect();
    assert!(kinds.contains(&FaultKind::EscWrong {
        rotor: 3,
        rpm_scale: 0.8,
        rpm_bias: 0.0,
        current_scale: 1.0,
        current_bias: 0.0
    }));
    assert!(kinds.contains(&FaultKind::EscThermal { rotor: 1, heat_w: 60.0 }));
    assert!(kinds.contains(&FaultKind::EscStuck { rotor: 2, stuck: false }));
    assert_eq!(s.can.and_then(|c| c.esc_sim).map(|p| p.pack_voltage_v), Some(25.2));
    let e = parse(&format!("{OK}\n{faults}")).expect_err("no [can]").to_string();
    assert!(e.contains("fault[1].kind") && e.contains("[can]"), "{e}");
    let bad = faults.replace("rpm_scale = 0.8", "rpm_scale = 1e9");
    let e = parse(&format!("{OK}\n{bad}[can]\niface = \"vcan0\"\n")).expect_err("huge").to_string();
    assert!(e.contains("rpm_scale"), "{e}");
    let e = parse(&format!("{OK}\n[can]\niface = \"vcan0\"\n[can.esc_sim]\nambient_k = -3\n"))
        .expect_err("ambient")
        .to_string();
    assert!(e.contains("can.esc_sim.ambient_k"), "{e}");
}

#[test]
fn a_motor_pinned_by_unique_id_takes_32_hex_digits_and_names_a_bad_one() {
    let motors = |uid: &str| {
        (0..6)
            .map(|i| format!("[[can.motor]]\nesc_index = {i}\n{}\n", if i == 2 { uid } else { "" }))
            .collect::<String>()
    };
    let good = motors("unique_id = \"0123456789ABCDEF0123456789abcdef\"");
    let c = parse(&format!("{OK}\n[can]\niface = \"vcan0\"\n{good}")).expect("valid").can.expect("[can]");
    assert_eq!(c.motors[2].unique_id.map(|u| u.to_string()).as_deref(), Some("0123456789abcdef0123456789abcdef"));
    assert_eq!(c.motors[1].unique_id, None);
    let text = format!("{OK}\n[can]\niface = \"vcan0\"\n{}", motors("unique_id = \"0123\\u001b[31m\""));
    let e = parse(&text).expect_err("short").to_string();
    let line = text.lines().position(|l| l.starts_with("unique_id")).expect("the line") + 1;
    assert!(e.contains(&format!(":{line}:")) && e.contains("32 hex digits"), "{e}");
    assert!(!e.contains('\u{1b}'), "the escape is shown, not sent: {e}");
}

#[test]
fn can_table_resolves_defaults_per_rotor() {
    let s = parse(&format!("{OK}\n[can]\niface = \"vcan0\"\n[can.esc_sim]\n")).expect("valid");
    let c = s.can.expect("[can]");
    assert_eq!(c.motors.len(), 6);
    assert_eq!((c.motors[2].esc_index, c.motors[2].node_id), (2, 22));
    assert_eq!(c.command_rate_hz, 400.0);
    assert_eq!(c.node_timeout_s, 3.0);
    assert!(c.esc_sim.is_some());
    // Default curves: thrust ∝ RPM², command ∝ RPM, consistent with each other.
    let k = s.airframe.rotors[0].max_thrust_n;
    assert!((c.thrust_from_rpm(0, c.max_rpm, k) - k).abs() < 1e-12);
    assert!((c.thrust_from_rpm(0, c.max_rpm / 2.0, k) - k / 4.0).abs() < 1e-9);
    assert!((c.motors[0].thrust_to_command.eval(k / 4.0) - 0.5).abs() < 1e-9);
    assert!(parse(OK).expect("valid").can.is_none());
}

#[test]
fn errors_name_file_line_and_field() {
    let e = parse(&OK.replace("duration_s = 2.0", "duration_s = 2.0\nduraton = 1")).expect_err("typo").to_string();
    assert!(e.contains("test.toml:4:1") && e.contains("duraton"), "{e}");
    let e = parse(&OK.replace("kind = \"rotor\"", "kind = \"propeller\"")).expect_err("kind").to_string();
    assert!(e.contains("test.toml:") && e.contains("propeller"), "{e}");
    let e = parse(&OK.replace("rotor = 2", "rotor = 7")).expect_err("rotor").to_string();
    assert!(e.contains("fault[0].rotor") && e.contains("rotor 7"), "{e}");
    // Semantic errors point at the value too.
    assert!(e.contains("test.toml:7:9:"), "{e}");
    // Live and scripted faults share the bounds: a 1e30-kg payload is refused.
    let e =
        validate_fault(&FaultKind::Payload { mass_kg: 1e30, offset_m: [0.0; 3], attach: true }, 6).expect_err("mass");
    assert_eq!(e.0, "mass_kg");
    let d = FaultKind::Disturbance { force_n: [1e300, 0.0, 0.0], torque_nm: [0.0; 3] };
    assert_eq!(validate_fault(&d, 6).expect_err("force").0, "force_n");
    let e = parse(&OK.replace(
        "kind = \"rotor\"\nrotor = 2\nefficiency = 0.0",
        "kind = \"esc_noise\"\nrotor = 2\nrpm_sigma = 100.0",
    ))
    .expect_err("esc_noise without [can]")
    .to_string();
    assert!(e.contains("fault[0].kind") && e.contains("[can]"), "{e}");
    // An unknown mode fails at load, at its line and column (its [[expect]] table).
    let e = parse(&OK.replace("mode = \"M2\"", "mode = \"M5\"")).expect_err("mode").to_string();
    assert!(e.contains("test.toml:9:1") && e.contains("unknown mode `M5`"), "{e}");
    let e = parse(&OK.replace("duration_s = 2.0", "duration_s = 2.0\nrate_hz = 100")).expect_err("rate").to_string();
    assert!(e.contains("rate_hz") && e.contains("test.toml:4:11:"), "{e}");
    let e = parse(&format!("{OK}\n[can]\niface = \"vcan0\"\nbitrate = 1\n")).expect_err("key").to_string();
    assert!(e.contains("test.toml:") && e.contains("bitrate"), "{e}");
    let e = parse(&format!("{OK}\n[can]\niface = \"vcan0\"\nzero_hold_s = 9.0\n")).expect_err("hold").to_string();
    assert!(e.contains("can.zero_hold_s"), "{e}");
    let e = parse(&format!("{OK}\n[can]\niface = \"can/0\"\n")).expect_err("iface").to_string();
    assert!(e.contains("can.iface"), "{e}");
    let motors = "[[can.motor]]\nesc_index = 0\n".repeat(6);
    let e = parse(&format!("{OK}\n[can]\niface = \"vcan0\"\n{motors}")).expect_err("dup").to_string();
    assert!(e.contains("can.motor[1].esc_index") && e.contains("two rotors"), "{e}");
    let e = parse(&format!(
        "{OK}\n[can]\niface = \"vcan0\"\n[[can.motor]]\nesc_index = 0\nrpm_to_thrust = [[0.0, 1.0], [1.0, 0.5]]\n"
    ))
    .expect_err("curve")
    .to_string();
    assert!(e.contains("test.toml:") && e.contains("y must not decrease"), "{e}");
    let e = parse(&OK.replace("../airframes/hexa-du2015-pnpnpn.toml", "nope.toml")).expect_err("airframe").to_string();
    assert!(e.contains("nope.toml"), "{e}");
    let e = parse(&OK.replace("efficiency = 0.0", "efficiency = 0.0\nmass_kg = 1")).expect_err("field").to_string();
    assert!(e.contains("mass_kg"), "{e}");
}

#[test]
fn overrides_set_allocation_and_seed() {
    let mut s = parse(OK).expect("valid");
    s.apply_overrides(Some("qp"), Some(7));
    assert_eq!((s.controller.allocation, s.seed), (Allocation::Qp, 7));
    s.apply_overrides(None, None);
    assert_eq!((s.controller.allocation, s.seed), (Allocation::Qp, 7));
    s.apply_overrides(Some("pinv"), None);
    assert_eq!((s.controller.allocation, s.seed), (Allocation::Pinv, 7));
}

#[test]
fn arrays_too_long_are_refused_with_their_place() {
    for (extra, at, expected) in [
        ("[sensors]\nbias = [0.0, 0.0, 0.0, 0.0, 0.1]\n", "test.toml:14:8", "5 items given, 4 expected"),
        ("[observer]\nbias = [0.0, 0.0, 0.0, 0.0, 0.1]\n", "test.toml:14:8", "5 items given, 4 expected"),
        (
            "[plant]\nrotational_drag_nm_per_radps = [0.0, 0.0, 0.0, 0.0]\n",
            "test.toml:14:32",
            "4 items given, 3 expected",
        ),
    ] {
        let e = parse(&format!("{OK}{extra}")).expect_err(extra).to_string();
        assert!(e.contains(at) && e.contains(expected), "{extra}: {e}");
    }
    for fault in [
        "kind = \"wind\"\nvelocity_mps = [1.0, 0.0, 0.0, 9.0]",
        "kind = \"payload\"\nmass_kg = 0.1\noffset_m = [0.0, 0.0, 0.0, 1.0]",
        "kind = \"disturbance\"\nforce_n = [0.0, 0.0, 1.0, 1.0]",
        "kind = \"disturbance\"\ntorque_nm = [0.0, 0.0, 1.0, 1.0]",
    ] {
        let e = parse(&format!("{OK}[[fault]]\nat_s = 1.0\n{fault}\n")).expect_err(fault).to_string();
        assert!(e.contains("test.toml:") && e.contains("4 items given, 3 expected"), "{fault}: {e}");
    }
}

/// Issue 27, item 15: values no multicopter has were accepted (`altitude_m = 1e300` flew,
/// `duration_s = 1e-300` was a run of 0 cycles, 100,000 faults loaded). Each is refused at
/// its line and column.
#[test]
fn values_physics_cannot_take_are_refused_at_their_place() {
    for (text, at, says) in [
        (format!("{OK}[initial]\naltitude_m = 1e300\n"), "test.toml:14:14: field `initial.altitude_m`", "1e300 m"),
        (OK.replace("duration_s = 2.0", "duration_s = 1e-300"), "test.toml:3:14: field `duration_s`", "one cycle"),
        (format!("{OK}[plant]\ncrash_tilt_deg = 1e9\n"), "test.toml:14:18: field `plant.crash_tilt_deg`", "1e9 deg"),
        (
            format!("{OK}[monitor]\nstale_after_s = 1e300\n"),
            "test.toml:14:17: field `monitor.stale_after_s`",
            "outside",
        ),
        (OK.replace("t_s = 1.5", "t_s = nan"), "test.toml:11:7: field `expect[0].t_s`", "finite"),
    ] {
        let e = parse(&text).expect_err(at).to_string();
        assert!(e.contains(at) && e.contains(says), "{at}: {e}");
    }
    // 10,000 faults load; the one after is refused at its table (each appended one is 5
    // lines from line 13 on: the 10,000th appended starts at 13 + 5 · 9,999).
    let fault = "[[fault]]\nat_s = 1.0\nkind = \"rotor\"\nrotor = 1\nefficiency = 1.0\n";
    assert_eq!(parse(&format!("{OK}{}", fault.repeat(9_999))).expect("10,000 faults").faults.len(), 10_000);
    let e = parse(&format!("{OK}{}", fault.repeat(10_000))).expect_err("10,001").to_string();
    assert!(e.contains("test.toml:50008:1: field `fault[10000]`: 10001 [[fault]] tables"), "{e}");
    let e = parse(&format!("{OK}{}", fault.repeat(100_000))).expect_err("100,001").to_string();
    assert!(e.contains("more than the limit of 10000"), "{e}");
}

#[test]
fn odd_values_load_with_a_warning_naming_the_field() {
    let s = parse(OK).expect("valid");
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    let s = parse(&format!("{OK}[initial]\naltitude_m = 800.0\n")).expect("800 m loads");
    let w: Vec<String> = s.warnings.iter().map(|w| w.to_string()).collect();
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(
        w[0].starts_with("scenario ") && w[0].contains("test.toml:14:14: field `initial.altitude_m`: 800 m"),
        "{w:?}"
    );
    let s = parse(&OK.replace("at_s = 1.0", "at_s = 3.0")).expect("a fault after the end loads");
    assert!(
        s.warnings.iter().any(|w| w.field == "fault[0].at_s" && w.message.contains("never applies")),
        "{:?}",
        s.warnings
    );
    let s = parse(&format!("{OK}[can]\niface = \"vcan0\"\n[can.esc_sim]\nambient_k = 200.0\n")).expect("-73 °C");
    assert!(s.warnings.iter().any(|w| w.field == "can.esc_sim.ambient_k"), "{:?}", s.warnings);
}

/// A Crazyflie-sized quad (J_z = 2.2e-5 kg·m²): the default yaw drag damps at 1364/s, which
/// a 1-kHz step follows and a 250-Hz one cannot (its rates would grow without bound).
#[test]
fn damping_the_step_cannot_follow_is_refused() {
    let rotor = |a: f64| {
        format!(
            "[[rotor]]\nangle_deg = {a}\narm_m = 0.046\nspin = \"ccw\"\nmax_thrust_n = 0.16\ntorque_ratio_m = 0.005\n"
        )
    };
    let cf = format!(
        "name = \"cf\"\nmass_kg = 0.027\ninertia_kgm2 = [1.4e-5, 1.4e-5, 2.2e-5]\n{}",
        [45.0, 135.0, 225.0, 315.0].map(rotor).concat()
    );
    let load =
        |text: &str| Scenario::from_toml_with_airframe(&dir().join("test.toml"), text, Path::new("cf.toml"), &cf);
    let s = load(OK).expect("at 1 kHz");
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    let e = load(&OK.replace("duration_s = 2.0", "duration_s = 2.0\nrate_hz = 250")).expect_err("250 Hz").to_string();
    assert!(e.contains("field `plant.rotational_drag_nm_per_radps[2]`: 0.03 N·m/(rad/s) over the airframe's moment of inertia 2.2e-5 kg·m² damps at 1364 1/s"), "{e}");
    assert!(e.contains("raise rate_hz"), "{e}");
    let text = format!("{}[plant]\nrotational_drag_nm_per_radps = [0.002, 0.002, 0.06]\n", OK);
    let e = load(&text).expect_err("twice the drag at 1 kHz").to_string();
    assert!(e.contains("test.toml:14:47: field `plant.rotational_drag_nm_per_radps[2]`"), "{e}");
}

#[test]
fn curves_take_pairs_and_at_most_256_points() {
    let motors = |curve: &str| {
        (0..6).map(|i| format!("[[can.motor]]\nesc_index = {i}\nrpm_to_thrust = {curve}\n")).collect::<String>()
    };
    let e = parse(&format!("{OK}[can]\niface = \"vcan0\"\n{}", motors("[[0.0, 0.0, 7.0], [1.0, 1.0]]")))
        .expect_err("three numbers")
        .to_string();
    assert!(e.contains("3 items given, 2 expected"), "{e}");
    let many: Vec<String> = (0..257).map(|i| format!("[{i}.0, {i}.0]")).collect();
    let e = parse(&format!("{OK}[can]\niface = \"vcan0\"\n{}", motors(&format!("[{}]", many.join(", ")))))
        .expect_err("257 points")
        .to_string();
    assert!(e.contains("2 to 256") && e.contains("got 257"), "{e}");
}

/// Every shipped airframe and scenario loads without a warning: the usual spans are a lab's.
#[test]
fn shipped_configs_load_without_warnings() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut n = 0;
    for sub in ["airframes", "scenarios", "scenarios/fig8"] {
        for e in std::fs::read_dir(root.join(sub)).expect("configs").flatten() {
            let p = e.path();
            if p.extension().is_none_or(|x| x != "toml") {
                continue;
            }
            let w = if sub == "airframes" {
                Airframe::load(&p).expect("airframe").warnings
            } else {
                Scenario::load(&p).unwrap_or_else(|e| panic!("{e}")).warnings
            };
            assert!(w.is_empty(), "{}: {w:?}", p.display());
            n += 1;
        }
    }
    assert!(n >= 20, "{n} files");
}
