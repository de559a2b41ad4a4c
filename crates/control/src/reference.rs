//! The reference trajectory of a transition, planned once from the controller's model.
//!
//! Catching is a question of flux: the catching coil's force is set by its flux linkage, and
//! the voltage changes the flux only at a bounded rate. A soft landing that holds needs, at the
//! touch, a small velocity *and* a flux high enough that the magnet out-pulls the springs on the
//! seat. The plan therefore has three parts:
//!
//! 1. **build**: full supply on the catching coil from motion start until its flux reaches a
//!    coasting value (the magnet is weak far away; the flux must be there when it is not);
//! 2. **coast**: flux held (V = r i), the closing gap raises the force by itself;
//! 3. **boost**: a constant boost voltage raises the flux so that it reaches the holding level
//!    exactly at the touch, at the contact velocity asked for.
//!
//! The boost part is found by integrating the model *backwards* from the touch (seat, contact
//! velocity, holding current) at the boost voltage; the coasting flux by bisection so that the
//! forward coast meets that backward curve at the same flux and velocity. The result is
//! dynamically consistent with the model (saturation included) and gives the feedforward voltage,
//! the reference states of the LQ feedback, and the time base of the learning.

use camless_physics::actuator::{derivatives, Contact, PlantInput};
use camless_physics::integrate::rk4_step;
use camless_physics::{
    Actuator, ActuatorParams, ActuatorState, MagnetParams, Method, Seat, SeatEvent,
};
use serde::Serialize;

/// Samples a reference holds: 25 ms at 20 kHz.
pub const REFERENCE_CAPACITY: usize = 500;

/// One sample of the reference, in the frame of the transition: s = d z with d the direction of
/// the target seat, so s runs from -z0 (released seat) to +z0 (catching seat).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ReferenceSample {
    pub position_m: f64,
    pub velocity_mps: f64,
    /// Catching-coil current [A].
    pub current_a: f64,
    /// Catching-coil voltage of the plan [V] (the feedforward).
    pub voltage_v: f64,
    /// Catching-coil flux linkage, the integral of V - r i [Wb].
    pub flux_wb: f64,
}

/// How the reference is planned.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReferencePlan {
    /// Contact velocity the model should land with [m/s].
    pub contact_velocity_mps: f64,
    /// Catching force at the touch as a multiple of the springs' force on the seat.
    pub holding_margin: f64,
    /// Voltage of the boost part [V]; below the supply, so the feedback keeps some authority.
    pub boost_voltage_v: f64,
    /// Holding current before the release and after the landing [A].
    pub holding_current_a: f64,
}

impl Default for ReferencePlan {
    fn default() -> Self {
        Self {
            contact_velocity_mps: 0.02,
            holding_margin: 1.05,
            boost_voltage_v: 140.0,
            holding_current_a: 0.4,
        }
    }
}

/// A planned transition towards `to`, sampled every `dt_s` from the release command (so the
/// catching voltage can start before the motion is seen by the position sensor).
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    pub to: Seat,
    pub dt_s: f64,
    samples: [ReferenceSample; REFERENCE_CAPACITY],
    len: usize,
    /// Index of the first sample at or after the model's touch.
    pub contact_index: usize,
    /// The model's contact velocity and transition time under the plan.
    pub contact_velocity_mps: f64,
    pub transition_s: f64,
    /// The coasting flux linkage of the catching coil [Wb].
    pub coast_flux_wb: f64,
    /// Gap at which the boost starts [m].
    pub boost_gap_m: f64,
    /// Model release delay: command to motion start [s].
    pub release_delay_s: f64,
}

/// Why no reference could be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReferenceError {
    #[error("no coasting flux lets the model meet the landing curve towards the {to:?} seat (boost {boost_v} V, contact {v_land} m/s): the plan is infeasible for this actuator")]
    Infeasible { to: Seat, boost_v: f64, v_land: f64 },
    #[error("the model does not leave the {from:?} seat after the reverse pulse")]
    NoRelease { from: Seat },
    #[error(
        "the model's transition lasts longer than the reference can hold ({capacity} samples)"
    )]
    TooLong { capacity: usize },
    #[error(
        "the catching coil cannot hold the seat: {needed_n:.0} N needed, at most {max_n:.0} N"
    )]
    TooWeak { needed_n: f64, max_n: f64 },
}

/// The current at which the coil pulls with `force` at `gap` (bisection: the force law is
/// monotone in current). Capped at 30 A.
pub fn current_for_force(mag: &MagnetParams, gap: f64, force: f64) -> f64 {
    let (mut lo, mut hi) = (0.0_f64, 30.0_f64);
    if mag.force(gap, hi) <= force {
        return hi;
    }
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if mag.force(gap, mid) < force {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// A point of the backward landing curve: gap, speed towards the seat, flux (as the integral of
/// V - r i, zero at the touch) and catching current.
#[derive(Debug, Clone, Copy)]
struct CurvePoint {
    gap: f64,
    speed: f64,
    flux_from_touch: f64,
}

/// Integrates the model backwards from the touch at the boost voltage, for `duration`.
fn landing_curve(
    model: &ActuatorParams,
    to: Seat,
    plan: &ReferencePlan,
) -> Result<Vec<CurvePoint>, ReferenceError> {
    let d = to.direction();
    let z0 = model.mechanical.half_travel_m;
    let spring = 2.0 * model.mechanical.spring_n_per_m * z0;
    let needed = plan.holding_margin * spring;
    let max = model.magnet.force(0.0, 30.0);
    if max <= needed {
        return Err(ReferenceError::TooWeak {
            needed_n: needed,
            max_n: max,
        });
    }
    let i_touch = current_for_force(&model.magnet, 0.0, needed);
    let mut y = [d * z0, d * plan.contact_velocity_mps, 0.0, 0.0, 0.0];
    match to {
        Seat::Upper => y[2] = i_touch,
        Seat::Lower => y[3] = i_touch,
    }
    let u = PlantInput::default().with_voltage(to, plan.boost_voltage_v);
    let f = |y: &[f64; 5]| derivatives(model, Contact::Free, y, &u);
    let h = -1e-6;
    let mut flux = 0.0;
    let mut out = Vec::with_capacity(2000);
    for _ in 0..3000 {
        let i = if to == Seat::Upper { y[2] } else { y[3] };
        out.push(CurvePoint {
            gap: z0 - d * y[0],
            speed: d * y[1],
            flux_from_touch: flux,
        });
        if i <= 0.0 || z0 - d * y[0] > 3e-3 {
            break;
        }
        let y1 = rk4_step(&f, &y, h);
        let i1 = if to == Seat::Upper { y1[2] } else { y1[3] };
        // Backwards in time the flux falls by the boost voltage less the resistive drop.
        flux += h * (plan.boost_voltage_v - model.magnet.resistance_ohm * 0.5 * (i + i1));
        y = y1;
    }
    Ok(out)
}

/// Result of simulating the plan forward with one coasting flux.
struct Flight {
    touch: Option<(f64, f64)>,
    /// (time since the command, s, v, catch current, catch voltage, catch flux), every
    /// microsecond.
    trace: Vec<(f64, f64, f64, f64, f64, f64)>,
    release_delay_s: f64,
    /// Where the coast met the landing curve: (gap, speed mismatch forward - curve).
    junction: Option<(f64, f64)>,
}

/// Flies the plan with coasting flux `coast` (absolute, from motion start); the boost starts
/// where the coasting armature reaches the point of the landing curve with flux `coast`.
fn fly(
    model: &ActuatorParams,
    to: Seat,
    plan: &ReferencePlan,
    curve: &[CurvePoint],
    coast: f64,
    record: bool,
) -> Result<Flight, ReferenceError> {
    let from = to.opposite();
    let d = to.direction();
    let z0 = model.mechanical.half_travel_m;
    let vs = model.driver.supply_v;
    let r = model.magnet.resistance_ohm;
    // The flux at the touch is the coasting flux plus what the boost adds; the boost starts at
    // the curve point whose flux (from the touch, negative) is `coast - touch_flux`. With the
    // touch flux unknown in absolute terms, match by the flux the boost adds instead: the
    // junction is the curve point where the boost still has to add `touch_flux - coast`, and
    // the touch flux is the linear-region flux of the holding current on the seat.
    let i_touch = current_for_force(
        &model.magnet,
        0.0,
        plan.holding_margin * 2.0 * model.mechanical.spring_n_per_m * z0,
    );
    let touch_flux = model.magnet.chi2_linear(0.0) * i_touch;
    let to_add = touch_flux - coast;
    let junction_point = curve.iter().find(|p| -p.flux_from_touch >= to_add).copied();
    let mut a = Actuator::new(
        *model,
        ActuatorState::held(model, from, plan.holding_current_a),
        Method::Rk4 { step_s: 1e-6 },
    );
    let h = 1e-6;
    let mut pulse = true;
    let mut t0: Option<f64> = None;
    let mut flux = 0.0;
    let mut phase = 0u8; // 0 build, 1 coast, 2 boost
    let mut touch = None;
    let mut junction = None;
    let mut trace = Vec::new();
    while a.state.time_s < 20e-3 {
        if a.state.current(from) <= 0.0 {
            pulse = false;
        }
        let ic = a.state.current(to);
        let gap = z0 - d * a.state.position_m;
        let speed = d * a.state.velocity_mps;
        if t0.is_some() && touch.is_none() {
            if phase == 0 && flux >= coast {
                phase = 1;
            }
            if phase < 2 {
                if let Some(j) = junction_point {
                    if gap <= j.gap {
                        junction = Some((gap, speed - j.speed));
                        phase = 2;
                    }
                }
            }
        }
        let vc = match t0 {
            Some(_) if touch.is_some() => {
                if ic < plan.holding_current_a {
                    vs
                } else {
                    r * plan.holding_current_a
                }
            }
            Some(_) => match phase {
                0 => vs,
                1 => r * ic,
                _ => plan.boost_voltage_v,
            },
            None => 0.0,
        };
        let u = PlantInput::default()
            .with_voltage(from, if pulse { -vs } else { 0.0 })
            .with_voltage(to, vc);
        let events = a.advance(h, &u);
        if t0.is_some() {
            flux += (vc - r * ic) * h;
        }
        for e in events.iter() {
            match *e {
                SeatEvent::Depart { time_s, seat, .. } if seat == from => {
                    t0.get_or_insert(time_s);
                }
                SeatEvent::Touch {
                    time_s,
                    seat,
                    impact_velocity_mps,
                    ..
                } if seat == to && touch.is_none() => {
                    touch = Some((time_s - t0.unwrap_or(time_s), impact_velocity_mps));
                }
                _ => {}
            }
        }
        if record {
            trace.push((
                a.state.time_s,
                d * a.state.position_m,
                d * a.state.velocity_mps,
                a.state.current(to),
                vc,
                flux,
            ));
        }
        if let Some(t0) = t0 {
            if let Some((tt, _)) = touch {
                if a.state.time_s - t0 > tt + 1e-3 {
                    break;
                }
            }
            if !record && junction.is_some() {
                break;
            }
            if touch.is_none() && speed < 0.0 && a.state.time_s - t0 > 1e-3 {
                break;
            }
        }
    }
    let t0 = t0.ok_or(ReferenceError::NoRelease { from })?;
    Ok(Flight {
        touch,
        trace,
        release_delay_s: t0,
        junction,
    })
}

impl Reference {
    /// Plans the transition towards `to` for `model`, sampled every `dt_s`.
    pub fn plan(
        model: &ActuatorParams,
        to: Seat,
        plan: &ReferencePlan,
        dt_s: f64,
    ) -> Result<Self, ReferenceError> {
        let curve = landing_curve(model, to, plan)?;
        // Bisection on the coasting flux: more flux reaches the junction faster than the curve.
        let infeasible = ReferenceError::Infeasible {
            to,
            boost_v: plan.boost_voltage_v,
            v_land: plan.contact_velocity_mps,
        };
        let (mut lo, mut hi) = (0.0_f64, 0.6_f64);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            match fly(model, to, plan, &curve, mid, false)?.junction {
                Some((_, mismatch)) if mismatch > 0.0 => hi = mid,
                _ => lo = mid,
            }
        }
        let coast = hi;
        let flight = fly(model, to, plan, &curve, coast, true)?;
        let (t_touch, v_touch) = flight.touch.ok_or(infeasible.clone())?;
        let boost_gap_m = flight.junction.map(|j| j.0).ok_or(infeasible)?;
        let mut samples = [ReferenceSample::default(); REFERENCE_CAPACITY];
        let n = ((flight.trace.last().map_or(0.0, |s| s.0)) / dt_s).floor() as usize + 1;
        if n > REFERENCE_CAPACITY {
            return Err(ReferenceError::TooLong {
                capacity: REFERENCE_CAPACITY,
            });
        }
        let mut j = 0;
        for (k, sample) in samples.iter_mut().enumerate().take(n) {
            let tau = k as f64 * dt_s;
            while j + 1 < flight.trace.len() && flight.trace[j + 1].0 <= tau {
                j += 1;
            }
            let p = flight.trace[j];
            *sample = ReferenceSample {
                position_m: p.1,
                velocity_mps: p.2,
                current_a: p.3,
                voltage_v: p.4,
                flux_wb: p.5,
            };
        }
        let contact_index =
            (((t_touch + flight.release_delay_s) / dt_s).ceil() as usize).min(n.saturating_sub(1));
        Ok(Self {
            to,
            dt_s,
            samples,
            len: n,
            contact_index,
            contact_velocity_mps: v_touch,
            transition_s: t_touch,
            coast_flux_wb: coast,
            boost_gap_m,
            release_delay_s: flight.release_delay_s,
        })
    }

    /// The reference `tau` seconds after the release command (the last sample once the plan is
    /// over).
    #[inline]
    pub fn at(&self, tau: f64) -> &ReferenceSample {
        &self.samples[self.index(tau)]
    }

    /// Index of the sample nearest to `tau`.
    #[inline]
    pub fn index(&self, tau: f64) -> usize {
        ((tau / self.dt_s).round().max(0.0) as usize).min(self.len - 1)
    }

    /// The reference where it passes position `s` on its way to the seat (interpolated between
    /// samples): indexing by position rather than time makes the feedback indifferent to a
    /// plant that runs a little faster or slower than the model.
    #[inline]
    pub fn at_position(&self, s: f64) -> ReferenceSample {
        let flight = &self.samples[..=self.contact_index.min(self.len - 1)];
        // First sample at or beyond s (positions rise monotonically until the touch).
        let k = flight.partition_point(|r| r.position_m < s);
        if k == 0 {
            return flight[0];
        }
        if k >= flight.len() {
            return flight[flight.len() - 1];
        }
        let (a, b) = (flight[k - 1], flight[k]);
        let w = ((s - a.position_m) / (b.position_m - a.position_m).max(1e-15)).clamp(0.0, 1.0);
        let lerp = |x: f64, y: f64| x + w * (y - x);
        ReferenceSample {
            position_m: s,
            velocity_mps: lerp(a.velocity_mps, b.velocity_mps),
            current_a: lerp(a.current_a, b.current_a),
            voltage_v: lerp(a.voltage_v, b.voltage_v),
            flux_wb: lerp(a.flux_wb, b.flux_wb),
        }
    }

    pub fn samples(&self) -> &[ReferenceSample] {
        &self.samples[..self.len]
    }
}
