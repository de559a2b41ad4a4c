//! Engine configuration: shipped files, the embedded default, validation errors naming the
//! field, the value and the allowed range, unknown fields rejected.
#![allow(clippy::unwrap_used)]

use camless_engine::{
    ConfigError, EngineConfig, Layout, ValveId, ValveKind, DEFAULT_CHECKING_LIFT_MM,
    DEFAULT_I4_TOML,
};

fn deploy(name: &str) -> String {
    let path = format!("{}/../../deploy/config/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

#[test]
fn shipped_engines_parse_with_their_valve_counts_and_firing_orders() {
    let cases = [
        ("i4.toml", 4, vec![1, 3, 4, 2], 16, Layout::Inline),
        ("i6.toml", 6, vec![1, 5, 3, 6, 2, 4], 24, Layout::Inline),
        ("v8.toml", 8, vec![1, 8, 4, 3, 6, 5, 7, 2], 32, Layout::Vee),
    ];
    for (file, n, order, valves, layout) in cases {
        let c = EngineConfig::from_toml_str(&deploy(file)).unwrap();
        assert_eq!(c.cylinders, n, "{file}");
        assert_eq!(c.firing_order, order, "{file}");
        assert_eq!(c.valve_count(), valves, "{file}");
        assert_eq!(c.valve_ids().len(), valves, "{file}");
        assert_eq!(c.layout, layout, "{file}");
    }
}

#[test]
fn configs_round_trip_through_toml() {
    for file in ["i4.toml", "i6.toml", "v8.toml"] {
        let c = EngineConfig::from_toml_str(&deploy(file)).unwrap();
        assert_eq!(
            EngineConfig::from_toml_str(&c.to_toml_string()).unwrap(),
            c,
            "{file}"
        );
    }
}

#[test]
fn valve_ids_and_indices_agree() {
    let c = EngineConfig::default();
    for (k, id) in c.valve_ids().into_iter().enumerate() {
        assert_eq!(c.valve_index(id), Some(k), "{id}");
    }
    let first_exhaust = ValveId {
        cylinder: 1,
        kind: ValveKind::Exhaust,
        index: 1,
    };
    assert_eq!(c.valve_index(first_exhaust), Some(2));
    assert_eq!(first_exhaust.to_string(), "c1.ex1");
    let missing = ValveId {
        cylinder: 5,
        kind: ValveKind::Intake,
        index: 1,
    };
    assert_eq!(c.valve_index(missing), None);
}

/// The error of the default config after `edit`, as text.
fn error_for(edit: impl Fn(&mut EngineConfig)) -> String {
    let mut c = EngineConfig::default();
    edit(&mut c);
    let err = c.validate().unwrap_err();
    // The same error through the TOML path (when the edit survives serialisation).
    if let Ok(text) = toml::to_string(&c) {
        assert_eq!(EngineConfig::from_toml_str(&text).unwrap_err(), err);
    }
    err.to_string()
}

#[track_caller]
fn assert_names(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "`{msg}` should contain `{p}`");
    }
}

#[test]
fn out_of_range_values_name_field_value_and_range() {
    let msg = error_for(|c| c.geometry.bore_mm = -1.0);
    assert_names(&msg, &["geometry.bore_mm", "got -1", "30..=200 mm"]);
    let msg = error_for(|c| c.geometry.rod_mm = 50.0);
    assert_names(&msg, &["geometry.rod_mm", "got 50", "86..=258 mm"]);
    let msg = error_for(|c| c.valves.full_lift_mm = f64::NAN);
    assert_names(&msg, &["valves.full_lift_mm", "got NaN"]);
    let msg = error_for(|c| c.valves.exhaust_head_mm = 60.0);
    assert_names(&msg, &["valves.exhaust_head_mm", "got 60", "51.6"]);
    let msg = error_for(|c| c.timing.evo_deg = 20.0);
    assert_names(&msg, &["timing.evo_deg", "got 20", "90..=240"]);
    let msg = error_for(|c| c.timing.ivc_deg = 720.0);
    assert_names(&msg, &["timing.ivc_deg", "got 720", "480..=690"]);
    let msg = error_for(|c| c.timing.checking_lift_mm = 0.0);
    assert_names(&msg, &["timing.checking_lift_mm", "got 0", "0.01..=2 mm"]);
    let msg = error_for(|c| c.speed.max_rpm = 500.0);
    assert_names(&msg, &["speed.max_rpm", "got 500", "800..=20000 rpm"]);
    let msg = error_for(|c| c.strategy.min_dwell_ms = 11.0);
    assert_names(&msg, &["strategy.min_dwell_ms", "got 11", "0..=10 ms"]);
    let msg = error_for(|c| c.strategy.lookahead_deg = 1000.0);
    assert_names(&msg, &["strategy.lookahead_deg", "got 1000"]);
    let msg = error_for(|c| c.strategy.early_ivc.load_range = [0.6, 0.2]);
    assert_names(&msg, &["strategy.early_ivc.load_range", "[0.6, 0.2]"]);
    let msg = error_for(|c| c.strategy.early_ivc.ivc_at_low_load_deg = 350.0);
    assert_names(
        &msg,
        &[
            "strategy.early_ivc.ivc_at_low_load_deg",
            "got 350",
            "timing.ivo_deg = 362",
        ],
    );
    let msg = error_for(|c| c.exhaust_gas.evo_bar_at_full_load = 1.5);
    assert_names(
        &msg,
        &["exhaust_gas.evo_bar_at_full_load", "got 1.5", "2..=20 bar"],
    );
    let msg = error_for(|c| c.geometry.compression_ratio = 40.0);
    assert_names(&msg, &["geometry.compression_ratio", "got 40"]);
}

#[test]
fn counts_lists_and_layout_are_checked() {
    let msg = error_for(|c| c.cylinders = 0);
    assert_names(&msg, &["cylinders", "got 0", "1..=16"]);
    let msg = error_for(|c| c.valves.intake_per_cylinder = 4);
    assert_names(&msg, &["valves.intake_per_cylinder", "got 4", "1..=3"]);
    let msg = error_for(|c| c.firing_order = vec![1, 3, 3, 2]);
    assert_names(
        &msg,
        &[
            "firing_order",
            "[1, 3, 3, 2]",
            "each cylinder 1..=4 exactly once",
        ],
    );
    let msg = error_for(|c| c.firing_order = vec![3, 1, 4, 2]);
    assert_names(
        &msg,
        &["firing_order", "[3, 1, 4, 2]", "starting with cylinder 1"],
    );
    let msg = error_for(|c| c.bank_angle_deg = Some(60.0));
    assert_names(&msg, &["bank_angle_deg", "got 60", "inline"]);
    let msg = error_for(|c| c.layout = Layout::Vee);
    assert_names(&msg, &["bank_angle_deg", "vee"]);
    let msg = error_for(|c| {
        c.layout = Layout::Vee;
        c.bank_angle_deg = Some(200.0);
    });
    assert_names(&msg, &["bank_angle_deg", "got 200", "15..=180 deg"]);
    let msg = error_for(|c| c.strategy.deactivation.at_low_load = vec![2, 5]);
    assert_names(
        &msg,
        &["strategy.deactivation.at_low_load", "[2, 5]", "1..=4"],
    );
    let msg = error_for(|c| c.strategy.deactivation.always = vec![2, 2]);
    assert_names(
        &msg,
        &["strategy.deactivation.always", "[2, 2]", "distinct"],
    );
    let msg = error_for(|c| c.strategy.deactivation.always = vec![1, 4]);
    assert_names(
        &msg,
        &["strategy.deactivation", "at least one cylinder firing"],
    );
    let msg = error_for(|c| c.name = " ".to_string());
    assert_names(&msg, &["name", "non-empty"]);
}

#[test]
fn unknown_and_missing_fields_and_bad_enums_are_rejected() {
    let typo = DEFAULT_I4_TOML.replace("bore_mm", "bore_mmm");
    let err = EngineConfig::from_toml_str(&typo).unwrap_err();
    assert!(matches!(err, ConfigError::Parse(_)), "{err}");
    assert!(err.to_string().contains("bore_mmm"), "{err}");
    let missing = DEFAULT_I4_TOML.replace("rod_mm = 143.5\n", "");
    let err = EngineConfig::from_toml_str(&missing).unwrap_err();
    assert!(err.to_string().contains("missing field `rod_mm`"), "{err}");
    // The one optional field: a file from before it times its events at the default lift.
    let older = DEFAULT_I4_TOML.replace("checking_lift_mm = 0.15\n", "checking_lift_mm = 0.3\n");
    let c = EngineConfig::from_toml_str(&older).unwrap();
    assert_eq!(c.timing.checking_lift_mm, 0.3);
    let older = DEFAULT_I4_TOML.replace("checking_lift_mm = 0.15\n", "");
    assert_ne!(older, DEFAULT_I4_TOML);
    let c = EngineConfig::from_toml_str(&older).unwrap();
    assert_eq!(c.timing.checking_lift_mm, DEFAULT_CHECKING_LIFT_MM);
    let rule = DEFAULT_I4_TOML.replace("exhaust = \"hold_bdc_edge\"", "exhaust = \"centered\"");
    assert_ne!(rule, DEFAULT_I4_TOML);
    let err = EngineConfig::from_toml_str(&rule).unwrap_err();
    assert!(err.to_string().contains("centered"), "{err}");
    // strategy.beyond_catch: optional (limit_load), two rules, anything else named.
    let bad = DEFAULT_I4_TOML.replace("beyond_catch = \"limit_load\"", "beyond_catch = \"fly\"");
    assert_ne!(bad, DEFAULT_I4_TOML);
    let err = EngineConfig::from_toml_str(&bad).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("fly") && text.contains("limit_load") && text.contains("skip"),
        "{text}"
    );
    let skip = DEFAULT_I4_TOML.replace("beyond_catch = \"limit_load\"", "beyond_catch = \"skip\"");
    let c = EngineConfig::from_toml_str(&skip).unwrap();
    assert_eq!(
        c.strategy.beyond_catch,
        camless_engine::BeyondCatchRule::Skip
    );
    let older = DEFAULT_I4_TOML.replace("beyond_catch = \"limit_load\"\n", "");
    assert_ne!(older, DEFAULT_I4_TOML);
    let c = EngineConfig::from_toml_str(&older).unwrap();
    assert_eq!(
        c.strategy.beyond_catch,
        camless_engine::BeyondCatchRule::LimitLoad
    );
    let err = EngineConfig::from_toml_str("name = \"x\"").unwrap_err();
    assert!(matches!(err, ConfigError::Parse(_)), "{err}");
}

#[test]
fn an_engine_file_can_carry_the_valve_timing_the_scheduler_plans_with() {
    // Absent: the nominal actuator's.
    let c = EngineConfig::default();
    assert_eq!(c.valve_timing, None);
    assert_eq!(c.valve_timing(), camless_engine::ValveTiming::default());
    let table = "\n[valve_timing]\ntransition_ms = 3.2\nrelease_delay_ms = 0.25\n\
                 exhaust_opening_ms = 4.0\nexhaust_opening_us_per_n = 10.0\nmax_blowdown_n = 400.0\n";
    let text = format!("{DEFAULT_I4_TOML}{table}");
    let c = EngineConfig::from_toml_str(&text).unwrap();
    let t = c.valve_timing();
    assert!((t.transition_s - 3.2e-3).abs() < 1e-15);
    assert!((t.release_delay_s - 0.25e-3).abs() < 1e-15);
    assert!((t.exhaust_opening_s - 4.0e-3).abs() < 1e-15);
    assert!((t.exhaust_opening_s_per_n - 10e-6).abs() < 1e-18);
    assert_eq!(t.max_blowdown_n, 400.0);
    // It survives the round trip, and a bad value is named with its range.
    assert_eq!(EngineConfig::from_toml_str(&c.to_toml_string()).unwrap(), c);
    let bad = text.replace("max_blowdown_n = 400.0", "max_blowdown_n = -1.0");
    let err = EngineConfig::from_toml_str(&bad).unwrap_err().to_string();
    assert!(
        err.contains("valve_timing.max_blowdown_n") && err.contains("-1"),
        "{err}"
    );
    let typo = text.replace("transition_ms", "transition_s");
    let err = EngineConfig::from_toml_str(&typo).unwrap_err().to_string();
    assert!(err.contains("transition_s"), "{err}");
}
