//! The closed loop allocates nothing per tick once a session is built: a whole untraced
//! transition (thousands of controller ticks and plant steps) makes no heap allocation.
//! Its own test binary, since it installs a counting global allocator.
#![allow(clippy::unwrap_used)]

use camless_testbench::{ControllerChoice, OpenLoopCatch, RunOptions, Scenario, Testbench};
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};
use std::alloc::System;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

/// Allocations during the second transition of run 0 (the first may size lazy buffers).
fn allocations_per_transition(controller: ControllerChoice) -> usize {
    let scenario = Scenario::paper();
    let bench = Testbench::new(&scenario, controller).unwrap();
    let o = RunOptions::default();
    let mut session = bench.session(0, o.method, o.direction.from_seat()).unwrap();
    session.transition(None);
    let region = Region::new(GLOBAL);
    session.transition(None);
    session.transition(None);
    region.change().allocations
}

#[test]
fn an_untraced_transition_allocates_nothing() {
    let open_loop = ControllerChoice::OpenLoop(OpenLoopCatch {
        tau1_s: 1.0e-3,
        ..OpenLoopCatch::default()
    });
    assert_eq!(allocations_per_transition(open_loop), 0, "open loop");
    assert_eq!(allocations_per_transition(ControllerChoice::Lq), 0, "lq");
    assert_eq!(
        allocations_per_transition(ControllerChoice::LqLearn),
        0,
        "lq-learn"
    );
}
