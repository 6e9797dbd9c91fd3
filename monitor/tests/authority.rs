//! ACAI, σ and s against cases derived by hand, and properties checked with proptest.

use std::path::Path;

use hil_harness::{Airframe, MAX_ROTORS};
use monitor::authority::{AttainableSet, select_rows};
use monitor::{Authority, Model, acai_lower_bound, doc_from_rho, safety_measure};
use nalgebra::{DMatrix, DVector, Matrix4, SMatrix, SVector, Vector2, Vector4};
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
    let (b, kk) = plus_quad(r, k);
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

/// The model's rows of B_f over the rotors still working, and their K: Ω without the
/// failed rotor (η = 0 removes its generator).
fn model_columns(a: &Airframe, model: Model, failed: Option<usize>) -> (DMatrix<f64>, Vec<f64>) {
    let b = a.effectiveness();
    let rows = model.rows();
    let cols: Vec<usize> = (0..a.n_rotors()).filter(|&j| Some(j) != failed).collect();
    let h = DMatrix::from_fn(rows.len(), cols.len(), |i, j| b[(rows[i], cols[j])]);
    (h, cols.iter().map(|&j| a.rotors[j].max_thrust_n).collect())
}

/// d restricted to the model's rows (DESIGN §2).
fn model_entries(d: &Vector4<f64>, model: Model) -> DVector<f64> {
    DVector::from_iterator(model.rows().len(), model.rows().iter().map(|&r| d[r]))
}

/// ρ by facet enumeration written independently of `AttainableSet`: each (n−1)-subset's
/// normal is the null direction of Σ_S h_j h_jᵀ from nalgebra's own eigen-solver (not the
/// library's cofactors), a subset of rank < n−1 is skipped by its second-smallest
/// eigenvalue. Exact inside Ω; outside, only a lower bound on the distance.
fn reference_rho(h: &DMatrix<f64>, k: &[f64], d: &DVector<f64>) -> f64 {
    let (n, m) = h.shape();
    let x = d - h * DVector::from_column_slice(k) * 0.5;
    let mut rho = f64::INFINITY;
    for subset in 0u32..1 << m {
        if subset.count_ones() as usize != n - 1 {
            continue;
        }
        let mut gram = DMatrix::<f64>::zeros(n, n);
        for j in (0..m).filter(|j| subset & (1 << j) != 0) {
            gram += h.column(j) * h.column(j).transpose();
        }
        let eig = gram.symmetric_eigen();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&p, &q| eig.eigenvalues[p].total_cmp(&eig.eigenvalues[q]));
        if n > 1 && eig.eigenvalues[order[1]] < 1e-9 {
            continue;
        }
        let xi = eig.eigenvectors.column(order[0]);
        let half_width: f64 = (0..m).map(|j| (xi.dot(&h.column(j)) * k[j]).abs()).sum::<f64>() / 2.0;
        rho = rho.min(half_width - xi.dot(&x).abs());
    }
    rho
}

/// ρ inside Ω from the support function alone, no facets: ρ = min over unit ξ of
/// Σ_j |ξᵀh_j| K_j/2 − ξᵀ(d − u_c). Random directions (a fixed xorshift stream), then a
/// random search with a shrinking step from each of the 64 best (the gap has a local
/// minimum at every facet normal). Never below the true ρ.
fn sampled_rho(h: &DMatrix<f64>, k: &[f64], d: &DVector<f64>) -> f64 {
    let (n, m) = h.shape();
    let x = d - h * DVector::from_column_slice(k) * 0.5;
    let value = |xi: &DVector<f64>| {
        let xi = xi.normalize();
        (0..m).map(|j| (xi.dot(&h.column(j)) * k[j]).abs()).sum::<f64>() / 2.0 - xi.dot(&x)
    };
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let mut starts: Vec<(f64, DVector<f64>)> = (0..20_000)
        .map(|_| {
            let xi = DVector::from_fn(n, |_, _| uniform()).normalize();
            (value(&xi), xi)
        })
        .collect();
    starts.sort_by(|p, q| p.0.total_cmp(&q.0));
    let mut rho = f64::INFINITY;
    for (mut best_v, mut best) in starts.into_iter().take(64) {
        let mut step = 0.1;
        while step > 1e-10 {
            let mut improved = false;
            for _ in 0..100 {
                let xi = &best + DVector::from_fn(n, |_, _| uniform() * step);
                let v = value(&xi);
                if v < best_v {
                    (best, best_v, improved) = (xi.normalize(), v, true);
                }
            }
            if !improved {
                step /= 2.0;
            }
        }
        rho = rho.min(best_v);
    }
    rho
}

/// ρ at hover of both Du-2015 hexacopters, healthy and for every single rotor failure (Ω
/// built with the failure known), all three models. Reference numbers:
/// - M1 after a single failure: Du, Quan, Yang, Cai, JGCD 38(5) 2015, as quoted in the
///   guide (bench-rig/doc/computation.md, "bench acai"): PNPNPN any rotor 0.0000 (on the
///   boundary); PPNNPN rotor 1 or 4: 0.7221, 2 or 3: 0.4510, 5 or 6: −0.2133 (exact distance
///   0.2133).
/// - Healthy hover, and M2/M3 after a failure: computed here by `reference_rho` and
///   `sampled_rho`, which share no code with the library; the healthy M3 value is also the
///   closed form √3 r K of the regular hexagon Ω₃ (three pairs of opposite generators
///   r K (−sin φ, cos φ), so its inradius is r K (cos 30° + cos 30°) = √3 r K).
///
/// Exterior values are checked against clarabel's exact distance.
#[test]
fn du2015_hexacopters_at_hover() {
    let r_k = 0.275 * 6.125;
    // [healthy, rotor 1, …, rotor 6] per model.
    let cases: [(&str, [[f64; 7]; 3]); 2] = [
        (
            "hexa-du2015-pnpnpn.toml",
            [
                [1.4861, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                [2.8835, 1.2882, 1.2882, 1.2882, 1.2882, 1.2882, 1.2882],
                [2.9174, 1.4587, 1.4587, 1.4587, 1.4587, 1.4587, 1.4587],
            ],
        ),
        (
            "hexa-du2015-ppnnpn.toml",
            [
                [1.1295, 0.7221, 0.4510, 0.4510, 0.7221, -0.2133, -0.2133],
                [2.8835, 1.2882, 1.2882, 1.2882, 1.2882, 1.2882, 1.2882],
                [2.9174, 1.4587, 1.4587, 1.4587, 1.4587, 1.4587, 1.4587],
            ],
        ),
    ];
    assert!((3f64.sqrt() * r_k - 2.9174).abs() < 1e-4, "hexagon inradius √3 r K = {}", 3f64.sqrt() * r_k);
    for (name, expect) in cases {
        let a = airframe(name);
        let hover = Vector4::from(a.hover_disturbance());
        for (case, failed) in [None, Some(0), Some(1), Some(2), Some(3), Some(4), Some(5)].into_iter().enumerate() {
            let mut eta = HEALTHY;
            if let Some(i) = failed {
                eta[i] = 0.0;
            }
            let auth = Authority::new(&a, &eta).expect("authority");
            for model in Model::ALL {
                let at = format!("{name}, rotor {failed:?} failed (0-based), {model}");
                let want = expect[model.index()][case];
                let rho = auth.evaluate(model, &hover, 0.4).rho;
                assert!((rho - want).abs() < 1e-4, "{at}: ρ = {rho}, want {want}");
                let (h, k) = model_columns(&a, model, failed);
                let d = model_entries(&hover, model);
                let reference = reference_rho(&h, &k, &d);
                assert!((rho - reference).abs() < 1e-9, "{at}: ρ = {rho}, independent facets {reference}");
                let exact = auth.exterior_distance(model, &hover).expect("qp");
                if want == 0.0 {
                    // On the boundary: exactly 0, or Theorem 1's sign test flips on rounding.
                    assert_eq!(rho, 0.0, "{at}");
                    assert!(exact < 1e-6, "{at}: on ∂Ω but {exact} away");
                } else if want > 0.0 {
                    assert!(exact < 1e-6, "{at}: inside but {exact} away");
                    let sampled = sampled_rho(&h, &k, &d);
                    assert!(sampled >= rho - 1e-9 && sampled - rho < 1e-4, "{at}: ρ = {rho}, sampled {sampled}");
                } else {
                    // Outside: the facet value bounds the distance, here it is the distance.
                    assert!((exact - 0.2133).abs() < 1e-4, "{at}: exact distance {exact}");
                    assert!(-rho <= exact + 1e-9 && (exact + rho).abs() < 1e-6, "{at}: ρ = {rho}, exact {exact}");
                }
            }
        }
    }
}

/// The seed's d0 ≈ [21, −1.4, 0.9, 0.6] (§5.1.2, Fig. 8a): the lumped disturbance of the
/// PNPNPN hexacopter once rotor 2 has failed (configs/scenarios/hexa-rotor2-fail.toml). As in
/// the seed, the monitor's Ω is the nominal one: the fault is unknown to it and shows up in
/// d, restricted to each model's rows (DESIGN §2). Reference numbers:
/// - ρ from `reference_rho`, confirmed by `sampled_rho` (neither shares code with the
///   library); ρ_max = ρ(u_c) the same way; σ = ρ/ρ_max; s with the airframe's
///   σ_th = [0.8, 0.4, 0.4] and with the seed's σ1,th = σ2,th = 0.4 (eq. 16).
/// - The seed's claims after the failure: s1 < 0 and s2 > 0 (Fig. 6b).
/// - d0 derived by hand: rotor 2 commanded at K = 6.125 N but delivering nothing gives
///   d = m g e₁ + K b₂ = [21.168, −1.4587, 0.8422, −0.6125] (b₂ = [1, −r sin 60°, r cos 60°,
///   −k_mu], rotor 2 spins cw here; the seed's +0.6 is the other spin sign). Its M3 part is
///   r K along a generator of the hexagon Ω₃, so ρ3 = √3 r K − (√3/2) r K = (√3/2) r K and
///   σ3 = 1/2 exactly.
#[test]
fn seed_d0_after_rotor2_failure() {
    let a = airframe("hexa-du2015-pnpnpn.toml");
    assert_eq!(a.sigma_th, [0.8, 0.4, 0.4]);
    let auth = Authority::new(&a, &HEALTHY).expect("nominal Ω");
    let d0 = Vector4::new(21.0, -1.4, 0.9, 0.6);
    // Per model: ρ, ρ_max, σ, s at the airframe's σ_th, s at the seed's 0.4.
    let expect = [
        (Model::M1, 0.4715, 1.4861, 0.3173, -2.4137, -0.1379),
        (Model::M2, 1.3328, 2.9174, 0.4569, 0.0948, 0.0948),
        (Model::M3, 1.4380, 2.9174, 0.4929, 0.1548, 0.1548),
    ];
    for (model, rho, rho_max, sigma, s, s_seed) in expect {
        let got = auth.evaluate(model, &d0, a.sigma_th[model.index()]);
        let (h, k) = model_columns(&a, model, None);
        let d = model_entries(&d0, model);
        let reference = reference_rho(&h, &k, &d);
        let reference_max = reference_rho(&h, &k, &(&h * DVector::from_column_slice(&k) * 0.5));
        let sampled = sampled_rho(&h, &k, &d);
        assert!(
            (got.rho - reference).abs() < 1e-9 && (sampled - reference).abs() < 1e-4,
            "{model}: {got:?}, independent {reference}, sampled {sampled}"
        );
        assert!((got.rho_max - reference_max).abs() < 1e-9, "{model}: {got:?} vs ρ(u_c) = {reference_max}");
        assert!((got.sigma - reference / reference_max).abs() < 1e-12, "{model}: {got:?}");
        assert!(auth.exterior_distance(model, &d0).expect("qp") < 1e-6, "{model}: d0 is inside Ω");
        assert!((got.rho - rho).abs() < 1e-4 && (got.rho_max - rho_max).abs() < 1e-4, "{model}: {got:?}");
        assert!((got.sigma - sigma).abs() < 1e-4 && (got.s - s).abs() < 1e-4, "{model}: {got:?}");
        let at_seed_th = safety_measure(got.sigma, 0.4);
        assert!((at_seed_th - s_seed).abs() < 1e-4, "{model}: s = {at_seed_th} at σ_th = 0.4");
    }
    let [s1, s2, _] = auth.evaluate_all(&d0, &a.sigma_th).map(|m| m.s);
    assert!(s1 < 0.0 && s2 > 0.0, "seed Fig. 6b: s1 = {s1}, s2 = {s2}");

    let r_k = 0.275 * 6.125;
    let derived = Vector4::from(a.hover_disturbance()) + a.effectiveness().column(1) * 6.125;
    let by_hand = Vector4::new(15.043 + 6.125, -r_k * 60f64.to_radians().sin(), r_k * 0.5, -0.6125);
    assert!((derived - by_hand).norm() < 1e-9, "{derived}");
    assert!((derived - d0).iter().all(|e| e.abs() < 0.2) || (derived[3] + d0[3]).abs() < 0.02, "{derived}");
    let [m1, m2, m3] = auth.evaluate_all(&derived, &a.sigma_th);
    // On ∂Ω: the lost rotor's full thrust is exactly what M1 cannot make up.
    assert_eq!(m1.rho, 0.0);
    assert!(
        reference_rho(&model_columns(&a, Model::M1, None).0, &[6.125; 6], &model_entries(&derived, Model::M1)).abs()
            < 1e-9
    );
    assert!((m2.rho - 1.2882).abs() < 1e-4 && m2.s > 0.0, "{m2:?}");
    assert!((m3.rho - 3f64.sqrt() / 2.0 * r_k).abs() < 1e-9 && (m3.sigma - 0.5).abs() < 1e-12, "{m3:?}");
}

/// A "+" quad with arm r and maximum thrust K: rotors at 0°, 90°, 180°, 270°, spins
/// alternating, k_mu = 0.05.
fn plus_quad(r: f64, k: f64) -> (SMatrix<f64, 4, MAX_ROTORS>, [f64; MAX_ROTORS]) {
    let mut b = SMatrix::<f64, 4, MAX_ROTORS>::zeros();
    for (j, phi) in [0.0f64, 90.0, 180.0, 270.0].iter().enumerate() {
        let p = phi.to_radians();
        b.set_column(j, &Vector4::new(1.0, -r * p.sin(), r * p.cos(), if j % 2 == 0 { 0.05 } else { -0.05 }));
    }
    let mut kk = [0.0; MAX_ROTORS];
    kk[..4].fill(k);
    (b, kk)
}

/// s = (σ − σ_th)/(1 − σ_th) (seed eq. 14) at interior σ, and σ = ρ(d)/ρ(u_c) (eq. 9–10)
/// with numbers by hand. On a "+" quad with r = 0.2 m, K = 5 N, M3's Ω is the square
/// [−rK, rK]² = [−1, 1]², so ρ(d) = 1 − max(|d_x|, |d_y|): d = (0.3, −0.1) gives ρ = 0.7,
/// ρ_max = ρ(0) = 1, σ = 0.7, and at σ_th = 0.4, s = 0.3/0.6 = 0.5.
#[test]
fn safety_measure_at_interior_sigma() {
    assert!((safety_measure(0.7, 0.4) - 0.5).abs() < 1e-12);
    assert!((safety_measure(0.55, 0.4) - 0.25).abs() < 1e-12);
    assert!((safety_measure(0.4, 0.4)).abs() < 1e-15);
    assert!((safety_measure(0.3, 0.4) + 1.0 / 6.0).abs() < 1e-12);
    // σ_th = 0.3993 (seed §5.2): σ = 0.5 gives 0.1007/0.6007.
    assert!((safety_measure(0.5, 0.3993) - 0.1007 / 0.6007).abs() < 1e-12);

    let (b, k) = plus_quad(0.2, 5.0);
    let auth = Authority::from_matrix(&b, &k, &HEALTHY, 4).expect("authority");
    let m3 = auth.evaluate(Model::M3, &Vector4::new(10.0, 0.3, -0.1, 0.0), 0.4);
    assert!((m3.rho - 0.7).abs() < 1e-12, "{m3:?}");
    assert!((m3.rho_max - 1.0).abs() < 1e-12, "{m3:?}");
    assert!((m3.sigma - 0.7).abs() < 1e-12, "{m3:?}");
    assert!((m3.s - 0.5).abs() < 1e-12, "{m3:?}");
    // The same point at σ_th = 0.6: (0.7 − 0.6)/0.4 = 0.25.
    assert!((auth.evaluate(Model::M3, &Vector4::new(10.0, 0.3, -0.1, 0.0), 0.6).s - 0.25).abs() < 1e-12);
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

/// The Qball-like quad's largest payload, derived by hand from
/// configs/airframes/qball-x4-like.toml (m = 1.4 kg, g = 9.81, r = 0.2 m, K = 4.676 N,
/// "+" layout) at the seed's σ_th = 0.3993 (§5.2). The "+" quad's B_f is square with
/// orthogonal rows, so Ω = {B f : f ∈ [0, K]⁴} is a parallelepiped whose facet pairs are
/// f_i ∈ {0, K} (f = B⁻¹u), at distance min(f_i, K − f_i)/‖row i of B⁻¹‖; all rows of B⁻¹
/// have the same norm, so σ1 = min_i min(f_i, K − f_i)/(K/2).
/// - At the CoG f_i = (m + Δm) g/4 > K/2, so σ1 = 2 (1 − (m + Δm) g/(4K)); unloaded 0.5314.
///   σ1 = σ_th at Δm = 4K (1 − σ_th/2)/g − m = 0.12597 kg.
/// - At 0.1 m forward the weight needs τy = r_x Δm g, carried by the front rotor
///   (b₁ = [1, 0, r, k_mu]): f₁ = (m + Δm) g/4 + τy/(2r), and σ1 = 2 (K − f₁)/K = σ_th at
///   Δm = (K (1 − σ_th/2) − m g/4)/(g/4 + r_x g/(2r)) = 0.06298 kg.
///
/// Cross-check of the calibration only: K was chosen (file comment) so that the first is the
/// seed's measured m_max = 126 g.
#[test]
fn qball_max_payload_by_hand() {
    let a = airframe("qball-x4-like.toml");
    let (m, g, th) = (a.mass_kg, a.gravity_mps2, a.sigma_th[0]);
    let (r, k) = (a.rotors[0].arm_m, a.rotors[0].max_thrust_n);
    assert_eq!((m, g, r, k, th), (1.4, 9.81, 0.2, 4.676, 0.3993), "the numbers this derivation reads");
    assert!(a.rotors.iter().all(|x| x.arm_m == r && x.max_thrust_n == k));
    assert_eq!(a.rotors.iter().map(|x| x.angle_deg).collect::<Vec<_>>(), [0.0, 90.0, 180.0, 270.0]);

    let auth = Authority::new(&a, &HEALTHY).expect("authority");
    let unloaded = auth.m1.degree_of_controllability(&Vector4::new(m * g, 0.0, 0.0, 0.0));
    assert!((unloaded - 2.0 * (1.0 - m * g / (4.0 * k))).abs() < 1e-12 && (unloaded - 0.5314).abs() < 1e-4);

    let at_cog = 4.0 * k * (1.0 - th / 2.0) / g - m;
    assert!((at_cog - 0.12597).abs() < 1e-5, "{at_cog}");
    let got = monitor::authority::max_payload_kg(&a, [0.0; 3], th).expect("ok").expect("some");
    // The bisection stops within 0.1 g.
    assert!((got - at_cog).abs() <= 1e-4, "bisection {got} vs by hand {at_cog}");

    let rx = 0.1;
    let forward = (k * (1.0 - th / 2.0) - m * g / 4.0) / (g / 4.0 + rx * g / (2.0 * r));
    assert!((forward - 0.06298).abs() < 1e-5, "{forward}");
    let got_fwd = monitor::authority::max_payload_kg(&a, [rx, 0.0, 0.0], th).expect("ok").expect("some");
    assert!((got_fwd - forward).abs() <= 1e-4, "bisection {got_fwd} vs by hand {forward}");
    // Exactly at the hand-derived payloads the library's σ1 is σ_th.
    let sigma_fwd = auth.m1.degree_of_controllability(&Vector4::new((m + forward) * g, 0.0, rx * forward * g, 0.0));
    assert!((sigma_fwd - th).abs() < 1e-9, "{sigma_fwd}");

    // The calibration: the seed's m_max = 126 g at the CoG.
    assert!((got - 0.126).abs() < 0.001, "{got}");
}
