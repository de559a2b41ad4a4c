//! Crank model: firing phases, angle-time conversion, cycle counter, speed profiles.
#![allow(clippy::unwrap_used)]

use camless_engine::{deg_to_s, s_to_deg, Crank, EngineConfig, ProfileError, SpeedProfile};

fn deploy(name: &str) -> EngineConfig {
    let path = format!("{}/../../deploy/config/{name}", env!("CARGO_MANIFEST_DIR"));
    EngineConfig::from_toml_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn i4_fires_1_3_4_2_at_0_180_360_540() {
    let c = EngineConfig::default();
    assert_eq!(c.firing_interval_deg(), 180.0);
    for (cyl, phase) in [(1, 0.0), (3, 180.0), (4, 360.0), (2, 540.0)] {
        assert_eq!(c.phase_deg(cyl), Some(phase), "cylinder {cyl}");
    }
    assert_eq!(c.phase_deg(5), None);
}

#[test]
fn i6_and_v8_phases_follow_their_firing_orders() {
    let i6 = deploy("i6.toml");
    for (k, cyl) in [1, 5, 3, 6, 2, 4].into_iter().enumerate() {
        assert_eq!(
            i6.phase_deg(cyl),
            Some(120.0 * k as f64),
            "i6 cylinder {cyl}"
        );
    }
    let v8 = deploy("v8.toml");
    for (k, cyl) in [1, 8, 4, 3, 6, 5, 7, 2].into_iter().enumerate() {
        assert_eq!(
            v8.phase_deg(cyl),
            Some(90.0 * k as f64),
            "v8 cylinder {cyl}"
        );
    }
}

#[test]
fn one_degree_lasts_1_over_6n_seconds() {
    // anchors.md section 3: 333 us at 500 rpm, 111 us at 1500, 27.8 us at 6000, 23.8 us at 7000.
    for (rpm, us) in [
        (500.0, 333.3),
        (1500.0, 111.1),
        (6000.0, 27.8),
        (7000.0, 23.8),
    ] {
        let got = deg_to_s(1.0, rpm) * 1e6;
        assert!((got - us).abs() < 0.05, "{rpm} rpm: {got} us");
    }
    // A 720 deg cycle: 80 ms at 1500 rpm, 20 ms at 6000 rpm; and back.
    assert!((deg_to_s(720.0, 1500.0) - 0.080).abs() < 1e-15);
    assert!((deg_to_s(720.0, 6000.0) - 0.020).abs() < 1e-15);
    assert!((s_to_deg(3.6e-3, 1500.0) - 32.4).abs() < 1e-12);
    assert!((s_to_deg(3.6e-3, 6000.0) - 129.6).abs() < 1e-12);
}

#[test]
fn constant_crank_angle_cycle_and_cylinder_angle() {
    let crank = Crank::constant(1500.0).unwrap();
    assert_eq!(crank.angle_at(0.0), 0.0);
    // 1500 rpm = 9000 deg/s: one cycle in 80 ms.
    let s = crank.state_at(0.1);
    assert!((s.angle_deg - 900.0).abs() < 1e-9);
    assert_eq!(s.cycle, 1);
    assert!((s.cycle_angle_deg - 180.0).abs() < 1e-9);
    assert_eq!(s.rpm, 1500.0);
    // Cylinder 3 (phase 180) is at its firing TDC, cylinder 2 (phase 540) 360 deg into its cycle.
    assert!(s.cylinder_angle_deg(180.0).abs() < 1e-9);
    assert!((s.cylinder_angle_deg(540.0) - 360.0).abs() < 1e-9);
    assert!((crank.time_at(900.0) - 0.1).abs() < 1e-15);
    let before = crank.state_at(-0.01);
    assert_eq!(before.cycle, -1);
    assert!((before.cycle_angle_deg - 630.0).abs() < 1e-9);
}

#[test]
fn ramp_angle_is_the_exact_integral_and_time_at_inverts_it() {
    let profile = SpeedProfile::Ramp {
        from_rpm: 1500.0,
        to_rpm: 6000.0,
        start_s: 0.5,
        duration_s: 2.0,
    };
    let crank = Crank::new(&profile).unwrap();
    // 0.5 s at 1500 rpm, 2 s linear to 6000 rpm, then 6000 rpm.
    let at = |t: f64| {
        let a = 9000.0 * t.min(0.5);
        let tau = (t - 0.5).clamp(0.0, 2.0);
        let b = 6.0 * (1500.0 * tau + 0.5 * 2250.0 * tau * tau);
        let c = 36_000.0 * (t - 2.5).max(0.0);
        a + b + c
    };
    for t in [0.0, 0.25, 0.5, 0.7, 1.5, 2.5, 3.0] {
        assert!((crank.angle_at(t) - at(t)).abs() < 1e-9, "t = {t}");
        assert!((crank.time_at(at(t)) - t).abs() < 1e-12, "t = {t}");
    }
    assert!((crank.rpm_at(1.5) - 3750.0).abs() < 1e-9);
    assert_eq!(crank.rpm_at(10.0), 6000.0);
}

#[test]
fn a_decelerating_table_inverts_too() {
    let profile = SpeedProfile::Table {
        points: vec![[0.0, 6000.0], [0.1, 1000.0], [0.3, 1000.0], [0.4, 3000.0]],
    };
    let crank = Crank::new(&profile).unwrap();
    let mut last = f64::NEG_INFINITY;
    for k in 0..=500 {
        let t = k as f64 * 1e-3;
        let a = crank.angle_at(t);
        assert!(a > last, "angle increases");
        last = a;
        assert!((crank.time_at(a) - t).abs() < 1e-12, "t = {t}");
    }
}

#[test]
fn speed_tables_parse_from_text() {
    let text = "# a run-up\ntime_s,rpm\n0,800\n\n1.0, 1500\n2.5,6000\n";
    let p = SpeedProfile::from_csv_str(text).unwrap();
    assert_eq!(
        p,
        SpeedProfile::Table {
            points: vec![[0.0, 800.0], [1.0, 1500.0], [2.5, 6000.0]]
        }
    );
    let crank = Crank::new(&p).unwrap();
    crank.check_range(&EngineConfig::default().speed).unwrap();
    let err = Crank::constant(7000.0)
        .unwrap()
        .check_range(&EngineConfig::default().speed)
        .unwrap_err();
    assert!(
        err.to_string().contains("7000") && err.to_string().contains("800..=6500"),
        "{err}"
    );
}

#[test]
fn bad_speed_tables_name_line_or_field_and_value() {
    let err = SpeedProfile::from_csv_str("time_s,rpm\n0,800\n1,fast\n").unwrap_err();
    assert_eq!(
        err,
        ProfileError::Table {
            line: 3,
            detail: "rpm must be a number, got `fast`".to_string()
        }
    );
    let err = SpeedProfile::from_csv_str("t,n\n0,800\n").unwrap_err();
    assert!(
        err.to_string().contains("line 1") && err.to_string().contains("time_s,rpm"),
        "{err}"
    );
    let err = SpeedProfile::from_csv_str("0,800,3\n").unwrap_err();
    assert!(err.to_string().contains("two fields"), "{err}");
    let err = SpeedProfile::from_csv_str("0,800\n1,-5\n").unwrap_err();
    assert!(
        err.to_string().contains("speed.points[1] rpm") && err.to_string().contains("got -5"),
        "{err}"
    );
    let err = SpeedProfile::from_csv_str("0,800\n0,900\n").unwrap_err();
    assert!(
        err.to_string().contains("speed.points[1] time_s")
            && err.to_string().contains("increasing"),
        "{err}"
    );
    let err = SpeedProfile::from_csv_str("# nothing\n").unwrap_err();
    assert!(err.to_string().contains("at least one"), "{err}");
    let err = Crank::new(&SpeedProfile::Ramp {
        from_rpm: 1000.0,
        to_rpm: 2000.0,
        start_s: 0.0,
        duration_s: 0.0,
    })
    .unwrap_err();
    assert!(
        err.to_string().contains("speed.duration_s") && err.to_string().contains("got 0"),
        "{err}"
    );
}

#[test]
fn profiles_read_from_toml_with_unknown_fields_rejected() {
    let p: SpeedProfile = toml::from_str(
        "kind = \"ramp\"\nfrom_rpm = 800\nto_rpm = 3000\nstart_s = 0\nduration_s = 1.5\n",
    )
    .unwrap();
    assert!(matches!(p, SpeedProfile::Ramp { to_rpm, .. } if to_rpm == 3000.0));
    let p: SpeedProfile =
        toml::from_str("kind = \"table\"\npoints = [[0, 800], [1, 1500]]\n").unwrap();
    assert!(matches!(p, SpeedProfile::Table { ref points } if points.len() == 2));
    let err =
        toml::from_str::<SpeedProfile>("kind = \"constant\"\nrpm = 800\nrpms = 3\n").unwrap_err();
    assert!(err.to_string().contains("rpms"), "{err}");
}
