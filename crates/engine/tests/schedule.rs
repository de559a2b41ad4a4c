//! Scheduler: early-IVC load map, deactivation, feasibility at the current speed, the stated
//! degradation, counters, issue ahead of time.
#![allow(clippy::unwrap_used)]

use camless_engine::{
    check_event, deg_to_s, max_feasible_rpm, BeyondCatchRule, Blowdown, Crank, Degrade, Diagnostic,
    EngineConfig, EventAction, Infeasible, OperatingPoint, Resolution, ScheduleError, Scheduler,
    ValveCommand, ValveKind, ValveTiming,
};

fn scheduler(config: EngineConfig) -> Scheduler {
    Scheduler::new(config, ValveTiming::default()).unwrap()
}

/// The timing of the placement geometry's tests: a 5.5 ms exhaust opening whatever the
/// blowdown, and no blowdown ceiling, so that every infeasible event is degraded by its rule.
fn fixed_opening() -> ValveTiming {
    ValveTiming::default().with_fixed_exhaust_opening(5.5e-3)
}

fn fixed_scheduler(config: EngineConfig) -> Scheduler {
    Scheduler::new(config, fixed_opening()).unwrap()
}

fn at(rpm: f64, load: f64) -> OperatingPoint {
    OperatingPoint { rpm, load }
}

#[test]
fn load_to_ivc_is_monotone_and_hits_its_endpoints() {
    let c = EngineConfig::default();
    let [lo, hi] = c.strategy.early_ivc.load_range;
    let early = c.strategy.early_ivc.ivc_at_low_load_deg;
    assert_eq!(c.ivc_for_load(lo), early);
    assert_eq!(c.ivc_for_load(0.0), early);
    assert_eq!(c.ivc_for_load(hi), c.timing.ivc_deg);
    assert_eq!(c.ivc_for_load(1.0), c.timing.ivc_deg);
    let mut last = f64::NEG_INFINITY;
    for k in 0..=1000 {
        let ivc = c.ivc_for_load(k as f64 / 1000.0);
        assert!(ivc >= last, "non-decreasing");
        assert!(ivc > c.timing.ivo_deg && ivc <= c.timing.ivc_deg);
        last = ivc;
    }
    // Linear between the endpoints: half way in load is half way in angle.
    let mid = c.ivc_for_load(0.5 * (lo + hi));
    assert!((mid - 0.5 * (early + c.timing.ivc_deg)).abs() < 1e-9);
}

#[test]
fn the_plan_follows_base_timing_and_the_load_map() {
    let c = EngineConfig::default();
    let s = scheduler(c.clone());
    let plan = s.plan(3, at(1500.0, 0.6)).unwrap();
    assert_eq!(plan.commands.len(), 16);
    assert!(plan.diagnostics.is_empty());
    assert_eq!(plan.issue_deg, 3.0 * 720.0 - c.strategy.lookahead_deg);
    for cmd in &plan.commands {
        let phase = c.phase_deg(cmd.valve.cylinder).unwrap();
        assert_eq!(cmd.tdc_deg, 3.0 * 720.0 + phase);
        let (open, close) = match cmd.valve.kind {
            ValveKind::Intake => (c.timing.ivo_deg, c.ivc_for_load(0.6)),
            ValveKind::Exhaust => (c.timing.evo_deg, c.timing.evc_deg),
        };
        assert!(
            (cmd.open_deg - cmd.tdc_deg - open).abs() < 1e-9,
            "{}",
            cmd.valve
        );
        assert!(
            (cmd.close_deg - cmd.tdc_deg - close).abs() < 1e-9,
            "{}",
            cmd.valve
        );
        assert_eq!(cmd.action, EventAction::AsRequested);
        assert!(cmd.issue_deg < cmd.open_deg);
        assert_eq!(cmd.gas.is_some(), cmd.valve.kind == ValveKind::Exhaust);
    }
    // Commands come in valve index order.
    let idx: Vec<usize> = plan.commands.iter().map(|c| c.valve_index).collect();
    assert_eq!(idx, (0..16).collect::<Vec<_>>());
}

#[test]
fn deactivated_cylinders_produce_no_events() {
    // By list: cylinder 3 always off.
    let mut c = EngineConfig::default();
    c.strategy.deactivation.always = vec![3];
    let mut s = scheduler(c);
    let plan = s.plan_cycle(0, at(1500.0, 0.6)).unwrap();
    assert_eq!(plan.deactivated, vec![false, false, true, false]);
    assert_eq!(plan.commands.len(), 12);
    assert!(plan.commands.iter().all(|x| x.valve.cylinder != 3));
    assert_eq!(plan.cylinder_load[2], 0.0);
    assert!((plan.cylinder_load[0] - 0.8).abs() < 1e-12, "4/3 of 0.6");
    assert_eq!(s.diagnostics().total.events, 12);

    // By load threshold: cylinders 2 and 3 below 25 % load, the others carry the load.
    let s = scheduler(EngineConfig::default());
    let low = s.plan(0, at(1500.0, 0.2)).unwrap();
    assert_eq!(low.deactivated, vec![false, true, true, false]);
    assert_eq!(low.commands.len(), 8);
    assert!(low
        .commands
        .iter()
        .all(|x| x.valve.cylinder == 1 || x.valve.cylinder == 4));
    assert!((low.cylinder_load[0] - 0.4).abs() < 1e-12);
    let ivc = low
        .commands
        .iter()
        .find(|x| x.valve.kind == ValveKind::Intake)
        .unwrap();
    let c = EngineConfig::default();
    assert!((ivc.close_deg - ivc.tdc_deg - c.ivc_for_load(0.4)).abs() < 1e-9);
    let high = s.plan(0, at(1500.0, 0.25)).unwrap();
    assert_eq!(
        high.commands.len(),
        16,
        "at the threshold every cylinder fires"
    );
}

#[test]
fn with_a_fixed_exhaust_opening_6000_rpm_events_are_infeasible_counted_and_degraded() {
    let c = EngineConfig::default();
    let timing = fixed_opening();
    let dwell_s = c.strategy.min_dwell_ms * 1e-3;
    let min_s = |kind| timing.min_event_s(kind, dwell_s, 0.0);
    assert!(
        (min_s(ValveKind::Intake) - 7.9e-3).abs() < 1e-15,
        "2 x 3.6 + 0.2 + 0.5 ms"
    );
    assert!(
        (min_s(ValveKind::Exhaust) - 9.8e-3).abs() < 1e-15,
        "5.5 + 3.6 + 0.2 + 0.5 ms"
    );
    let mut s = fixed_scheduler(c.clone());
    for cycle in 0..10 {
        let plan = s.plan_cycle(cycle, at(6000.0, 1.0)).unwrap();
        assert_eq!(plan.commands.len(), 16, "degraded, not dropped");
        for cmd in &plan.commands {
            assert_eq!(cmd.action, EventAction::Degraded, "{}", cmd.valve);
            // The shortest feasible event: 7.9 ms = 284.4 deg (intake), 9.8 ms = 352.8 deg
            // (exhaust) at 6000 rpm.
            let needed = min_s(cmd.valve.kind);
            assert!((deg_to_s(cmd.duration_deg(), 6000.0) - needed).abs() < 1e-12);
            let (open, close) = (cmd.open_deg - cmd.tdc_deg, cmd.close_deg - cmd.tdc_deg);
            match cmd.valve.kind {
                // hold_tdc_edge: IVO kept, IVC as early as feasible.
                ValveKind::Intake => assert!((open - c.timing.ivo_deg).abs() < 1e-9),
                // hold_bdc_edge: extended across TDC as far as the piston allows, so between
                // the EVO-kept and the EVC-kept placements.
                ValveKind::Exhaust => {
                    assert!(open <= c.timing.evo_deg + 1e-9 && close >= c.timing.evc_deg - 1e-9);
                }
            }
            assert!(!cmd.clearance.interferes, "{}", cmd.valve);
        }
        assert_eq!(plan.diagnostics.len(), 16);
        for d in &plan.diagnostics {
            let Diagnostic::Infeasible {
                requested_ms,
                min_ms,
                resolution,
                ..
            } = d
            else {
                panic!("{d}");
            };
            assert!(requested_ms < min_ms);
            assert!(matches!(resolution, Resolution::Degraded { .. }));
            assert!(d.to_string().contains("infeasible at 6000 rpm"), "{d}");
        }
    }
    let t = s.diagnostics().total;
    assert_eq!(
        (t.events, t.infeasible, t.degraded, t.skipped, t.clearance),
        (160, 160, 160, 0, 0)
    );
    assert!(s.diagnostics().per_valve.iter().all(|v| v.infeasible == 10));
    assert_eq!(
        s.diagnostics().to_string(),
        "10 cycles, 160 valve events: 160 infeasible (160 degraded, 0 skipped), 0 at a limited load, 0 clearance flags"
    );
}

#[test]
fn at_2000_rpm_no_load_only_the_short_early_ivc_intake_is_infeasible() {
    // At low load the early-IVC intake event is short: infeasible already at 2000 rpm, while
    // the full-load exhaust stays feasible there.
    let s = scheduler(EngineConfig::default());
    let plan = s.plan(0, at(2000.0, 0.0)).unwrap();
    let infeasible: Vec<_> = plan
        .diagnostics
        .iter()
        .map(|d| match d {
            Diagnostic::Infeasible { valve, .. } => *valve,
            Diagnostic::LoadLimited { valve, .. } => panic!("load limited {valve}"),
            Diagnostic::Clearance { valve, .. } => panic!("clearance {valve}"),
        })
        .collect();
    assert_eq!(
        infeasible.len(),
        4,
        "two intake valves of each of the two firing cylinders"
    );
    assert!(infeasible.iter().all(|v| v.kind == ValveKind::Intake));
}

#[test]
fn at_1500_rpm_no_event_is_infeasible_at_any_load() {
    let mut s = scheduler(EngineConfig::default());
    for k in 0..=20 {
        let plan = s.plan_cycle(k, at(1500.0, k as f64 / 20.0)).unwrap();
        assert!(
            plan.diagnostics.is_empty(),
            "load {}: {:?}",
            k as f64 / 20.0,
            plan.diagnostics
        );
        assert!(plan
            .commands
            .iter()
            .all(|x| x.action == EventAction::AsRequested));
    }
    let t = s.diagnostics().total;
    assert_eq!(
        (t.infeasible, t.degraded, t.skipped, t.clearance),
        (0, 0, 0, 0)
    );
}

#[test]
fn the_feasibility_limit_matches_the_anchor() {
    // anchors.md section 3: a 240 deg intake event at 3.42 ms per transition stops being
    // feasible near 5800 rpm (two transitions only).
    let limit = max_feasible_rpm(240.0, 2.0 * 3.42e-3);
    assert!((5800.0..5900.0).contains(&limit), "{limit}");
    // The same rule in the scheduler: feasible just below the limit of the I4's full-load
    // intake event, infeasible just above.
    let c = EngineConfig::default();
    let min_s =
        ValveTiming::default().min_event_s(ValveKind::Intake, c.strategy.min_dwell_ms * 1e-3, 0.0);
    let limit = max_feasible_rpm(c.timing.ivc_deg - c.timing.ivo_deg, min_s);
    // (At full load the default timing limits the load from 3100 rpm, which moves IVC.)
    let s = fixed_scheduler(c);
    let intake_ok = |rpm: f64| {
        let plan = s.plan(0, at(rpm, 1.0)).unwrap();
        plan.commands
            .iter()
            .filter(|x| x.valve.kind == ValveKind::Intake)
            .all(|x| x.action == EventAction::AsRequested)
    };
    assert!(intake_ok(limit - 1.0));
    assert!(!intake_ok(limit + 1.0));
}

#[test]
fn faster_learned_transitions_make_6000_rpm_feasible() {
    let mut s = scheduler(EngineConfig::default());
    s.set_valve_timing(ValveTiming {
        transition_s: 2.0e-3,
        release_delay_s: 0.2e-3,
        exhaust_opening_s: 2.0e-3,
        exhaust_opening_s_per_n: 0.0,
        max_blowdown_n: 285.0,
    })
    .unwrap();
    let plan = s.plan(0, at(6000.0, 1.0)).unwrap();
    assert!(plan.diagnostics.is_empty(), "4.7 ms < 215 deg = 5.97 ms");
    let err = s
        .set_valve_timing(ValveTiming {
            transition_s: 0.0,
            ..ValveTiming::default()
        })
        .unwrap_err();
    assert!(
        err.to_string().contains("valve_timing.transition_s") && err.to_string().contains("got 0"),
        "{err}"
    );
}

fn with_rule(rule: Degrade) -> EngineConfig {
    let mut c = EngineConfig::default();
    c.strategy.infeasible = Infeasible {
        intake: rule,
        exhaust: rule,
    };
    c
}

#[test]
fn the_skip_rule_closes_the_cylinder_for_the_cycle() {
    let mut s = fixed_scheduler(with_rule(Degrade::Skip));
    let plan = s.plan_cycle(0, at(6000.0, 1.0)).unwrap();
    assert!(plan.commands.is_empty());
    assert_eq!(plan.skipped, vec![true; 4]);
    assert!(plan.diagnostics.iter().all(|d| matches!(
        d,
        Diagnostic::Infeasible {
            resolution: Resolution::Skipped,
            ..
        }
    )));
    let t = s.diagnostics().total;
    assert_eq!(
        (t.events, t.infeasible, t.degraded, t.skipped),
        (16, 16, 0, 16)
    );
    // Only the short early-IVC intake is infeasible at 2000 rpm and no load, yet the whole
    // cylinder stays closed (no exhaust opening without the intake that follows it).
    let plan = s.plan_cycle(1, at(2000.0, 0.0)).unwrap();
    assert!(plan.commands.is_empty());
    assert_eq!(plan.skipped, vec![true, false, false, true]);
    assert_eq!(plan.deactivated, vec![false, true, true, false]);
}

#[test]
fn the_centred_rule_keeps_the_middle_of_the_event() {
    let c = with_rule(Degrade::Centred);
    let s = fixed_scheduler(c.clone());
    let plan = s.plan(0, at(6000.0, 1.0)).unwrap();
    for cmd in &plan.commands {
        let mid_flown = 0.5 * (cmd.open_deg + cmd.close_deg);
        let mid_req = 0.5 * (cmd.requested_open_deg + cmd.requested_close_deg);
        assert!((mid_flown - mid_req).abs() < 1e-9, "{}", cmd.valve);
        assert!(cmd.open_deg < cmd.requested_open_deg && cmd.close_deg > cmd.requested_close_deg);
    }
}

#[test]
fn hold_tdc_edge_never_adds_a_clearance_flag_where_centred_does() {
    // At 6000 rpm and light load the early-IVC intake (90 deg requested, 284 deg needed) centred
    // would open 90 deg before TDC, into the rising piston.
    let centred = fixed_scheduler(with_rule(Degrade::Centred))
        .plan(0, at(6000.0, 0.1))
        .unwrap();
    assert!(centred.diagnostics.iter().any(
        |d| matches!(d, Diagnostic::Clearance { valve, .. } if valve.kind == ValveKind::Intake)
    ));
    let mut held = fixed_scheduler(EngineConfig::default());
    for rpm in (800..=6500).step_by(100) {
        for load in [0.0, 0.1, 0.2, 0.3, 0.6, 1.0] {
            held.plan_cycle(0, at(rpm as f64, load)).unwrap();
        }
    }
    assert_eq!(
        held.diagnostics().total.clearance,
        0,
        "{}",
        held.diagnostics()
    );
    assert!(held.diagnostics().total.degraded > 0);
}

#[test]
fn an_exhaust_event_is_judged_by_its_own_slower_opening() {
    // At 3500 rpm the 218 deg exhaust event lasts 10.38 ms: long enough for two 3.6 ms
    // transitions (7.9 ms), not for an opening against the full-load blowdown (271 N: 7.45 ms,
    // 11.75 ms in all). The full-load intake event (213 deg, 10.14 ms) is feasible.
    let c = EngineConfig::default();
    let plan = scheduler(c.clone()).plan(0, at(3500.0, 1.0)).unwrap();
    for cmd in &plan.commands {
        let expected = match cmd.valve.kind {
            ValveKind::Intake => EventAction::AsRequested,
            ValveKind::Exhaust => EventAction::Degraded,
        };
        assert_eq!(cmd.action, expected, "{}", cmd.valve);
    }
    let blowdown_n = Blowdown::at_evo(&c, 1.0, c.timing.evo_deg).force_at_evo_n();
    let limit = max_feasible_rpm(
        c.timing.evc_deg - c.timing.evo_deg,
        ValveTiming::default().min_event_s(
            ValveKind::Exhaust,
            c.strategy.min_dwell_ms * 1e-3,
            blowdown_n,
        ),
    );
    assert!((3090.0..3100.0).contains(&limit), "{limit}");
}

#[test]
fn hold_bdc_edge_keeps_evo_where_the_piston_allows_and_moves_it_least_where_not() {
    let c = EngineConfig::default();
    let s = fixed_scheduler(c.clone());
    let exhaust = |rpm: f64| -> Vec<ValveCommand> {
        s.plan(0, at(rpm, 0.6))
            .unwrap()
            .commands
            .into_iter()
            .filter(|x| x.valve.kind == ValveKind::Exhaust)
            .collect()
    };
    // 4500 rpm: EVC moves 48 deg past the requested 358 deg, still clear of the piston.
    for cmd in exhaust(4500.0) {
        assert_eq!(cmd.action, EventAction::Degraded);
        assert!((cmd.open_deg - cmd.tdc_deg - c.timing.evo_deg).abs() < 1e-9);
        assert!(!cmd.clearance.interferes);
    }
    let t = ValveTiming::default().transition_s;
    // 6000 rpm: EVO kept would hold the valve open into the piston at TDC; the event moves
    // earlier until it clears, by less than the centred rule moves its EVO.
    for cmd in exhaust(6000.0) {
        let open = cmd.open_deg - cmd.tdc_deg;
        let (o, cl) = (open, open + cmd.duration_deg());
        assert!(
            check_event(
                &c,
                c.timing.evo_deg,
                c.timing.evo_deg + cmd.duration_deg(),
                6000.0,
                t
            )
            .interferes
        );
        assert!(!cmd.clearance.interferes);
        let centred_open = 0.5 * (c.timing.evo_deg + c.timing.evc_deg) - 0.5 * cmd.duration_deg();
        assert!(centred_open < o && o < c.timing.evo_deg, "{o}");
        // The least move: a tenth of a degree later would interfere.
        assert!(check_event(&c, o + 0.1, cl + 0.1, 6000.0, t).interferes);
    }
}

#[test]
fn poll_issues_each_cycle_once_lookahead_degrees_ahead() {
    let c = EngineConfig::default();
    let lookahead = c.strategy.lookahead_deg;
    let mut s = scheduler(c);
    let crank = Crank::constant(3000.0).unwrap();
    let mut issued = Vec::new();
    let mut t = 0.0;
    while t < 0.2 {
        let state = crank.state_at(t);
        while let Some(plan) = s.poll(&state, 0.6).unwrap() {
            assert!(state.angle_deg >= plan.issue_deg);
            for cmd in &plan.commands {
                assert!(
                    cmd.open_deg - state.angle_deg > 0.0,
                    "issued before the valve opens"
                );
            }
            issued.push((plan.cycle, state.angle_deg));
        }
        t += 1e-4;
    }
    // 0.2 s at 3000 rpm = 3600 deg: cycles 0..=5 (cycle 5 is issued at 3240 deg).
    let cycles: Vec<u64> = issued.iter().map(|(c, _)| *c).collect();
    assert_eq!(cycles, vec![0, 1, 2, 3, 4, 5]);
    for &(cycle, angle) in &issued[1..] {
        let due = 720.0 * cycle as f64 - lookahead;
        assert!(
            angle >= due && angle < due + 2.0,
            "cycle {cycle} issued at {angle}"
        );
    }
    assert_eq!(s.next_cycle(), 6);
    assert_eq!(s.diagnostics().cycles, 6);
}

#[test]
fn bad_operating_points_are_errors_not_panics() {
    let s = scheduler(EngineConfig::default());
    let err = s.plan(0, at(9000.0, 0.5)).unwrap_err();
    assert!(matches!(err, ScheduleError::OutOfRange { ref field, .. } if field == "rpm"));
    assert!(
        err.to_string().contains("got 9000") && err.to_string().contains("800..=6500 rpm"),
        "{err}"
    );
    let err = s.plan(0, at(1500.0, 1.5)).unwrap_err();
    assert!(
        err.to_string().contains("load") && err.to_string().contains("got 1.5"),
        "{err}"
    );
    let err = s.plan(0, at(f64::NAN, 0.5)).unwrap_err();
    assert!(err.to_string().contains("got NaN"), "{err}");
    let bad = EngineConfig {
        cylinders: 3,
        ..EngineConfig::default()
    };
    assert!(matches!(
        Scheduler::new(bad, ValveTiming::default()),
        Err(ScheduleError::Config(_))
    ));
}

#[test]
fn plans_are_deterministic() {
    let a = scheduler(EngineConfig::default())
        .plan(7, at(4321.0, 0.37))
        .unwrap();
    let b = scheduler(EngineConfig::default())
        .plan(7, at(4321.0, 0.37))
        .unwrap();
    assert_eq!(a, b);
}

/// The plan's exhaust commands.
fn exhaust_commands(plan: &camless_engine::CyclePlan) -> Vec<&ValveCommand> {
    plan.commands
        .iter()
        .filter(|x| x.valve.kind == ValveKind::Exhaust)
        .collect()
}

/// Every flown exhaust event is long enough for the blowdown at its own EVO, which is within
/// the ceiling.
fn assert_exhaust_long_enough_for_its_own_blowdown(
    c: &EngineConfig,
    plan: &camless_engine::CyclePlan,
) {
    let timing = ValveTiming::default();
    let dwell_s = c.strategy.min_dwell_ms * 1e-3;
    for cmd in exhaust_commands(plan) {
        let gas = cmd.gas.unwrap().force_at_evo_n();
        assert!(
            gas <= timing.max_blowdown_n + 1e-9,
            "{}: {gas} N",
            cmd.valve
        );
        let needed = timing.min_event_s(ValveKind::Exhaust, dwell_s, gas);
        let flown = deg_to_s(cmd.duration_deg(), plan.op.rpm);
        assert!(
            flown >= needed - 1e-12,
            "{}: {flown} s < {needed} s",
            cmd.valve
        );
        assert!(!cmd.clearance.interferes, "{}", cmd.valve);
    }
}

#[test]
fn where_the_blowdown_would_need_an_earlier_evo_than_the_valves_catch_the_load_is_limited() {
    // 4000 rpm, full load: the exhaust event against 271 N needs 11.75 ms (282 deg), which
    // cannot cross TDC past the piston; moved earlier, its EVO meets more than 285 N. The
    // cylinders run at the most load whose event can be placed.
    let c = EngineConfig::default();
    let mut s = scheduler(c.clone());
    let plan = s.plan_cycle(0, at(4000.0, 1.0)).unwrap();
    assert_eq!(plan.commands.len(), 16, "limited, not skipped");
    assert!(plan.skipped.iter().all(|s| !s));
    for &load in &plan.cylinder_load {
        assert!((0.5..0.95).contains(&load), "{load}");
    }
    let limited: Vec<_> = plan
        .diagnostics
        .iter()
        .filter_map(|d| match *d {
            Diagnostic::LoadLimited {
                requested_load,
                load,
                ..
            } => Some((requested_load, load)),
            _ => None,
        })
        .collect();
    assert_eq!(limited.len(), 16, "one per valve");
    assert!(limited
        .iter()
        .all(|&(asked, load)| asked == 1.0 && load == plan.cylinder_load[0]));
    assert_exhaust_long_enough_for_its_own_blowdown(&c, &plan);
    // The limit is the most: a little more load and the event cannot be placed.
    let gas = plan
        .commands
        .iter()
        .find_map(|x| x.gas)
        .unwrap()
        .force_at_evo_n();
    assert!(
        gas > 0.97 * ValveTiming::default().max_blowdown_n,
        "{gas} N"
    );
    assert_eq!(s.diagnostics().total.load_limited, 16);
    assert!(plan.diagnostics[0]
        .to_string()
        .contains("cylinder load limited from 1.000 to"));
}

#[test]
fn at_6000_rpm_no_exhaust_event_can_be_placed_and_every_cylinder_is_skipped() {
    // Even at no load the 8.9 ms exhaust event must move EVO so early that its blowdown needs
    // a longer event again: no placement converges within the ceiling.
    let mut s = scheduler(EngineConfig::default());
    for load in [1.0, 0.6, 0.0] {
        let plan = s.plan_cycle(0, at(6000.0, load)).unwrap();
        assert!(plan.commands.is_empty(), "load {load}");
        for d in &plan.diagnostics {
            let Diagnostic::Infeasible {
                valve,
                resolution,
                blowdown_n,
                ..
            } = *d
            else {
                panic!("{d}");
            };
            match valve.kind {
                ValveKind::Exhaust => {
                    assert!(
                        matches!(resolution, Resolution::BeyondCatch { max_n } if max_n == 285.0)
                    );
                    assert!(blowdown_n > 0.0);
                    assert!(d.to_string().contains("against"), "{d}");
                }
                ValveKind::Intake => assert_eq!(resolution, Resolution::Skipped),
            }
        }
    }
    let t = s.diagnostics().total;
    assert_eq!((t.degraded, t.skipped), (0, t.events));
    assert!(t.events > 0);
}

#[test]
fn the_skip_rule_for_beyond_catch_closes_the_cylinder_instead_of_limiting_its_load() {
    let mut c = EngineConfig::default();
    c.strategy.beyond_catch = BeyondCatchRule::Skip;
    let plan = scheduler(c).plan(0, at(4000.0, 1.0)).unwrap();
    assert!(plan.commands.is_empty());
    assert_eq!(plan.cylinder_load, vec![1.0; 4]);
    assert!(plan.diagnostics.iter().any(|d| matches!(
        d,
        Diagnostic::Infeasible {
            resolution: Resolution::BeyondCatch { .. },
            ..
        }
    )));
}

#[test]
fn at_3500_rpm_and_full_load_the_slower_exhaust_opening_is_degraded_and_long_enough() {
    // Until the opening grew with the blowdown (a fixed 5.5 ms), this event was called feasible
    // and its closing came late behind the 7.5 ms opening, unreported.
    let c = EngineConfig::default();
    let plan = scheduler(c.clone()).plan(0, at(3500.0, 1.0)).unwrap();
    assert!(plan.cylinder_load.iter().all(|&l| l == 1.0));
    let exhaust = exhaust_commands(&plan);
    assert_eq!(exhaust.len(), 8);
    for cmd in &exhaust {
        assert_eq!(cmd.action, EventAction::Degraded);
        // hold_bdc_edge: EVO kept, the piston allows EVC later.
        assert!((cmd.open_deg - cmd.tdc_deg - c.timing.evo_deg).abs() < 1e-9);
    }
    assert!(!fixed_scheduler(c.clone())
        .plan(0, at(3500.0, 1.0))
        .unwrap()
        .diagnostics
        .iter()
        .any(|d| matches!(d, Diagnostic::Infeasible { valve, .. } if valve.kind == ValveKind::Exhaust)));
    assert_exhaust_long_enough_for_its_own_blowdown(&c, &plan);
}

#[test]
fn a_requested_evo_beyond_the_ceiling_opens_later_where_the_expanding_gas_allows() {
    // The V8 at full load: 311 N at EVO 140 over its 30 mm heads. EVO moves later, to where
    // the cylinder's pressure has fallen to the ceiling; EVC is kept at 1500 rpm.
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/config/v8.toml"
    ))
    .unwrap();
    let c = EngineConfig::from_toml_str(&text).unwrap();
    let plan = scheduler(c.clone()).plan(0, at(1500.0, 1.0)).unwrap();
    let exhaust = exhaust_commands(&plan);
    assert_eq!(exhaust.len(), 16);
    for cmd in &exhaust {
        let evo = cmd.open_deg - cmd.tdc_deg;
        assert_eq!(cmd.action, EventAction::Degraded);
        assert!(
            evo > c.timing.evo_deg && evo < c.timing.evo_deg + 20.0,
            "{evo}"
        );
        assert!((cmd.close_deg - cmd.requested_close_deg).abs() < 1e-9);
        let gas = cmd.gas.unwrap().force_at_evo_n();
        assert!((gas - 285.0).abs() < 0.01, "{gas} N");
    }
    assert!(plan.diagnostics.iter().any(|d| matches!(
        *d,
        Diagnostic::Infeasible { blowdown_n, resolution: Resolution::Degraded { .. }, .. } if blowdown_n > 300.0
    )));
    assert_exhaust_long_enough_for_its_own_blowdown(&c, &plan);
}

/// The scheduler keeps its exhaust placements and load limits between plans; a plan made from
/// them is the plan a fresh scheduler makes, at every speed of a sweep and again after it.
#[test]
fn remembered_placements_give_the_plans_of_a_fresh_scheduler() {
    let c = EngineConfig::default();
    let kept = scheduler(c.clone());
    let speeds = [1500.0, 3500.0, 4000.0, 5000.0, 6000.0];
    let first: Vec<_> = speeds
        .iter()
        .map(|&rpm| kept.plan(3, at(rpm, 1.0)).unwrap())
        .collect();
    for (k, &rpm) in speeds.iter().enumerate().rev() {
        let again = kept.plan(3, at(rpm, 1.0)).unwrap();
        let fresh = scheduler(c.clone()).plan(3, at(rpm, 1.0)).unwrap();
        assert_eq!(again, fresh, "{rpm} rpm");
        assert_eq!(first[k], fresh, "{rpm} rpm");
    }
    // A clone carries what it remembered and plans the same.
    assert_eq!(kept.clone().plan(3, at(4000.0, 1.0)).unwrap(), first[2]);
}
