//! Acceptance of the parameter identification: bench data synthesized by the simulator from a
//! known parameter set with seeded noise, identified back. Every identified parameter has a
//! stated tolerance; where a constant barely shapes the data (x_F, the chi2 decay) the curves it
//! produces are compared instead. Run with `--nocapture` to see the measured errors.

#![allow(clippy::unwrap_used)]

use camless_physics::identify::*;
use camless_physics::{
    Actuator, ActuatorParams, ActuatorState, Contact, MagnetParams, MechanicalParams, Method,
    PlantInput, Seat,
};

/// A second actuator, far enough from the nominal one that nothing can be tuned to it:
/// +10 % k1, -15 % mass, other springs, damping, friction, resistance, leakage and saturation,
/// and a strongly falling F_max (x_F = 0.1 m instead of 0.2 m).
fn perturbed() -> ActuatorParams {
    let n = ActuatorParams::default();
    ActuatorParams {
        mechanical: MechanicalParams {
            mass_kg: 0.27 * 0.85,
            spring_n_per_m: 170_000.0,
            damping_n_s_per_m: 10.0,
            friction_n: 3.0,
            ..n.mechanical
        },
        magnet: MagnetParams {
            resistance_ohm: 5.6,
            k1_h_m: 4.4e-5,
            k2_m: 16e-6,
            k3_h: -0.045,
            k6_a: 0.13,
            k7_a_per_m: 7600.0,
            force_max_at_seat_n: 1600.0,
            force_max_gap_m: 0.1,
            chi2_min_at_seat_h: 0.04,
            chi2_min_gap_m: 0.8e-3,
            chi2_decay_per_a: 300.0,
            saturation: true,
        },
        driver: n.driver,
    }
}

/// Synthesizes, takes k_s from the spring data and identifies.
fn round_trip(
    truth: &ActuatorParams,
    plan: &SynthesisPlan,
    seed: u64,
) -> (SyntheticData, Identification) {
    let data = synthesize(truth, plan, seed).unwrap();
    let ks = identify_spring(&data.spring).unwrap().spring_n_per_m;
    let id = identify(&data.measurements(ks), &ActuatorParams::default()).unwrap();
    (data, id)
}

/// Asserts |got/want - 1| <= tol for every row and prints the measured errors.
fn check(label: &str, rows: &[(&str, f64, f64, f64)]) {
    let mut failures = Vec::new();
    for &(name, got, want, tol) in rows {
        let err = got / want - 1.0;
        eprintln!(
            "{label}: {name:<28} {:+.3} % (tolerance {:.2} %)",
            err * 100.0,
            tol * 100.0
        );
        if err.is_nan() || err.abs() > tol {
            failures.push(format!(
                "{name}: identified {got:.6e}, true {want:.6e}, error {:+.3} % > {:.2} %",
                err * 100.0,
                tol * 100.0
            ));
        }
    }
    assert!(failures.is_empty(), "{label}:\n{}", failures.join("\n"));
}

/// Per-parameter tolerances at the realistic noise of [`NoiseLevels::REALISTIC`] (0.5 % + 0.2 N
/// load cell, 3 um position at 100 kHz, 5 mA / 50 mV at 50 kHz): about twice the worst error
/// over 40 seeds of both parameter sets (`tolerances_hold_over_many_seeds`), given in brackets.
fn check_parameters(label: &str, got: &ActuatorParams, want: &ActuatorParams) {
    let (gm, wm) = (&got.mechanical, &want.mechanical);
    let (g, w) = (&got.magnet, &want.magnet);
    check(
        label,
        &[
            (
                "spring_n_per_m",
                gm.spring_n_per_m,
                wm.spring_n_per_m,
                0.005,
            ), // [0.14 %]
            ("mass_kg", gm.mass_kg, wm.mass_kg, 0.005), // [0.14 %]
            (
                "damping_n_s_per_m",
                gm.damping_n_s_per_m,
                wm.damping_n_s_per_m,
                0.01,
            ), // [0.19 %]
            ("friction_n", gm.friction_n, wm.friction_n, 0.01), // [0.34 %]
            ("resistance_ohm", g.resistance_ohm, w.resistance_ohm, 0.002), // [0.03 %]
            ("k1_h_m", g.k1_h_m, w.k1_h_m, 0.005),      // [0.24 %]
            ("k2_m", g.k2_m, w.k2_m, 0.005),            // [0.23 %]
            ("k3_h", g.k3_h, w.k3_h, 0.02),             // [0.77 %]
            ("k6_a", g.k6_a, w.k6_a, 0.04),             // [1.94 %]
            ("k7_a_per_m", g.k7_a_per_m, w.k7_a_per_m, 0.015), // [0.72 %]
            (
                "force_max_at_seat_n",
                g.force_max_at_seat_n,
                w.force_max_at_seat_n,
                0.005,
            ), // [0.28 %]
            // x_F is the slope of the nearly flat 1/sqrt(F_max(x)) (4 % change over the travel
            // for x_F = 0.2 m): a weak constant, so F_max(x) itself is compared within 1 % below.
            (
                "force_max_gap_m",
                g.force_max_gap_m,
                w.force_max_gap_m,
                0.12,
            ), // [6.4 %]
            // chi2_min(0) and x_L trade off against each other; chi2_min(x) is compared below.
            (
                "chi2_min_at_seat_h",
                g.chi2_min_at_seat_h,
                w.chi2_min_at_seat_h,
                0.08,
            ), // [3.9 %]
            ("chi2_min_gap_m", g.chi2_min_gap_m, w.chi2_min_gap_m, 0.08), // [4.5 %]
        ],
    );
    // The chi2 decay k of eq. 9 acts only within a few mA above i_x (1/k = 2 mA at the seat,
    // where i_x = 112 mA): in the data it is the flux offset (chi2_lin - chi2_min)(i_x + 1/k),
    // so a 1 % error of i_x (from the force data) moves 1/k by 50 %, and the 5 mA current noise
    // cannot resolve the knee's shape. Over 40 seeds the identified k ranged over 0.5 .. 7.6
    // times the true one while the curves it shapes (flux linkage, step response) stayed within
    // 1 %: those are what `check_curves` holds to a tolerance. Here only: the knee stays sharp.
    let ratio = g.chi2_decay_per_a / w.chi2_decay_per_a;
    eprintln!("{label}: chi2_decay_per_a ratio {ratio:.3} (weak: curves checked instead)");
    assert!(
        (0.2..=20.0).contains(&ratio) && 1.0 / g.chi2_decay_per_a < 0.1 * g.k6_a,
        "{label}: chi2_decay_per_a {} vs {}",
        g.chi2_decay_per_a,
        w.chi2_decay_per_a
    );
}

/// Current of a blocked-armature voltage step, exact (no noise), sampled every 20 us.
fn blocked_step(p: &ActuatorParams, gap: f64, volts: f64, duration: f64) -> Vec<f64> {
    let z0 = p.mechanical.half_travel_m;
    let state = ActuatorState {
        contact: Contact::Seated(Seat::Upper),
        ..ActuatorState::free(z0 - gap, 0.0)
    };
    let method = Method::DormandPrince {
        tolerance: 1e-9,
        max_step_s: 10e-6,
    };
    let mut plant = Actuator::new(*p, state, method);
    let input = PlantInput {
        voltage_upper_v: volts,
        voltage_lower_v: 0.0,
        gas_force_n: 4.0 * p.mechanical.spring_n_per_m * z0 + 1.0,
        blowdown_tau_s: 0.0,
    };
    let mut out = Vec::new();
    while plant.state.time_s < duration {
        plant.advance(20e-6, &input);
        out.push(plant.state.current_upper_a);
    }
    out
}

/// When a trace sampled every 20 us first reaches `level` (interpolated) [s].
fn crossing_time(trace: &[f64], level: f64) -> f64 {
    let k = trace.iter().position(|&i| i >= level).unwrap();
    let (lo, hi) = (if k == 0 { 0.0 } else { trace[k - 1] }, trace[k]);
    20e-6 * (k as f64 + (level - lo) / (hi - lo))
}

/// The curves the identified parameters produce, against the true ones: force at every measured
/// (gap, current), F_max(x) and chi2_min(x) over the gaps, the blocked flux linkage at the
/// measured circuit gaps and currents, and simulated voltage steps.
fn check_curves(label: &str, data: &SyntheticData, got: &ActuatorParams, want: &ActuatorParams) {
    let (g, w) = (&got.magnet, &want.magnet);
    let mut worst_force: f64 = 0.0;
    for s in &data.force {
        let (a, b) = (g.force(s.gap_m, s.current_a), w.force(s.gap_m, s.current_a));
        worst_force = worst_force.max((a / b - 1.0).abs());
    }
    let mut worst_fmax: f64 = 0.0;
    for k in 0..=40 {
        let x = 8e-3 * k as f64 / 40.0;
        worst_fmax = worst_fmax.max((g.force_max(x) / w.force_max(x) - 1.0).abs());
    }
    let mut worst_chi2min: f64 = 0.0;
    for x in [0.0, 0.1e-3, 0.25e-3, 0.5e-3, 1e-3, 2e-3] {
        worst_chi2min = worst_chi2min.max((g.chi2_min(x) / w.chi2_min(x) - 1.0).abs());
    }
    let mut worst_flux: f64 = 0.0;
    for s in data.circuit.iter().step_by(7) {
        let i = s.current_a.abs();
        if i > 0.05 {
            let (a, b) = (
                blocked_flux_linkage(g, s.gap_m, i),
                blocked_flux_linkage(w, s.gap_m, i),
            );
            worst_flux = worst_flux.max((a / b - 1.0).abs());
        }
    }
    // Steps at the seat and at 0.25 mm, through the knee into saturation: the instants the
    // current reaches 20 .. 90 % of its final value (the pointwise difference would mostly
    // measure the steepness after the knee, where a 0.1 ms shift is 20 mA).
    let mut worst_step: f64 = 0.0;
    for (gap, volts, duration) in [(0.0, 6.0, 0.12), (0.25e-3, 20.0, 0.1)] {
        let (a, b) = (
            blocked_step(got, gap, volts, duration),
            blocked_step(want, gap, volts, duration),
        );
        let final_current = volts / want.magnet.resistance_ohm;
        for level in [0.2, 0.4, 0.6, 0.8, 0.9] {
            let (ta, tb) = (
                crossing_time(&a, level * final_current),
                crossing_time(&b, level * final_current),
            );
            worst_step = worst_step.max((ta / tb - 1.0).abs());
        }
    }
    check(
        label,
        &[
            // Worst over 40 seeds in brackets; the force is held to about 4 load-cell sigmas.
            (
                "curve: force at measured points",
                1.0 + worst_force,
                1.0,
                0.02,
            ), // [1.23 %]
            ("curve: F_max(x), 0..8 mm", 1.0 + worst_fmax, 1.0, 0.01), // [0.42 %]
            (
                "curve: chi2_min(x), 0..2 mm",
                1.0 + worst_chi2min,
                1.0,
                0.08,
            ), // [3.9 %]
            ("curve: flux linkage at data", 1.0 + worst_flux, 1.0, 0.015), // [0.72 %]
            (
                "curve: blocked step, time to level",
                1.0 + worst_step,
                1.0,
                0.015,
            ), // [0.63 %]
        ],
    );
}

#[test]
fn recovers_the_nominal_parameters() {
    let truth = ActuatorParams::default();
    let (data, id) = round_trip(&truth, &SynthesisPlan::default(), 1);
    check_parameters("nominal", &id.params, &truth);
    check_curves("nominal", &data, &id.params, &truth);
    // The fits explain the data down to the noise.
    assert!(id.mechanics.rms_residual_m < 1.2 * NoiseLevels::REALISTIC.position_m);
    assert!(id
        .force
        .gaps
        .iter()
        .all(|g| g.saturation_current_a.is_some()));
    // Not identified: kept from the base set.
    assert_eq!(
        id.params.mechanical.half_travel_m,
        truth.mechanical.half_travel_m
    );
    assert_eq!(
        id.params.mechanical.restitution,
        truth.mechanical.restitution
    );
    assert_eq!(id.params.driver, truth.driver);
}

#[test]
fn recovers_a_perturbed_parameter_set() {
    let truth = perturbed();
    truth.validate().unwrap();
    let (data, id) = round_trip(&truth, &SynthesisPlan::default(), 2);
    check_parameters("perturbed", &id.params, &truth);
    check_curves("perturbed", &data, &id.params, &truth);
}

#[test]
fn exact_data_give_the_parameters_back() {
    // Without noise the methods must be exact (up to the simulator's integration error): no
    // smoothing bias, no model mismatch with the simulated plant.
    let plan = SynthesisPlan {
        noise: NoiseLevels::NONE,
        ..SynthesisPlan::default()
    };
    for truth in [ActuatorParams::default(), perturbed()] {
        let (_, id) = round_trip(&truth, &plan, 3);
        let (g, w) = (&id.params.magnet, &truth.magnet);
        let (gm, wm) = (&id.params.mechanical, &truth.mechanical);
        let t = 1e-4;
        check(
            "exact",
            &[
                ("mass_kg", gm.mass_kg, wm.mass_kg, t),
                (
                    "damping_n_s_per_m",
                    gm.damping_n_s_per_m,
                    wm.damping_n_s_per_m,
                    t,
                ),
                ("friction_n", gm.friction_n, wm.friction_n, t),
                ("resistance_ohm", g.resistance_ohm, w.resistance_ohm, t),
                ("k1_h_m", g.k1_h_m, w.k1_h_m, t),
                ("k2_m", g.k2_m, w.k2_m, t),
                ("k3_h", g.k3_h, w.k3_h, t),
                ("k6_a", g.k6_a, w.k6_a, t),
                ("k7_a_per_m", g.k7_a_per_m, w.k7_a_per_m, t),
                (
                    "force_max_at_seat_n",
                    g.force_max_at_seat_n,
                    w.force_max_at_seat_n,
                    t,
                ),
                ("force_max_gap_m", g.force_max_gap_m, w.force_max_gap_m, t),
                (
                    "chi2_min_at_seat_h",
                    g.chi2_min_at_seat_h,
                    w.chi2_min_at_seat_h,
                    t,
                ),
                ("chi2_min_gap_m", g.chi2_min_gap_m, w.chi2_min_gap_m, t),
                (
                    "chi2_decay_per_a",
                    g.chi2_decay_per_a,
                    w.chi2_decay_per_a,
                    t,
                ),
            ],
        );
    }
}

#[test]
fn mechanics_with_5um_noise_at_50khz_and_a_sensor_offset() {
    let truth = ActuatorParams::default();
    let plan = SynthesisPlan {
        noise: NoiseLevels {
            position_m: 5e-6,
            ..NoiseLevels::REALISTIC
        },
        oscillation_sample_hz: 50_000.0,
        oscillation_amplitude_m: 2.0e-3,
        ..SynthesisPlan::default()
    };
    let data = synthesize(&truth, &plan, 11).unwrap();
    let offset = 40e-6;
    let shifted: Vec<PositionSample> = data
        .oscillation
        .iter()
        .map(|s| PositionSample {
            position_m: s.position_m + offset,
            ..*s
        })
        .collect();
    let (m, wm) = (
        identify_mechanics(&shifted, truth.mechanical.spring_n_per_m).unwrap(),
        &truth.mechanical,
    );
    check(
        "5 um @ 50 kHz",
        &[
            ("mass_kg", m.mass_kg, wm.mass_kg, 0.01),
            (
                "damping_n_s_per_m",
                m.damping_n_s_per_m,
                wm.damping_n_s_per_m,
                0.03,
            ),
            ("friction_n", m.friction_n, wm.friction_n, 0.05),
        ],
    );
    assert!(
        (m.position_offset_m - offset).abs() < 1e-6,
        "offset {}",
        m.position_offset_m
    );
}

#[test]
fn a_gap_without_saturated_points_still_informs_k1_k2() {
    // A bench that cannot reach saturation at the widest gap (65 A at 8 mm).
    let truth = ActuatorParams::default();
    let data = synthesize(&truth, &SynthesisPlan::default(), 4).unwrap();
    let force: Vec<ForceSample> = data
        .force
        .iter()
        .copied()
        .filter(|s| s.gap_m < 7e-3 || s.current_a < truth.magnet.saturation_current(s.gap_m))
        .collect();
    let fit = identify_force(&force).unwrap();
    let widest = fit.gaps.last().unwrap();
    assert_eq!(widest.saturation_current_a, None);
    assert_eq!(widest.linear_points, widest.points);
    check(
        "linear-only gap",
        &[
            ("k1_h_m", fit.k1_h_m, truth.magnet.k1_h_m, 0.01),
            ("k2_m", fit.k2_m, truth.magnet.k2_m, 0.02),
            ("k7_a_per_m", fit.k7_a_per_m, truth.magnet.k7_a_per_m, 0.01),
        ],
    );
}

#[test]
fn a_flat_force_limit_takes_the_flattest_allowed_law_with_a_note() {
    // F_max independent of the gap (x_F -> infinity) is outside the model's range (x_F <= 1 m):
    // the fit must not return a negative or infinite x_F but the flattest allowed law.
    let flat = MagnetParams {
        force_max_gap_m: 1e6,
        ..MagnetParams::default()
    };
    let mut force = Vec::new();
    for x in [0.0, 0.5e-3, 2e-3, 8e-3] {
        let (ix, ki) = (flat.saturation_current(x), flat.force_saturation_rate(x));
        for k in 0..8 {
            let i = ix * (0.2 + 0.1 * k as f64);
            force.push(ForceSample {
                gap_m: x,
                current_a: i,
                force_n: flat.force(x, i),
            });
            let i = ix + (0.3 + 0.8 * k as f64) / ki;
            force.push(ForceSample {
                gap_m: x,
                current_a: i,
                force_n: flat.force(x, i),
            });
        }
    }
    let fit = identify_force(&force).unwrap();
    assert_eq!(fit.force_max_gap_m, 1.0);
    assert!(
        fit.notes
            .iter()
            .any(|n| n.contains("force_max_gap_m set to the largest allowed 1 m")),
        "{:?}",
        fit.notes
    );
    assert!(
        (fit.force_max_at_seat_n / 1450.0 - 1.0).abs() < 0.01,
        "{}",
        fit.force_max_at_seat_n
    );
}

#[test]
fn synthesis_is_deterministic_and_seeded() {
    let plan = SynthesisPlan {
        circuit_gaps_m: vec![1e-3, 4e-3],
        oscillation_duration_s: 0.01,
        ..SynthesisPlan::default()
    };
    let p = ActuatorParams::default();
    let a = synthesize(&p, &plan, 5).unwrap();
    let b = synthesize(&p, &plan, 5).unwrap();
    let c = synthesize(&p, &plan, 6).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.force, c.force);
    assert_ne!(a.oscillation, c.oscillation);
    assert_ne!(a.circuit, c.circuit);
}

#[test]
fn identified_parameters_are_a_valid_parameter_file() {
    let truth = ActuatorParams::default();
    let (_, id) = round_trip(&truth, &SynthesisPlan::default(), 1);
    let text = id.params.to_toml_string();
    assert_eq!(ActuatorParams::from_toml_str(&text).unwrap(), id.params);
}

// ----- error paths ---------------------------------------------------------------------------

fn nominal_data() -> SyntheticData {
    let plan = SynthesisPlan {
        oscillation_duration_s: 0.03,
        ..SynthesisPlan::default()
    };
    synthesize(&ActuatorParams::default(), &plan, 9).unwrap()
}

#[test]
fn force_errors_say_what_is_wrong() {
    let data = nominal_data();
    let e = identify_force(&data.force[..10]).unwrap_err();
    assert!(
        matches!(
            e,
            IdentifyError::TooFewPoints {
                got: 10,
                needed: 15,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("at least 15"), "{e}");

    let mut nan = data.force.clone();
    nan[7].current_a = f64::NAN;
    let e = identify_force(&nan).unwrap_err();
    assert_eq!(e.sample(), Some(("force", 7)));
    assert_eq!(
        e.to_string(),
        "force sample 7: current_a = NaN is not a finite number"
    );

    let mut negative = data.force.clone();
    negative[3].gap_m = -1e-4;
    let e = identify_force(&negative).unwrap_err();
    assert!(
        e.to_string().contains("gap_m = -0.0001 must be >= 0"),
        "{e}"
    );

    let one_gap: Vec<ForceSample> = data
        .force
        .iter()
        .copied()
        .filter(|s| s.gap_m == 1e-3)
        .collect();
    let e = identify_force(&[one_gap.clone(), one_gap.clone()].concat()).unwrap_err();
    assert!(e.to_string().contains("distinct gaps"), "{e}");

    // The seat curve measured only above the onset (0.112 A): nothing linear to fit k1, k2 to.
    let mut saturated: Vec<ForceSample> = data
        .force
        .iter()
        .copied()
        .filter(|s| s.gap_m > 0.0)
        .collect();
    let m = MagnetParams::default();
    for j in 0..10 {
        let i = 0.15 + 0.05 * j as f64;
        saturated.push(ForceSample {
            gap_m: 0.0,
            current_a: i,
            force_n: m.force(0.0, i) * (1.0 + 0.003 * ((j % 3) as f64 - 1.0)),
        });
    }
    let e = identify_force(&saturated).unwrap_err();
    assert!(
        matches!(e, IdentifyError::NoLinearRegion { gap_m, .. } if gap_m == 0.0),
        "{e}"
    );
    assert!(
        e.to_string()
            .starts_with("force data at gap 0.0000 mm: no linear-region points"),
        "{e}"
    );

    // Only the linear region measured: the saturation laws are out of reach.
    let linear: Vec<ForceSample> = data
        .force
        .iter()
        .copied()
        .filter(|s| s.current_a < m.saturation_current(s.gap_m))
        .collect();
    let e = identify_force(&linear).unwrap_err();
    assert!(
        e.to_string()
            .contains("force data with saturation has 0 points, at least 2"),
        "{e}"
    );
}

#[test]
fn oscillation_errors_say_what_is_wrong() {
    let data = nominal_data();
    let ks = 158_000.0;
    let e = identify_mechanics(&data.oscillation[..100], ks).unwrap_err();
    assert!(
        matches!(
            e,
            IdentifyError::TooFewPoints {
                got: 100,
                needed: 200,
                ..
            }
        ),
        "{e}"
    );

    let mut nan = data.oscillation.clone();
    nan[500].position_m = f64::NAN;
    let e = identify_mechanics(&nan, ks).unwrap_err();
    assert_eq!(
        e.to_string(),
        "oscillation sample 500: position_m = NaN is not a finite number"
    );

    let mut gap = data.oscillation.clone();
    gap.remove(1000);
    let e = identify_mechanics(&gap, ks).unwrap_err();
    assert_eq!(e.sample(), Some(("oscillation", 1000)));
    assert!(e.to_string().contains("uniformly sampled"), "{e}");

    let still: Vec<PositionSample> = data
        .oscillation
        .iter()
        .map(|s| PositionSample {
            position_m: 1e-3,
            ..*s
        })
        .collect();
    let e = identify_mechanics(&still, ks).unwrap_err();
    assert!(e.to_string().contains("mean crossings"), "{e}");

    let e = identify_mechanics(&data.oscillation, f64::NAN).unwrap_err();
    assert!(e.to_string().contains("k_s = NaN N/m"), "{e}");
}

#[test]
fn circuit_errors_say_what_is_wrong() {
    let data = nominal_data();
    let force = identify_force(&data.force).unwrap();
    let first_gap = data.circuit[0].gap_m;
    let first: Vec<CircuitSample> = data
        .circuit
        .iter()
        .copied()
        .filter(|s| s.gap_m == first_gap)
        .collect();

    let e = identify_circuit(&first[..30], &force).unwrap_err();
    assert!(
        e.to_string()
            .contains("circuit record at gap 0.0000 mm (samples 0..29) has 30 points, at least 50"),
        "{e}"
    );

    let mut nan = data.circuit.clone();
    nan[42].voltage_v = f64::INFINITY;
    let e = identify_circuit(&nan, &force).unwrap_err();
    assert_eq!(
        e.to_string(),
        "circuit sample 42: voltage_v = inf is not a finite number"
    );

    // A record cut so that it starts at full current: its flux at the start is not zero.
    let late = &first[first.len() / 2..];
    let e = identify_circuit(late, &force).unwrap_err();
    assert!(e.to_string().contains("must start de-energised"), "{e}");

    // Only the widest gap: never saturates, so chi2_min(x) is out of reach.
    let wide: Vec<CircuitSample> = data
        .circuit
        .iter()
        .copied()
        .filter(|s| s.gap_m > 7e-3)
        .collect();
    let e = identify_circuit(&wide, &force).unwrap_err();
    assert!(
        e.to_string()
            .contains("circuit data with saturation has 0 points, at least 2"),
        "{e}"
    );
}

#[test]
fn spring_and_plan_errors_say_what_is_wrong() {
    let e = identify_spring(&[SpringSample {
        compression_m: 1e-3,
        force_n: 100.0,
    }])
    .unwrap_err();
    assert!(e.to_string().contains("at least 3"), "{e}");
    let same = [SpringSample {
        compression_m: 1e-3,
        force_n: 100.0,
    }; 4];
    let e = identify_spring(&same).unwrap_err();
    assert!(e.to_string().contains("all compressions are equal"), "{e}");

    let p = ActuatorParams::default();
    let plan = SynthesisPlan {
        force_gaps_m: vec![0.0, 9e-3],
        ..SynthesisPlan::default()
    };
    let e = synthesize(&p, &plan, 1).unwrap_err();
    assert_eq!(
        e.to_string(),
        "synthesis plan: gap_m = 0.009 must be within the travel 0..=2 z_0"
    );
    let plan = SynthesisPlan {
        noise: NoiseLevels {
            current_a: -1.0,
            ..NoiseLevels::REALISTIC
        },
        ..SynthesisPlan::default()
    };
    let e = synthesize(&p, &plan, 1).unwrap_err();
    assert!(
        e.to_string().contains("noise.current_a = -1 must be >= 0"),
        "{e}"
    );
}

/// The tolerances above hold beyond the two seeds the acceptance tests use:
/// `cargo test --release -p camless-physics --test identify -- --ignored`.
#[test]
#[ignore = "seed sweep, about 5 s in release"]
fn tolerances_hold_over_many_seeds() {
    for seed in 100..140 {
        for (label, truth) in [
            ("nominal", ActuatorParams::default()),
            ("perturbed", perturbed()),
        ] {
            let (data, id) = round_trip(&truth, &SynthesisPlan::default(), seed);
            let label = format!("{label} seed {seed}");
            check_parameters(&label, &id.params, &truth);
            check_curves(&label, &data, &id.params, &truth);
        }
    }
}
