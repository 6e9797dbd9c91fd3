//! The plant's payload, wind and battery against hand-derived expectations, through the
//! library (PlantLoop: plant + controller; Plant alone), with exact sensors.

use std::path::Path;

use hil_harness::config::scenario::FaultKind;
use hil_harness::{Airframe, MAX_ROTORS, Scenario};
use monitor::Mode;
use sim_plant::algorithm1::default_base;
use sim_plant::plant::Plant;
use sim_plant::{PlantLoop, PlantOutput};

const RATE_HZ: u32 = 500;

fn scenario(name: &str) -> Scenario {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/airframes").join(name);
    let a = Airframe::load(&p).expect("airframe");
    default_base(a, p, RATE_HZ)
}

/// Fly M1 from hover with `fault` applied at cycle 0; the output after `seconds`.
fn fly(s: &Scenario, fault: FaultKind, seconds: f64) -> (PlantLoop, PlantOutput) {
    let mut plant = PlantLoop::new(s).expect("plant");
    let n = (seconds * f64::from(RATE_HZ)).round() as u64;
    let mut last = None;
    for k in 0..n {
        let faults = if k == 0 { std::slice::from_ref(&fault) } else { &[] };
        last = Some(plant.cycle(k, faults, Some(Mode::M1)));
    }
    (plant, last.expect("ran"))
}

/// A payload m_p at the CoG: the steady hover needs thrust (m + m_p) g, commanded and
/// produced. Qball-like quad: (1.4 + 0.1) · 9.81 = 14.715 N.
#[test]
fn payload_at_the_cog_adds_its_weight() {
    let s = scenario("qball-x4-like.toml");
    let (m, g, mp) = (s.airframe.mass_kg, s.airframe.gravity_mps2, 0.1);
    let (plant, out) = fly(&s, FaultKind::Payload { mass_kg: mp, offset_m: [0.0; 3], attach: true }, 15.0);
    let want = (m + mp) * g;
    assert!((want - 14.715).abs() < 1e-9);
    let produced: f64 = plant.plant().thrust().iter().sum();
    assert!((out.command.u_cmd[0] - want).abs() < 1e-3, "commanded {} vs {want}", out.command.u_cmd[0]);
    assert!((produced - want).abs() < 1e-3, "produced {produced} vs {want}");
    assert!((-out.position_ned[2] - 1.0).abs() < 1e-3 && out.tilt_deg() < 1e-6, "{out:?}");
}

/// A payload m_p at r = (0.1, 0, 0) m (forward): its weight acts at r, a torque
/// r × (0, 0, m_p g) = (0, −r_x m_p g, 0) on the body (z down), so the controller must
/// command τy = +r_x m_p g = 0.1 · 0.1 · 9.81 = 0.0981 N·m and hold the vehicle level,
/// with the weight (m + m_p) g as the collective.
#[test]
fn offset_payload_torque_is_cancelled() {
    let s = scenario("qball-x4-like.toml");
    let (m, g, mp, rx) = (s.airframe.mass_kg, s.airframe.gravity_mps2, 0.1, 0.1);
    let (_, out) = fly(&s, FaultKind::Payload { mass_kg: mp, offset_m: [rx, 0.0, 0.0], attach: true }, 15.0);
    let u = out.command.u_cmd;
    let tau_y = rx * mp * g;
    assert!((tau_y - 0.0981).abs() < 1e-12);
    assert!((u[2] - tau_y).abs() < 1e-4, "commanded τy {} vs {tau_y}", u[2]);
    assert!(u[1].abs() < 1e-6 && u[3].abs() < 1e-6, "{u}");
    assert!((u[0] - (m + mp) * g).abs() < 1e-3, "collective {} vs {}", u[0], (m + mp) * g);
    assert!(out.tilt_deg() < 0.05, "{out:?}");
}

/// Battery sag: the fault's doc says maximum thrust scales by 1 − drain·t, never below
/// min_scale, so the same command gives scale·f. With drain 0.02/s and floor 0.8 the scale
/// reaches 0.8 at t = 10 s; a rotor commanded to K then gives 0.8 K. In hover the
/// controller makes up the sag: produced thrust m g, commanded m g/scale.
#[test]
fn battery_sag_scales_thrust() {
    let s = scenario("quad-x-450.toml");
    let sag = FaultKind::Battery { drain_per_s: 0.02, min_scale: 0.8 };
    let k = s.airframe.rotors[0].max_thrust_n;
    let scale = |t: f64| (1.0 - 0.02 * t).max(0.8);

    // Plant alone, every rotor held at K: thrust = K · scale(t at the start of the step).
    let full = nalgebra::SVector::<f64, MAX_ROTORS>::from_fn(|i, _| if i < 4 { k } else { 0.0 });
    let mut plant = Plant::new(&s, &full);
    plant.apply_fault(&sag);
    let dt = s.dt();
    for n in 0..(12.0 / dt) as usize {
        let t = n as f64 * dt;
        assert!((plant.battery_scale() - scale(t)).abs() < 1e-9, "t = {t}: {}", plant.battery_scale());
        plant.step(&full);
        for f in &plant.thrust().as_slice()[..4] {
            assert!((f - k * scale(t)).abs() < 1e-9, "t = {t}: {f} vs {}", k * scale(t));
        }
    }
    assert_eq!(plant.battery_scale(), 0.8);

    // Closed loop at hover, well after the floor: the altitude loop's slow pole (about
    // −0.6 ± 1.0i /s for s³ + k_d s² + k_p s + k_i with the default 5, 6, 5) needs the 20 s.
    let (m, g) = (s.airframe.mass_kg, s.airframe.gravity_mps2);
    let (plant, out) = fly(&s, sag, 30.0);
    let produced: f64 = plant.plant().thrust().iter().sum();
    let commanded: f64 = out.command.f_cmd.iter().sum();
    assert!((produced - m * g).abs() < 1e-3, "produced {produced} vs {}", m * g);
    assert!((commanded - m * g / 0.8).abs() < 1e-3, "commanded {commanded} vs {}", m * g / 0.8);
}

/// Wind: the plant's drag is −c (v − w) with c = drag_n_per_mps (0.25 N/(m/s) by default).
/// Held level (no torque from drag), the horizontal motion is m v̇ = −c (v − w), so
/// v_x(t) = w_x (1 − e^(−c t/m)): for the 2.2-kg quad in w_x = 2 m/s, 1.3580 m/s at 10 s.
/// A downdraft w_z = 0.5 m/s (NED, down) at held altitude (v_z = 0) pushes down with
/// c w_z = 0.125 N, which the collective must add: m g + 0.125.
#[test]
fn wind_drag_matches_the_closed_form() {
    let s = scenario("quad-x-450.toml");
    let (m, g, c) = (s.airframe.mass_kg, s.airframe.gravity_mps2, s.plant.drag_n_per_mps);
    assert_eq!(c, 0.25);
    let (wx, wz, t) = (2.0, 0.5, 10.0);
    let (_, out) = fly(&s, FaultKind::Wind { velocity_mps: [wx, 0.0, wz], gust_mps: 0.0, gust_tau_s: 1.0 }, t);
    let vx = wx * (1.0 - (-c * t / m).exp());
    assert!((vx - 1.3580).abs() < 1e-4, "{vx}");
    assert!((out.velocity_ned[0] - vx).abs() < 1e-6, "v_x {} vs {vx}", out.velocity_ned[0]);
    assert!(out.velocity_ned[1].abs() < 1e-9 && out.tilt_deg() < 1e-6, "{out:?}");
    assert!(
        (out.command.u_cmd[0] - (m * g + c * wz)).abs() < 1e-3,
        "collective {} vs {}",
        out.command.u_cmd[0],
        m * g + c * wz
    );
}
