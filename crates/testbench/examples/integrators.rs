//! Which integrator the runner uses, measured: 20 open-loop runs of the paper scenario with each
//! method, timed on one thread, and their largest per-run differences from RK4 at 0.1 us.
//!
//! `cargo run --release -p camless-testbench --example integrators` (docs/scenarios.md quotes it).

use camless_physics::Method;
use camless_testbench::{
    ControllerChoice, OpenLoopCatch, RunOptions, RunResult, Scenario, Testbench,
};
use std::time::Instant;

fn main() -> Result<(), camless_testbench::RunError> {
    const RUNS: u64 = 20;
    let scenario = Scenario::paper();
    let controller = ControllerChoice::OpenLoop(OpenLoopCatch {
        tau1_s: 1.1e-3,
        ..OpenLoopCatch::default()
    });
    let bench = Testbench::new(&scenario, controller)?;
    let dopri = |tolerance: f64, max_step_s: f64| Method::DormandPrince {
        tolerance,
        max_step_s,
    };
    let methods = [
        ("RK4 0.1 us (reference)", Method::Rk4 { step_s: 0.1e-6 }),
        ("RK4 1 us", Method::Rk4 { step_s: 1e-6 }),
        ("RK4 0.5 us", Method::Rk4 { step_s: 0.5e-6 }),
        ("Dormand-Prince 1e-8", dopri(1e-8, 10e-6)),
        ("Dormand-Prince 1e-9", dopri(1e-9, 10e-6)),
        ("Dormand-Prince 1e-10", dopri(1e-10, 10e-6)),
        ("DP 1e-7, <= 50 us", dopri(1e-7, 50e-6)),
        ("DP 1e-8, <= 50 us", dopri(1e-8, 50e-6)),
        ("DP 1e-9, <= 50 us", dopri(1e-9, 50e-6)),
    ];
    println!(
        "{:<24} {:>8}  {:>11} {:>11} {:>11} {:>11}",
        "method", "runs/s", "v [m/s]", "t [ms]", "E [J]", "delay [ms]"
    );
    let mut reference: Vec<RunResult> = Vec::new();
    for (name, method) in methods {
        let options = RunOptions {
            method,
            ..RunOptions::default()
        };
        let started = Instant::now();
        let results = (0..RUNS)
            .map(|k| bench.run(k, &options))
            .collect::<Result<Vec<_>, _>>()?;
        let rate = RUNS as f64 / started.elapsed().as_secs_f64();
        if reference.is_empty() {
            reference = results.clone();
        }
        let worst = |f: &dyn Fn(&RunResult) -> f64| {
            results
                .iter()
                .zip(&reference)
                .map(|(a, b)| (f(a) - f(b)).abs())
                .fold(0.0_f64, f64::max)
        };
        let nan = f64::NAN;
        println!(
            "{name:<24} {rate:>8.0}  {:>11.1e} {:>11.1e} {:>11.1e} {:>11.1e}",
            worst(&|r| r.outcome.contact_velocity_mps.unwrap_or(nan)),
            worst(&|r| r.outcome.transition_ms.unwrap_or(nan)),
            worst(&|r| r.outcome.energy_j),
            worst(&|r| r.outcome.release_delay_ms.unwrap_or(nan)),
        );
    }
    Ok(())
}
