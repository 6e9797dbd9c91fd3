//! The expectation checker on hand-made traces: each expectation passes on the trace it
//! describes and fails on the near miss (an empty window, a spurious switch).

use std::path::Path;

use hil_harness::Scenario;
use hil_harness::wire::Mode;
use sim_plant::closed_loop::{Summariser, TracePoint};
use sim_plant::plant::Contact;

/// The shipped failure scenario with `expect` as its only expectations.
fn scenario(expect: &str) -> Scenario {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let af = dir.join("airframes/hexa-du2015-pnpnpn.toml");
    let text = format!("airframe = {af:?}\nduration_s = 10.0\n{expect}");
    Scenario::from_toml(Path::new("expectations.toml"), &text).unwrap_or_else(|e| panic!("{e}"))
}

/// Runs the checker over `modes` (one (t, mode) per 0.1 s, altitude 1 m, level) up to `end_s`.
fn check(expect: &str, switches: &[(f64, Mode)], end_s: f64) -> (bool, String) {
    let s = scenario(expect);
    let mut sum = Summariser::new(&s);
    let mut t = 0.0;
    while t <= end_s + 1e-9 {
        let mode = switches.iter().rev().find(|(at, _)| *at <= t + 1e-9).map_or(Mode::M1, |(_, m)| *m);
        sum.push(&TracePoint {
            t_s: t,
            altitude_m: 1.0,
            tilt_deg: 2.0,
            mode,
            s: [0.5; 3],
            valid: true,
            on_ground: false,
            sink_m: [f64::NAN; 2],
        });
        t += 0.1;
    }
    let out = sum.finish(&s, Contact::Airborne, 0);
    let e = &out.expectations[0];
    (e.passed, e.detail.clone())
}

const SWITCH: &str = "[[expect]]\nkind = \"switch_within\"\nmode = \"M2\"\nafter_s = 5.0\nwithin_s = 0.5\n";

#[test]
fn switch_within_passes_on_the_switch_it_names() {
    let (ok, detail) = check(SWITCH, &[(5.2, Mode::M2)], 8.0);
    assert!(ok, "{detail}");
}

#[test]
fn switch_within_fails_late_early_and_on_another_switch_first() {
    for (switches, want) in [
        (vec![(5.8, Mode::M2)], "0.800 s after"),
        // A spurious switch to M2 before the event, back to M1, then the real one.
        (vec![(1.0, Mode::M2), (2.0, Mode::M1), (5.2, Mode::M2)], "early, at t=1.000"),
        // Straight to M3 first.
        (vec![(5.1, Mode::M3), (5.3, Mode::M2)], "first switch after t=5 is to M3"),
        (vec![], "no switch to M2"),
    ] {
        let (ok, detail) = check(SWITCH, &switches, 8.0);
        assert!(!ok && detail.contains(want), "{switches:?}: {detail}");
    }
}

#[test]
fn extremes_over_an_empty_window_fail() {
    for kind in ["min_altitude_m", "max_tilt_deg"] {
        let e = format!("[[expect]]\nkind = \"{kind}\"\nvalue = 0.5\nafter_s = 9.0\n");
        // The run ends at 8 s: nothing after 9 s was seen.
        let (ok, detail) = check(&e, &[], 8.0);
        assert!(!ok && detail.contains("no samples after t=9"), "{kind}: {detail}");
    }
    let (ok, detail) = check("[[expect]]\nkind = \"min_altitude_m\"\nvalue = 0.5\nafter_s = 1.0\n", &[], 8.0);
    assert!(ok, "{detail}");
    let (ok, detail) = check("[[expect]]\nkind = \"max_tilt_deg\"\nvalue = 1.5\n", &[], 8.0);
    assert!(!ok && detail.contains("2.00"), "{detail}");
}

/// `[assess]` over a hand-made trace: the window mean, the minimum altitude only while
/// flying M1/M2 (M3 descends on purpose), the first switch at or after the event.
#[test]
fn the_assessment_reads_the_flight_after_the_event() {
    let s = scenario("[assess]\nfrom_s = 5.0\ndelay_s = 0.5\nwindow_s = 1.0\n");
    let mut sum = Summariser::new(&s);
    for k in 0..=100 {
        let t = k as f64 * 0.1;
        let (mode, h, sv) = match t {
            t if t < 5.05 => (Mode::M1, 1.0, 0.5),
            t if t < 7.0 => (Mode::M2, 0.8, -0.2),
            _ => (Mode::M3, 0.1, 0.3),
        };
        sum.push(&TracePoint {
            t_s: t,
            altitude_m: h,
            tilt_deg: t,
            mode,
            s: [sv; 3],
            valid: true,
            on_ground: false,
            sink_m: [f64::NAN; 2],
        });
    }
    let a = sum.finish(&s, Contact::Airborne, 0).assessment.expect("assessment");
    assert_eq!(a.altitude_at_from_m, Some(1.0));
    assert_eq!(a.min_altitude_m, Some(0.8), "M3's descent is not altitude loss");
    assert_eq!(a.max_tilt_deg, Some(10.0));
    let w = a.first_switch.expect("switch");
    assert_eq!((w.to, (w.t_s - 5.1).abs() < 1e-9), (Mode::M2, true));
    // Window [5.5, 6.5): ten samples at s = −0.2.
    assert_eq!(a.window_samples, 10);
    assert!((a.mean_s[1].expect("mean") + 0.2).abs() < 1e-12);
    assert_eq!(a.final_mode, Some(Mode::M3));
}

/// The assessment of `assess` over 0, 0.1, … 10 s, each sample from `at(t)`.
fn assessed(assess: &str, contact: Contact, at: impl Fn(f64) -> TracePoint) -> sim_plant::closed_loop::Assessment {
    let s = scenario(assess);
    let mut sum = Summariser::new(&s);
    for k in 0..=100 {
        sum.push(&at(k as f64 * 0.1));
    }
    sum.finish(&s, contact, 0).assessment.expect("assessment")
}

/// A hover sample of `mode` at `t`.
fn sample(t: f64, mode: Mode, altitude_m: f64, s: f64, on_ground: bool) -> TracePoint {
    TracePoint { t_s: t, altitude_m, tilt_deg: 1.0, mode, s: [s; 3], valid: true, on_ground, sink_m: [f64::NAN; 2] }
}

/// After a crash the estimate relaxes on the ground and s rises: the window ends at the
/// first ground contact, and when contact comes before the window the word is what the
/// monitor said from the event to contact.
#[test]
fn the_word_ends_at_ground_contact() {
    let a = assessed("[assess]\nfrom_s = 5.0\ndelay_s = 0.5\nwindow_s = 1.0\n", Contact::Crashed, |t| {
        let on_ground = t > 5.65;
        let sv = if t < 5.0 {
            0.5
        } else if on_ground {
            0.9
        } else {
            -0.5
        };
        sample(t, Mode::M2, 1.0, sv, on_ground)
    });
    assert!(a.ground_contact_s.is_some_and(|t| (t - 5.7).abs() < 1e-9), "{:?}", a.ground_contact_s);
    assert_eq!(a.ground_contact_mode, Some(Mode::M2));
    assert_eq!(a.window_samples, 2, "5.5 and 5.6 only");
    assert!((a.mean_s[2].expect("mean") + 0.5).abs() < 1e-12, "{:?}", a.mean_s);
    // Contact before the window: the word from the event on.
    let a = assessed("[assess]\nfrom_s = 5.0\ndelay_s = 1.0\nwindow_s = 1.0\n", Contact::Crashed, |t| {
        let on_ground = t > 5.45;
        sample(t, Mode::M2, 1.0, if on_ground { 0.9 } else { -0.5 }, on_ground)
    });
    assert!((a.mean_s[0].expect("mean") + 0.5).abs() < 1e-12 && a.window_samples == 5, "{a:?}");
}

/// A sink and its recovery: the transient's time back within the band, the steady state's
/// errors from `settle_s` on, shrinking (a slow recovery) told from growing.
#[test]
fn the_transient_and_the_steady_state_are_measured_apart() {
    let a = assessed("[assess]\nfrom_s = 5.0\nsettle_s = 2.0\nband_m = 0.1\n", Contact::Airborne, |t| {
        // 1 m until 5 s, down to 0.4 m at 6 s, back up to 0.95 m by 7.5 s.
        let h = if t <= 5.0 {
            1.0
        } else if t <= 6.0 {
            1.0 - 0.6 * (t - 5.0)
        } else {
            (0.4 + 0.55 * (t - 6.0) / 1.5).min(0.95)
        };
        sample(t, Mode::M1, h, 0.5, false)
    });
    assert!((a.min_altitude_m.expect("min") - 0.4).abs() < 1e-9);
    // At 7 s (the steady state starts) 0.767 m. Last out of the band (|h − 1| > 0.1) at 7.3 s (0.877 m): 2.3 s after the event.
    assert!(a.recovery_s.is_some_and(|r| (r - 2.3).abs() < 1e-6), "{:?}", a.recovery_s);
    assert!(a.steady_altitude_error_m.is_some_and(|e| (e - 0.7 / 3.0).abs() < 1e-6), "{:?}", a.steady_altitude_error_m);
    assert!(a.final_altitude_error_m.expect("final") < 0.9 * a.steady_start_altitude_error_m.expect("start"));
    assert_eq!(a.steady_tilt_deg, Some(1.0));
    assert_eq!(a.ground_contact_s, None);
}
