//! Instruction counts (gungraun under callgrind) for the work of the criterion benches in
//! `closed_loop.rs`: one plant step (RK4 + controller + allocation, pseudo-inverse and QP) and
//! one closed-loop cycle (plant, observer, monitor). Hard limits from `configs/budgets.toml`
//! (`[instructions]`).

use std::hint::black_box;
use std::path::Path;

use gungraun::{Callgrind, EventKind, LibraryBenchmarkConfig, library_benchmark, library_benchmark_group, main};
use hil_harness::Scenario;
use hil_harness::config::budgets;
use hil_harness::config::scenario::Allocation;
use sim_plant::{ClosedLoop, CycleRecord, PlantLoop, PlantOutput};

/// The hard instruction limit of `name` from configs/budgets.toml.
fn limit(name: &str) -> LibraryBenchmarkConfig {
    let text = include_str!("../../configs/budgets.toml");
    let n = budgets::instruction_limit(text, name).unwrap_or_else(|e| panic!("{e}"));
    LibraryBenchmarkConfig::default().tool(Callgrind::default().hard_limits([(EventKind::Ir, n)])).clone()
}

/// The hexacopter scenario the criterion benches run, with `alloc`.
fn scenario(alloc: Allocation) -> Scenario {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios/hexa-rotor2-fail.toml");
    let mut s = Scenario::load(&p).expect("scenario");
    s.controller.allocation = alloc;
    s
}

fn setup_plant(alloc: Allocation) -> PlantLoop {
    let mut p = PlantLoop::new(&scenario(alloc)).expect("plant");
    // Warm past the first cycle so the measured one is a steady-state cycle.
    p.cycle(0, &[], None);
    p
}

#[library_benchmark]
#[bench::pinv(args = (setup_plant(Allocation::Pinv)), config = limit("plant_step/pinv"))]
#[bench::qp(args = (setup_plant(Allocation::Qp)), config = limit("plant_step/qp"))]
fn plant_step(mut p: PlantLoop) -> PlantOutput {
    black_box(p.cycle(black_box(1), &[], None))
}

/// As the criterion bench: past the failure at 5 s, so the cycle is the degraded M2 one.
/// Leaked, so the measured call is `step()` alone, without dropping the loop after it.
fn setup_closed_loop() -> &'static mut ClosedLoop {
    let mut sim = ClosedLoop::new(&scenario(Allocation::Pinv)).expect("sim");
    for _ in 0..6000 {
        sim.step();
    }
    Box::leak(Box::new(sim))
}

#[library_benchmark(config = limit("closed_loop_cycle"))]
#[bench::hexa(setup_closed_loop())]
fn closed_loop_cycle(sim: &'static mut ClosedLoop) -> CycleRecord {
    black_box(sim.step())
}

library_benchmark_group!(name = per_cycle, benchmarks = [plant_step, closed_loop_cycle]);
main!(library_benchmark_groups = per_cycle);
