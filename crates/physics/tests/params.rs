//! Parameter files: the nominal set round-trips, bad values name the field, value and range.
#![allow(clippy::unwrap_used)]

use camless_physics::{ActuatorParams, ParamError};

#[test]
fn nominal_parameters_round_trip_through_toml() {
    let p = ActuatorParams::default();
    p.validate().unwrap();
    let text = p.to_toml_string();
    assert_eq!(ActuatorParams::from_toml_str(&text).unwrap(), p);
}

fn error_for(edit: impl Fn(&mut ActuatorParams)) -> String {
    let mut p = ActuatorParams::default();
    edit(&mut p);
    ActuatorParams::from_toml_str(&p.to_toml_string())
        .unwrap_err()
        .to_string()
}

#[test]
fn out_of_range_values_name_field_value_and_range() {
    let msg = error_for(|p| p.mechanical.mass_kg = -1.0);
    assert!(
        msg.contains("mechanical.mass_kg") && msg.contains("-1") && msg.contains("kg"),
        "{msg}"
    );
    let msg = error_for(|p| p.magnet.resistance_ohm = 0.0);
    assert!(
        msg.contains("magnet.resistance_ohm") && msg.contains("got 0"),
        "{msg}"
    );
    let msg = error_for(|p| p.mechanical.restitution = 1.5);
    assert!(
        msg.contains("mechanical.restitution") && msg.contains("1.5"),
        "{msg}"
    );
    let msg = error_for(|p| p.driver.pwm_hz = f64::NAN);
    assert!(msg.contains("driver.pwm_hz"), "{msg}");
}

#[test]
fn inconsistent_saturation_curves_are_rejected() {
    let msg = error_for(|p| p.magnet.force_max_at_seat_n = 1000.0);
    assert!(
        msg.contains("F_max") && msg.contains("force_max_at_seat_n"),
        "{msg}"
    );
}

#[test]
fn unknown_and_missing_fields_are_rejected() {
    let text = ActuatorParams::default().to_toml_string();
    let typo = text.replace("mass_kg", "mass_kgs");
    let err = ActuatorParams::from_toml_str(&typo).unwrap_err();
    assert!(matches!(err, ParamError::Parse(_)));
    assert!(err.to_string().contains("mass_kgs"), "{err}");
    let err = ActuatorParams::from_toml_str("[mechanical]\nmass_kg = 0.3\n").unwrap_err();
    assert!(err.to_string().contains("missing field"), "{err}");
}
