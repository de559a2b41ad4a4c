//! Round-trip latency of the iceoryx2 transport: two threads and two processes, busy-polling
//! (`Spin`) and sleeping on events (`WaitSet`). `cargo bench -p camless-bus --bench latency`;
//! `CAMLESS_BUS_ITERATIONS` sets the number of round trips (default 100000).
//!
//! The two-process run starts this binary again as the responder (`CAMLESS_BUS_PONG`).

use std::process::Command;
use std::time::Duration;

use camless_bus::latency::{ping, ping_pong, pong, LatencyError, LatencyStats};
use camless_bus::{remove_domain, BusConfig, Iox2Transport, WaitMode};

const PONG: &str = "CAMLESS_BUS_PONG";
const MODE: &str = "CAMLESS_BUS_MODE";

fn mode_name(mode: WaitMode) -> &'static str {
    match mode {
        WaitMode::Spin => "spin",
        WaitMode::WaitSet => "waitset",
    }
}

fn two_processes(config: &BusConfig, iterations: usize) -> Result<LatencyStats, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut child = Command::new(exe)
        .env(PONG, &config.prefix)
        .env(MODE, mode_name(config.wait_mode))
        .spawn()
        .map_err(|e| e.to_string())?;
    let stats = Iox2Transport::new(config, "latency ping")
        .map_err(LatencyError::from)
        .and_then(|t| ping(&t, "pp", iterations))
        .map_err(|e| e.to_string());
    let status = child.wait().map_err(|e| e.to_string())?;
    if !status.success() {
        return Err(format!("responder failed: {status}"));
    }
    stats
}

fn main() {
    if let Ok(prefix) = std::env::var(PONG) {
        let mode = match std::env::var(MODE).as_deref() {
            Ok("spin") => WaitMode::Spin,
            _ => WaitMode::WaitSet,
        };
        let config = BusConfig {
            prefix,
            ..BusConfig::default()
        }
        .with_wait_mode(mode);
        let result = Iox2Transport::new(&config, "latency pong")
            .map_err(LatencyError::from)
            .and_then(|t| pong(&t, "pp", Duration::from_secs(10)));
        if let Err(e) = result {
            eprintln!("responder: {e}");
            std::process::exit(1);
        }
        return;
    }
    let iterations = std::env::var("CAMLESS_BUS_ITERATIONS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    println!("iceoryx2 ping-pong of a 32-byte message, {iterations} round trips after warm-up");
    for mode in [WaitMode::Spin, WaitMode::WaitSet] {
        let config = BusConfig::unique("bench").with_wait_mode(mode);
        match ping_pong(&config, iterations, mode) {
            Ok(s) => println!("two threads,   {:>7}: {s}", mode_name(mode)),
            Err(e) => println!("two threads,   {:>7}: failed: {e}", mode_name(mode)),
        }
        let _ = remove_domain(&config.prefix);
        let config = BusConfig::unique("bench").with_wait_mode(mode);
        match two_processes(&config, iterations) {
            Ok(s) => println!("two processes, {:>7}: {s}", mode_name(mode)),
            Err(e) => println!("two processes, {:>7}: failed: {e}", mode_name(mode)),
        }
        let _ = remove_domain(&config.prefix);
    }
}
