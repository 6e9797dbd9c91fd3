//! Threshold determination (Algorithm 1): grid, binning, stopping rule, determinism and the
//! disturbance mapping.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use hil_harness::{Airframe, MAX_ROTORS};
use monitor::{Authority, Mode, Model};
use nalgebra::Vector4;
use sim_plant::PlantLoop;
use sim_plant::algorithm1::{
    BinTally, DECIDE_BLOCK, Grid, Outcome, PlantModel, StabilityCriterion, ThresholdError, ThresholdRun,
    ThresholdSetup, Walk, algorithm1, bin_of, bounding_box, default_base, disturbance_fault, run_algorithm1,
    run_threshold, sigmas, threshold_from_bins,
};

fn airframe(name: &str) -> Airframe {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/airframes").join(name);
    Airframe::load(&p).expect("airframe")
}

fn setup(a: &Airframe, model: Model, plant: PlantModel, criterion: StabilityCriterion) -> ThresholdSetup {
    ThresholdSetup::new(default_base(a.clone(), "test.toml".into(), 250), model, plant, criterion).expect("setup")
}

fn run(a: &Airframe, model: Model, nd: usize, criterion: StabilityCriterion) -> ThresholdRun {
    let s = setup(a, model, PlantModel::Nonlinear, criterion);
    let grid = Grid::new(model, nd, bounding_box(a, model)).expect("grid");
    run_threshold(&s, &grid, 0.1, &|_| {}, &AtomicBool::new(false)).expect("run")
}

/// Bin of σ for Δσ = 0.1 in integer arithmetic on σ in units of 1e-9 (on an edge: the bin
/// above it; σ = 1 in the top bin [0.9, 1]), written independently of `algorithm1::bin_of`.
fn reference_bin(sigma: f64) -> usize {
    let s = (sigma * 1e9).round() as i64;
    let below_one = 1_000_000_000 - s;
    ((below_one + 99_999_999).div_euclid(100_000_000) - 1).clamp(0, 9) as usize
}

#[test]
fn small_grid_bin_totals_match_sigma_computed_independently() {
    let a = airframe("hexa-du2015-pnpnpn.toml");
    let auth = Authority::new(&a, &[1.0; MAX_ROTORS]).expect("authority");
    let criterion = StabilityCriterion { horizon_s: 2.0, ..Default::default() };
    for model in Model::ALL {
        let nd = 5;
        let r = run(&a, model, nd, criterion);
        let bbox = bounding_box(&a, model);
        let axes = bbox.len();
        let mut totals = [0u64; 10];
        let mut zero = 0u64;
        for index in 0..nd.pow(axes as u32) {
            // Decode the index on its own: first axis slowest.
            let mut p = Vec::new();
            let mut rest = index;
            for axis in (0..axes).rev() {
                let j = rest % nd;
                rest /= nd;
                let (lo, hi) = bbox[axis];
                p.push(lo + (hi - lo) * j as f64 / (nd - 1) as f64);
            }
            p.reverse();
            let sigma = match model {
                Model::M1 => auth.m1.degree_of_controllability(&nalgebra::Vector4::new(p[0], p[1], p[2], p[3])),
                Model::M2 => auth.m2.degree_of_controllability(&nalgebra::Vector3::new(p[0], p[1], p[2])),
                Model::M3 => auth.m3.degree_of_controllability(&nalgebra::Vector2::new(p[0], p[1])),
            };
            totals[reference_bin(sigma)] += 1;
            zero += u64::from(sigma <= 0.0);
        }
        let got: Vec<u64> = r.bins.iter().map(|b| b.total).collect();
        assert_eq!(got, totals.to_vec(), "{model}");
        assert_eq!(r.bins[9].sigma_zero, zero, "{model}: σ = 0 points sit in the lowest bin");
        assert!(zero > 0 && r.simulated == r.points.len() as u64 - zero, "{model}: only σ > 0 is simulated");
        assert!(r.bins[9].stable <= r.bins[9].total - zero, "{model}: σ = 0 counts unstable");
    }
}

#[test]
fn sigma_on_a_bin_edge_goes_to_the_bin_it_bounds_from_below() {
    // Edge e_k = 1 − kΔσ is the lower edge of table bin k − 1.
    for k in 1..=10 {
        let edge = 1.0 - k as f64 / 10.0;
        assert_eq!(bin_of(edge, 0.1), k - 1, "σ = {edge}");
        assert_eq!(bin_of(edge - 1e-12, 0.1), k - 1, "σ = {edge} − 1e-12");
        if k < 10 {
            assert_eq!(bin_of(edge - 1e-6, 0.1), k, "σ = {edge} − 1e-6");
        }
        assert_eq!(bin_of(edge, 0.1), reference_bin(edge));
    }
    // σ = 1 closes the top bin.
    assert_eq!(bin_of(1.0, 0.1), 0);
    assert_eq!(bin_of(1.0 - 1e-6, 0.1), 0);
    assert_eq!(reference_bin(1.0), 0);
}

fn tally(lo: f64, hi: f64, total: u64, stable: u64) -> BinTally {
    BinTally { lo, hi, total, stable, decided: total, sigma_zero: 0 }
}

#[test]
fn algorithm1_stopping_rule_on_synthetic_data() {
    // Table 2 of the seed, [0.9, 1] down to [0, 0.1): first unstable point in [0.3, 0.4) →
    // σ_th = 0.4.
    let table2 = [
        (12, 12),
        (90, 90),
        (242, 242),
        (478, 478),
        (843, 843),
        (1329, 1329),
        (1865, 1848),
        (2705, 2380),
        (3190, 2245),
        (183_727, 1544),
    ];
    let bins: Vec<BinTally> = table2
        .iter()
        .enumerate()
        .map(|(i, &(t, s))| tally(0.9 - i as f64 / 10.0, 1.0 - i as f64 / 10.0, t, s))
        .collect();
    assert_eq!(threshold_from_bins(&bins, 0.1), Some(0.4));

    // On (σ, stable) data.
    let data = |unstable_below: f64| {
        (0..=100).map(move |i| {
            let sigma = i as f64 / 100.0;
            (sigma, sigma >= unstable_below)
        })
    };
    assert_eq!(algorithm1(data(0.4), 0.1).1, 0.4);
    assert_eq!(algorithm1(data(0.35), 0.1).1, 0.4, "one unstable point fails its whole bin");
    assert_eq!(algorithm1(data(0.0), 0.1).1, 0.0, "all stable: k reaches 11, σ_th = 1 − 10Δσ");
    assert_eq!(algorithm1(data(0.95), 0.1).1, 1.0, "the top bin [0.9, 1] fails");
    assert_eq!(algorithm1([(1.0, false), (0.5, true)], 0.1).1, 1.0, "σ = 1 is in the top bin: it fails");
    // Empty bins are passed (every point of an empty Ξ_k is stable).
    assert_eq!(algorithm1([(1.0, true), (0.45, true), (0.15, false)], 0.1).1, 0.2);
    // A Δσ that does not divide 1: bins [0.7,1], [0.4,0.7), [0.1,0.4); σ < 0.1 is never checked.
    assert_eq!(algorithm1(data(0.05), 0.3).1, 0.1);
    assert_eq!(algorithm1(data(0.3), 0.3).1, 0.4);
    assert_eq!(algorithm1(data(0.3), 0.25).1, 0.5);
    // Interrupted: an undecided bin above the first failure leaves σ_th open.
    let mut open = bins.clone();
    open[2].decided -= 1;
    open[2].stable -= 1;
    assert_eq!(threshold_from_bins(&open, 0.1), None);
    let mut failed_first = bins;
    failed_first[1].stable -= 1;
    failed_first[2].decided = 0;
    failed_first[2].stable = 0;
    assert_eq!(threshold_from_bins(&failed_first, 0.1), Some(0.9), "a failure above the gap decides");
}

#[test]
fn the_result_is_the_same_for_any_thread_count() {
    let a = airframe("hexa-du2015-pnpnpn.toml");
    let criterion = StabilityCriterion { horizon_s: 4.0, ..Default::default() };
    let s = setup(&a, Model::M1, PlantModel::Nonlinear, criterion);
    let grid = Grid::new(Model::M1, 5, bounding_box(&a, Model::M1)).expect("grid");
    let with = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        pool.install(|| run_threshold(&s, &grid, 0.1, &|_| {}, &AtomicBool::new(false)).expect("run"))
    };
    let one = with(1);
    for n in [2, 3] {
        let other = with(n);
        assert_eq!(one.bins, other.bins, "{n} threads");
        assert_eq!(one.sigma_th, other.sigma_th);
        for (p, q) in one.points.iter().zip(&other.points) {
            assert_eq!(p.sigma.to_bits(), q.sigma.to_bits());
            assert_eq!((p.bin, p.outcome, p.cycles), (q.bin, q.outcome, q.cycles));
        }
    }
}

#[test]
fn trimmed_thrusts_reproduce_the_lumped_disturbance() {
    let a = airframe("hexa-du2015-pnpnpn.toml");
    let grid = Grid::new(Model::M1, 21, bounding_box(&a, Model::M1)).expect("grid");
    // Grid point (thrust 16.54, τx 0.29, τy −0.34, τz 0.37): inside Ω, away from its boundary.
    let index = ((9 * 21 + 11) * 21 + 9) * 21 + 12;
    let d = grid.disturbance(index, &a);
    assert!((d[0] - 16.5375).abs() < 1e-9 && d[1] > 0.0 && d[2] < 0.0 && (d[3] - 0.3675).abs() < 1e-9, "{d}");
    let mut base = default_base(a.clone(), "test.toml".into(), 250);
    base.controller.switching = true;
    let mut plant = PlantLoop::new(&base).expect("plant");
    let fault = disturbance_fault(&d, &a);
    let mut last = None;
    for k in 0..250 * 25 {
        let faults = if k == 0 { std::slice::from_ref(&fault) } else { &[] };
        last = Some(plant.cycle(k, faults, Some(Mode::M1)));
    }
    let out = last.expect("ran");
    let u = a.effectiveness() * out.thrust;
    for i in 0..4 {
        assert!((u[i] - d[i]).abs() < 1e-3 * (1.0 + d[i].abs()), "B_f f = {u} vs d = {d}");
    }
    assert!((-out.position_ned[2] - 1.0).abs() < 0.01 && out.tilt_deg() < 0.1, "{out:?}");
    // And the threshold run calls this point stable.
    let s = setup(&a, Model::M1, PlantModel::Nonlinear, StabilityCriterion::default());
    assert_eq!(s.simulate(&d).expect("sim").0, Outcome::Stable);
}

#[test]
fn hover_points_are_stable_in_every_mode_and_on_both_plants() {
    let a = airframe("hexa-du2015-pnpnpn.toml");
    let hover = Vector4::new(a.weight_n(), 0.0, 0.0, 0.0);
    for model in Model::ALL {
        for plant in [PlantModel::Nonlinear, PlantModel::Linear] {
            let s = setup(&a, model, plant, StabilityCriterion::default());
            assert_eq!(s.simulate(&hover).expect("sim").0, Outcome::Stable, "{model} {plant:?}");
        }
    }
    // A thrust deficit of half the weight: the vehicle drops to the ground.
    let s = setup(&a, Model::M1, PlantModel::Nonlinear, StabilityCriterion::default());
    let heavy = Vector4::new(2.0 * a.weight_n(), 0.0, 0.0, 0.0);
    assert!(matches!(s.simulate(&heavy).expect("sim").0, Outcome::Unstable(_)));
}

#[test]
fn early_exit_does_not_change_any_verdict() {
    let a = airframe("qball-x4-like.toml");
    let early = run(&a, Model::M1, 5, StabilityCriterion::default());
    let full = run(&a, Model::M1, 5, StabilityCriterion { early_exit: false, ..Default::default() });
    for (p, q) in early.points.iter().zip(&full.points) {
        assert_eq!(p.outcome == Outcome::Stable, q.outcome == Outcome::Stable);
    }
    assert_eq!(early.sigma_th, full.sigma_th);
    assert!(early.cycles() < full.cycles());
}

#[test]
fn bad_grids_and_settings_are_errors_naming_the_field() {
    let a = airframe("hexa-du2015-pnpnpn.toml");
    let bbox = bounding_box(&a, Model::M1);
    // The message starts with the field and names no CLI flag.
    let names = |e: &ThresholdError, field: &str| {
        assert_eq!(e.field(), Some(field), "{e}");
        let text = e.to_string();
        assert!(text.starts_with(field) && !text.contains("--"), "{text}");
        assert_eq!(e.describe("--flag"), format!("--flag{}", &text[field.len()..]));
    };
    let e = Grid::new(Model::M1, 1, bbox.clone()).expect_err("nd = 1");
    assert!(matches!(e, ThresholdError::Nd(1)), "{e}");
    names(&e, "nd");
    let e = Grid::new(Model::M2, 5, bbox.clone()).expect_err("4 ranges for M2");
    assert!(e.to_string().contains("3 axes"), "{e}");
    names(&e, "bounds");
    let e = Grid::new(Model::M3, 5, vec![(1.0, 0.0), (0.0, 1.0)]).expect_err("inverted");
    assert!(e.to_string().contains("axis 1"), "{e}");
    names(&e, "bounds");
    let e = Grid::new(Model::M3, 5, vec![(f64::NAN, 0.0), (0.0, 1.0)]).expect_err("NaN");
    names(&e, "bounds");
    let e = Grid::new(Model::M1, 100, bbox.clone()).expect_err("10^8 points");
    assert!(e.to_string().starts_with("nd 100"), "{e}");
    names(&e, "nd");
    let s = setup(&a, Model::M1, PlantModel::Nonlinear, StabilityCriterion::default());
    let grid = Grid::new(Model::M1, 3, bbox).expect("grid");
    for ds in [0.0, -0.1, 1.5, f64::NAN] {
        let e = run_threshold(&s, &grid, ds, &|_| {}, &AtomicBool::new(false)).expect_err("Δσ");
        names(&e, "dsigma");
    }
    let m2 = Grid::new(Model::M2, 3, bounding_box(&a, Model::M2)).expect("grid");
    let e = run_threshold(&s, &m2, 0.1, &|_| {}, &AtomicBool::new(false)).expect_err("M2 grid, M1 setup");
    names(&e, "model");
    for h in [0.0, -1.0, f64::INFINITY] {
        let c = StabilityCriterion { horizon_s: h, ..Default::default() };
        let e = ThresholdSetup::new(default_base(a.clone(), "t".into(), 250), Model::M1, PlantModel::Nonlinear, c)
            .expect_err("horizon");
        names(&e, "horizon_s");
    }
    let c = StabilityCriterion::default();
    let e = ThresholdSetup::new(default_base(a.clone(), "t".into(), 100), Model::M1, PlantModel::Nonlinear, c)
        .expect_err("rate");
    names(&e, "rate_hz");
}

#[test]
fn a_cancelled_run_returns_a_partial_table() {
    let a = airframe("hexa-du2015-pnpnpn.toml");
    let s = setup(&a, Model::M1, PlantModel::Nonlinear, StabilityCriterion::default());
    let grid = Grid::new(Model::M1, 5, bounding_box(&a, Model::M1)).expect("grid");
    let r = run_threshold(&s, &grid, 0.1, &|_| {}, &AtomicBool::new(true)).expect("run");
    assert!(r.interrupted && r.simulated == 0 && r.to_simulate > 0);
    assert_eq!(r.bins.iter().map(|b| b.total).sum::<u64>(), 625);
    assert_eq!(r.sigma_th, None);
}

/// The binning against σ written here by hand, not `Authority`. The Qball-like quad
/// (configs/airframes/qball-x4-like.toml) is a "+" quad: the rotors at 90° and 270° give
/// τx = ∓r f, those at 0° and 180° τy = ±r f, so M3's Ω is the square [−rK, rK]² (r = 0.2 m,
/// K = 4.676 N) and σ3 = 1 − max(|τx|, |τy|)/(rK). Its bounding box is that square, so grid
/// point (i, j), i, j ∈ −4..=4 at n_d = 9, has σ = 1 − max(|i|, |j|)/4: the rings of the
/// 9 × 9 grid give 1 point at σ = 1, 8 at 0.75, 16 at 0.5, 24 at 0.25 and 32 at 0. With
/// Δσ = 0.1 and σ on an edge in the bin above it: [0.9, 1] 1, [0.7, 0.8) 8, [0.5, 0.6) 16,
/// [0.2, 0.3) 24, [0, 0.1) 32.
#[test]
fn binning_matches_sigma_by_hand_on_a_plus_quad() {
    let a = airframe("qball-x4-like.toml");
    assert_eq!(a.rotors.iter().map(|r| r.angle_deg).collect::<Vec<_>>(), [0.0, 90.0, 180.0, 270.0]);
    let rk = a.rotors[0].arm_m * a.rotors[0].max_thrust_n;
    assert!(a.rotors.iter().all(|r| r.arm_m * r.max_thrust_n == rk));
    let bbox = bounding_box(&a, Model::M3);
    for &(lo, hi) in &bbox {
        assert!((lo + rk).abs() < 1e-12 && (hi - rk).abs() < 1e-12, "{bbox:?}");
    }
    let nd = 9;
    let grid = Grid::new(Model::M3, nd, bbox).expect("grid");
    let by_hand = |index: usize| {
        let (i, j) = ((index / nd) as f64 - 4.0, (index % nd) as f64 - 4.0);
        1.0 - i.abs().max(j.abs()) / 4.0
    };
    let sigma = sigmas(&grid, &a).expect("σ");
    for (index, s) in sigma.iter().enumerate() {
        assert!((s - by_hand(index)).abs() < 1e-12, "point {index}: σ = {s}, by hand {}", by_hand(index));
    }
    let want = [1, 0, 8, 0, 16, 0, 0, 24, 0, 32];
    let (bins, _) = algorithm1((0..grid.len()).map(|i| (by_hand(i), true)), 0.1);
    assert_eq!(bins.iter().map(|b| b.total).collect::<Vec<_>>(), want, "σ by hand, binned");
    let criterion = StabilityCriterion { horizon_s: 1.0, ..Default::default() };
    let r = run(&a, Model::M3, nd, criterion);
    assert_eq!(r.bins.iter().map(|b| b.total).collect::<Vec<_>>(), want, "the threshold run's table");
    assert_eq!((r.bins[9].sigma_zero, r.simulated), (32, 49));
    for (index, p) in r.points.iter().enumerate() {
        assert_eq!(p.bin as usize, reference_bin(by_hand(index)), "point {index}");
    }
}

/// Deciding σ_th (the walk stops in the first bin with an unstable point) gives the full
/// table's σ_th on every shipped airframe and model, simulates only bins down to it, and
/// those bins' verdicts are the table's.
#[test]
fn deciding_gives_the_tables_threshold_on_every_shipped_airframe() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/airframes");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .expect("airframes")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    names.sort();
    assert!(names.len() >= 5, "{names:?}");
    let mut fewer = 0;
    for name in &names {
        let a = airframe(name);
        for model in [Model::M1, Model::M2, Model::M3] {
            let s = setup(&a, model, PlantModel::Nonlinear, StabilityCriterion::default());
            let grid = Grid::new(model, 9, bounding_box(&a, model)).expect("grid");
            let go = |walk| run_algorithm1(&s, &grid, 0.1, walk, &|_| {}, &AtomicBool::new(false)).expect("run");
            let (table, decide) = (go(Walk::Table), go(Walk::Decide));
            assert_eq!(decide.sigma_th, table.sigma_th, "{name} {model:?}");
            assert!(!decide.interrupted && decide.simulated <= table.simulated, "{name} {model:?}");
            fewer += u64::from(decide.simulated < table.simulated);
            // Every point the decision ran has the table's verdict.
            for (d, t) in decide.points.iter().zip(&table.points) {
                if d.outcome != Outcome::Skipped {
                    assert_eq!(d.outcome, t.outcome, "{name} {model:?}");
                }
            }
            // Bins above the deciding one are whole; it holds at most one block past its
            // first unstable point.
            let k = decide.bins.iter().position(|b| b.stable < b.decided);
            for b in &decide.bins[..k.unwrap_or(decide.bins.len())] {
                assert_eq!(b.decided, b.total, "{name} {model:?}");
            }
            if let Some(k) = k {
                assert!(
                    decide.bins[k].decided <= decide.bins[k].total.min(DECIDE_BLOCK as u64 * 2),
                    "{name} {model:?}"
                );
            }
        }
    }
    assert!(fewer >= 10, "deciding saved work in only {fewer} of {} runs", names.len() * 3);
}
