//! Position and current sensors: Gaussian noise, quantisation, a sample rate. Seeded, so a run
//! is reproducible bit for bit.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::params::{check, ParamError};

/// One sensor channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorParams {
    /// Standard deviation of additive white noise, in the measured unit.
    pub noise_rms: f64,
    /// Quantisation step (0 for none), in the measured unit.
    pub quantization: f64,
    /// Sample rate [Hz].
    pub sample_hz: f64,
}

impl SensorParams {
    /// A paper-like eddy-current position sensor: 5 um rms, 1 um steps, 20 kHz [m].
    pub const POSITION: SensorParams = SensorParams {
        noise_rms: 5e-6,
        quantization: 1e-6,
        sample_hz: 20_000.0,
    };
    /// A Hall current transducer (LEM HY 15-P class): 10 mA rms, 5 mA steps, 20 kHz [A].
    pub const CURRENT: SensorParams = SensorParams {
        noise_rms: 0.01,
        quantization: 0.005,
        sample_hz: 20_000.0,
    };

    /// Validates this channel; `name` prefixes the field in the error ("position.noise_rms").
    pub fn validate(&self, fields: [&'static str; 3]) -> Result<(), ParamError> {
        check(fields[0], self.noise_rms, 0.0, 1e3, "in 0..=1000 (>= 0)")?;
        check(fields[1], self.quantization, 0.0, 1e3, "in 0..=1000 (>= 0)")?;
        check(fields[2], self.sample_hz, 1.0, 1e7, "in 1..=1e7 Hz")
    }

    /// Sample period [s].
    pub fn period_s(&self) -> f64 {
        1.0 / self.sample_hz
    }
}

/// A noisy, quantised sensor with its own random stream.
#[derive(Debug, Clone)]
pub struct Sensor {
    pub params: SensorParams,
    rng: ChaCha8Rng,
    noise: Normal<f64>,
}

impl Sensor {
    /// A sensor whose noise is drawn from a stream seeded by `seed`.
    pub fn new(params: SensorParams, seed: u64) -> Self {
        let noise = Normal::new(0.0, params.noise_rms.max(0.0)).unwrap_or_else(|_| {
            Normal::new(0.0, 0.0).expect("a zero standard deviation is always valid")
        });
        Self {
            params,
            rng: ChaCha8Rng::seed_from_u64(seed),
            noise,
        }
    }

    /// One reading of the true value.
    #[inline]
    pub fn measure(&mut self, truth: f64) -> f64 {
        let noisy = if self.params.noise_rms > 0.0 {
            truth + self.noise.sample(&mut self.rng)
        } else {
            truth
        };
        let q = self.params.quantization;
        if q > 0.0 {
            (noisy / q).round() * q
        } else {
            noisy
        }
    }
}
