//! A controller allocates nothing per tick once it is built: `step` in flight (observer update
//! and feedback, or the open-loop law) and across a whole transition driven by a real plant
//! makes no heap allocation. Its own test binary, since it installs a counting global allocator
//! (an instrumented `System`, so no unsafe code here: the workspace forbids it).
#![allow(clippy::unwrap_used)]

use camless_control::observer::SelfSensing;
use camless_control::{
    CoilCommand, ControllerConfig, ControllerKind, LqSettings, Measurement, OpenLoopCatch, Phase,
    Seat, ValveController,
};
use camless_physics::{
    Actuator, ActuatorParams, ActuatorState, CoilDriver, Contact, DriveMode, Method, PlantInput,
    Sensor, SensorParams,
};
use stats_alloc::{Region, Stats, StatsAlloc, INSTRUMENTED_SYSTEM};
use std::alloc::System;
use std::hint::black_box;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

/// Ticks counted per controller.
const TICKS: usize = 2000;
/// The transition is requested at this time [s].
const COMMAND_S: f64 = 1.0e-3;

/// One valve in closed loop: the nominal plant (the controller's own model), averaged drivers,
/// the paper-like seeded sensors, one command per tick without delay.
struct ClosedLoop {
    plant: Actuator,
    driver: CoilDriver,
    position: Sensor,
    current_upper: Sensor,
    current_lower: Sensor,
    ctrl: ValveController,
    command: CoilCommand,
    tick: u64,
}

impl ClosedLoop {
    fn new(kind: ControllerKind) -> Self {
        let config = ControllerConfig::new(kind);
        let p = ActuatorParams::default();
        let state = ActuatorState::held(&p, Seat::Upper, config.holding_current_a);
        Self {
            plant: Actuator::new(p, state, Method::default()),
            driver: CoilDriver::new(p.driver, DriveMode::Averaged),
            position: Sensor::new(SensorParams::POSITION, 1),
            current_upper: Sensor::new(SensorParams::CURRENT, 2),
            current_lower: Sensor::new(SensorParams::CURRENT, 3),
            ctrl: ValveController::new(config, p, Seat::Upper).unwrap(),
            command: CoilCommand::default(),
            tick: 0,
        }
    }

    fn dt(&self) -> f64 {
        1.0 / self.ctrl.config.sample_hz
    }

    /// What the sensors read now.
    fn measure(&mut self) -> Measurement {
        let s = self.plant.state;
        Measurement {
            time_s: self.tick as f64 * self.dt(),
            position_m: self.position.measure(s.position_m),
            current_upper_a: self.current_upper.measure(s.current_upper_a),
            current_lower_a: self.current_lower.measure(s.current_lower_a),
        }
    }

    /// Advances the plant over one sample with the last command.
    fn advance(&mut self) {
        let u = PlantInput {
            voltage_upper_v: self.command.voltage_upper_v,
            voltage_lower_v: self.command.voltage_lower_v,
            gas_force_n: 0.0,
            blowdown_tau_s: 0.0,
        };
        let dt = self.dt();
        self.driver.drive(&mut self.plant, dt, &u);
        self.tick += 1;
    }

    /// One tick; returns what `step` allocated.
    fn tick_counted(&mut self) -> Stats {
        let m = self.measure();
        let region = Region::new(GLOBAL);
        self.command = black_box(self.ctrl.step(black_box(&m)));
        let stats = region.change();
        self.advance();
        stats
    }

    /// Holds until the command, requests the transition, and ticks until the controller flies
    /// (about 0.5 ms into the flight, past the release).
    fn into_flight(kind: ControllerKind) -> Self {
        let mut l = Self::new(kind);
        l.ctrl.request_transition(COMMAND_S);
        let mut flying = 0;
        while flying < 10 {
            l.tick_counted();
            if matches!(l.ctrl.phase(), Phase::Flight { .. }) {
                flying += 1;
            }
            assert!(l.tick < 1000, "no flight 50 ms after the command");
        }
        l
    }
}

/// Adds `b` to `a`, counting every kind of allocator call.
fn add(a: &mut [usize; 3], b: &Stats) {
    a[0] += b.allocations;
    a[1] += b.reallocations;
    a[2] += b.deallocations;
}

/// One test function, so no other test thread allocates while a region counts.
#[test]
fn a_controller_tick_allocates_nothing() {
    counter_sees_an_allocation();
    let lq = ControllerKind::lq();
    let open_loop = ControllerKind::OpenLoop(OpenLoopCatch::default());
    // The engine valves' observer reads the gap from the coil current near the seat.
    let mut sensing = LqSettings::default();
    sensing.observer.self_sensing = Some(SelfSensing {
        gap_m: 0.5e-3,
        ..SelfSensing::default()
    });
    let self_sensing = ControllerKind::Lq(sensing);
    for (name, kind) in [
        ("lq", lq),
        ("lq with self-sensing", self_sensing),
        ("open loop", open_loop),
    ] {
        flight_ticks_allocate_nothing(name, kind);
        repeated_flight_ticks_allocate_nothing(name, kind);
        a_whole_transition_allocates_nothing(name, kind);
    }
}

/// The counter is real: the assertions below can fail.
fn counter_sees_an_allocation() {
    let region = Region::new(GLOBAL);
    let v = black_box(vec![1.0_f64; 16]);
    drop(black_box(v));
    let stats = region.change();
    assert_eq!((stats.allocations, stats.deallocations), (1, 1));
}

/// `TICKS` steps from mid flight, fed the measurements of a plant that flies at the controller's
/// commands (and lands: the ticks after the flight are counted too).
fn flight_ticks_allocate_nothing(name: &str, kind: ControllerKind) {
    let mut l = ClosedLoop::into_flight(kind);
    let mut counts = [0; 3];
    let mut flight_ticks = 0;
    for _ in 0..TICKS {
        let stats = l.tick_counted();
        add(&mut counts, &stats);
        if matches!(l.ctrl.phase(), Phase::Flight { .. }) {
            flight_ticks += 1;
        }
    }
    assert!(flight_ticks > 20, "{name}: {flight_ticks} ticks in flight");
    assert_eq!(
        counts, [0; 3],
        "{name}: [allocations, reallocations, frees]"
    );
}

/// The same mid-flight snapshot stepped `TICKS` times with one measurement: the flight branch
/// of `step` every time.
fn repeated_flight_ticks_allocate_nothing(name: &str, kind: ControllerKind) {
    let mut l = ClosedLoop::into_flight(kind);
    let m = l.measure();
    let mut counts = [0; 3];
    for _ in 0..TICKS {
        let mut c = l.ctrl.clone();
        let region = Region::new(GLOBAL);
        black_box(c.step(black_box(&m)));
        add(&mut counts, &region.change());
        assert!(matches!(c.phase(), Phase::Flight { .. }), "{name}");
    }
    assert_eq!(
        counts, [0; 3],
        "{name}: [allocations, reallocations, frees]"
    );
}

/// Every phase of a transition, holding -> release -> flight -> landing -> holding on the other
/// seat, fed from the plant: not one tick allocates.
fn a_whole_transition_allocates_nothing(name: &str, kind: ControllerKind) {
    let mut l = ClosedLoop::new(kind);
    l.ctrl.request_transition(COMMAND_S);
    let mut counts = [0; 3];
    // Ticks in each phase: holding (before and after), releasing, flight, landing.
    let mut ticks = [0_u32; 4];
    for _ in 0..TICKS {
        let stats = l.tick_counted();
        add(&mut counts, &stats);
        let k = match l.ctrl.phase() {
            Phase::Holding { .. } => 0,
            Phase::Releasing { .. } => 1,
            Phase::Flight { .. } => 2,
            Phase::Landing { .. } => 3,
            Phase::Recovering { .. } | Phase::StartingUp { .. } => {
                panic!("{name}: {:?} at tick {}", l.ctrl.phase(), l.tick)
            }
        };
        ticks[k] += 1;
    }
    assert!(
        ticks[2] > 20 && ticks[3] > 0,
        "{name}: ticks per phase {ticks:?}"
    );
    assert_eq!(
        l.ctrl.phase(),
        Phase::Holding { seat: Seat::Lower },
        "{name}"
    );
    assert_eq!(
        l.plant.state.contact,
        Contact::Seated(Seat::Lower),
        "{name}"
    );
    let log = l.ctrl.take_transition_log();
    assert!(log.is_some_and(|g| !g.failed), "{name}: {log:?}");
    eprintln!("{name}: ticks per phase {ticks:?}, {log:?}");
    assert_eq!(
        counts, [0; 3],
        "{name}: [allocations, reallocations, frees]"
    );
}
