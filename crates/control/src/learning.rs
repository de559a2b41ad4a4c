//! Cycle-to-cycle learning of the catching feedforward (the paper's section on learning, P11).
//!
//! What the feedback cannot see within one flight (a plant a few percent off the model, the
//! observer's small velocity bias, the drag of a slightly different coil) repeats from cycle to
//! cycle. After every transition the learning samples the measured position at
//! [`LEARNING_SAMPLES`] instants spread over the last millimetre of the reference's travel
//! (counted from the instant the armature itself entered that millimetre), weights the position
//! errors towards the seat, and moves a flux offset of the catching schedule against the
//! weighted error: an armature behind the reference gets more flux next time, one ahead less.
//! The gain is the inverse of the model's own sensitivity of that error to the offset, so a
//! plant like the model converges in a few cycles.
//!
//! What is learned is a small table per direction ([`LearnedTable`]), serialisable so that it
//! survives a restart of the valve process.

use crate::Seat;
use serde::{Deserialize, Serialize};

/// Position samples of the learning error in the last millimetre.
pub const LEARNING_SAMPLES: usize = 20;

/// The learning compares the approach speed with the plan's where the gap closes below this
/// [m]: close enough that the speed decides the landing, far enough that the magnet's last
/// pull has not yet acted.
pub const LEARNING_GAP_M: f64 = 30e-6;

/// Version of the [`LearnedTable`] layout; a table of another version is refused.
pub const LEARNED_TABLE_VERSION: u32 = 1;

/// The learning window of one direction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LearningGrid {
    /// Distance before the seat over which the lag is accumulated [m].
    pub window_m: f64,
    /// How long the reference takes over it [s].
    pub window_s: f64,
    /// Weighted-error change per unit of flux offset in the model [m/Wb] (negative: more flux
    /// runs ahead).
    pub sensitivity_m_per_wb: f64,
    /// Change of the speed at the learning gap per unit of flux offset in the model
    /// [m/s per Wb].
    pub approach_sensitivity_mps_per_wb: f64,
    /// The plan's speed at the learning gap [m/s].
    pub approach_speed_mps: f64,
}

/// What the learning has learned for one direction.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnedDirection {
    /// Offset added to the catching coil's scheduled flux [Wb].
    pub flux_offset_wb: f64,
    /// Transitions learned from.
    pub cycles: u32,
    /// Weighted position error of the last transition [m].
    pub last_error_norm_m: f64,
}

/// The learned feedforward of one valve: both directions. Saved and loaded by the valve
/// process (as TOML or JSON) so that a restart does not begin from scratch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnedTable {
    pub version: u32,
    /// Towards the upper seat (closing).
    pub towards_upper: LearnedDirection,
    /// Towards the lower seat (opening).
    pub towards_lower: LearnedDirection,
}

impl Default for LearnedTable {
    fn default() -> Self {
        Self {
            version: LEARNED_TABLE_VERSION,
            towards_upper: LearnedDirection::default(),
            towards_lower: LearnedDirection::default(),
        }
    }
}

/// Why a learned table was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LearnedTableError {
    #[error("learned table version {found}, expected {expected}: relearn or convert it")]
    Version { found: u32, expected: u32 },
    #[error(
        "learned table field {field} = {value}: expected a finite value with |value| <= {limit}"
    )]
    OutOfRange {
        field: &'static str,
        value: f64,
        limit: f64,
    },
}

impl LearnedTable {
    pub fn direction(&self, to: Seat) -> &LearnedDirection {
        match to {
            Seat::Upper => &self.towards_upper,
            Seat::Lower => &self.towards_lower,
        }
    }

    pub fn direction_mut(&mut self, to: Seat) -> &mut LearnedDirection {
        match to {
            Seat::Upper => &mut self.towards_upper,
            Seat::Lower => &mut self.towards_lower,
        }
    }

    /// Checks a loaded table: version and plausible offsets (a tenth of a weber is far beyond
    /// anything a working actuator learns).
    pub fn validate(&self) -> Result<(), LearnedTableError> {
        if self.version != LEARNED_TABLE_VERSION {
            return Err(LearnedTableError::Version {
                found: self.version,
                expected: LEARNED_TABLE_VERSION,
            });
        }
        for (field, d) in [
            ("towards_upper.flux_offset_wb", &self.towards_upper),
            ("towards_lower.flux_offset_wb", &self.towards_lower),
        ] {
            if !d.flux_offset_wb.is_finite() || d.flux_offset_wb.abs() > MAX_OFFSET_WB {
                return Err(LearnedTableError::OutOfRange {
                    field,
                    value: d.flux_offset_wb,
                    limit: MAX_OFFSET_WB,
                });
            }
        }
        Ok(())
    }
}

/// Largest flux offset the learning applies [Wb].
pub const MAX_OFFSET_WB: f64 = 0.1;

/// Accumulates the weighted lag of one flight behind the reference over the last `window_m`:
/// the integral of (reference speed at the estimated position - estimated speed) dt, weighted
/// towards the seat, normalised by the weights. Positive: behind (too little energy).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ErrorSampler {
    lag_m: f64,
    weights: f64,
    samples: u32,
}

impl ErrorSampler {
    /// One sample in flight: estimated position `s` (travel frame, seat at `z0`) and speed
    /// towards the seat, the reference speed at that position, over `dt_s`.
    pub fn observe(
        &mut self,
        grid: &LearningGrid,
        z0: f64,
        dt_s: f64,
        s: f64,
        speed: f64,
        reference_speed: f64,
    ) {
        let into = s - (z0 - grid.window_m);
        if into < 0.0 {
            return;
        }
        let w = 1.0 + (LEARNING_SAMPLES - 1) as f64 * (into / grid.window_m).min(1.0);
        self.lag_m += w * (reference_speed - speed) * dt_s;
        self.weights += w * dt_s;
        self.samples += 1;
    }

    /// The weighted lag of the flight [m] (0 if it never entered the window, which a landing
    /// cannot do; a flight that stalls before the window reports the window's whole length).
    pub fn finish(&mut self, grid: &LearningGrid, landed: bool) -> f64 {
        let e = if self.samples == 0 {
            if landed {
                0.0
            } else {
                grid.window_m
            }
        } else {
            // Normalised per unit of weighted time over the reference's window length, so the
            // figure is a position error of the order of the lag at the seat.
            self.lag_m / self.weights * grid.window_s
        };
        *self = Self::default();
        e
    }
}
