//! Piston-valve clearance: piston position from the slider-crank, valve lift from an event and
//! the actuator's transition profile, and the check that an open valve keeps its distance from
//! the piston.
//!
//! Geometry (along the bore axis, valves taken parallel to it, which is conservative for an
//! inclined valve): with the piston at TDC the closed valve head is `valves.tdc_clearance_mm`
//! above the piston (the floor of its valve pocket). A valve at lift `L` reaches `L` into the
//! cylinder; the piston is `s(theta)` below its TDC position. The gap is
//!
//! ```text
//! gap(theta) = tdc_clearance + s(theta) - L(theta),
//! s(theta)   = r (1 - cos theta) + l - sqrt(l^2 - r^2 sin^2 theta)   (r = stroke / 2, l = rod)
//! ```
//!
//! and an event is flagged when the gap falls below `valves.min_clearance_mm` while the valve is
//! open. The piston can only come within reach where `s(theta) < full lift`, a window around each
//! TDC; the gap is sampled there every [`SAMPLE_DEG`].

use std::f64::consts::PI;

use crate::config::{EngineConfig, Geometry};
use crate::crank::deg_to_s;

/// Sampling step of the gap [crank deg].
pub const SAMPLE_DEG: f64 = 0.05;

/// Distance of the piston below its TDC position at cylinder angle `theta_deg` [mm]
/// (exact slider-crank; 0 at every TDC, the stroke at every BDC).
pub fn piston_drop_mm(geometry: &Geometry, theta_deg: f64) -> f64 {
    let r = 0.5 * geometry.stroke_mm;
    let l = geometry.rod_mm;
    let th = theta_deg.to_radians();
    let s = th.sin();
    r * (1.0 - th.cos()) + l - (l * l - r * r * s * s).sqrt()
}

/// The lift of a valve over one event (seat timed; [`EventLift::timed_at_lift`] places it for a
/// checking lift): it leaves the closed seat at `open_s`, flies to full lift
/// on a half cosine over `transition_s` (the free flight of the spring-mass armature), rests on
/// the open seat, leaves it at `close_s - transition_s` and lands on the closed seat at `close_s`.
/// An event shorter than two transitions (infeasible) is clipped: the lift is the lower of the
/// rising and the falling flank.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EventLift {
    pub open_s: f64,
    pub close_s: f64,
    pub transition_s: f64,
    pub full_lift_mm: f64,
}

impl EventLift {
    /// An event between two crank angles (any common origin) at a constant `rpm`.
    pub fn from_angles(
        open_deg: f64,
        close_deg: f64,
        rpm: f64,
        transition_s: f64,
        full_lift_mm: f64,
    ) -> Self {
        Self {
            open_s: deg_to_s(open_deg, rpm),
            close_s: deg_to_s(close_deg, rpm),
            transition_s,
            full_lift_mm,
        }
    }

    /// How long a flank takes from the seat to `lift_mm` [s].
    pub fn time_to_lift_s(&self, lift_mm: f64) -> f64 {
        let c = (1.0 - 2.0 * lift_mm / self.full_lift_mm).clamp(-1.0, 1.0);
        self.transition_s * c.acos() / PI
    }

    /// The event whose flanks cross `lift_mm` at the open and close instants (an engine's
    /// angles are timed at its checking lift): the valve leaves the seat before the open angle
    /// and lands after the close angle.
    pub fn timed_at_lift(self, lift_mm: f64) -> Self {
        let early = self.time_to_lift_s(lift_mm);
        Self {
            open_s: self.open_s - early,
            close_s: self.close_s + early,
            ..self
        }
    }

    /// Lift off the closed seat at time `t_s` [mm], 0 outside the event.
    pub fn lift_mm(&self, t_s: f64) -> f64 {
        if t_s <= self.open_s || t_s >= self.close_s {
            return 0.0;
        }
        let flank = |dt: f64| {
            let x = (dt / self.transition_s).min(1.0);
            0.5 * self.full_lift_mm * (1.0 - (PI * x).cos())
        };
        flank(t_s - self.open_s).min(flank(self.close_s - t_s))
    }
}

/// Where an open valve comes closest to the piston.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestApproach {
    /// Valve-to-piston gap [mm].
    pub gap_mm: f64,
    /// Cylinder angle [deg of the cylinder cycle, unwrapped like the event's angles].
    pub at_deg: f64,
    /// Valve lift there [mm].
    pub lift_mm: f64,
    /// Piston below its TDC position there [mm].
    pub piston_mm: f64,
}

/// The clearance of one event.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClearanceCheck {
    /// The closest approach while the valve is open and the piston is within full lift of its TDC
    /// position; `None` when that never happens during the event.
    pub closest: Option<ClosestApproach>,
    /// Whether the gap falls below `valves.min_clearance_mm`.
    pub interferes: bool,
}

/// Half width of the window around TDC in which the piston is less than `depth_mm` below its TDC
/// position [deg]; 180 if it never gets that far down.
fn reach_half_width_deg(geometry: &Geometry, depth_mm: f64) -> f64 {
    if depth_mm >= geometry.stroke_mm {
        return 180.0;
    }
    let (mut lo, mut hi) = (0.0_f64, 180.0_f64);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if piston_drop_mm(geometry, mid) < depth_mm {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi
}

/// The crank angle window around each TDC [deg either side] in which the piston is within full
/// lift of the closed valve heads (the only place an open valve can reach it).
pub fn reach_window_deg(config: &EngineConfig) -> f64 {
    reach_half_width_deg(&config.geometry, config.valves.full_lift_mm)
}

/// Checks one event given by its open and close angles in the cylinder's own cycle (0 = firing
/// TDC; angles may run past 720 or below 0, timed at `timing.checking_lift_mm`), flown at a
/// constant `rpm` with transitions of `transition_s`.
pub fn check_event(
    config: &EngineConfig,
    open_deg: f64,
    close_deg: f64,
    rpm: f64,
    transition_s: f64,
) -> ClearanceCheck {
    let v = &config.valves;
    let lift = EventLift::from_angles(open_deg, close_deg, rpm, transition_s, v.full_lift_mm)
        .timed_at_lift(config.timing.checking_lift_mm);
    let half = reach_window_deg(config);
    let mut closest: Option<ClosestApproach> = None;
    // Every TDC (multiple of 360) whose window overlaps the event.
    let first = ((open_deg - half) / 360.0).ceil() as i64;
    let last = ((close_deg + half) / 360.0).floor() as i64;
    for k in first..=last {
        let tdc = 360.0 * k as f64;
        let from = (tdc - half).max(open_deg);
        let to = (tdc + half).min(close_deg);
        if to <= from {
            continue;
        }
        let steps = ((to - from) / SAMPLE_DEG).ceil().max(1.0) as usize;
        let samples = (0..=steps)
            .map(|i| from + (to - from) * i as f64 / steps as f64)
            .chain((from < tdc && tdc < to).then_some(tdc));
        for theta in samples {
            let l = lift.lift_mm(deg_to_s(theta, rpm));
            if l <= 0.0 {
                continue;
            }
            let s = piston_drop_mm(&config.geometry, theta);
            let gap = v.tdc_clearance_mm + s - l;
            if closest.is_none_or(|c| gap < c.gap_mm) {
                closest = Some(ClosestApproach {
                    gap_mm: gap,
                    at_deg: theta,
                    lift_mm: l,
                    piston_mm: s,
                });
            }
        }
    }
    ClearanceCheck {
        closest,
        interferes: closest.is_some_and(|c| c.gap_mm < v.min_clearance_mm),
    }
}
