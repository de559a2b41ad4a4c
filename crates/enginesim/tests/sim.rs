//! The engine simulation: deterministic for any thread count, deactivated cylinders stay closed,
//! infeasible events at high speed are reported.

use camless_engine::EngineConfig;
use camless_engine::SpeedProfile;
use camless_enginesim::{simulate, simulate_speed, EventKind, SimOptions, SimReport, TraceOptions};
use camless_testbench::{ControllerChoice, DesignCache, Scenario};

fn run(rpm: f64, load: f64, cycles: u64) -> SimReport {
    run_seeded(rpm, load, cycles, 7)
}

fn run_seeded(rpm: f64, load: f64, cycles: u64, seed: u64) -> SimReport {
    sim_i4(
        &Scenario::paper(),
        ControllerChoice::Lq,
        rpm,
        load,
        cycles,
        seed,
    )
}

/// The built-in I4 in `scenario`, flown by `controller`.
fn sim_i4(
    scenario: &Scenario,
    controller: ControllerChoice,
    rpm: f64,
    load: f64,
    cycles: u64,
    seed: u64,
) -> SimReport {
    let op = SimOptions {
        rpm,
        load,
        cycles,
        seed,
    };
    simulate(&EngineConfig::default(), scenario, controller, op).expect("simulation")
}

fn json_with_threads(threads: usize) -> String {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    pool.install(|| {
        let report = run(1500.0, 0.6, 3);
        serde_json::to_string(&report).expect("json")
    })
}

#[test]
fn same_inputs_give_byte_identical_json_with_1_and_2_threads() {
    let one = json_with_threads(1);
    let two = json_with_threads(2);
    assert_eq!(one, two);
    assert!(one.contains("\"valves\""));
}

#[test]
fn every_active_valve_flies_every_cycle_in_valve_order() {
    let report = run(1500.0, 0.6, 2);
    assert_eq!(report.valves.len(), 16);
    assert!(report.deactivated_cylinders.is_empty());
    for (k, v) in report.valves.iter().enumerate() {
        assert_eq!(v.index, k);
        assert_eq!(v.figures.events, 2, "{}", v.valve);
        assert_eq!(v.figures.transitions, 4, "{}", v.valve);
        assert!(v.closed_at_end, "{} not closed at the end", v.valve);
    }
    // Records come in valve order, then in time.
    let idx: Vec<usize> = report.events.iter().map(|e| e.valve_index).collect();
    let mut sorted = idx.clone();
    sorted.sort();
    assert_eq!(idx, sorted);
    assert_eq!(report.total.transitions, 64);
    assert_eq!(report.total.infeasible, 0);
}

#[test]
fn deactivated_cylinders_keep_their_valves_closed() {
    // I4 below load 0.25 deactivates cylinders 2 and 3.
    let report = run(1500.0, 0.2, 2);
    assert_eq!(report.deactivated_cylinders, vec![2, 3]);
    let config = EngineConfig::default();
    for (v, id) in report.valves.iter().zip(config.valve_ids()) {
        let off = id.cylinder == 2 || id.cylinder == 3;
        assert_eq!(v.deactivated, off, "{}", v.valve);
        assert!(v.closed_at_end, "{} not on the closed seat", v.valve);
        if off {
            assert_eq!(v.figures.events, 0, "{}", v.valve);
            assert_eq!(v.figures.transitions, 0, "{}", v.valve);
            assert!(report.events.iter().all(|e| e.valve_index != v.index));
        } else {
            assert_eq!(v.figures.events, 2, "{}", v.valve);
        }
    }
}

#[test]
fn at_6000_rpm_infeasible_events_are_counted_per_valve() {
    // No exhaust event can be placed against its blowdown at 6000 rpm, whatever the load:
    // every event is infeasible, reported per valve, and every cylinder stays closed.
    let report = run(6000.0, 1.0, 2);
    assert_eq!(report.total.infeasible, 32, "{}", report.scheduler);
    assert_eq!(
        report.total.infeasible,
        report
            .valves
            .iter()
            .map(|v| v.figures.infeasible)
            .sum::<u64>()
    );
    assert_eq!(report.total.skipped, 32, "{}", report.scheduler);
    assert_eq!(report.total.transitions, 0, "{:?}", report.total);
    assert!(report.valves.iter().all(|v| v.closed_at_end));
}

#[test]
fn at_4000_rpm_and_full_load_the_cylinders_run_at_a_limited_load_and_the_valves_land() {
    // The full-load exhaust event cannot be placed at 4000 rpm within the blowdown the
    // valves land against; the scheduler limits the load. Flying the full load with a fixed
    // 5.5 ms exhaust opening failed 51 of 640 transitions over 20 cycles, the exhaust closings
    // 25 degrees late (p99) behind their openings. The limited load puts the exhaust openings
    // near the 285 N ceiling, at the edge of the catch: over seeds 1-3, with `lq`'s closings
    // planned at 0.2 m/s, one opening of 960 transitions (seed 1, c4.ex2, cycle 9) touched
    // after 6.9 ms and was not resting when its closing was due; at 0.15 m/s none fails, and
    // one is still allowed at this edge.
    let mut failures = 0;
    for seed in 1..=3 {
        let report = run_seeded(4000.0, 1.0, 10, seed);
        assert_eq!(report.total.load_limited, 160, "{}", report.scheduler);
        failures += report.total.failures;
        assert!(
            report.total.timing_error_p99_deg.is_some_and(|p| p < 7.0),
            "seed {seed}: {:?}",
            report.total
        );
        for v in report
            .valves
            .iter()
            .filter(|v| v.kind == camless_engine::ValveKind::Exhaust)
        {
            assert!(v.gas_force_at_open_n <= 285.0 + 1e-6, "{}", v.valve);
        }
    }
    assert!(failures <= 1, "{failures} of 960 transitions failed");
}

#[test]
fn degraded_exhaust_events_are_flown_against_their_own_blowdown() {
    // At 4500 rpm and load 0.6 both events of every cylinder are infeasible as requested. The
    // exhaust is judged by its slow opening against the blowdown; it cannot be extended past
    // TDC with EVO kept, so it is placed earlier, against no more than the 285 N the valves
    // land against, at a limited load: every transition lands. (Timed with two 3.6 ms
    // transitions and centred, 115 of 320 failed.)
    let report = run_seeded(4500.0, 0.6, 10, 1);
    assert_eq!(report.total.degraded, 160, "{}", report.scheduler);
    assert_eq!(report.total.clearance_flags, 0, "{}", report.scheduler);
    assert_eq!(report.total.failures, 0, "{:?}", report.total);
    assert_eq!(report.total.landed, 320, "{:?}", report.total);
}

#[test]
fn exhaust_valves_open_against_the_blowdown_and_intake_valves_do_not() {
    let report = run(1500.0, 0.6, 1);
    for v in &report.valves {
        match v.kind {
            camless_engine::ValveKind::Exhaust => assert!(v.gas_force_at_open_n > 50.0),
            camless_engine::ValveKind::Intake => assert_eq!(v.gas_force_at_open_n, 0.0),
        }
        // At load 0.6 every plan flies without a pre-charge.
        assert_eq!(v.opening_precharge_ms, 0.0, "{}", v.valve);
    }
}

#[test]
fn exhaust_openings_capped_at_the_balance_flux_are_not_driven_into_the_seat() {
    // Against the blowdown the exhaust opening's plan coasts above its touch flux; uncapped, its
    // falling schedule pulled an armature that arrived slowly into the seat (0.477 m/s mean over
    // these 20 cycles before the cap, 0.343 with it, 0.368 with the near stage from 1 mm as
    // well; docs/control.md, "Balance cap").
    let report = run_seeded(1500.0, 0.6, 20, 1);
    let exhaust: Vec<usize> = report
        .valves
        .iter()
        .enumerate()
        .filter(|(_, v)| v.kind == camless_engine::ValveKind::Exhaust)
        .map(|(k, _)| k)
        .collect();
    let openings: Vec<f64> = report
        .events
        .iter()
        .filter(|e| e.kind == EventKind::Open && exhaust.contains(&e.valve_index))
        .filter_map(|e| e.contact_velocity_mps)
        .collect();
    assert_eq!(openings.len(), 160);
    let mean = openings.iter().sum::<f64>() / openings.len() as f64;
    assert!(
        mean < 0.40,
        "exhaust openings land at {mean} m/s on average"
    );
}

#[test]
fn at_full_load_every_exhaust_opening_lands() {
    // The full-load blowdown (271 N at EVO) takes more of the springs' energy than a catching
    // coil charged within the flight can put back: before the pre-charge and the near stage
    // from 1 mm (docs/control.md, "Pre-charge"), 159 of these 1600 transitions failed: exhaust
    // openings that touched at up to 1.2 m/s and bounced.
    let report = run_seeded(1500.0, 1.0, 50, 1);
    let t = &report.total;
    assert_eq!(t.transitions, 1600, "{t:?}");
    assert_eq!(t.failures, 0, "{t:?}");
    assert_eq!(t.landed, t.transitions, "{t:?}");
    for v in &report.valves {
        match v.kind {
            camless_engine::ValveKind::Exhaust => {
                assert!(
                    v.gas_planned,
                    "{} flew a plan not made for its blowdown",
                    v.valve
                );
                assert!(v.opening_precharge_ms > 0.0, "{} not pre-charged", v.valve);
            }
            camless_engine::ValveKind::Intake => assert_eq!(v.opening_precharge_ms, 0.0),
        }
    }
    let v = t.contact_velocity_mean_mps.expect("contact");
    assert!(v < 0.3, "mean contact velocity {v} m/s");
}

#[test]
fn the_simulation_is_pure_computation() {
    let src = include_str!("../src/lib.rs");
    for word in [
        "std::fs",
        "std::io",
        "Instant",
        "SystemTime",
        "println!",
        "eprint",
        "std::env",
        "std::net",
    ] {
        assert!(
            !src.contains(word),
            "crates/enginesim/src/lib.rs uses {word}"
        );
    }
}

#[test]
fn an_exhaust_opening_is_late_against_its_own_estimate_not_the_bench_deadline() {
    // Against the blowdown an exhaust opening touches the open seat about 5 ms after its
    // command, longer than the bench's 5 ms deadline; the valve expects that of itself.
    let report = run(1500.0, 0.6, 10);
    let exhaust_openings = |cycle: u64| {
        report
            .events
            .iter()
            .filter(move |e| e.cycle >= cycle && e.kind == EventKind::Open && e.gas_force_n > 0.0)
    };
    let after_bench_deadline = exhaust_openings(0)
        .filter(|e| e.release_delay_ms.unwrap_or(0.0) + e.transition_ms.unwrap_or(0.0) > 5.0)
        .count();
    let late = exhaust_openings(0).filter(|e| e.failures.late).count();
    let all = exhaust_openings(0).count();
    // A quarter of the openings or more touch after 5 ms, and far fewer are late: the valve's
    // estimates start from its own plan, not from the scheduler's 3.6 ms, so even the first
    // cycle's openings are expected that late.
    assert!(
        after_bench_deadline * 4 > all,
        "{after_bench_deadline} of {all}"
    );
    assert!(late * 4 < after_bench_deadline, "{late} late of {all}");
    assert!(!exhaust_openings(0).any(|e| e.cycle == 0 && e.failures.late));
}

#[test]
fn the_acceptance_run_lands_every_valve_every_time_on_time() {
    // Issue 4's run with `lq` (the default controller until 2026-12-24; the default's is the
    // next test): the I4 at 1500 rpm, load 0.6, 200 cycles, the paper scenario (seed 1, as
    // docs/sim.md reports it). What holds today is pinned: every transition lands, none fails,
    // the timing error p99 is within a crank degree, and each edge (at the checking lift) lies
    // between the departure and the touch. The contact velocity is not yet at the 0.1 m/s
    // asked (docs/sim.md); its bound, and the timing bound of 0.5 degrees, only catch a
    // regression (0.219 m/s and 0.261 degrees today; 0.242 m/s with `lq`'s closings at
    // 0.2 m/s, 0.254 m/s before the engine valves' softer capture and floor and their
    // self-sensing, 0.283 m/s before the exhaust openings' balance cap, 0.328 and 0.624
    // degrees timed at the seat).
    assert_the_acceptance_holds(&run_seeded(1500.0, 0.6, 200, 1), 0.23);
}

/// What holds of issue 4's acceptance run (the I4 at 1500 rpm, load 0.6, 200 cycles): every
/// transition lands, none fails, the timing error p99 is within 0.5 degrees, each edge lies
/// between the departure and the touch, every valve ends closed; and the mean contact velocity
/// is below `contact_bound_mps` (a regression bound: the 0.1 m/s asked is not met yet).
fn assert_the_acceptance_holds(report: &SimReport, contact_bound_mps: f64) {
    let t = &report.total;
    assert_eq!(t.transitions, 6400, "{t:?}");
    assert_eq!(t.landed, t.transitions, "{t:?}");
    assert_eq!(t.failures, 0, "{t:?}");
    let p99 = t.timing_error_p99_deg.expect("timing");
    assert!(p99 <= 0.5, "timing error p99 {p99} deg");
    let v = t.contact_velocity_mean_mps.expect("contact");
    assert!(v < contact_bound_mps, "mean contact velocity {v} m/s");
    for e in &report.events {
        let (Some(depart), Some(edge), Some(touch)) = (e.depart_deg, e.actual_deg, e.touch_deg)
        else {
            panic!("a landed transition without its instants: {e:?}");
        };
        assert!(depart < edge && edge < touch, "{e:?}");
    }
    assert!(
        report.valves.iter().all(|v| v.closed_at_end),
        "{:?}",
        report.valves
    );
}

#[test]
fn an_exhaust_opening_told_too_little_blowdown_is_still_pulled_in() {
    // Valve c4.ex1 (index 14, seed 1) told 5 % less blowdown than its cylinder gives: its
    // openings turn back about 0.5 mm off the open seat. The capture reaches 1 mm
    // (`LqSettings::capture_gap_m`) and, taking half the plan's speed there for a stall
    // (`capture_fraction_of_plan`), pulls every one of them in. So does the near stage, which
    // for an opening planned against gas starts at 1 mm (`LqSettings::gas_switch_gap_m`). With
    // both at 0.5 mm none of them arrives.
    use camless_engine::{OperatingPoint, ValveKind};
    use camless_enginesim::{first_planned_gas, plain_world, valve_world};
    use camless_physics::Seat;
    use camless_testbench::{Testbench, DEFAULT_METHOD};
    let index = 14;
    let point = OperatingPoint {
        rpm: 1500.0,
        load: 0.6,
    };
    let gas = first_planned_gas(&EngineConfig::default(), point, 4, index)
        .expect("plan")
        .expect("an exhaust valve's blowdown");
    let mut world = valve_world(
        &plain_world(&Scenario::paper(), 1),
        ValveKind::Exhaust,
        Some(&gas),
        &EngineConfig::default().valve_timing(),
    );
    let told = world.model_gas.profile.as_mut().expect("a profile");
    for point in told.iter_mut() {
        point.1 *= 0.95;
    }
    let defaults = camless_control::LqSettings::default();
    let openings_that_touch = |capture_gap_m: f64, gas_switch_gap_m: f64| {
        let mut config = ControllerChoice::Lq.config();
        if let camless_control::ControllerKind::Lq(s) = &mut config.kind {
            s.capture_gap_m = capture_gap_m;
            s.gas_switch_gap_m = gas_switch_gap_m;
        }
        let bench = Testbench::with_config(&world, ControllerChoice::Lq, config).expect("design");
        let mut session = bench
            .session(index as u64, DEFAULT_METHOD, Seat::Upper)
            .expect("session");
        (0..10)
            .filter_map(|_| {
                let open = session.transition(None);
                session.transition(None);
                open.contact_velocity_mps
            })
            .count()
    };
    assert_eq!(openings_that_touch(0.5e-3, 0.5e-3), 0);
    assert_eq!(openings_that_touch(defaults.capture_gap_m, 0.5e-3), 10);
    assert_eq!(openings_that_touch(0.5e-3, defaults.gas_switch_gap_m), 10);
    assert_eq!(
        openings_that_touch(defaults.capture_gap_m, defaults.gas_switch_gap_m),
        10
    );
}

/// The LQ engine at `op` along `speed`, designs from `cache`.
fn lq_with_cache(
    config: &EngineConfig,
    scenario: &Scenario,
    op: SimOptions,
    speed: &SpeedProfile,
    cache: &DesignCache,
) -> SimReport {
    simulate_speed(
        config,
        scenario,
        ControllerChoice::Lq,
        op,
        speed,
        TraceOptions::default(),
        &|_, _| {},
        cache,
    )
    .expect("simulation")
}

/// An rpm sweep designs its valves once: speeds run with one design cache give the reports of
/// speeds run each with fresh designs, byte for byte, and the cache holds one design per
/// distinct valve world (the intake valves' and the exhaust valves' for the load's blowdown).
#[test]
fn a_design_cache_shared_across_speeds_changes_no_result() {
    let config = EngineConfig::default();
    let scenario = Scenario::paper();
    let cache = DesignCache::new();
    for rpm in [1500.0, 3000.0] {
        let op = SimOptions {
            rpm,
            load: 0.6,
            cycles: 2,
            seed: 7,
        };
        let speed = SpeedProfile::Constant { rpm };
        let shared = lq_with_cache(&config, &scenario, op, &speed, &cache);
        let fresh = simulate(&config, &scenario, ControllerChoice::Lq, op).expect("simulation");
        assert_eq!(
            serde_json::to_string(&shared).expect("json"),
            serde_json::to_string(&fresh).expect("json"),
            "at {rpm} rpm"
        );
        assert_eq!(cache.len(), 2, "designs after {rpm} rpm");
    }
}

/// Along a speed ramp through the degraded range the scheduler's placement of the exhaust
/// (its EVO, its limited load) changes from cycle to cycle, and with it the blowdown: each
/// exhaust valve moves into the world of each event's gas force, designed once per distinct
/// force, keeping its plant and what it has learned. (Until this was possible such a ramp
/// was refused: one gas force per valve.)
#[test]
fn a_speed_ramp_through_the_degraded_range_flies_each_event_against_its_own_blowdown() {
    let config = EngineConfig::default();
    let scenario = Scenario::paper();
    let speed = SpeedProfile::Ramp {
        from_rpm: 3000.0,
        to_rpm: 4500.0,
        start_s: 0.0,
        duration_s: 0.3,
    };
    let op = SimOptions {
        rpm: 3000.0,
        load: 1.0,
        cycles: 12,
        seed: 1,
    };
    let cache = DesignCache::new();
    let report = lq_with_cache(&config, &scenario, op, &speed, &cache);
    assert!(
        report.total.degraded > 0 && report.total.load_limited > 0,
        "{}",
        report.scheduler
    );
    assert_eq!(report.total.failures, 0, "{:?}", report.total);
    assert_eq!(report.total.landed, report.total.transitions);
    assert!(report.valves.iter().all(|v| v.closed_at_end));
    let c1_ex1: Vec<f64> = report
        .events
        .iter()
        .filter(|e| e.valve == "c1.ex1" && e.kind == EventKind::Open)
        .map(|e| e.gas_force_n)
        .collect();
    assert_eq!(c1_ex1.len(), 12);
    assert!(
        c1_ex1.iter().all(|&f| f > 0.0 && f <= 285.0 + 1e-6),
        "{c1_ex1:?}"
    );
    let distinct = c1_ex1.iter().filter(|&&f| f != c1_ex1[0]).count();
    assert!(
        distinct > 0,
        "the blowdown changes along the ramp: {c1_ex1:?}"
    );
    // One design for the intake valves, one per distinct blowdown.
    assert!(cache.len() > 2, "{} designs", cache.len());
}

#[test]
fn the_report_says_how_far_the_scheduler_limited_the_load() {
    // 1500 rpm: the full load flown; 4000 rpm: limited; 6000 rpm: no cylinder fires.
    let low = run_seeded(1500.0, 1.0, 1, 1);
    assert_eq!(low.lowest_cylinder_load, Some(1.0));
    let limited = run_seeded(4000.0, 1.0, 1, 1);
    let load = limited.lowest_cylinder_load.expect("a firing cylinder");
    assert!((0.5..0.95).contains(&load), "{load}");
    let none = run_seeded(6000.0, 1.0, 1, 1);
    assert_eq!(none.lowest_cylinder_load, None);
    // Deactivated cylinders do not count: at load 0.2 the two firing ones carry 0.4.
    let light = run_seeded(1500.0, 0.2, 1, 1);
    assert!((light.lowest_cylinder_load.expect("firing") - 0.4).abs() < 1e-12);
}

/// The simulation's scheduler plans with the engine file's valve timing: with the fixed 5.5 ms
/// exhaust opening of before and no ceiling, the full-load exhaust at 3500 rpm is feasible
/// again (and its closings late); with the default timing it is degraded.
#[test]
fn the_scheduler_plans_with_the_engine_files_valve_timing() {
    let mut config = EngineConfig::default();
    let run = |config: &EngineConfig| {
        simulate(
            config,
            &Scenario::paper(),
            ControllerChoice::Lq,
            SimOptions {
                rpm: 3500.0,
                load: 1.0,
                cycles: 1,
                seed: 1,
            },
        )
        .expect("simulation")
    };
    assert_eq!(run(&config).total.infeasible, 8, "the 8 exhaust events");
    config.valve_timing = Some(camless_engine::ValveTimingConfig {
        transition_ms: 3.6,
        release_delay_ms: 0.2,
        exhaust_opening_ms: 5.5,
        exhaust_opening_us_per_n: 0.0,
        max_blowdown_n: 20_000.0,
    });
    assert_eq!(run(&config).total.infeasible, 0);
}

#[test]
fn on_a_160_v_rail_the_valves_plan_for_the_supply_they_measure() {
    // The drivers' rail 20 V below the 180 V the controllers' model was written for. Measured
    // (the paper scenario's supply sensor), every transition of 30 cycles lands; blind, some
    // exhaust openings, planned for volts the rail does not have, fail (seed 1: 7 in 100
    // cycles, docs/sim.md).
    let at = |toml: &str| {
        let scenario = Scenario::from_toml_str(toml).expect("scenario");
        sim_i4(&scenario, ControllerChoice::Lq, 1500.0, 0.6, 30, 1).total
    };
    let measured = at("supply_v = 160.0");
    assert_eq!(measured.failures, 0, "{measured:?}");
    assert_eq!(measured.landed, measured.transitions, "{measured:?}");
    let blind = at("supply_v = 160.0\n[sensors.supply]\nmeasured = false");
    assert!(blind.failures > 0, "{blind:?}");
}

#[test]
fn the_acceptance_run_with_the_default_learning_controller() {
    // Issue 4's run with `lq-learn`, the default controller of `camless sim` and `camless up`
    // (docs/sim.md, "Measured"): what the `lq` run above pins. The contact velocity (0.143 m/s
    // today, 0.219 with `lq`) is not yet at the 0.1 m/s asked; its bound only catches a
    // regression.
    let report = sim_i4(
        &Scenario::paper(),
        ControllerChoice::LqLearn,
        1500.0,
        0.6,
        200,
        1,
    );
    assert_the_acceptance_holds(&report, 0.155);
}

#[test]
fn a_learning_valve_learns_slowly_enough_for_its_edges_to_follow() {
    // lq-learn at 3000 rpm, load 0.6, 100 cycles: every change the learning makes to a flight
    // moves its closing edge, which the running estimates follow a cycle late. One seed's p99
    // moves by 0.2 degrees with any change to the closed loop, so the figure is the mean over
    // seeds 1-3: 1.84 degrees at the engine's learning gain of 0.3 (1.70, 1.95, 1.88), 2.17 at
    // the bench's 0.6 (2.06, 2.36, 2.09); lq: 1.29 on seed 1.
    let runs: Vec<_> = (1..=3)
        .map(|seed| {
            sim_i4(
                &Scenario::paper(),
                ControllerChoice::LqLearn,
                3000.0,
                0.6,
                100,
                seed,
            )
            .total
        })
        .collect();
    for t in &runs {
        assert_eq!(t.failures, 0, "{t:?}");
    }
    let mean = |f: &dyn Fn(&camless_enginesim::Figures) -> Option<f64>| {
        runs.iter().map(|t| f(t).expect("measured")).sum::<f64>() / runs.len() as f64
    };
    let p99 = mean(&|t| t.timing_error_p99_deg);
    assert!(p99 < 2.0, "timing error p99 {p99} deg, mean of seeds 1-3");
    let v = mean(&|t| t.contact_velocity_mean_mps);
    assert!(v < 0.155, "mean contact velocity {v} m/s");
}

#[test]
fn a_valve_memory_goes_back_into_a_new_valve_as_it_was_saved() {
    // What a valve process writes and the process that replaces it reads (docs/service.md,
    // "Valve memory"): the running estimates against the plans and the learned table.
    use camless_control::LearnedTable;
    use camless_engine::Crank;
    use camless_enginesim::{plain_world, valve_bench, MemoryError, ValveMemory, ValveRunner};
    let plain = plain_world(&Scenario::paper(), 1);
    let designs = DesignCache::new();
    let (bench, _) = valve_bench(&plain, &plain, ControllerChoice::LqLearn, &designs).expect("ok");
    let runner = |name: &str| {
        ValveRunner::new(
            &bench,
            0,
            name,
            Crank::constant(1500.0).expect("ok"),
            0.0,
            12e-3,
            0.15e-3,
        )
        .expect("ok")
    };
    let fresh = runner("c1.in1").memory();
    assert_eq!(fresh.controller, "lq-learn");
    assert_eq!(fresh.opening.edge_ms, 0.0, "a new valve is on its plans");
    assert_eq!(fresh.learned, LearnedTable::default());

    let mut saved = fresh.clone();
    saved.opening.release_ms = 0.031;
    saved.opening.transition_ms = -0.25;
    saved.closing.edge_ms = 0.4;
    saved.learned.towards_lower.flux_offset_wb = -2.5e-3;
    saved.learned.towards_lower.cycles = 40;
    let text = toml::to_string(&saved).expect("ok");
    let read: ValveMemory = toml::from_str(&text).expect("ok");
    let mut next = runner("c1.in1");
    next.restore(&read).expect("ok");
    let back = next.memory();
    assert!((back.opening.release_ms - 0.031).abs() < 1e-9, "{back:?}");
    assert!((back.opening.transition_ms + 0.25).abs() < 1e-9, "{back:?}");
    assert!((back.closing.edge_ms - 0.4).abs() < 1e-9, "{back:?}");
    assert_eq!(back.learned, saved.learned);
    // The estimates a command is timed by moved with it.
    let planned_ms = runner("c1.in1").learned().open_release_delay_ms;
    assert!((next.learned().open_release_delay_ms - planned_ms - 0.031).abs() < 1e-9);

    // Refused: another valve's, another controller's, an estimate far off its plan.
    let other = runner("c1.in2").restore(&read);
    assert!(matches!(other, Err(MemoryError::Valve { .. })), "{other:?}");
    let mut seeded = read.clone();
    seeded.plant_seed = 2;
    assert!(matches!(
        runner("c1.in1").restore(&seeded),
        Err(MemoryError::Plant { .. })
    ));
    let mut wrong = read.clone();
    wrong.controller = "lq".into();
    assert!(matches!(
        runner("c1.in1").restore(&wrong),
        Err(MemoryError::Controller { .. })
    ));
    let mut far = read.clone();
    far.closing.transition_ms = f64::NAN;
    let err = runner("c1.in1").restore(&far).expect_err("refused");
    assert!(err.to_string().contains("closing.transition_ms"), "{err}");
    let mut old = read;
    old.version = 0;
    assert!(matches!(
        runner("c1.in1").restore(&old),
        Err(MemoryError::Version { .. })
    ));
}
