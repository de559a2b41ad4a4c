//! Messages, names, header checks and configuration, without a transport.

use camless_bus::{
    check_header, BusConfig, CrankState, EngineId, HeaderError, Health, HealthState, Stream,
    TraceBatch, TraceSample, TransitionKind, ValveCommand, ValveEvent, ValveId, MAGIC,
    WIRE_VERSION,
};

#[test]
fn optional_event_fields_keep_value_and_bit_together() {
    let mut e = ValveEvent::default();
    assert_eq!(e.actual_deg(), None);
    e.set_actual_deg(Some(12.5));
    e.set_contact_velocity_mps(Some(0.05));
    assert_eq!(e.actual_deg(), Some(12.5));
    assert_eq!(e.contact_velocity_mps(), Some(0.05));
    assert_eq!(
        e.valid,
        ValveEvent::HAS_ACTUAL | ValveEvent::HAS_CONTACT_VELOCITY
    );
    e.set_actual_deg(None);
    assert_eq!((e.actual_deg(), e.actual_deg), (None, 0.0));
    assert_eq!(e.valid, ValveEvent::HAS_CONTACT_VELOCITY);
    // A valid zero is not an absent value.
    e.set_touch_deg(Some(0.0));
    assert_eq!(e.touch_deg(), Some(0.0));
}

#[test]
fn enums_on_the_wire_are_decoded_with_errors() {
    let mut e = ValveEvent::default();
    assert!(e.kind().is_err());
    e.set_kind(TransitionKind::Close);
    assert_eq!(e.kind, 2);
    assert_eq!(e.kind(), Ok(TransitionKind::Close));
    e.kind = 9;
    let err = e.kind().expect_err("9 is no kind");
    assert_eq!(
        err.to_string(),
        "ValveEvent.kind must be 1 (open) or 2 (close), got 9"
    );

    let mut h = Health::default();
    h.set_state(HealthState::Faulted);
    assert_eq!(h.state(), Ok(HealthState::Faulted));
    h.state = 0;
    assert!(h.state().is_err());
}

#[test]
fn command_and_crank_flags() {
    let mut c = ValveCommand::default();
    assert!(c.flies());
    assert_eq!(c.gas(), None);
    c.flags = ValveCommand::GAS;
    c.gas_force_n = 800.0;
    c.gas_tau_s = 1e-3;
    assert_eq!(c.gas(), Some((800.0, 1e-3)));
    c.flags |= ValveCommand::DEACTIVATED;
    assert!(!c.flies());

    let mut s = CrankState {
        granted_until_s: 0.5,
        ..CrankState::default()
    };
    assert_eq!(s.grant_s(), None);
    s.flags = CrankState::VIRTUAL;
    assert_eq!(s.grant_s(), Some(0.5));
    assert!(!s.is_stop());
}

#[test]
fn trace_batch_is_bounded() {
    let mut b = TraceBatch::default();
    assert!(b.is_empty());
    for i in 0..TraceBatch::CAPACITY {
        assert!(b.push(TraceSample {
            t_s: i as f64,
            ..TraceSample::ZERO
        }));
    }
    assert!(b.is_full());
    assert!(!b.push(TraceSample::ZERO));
    assert_eq!(b.samples().len(), TraceBatch::CAPACITY);
    assert_eq!(b.samples()[63].t_s, 63.0);
    // A corrupt count from another process is cut, never an out-of-bounds slice.
    b.count = 1000;
    assert_eq!(b.samples().len(), TraceBatch::CAPACITY);
    b.clear();
    assert!(b.is_empty());
    assert_eq!(b, TraceBatch::default());
}

#[test]
fn header_check_names_what_is_wrong() {
    let ok = ValveCommand::default();
    assert_eq!(check_header(&ok), Ok(()));

    let mut old = ok;
    old.header.version = WIRE_VERSION + 1;
    let err = check_header(&old).expect_err("other version");
    assert_eq!(
        err,
        HeaderError::VersionMismatch {
            expected: WIRE_VERSION,
            got: WIRE_VERSION + 1,
            message: "ValveCommand"
        }
    );
    assert!(err.to_string().contains("wire version must be 3"), "{err}");

    let mut zero = ok;
    zero.header.magic = 0;
    assert_eq!(
        check_header(&zero),
        Err(HeaderError::BadMagic {
            expected: MAGIC,
            got: 0,
            message: "ValveCommand"
        })
    );

    let mut wrong = ok;
    wrong.header.kind = 3;
    assert_eq!(
        check_header(&wrong),
        Err(HeaderError::WrongKind {
            expected: 2,
            got: 3,
            message: "ValveCommand"
        })
    );
}

#[test]
fn ids_are_validated_with_field_value_and_expectation() {
    assert_eq!(
        ValveId::new("c1.in1").map(|v| v.to_string()),
        Ok("c1.in1".into())
    );
    assert!(EngineId::new("bench-1_a").is_ok());
    let cases = [
        ("", "it is empty"),
        ("C1", "character 'C' at position 0"),
        ("c1/in1", "character '/' at position 2"),
        (".c1", "character '.' at position 0"),
        ("c1 in1", "character ' ' at position 2"),
    ];
    for (value, problem) in cases {
        let err = ValveId::new(value).expect_err(value);
        assert_eq!(err.field, "valve_id");
        assert_eq!(err.value, value);
        assert!(err.problem.contains(problem), "{value:?}: {}", err.problem);
        assert!(err
            .to_string()
            .starts_with("valve_id must be 1 to 32 characters"));
    }
    let long = "a".repeat(33);
    let err = EngineId::new(&long).expect_err("too long");
    assert_eq!(err.field, "engine_id");
    assert_eq!(err.problem, "it has 33 characters");
}

#[test]
fn service_names_follow_the_scheme() {
    let e = EngineId::new("e1").expect("id");
    let v = ValveId::new("c3.ex2").expect("id");
    assert_eq!(Stream::crank(&e).name(), "camless/e1/crank");
    assert_eq!(
        Stream::command(&e, &v).name(),
        "camless/e1/valve/c3.ex2/command"
    );
    assert_eq!(
        Stream::event(&e, &v).name(),
        "camless/e1/valve/c3.ex2/event"
    );
    assert_eq!(Stream::ack(&e, &v).name(), "camless/e1/valve/c3.ex2/ack");
    assert_eq!(
        Stream::trace(&e, &v).name(),
        "camless/e1/valve/c3.ex2/trace"
    );
    assert_eq!(
        Stream::health(&e, &v).name(),
        "camless/e1/valve/c3.ex2/health"
    );
    assert_eq!(
        Stream::scheduler_health(&e).name(),
        "camless/e1/scheduler/health"
    );
    let (ping, pong) = Stream::ping_pair(&e, "pp").expect("pair");
    assert_eq!(
        (ping.name(), pong.name()),
        ("camless/e1/bench/pp/ping", "camless/e1/bench/pp/pong")
    );
    assert!(Stream::ping_pair(&e, "a/b").is_err());
}

#[test]
fn bus_config_is_validated() {
    assert_eq!(BusConfig::default().validate(), Ok(()));
    let a = BusConfig::unique("x");
    let b = BusConfig::unique("x");
    assert_ne!(a.prefix, b.prefix);
    assert_eq!(a.validate(), Ok(()));

    let bad = BusConfig {
        prefix: "a/b".into(),
        ..BusConfig::default()
    };
    let err = bad.validate().expect_err("slash");
    assert_eq!(err.field, "prefix");
    assert_eq!(err.value, "\"a/b\"");

    let bad = BusConfig {
        buffer: 0,
        ..BusConfig::default()
    };
    assert_eq!(
        bad.validate().map_err(|e| e.to_string()),
        Err("buffer must be 1 to 4096, got 0".into())
    );
}
