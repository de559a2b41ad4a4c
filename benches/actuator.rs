//! Cost of the actuator model: one integration step, and one whole valve transition.
//!
//! `cargo bench --bench actuator`; the numbers in BENCHMARKS.md come from this file.

use camless_physics::experiments::{open_loop_catch, Bench, OpenLoopCatchSetup};
use camless_physics::{Actuator, ActuatorParams, ActuatorState, Method, PlantInput};
use criterion::{black_box, criterion_group, criterion_main, Criterion};

/// Mid-flight with both coils carrying current: the general case of the right-hand side.
fn flying() -> Actuator {
    let p = ActuatorParams::default();
    let mut s = ActuatorState::free(1.0e-3, -2.0);
    s.current_upper_a = 0.3;
    s.current_lower_a = 2.0;
    Actuator::new(p, s, Method::default())
}

fn step(c: &mut Criterion) {
    let u = PlantInput {
        voltage_upper_v: -20.0,
        voltage_lower_v: 120.0,
        gas_force_n: 0.0,
        blowdown_tau_s: 0.0,
    };
    let start = flying();
    let mut g = c.benchmark_group("step");
    g.bench_function("rk4_1us", |b| {
        b.iter_batched_ref(
            || start.clone(),
            |a| black_box(a.advance(1e-6, &u)),
            criterion::BatchSize::SmallInput,
        )
    });
    let mut dp = start.clone();
    dp.method = Method::DormandPrince {
        tolerance: 1e-8,
        max_step_s: 1e-6,
    };
    g.bench_function("dopri5_1us", |b| {
        b.iter_batched_ref(
            || dp.clone(),
            |a| black_box(a.advance(1e-6, &u)),
            criterion::BatchSize::SmallInput,
        )
    });
    g.finish();
}

/// Reverse-pulse release, free flight and open-loop catch with holding: about 4 ms of motion and
/// 8 ms simulated in all, commanded every 10 us.
fn transition(c: &mut Criterion) {
    let p = ActuatorParams::default();
    let setup = OpenLoopCatchSetup {
        tau1_s: 1.5e-3,
        ..OpenLoopCatchSetup::default()
    };
    let mut g = c.benchmark_group("transition");
    g.sample_size(20);
    let rk4 = Bench::new(p);
    g.bench_function("open_loop_catch_rk4_1us", |b| {
        b.iter(|| black_box(open_loop_catch(&rk4, &setup).contact_velocity_mps))
    });
    let mut dp = Bench::new(p);
    dp.method = Method::DormandPrince {
        tolerance: 1e-8,
        max_step_s: 10e-6,
    };
    g.bench_function("open_loop_catch_dopri5_1e-8", |b| {
        b.iter(|| black_box(open_loop_catch(&dp, &setup).contact_velocity_mps))
    });
    g.finish();
}

criterion_group!(benches, step, transition);
criterion_main!(benches);
