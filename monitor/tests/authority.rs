//! ACAI, σ and s against cases derived by hand, and properties checked with proptest.

use std::path::Path;

use hil_harness::{Airframe, MAX_ROTORS};
use monitor::authority::{AttainableSet, select_rows};
use monitor::{Authority, Model, acai_lower_bound, doc_from_rho, safety_measure};
use nalgebra::{Matrix4, SMatrix, SVector, Vector2, Vector4};
use proptest::prelude::*;

fn airframe(name: &str) -> Airframe {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/airframes").join(name);
    Airframe::load(&path).expect("shipped airframe loads")
}

const HEALTHY: [f64; MAX_ROTORS] = [1.0; MAX_ROTORS];

/// Quad "+" in M3 (τx, τy): Ω is the square [−rK, rK]², so ρ(d) = rK − max(|dx|, |dy|).
#[test]
fn plus_quad_level_model_is_a_square() {
    let (r, k) = (0.2, 5.0);
    let mut b = SMatrix::<f64, 4, MAX_ROTORS>::zeros();
    for (j, phi) in [0.0f64, 90.0, 180.0, 270.0].iter().enumerate() {
        let p = phi.to_radians();
        b.set_column(j, &Vector4::new(1.0, -r * p.sin(), r * p.cos(), if j % 2 == 0 { 0.05 } else { -0.05 }));
    }
    let mut kk = [0.0; MAX_ROTORS];
    kk[..4].fill(k);
    let set = AttainableSet::<2>::new(&select_rows(&b, Model::M3.rows()), &kk, &HEALTHY, 4).expect("set");
    assert!((set.rho_max() - r * k).abs() < 1e-12);
    for (dx, dy) in [(0.0, 0.0), (0.3, -0.1), (-0.7, 0.9), (1.5, 0.0), (-2.0, 0.4)] {
        let expect = r * k - f64::max(f64::abs(dx), f64::abs(dy));
        let got = set.acai(&Vector2::new(dx, dy));
        assert!((got - expect).abs() < 1e-12, "d=({dx},{dy}): {got} vs {expect}");
    }
}

/// Quad X at hover: B is square with orthogonal rows, so each facet distance is
/// min(f, K − f)/‖row of B⁻¹‖ with f = mg/4 and ‖row‖ = ¼√(1 + 4/r² + 1/k_mu²).
#[test]
fn quad_x_hover_closed_form() {
    let a = airframe("quad-x-450.toml");
    let (r, kmu, k) = (a.rotors[0].arm_m, a.rotors[0].torque_ratio_m, a.rotors[0].max_thrust_n);
    let f = a.weight_n() / 4.0;
    let expect = f.min(k - f) * 4.0 / (1.0 + 4.0 / (r * r) + 1.0 / (kmu * kmu)).sqrt();
    let auth = Authority::new(&a, &HEALTHY).expect("authority");
    let got = auth.m1.acai(&Vector4::from(a.hover_disturbance()));
    assert!((got - expect).abs() < 1e-12, "{got} vs {expect}");
    let rho_max = k / 2.0 * 4.0 / (1.0 + 4.0 / (r * r) + 1.0 / (kmu * kmu)).sqrt();
    assert!((auth.m1.rho_max() - rho_max).abs() < 1e-12);
}

#[test]
fn center_gives_rho_max_and_sigma_one() {
    for name in ["hexa-du2015-pnpnpn.toml", "hexa-du2015-ppnnpn.toml", "quad-x-450.toml", "octo-flat-1000.toml"] {
        let a = airframe(name);
        let auth = Authority::new(&a, &HEALTHY).expect("authority");
        let c = auth.m1.center();
        assert!((auth.m1.acai(&c) - auth.m1.rho_max()).abs() < 1e-12, "{name}");
        assert_eq!(auth.m1.degree_of_controllability(&c), 1.0);
        assert_eq!(safety_measure(1.0, 0.4), 1.0);
    }
}

/// The paper-consistent picture (Du et al. 2015): PNPNPN loses 4-DoF controllability for
/// every single rotor failure (hover lands on the boundary, ρ = 0), PPNNPN keeps it for 4 of 6.
#[test]
fn hexacopter_single_failures() {
    for (name, controllable) in [("hexa-du2015-pnpnpn.toml", 0), ("hexa-du2015-ppnnpn.toml", 4)] {
        let a = airframe(name);
        let d = Vector4::from(a.hover_disturbance());
        let mut count = 0;
        for i in 0..6 {
            let mut eta = HEALTHY;
            eta[i] = 0.0;
            let auth = Authority::new(&a, &eta).expect("authority");
            let rho = auth.m1.acai(&d);
            if rho > 0.0 {
                count += 1;
            }
            // Yaw given up, every single failure stays controllable.
            assert!(auth.evaluate(Model::M2, &d, 0.4).rho > 0.0, "{name} rotor {}", i + 1);
        }
        assert_eq!(count, controllable, "{name}");
    }
}

#[test]
fn point_on_a_facet_reads_zero() {
    let a = airframe("hexa-du2015-pnpnpn.toml");
    let set = Authority::new(&a, &HEALTHY).expect("authority").m1;
    // Walk from the centre along each axis until the facet value crosses zero, then check
    // that the facet formula puts the crossing point at ρ = 0 with σ = 0 and s < 0.
    for axis in 0..4 {
        let mut e = Vector4::zeros();
        e[axis] = 1.0;
        let (mut lo, mut hi) = (0.0, 100.0);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if set.acai(&(set.center() + e * mid)) > 0.0 { lo = mid } else { hi = mid }
        }
        let on = set.center() + e * hi;
        assert_eq!(set.acai(&on), 0.0, "axis {axis}");
        assert_eq!(set.degree_of_controllability(&on), 0.0);
        assert!(safety_measure(0.0, 0.4) < 0.0);
    }
}

#[test]
fn flat_sets_have_no_authority() {
    // Two of a quad's four rotors gone: Ω spans two dimensions of four.
    let a = airframe("quad-x-450.toml");
    let mut eta = HEALTHY;
    eta[0] = 0.0;
    eta[2] = 0.0;
    let auth = Authority::new(&a, &eta).expect("authority");
    assert!(auth.m1.is_flat());
    assert_eq!(auth.m1.rho_max(), 0.0);
    let d = Vector4::from(a.hover_disturbance());
    assert!(auth.m1.acai(&d) <= 0.0);
    assert_eq!(auth.m1.degree_of_controllability(&d), 0.0);
    // A point of the flat set itself reads 0: on Ω, with no margin.
    assert_eq!(auth.m1.acai(&auth.m1.center()), 0.0);
    // Every rotor failed: Ω = {0}, so ρ = −‖d‖ exactly.
    let none = Authority::new(&a, &[0.0; MAX_ROTORS]).expect("authority");
    assert!((none.m1.acai(&d) + d.norm()).abs() < 1e-12);
}

#[test]
fn rank_deficient_subsets_are_skipped() {
    // A rotor split into two identical coaxial halves has the same Ω as the whole rotor,
    // though every subset holding both halves has rank < n − 1.
    let a = airframe("hexa-du2015-pnpnpn.toml");
    let b = a.effectiveness();
    let k = a.max_thrust();
    let mut b2 = b;
    let mut k2 = k;
    b2.set_column(6, &b.column(0).into_owned());
    k2[0] = k[0] / 2.0;
    k2[6] = k[0] / 2.0;
    let whole = Authority::from_matrix(&b, &k, &HEALTHY, 6).expect("whole");
    let split = Authority::from_matrix(&b2, &k2, &HEALTHY, 7).expect("split");
    for d in
        [Vector4::from(a.hover_disturbance()), Vector4::new(20.0, 0.3, -0.2, 0.1), Vector4::new(40.0, 0.0, 0.0, 0.0)]
    {
        assert!((whole.m1.acai(&d) - split.m1.acai(&d)).abs() < 1e-12);
        assert!(
            (whole.m2.acai(&d.fixed_rows::<3>(0).into_owned()) - split.m2.acai(&d.fixed_rows::<3>(0).into_owned()))
                .abs()
                < 1e-12
        );
    }
    assert_eq!(whole.m1.n_facets(), split.m1.n_facets());
}

#[test]
fn non_finite_input_is_nan_not_a_number() {
    let a = airframe("hexa-du2015-pnpnpn.toml");
    let auth = Authority::new(&a, &HEALTHY).expect("authority");
    let d = Vector4::new(f64::NAN, 0.0, 0.0, 0.0);
    assert!(auth.m1.acai(&d).is_nan());
    assert!(auth.m1.degree_of_controllability(&d).is_nan());
    assert!(doc_from_rho(f64::NAN, 1.0).is_nan());
    assert!(auth.m1.exterior_distance(&Vector4::new(f64::INFINITY, 0.0, 0.0, 0.0)).is_err());
    let bad = acai_lower_bound(1.0, &Matrix4::from_element(f64::NAN), 3.0);
    assert!(bad.is_nan());
}

#[test]
fn bad_efficiency_is_an_error() {
    let a = airframe("hexa-du2015-pnpnpn.toml");
    let mut eta = HEALTHY;
    eta[3] = 1.2;
    assert!(Authority::new(&a, &eta).is_err());
    eta[3] = f64::NAN;
    assert!(Authority::new(&a, &eta).is_err());
}

#[test]
fn lower_bound_uses_largest_eigenvalue() {
    let p = Matrix4::from_diagonal(&Vector4::new(0.01, 0.04, 0.0025, 0.0));
    assert!((acai_lower_bound(1.0, &p, 3.0) - (1.0 - 3.0 * 0.2)).abs() < 1e-12);
}

/// Efficiency η scales a rotor exactly like a smaller K.
#[test]
fn efficiency_equals_reduced_thrust() {
    let a = airframe("octo-flat-1000.toml");
    let mut eta = HEALTHY;
    eta[2] = 0.4;
    let mut k = a.max_thrust();
    k[2] *= 0.4;
    let by_eta = Authority::new(&a, &eta).expect("eta");
    let by_k = Authority::from_matrix(&a.effectiveness(), &k, &HEALTHY, 8).expect("k");
    let d = Vector4::new(60.0, 0.5, -1.0, 0.2);
    assert!((by_eta.m1.acai(&d) - by_k.m1.acai(&d)).abs() < 1e-12);
}

fn hexa_set() -> AttainableSet<4> {
    Authority::new(&airframe("hexa-du2015-ppnnpn.toml"), &HEALTHY).expect("authority").m1
}

fn disturbance() -> impl Strategy<Value = Vector4<f64>> {
    (-5.0..45.0f64, -3.0..3.0f64, -3.0..3.0f64, -2.5..2.5f64).prop_map(|(a, b, c, d)| Vector4::new(a, b, c, d))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn relabelling_rotors_changes_nothing(perm in Just((0..6).collect::<Vec<usize>>()).prop_shuffle(), d in disturbance(), eta_i in 0usize..6, eta in 0.0..=1.0f64) {
        let a = airframe("hexa-du2015-ppnnpn.toml");
        let b = a.effectiveness();
        let k = a.max_thrust();
        let mut e = HEALTHY;
        e[eta_i] = eta;
        let mut bp = b;
        let mut kp = k;
        let mut ep = HEALTHY;
        for (new, &old) in perm.iter().enumerate() {
            bp.set_column(new, &b.column(old).into_owned());
            kp[new] = k[old];
            ep[new] = e[old];
        }
        let x = Authority::from_matrix(&b, &k, &e, 6).expect("x");
        let y = Authority::from_matrix(&bp, &kp, &ep, 6).expect("y");
        for m in Model::ALL {
            let (p, q) = (x.evaluate(m, &d, 0.4), y.evaluate(m, &d, 0.4));
            prop_assert!((p.rho - q.rho).abs() < 1e-9, "{m}: {} vs {}", p.rho, q.rho);
            prop_assert!((p.rho_max - q.rho_max).abs() < 1e-9);
        }
    }

    #[test]
    fn sign_agrees_with_clarabel_and_bounds_the_distance(d in disturbance()) {
        let set = hexa_set();
        let rho = set.acai(&d);
        let exact = set.exterior_distance(&d).expect("qp");
        if rho > 1e-6 {
            prop_assert!(exact < 1e-6, "inside (ρ={rho}) but distance {exact}");
        } else if rho < -1e-6 {
            prop_assert!(exact > 1e-7, "outside (ρ={rho}) but distance {exact}");
            // The facet value is a lower bound on the true exterior distance.
            prop_assert!(-rho <= exact + 1e-6, "|ρ|={} > exact {exact}", -rho);
        }
    }

    #[test]
    fn acai_is_one_lipschitz(a in disturbance(), b in disturbance()) {
        let set = hexa_set();
        let (ra, rb) = (set.acai(&a), set.acai(&b));
        prop_assert!((ra - rb).abs() <= (a - b).norm() + 1e-9);
    }

    #[test]
    fn sigma_in_unit_interval(d in disturbance()) {
        let set = hexa_set();
        let s = set.degree_of_controllability(&d);
        prop_assert!((0.0..=1.0).contains(&s));
        let m: SVector<f64, 4> = d;
        prop_assert!(set.acai(&m) <= set.rho_max() + 1e-12);
    }
}

/// The seed's m_max = 126 g for the Qball-X4 at σ_th = 0.3993 (§5.2), which the shipped
/// Qball-like airframe reproduces at the CoG; off-centre the limit is lower.
#[test]
fn qball_max_payload() {
    let a = airframe("qball-x4-like.toml");
    let m = monitor::authority::max_payload_kg(&a, [0.0; 3], a.sigma_th[0]).expect("ok").expect("some");
    assert!((m - 0.126).abs() < 0.001, "{m}");
    let off = monitor::authority::max_payload_kg(&a, [0.1, 0.0, 0.0], a.sigma_th[0]).expect("ok").expect("some");
    assert!(off < m, "{off} vs {m}");
}
