//! Real second processes: this test binary runs itself as the peer (`child` below, selected by
//! the `CAMLESS_BUS_CHILD` environment variable), over a prefix of the parent's.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::*;

use camless_bus::{
    cleanup_stale, leftover_files, remove_domain, BusConfig, Health, HealthState, Iox2Transport,
    Receiver, Sender, Stream, Transport, ValveCommand, ValveEvent, Wake,
};

const ROLE: &str = "CAMLESS_BUS_CHILD";
const PREFIX: &str = "CAMLESS_BUS_PREFIX";
const N: u64 = 10_000;

/// A child process, killed if the test fails before it has been waited for.
struct Peer(Child);

impl Drop for Peer {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Starts this test binary as a child running only `child` in `role`, stdout piped.
fn spawn(role: &str, prefix: &str) -> (Peer, BufReader<std::process::ChildStdout>) {
    let exe = std::env::current_exe().expect("test binary");
    let mut child = Command::new(exe)
        .args(["--exact", "child", "--nocapture", "--test-threads=1"])
        .env(ROLE, role)
        .env(PREFIX, prefix)
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn child");
    let out = BufReader::new(child.stdout.take().expect("stdout"));
    (Peer(child), out)
}

/// Reads child lines until `READY`.
fn await_ready(out: &mut BufReader<std::process::ChildStdout>) {
    let mut line = String::new();
    loop {
        line.clear();
        let n = out.read_line(&mut line).expect("child stdout");
        assert!(n > 0, "child exited before READY");
        // libtest prints "test child ... " first, so the word ends a line.
        if line.trim_end().ends_with("READY") {
            return;
        }
    }
}

/// The peer. A no-op when run as an ordinary test.
#[test]
fn child() {
    let Ok(role) = std::env::var(ROLE) else {
        return;
    };
    let config = BusConfig {
        prefix: std::env::var(PREFIX).expect("prefix"),
        ..BusConfig::default()
    };
    let (e, v) = ids();
    match role.as_str() {
        // A valve: echo every command as an event, then report its receive statistics.
        "valve" => {
            let bus = Iox2Transport::new(&config, "valve c1.in1").expect("node");
            let mut commands = bus.receiver(&Stream::command(&e, &v)).expect("receiver");
            let mut events = bus.sender(&Stream::event(&e, &v)).expect("sender");
            let mut health = bus.sender(&Stream::health(&e, &v)).expect("sender");
            println!("READY");
            let mut last = 0;
            while last < N {
                match bus.wait(Duration::from_secs(10)).expect("wait") {
                    Wake::Ready => {}
                    other => panic!("valve: {other:?} at command {last}"),
                }
                while let Some(cmd) = commands.try_recv().expect("recv") {
                    last = cmd.cycle;
                    events
                        .send(ValveEvent {
                            cycle: cmd.cycle,
                            target_deg: cmd.open_deg,
                            valve_index: cmd.valve_index,
                            ..ValveEvent::default()
                        })
                        .expect("send event");
                }
            }
            let mut h = Health {
                process_id: std::process::id(),
                gaps_seen: commands.gaps().gaps(),
                last_seq_seen: commands.gaps().last_seq().unwrap_or(0),
                ..Health::default()
            };
            h.set_state(HealthState::Stopping);
            health.send(h).expect("send health");
            // Stay until the parent has the last messages (a sender that leaves at once
            // may take undelivered samples with it).
            std::thread::sleep(Duration::from_millis(500));
        }
        // A process that opens the bus and waits to be killed.
        "victim" => {
            let bus = Iox2Transport::new(&config, "victim").expect("node");
            let _rx = bus.receiver(&Stream::command(&e, &v)).expect("receiver");
            let _tx = bus.sender(&Stream::event(&e, &v)).expect("sender");
            println!("READY");
            std::thread::sleep(Duration::from_secs(60));
        }
        other => panic!("unknown role {other}"),
    }
}

#[test]
fn ten_thousand_commands_and_events_across_processes() {
    let config = BusConfig::unique("xproc");
    let _domain = Domain(config.prefix.clone());
    let (e, v) = ids();
    {
        let bus = Iox2Transport::new(&config, "scheduler").expect("node");
        let mut events = bus.receiver(&Stream::event(&e, &v)).expect("receiver");
        let mut health = bus.receiver(&Stream::health(&e, &v)).expect("receiver");
        let mut commands = bus.sender(&Stream::command(&e, &v)).expect("sender");

        let (mut child, mut out) = spawn("valve", &config.prefix);
        await_ready(&mut out);

        let mut got: Vec<(u64, f64)> = Vec::with_capacity(N as usize);
        fn drain(events: &mut impl Receiver<ValveEvent>, got: &mut Vec<(u64, f64)>) {
            while let Some(ev) = events.try_recv().expect("recv event") {
                got.push((ev.cycle, ev.target_deg));
            }
        }
        // Start-up contract: one command, then the burst once the valve has answered it.
        let cmd = |cycle: u64| ValveCommand {
            cycle,
            open_deg: cycle as f64 * 0.5,
            valve_index: 7,
            ..ValveCommand::default()
        };
        commands.send(cmd(1)).expect("first command");
        assert_eq!(
            events
                .recv_timeout(Duration::from_secs(10))
                .expect("recv")
                .map(|e| e.cycle),
            Some(1)
        );
        got.push((1, 0.5));
        for cycle in 2..=N {
            let sent = commands.send(cmd(cycle)).expect("send command");
            assert_eq!(sent.receivers, 1);
            drain(&mut events, &mut got);
        }
        let start = Instant::now();
        while (got.len() as u64) < N {
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "stalled at {}",
                got.len()
            );
            bus.wait(Duration::from_millis(100)).expect("wait");
            drain(&mut events, &mut got);
        }
        let h = health
            .recv_timeout(Duration::from_secs(10))
            .expect("recv")
            .expect("health");
        let status = child.0.wait().expect("child");
        assert!(status.success(), "child failed: {status}");

        assert!(
            got.iter()
                .enumerate()
                .all(|(i, &(c, t))| c == i as u64 + 1 && t == c as f64 * 0.5),
            "events not the exact sequence"
        );
        assert_eq!((events.gaps().lost(), events.gaps().reordered()), (0, 0));
        assert_eq!(events.gaps().last_seq(), Some(N));
        assert_eq!(
            (h.gaps_seen, h.last_seq_seen),
            (0, N),
            "the valve's view of the commands"
        );
        assert_eq!(h.state(), Ok(HealthState::Stopping));
        assert_ne!(h.process_id, std::process::id());
    }
    remove_domain(&config.prefix).expect("remove domain");
    assert_eq!(
        leftover_files(&config.prefix),
        Vec::<std::path::PathBuf>::new()
    );
}

#[test]
fn killed_process_is_cleaned_up() {
    let config = BusConfig::unique("kill");
    let _domain = Domain(config.prefix.clone());
    let (mut child, mut out) = spawn("victim", &config.prefix);
    await_ready(&mut out);
    assert!(!leftover_files(&config.prefix).is_empty());
    let alive = cleanup_stale(&config.prefix).expect("cleanup");
    assert_eq!(
        (alive.alive, alive.removed),
        (1, 0),
        "a live node is left alone"
    );

    child.0.kill().expect("SIGKILL");
    child.0.wait().expect("reap");
    let report = cleanup_stale(&config.prefix).expect("cleanup");
    assert_eq!((report.removed, report.failed, report.alive), (1, 0, 0));
    assert_eq!(cleanup_stale(&config.prefix).expect("again").removed, 0);

    remove_domain(&config.prefix).expect("remove domain");
    assert_eq!(
        leftover_files(&config.prefix),
        Vec::<std::path::PathBuf>::new()
    );
}

#[test]
fn a_node_half_made_when_its_process_died_is_removed_with_the_domain() {
    // What a process killed while creating its node leaves: the node's details, no monitor
    // (iceoryx2 does not list such a node). Another prefix's node is not touched.
    let config = BusConfig::unique("half");
    let other = BusConfig::unique("other");
    let nodes = std::path::Path::new("/tmp/iceoryx2/nodes");
    let make = |prefix: &str, tag: &str| {
        let dir = nodes.join(format!("{}{tag}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("node dir");
        let file = dir.join(format!("{prefix}_node.details"));
        std::fs::write(&file, "name = \"half\"").expect("details");
        (dir, file)
    };
    let (ours, our_file) = make(&config.prefix, "91");
    let (theirs, their_file) = make(&other.prefix, "92");
    // Or killed after the monitor and before the details: the monitor's files in `nodes`.
    let monitor = nodes.join(format!("{}93.node_monitor", config.prefix));
    std::fs::write(&monitor, "").expect("monitor");
    assert!(leftover_files(&config.prefix).contains(&our_file));
    remove_domain(&config.prefix).expect("remove domain");
    assert!(!ours.exists());
    assert!(!monitor.exists());
    assert!(nodes.exists());
    assert!(their_file.exists());
    assert_eq!(
        leftover_files(&config.prefix),
        Vec::<std::path::PathBuf>::new()
    );
    std::fs::remove_file(&their_file).expect("clean up");
    std::fs::remove_dir(&theirs).expect("clean up");
}
