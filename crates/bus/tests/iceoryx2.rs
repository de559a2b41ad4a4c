//! The two version layers over real iceoryx2 services, and the latency helper.

use std::time::Duration;

mod common;
use common::*;

use camless_bus::latency::ping_pong;
use camless_bus::{
    iceoryx2_config, BusConfig, HeaderError, Iox2Transport, OpenError, Receiver, RecvError, Stream,
    Transport, ValveCommand, WaitMode, WIRE_VERSION,
};
use iceoryx2::prelude::*;

/// A message from a build of another wire version, written by a raw iceoryx2 publisher on the
/// same service (same type name, size and alignment, so iceoryx2 connects), is refused with a
/// typed error; the stream goes on.
#[test]
fn other_wire_version_is_refused() {
    let config = BusConfig::unique("version");
    let _domain = Domain(config.prefix.clone());
    let (e, v) = ids();
    let stream = Stream::command(&e, &v);
    {
        let bus = Iox2Transport::new(&config, "valve").expect("node");
        let mut rx = bus.receiver(&stream).expect("receiver");

        let node = NodeBuilder::new()
            .config(&iceoryx2_config(&config).expect("config"))
            .create::<ipc::Service>()
            .expect("raw node");
        let service = node
            .service_builder(&ServiceName::new(stream.name()).expect("name"))
            .publish_subscribe::<ValveCommand>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(1)
            .max_subscribers(1)
            .max_publishers(1)
            .max_nodes(1)
            .open()
            .expect("raw open");
        let publisher = service.publisher_builder().create().expect("raw publisher");
        assert_eq!(rx.try_recv().expect("connect"), None);

        let mut old = ValveCommand {
            cycle: 1,
            ..ValveCommand::default()
        };
        old.header.version = WIRE_VERSION + 1;
        old.header.seq = 1;
        publisher.send_copy(old).expect("raw send");
        let err = rx.try_recv().expect_err("refused");
        assert_eq!(
            err,
            RecvError::Header {
                stream: stream.name().to_owned(),
                error: HeaderError::VersionMismatch {
                    expected: WIRE_VERSION,
                    got: WIRE_VERSION + 1,
                    message: "ValveCommand"
                }
            }
        );
        assert_eq!(rx.gaps().received(), 0, "a refused message is not counted");

        let mut good = ValveCommand {
            cycle: 2,
            ..ValveCommand::default()
        };
        good.header.seq = 1;
        publisher.send_copy(good).expect("raw send");
        assert_eq!(rx.try_recv().expect("accepted").map(|m| m.cycle), Some(2));
    }
    finish(&config);
}

/// A service of the same name with another payload type is refused at open, before any byte
/// is read.
#[test]
fn other_payload_type_is_refused_at_open() {
    let config = BusConfig::unique("types");
    let _domain = Domain(config.prefix.clone());
    let (e, v) = ids();
    let stream = Stream::command(&e, &v);
    {
        let node = NodeBuilder::new()
            .config(&iceoryx2_config(&config).expect("config"))
            .create::<ipc::Service>()
            .expect("raw node");
        let _service = node
            .service_builder(&ServiceName::new(stream.name()).expect("name"))
            .publish_subscribe::<u64>()
            .enable_safe_overflow(false)
            .open_or_create()
            .expect("raw service");

        let bus = Iox2Transport::new(&config, "valve").expect("node");
        let err = bus.receiver(&stream).expect_err("incompatible");
        match err {
            OpenError::Incompatible { stream: s, detail } => {
                assert_eq!(s, stream.name());
                assert!(detail.contains("IncompatibleTypes"), "{detail}");
            }
            other => panic!("{other:?}"),
        }
    }
    finish(&config);
}

#[test]
fn ping_pong_measures_round_trips() {
    for (mode, n) in [(WaitMode::WaitSet, 500), (WaitMode::Spin, 300)] {
        let config = BusConfig::unique("pingpong");
        let _domain = Domain(config.prefix.clone());
        let s = ping_pong(&config, n, mode).expect("ping-pong");
        assert_eq!(s.iterations, n);
        assert!(s.min_ns > 0 && s.min_ns <= s.p50_ns && s.p50_ns <= s.p99_ns);
        assert!(s.p99_ns <= s.p999_ns && s.p999_ns <= s.max_ns);
        assert!(
            s.p50_ns < Duration::from_millis(100).as_nanos() as u64,
            "{s}"
        );
        finish(&config);
    }
}
