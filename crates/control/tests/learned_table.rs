//! The learned table survives a restart: it round-trips through TOML, and a table of another
//! version or with an implausible offset is refused with the field and the value.
#![allow(clippy::unwrap_used)]

use camless_control::{LearnedDirection, LearnedTable, LearnedTableError, Seat};

#[test]
fn round_trips_through_toml() {
    let mut table = LearnedTable::default();
    *table.direction_mut(Seat::Lower) = LearnedDirection {
        flux_offset_wb: -2.5e-3,
        cycles: 7,
        last_error_norm_m: 3e-6,
    };
    let text = toml::to_string(&table).unwrap();
    let back: LearnedTable = toml::from_str(&text).unwrap();
    assert_eq!(back, table);
    back.validate().unwrap();
    assert_eq!(back.direction(Seat::Lower).cycles, 7);
    assert_eq!(back.direction(Seat::Upper).cycles, 0);
}

#[test]
fn refuses_another_version_and_names_a_bad_offset() {
    let table = LearnedTable {
        version: 99,
        ..LearnedTable::default()
    };
    let err = table.validate().unwrap_err();
    assert!(matches!(err, LearnedTableError::Version { found: 99, .. }));
    assert!(err.to_string().contains("99"), "{err}");

    let mut table = LearnedTable::default();
    table.towards_upper.flux_offset_wb = 0.5;
    let err = table.validate().unwrap_err().to_string();
    assert!(
        err.contains("towards_upper.flux_offset_wb") && err.contains("0.5"),
        "{err}"
    );
    table.towards_upper.flux_offset_wb = f64::NAN;
    assert!(table.validate().is_err());
}

#[test]
fn unknown_fields_are_refused() {
    let text = "version = 1\nspeed = 3\n[towards_upper]\nflux_offset_wb = 0.0\ncycles = 0\nlast_error_norm_m = 0.0\n[towards_lower]\nflux_offset_wb = 0.0\ncycles = 0\nlast_error_norm_m = 0.0\n";
    let err = toml::from_str::<LearnedTable>(text)
        .unwrap_err()
        .to_string();
    assert!(err.contains("speed"), "{err}");
}
