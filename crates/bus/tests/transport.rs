//! Transport semantics, run on both implementations: real iceoryx2 services (a unique prefix
//! per test) and the in-process hub, with real threads.

use std::thread;
use std::time::{Duration, Instant};

mod common;
use common::*;

use camless_bus::{
    BusConfig, CrankState, InProcHub, InProcTransport, Iox2Transport, Receiver, SendError, Sender,
    Stream, TraceBatch, Transport, ValveCommand, ValveEvent, WaitMode, Wake,
};

/// Makes endpoints of one bus, one per thread (iceoryx2 ports are not `Send`).
trait Bus: Clone + Send + 'static {
    type T: Transport;
    fn new(config: BusConfig) -> Self;
    fn endpoint(&self, name: &str) -> Self::T;
    /// Checks that the bus left nothing behind (after every endpoint is dropped).
    fn finish(&self) {}
}

#[derive(Clone)]
struct Iox(BusConfig);

impl Bus for Iox {
    type T = Iox2Transport;
    fn new(config: BusConfig) -> Self {
        Self(config)
    }
    fn endpoint(&self, name: &str) -> Iox2Transport {
        Iox2Transport::new(&self.0, name).expect("iceoryx2 node")
    }
    fn finish(&self) {
        finish(&self.0);
    }
}

#[derive(Clone)]
struct InProc(InProcHub);

impl Bus for InProc {
    type T = InProcTransport;
    fn new(config: BusConfig) -> Self {
        Self(InProcHub::new(&config).expect("config"))
    }
    fn endpoint(&self, _name: &str) -> InProcTransport {
        self.0.endpoint()
    }
}

/// CPU time this thread has used [ns] (first field of /proc/thread-self/schedstat).
fn thread_cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .expect("/proc/thread-self/schedstat")
}

const N: u64 = 10_000;

fn ten_thousand_arrive_in_order<B: Bus>(bus: B) {
    let (e, v) = ids();
    let rx_end = bus.endpoint("scheduler");
    let mut rx = rx_end.receiver(&Stream::event(&e, &v)).expect("receiver");

    // The start-up contract: the sender sends one message and bursts only once the receiver
    // has seen it (and so is connected; iceoryx2 connects receivers lazily).
    let (go_tx, go_rx) = std::sync::mpsc::channel::<()>();
    let tx_bus = bus.clone();
    let (e2, v2) = (e.clone(), v.clone());
    let sender = thread::spawn(move || {
        let end = tx_bus.endpoint("valve c1.in1");
        let mut tx = end.sender(&Stream::event(&e2, &v2)).expect("sender");
        assert_eq!(tx.receivers(), 1);
        for cycle in 1..=N {
            if cycle == 2 {
                go_rx.recv().expect("go");
            }
            let sent = tx
                .send(ValveEvent {
                    cycle,
                    ..ValveEvent::default()
                })
                .expect("send");
            assert_eq!((sent.seq, sent.receivers), (cycle, 1));
        }
        tx.last_seq()
    });

    let mut cycles = Vec::with_capacity(N as usize);
    let start = Instant::now();
    while (cycles.len() as u64) < N {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "stalled at {}",
            cycles.len()
        );
        match rx_end.wait(Duration::from_secs(1)).expect("wait") {
            Wake::Ready | Wake::Timeout => {}
            Wake::Terminate => panic!("terminated"),
        }
        while let Some(ev) = rx.try_recv().expect("recv") {
            assert_eq!(ev.header.seq, ev.cycle);
            cycles.push(ev.cycle);
            if ev.cycle == 1 {
                go_tx.send(()).expect("go");
            }
        }
    }
    assert_eq!(sender.join().expect("sender thread"), N);
    assert!(cycles.iter().copied().eq(1..=N), "not the exact sequence");
    let g = rx.gaps();
    assert_eq!((g.received(), g.lost(), g.reordered()), (N, 0, 0));
    assert_eq!(g.last_seq(), Some(N));
    drop((rx, rx_end));
    bus.finish();
}

fn every_receiver_gets_everything<B: Bus>(bus: B) {
    let (e, _) = ids();
    let ends: Vec<_> = (0..3)
        .map(|i| bus.endpoint(&format!("valve {i}")))
        .collect();
    let mut rxs: Vec<_> = ends
        .iter()
        .map(|t| t.receiver(&Stream::crank(&e)).expect("receiver"))
        .collect();
    let sched = bus.endpoint("scheduler");
    let mut tx = sched.sender(&Stream::crank(&e)).expect("sender");
    for k in 0..100 {
        let sent = tx
            .send(CrankState {
                angle_deg: f64::from(k),
                ..CrankState::default()
            })
            .expect("send");
        assert_eq!(sent.receivers, 3);
    }
    for rx in &mut rxs {
        let mut n = 0;
        while let Some(s) = rx.try_recv().expect("recv") {
            assert_eq!(s.angle_deg, f64::from(n));
            n += 1;
        }
        assert_eq!(n, 100);
        assert_eq!(rx.gaps().gaps(), 0);
    }
    drop((rxs, ends, tx, sched));
    bus.finish();
}

fn reliable_stream_fails_instead_of_overwriting<B: Bus>(bus: B, timeout: Duration) {
    let (e, v) = ids();
    let end = bus.endpoint("valve");
    let mut rx = end.receiver(&Stream::command(&e, &v)).expect("receiver");
    let mut tx = end.sender(&Stream::command(&e, &v)).expect("sender");
    assert_eq!(rx.try_recv().expect("connect"), None);
    let cmd = |cycle| ValveCommand {
        cycle,
        ..ValveCommand::default()
    };
    for c in 1..=4 {
        tx.send(cmd(c)).expect("room");
    }
    let t0 = Instant::now();
    let err = tx.send(cmd(5)).expect_err("buffer of 4 is full");
    assert!(t0.elapsed() >= timeout, "gave up after {:?}", t0.elapsed());
    assert!(matches!(err, SendError::Full { seq: 5, .. }), "{err:?}");
    // Nothing was overwritten: the four oldest are there, in order.
    for c in 1..=4 {
        assert_eq!(rx.try_recv().expect("recv").map(|m| m.cycle), Some(c));
    }
    tx.send(cmd(6)).expect("room again");
    assert_eq!(rx.try_recv().expect("recv").map(|m| m.cycle), Some(6));
    assert_eq!((rx.gaps().lost(), rx.gaps().reordered()), (1, 0));
    drop((rx, tx, end));
    bus.finish();
}

/// iceoryx2 only: a receiver that has not looked at its queue since the sender appeared is
/// not connected; once its buffer is full, iceoryx2 discards for it without waiting. The
/// sender reports it instead of losing the message silently.
#[test]
fn unconnected_full_receiver_is_reported() {
    let config = small("unconnected");
    let _domain = Domain(config.prefix.clone());
    let bus = Iox::new(config);
    let (e, v) = ids();
    let end = bus.endpoint("valve");
    let mut rx = end.receiver(&Stream::command(&e, &v)).expect("receiver");
    let mut tx = end.sender(&Stream::command(&e, &v)).expect("sender");
    for c in 1..=4 {
        tx.send(ValveCommand {
            cycle: c,
            ..ValveCommand::default()
        })
        .expect("room");
    }
    let err = tx.send(ValveCommand::default()).expect_err("undelivered");
    assert!(
        matches!(
            err,
            SendError::Undelivered {
                seq: 5,
                delivered: 0,
                receivers: 1,
                ..
            }
        ),
        "{err:?}"
    );
    let cycles: Vec<u64> = std::iter::from_fn(|| rx.try_recv().expect("recv"))
        .map(|m| m.cycle)
        .collect();
    assert_eq!(cycles, [1, 2, 3, 4]);
    drop((rx, tx, end));
    bus.finish();
}

fn telemetry_drops_are_counted<B: Bus>(bus: B) {
    let (e, v) = ids();
    let end = bus.endpoint("bridge");
    let mut rx = end.receiver(&Stream::trace(&e, &v)).expect("receiver");
    let mut tx = end.sender(&Stream::trace(&e, &v)).expect("sender");
    assert_eq!(rx.try_recv().expect("connect"), None);
    let t0 = Instant::now();
    for _ in 0..5 {
        tx.send(TraceBatch::default())
            .expect("telemetry never fails");
    }
    assert!(
        t0.elapsed() < Duration::from_millis(50),
        "telemetry must not block"
    );
    assert_eq!(tx.dropped(), 3);
    let mut seqs = Vec::new();
    while let Some(b) = rx.try_recv().expect("recv") {
        seqs.push(b.header.seq);
    }
    assert_eq!(seqs, [1, 2]);
    tx.send(TraceBatch::default()).expect("send");
    assert_eq!(rx.try_recv().expect("recv").map(|b| b.header.seq), Some(6));
    assert_eq!(rx.gaps().lost(), 3);
    drop((rx, tx, end));
    bus.finish();
}

fn wait_wakes_on_any_receiver_and_times_out<B: Bus>(bus: B) {
    let (e, v) = ids();
    let end = bus.endpoint("valve");
    let mut cmd = end.receiver(&Stream::command(&e, &v)).expect("receiver");
    let mut crank = end.receiver(&Stream::crank(&e)).expect("receiver");
    let mut ack = end.receiver(&Stream::ack(&e, &v)).expect("receiver");

    let t0 = Instant::now();
    assert_eq!(
        end.wait(Duration::from_millis(100)).expect("wait"),
        Wake::Timeout
    );
    assert!(t0.elapsed() >= Duration::from_millis(100));

    let tx_bus = bus.clone();
    let e2 = e.clone();
    let sender = thread::spawn(move || {
        let end = tx_bus.endpoint("scheduler");
        let mut tx = end.sender(&Stream::crank(&e2)).expect("sender");
        thread::sleep(Duration::from_millis(50));
        tx.send(CrankState::default()).expect("send");
        // Keep the sender alive until the receiver has read.
        thread::sleep(Duration::from_millis(300));
    });
    // `Ready` means "may have messages" (a new sender also wakes its receivers, so they
    // connect): loop until the message is there.
    let t0 = Instant::now();
    let mut wakes = 0;
    loop {
        assert_eq!(end.wait(Duration::from_secs(5)).expect("wait"), Wake::Ready);
        wakes += 1;
        if crank.try_recv().expect("recv").is_some() {
            break;
        }
        assert!(wakes < 10, "woke {wakes} times without the message");
    }
    assert!(
        t0.elapsed() < Duration::from_secs(2),
        "woke after {:?}",
        t0.elapsed()
    );
    assert!(cmd.try_recv().expect("recv").is_none());
    assert!(ack.try_recv().expect("recv").is_none());
    sender.join().expect("sender thread");
    drop((cmd, crank, ack, end));
    bus.finish();
}

fn idle_waits_use_no_cpu<B: Bus>(bus: B) {
    let (e, v) = ids();
    let end = bus.endpoint("valve");
    let mut rx = end.receiver(&Stream::command(&e, &v)).expect("receiver");
    let wait = Duration::from_millis(200);

    let (cpu0, t0) = (thread_cpu_ns(), Instant::now());
    assert_eq!(end.wait(wait).expect("wait"), Wake::Timeout);
    let (cpu, elapsed) = (thread_cpu_ns() - cpu0, t0.elapsed());
    assert!(elapsed >= wait, "returned after {elapsed:?}");
    assert!(elapsed < wait * 5, "returned after {elapsed:?}");
    assert!(
        cpu < 50_000_000,
        "Transport::wait used {} ms of CPU",
        cpu / 1_000_000
    );

    let (cpu0, t0) = (thread_cpu_ns(), Instant::now());
    assert_eq!(rx.recv_timeout(wait).expect("recv"), None);
    let (cpu, elapsed) = (thread_cpu_ns() - cpu0, t0.elapsed());
    assert!(elapsed >= wait, "returned after {elapsed:?}");
    assert!(
        cpu < 50_000_000,
        "recv_timeout used {} ms of CPU",
        cpu / 1_000_000
    );
    drop((rx, end));
    bus.finish();
}

fn spin_mode_burns_cpu_while_waiting<B: Bus>(bus: B) {
    // The contrast to `idle_waits_use_no_cpu`, so that test is known to measure something.
    let (e, v) = ids();
    let end = bus.endpoint("valve");
    let _rx = end.receiver(&Stream::command(&e, &v)).expect("receiver");
    let cpu0 = thread_cpu_ns();
    assert_eq!(
        end.wait(Duration::from_millis(200)).expect("wait"),
        Wake::Timeout
    );
    let cpu = thread_cpu_ns() - cpu0;
    assert!(
        cpu > 10_000_000,
        "spinning used only {} ms of CPU",
        cpu / 1_000_000
    );
    drop((_rx, end));
    bus.finish();
}

fn small(tag: &str) -> BusConfig {
    BusConfig {
        buffer: 4,
        telemetry_buffer: 2,
        send_timeout: Duration::from_millis(20),
        ..BusConfig::unique(tag)
    }
}

fn spin(tag: &str) -> BusConfig {
    BusConfig::unique(tag).with_wait_mode(WaitMode::Spin)
}

fn reliable_full_20ms<B: Bus>(bus: B) {
    reliable_stream_fails_instead_of_overwriting(bus, Duration::from_millis(20))
}

/// One test per implementation: `mod <name> { fn iceoryx2(), fn inproc() }`.
macro_rules! both {
    ($name:ident, $f:ident) => {
        both!($name, BusConfig::unique, $f);
    };
    ($name:ident, $config:expr, $f:ident) => {
        mod $name {
            use super::*;
            #[test]
            fn iceoryx2() {
                let config = ($config)(stringify!($name));
                let _domain = Domain(config.prefix.clone());
                $f(Iox::new(config));
            }
            #[test]
            fn inproc() {
                $f(InProc::new(($config)(stringify!($name))));
            }
        }
    };
}

both!(ten_thousand, ten_thousand_arrive_in_order);
both!(ten_thousand_spin, spin, ten_thousand_arrive_in_order);
both!(fan_out, every_receiver_gets_everything);
both!(reliable_full, small, reliable_full_20ms);
both!(telemetry_full, small, telemetry_drops_are_counted);
both!(wait_any, wait_wakes_on_any_receiver_and_times_out);
both!(idle_cpu, idle_waits_use_no_cpu);
both!(spin_cpu, spin, spin_mode_burns_cpu_while_waiting);
