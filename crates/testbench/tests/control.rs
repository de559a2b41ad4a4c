//! What the closed-loop controllers achieve on the paper scenario (5 um position noise, +-5 %
//! plant spread, 180 V, 50 us computation delay), seeded and deterministic. These pin what holds
//! today; docs/control.md says how far that is from the targets.
#![allow(clippy::unwrap_used)]

use camless_control::Seat;
use camless_testbench::{
    learning_curve, run_many, ControllerChoice, Direction, RunOptions, Scenario, Summary, Testbench,
};

fn summary(c: ControllerChoice, runs: std::ops::Range<u64>, direction: Direction) -> Summary {
    let options = RunOptions {
        direction,
        ..RunOptions::default()
    };
    Summary::of(&run_many(&Scenario::paper(), &c, runs, &options).unwrap())
}

#[test]
fn lq_lands_every_one_of_50_spread_plants_and_releases_fast() {
    let s = summary(ControllerChoice::Lq, 0..50, Direction::Opening);
    assert_eq!(s.failures, 0, "{s:?}");
    let t = s.transition_ms.mean.unwrap();
    assert!(t < 3.8, "mean transition {t} ms");
    let v = s.contact_velocity_mps.mean.unwrap();
    assert!(v < 0.25, "mean contact velocity {v} m/s");
    // The reverse pulse, as long as the measured holding current takes to reach zero, releases
    // well inside the paper's 1.5 ms (P6) on every plant.
    let delay = s.release_delay_ms.max.unwrap();
    assert!(delay <= 1.5, "release delay {delay} ms");
}

#[test]
fn lq_closes_too() {
    let s = summary(ControllerChoice::Lq, 0..20, Direction::Closing);
    assert_eq!(s.failures, 0, "{s:?}");
    assert!(s.transition_ms.mean.unwrap() < 3.8, "{s:?}");
    assert!(s.contact_velocity_mps.mean.unwrap() < 0.25, "{s:?}");
}

#[test]
fn learning_lowers_the_contact_velocity_on_the_same_plants() {
    let runs = 0..100;
    let lq = summary(ControllerChoice::Lq, runs.clone(), Direction::Opening);
    let learn = summary(ControllerChoice::LqLearn, runs, Direction::Opening);
    let (a, b) = (
        lq.contact_velocity_mps.mean.unwrap(),
        learn.contact_velocity_mps.mean.unwrap(),
    );
    // 0.225 and 0.151 m/s: the learning controller's softer plan and lighter velocity feedback
    // near the seat (LEARNING_PLAN_CONTACT_MPS, LEARNING_NEAR_VELOCITY_MPS) take a third off.
    assert!(b < 0.75 * a, "lq {a} m/s, lq-learn after warm-up {b} m/s");
    assert_eq!(learn.failures, 0, "{learn:?}");
    let p99 = learn.contact_velocity_mps.p99.unwrap();
    assert!(p99 < 0.25, "lq-learn p99 {p99} m/s");
    let t = learn.transition_ms.mean.unwrap();
    assert!(t < 3.85, "lq-learn mean transition {t} ms");
}

#[test]
fn starts_up_from_neutral_onto_the_closed_seat_and_then_works() {
    let scenario = Scenario::paper();
    for (choice, run) in [
        (ControllerChoice::Lq, 0),
        (ControllerChoice::Lq, 3),
        (ControllerChoice::OpenLoop(Default::default()), 1),
    ] {
        let bench = Testbench::new(&scenario, choice).unwrap();
        let mut session = bench
            .session(run, RunOptions::default().method, Seat::Lower)
            .unwrap();
        let took = session.start_up_from_neutral(0.2);
        let took = took.unwrap_or_else(|| panic!("{} run {run}: no start-up", choice.name()));
        assert!(
            took < 0.1,
            "{} run {run}: start-up took {took} s",
            choice.name()
        );
        assert_eq!(session.seat(), Seat::Upper);
        // And the valve opens from there.
        let o = session.transition(None);
        assert!(!o.failures.any(), "{} run {run}: {o:?}", choice.name());
    }
}

#[test]
fn a_gas_force_the_controller_is_told_about_is_planned_for() {
    // An exhaust-like blowdown against the opening: 300 N at the closed seat falling to none
    // at the open one. Unseen, it stops every opening short of the seat; handed to the
    // controller (`model_gas`, as the engine's scheduler does), the plan flies against it.
    let gas = "[gas]\nprofile = [[0.0, 300.0], [2.0, 80.0], [8.0, 0.0]]\n";
    let unseen = Scenario::from_toml_str(gas).unwrap();
    let told = Scenario::from_toml_str(&format!(
        "{gas}[model_gas]\nprofile = [[0.0, 300.0], [2.0, 80.0], [8.0, 0.0]]\n"
    ))
    .unwrap();
    let opening = RunOptions::default();
    let touched = |s: &Scenario| {
        let results = run_many(s, &ControllerChoice::Lq, 0..10, &opening).unwrap();
        Summary::of(&results).contact_velocity_mps.n
    };
    assert_eq!(touched(&unseen), 0);
    assert_eq!(touched(&told), 10);
}

#[test]
fn the_flux_floor_keeps_a_fast_touch_on_the_seat() {
    // Springs 15 % softer than the model's (the robustness grid's bound; run 0 is 13 % soft
    // after the spread): the armature arrives fast and the feedback takes the flux away to
    // brake it. Without the floor near the seat it touches at about 0.3 m/s without the force
    // to stay and bounces off (13 of 100 runs do; 4 with the floor).
    let scenario =
        Scenario::from_toml_str("[plant.mechanical]\nspring_n_per_m = 134300.0\n").unwrap();
    let run = |floor_gap_m: f64| {
        let mut config = ControllerChoice::Lq.config();
        if let camless_control::ControllerKind::Lq(s) = &mut config.kind {
            s.floor_gap_m = floor_gap_m;
        }
        Testbench::with_config(&scenario, ControllerChoice::Lq, config)
            .unwrap()
            .run(0, &RunOptions::default())
            .unwrap()
            .outcome
    };
    let without = run(0.0);
    assert!(without.failures.bounce, "{without:?}");
    let with = run(camless_control::LqSettings::default().floor_gap_m);
    assert!(!with.failures.any(), "{with:?}");
    assert!(with.contact_velocity_mps.unwrap() > 0.25, "{with:?}");
}

/// The soft plan of docs/control.md's self-sensing study: landing at 0.05 m/s on the model,
/// neither the flux floor nor the capture above 0.05 m/s pulling the plan's own approach in.
fn soft_plan(self_sensing: bool) -> camless_control::ControllerConfig {
    let mut config = ControllerChoice::Lq.config();
    if let camless_control::ControllerKind::Lq(s) = &mut config.kind {
        s.plan.contact_velocity_mps = 0.05;
        s.floor_gap_m = 0.0;
        s.capture_velocity_mps = 0.05;
        s.observer.self_sensing =
            self_sensing.then(camless_control::observer::SelfSensing::default);
    }
    config
}

#[test]
fn self_sensing_estimates_the_approach_closer_and_lands_softer() {
    // Plants like the model and the paper's sensors: what is left of the spread of landings is
    // the position sensor's noise, fed through the feedback that holds the unstable approach.
    let scenario =
        Scenario::from_toml_str(include_str!("../../../deploy/scenarios/no-spread.toml")).unwrap();
    let study = |self_sensing: bool| {
        let bench =
            Testbench::with_config(&scenario, ControllerChoice::Lq, soft_plan(self_sensing))
                .unwrap();
        // The estimate's speed error over the last 0.4 mm before the touch: the first ten of
        // the 50 flights, traced.
        let options = RunOptions::default();
        let z0 = scenario.plant.mechanical.half_travel_m;
        let (mut sum, mut n) = (0.0, 0usize);
        let mut results = Vec::new();
        for run in 0..10 {
            let (result, trace) = bench.run_traced(run, &options).unwrap();
            for s in trace.samples.iter().take_while(|s| s.position_m > -z0) {
                if let (Some(e), true) = (s.estimate, s.position_m < -z0 + 0.4e-3) {
                    sum += (e.velocity_mps - s.velocity_mps).powi(2);
                    n += 1;
                }
            }
            results.push(result);
        }
        results.extend(bench.run_many(10..50, &options).unwrap());
        let summary = Summary::of(&results);
        (summary, (sum / n as f64).sqrt())
    };
    let (plain, plain_rms) = study(false);
    let (sensed, sensed_rms) = study(true);
    // Measured: 0.028 against 0.020 m/s rms; landings 0.099 m/s (max 0.208) against 0.072 m/s
    // (max 0.137), none failed.
    assert!(
        sensed_rms < 0.8 * plain_rms,
        "speed error {plain_rms} -> {sensed_rms} m/s rms"
    );
    assert_eq!(sensed.failures, 0, "{sensed:?}");
    let (a, b) = (
        plain.contact_velocity_mps.max.unwrap(),
        sensed.contact_velocity_mps.max.unwrap(),
    );
    assert!(b < 0.75 * a, "max contact velocity {a} -> {b} m/s");
    let (a, b) = (
        plain.contact_velocity_mps.mean.unwrap(),
        sensed.contact_velocity_mps.mean.unwrap(),
    );
    assert!(b < 0.85 * a, "mean contact velocity {a} -> {b} m/s");
}

#[test]
fn the_learning_settles_within_ten_cycles_on_every_thread_count() {
    let scenario = Scenario::paper();
    let bench = Testbench::new(&scenario, ControllerChoice::LqLearn).unwrap();
    let curve_on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| learning_curve(&bench, 0..100, 10, Direction::Opening).unwrap())
    };
    let curve = curve_on(2);
    assert_eq!(curve, curve_on(1), "the curve depends on the thread count");
    let mean = |c: usize| curve[c].summary.contact_velocity_mps.mean.unwrap();
    // Measured (100 plants of the paper scenario, `camless valve learn --runs 100`): 0.167 m/s
    // in the first cycle, 0.140-0.152 from the third on. The learning is settled when the
    // later cycles no longer fall.
    let first = mean(0);
    let settled: Vec<f64> = (2..10).map(mean).collect();
    for (k, v) in settled.iter().enumerate() {
        assert!(
            *v < first,
            "cycle {}: {v} m/s after {first} in cycle 1",
            k + 3
        );
    }
    let settled_mean = settled.iter().sum::<f64>() / settled.len() as f64;
    assert!(
        settled_mean < 0.92 * first,
        "cycles 3-10 at {settled_mean} m/s after {first} in cycle 1"
    );
    let (lo, hi) = settled
        .iter()
        .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
    assert!(hi - lo < 0.02, "cycles 3-10 still move: {settled:?}");
    for c in &curve {
        assert_eq!(c.summary.failures, 0, "cycle {}: {:?}", c.cycle, c.summary);
        assert_eq!(c.summary.runs, 100);
    }
}

#[test]
fn on_a_low_supply_the_measured_rail_keeps_the_flights_on_time() {
    // 160 V, the lowest rail, with the model written for 180 V: measured, the
    // controller plans for the rail it has; blind, it plans full-supply phases it cannot get.
    let runs = |toml: &str| {
        let scenario = Scenario::from_toml_str(toml).unwrap();
        Summary::of(
            &run_many(
                &scenario,
                &ControllerChoice::Lq,
                0..50,
                &RunOptions::default(),
            )
            .unwrap(),
        )
    };
    let measured = runs("supply_v = 160.0");
    let blind = runs("supply_v = 160.0\n[sensors.supply]\nmeasured = false");
    // Measured: 0.212 m/s in 3.774 ms, none failed; blind: 6 of 50 late, 4.300 ms.
    assert_eq!(measured.failures, 0, "{measured:?}");
    assert!(blind.failures > 0, "{blind:?}");
    let (t_measured, t_blind) = (
        measured.transition_ms.mean.unwrap(),
        blind.transition_ms.mean.unwrap(),
    );
    assert!(
        t_measured < 3.85 && t_blind > 4.0,
        "{t_measured} ms against {t_blind} ms"
    );
}
