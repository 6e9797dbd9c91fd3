//! Instruction counts (gungraun under callgrind) for one plant step (RK4 + controller +
//! pseudo-inverse allocation). Hard limit from `configs/budgets.toml` (`[instructions]`).

use std::hint::black_box;
use std::path::Path;

use gungraun::{Callgrind, EventKind, LibraryBenchmarkConfig, library_benchmark, library_benchmark_group, main};
use hil_harness::Scenario;
use sim_plant::{PlantLoop, PlantOutput};

fn limit(name: &str) -> LibraryBenchmarkConfig {
    let text = include_str!("../../configs/budgets.toml");
    let v: toml::Table = toml::from_str(text).expect("budgets.toml");
    let n =
        v["instructions"][name].as_integer().unwrap_or_else(|| panic!("budgets.toml: [instructions] {name} missing"));
    LibraryBenchmarkConfig::default().tool(Callgrind::default().hard_limits([(EventKind::Ir, n as u64)])).clone()
}

fn setup_plant() -> PlantLoop {
    let s = Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/hexa-rotor2-fail.toml"))
        .expect("scenario");
    let mut p = PlantLoop::new(&s).expect("plant");
    // Warm past the first cycle so the measured one is a steady-state cycle.
    p.cycle(0, &[], None);
    p
}

#[library_benchmark(config = limit("plant_step"))]
#[bench::pinv(setup_plant())]
fn plant_step(mut p: PlantLoop) -> PlantOutput {
    black_box(p.cycle(black_box(1), &[], None))
}

library_benchmark_group!(name = per_cycle, benchmarks = [plant_step]);
main!(library_benchmark_groups = per_cycle);
