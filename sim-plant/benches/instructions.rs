//! Instruction counts (gungraun under callgrind) for one plant step (RK4 + controller +
//! pseudo-inverse allocation). Hard limit from `configs/budgets.toml` (`[instructions]`).

use std::hint::black_box;
use std::path::Path;

use gungraun::{Callgrind, EventKind, LibraryBenchmarkConfig, library_benchmark, library_benchmark_group, main};
use hil_harness::Scenario;
use hil_harness::config::budgets::Budgets;
use sim_plant::{PlantLoop, PlantOutput};

fn limit(name: &str) -> LibraryBenchmarkConfig {
    let text = include_str!("../../configs/budgets.toml");
    let n = Budgets::parse(Path::new("configs/budgets.toml"), text).and_then(|b| b.instruction_limit(name));
    let n = n.unwrap_or_else(|e| panic!("{e}"));
    LibraryBenchmarkConfig::default().tool(Callgrind::default().hard_limits([(EventKind::Ir, n)])).clone()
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
