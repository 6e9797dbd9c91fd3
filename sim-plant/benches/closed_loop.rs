//! `plant_step` (RK4 + controller + allocation) and `closed_loop_cycle` (plant, controller,
//! observer and monitor) for the hexacopter, after its rotor failure so the degraded path runs.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use hil_harness::Scenario;
use hil_harness::config::scenario::Allocation;
use sim_plant::{ClosedLoop, PlantLoop};

fn scenario(alloc: Allocation) -> Scenario {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/hexa-rotor2-fail.toml");
    let mut s = Scenario::load(&p).expect("scenario");
    s.controller.allocation = alloc;
    s
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("plant_step");
    for (name, alloc) in [("pinv", Allocation::Pinv), ("qp", Allocation::Qp)] {
        let s = scenario(alloc);
        let mut plant = PlantLoop::new(&s).expect("plant");
        let mut k = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                k += 1;
                black_box(plant.cycle(k, &[], None))
            })
        });
    }
    g.finish();

    let s = scenario(Allocation::Pinv);
    let mut sim = ClosedLoop::new(&s).expect("sim");
    // Run past the failure at 5 s so the cycle measured is the degraded M2 one.
    for _ in 0..6000 {
        sim.step();
    }
    c.bench_function("closed_loop_cycle", |b| b.iter(|| black_box(sim.step())));
}

criterion_group!(benches, bench);
criterion_main!(benches);
