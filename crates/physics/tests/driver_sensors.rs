//! The PWM driver averages to the command and behaves like the averaged model; sensors have
//! the noise, quantisation and determinism they claim.
#![allow(clippy::unwrap_used)]

use camless_physics::experiments::{open_loop_catch, Bench, OpenLoopCatchSetup};
use camless_physics::{ActuatorParams, CoilDriver, DriveMode, Sensor, SensorParams};

#[test]
fn pwm_output_averages_to_the_command_over_a_period() {
    let p = ActuatorParams::default();
    let d = CoilDriver::new(p.driver, DriveMode::Pwm);
    let period = 1.0 / p.driver.pwm_hz;
    for cmd in [-200.0, -90.0, -2.0, 0.0, 2.0, 45.0, 179.0, 250.0] {
        let n = 100_000;
        let mean: f64 = (0..n)
            .map(|k| d.pwm_output((k as f64 + 0.5) / n as f64 * period, cmd))
            .sum::<f64>()
            / n as f64;
        let want = d.clip(cmd);
        assert!(
            (mean - want).abs() < 0.01,
            "command {cmd}: mean {mean}, want {want}"
        );
    }
}

#[test]
fn switching_pwm_catch_matches_the_averaged_model() {
    let p = ActuatorParams::default();
    let setup = OpenLoopCatchSetup {
        tau1_s: 1.5e-3,
        ..OpenLoopCatchSetup::default()
    };
    let avg = open_loop_catch(&Bench::new(p), &setup);
    let mut bench = Bench::new(p);
    bench.drive = DriveMode::Pwm;
    let pwm = open_loop_catch(&bench, &setup);
    // Up to the touch: what happens after a rebound at holding voltage is marginal in open loop.
    let (ta, tp) = (avg.transition_ms.unwrap(), pwm.transition_ms.unwrap());
    assert!(
        (ta - tp).abs() < 0.1,
        "transition {ta} ms averaged vs {tp} ms PWM"
    );
    let (va, vp) = (
        avg.contact_velocity_mps.unwrap(),
        pwm.contact_velocity_mps.unwrap(),
    );
    assert!(
        (va - vp).abs() / va < 0.02,
        "contact velocity {va} vs {vp} m/s"
    );
}

#[test]
fn position_sensor_noise_and_quantisation() {
    let params = SensorParams {
        noise_rms: 5e-6,
        quantization: 1e-6,
        sample_hz: 20e3,
    };
    let mut s = Sensor::new(params, 7);
    let readings: Vec<f64> = (0..20_000).map(|_| s.measure(1.234_567e-3)).collect();
    let mean = readings.iter().sum::<f64>() / readings.len() as f64;
    let rms =
        (readings.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / readings.len() as f64).sqrt();
    assert!((mean - 1.234_567e-3).abs() < 1e-7, "mean {mean}");
    // Quantisation adds q^2/12 of variance to the noise.
    let expected = (5e-6f64.powi(2) + 1e-12 / 12.0).sqrt();
    assert!(
        (rms - expected).abs() / expected < 0.03,
        "rms {rms} vs {expected}"
    );
    for r in &readings {
        let steps = r / 1e-6;
        assert!(
            (steps - steps.round()).abs() < 1e-6,
            "{r} is not on the 1 um grid"
        );
    }
}

#[test]
fn sensors_are_deterministic_per_seed() {
    let p = SensorParams::CURRENT;
    let run = |seed| {
        let mut s = Sensor::new(p, seed);
        (0..100)
            .map(|k| s.measure(k as f64 * 0.01))
            .collect::<Vec<_>>()
    };
    assert_eq!(run(1), run(1));
    assert_ne!(run(1), run(2));
}
