//! Cost of one controller tick, `ValveController::step`, at 20 kHz: in flight for the LQ
//! controller (observer update and feedback) and the open-loop catch, and holding on a seat.
//!
//! `cargo bench -p camless-control --bench tick`; the numbers in BENCHMARKS.md come from this
//! file. The flight ticks are real: a closed loop of the nominal plant, averaged drivers and the
//! paper-like seeded sensors records a snapshot of the controller before every tick of one
//! flight; each iteration steps a clone of the next snapshot with the measurement it got, so the
//! time is that of one tick averaged over the whole flight.
#![allow(clippy::unwrap_used)]

use camless_control::observer::SelfSensing;
use camless_control::{
    ControllerConfig, ControllerKind, LqSettings, Measurement, OpenLoopCatch, Phase, Seat,
    ValveController,
};
use camless_physics::{
    Actuator, ActuatorParams, ActuatorState, CoilDriver, DriveMode, Method, PlantInput, Sensor,
    SensorParams,
};
use criterion::measurement::WallTime;
use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkGroup, Criterion};
use std::hint::black_box;

/// The transition is requested at this time [s].
const COMMAND_S: f64 = 1.0e-3;
/// Ticks simulated: 10 ms, the transition and its landing well inside.
const TICKS: u64 = 200;

/// A controller about to tick, and what it reads at that tick.
type Snapshot = (ValveController, Measurement);

/// Runs one transition of the nominal plant under `kind` (held on the upper seat, released at
/// `COMMAND_S`) and returns the controller before every tick that starts and ends in flight,
/// and the controller holding on the upper seat before the command.
fn record(kind: ControllerKind) -> (Vec<Snapshot>, Snapshot) {
    let config = ControllerConfig::new(kind);
    let p = ActuatorParams::default();
    let state = ActuatorState::held(&p, Seat::Upper, config.holding_current_a);
    let mut plant = Actuator::new(p, state, Method::default());
    let driver = CoilDriver::new(p.driver, DriveMode::Averaged);
    let mut position = Sensor::new(SensorParams::POSITION, 1);
    let mut current_upper = Sensor::new(SensorParams::CURRENT, 2);
    let mut current_lower = Sensor::new(SensorParams::CURRENT, 3);
    let mut ctrl = ValveController::new(config, p, Seat::Upper).unwrap();
    let dt = 1.0 / config.sample_hz;
    let mut flight = Vec::new();
    let mut holding = None;
    for k in 0..TICKS {
        let s = plant.state;
        let m = Measurement {
            time_s: k as f64 * dt,
            position_m: position.measure(s.position_m),
            current_upper_a: current_upper.measure(s.current_upper_a),
            current_lower_a: current_lower.measure(s.current_lower_a),
        };
        if holding.is_none() && m.time_s >= 0.5 * COMMAND_S {
            holding = Some((ctrl.clone(), m));
            ctrl.request_transition(COMMAND_S);
        }
        let before = ctrl.clone();
        let command = ctrl.step(&m);
        let in_flight = |c: &ValveController| matches!(c.phase(), Phase::Flight { .. });
        if in_flight(&before) && in_flight(&ctrl) {
            flight.push((before, m));
        }
        let u = PlantInput {
            voltage_upper_v: command.voltage_upper_v,
            voltage_lower_v: command.voltage_lower_v,
            ..PlantInput::default()
        };
        driver.drive(&mut plant, dt, &u);
    }
    assert!(
        flight.len() > 20,
        "{kind:?}: {} ticks in flight",
        flight.len()
    );
    assert!(
        matches!(ctrl.phase(), Phase::Holding { seat: Seat::Lower }),
        "{kind:?}: not holding on the lower seat after the transition"
    );
    (flight, holding.unwrap())
}

/// Benches one tick of each snapshot in turn.
fn bench_snapshots(g: &mut BenchmarkGroup<'_, WallTime>, name: &str, snapshots: &[Snapshot]) {
    let mut next = 0;
    g.bench_function(name, |b| {
        b.iter_batched_ref(
            || {
                let s = snapshots[next].clone();
                next = (next + 1) % snapshots.len();
                s
            },
            |(ctrl, m)| black_box(ctrl.step(black_box(m))),
            BatchSize::SmallInput,
        )
    });
}

fn tick(c: &mut Criterion) {
    let (lq_flight, holding) = record(ControllerKind::lq());
    let (open_loop_flight, _) = record(ControllerKind::OpenLoop(OpenLoopCatch::default()));
    // The engine valves' observer: self-sensing inside 0.5 mm (the coil current read as a gap
    // and fused with the position sensor).
    let mut sensing = LqSettings::default();
    sensing.observer.self_sensing = Some(SelfSensing {
        gap_m: 0.5e-3,
        ..SelfSensing::default()
    });
    let (self_sensing_flight, _) = record(ControllerKind::Lq(sensing));
    let mut g = c.benchmark_group("tick");
    bench_snapshots(&mut g, "lq_flight", &lq_flight);
    bench_snapshots(&mut g, "lq_flight_self_sensing", &self_sensing_flight);
    bench_snapshots(&mut g, "open_loop_flight", &open_loop_flight);
    // Holding (either kind: the PI current loop only) on the upper seat, no transition pending.
    bench_snapshots(&mut g, "holding", std::slice::from_ref(&holding));
    g.finish();
}

criterion_group!(benches, tick);
criterion_main!(benches);
