//! Integrator accuracy: RK4 order by step halving, Dormand-Prince error control, energy
//! conservation with exact seat events (elastic bounces), and event times against closed forms.
#![allow(clippy::unwrap_used)]

use camless_physics::{Actuator, ActuatorParams, ActuatorState, Method, PlantInput, SeatEvent};

/// Springs and mass only: no damping, friction or magnet current, elastic seats.
fn conservative() -> ActuatorParams {
    let mut p = ActuatorParams::default();
    p.mechanical.damping_n_s_per_m = 0.0;
    p.mechanical.friction_n = 0.0;
    p.mechanical.restitution = 1.0;
    p
}

/// A smooth driven problem (both coils energised, no contact) for the order test.
fn driven_position(method: Method, t_end: f64) -> [f64; 3] {
    let mut p = ActuatorParams::default();
    p.mechanical.friction_n = 0.0;
    let mut a = Actuator::new(p, ActuatorState::free(1.0e-3, 0.5), method);
    let u = PlantInput {
        voltage_upper_v: 60.0,
        voltage_lower_v: 20.0,
        gas_force_n: 0.0,
        blowdown_tau_s: 0.0,
    };
    a.advance(t_end, &u);
    assert!(
        a.state.position_m.abs() < 3.9e-3,
        "must stay clear of the seats"
    );
    [
        a.state.position_m,
        a.state.velocity_mps,
        a.state.current_upper_a,
    ]
}

#[test]
fn rk4_is_fourth_order_by_step_halving() {
    let t = 1.0e-3;
    let reference = driven_position(
        Method::DormandPrince {
            tolerance: 1e-13,
            max_step_s: 1e-6,
        },
        t,
    );
    let err = |h: f64| {
        let y = driven_position(Method::Rk4 { step_s: h }, t);
        ((y[0] - reference[0]) / 4e-3).abs()
            + (y[1] - reference[1]).abs()
            + (y[2] - reference[2]).abs()
    };
    let (e1, e2, e3) = (err(20e-6), err(10e-6), err(5e-6));
    let (r1, r2) = (e1 / e2, e2 / e3);
    assert!(
        (12.0..=20.0).contains(&r1),
        "error ratio {r1} (errors {e1:e}, {e2:e})"
    );
    assert!(
        (12.0..=20.0).contains(&r2),
        "error ratio {r2} (errors {e2:e}, {e3:e})"
    );
}

#[test]
fn dormand_prince_error_follows_tolerance() {
    let t = 1.0e-3;
    let reference = driven_position(Method::Rk4 { step_s: 0.1e-6 }, t);
    let err = |tol: f64| {
        let y = driven_position(
            Method::DormandPrince {
                tolerance: tol,
                max_step_s: 1e-3,
            },
            t,
        );
        ((y[0] - reference[0]) / 4e-3).abs()
    };
    let (coarse, fine) = (err(1e-3), err(1e-8));
    assert!(coarse < 1e-2, "coarse error {coarse:e}");
    assert!(
        fine < coarse / 100.0,
        "tightening the tolerance must help: {coarse:e} -> {fine:e}"
    );
}

/// Elastic bounces between the seats for 50 ms: mechanical energy is conserved, and each
/// contact velocity equals the closed form sqrt(v0^2 - w^2 z0^2), which only holds if the touch
/// is located exactly inside the step.
fn bounce_run(method: Method) -> (f64, Vec<(f64, f64)>, f64) {
    let p = conservative();
    let v0 = 6.0;
    let mut a = Actuator::new(p, ActuatorState::free(0.0, v0), method);
    let e0 = a.mechanical_energy_j();
    let mut touches = Vec::new();
    for _ in 0..5000 {
        for e in a.advance(10e-6, &PlantInput::default()).iter() {
            if let SeatEvent::Touch {
                time_s,
                impact_velocity_mps,
                ..
            } = *e
            {
                touches.push((time_s, impact_velocity_mps));
            }
        }
    }
    let drift = (a.mechanical_energy_j() - e0).abs() / e0;
    (drift, touches, v0)
}

fn check_bounces(method: Method, energy_tol: f64, velocity_tol: f64) {
    let p = conservative();
    let (drift, touches, v0) = bounce_run(method);
    let w2 = 2.0 * p.mechanical.spring_n_per_m / p.mechanical.mass_kg;
    let z0 = p.mechanical.half_travel_m;
    let vc = (v0 * v0 - w2 * z0 * z0).sqrt();
    let t1 = (z0 * w2.sqrt() / v0).asin() / w2.sqrt();
    assert!(
        touches.len() > 20,
        "expected many bounces, got {}",
        touches.len()
    );
    assert!(drift < energy_tol, "energy drift {drift:e}");
    assert!(
        (touches[0].0 - t1).abs() < 1e-9,
        "first touch at {} s, closed form {t1} s",
        touches[0].0
    );
    for (t, v) in &touches {
        assert!(
            (v - vc).abs() / vc < velocity_tol,
            "contact velocity {v} at {t} s, closed form {vc}"
        );
    }
}

#[test]
fn rk4_conserves_energy_through_elastic_bounces() {
    check_bounces(Method::Rk4 { step_s: 1e-6 }, 1e-9, 1e-9);
}

#[test]
fn dormand_prince_conserves_energy_through_elastic_bounces() {
    check_bounces(
        Method::DormandPrince {
            tolerance: 1e-11,
            max_step_s: 20e-6,
        },
        1e-7,
        1e-7,
    );
}

#[test]
fn free_oscillation_frequency_matches_closed_form() {
    let p = conservative();
    let mut a = Actuator::new(p, ActuatorState::free(2e-3, 0.0), Method::default());
    let w = (2.0 * p.mechanical.spring_n_per_m / p.mechanical.mass_kg).sqrt();
    let t = 10.0 * std::f64::consts::TAU / w;
    a.advance(t, &PlantInput::default());
    assert!(
        (a.state.position_m - 2e-3).abs() < 1e-12,
        "after 10 periods z = {}",
        a.state.position_m
    );
}

/// A held valve as an engine sees it: a current loop's voltage, new every 50 us, on the upper
/// coil at the seat, and the lower coil charging from zero at the full gap. Dormand-Prince
/// solves such intervals exactly on the seat (each coil's inductance is constant there); the
/// result must be the fine RK4 solution. A holding current rising from just past the saturation
/// onset (0.14 A; the onset is 0.112 A at the seat, exact steps start at 0.18 A) must take
/// adaptive steps there and agree too.
#[test]
fn seated_exact_steps_match_fine_rk4() {
    let p = ActuatorParams::default();
    let dp = Method::DormandPrince {
        tolerance: 1e-9,
        max_step_s: 50e-6,
    };
    let rk4 = Method::Rk4 { step_s: 0.05e-6 };
    for (start_a, exact_expected) in [(0.4, true), (0.14, false)] {
        let start = ActuatorState::held(&p, camless_physics::Seat::Upper, start_a);
        let (mut a, mut b) = (Actuator::new(p, start, dp), Actuator::new(p, start, rk4));
        for k in 0..200 {
            // A loop holding about 0.4 A: 2 V and its ripple, a pull-in at the start.
            let upper = if k < 10 {
                20.0
            } else {
                2.0 + 0.5 * (k as f64 * 0.7).sin()
            };
            let u = PlantInput {
                voltage_upper_v: upper,
                voltage_lower_v: if k >= 100 { 30.0 } else { 0.0 },
                gas_force_n: 0.0,
                blowdown_tau_s: 0.0,
            };
            assert!(a.advance(50e-6, &u).is_empty() && b.advance(50e-6, &u).is_empty());
        }
        let (x, y) = (&a.state, &b.state);
        assert_eq!(x.contact, y.contact);
        for (what, p, q) in [
            ("upper current", x.current_upper_a, y.current_upper_a),
            ("lower current", x.current_lower_a, y.current_lower_a),
            ("energy", x.energy_j, y.energy_j),
        ] {
            assert!(
                (p - q).abs() <= 1e-9 * q.abs().max(1.0),
                "{what} from {start_a} A: {p} exact, {q} RK4"
            );
        }
        assert!(x.current_lower_a > 1.0, "the lower coil charged");
        // From 0.4 A every interval stays deep in saturation: all exact. From 0.14 A the rise
        // away from the onset is stepped, the rest exact.
        assert_eq!(
            a.exact_steps == 200,
            exact_expected,
            "{} exact",
            a.exact_steps
        );
        assert!(
            a.exact_steps > 150,
            "{} exact from {start_a} A",
            a.exact_steps
        );
    }
}
