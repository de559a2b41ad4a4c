//! Round-trip latency of the bus: a ping-pong of a small message ([`Ping`], 32 bytes).
//!
//! The initiator stamps the time, sends a ping, waits for the echo and records the round
//! trip; one-way latency is about half of it. Used by `benches/latency.rs` (two threads and
//! two processes) and by the command line.

use std::time::{Duration, Instant};

use thiserror::Error;

use crate::iox::Iox2Transport;
use crate::msg::Ping;
use crate::names::{EngineId, IdError, Stream};
use crate::transport::{
    BusConfig, CreateError, OpenError, Receiver, RecvError, SendError, Sender, Transport, WaitMode,
};

/// Ping value that tells the responder to stop.
pub const STOP: u64 = u64::MAX;

/// How long one round trip may take before the run fails (a lost message or a dead peer).
pub const ROUND_TRIP_TIMEOUT: Duration = Duration::from_secs(2);

/// Round trips not recorded at the start (page faults, connection set-up, caches).
pub fn warmup(iterations: usize) -> usize {
    (iterations / 10).clamp(10, 10_000)
}

/// Percentiles of the round-trip times [ns].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatencyStats {
    pub iterations: usize,
    pub min_ns: u64,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
    pub mean_ns: f64,
}

impl LatencyStats {
    /// Statistics of `samples` (sorted in place), `None` if empty. Percentiles are the
    /// nearest-rank sample.
    pub fn from_samples(samples: &mut [u64]) -> Option<Self> {
        samples.sort_unstable();
        let n = samples.len();
        let (&min_ns, &max_ns) = (samples.first()?, samples.last()?);
        let rank = |q: f64| -> u64 {
            let i = ((q * n as f64).ceil() as usize).clamp(1, n) - 1;
            samples[i]
        };
        Some(Self {
            iterations: n,
            min_ns,
            p50_ns: rank(0.50),
            p99_ns: rank(0.99),
            p999_ns: rank(0.999),
            max_ns,
            mean_ns: samples.iter().map(|&s| s as f64).sum::<f64>() / n as f64,
        })
    }
}

impl core::fmt::Display for LatencyStats {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let us = |ns: u64| ns as f64 / 1e3;
        write!(
            f,
            "round trip over {} iterations: p50 {:.2} us, p99 {:.2} us, p99.9 {:.2} us, max {:.1} us, mean {:.2} us",
            self.iterations,
            us(self.p50_ns),
            us(self.p99_ns),
            us(self.p999_ns),
            us(self.max_ns),
            self.mean_ns / 1e3
        )
    }
}

#[derive(Debug, Error)]
pub enum LatencyError {
    #[error(transparent)]
    Create(#[from] CreateError),
    #[error(transparent)]
    Open(#[from] OpenError),
    #[error(transparent)]
    Send(#[from] SendError),
    #[error(transparent)]
    Recv(#[from] RecvError),
    #[error("no echo of ping {value} within {timeout:?}")]
    Timeout { value: u64, timeout: Duration },
    #[error(transparent)]
    Name(#[from] IdError),
    #[error("iterations must be at least 1, got 0")]
    NoIterations,
    #[error("the responder thread failed: {0}")]
    Responder(String),
}

/// The two streams of a ping-pong named `name` (id rules) in the `latency` engine.
pub fn streams(name: &str) -> Result<(Stream<Ping>, Stream<Ping>), LatencyError> {
    let engine = EngineId::new("latency")?;
    Ok(Stream::ping_pair(&engine, name)?)
}

/// Runs the initiator side on `transport` against a responder elsewhere: waits until the
/// responder answers, then measures `iterations` round trips after a warm-up, then stops the
/// responder.
pub fn ping<T: Transport>(
    transport: &T,
    name: &str,
    iterations: usize,
) -> Result<LatencyStats, LatencyError> {
    if iterations == 0 {
        return Err(LatencyError::NoIterations);
    }
    let (ping_stream, pong_stream) = streams(name)?;
    let mut pong = transport.receiver(&pong_stream)?;
    let mut tx = transport.sender(&ping_stream)?;

    // Handshake: a ping reaches nobody until the responder's receiver exists.
    let start = Instant::now();
    loop {
        let sent = tx.send(Ping {
            value: 0,
            ..Ping::default()
        })?;
        if sent.receivers > 0 {
            break;
        }
        if start.elapsed() > Duration::from_secs(10) {
            return Err(LatencyError::Timeout {
                value: 0,
                timeout: Duration::from_secs(10),
            });
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    await_echo(&mut pong, 0)?;

    let warm = warmup(iterations);
    let mut samples = Vec::with_capacity(iterations);
    for i in 1..=(warm + iterations) as u64 {
        let t0 = Instant::now();
        tx.send(Ping {
            value: i,
            ..Ping::default()
        })?;
        await_echo(&mut pong, i)?;
        let rtt = t0.elapsed();
        if i as usize > warm {
            samples.push(u64::try_from(rtt.as_nanos()).unwrap_or(u64::MAX));
        }
    }
    tx.send(Ping {
        value: STOP,
        ..Ping::default()
    })?;
    LatencyStats::from_samples(&mut samples).ok_or(LatencyError::NoIterations)
}

fn await_echo<R: Receiver<Ping>>(rx: &mut R, value: u64) -> Result<(), LatencyError> {
    let until = Instant::now() + ROUND_TRIP_TIMEOUT;
    loop {
        let left = until.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left)? {
            Some(p) if p.value == value => return Ok(()),
            // A stale echo of a repeated handshake ping.
            Some(_) => {}
            None => {
                return Err(LatencyError::Timeout {
                    value,
                    timeout: ROUND_TRIP_TIMEOUT,
                })
            }
        }
    }
}

/// Runs the responder side on `transport`: echoes every ping until [`STOP`] or until nothing
/// arrived for `idle`. Returns the number of pings echoed.
pub fn pong<T: Transport>(transport: &T, name: &str, idle: Duration) -> Result<u64, LatencyError> {
    let (ping_stream, pong_stream) = streams(name)?;
    let mut tx = transport.sender(&pong_stream)?;
    let mut rx = transport.receiver(&ping_stream)?;
    let mut echoed = 0;
    while let Some(p) = rx.recv_timeout(idle)? {
        if p.value == STOP {
            break;
        }
        tx.send(p)?;
        echoed += 1;
    }
    Ok(echoed)
}

/// Ping-pong between two threads of this process over iceoryx2 in `mode`.
pub fn ping_pong(
    config: &BusConfig,
    iterations: usize,
    mode: WaitMode,
) -> Result<LatencyStats, LatencyError> {
    let config = config.clone().with_wait_mode(mode);
    let responder_config = config.clone();
    let responder = std::thread::spawn(move || -> Result<u64, String> {
        let t = Iox2Transport::new(&responder_config, "latency pong").map_err(|e| e.to_string())?;
        pong(&t, "pp", Duration::from_secs(10)).map_err(|e| e.to_string())
    });
    let result = Iox2Transport::new(&config, "latency ping")
        .map_err(LatencyError::from)
        .and_then(|t| ping(&t, "pp", iterations));
    let joined = responder
        .join()
        .map_err(|_| LatencyError::Responder("panicked".into()))?;
    let stats = result?;
    joined.map_err(LatencyError::Responder)?;
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let mut s: Vec<u64> = (1..=1000).rev().collect();
        let st = LatencyStats::from_samples(&mut s).expect("samples");
        assert_eq!(
            (st.min_ns, st.p50_ns, st.p99_ns, st.p999_ns, st.max_ns),
            (1, 500, 990, 999, 1000)
        );
        assert!((st.mean_ns - 500.5).abs() < 1e-9);
        assert!(LatencyStats::from_samples(&mut []).is_none());
    }
}
