//! The crankshaft: engine speed from a profile, crank angle as a pure function of simulated time,
//! the cycle counter and the per-cylinder angle.
//!
//! The engine crank angle is unwrapped (it keeps growing) and counted from the firing TDC of
//! cylinder 1 at simulated time 0: cycle `c` spans `720 c .. 720 (c + 1)`. Speeds are piecewise
//! linear in time, so angle and its inverse are exact (quadratic per piece). No clock is read:
//! every function takes the simulated time or angle.

use serde::{Deserialize, Serialize};

use crate::config::{SpeedRange, CYCLE_DEG};

/// Crank degrees per second per rpm (360 deg per revolution / 60 s).
pub const DEG_PER_S_PER_RPM: f64 = 6.0;

/// Duration of `deg` crank degrees at `rpm` [s]. One degree lasts 1 / (6 rpm) s.
pub fn deg_to_s(deg: f64, rpm: f64) -> f64 {
    deg / (DEG_PER_S_PER_RPM * rpm)
}

/// Crank degrees turned in `s` seconds at `rpm`.
pub fn s_to_deg(s: f64, rpm: f64) -> f64 {
    s * DEG_PER_S_PER_RPM * rpm
}

/// Engine speed over simulated time. Speeds are held constant before the first and after the
/// last point of a ramp or table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SpeedProfile {
    /// A constant speed [rpm].
    Constant { rpm: f64 },
    /// `from_rpm` until `start_s`, linear to `to_rpm` over `duration_s`, then `to_rpm`.
    Ramp {
        from_rpm: f64,
        to_rpm: f64,
        start_s: f64,
        duration_s: f64,
    },
    /// `[time_s, rpm]` points, times strictly increasing, linearly interpolated.
    Table { points: Vec<[f64; 2]> },
}

/// A speed profile that cannot be read or used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileError {
    /// A value outside its allowed range.
    #[error("{field} must be {expected}, got {value}")]
    OutOfRange {
        field: String,
        value: String,
        expected: String,
    },
    /// A line of a speed table in text form that is not `time_s,rpm`.
    #[error("speed table line {line}: {detail}")]
    Table { line: usize, detail: String },
}

fn out_of_range(field: &str, value: f64, expected: &str) -> ProfileError {
    ProfileError::OutOfRange {
        field: field.to_string(),
        value: value.to_string(),
        expected: expected.to_string(),
    }
}

/// Highest speed any profile may name [rpm]; the engine's own range is checked by
/// [`Crank::check_range`].
const MAX_PROFILE_RPM: f64 = 30_000.0;

fn check_rpm(field: &str, rpm: f64) -> Result<(), ProfileError> {
    if (1.0..=MAX_PROFILE_RPM).contains(&rpm) {
        Ok(())
    } else {
        Err(out_of_range(field, rpm, "in 1..=30000 rpm"))
    }
}

fn check_time(field: &str, t: f64) -> Result<(), ProfileError> {
    if t.is_finite() && (0.0..=1e6).contains(&t) {
        Ok(())
    } else {
        Err(out_of_range(field, t, "in 0..=1e6 s"))
    }
}

impl SpeedProfile {
    /// Reads a speed table from text: one `time_s,rpm` pair per line, an optional header line
    /// `time_s,rpm`, blank lines and lines starting with `#` ignored. Pure: the caller reads
    /// the file.
    pub fn from_csv_str(text: &str) -> Result<Self, ProfileError> {
        let mut points = Vec::new();
        let mut first = true;
        for (k, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let header = first && fields.first().is_some_and(|f| f.parse::<f64>().is_err());
            first = false;
            if header {
                if fields != ["time_s", "rpm"] {
                    return Err(ProfileError::Table {
                        line: k + 1,
                        detail: format!("header must be `time_s,rpm`, got `{line}`"),
                    });
                }
                continue;
            }
            let [t, n] = fields[..] else {
                return Err(ProfileError::Table {
                    line: k + 1,
                    detail: format!("expected two fields `time_s,rpm`, got `{line}`"),
                });
            };
            let number = |name: &str, s: &str| {
                s.parse::<f64>().map_err(|_| ProfileError::Table {
                    line: k + 1,
                    detail: format!("{name} must be a number, got `{s}`"),
                })
            };
            points.push([number("time_s", t)?, number("rpm", n)?]);
        }
        let profile = Self::Table { points };
        profile.validate()?;
        Ok(profile)
    }

    /// Checks speeds (1..=30000 rpm), times (0..=1e6 s, increasing) and durations (> 0).
    pub fn validate(&self) -> Result<(), ProfileError> {
        match self {
            Self::Constant { rpm } => check_rpm("speed.rpm", *rpm),
            Self::Ramp {
                from_rpm,
                to_rpm,
                start_s,
                duration_s,
            } => {
                check_rpm("speed.from_rpm", *from_rpm)?;
                check_rpm("speed.to_rpm", *to_rpm)?;
                check_time("speed.start_s", *start_s)?;
                if !(duration_s.is_finite() && *duration_s > 0.0 && *duration_s <= 1e6) {
                    return Err(out_of_range(
                        "speed.duration_s",
                        *duration_s,
                        "in 0 (exclusive)..=1e6 s",
                    ));
                }
                Ok(())
            }
            Self::Table { points } => {
                if points.is_empty() {
                    return Err(ProfileError::OutOfRange {
                        field: "speed.points".to_string(),
                        value: "no points".to_string(),
                        expected: "at least one [time_s, rpm] point".to_string(),
                    });
                }
                for (k, [t, n]) in points.iter().enumerate() {
                    check_time(&format!("speed.points[{k}] time_s"), *t)?;
                    check_rpm(&format!("speed.points[{k}] rpm"), *n)?;
                    if k > 0 && *t <= points[k - 1][0] {
                        return Err(out_of_range(
                            &format!("speed.points[{k}] time_s"),
                            *t,
                            "after the time of the point before (strictly increasing)",
                        ));
                    }
                }
                Ok(())
            }
        }
    }

    /// The profile as `(time_s, rpm)` knots of a piecewise-linear speed.
    fn knots(&self) -> Vec<(f64, f64)> {
        match self {
            Self::Constant { rpm } => vec![(0.0, *rpm)],
            Self::Ramp {
                from_rpm,
                to_rpm,
                start_s,
                duration_s,
            } => vec![(*start_s, *from_rpm), (start_s + duration_s, *to_rpm)],
            Self::Table { points } => points.iter().map(|&[t, n]| (t, n)).collect(),
        }
    }
}

/// One knot of the piecewise-linear speed, with the angle turned from the first knot.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Knot {
    t_s: f64,
    rpm: f64,
    /// Crank angle at this knot, counted from the first knot [deg].
    angle_deg: f64,
}

/// Where the crank is at one simulated instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrankState {
    /// Simulated time [s].
    pub time_s: f64,
    /// Engine crank angle, unwrapped, from the firing TDC of cylinder 1 at t = 0 [deg].
    pub angle_deg: f64,
    /// Engine speed [rpm].
    pub rpm: f64,
    /// Cycle counter: `floor(angle_deg / 720)`.
    pub cycle: i64,
    /// Angle within the cycle, 0..720 [deg].
    pub cycle_angle_deg: f64,
}

impl CrankState {
    /// The angle of a cylinder whose firing TDC is at `phase_deg` of the engine cycle, in its
    /// own 0..720 cycle (0 = its firing TDC).
    pub fn cylinder_angle_deg(&self, phase_deg: f64) -> f64 {
        (self.cycle_angle_deg - phase_deg).rem_euclid(CYCLE_DEG)
    }
}

/// The crankshaft driven by a speed profile.
#[derive(Debug, Clone, PartialEq)]
pub struct Crank {
    knots: Vec<Knot>,
    /// Angle from the first knot at t = 0, subtracted so that the angle at t = 0 is 0.
    offset_deg: f64,
}

impl Crank {
    /// Validates the profile and prepares the angle integral.
    pub fn new(profile: &SpeedProfile) -> Result<Self, ProfileError> {
        profile.validate()?;
        let raw = profile.knots();
        let mut knots = Vec::with_capacity(raw.len());
        let mut angle = 0.0;
        for (k, &(t_s, rpm)) in raw.iter().enumerate() {
            if k > 0 {
                let (t0, n0) = raw[k - 1];
                angle += DEG_PER_S_PER_RPM * 0.5 * (n0 + rpm) * (t_s - t0);
            }
            knots.push(Knot {
                t_s,
                rpm,
                angle_deg: angle,
            });
        }
        let mut crank = Self {
            knots,
            offset_deg: 0.0,
        };
        crank.offset_deg = crank.raw_angle(0.0);
        Ok(crank)
    }

    /// A crank at constant speed.
    pub fn constant(rpm: f64) -> Result<Self, ProfileError> {
        Self::new(&SpeedProfile::Constant { rpm })
    }

    /// Checks that the profile stays within the engine's speed range (its knots do; between
    /// knots the speed is linear).
    pub fn check_range(&self, range: &SpeedRange) -> Result<(), ProfileError> {
        for k in &self.knots {
            if k.rpm < range.min_rpm || k.rpm > range.max_rpm {
                return Err(ProfileError::OutOfRange {
                    field: format!("speed at t = {} s", k.t_s),
                    value: k.rpm.to_string(),
                    expected: format!(
                        "within the engine's speed.min_rpm..=speed.max_rpm = {}..={} rpm",
                        range.min_rpm, range.max_rpm
                    ),
                });
            }
        }
        Ok(())
    }

    /// Index of the last knot at or before `t` (0 if `t` is before the first).
    fn segment_by_time(&self, t: f64) -> usize {
        self.knots.partition_point(|k| k.t_s <= t).saturating_sub(1)
    }

    /// Engine speed at simulated time `t_s` [rpm].
    pub fn rpm_at(&self, t_s: f64) -> f64 {
        let i = self.segment_by_time(t_s);
        let a = self.knots[i];
        match self.knots.get(i + 1) {
            Some(b) if t_s > a.t_s => a.rpm + (b.rpm - a.rpm) * (t_s - a.t_s) / (b.t_s - a.t_s),
            _ => a.rpm,
        }
    }

    /// Angle from the first knot (not yet offset).
    fn raw_angle(&self, t: f64) -> f64 {
        let i = self.segment_by_time(t);
        let a = self.knots[i];
        let dt = t - a.t_s;
        match self.knots.get(i + 1) {
            Some(b) if dt > 0.0 => {
                let slope = (b.rpm - a.rpm) / (b.t_s - a.t_s);
                a.angle_deg + DEG_PER_S_PER_RPM * (a.rpm * dt + 0.5 * slope * dt * dt)
            }
            _ => a.angle_deg + DEG_PER_S_PER_RPM * a.rpm * dt,
        }
    }

    /// Engine crank angle at simulated time `t_s` [deg, unwrapped; 0 at t = 0].
    pub fn angle_at(&self, t_s: f64) -> f64 {
        self.raw_angle(t_s) - self.offset_deg
    }

    /// Simulated time at which the crank reaches `angle_deg` (the inverse of [`Self::angle_at`];
    /// the angle is strictly increasing because every speed is positive).
    pub fn time_at(&self, angle_deg: f64) -> f64 {
        let target = angle_deg + self.offset_deg;
        let i = self
            .knots
            .partition_point(|k| k.angle_deg <= target)
            .saturating_sub(1);
        let a = self.knots[i];
        let d = target - a.angle_deg;
        match self.knots.get(i + 1) {
            Some(b) if d > 0.0 => {
                // 6 (n_a tau + slope tau^2 / 2) = d, solved in the form that stays exact when the
                // slope is zero or negative.
                let slope = (b.rpm - a.rpm) / (b.t_s - a.t_s);
                let lin = DEG_PER_S_PER_RPM * a.rpm;
                let quad = DEG_PER_S_PER_RPM * 0.5 * slope;
                let disc = (lin * lin + 4.0 * quad * d).max(0.0);
                a.t_s + 2.0 * d / (lin + disc.sqrt())
            }
            _ => a.t_s + d / (DEG_PER_S_PER_RPM * a.rpm),
        }
    }

    /// Angle, speed, cycle and angle within the cycle at simulated time `t_s`.
    pub fn state_at(&self, t_s: f64) -> CrankState {
        let angle_deg = self.angle_at(t_s);
        let mut cycle = (angle_deg / CYCLE_DEG).floor();
        let mut within = angle_deg - cycle * CYCLE_DEG;
        if within >= CYCLE_DEG {
            cycle += 1.0;
            within -= CYCLE_DEG;
        }
        CrankState {
            time_s: t_s,
            angle_deg,
            rpm: self.rpm_at(t_s),
            cycle: cycle as i64,
            cycle_angle_deg: within.max(0.0),
        }
    }
}
