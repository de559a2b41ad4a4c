//! Engine-seconds simulated per wall-second: the I4 (16 valves, each a closed-loop LQ
//! controller against its own plant) at 3000 rpm (a cycle is 40 ms), valves in parallel over
//! rayon's pool. Two lengths, 2 and 12 cycles: a run includes the controller design (once per
//! run), and the difference of the two is the cost of 10 cycles (0.4 engine-seconds) alone.

use camless_engine::EngineConfig;
use camless_enginesim::{simulate, SimOptions};
use camless_testbench::{ControllerChoice, Scenario};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

fn engine(c: &mut Criterion) {
    let config = EngineConfig::default();
    let scenario = Scenario::paper();
    let mut group = c.benchmark_group("engine");
    group.sample_size(10);
    for cycles in [2_u64, 12] {
        let op = SimOptions {
            rpm: 3000.0,
            load: 0.6,
            cycles,
            seed: 1,
        };
        group.bench_function(format!("i4_3000rpm_{cycles}_cycles_lq"), |b| {
            b.iter(|| {
                simulate(black_box(&config), &scenario, ControllerChoice::Lq, op)
                    .map(|r| r.total.events)
                    .ok()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, engine);
criterion_main!(benches);
