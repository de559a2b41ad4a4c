//! The closed-loop runner: determinism (per run index, across thread counts), the measurements
//! and failure kinds, the gas force and warm-up, and the paper's open-loop trade-off (P9).
#![allow(clippy::unwrap_used)]

use camless_testbench::{
    run, run_many, run_traced, ControllerChoice, Direction, OpenLoopCatch, RunOptions, Scenario,
    Spread, Summary,
};

fn open_loop(tau1_ms: f64) -> ControllerChoice {
    ControllerChoice::OpenLoop(OpenLoopCatch {
        tau1_s: tau1_ms * 1e-3,
        ..OpenLoopCatch::default()
    })
}

fn opening() -> RunOptions {
    RunOptions::default()
}

/// The paper scenario with `toml` merged in.
fn scenario(toml: &str) -> Scenario {
    Scenario::from_toml_str(toml).unwrap()
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let s = Scenario::paper();
    let c = open_loop(1.1);
    let with = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| run_many(&s, &c, 0..8, &opening()).unwrap())
    };
    let (one, two) = (with(1), with(2));
    // Debug text compares every float bit for bit (and shows the difference if any).
    assert_eq!(format!("{one:?}"), format!("{two:?}"));
    assert_eq!(
        one.iter().map(|r| r.run).collect::<Vec<_>>(),
        (0..8).collect::<Vec<_>>()
    );
}

#[test]
fn run_k_is_the_same_whatever_the_number_of_runs() {
    let s = Scenario::paper();
    let c = open_loop(1.1);
    let few = run_many(&s, &c, 0..3, &opening()).unwrap();
    let more = run_many(&s, &c, 0..6, &opening()).unwrap();
    let alone = run(&s, &c, 2, &opening()).unwrap();
    assert_eq!(few[2], more[2]);
    assert_eq!(few[2], alone);
    assert_ne!(
        more[2].outcome, more[3].outcome,
        "runs differ in plant and noise"
    );
    assert_eq!(run_many(&s, &c, 4..6, &opening()).unwrap()[1], more[5]);
}

#[test]
fn open_loop_reproduces_the_papers_trade_off() {
    // P9: a later catching voltage (tau1) lands softer but later; too late does not catch; and
    // no tau1 gives both a soft landing (< 0.1 m/s) and a fast transition (~3.5 ms).
    let s = Scenario::paper();
    let runs = 0..4;
    let summary =
        |tau1| Summary::of(&run_many(&s, &open_loop(tau1), runs.clone(), &opening()).unwrap());
    let taus = [0.6, 0.8, 1.0, 1.2];
    let sums: Vec<Summary> = taus.iter().map(|&t| summary(t)).collect();
    for (t, s) in taus.iter().zip(&sums) {
        assert_eq!(s.failures, 0, "tau1 {t} ms: {s:?}");
    }
    for w in sums.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        assert!(
            b.contact_velocity_mps.mean.unwrap() < a.contact_velocity_mps.mean.unwrap(),
            "contact velocity falls with tau1: {a:?} then {b:?}"
        );
        assert!(
            b.transition_ms.mean.unwrap() > a.transition_ms.mean.unwrap(),
            "transition lengthens with tau1"
        );
    }
    let late = summary(1.8);
    assert_eq!(late.failures_by_kind.no_catch, late.runs, "{late:?}");
    for tau1 in [0.9, 1.1, 1.15, 1.2, 1.25, 1.3] {
        for r in run_many(&s, &open_loop(tau1), runs.clone(), &opening()).unwrap() {
            let o = r.outcome;
            let both = o.contact_velocity_mps.is_some_and(|v| v < 0.1)
                && o.transition_ms.is_some_and(|t| t < 3.6);
            assert!(!both, "open loop reached both at tau1 {tau1}: {o:?}");
        }
    }
}

#[test]
fn a_traced_run_measures_the_same_and_covers_the_window() {
    let s = Scenario::paper();
    let c = open_loop(1.0);
    let plain = run(&s, &c, 1, &opening()).unwrap();
    let (traced, trace) = run_traced(&s, &c, 1, &opening()).unwrap();
    assert_eq!(plain, traced);
    let first = trace.samples.first().unwrap();
    let last = trace.samples.last().unwrap();
    assert!((trace.command_s - first.time_s - 0.5e-3).abs() < 1e-9);
    assert!((last.time_s - trace.command_s - 8e-3).abs() < 1e-9);
    assert!(trace.samples.windows(2).all(|w| w[1].time_s > w[0].time_s));
    // Measured position: within a few noise sigmas and a sample of motion of the truth.
    assert!(trace
        .samples
        .iter()
        .all(|x| (x.measured_position_m - x.position_m).abs() < 0.3e-3));
    // The release pulse and the catching voltage are in the trace.
    assert!(trace.samples.iter().any(|x| x.voltage_upper_v == -180.0));
    assert!(trace.samples.iter().any(|x| x.voltage_lower_v == 180.0));
}

#[test]
fn transition_time_runs_from_departure_to_the_first_touch() {
    let s = Scenario::paper();
    let r = run(&s, &open_loop(1.0), 0, &opening()).unwrap().outcome;
    assert_eq!(r.direction, Direction::Opening);
    assert!(!r.failures.any(), "{r:?}");
    let release = r.release_delay_ms.unwrap();
    assert!(
        (0.05..1.5).contains(&release),
        "reverse pulse release: {release} ms"
    );
    let t = r.transition_ms.unwrap();
    assert!((3.0..4.0).contains(&t), "{t} ms");
    assert!(r.energy_j > 0.0 && r.peak_current_a > 0.4);
    assert!(r.max_rebound_mm.unwrap() < 0.1);
    assert!(r.error_norm_m.is_none(), "open loop does not learn");
}

#[test]
fn closing_transitions_are_measured_too() {
    let s = Scenario::paper();
    let o = RunOptions {
        direction: Direction::Closing,
        ..RunOptions::default()
    };
    let r = run(&s, &open_loop(1.0), 0, &o).unwrap().outcome;
    assert_eq!(r.direction, Direction::Closing);
    assert!(!r.failures.any(), "{r:?}");
    assert!(r.contact_velocity_mps.unwrap() > 0.0);
}

#[test]
fn gas_force_opposes_the_opening_only() {
    let calm = scenario("[spread]\nmass_pct = 0.0");
    let gas = scenario("[spread]\nmass_pct = 0.0\n[gas]\nforce_n = 300.0");
    let c = open_loop(1.0);
    let a = run(&calm, &c, 0, &opening()).unwrap().outcome;
    let b = run(&gas, &c, 0, &opening()).unwrap().outcome;
    assert!(
        b.release_delay_ms.unwrap() > a.release_delay_ms.unwrap(),
        "the gas force presses the valve onto its seat: {a:?} {b:?}"
    );
    assert_ne!(a.contact_velocity_mps, b.contact_velocity_mps);
    let closing = RunOptions {
        direction: Direction::Closing,
        ..RunOptions::default()
    };
    assert_eq!(
        run(&calm, &c, 0, &closing).unwrap().outcome,
        run(&gas, &c, 0, &closing).unwrap().outcome,
        "no gas force on closing"
    );
    // A profile that falls to zero after 1 mm of lift acts less than the constant.
    let profile = scenario("[gas]\nprofile = [[0.0, 300.0], [1.0, 0.0]]");
    let p = run(&profile, &c, 0, &opening()).unwrap().outcome;
    let k = run(&scenario("[gas]\nforce_n = 300.0"), &c, 0, &opening())
        .unwrap()
        .outcome;
    let tp = p.transition_ms.unwrap();
    assert!(k.transition_ms.is_none_or(|tk| tk > tp), "{p:?} {k:?}");
}

#[test]
fn failure_kinds_are_told_apart() {
    let s = Scenario::paper();
    // Late: the deadline before any possible touch.
    let late = scenario("[transition]\ndeadline_ms = 1.0");
    let f = run(&late, &open_loop(1.0), 0, &opening())
        .unwrap()
        .outcome
        .failures;
    assert!(f.late && !f.no_catch && !f.bounce, "{f:?}");
    // Bounce: a hard landing rebounds more than a tiny threshold.
    let picky = scenario("[transition]\nbounce_mm = 0.001");
    let f = run(&picky, &open_loop(0.6), 0, &opening())
        .unwrap()
        .outcome
        .failures;
    assert!(f.bounce, "{f:?}");
    // No catch: the catching voltage comes too late.
    let o = run(&s, &open_loop(2.0), 0, &opening()).unwrap().outcome;
    assert!(
        o.failures.no_catch && o.contact_velocity_mps.is_none(),
        "{o:?}"
    );
    assert_eq!(o.failures.describe(), "no_catch");
    // Not held: springs stronger than the saturated magnet let go before the command.
    let weak =
        scenario("[plant.mechanical]\nspring_n_per_m = 190000.0\n[spread]\nspring_pct = 0.0");
    let f = run(&weak, &open_loop(1.0), 0, &opening())
        .unwrap()
        .outcome
        .failures;
    assert!(f.not_held, "{f:?}");
}

#[test]
fn warm_up_is_an_option_for_every_controller() {
    let s = Scenario::paper();
    let o = RunOptions {
        warmup_cycles: Some(1),
        ..RunOptions::default()
    };
    let r = run(&s, &open_loop(1.0), 0, &o).unwrap();
    assert_eq!(r.warmup_transitions, 2);
    assert_eq!(r.warmup_failures, 0);
    assert_eq!(r.outcome.direction, Direction::Opening);
    let cold = run(&s, &open_loop(1.0), 0, &opening()).unwrap();
    assert_eq!(cold.warmup_transitions, 0);
    assert!(r.outcome.command_s > cold.outcome.command_s + 2.0 * 8e-3);
}

#[test]
fn pwm_drive_and_a_slower_position_sensor_run() {
    let s = scenario(
        "drive = \"pwm\"\ncontrol_delay_us = 20.0\n[sensors.position]\nsample_hz = 10000.0",
    );
    let r = run(&s, &open_loop(1.0), 0, &opening()).unwrap().outcome;
    assert!(r.contact_velocity_mps.is_some(), "{r:?}");
    let mut ideal = Scenario::paper();
    ideal.spread = Spread::none();
    ideal.control_delay_us = 0.0;
    let r = run(&ideal, &open_loop(1.0), 0, &opening()).unwrap().outcome;
    assert!(!r.failures.any(), "{r:?}");
}

#[test]
fn lq_controllers_are_designed_once_and_run() {
    let s = Scenario::paper();
    for c in [ControllerChoice::Lq, ControllerChoice::LqLearn] {
        let o = RunOptions {
            warmup_cycles: Some(1),
            ..RunOptions::default()
        };
        let r = run_many(&s, &c, 0..2, &o).unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(r[0].warmup_transitions, 2, "{}", c.name());
    }
}

#[test]
fn a_blowdown_takes_less_work_than_its_force_held_constant() {
    // The same force at the command; the blowdown decays as the valve opens, the constant not.
    let run_with = |gas: &str| {
        let s = Scenario::from_toml_str(gas).unwrap();
        run(&s, &ControllerChoice::Lq, 0, &opening())
            .unwrap()
            .outcome
    };
    // The controller is told the constant in both runs.
    let told = "[model_gas]\nforce_n = 60.0\n";
    let constant = run_with(&format!("{told}[gas]\nforce_n = 60.0"));
    let blowdown = run_with(&format!(
        "{told}[gas]\nblowdown = {{ force_n = 60.0, tau_ms = 1.0 }}"
    ));
    let none = run_with(&format!("{told}[gas]\nforce_n = 0.0"));
    // Release delay: the same force holds the closed valve on its seat either way.
    let (rb, rc) = (
        blowdown.release_delay_ms.unwrap(),
        constant.release_delay_ms.unwrap(),
    );
    assert!((rb - rc).abs() < 0.02, "{rb} {rc}");
    // In flight the blowdown pushes back less: the valve arrives sooner (or at all).
    let tb = blowdown
        .transition_ms
        .expect("the blowdown opening touches");
    let tc = constant
        .transition_ms
        .expect("the planned-for constant opening touches");
    let t0 = none.transition_ms.expect("the opening without gas touches");
    assert!(
        t0 < tb && tb < tc,
        "no gas {t0} ms, blowdown {tb} ms, constant {tc} ms"
    );
}

#[test]
fn a_session_judges_lateness_by_its_own_deadlines_when_given() {
    let s = Scenario::paper();
    let bench = camless_testbench::Testbench::new(&s, ControllerChoice::Lq).unwrap();
    let session = || {
        bench
            .session(
                0,
                camless_testbench::runner::DEFAULT_METHOD,
                camless_physics::Seat::Upper,
            )
            .unwrap()
    };
    let mut plain = session();
    assert_eq!(plain.deadline_s(Direction::Opening), 5e-3);
    let o = plain.transition(None);
    assert!(!o.failures.late, "{o:?}");
    let touch_s = (o.release_delay_ms.unwrap() + o.transition_ms.unwrap()) * 1e-3;
    // The same flight against a deadline just before its touch is late; a closing deadline
    // does not apply to an opening.
    let mut strict = session();
    strict.set_deadlines(touch_s - 0.1e-3, 1.0);
    assert_eq!(strict.deadline_s(Direction::Closing), 1.0);
    let late = strict.transition(None);
    assert_eq!(late.contact_velocity_mps, o.contact_velocity_mps);
    assert!(late.failures.late && !late.failures.bounce, "{late:?}");
}

#[test]
fn a_session_times_its_transitions_where_they_cross_the_timing_gap() {
    let s = Scenario::paper();
    let bench = camless_testbench::Testbench::new(&s, ControllerChoice::Lq).unwrap();
    let mut session = bench
        .session(
            0,
            camless_testbench::runner::DEFAULT_METHOD,
            camless_physics::Seat::Upper,
        )
        .unwrap();
    let plain = session.clone().transition(None);
    assert_eq!((plain.leave_mark_ms, plain.arrive_mark_ms), (None, None));
    let gap_m = 0.15e-3;
    session.set_timing_gap(Some(gap_m));
    let mut trace = camless_testbench::runner::TransitionTrace::default();
    let o = session.transition(Some(&mut trace));
    // Observing only: the same flight.
    assert_eq!(o.contact_velocity_mps, plain.contact_velocity_mps);
    let (leave_ms, arrive_ms) = (o.leave_mark_ms.unwrap(), o.arrive_mark_ms.unwrap());
    let depart_ms = o.release_delay_ms.unwrap();
    let touch_ms = depart_ms + o.transition_ms.unwrap();
    assert!(
        depart_ms < leave_ms && leave_ms < arrive_ms && arrive_ms < touch_ms,
        "{o:?}"
    );
    // The true path there, between the trace's instants: an opening leaves the upper seat
    // (z0 - z = gap) and arrives at the lower one (z0 + z = gap). Linear interpolation over
    // 50 us errs by the curvature, about a micrometre.
    let z0 = session.plant_params().mechanical.half_travel_m;
    let at = |ms: f64| {
        let t = trace.command_s + ms * 1e-3;
        let k = trace.samples.partition_point(|p| p.time_s < t);
        let (a, b) = (trace.samples[k - 1], trace.samples[k]);
        let w = (t - a.time_s) / (b.time_s - a.time_s);
        a.position_m + w * (b.position_m - a.position_m)
    };
    let leave_gap = z0 - at(leave_ms);
    let arrive_gap = z0 + at(arrive_ms);
    assert!((leave_gap - gap_m).abs() < 3e-6, "leaving at {leave_gap} m");
    assert!(
        (arrive_gap - gap_m).abs() < 3e-6,
        "arriving at {arrive_gap} m"
    );
}

/// A session moves into a world that differs only in its gas force (an engine's exhaust valve
/// along a speed ramp): the plant, the clock and the controller's learning carry over, and
/// the next opening flies the plan for the new gas force. Any other difference is refused.
#[test]
fn a_session_enters_a_world_of_another_gas_force_and_no_other() {
    use camless_physics::Seat;
    use camless_testbench::runner::DEFAULT_METHOD;
    let plain = Scenario::paper();
    let told = scenario(
        "[gas]\nprofile = [[0.0, 200.0], [2.0, 80.0], [8.0, 0.0]]\n\
         [model_gas]\nprofile = [[0.0, 200.0], [2.0, 80.0], [8.0, 0.0]]\n",
    );
    let plain_bench = camless_testbench::Testbench::new(&plain, ControllerChoice::Lq).unwrap();
    let gas_bench = camless_testbench::Testbench::new(&told, ControllerChoice::Lq).unwrap();
    // Reference: the told world's own first opening, from a fresh session.
    let mut fresh = gas_bench.session(0, DEFAULT_METHOD, Seat::Upper).unwrap();
    let own = fresh.transition(None);
    assert!(!own.failures.any(), "{own:?}");

    let mut session = plain_bench.session(0, DEFAULT_METHOD, Seat::Upper).unwrap();
    let open = session.transition(None);
    let close = session.transition(None);
    assert!(
        !open.failures.any() && !close.failures.any(),
        "{open:?} {close:?}"
    );
    session.enter(&gas_bench).unwrap();
    let against_gas = session.transition(None);
    assert!(!against_gas.failures.any(), "{against_gas:?}");
    // The gas slows the opening, and its plan (pre-charged, planned for the force) is the
    // told world's: within 0.2 ms of a fresh session's first flight there (this one follows
    // two transitions, with their sensor noise and what the controller measured of them).
    let ms = |o: &camless_testbench::TransitionOutcome| o.transition_ms.unwrap();
    assert!(
        ms(&against_gas) > ms(&open) + 0.3,
        "{} {}",
        ms(&against_gas),
        ms(&open)
    );
    assert!(
        (ms(&against_gas) - ms(&own)).abs() < 0.2,
        "{} {}",
        ms(&against_gas),
        ms(&own)
    );
    assert_eq!(
        session
            .controller()
            .planned_reference(Seat::Lower)
            .map(|r| r.transition_s),
        gas_bench
            .lq_design()
            .map(|d| d.direction(Seat::Lower).reference.transition_s)
    );

    let other = scenario("supply_v = 170.0\n");
    let other_bench = camless_testbench::Testbench::new(&other, ControllerChoice::Lq).unwrap();
    let err = session.enter(&other_bench).unwrap_err();
    assert!(
        err.to_string().contains("differs in its gas force"),
        "{err}"
    );
    let open_loop_bench = camless_testbench::Testbench::new(&plain, open_loop(1.1)).unwrap();
    let err = session.enter(&open_loop_bench).unwrap_err();
    assert!(err.to_string().contains("another kind"), "{err}");
}
