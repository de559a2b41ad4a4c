//! Cycle-to-cycle learning of the catching feedforward (the paper's section on learning, P11).
//!
//! What the feedback cannot see within one flight (a plant a few percent off the model, the
//! observer's small velocity bias, the drag of a slightly different coil) repeats from cycle to
//! cycle. After every transition the learning takes the approach speed the position sensor saw
//! through the band [`APPROACH_BAND_M`] before the seat (a least-squares fit, free of the model)
//! and moves a flux offset of the catching schedule against its error from the target: an
//! armature that came in too fast gets less flux next time, one that stalled and had to be
//! captured more. The gain is the inverse of the model's own sensitivity of that speed to the
//! offset, so a plant like the model converges in a few cycles.
//!
//! The paper's error, the position lag behind the reference over the last millimetre weighted
//! towards the seat ([`ErrorSampler`]), is computed and reported alongside.
//!
//! What is learned is a small table per direction ([`LearnedTable`]), serialisable so that it
//! survives a restart of the valve process.

use crate::Seat;
use serde::{Deserialize, Serialize};

/// The weight of the lag rises from 1 at the window's far edge to this at the seat.
pub const LAG_WEIGHT_AT_SEAT: f64 = 20.0;

/// The approach is timed by the position sensor over this band of gaps, far from and near the
/// seat [m]: the least-squares slope of the measured positions there is the speed the landing
/// is decided with, free of any model (unlike the observer's estimate).
pub const APPROACH_BAND_M: (f64, f64) = (100e-6, 10e-6);

/// Samples the approach band can hold (a slow approach takes many).
pub const APPROACH_CAPACITY: usize = 64;

/// Fits the approach speed through the position samples of one flight in the approach band.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApproachFit {
    t: [f64; APPROACH_CAPACITY],
    s: [f64; APPROACH_CAPACITY],
    len: usize,
    closed: bool,
    /// The last sample farther than the band, and the first nearer: a fast approach crosses
    /// the band in fewer samples than a fit needs, and is timed between these.
    before: Option<(f64, f64)>,
    after: Option<(f64, f64)>,
}

impl Default for ApproachFit {
    fn default() -> Self {
        Self {
            t: [0.0; APPROACH_CAPACITY],
            s: [0.0; APPROACH_CAPACITY],
            len: 0,
            closed: false,
            before: None,
            after: None,
        }
    }
}

impl ApproachFit {
    /// Feeds a measured position `s` (travel frame, seat at `z0`) at `time_s`. The band closes
    /// for good once a sample is nearer than its near edge.
    pub fn observe(&mut self, z0: f64, time_s: f64, s: f64) {
        if self.closed {
            return;
        }
        let gap = z0 - s;
        if gap < APPROACH_BAND_M.1 {
            self.closed = true;
            self.after = Some((time_s, s));
        } else if gap > APPROACH_BAND_M.0 {
            self.before = Some((time_s, s));
        } else if self.len < APPROACH_CAPACITY {
            self.t[self.len] = time_s;
            self.s[self.len] = s;
            self.len += 1;
        }
    }

    /// The speed through the band [m/s], once the armature has gone on through it: the
    /// least-squares slope of the samples in it if there are at least three, else (an approach
    /// too fast for a fit: 90 um at 20 kHz is under three samples above 0.6 m/s, and a learning
    /// that took such a flight for a stall would add flux to the hardest landings) the slope
    /// between the last sample before the band and the first past it.
    pub fn speed(&self) -> Option<f64> {
        if !self.closed {
            return None;
        }
        self.fit()
    }

    /// The speed of a flight that landed: as [`Self::speed`], but the band need not have
    /// closed. A landing declared on the estimate can come while the sensor, a few micrometres
    /// off, still reads the armature inside the band's near edge; it was not a stall.
    pub fn landed_speed(&self) -> Option<f64> {
        if self.closed {
            return self.fit();
        }
        (self.len >= 3).then(|| self.fit()).flatten()
    }

    fn fit(&self) -> Option<f64> {
        if self.len < 3 {
            let ((t0, s0), (t1, s1)) = (self.before?, self.after?);
            return (t1 > t0).then(|| (s1 - s0) / (t1 - t0));
        }
        let n = self.len as f64;
        let (t, s) = (&self.t[..self.len], &self.s[..self.len]);
        let tm = t.iter().sum::<f64>() / n;
        let sm = s.iter().sum::<f64>() / n;
        let (mut num, mut den) = (0.0, 0.0);
        for (ti, si) in t.iter().zip(s) {
            num += (ti - tm) * (si - sm);
            den += (ti - tm) * (ti - tm);
        }
        (den > 0.0).then(|| num / den)
    }
}

/// Version of the [`LearnedTable`] layout; a table of another version is refused.
pub const LEARNED_TABLE_VERSION: u32 = 1;

/// The learning window of one direction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LearningGrid {
    /// Distance before the seat over which the lag is accumulated [m].
    pub window_m: f64,
    /// How long the reference takes over it [s].
    pub window_s: f64,
    /// Change of the approach speed through the band per unit of flux offset in the model
    /// [m/s per Wb].
    pub approach_sensitivity_mps_per_wb: f64,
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
        let w = 1.0 + (LAG_WEIGHT_AT_SEAT - 1.0) * (into / grid.window_m).min(1.0);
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Samples at 20 kHz of an approach at `speed` towards a seat at 4 mm, from 0.5 mm off it
    /// to the seat.
    fn approach(speed: f64) -> ApproachFit {
        let (z0, dt) = (4e-3, 50e-6);
        let mut fit = ApproachFit::default();
        let mut k = 0;
        loop {
            let t = k as f64 * dt;
            let s = (z0 - 0.5e-3 + speed * t).min(z0);
            fit.observe(z0, t, s);
            if s >= z0 {
                return fit;
            }
            k += 1;
        }
    }

    #[test]
    fn the_approach_speed_is_measured_slow_or_fast() {
        for speed in [0.05, 0.1, 0.4, 0.6, 1.0, 2.0] {
            let v = approach(speed).speed();
            let v = v.unwrap_or_else(|| panic!("{speed} m/s: no speed"));
            assert!(
                (v - speed).abs() < 1e-9 * speed.max(1.0),
                "{speed} m/s measured as {v}"
            );
        }
    }

    #[test]
    fn a_landing_declared_inside_the_band_keeps_its_speed() {
        let (z0, dt) = (4e-3, 50e-6);
        let mut fit = ApproachFit::default();
        // 0.1 m/s up to 12 um off the seat, where the landing is declared.
        for k in 0..100 {
            let s = z0 - 0.5e-3 + 0.1 * k as f64 * dt;
            if z0 - s < 12e-6 {
                break;
            }
            fit.observe(z0, k as f64 * dt, s);
        }
        assert_eq!(fit.speed(), None);
        let v = fit.landed_speed().unwrap();
        assert!((v - 0.1).abs() < 1e-9, "{v}");
    }

    #[test]
    fn an_approach_that_stops_short_of_the_band_s_near_edge_has_no_speed() {
        let (z0, dt) = (4e-3, 50e-6);
        let mut fit = ApproachFit::default();
        for k in 0..100 {
            // Comes within 50 um and stays there.
            let s = (z0 - 0.5e-3 + 0.2 * k as f64 * dt).min(z0 - 50e-6);
            fit.observe(z0, k as f64 * dt, s);
        }
        assert_eq!(fit.speed(), None);
    }
}
