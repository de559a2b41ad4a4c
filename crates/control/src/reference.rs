//! The reference trajectory of a transition, planned once from the controller's model.
//!
//! Catching is a question of flux: the catching coil's force is set by its flux linkage, and
//! the voltage changes the flux only at a bounded rate. A soft landing that holds needs, at the
//! touch, a small velocity *and* a flux high enough that the magnet out-pulls the springs on the
//! seat. The plan is therefore a **flux schedule over the gap**, not over time:
//!
//! - a coasting flux lambda_c far from the seat (built at the full supply from the release
//!   command: the magnet is weak far away, and the flux must be there when it is not);
//! - from the boost gap g_b on, the flux moves as (g / g_b)^0.3 with the closing gap to the
//!   touch flux lambda_t, at which the force on the seat is `holding_margin` times the springs' force.
//! - Against a gas force the coasting flux lies above the touch flux and the schedule falls
//!   over the boost gap; there it is capped at the balance flux ([`BalanceCap`]), so that the
//!   magnet does not drive an armature that arrives slowly into the seat.
//!
//! Indexed by position, the schedule gives the same force at the same place whatever the clock
//! says, so a plant that swings faster or slower than the model meets the same energy balance.
//! The coasting flux is found by bisection so that the model, flying the schedule, touches at
//! the contact velocity asked for. The forward flight, sampled, is the reference of the
//! feedback (speed against position) and the time base of the learning.

use crate::learning::{ApproachFit, LearningGrid};
use camless_physics::actuator::PlantInput;
use camless_physics::identify::blocked_flux_linkage;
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

/// Points a [`GasBelief`] holds.
pub const GAS_BELIEF_POINTS: usize = 8;

/// The gas force against an opening that the controller is told to expect (an exhaust valve's
/// blowdown, from the engine's cylinder-pressure model): (lift from the closed seat [m], force
/// towards the closed seat [N]) points, linearly interpolated, held beyond the ends. The plan of
/// the opening flies against it, so the catching coil puts back what the gas takes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GasBelief {
    points: [(f64, f64); GAS_BELIEF_POINTS],
    len: usize,
}

impl Default for GasBelief {
    fn default() -> Self {
        Self::none()
    }
}

impl GasBelief {
    /// No gas force expected.
    pub const fn none() -> Self {
        Self {
            points: [(0.0, 0.0); GAS_BELIEF_POINTS],
            len: 0,
        }
    }

    /// From (lift [m], force [N]) points with increasing lift; `None` if there are more than
    /// [`GAS_BELIEF_POINTS`].
    pub fn from_points(points: &[(f64, f64)]) -> Option<Self> {
        if points.len() > GAS_BELIEF_POINTS {
            return None;
        }
        let mut b = Self::none();
        b.points[..points.len()].copy_from_slice(points);
        b.len = points.len();
        Some(b)
    }

    /// The expected force at `lift_m` from the closed seat [N].
    pub fn at(&self, lift_m: f64) -> f64 {
        let p = &self.points[..self.len];
        match p {
            [] => 0.0,
            [(_, f)] => *f,
            [(x0, f0), ..] if lift_m <= *x0 => *f0,
            [.., (xn, fnn)] if lift_m >= *xn => *fnn,
            _ => p.windows(2).find(|w| lift_m <= w[1].0).map_or(0.0, |w| {
                let ((xa, fa), (xb, fb)) = (w[0], w[1]);
                fa + (fb - fa) * (lift_m - xa) / (xb - xa).max(1e-15)
            }),
        }
    }

    pub fn is_none(&self) -> bool {
        self.len == 0
    }

    /// Whether any force is expected (a table of zeros, a scenario's `force_n = 0`, expects
    /// none).
    pub fn expects_force(&self) -> bool {
        self.points[..self.len].iter().any(|&(_, f)| f != 0.0)
    }
}

/// How the reference is planned.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReferencePlan {
    /// Contact velocity the model should land with [m/s].
    pub contact_velocity_mps: f64,
    /// The contact velocity of the openings (towards the lower seat) where it differs [m/s]:
    /// an engine valve's opening lands on the open seat, where nothing times it, so its
    /// softness is only the actuator's wear and noise.
    pub opening_contact_velocity_mps: Option<f64>,
    /// Catching force at the touch as a multiple of the springs' force on the seat.
    pub holding_margin: f64,
    /// Gap at which the flux starts to rise from the coasting to the touch flux [m].
    pub boost_gap_m: f64,
    /// Highest catching voltage the plan uses once the flux rises [V]: below the supply, so the
    /// feedback keeps authority to make up for a lagging flux.
    pub boost_voltage_v: f64,
    /// The gas force the opening (towards the lower seat) is planned against.
    pub opening_gas: GasBelief,
    /// Holding current before the release and after the landing [A].
    pub holding_current_a: f64,
    /// Where the plan coasts above its touch flux (against a gas force the magnet must pull
    /// harder in flight than it needs to hold), the falling flux is capped over the boost gap at
    /// the flux whose force is this multiple of what holds the model there (springs, expected
    /// gas, friction): [`BalanceCap`]. `None`: no cap.
    pub balance_margin: Option<f64>,
}

impl ReferencePlan {
    /// The plan of the transitions towards `to`: the openings' contact velocity where given.
    pub fn towards(&self, to: Seat) -> ReferencePlan {
        match (to, self.opening_contact_velocity_mps) {
            (Seat::Lower, Some(v)) => ReferencePlan {
                contact_velocity_mps: v,
                ..*self
            },
            _ => *self,
        }
    }
}

impl Default for ReferencePlan {
    fn default() -> Self {
        Self {
            contact_velocity_mps: 0.2,
            opening_contact_velocity_mps: None,
            holding_margin: 1.1,
            boost_gap_m: 0.6e-3,
            boost_voltage_v: 150.0,
            opening_gas: GasBelief::none(),
            holding_current_a: 0.4,
            balance_margin: Some(1.0),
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
    /// The flux schedule the plan was flown with: coasting and touch flux, boost gap and the
    /// balance cap where it has one.
    pub schedule: FluxSchedule,
    /// How long the catching coil is driven before the reverse pulse starts, the releasing
    /// coil still holding [s]: 0 unless the plan needs the pull (the full-load blowdown).
    pub precharge_s: f64,
    /// Model release delay: command to motion start, the pre-charge included [s].
    pub release_delay_s: f64,
    /// The flux loop the plan was flown with (the controller's).
    pub flux_loop: FluxLoop,
}

/// Why no reference could be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReferenceError {
    #[error("no coasting flux lets the model land on the {to:?} seat at {v_land} m/s with the flux rising from {boost_gap_mm} mm: the plan is infeasible for this actuator")]
    Infeasible {
        to: Seat,
        boost_gap_mm: f64,
        v_land: f64,
    },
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

/// The flux linkage at which the coil pulls with `force` at `gap` (at [`current_for_force`]).
pub fn flux_for_force(mag: &MagnetParams, gap: f64, force: f64) -> f64 {
    let gap = gap.max(0.0);
    blocked_flux_linkage(mag, gap, current_for_force(mag, gap, force))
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

/// The flux schedule: lambda(gap) and d lambda / d gap.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FluxSchedule {
    pub coast_wb: f64,
    pub touch_wb: f64,
    pub boost_gap_m: f64,
    /// The cap of a schedule that falls from a coasting flux above the touch flux.
    pub cap: Option<BalanceCap>,
}

/// Points of a [`BalanceCap`], spaced quadratically in the gap (dense at the seat, where the
/// flux of a given force changes on the scale of k2).
pub const BALANCE_CAP_POINTS: usize = 32;

/// The flux over the boost gap at which the model's magnet pulls `margin` times what holds the
/// armature in place there (springs, the gas force expected, friction). A schedule falling from
/// a coasting flux above the touch flux would otherwise pull far harder than that over the last
/// few tenths of a millimetre (the saturated force stays near k1 k7^2 / 2 = 1317 N all the way
/// in) and drive the armature into the seat; capped, an armature slowed to a crawl at the boost
/// gap creeps in instead of being accelerated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BalanceCap {
    boost_gap_m: f64,
    flux_wb: [f64; BALANCE_CAP_POINTS],
}

impl BalanceCap {
    /// The cap of the model's transition towards `to` under `plan`, with `margin`.
    pub fn new(model: &ActuatorParams, to: Seat, plan: &ReferencePlan, margin: f64) -> Self {
        let z0 = model.mechanical.half_travel_m;
        let mech = &model.mechanical;
        let last = (BALANCE_CAP_POINTS - 1) as f64;
        let flux_wb = core::array::from_fn(|k| {
            let gap = plan.boost_gap_m * (k as f64 / last).powi(2);
            // The gas pushes the opening back towards the closed seat; the lift of the lower
            // seat's gap g is 2 z0 - g.
            let gas = match to {
                Seat::Lower => plan.opening_gas.at(2.0 * z0 - gap),
                Seat::Upper => 0.0,
            };
            let hold = 2.0 * mech.spring_n_per_m * (z0 - gap) + gas + mech.friction_n;
            flux_for_force(&model.magnet, gap, margin * hold)
        });
        Self {
            boost_gap_m: plan.boost_gap_m,
            flux_wb,
        }
    }

    /// The capped flux at `gap` and its slope along the travel, d lambda / d s (linear between
    /// the points; the boost gap's beyond it) [Wb, Wb/m].
    #[inline]
    pub fn at_gap(&self, gap: f64) -> (f64, f64) {
        let last = BALANCE_CAP_POINTS - 1;
        let x = (gap.max(0.0) / self.boost_gap_m).min(1.0).sqrt() * last as f64;
        let k = (x.floor() as usize).min(last - 1);
        let f = x - k as f64;
        let (a, b) = (self.flux_wb[k], self.flux_wb[k + 1]);
        let gap_of = |j: usize| self.boost_gap_m * (j as f64 / last as f64).powi(2);
        // The flux falls towards the seat: its slope along the travel is the negative of the
        // slope over the gap.
        let slope = -(b - a) / (gap_of(k + 1) - gap_of(k));
        (a + f * (b - a), slope)
    }

    /// The cap raised by `delta_wb` (a schedule offset as a whole).
    pub fn raised(&self, delta_wb: f64) -> Self {
        let mut c = *self;
        c.flux_wb.iter_mut().for_each(|f| *f += delta_wb);
        c
    }
}

impl FluxSchedule {
    /// The whole schedule raised by `delta_wb` (the learning's flux offset).
    pub fn raised(&self, delta_wb: f64) -> Self {
        Self {
            coast_wb: self.coast_wb + delta_wb,
            touch_wb: self.touch_wb + delta_wb,
            boost_gap_m: self.boost_gap_m,
            cap: self.cap.map(|c| c.raised(delta_wb)),
        }
    }

    /// The scheduled flux at `gap` and its slope along the travel, d lambda / d s
    /// (= -d lambda / d gap) [Wb, Wb/m].
    #[inline]
    pub fn at_gap(&self, gap: f64) -> (f64, f64) {
        if gap >= self.boost_gap_m {
            (self.coast_wb, 0.0)
        } else {
            // lambda = lambda_t - (lambda_t - lambda_c) (g / g_b)^p: with p < 1 most of the
            // rise comes close to the seat, where the armature is slow and the force strong.
            let p = BOOST_EXPONENT;
            let x = (gap.max(1e-9) / self.boost_gap_m).min(1.0);
            let rise = self.touch_wb - self.coast_wb;
            let slope = rise * p * x.powf(p - 1.0) / self.boost_gap_m;
            let flux_of = |x: f64| self.touch_wb - rise * x.powf(p);
            let (flux, slope) = match self.cap {
                // Only a schedule that falls towards the seat is capped.
                Some(cap) if self.coast_wb > self.touch_wb => {
                    let (capped, cap_slope) = cap.at_gap(gap);
                    if capped < flux_of(x) {
                        (capped, cap_slope)
                    } else {
                        (flux_of(x), slope)
                    }
                }
                _ => (flux_of(x), slope),
            };
            (flux, slope.min(MAX_FLUX_SLOPE_WB_PER_M))
        }
    }
}

/// Longest flight (departure to touch) a plan may take [s]: about 2.5 times the springs' free
/// half period; a longer one is a stall and creep just off the seat.
const MAX_PLANNED_FLIGHT_S: f64 = 7.5e-3;
/// A plan that creeps asks for this much harder a landing next, than it asked and than the
/// creep touched with [factor].
const PLAN_CONTACT_STEP: f64 = 1.1;
/// Pre-charges of the catching coil a capped plan that creeps is tried with, shortest first
/// [s]. At full load (271 N at EVO) 0.5 ms flies at 0.15 m/s (lq_study on `valve_world 1500 1 2 1`).
const PRECHARGE_STEPS_S: [f64; 6] = [0.5e-3, 1.0e-3, 1.5e-3, 2.0e-3, 2.5e-3, 3.0e-3];
/// Hardest landing a plan asks for to fly instead of creeping [m/s].
const MAX_PLAN_CONTACT_MPS: f64 = 1.0;

/// Highest coasting flux the bisection tries, as a multiple of the touch flux.
const MAX_COAST_OVER_TOUCH: f64 = 2.5;

/// Shape of the flux rise over the boost gap.
const BOOST_EXPONENT: f64 = 0.3;
/// Cap of the scheduled flux slope (the rise becomes vertical at the seat for an exponent
/// below 1) [Wb/m].
const MAX_FLUX_SLOPE_WB_PER_M: f64 = 2_000.0;

/// The discrete flux loop the plan is flown with, at the controller's sample rate, computation
/// delay and flux gains, so that the recorded reference is what a sampled, delayed loop can
/// actually fly (the controller then tracks that recorded flux by position).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FluxLoop {
    /// Sample period of the controller [s].
    pub dt_s: f64,
    /// Computation delay: a command acts this long after its sample [s] (whole samples).
    pub delay_samples: usize,
    /// Flux-error gains [V/Wb], far from and near the seat.
    pub far_gain_v_per_wb: f64,
    pub near_gain_v_per_wb: f64,
    /// Gap below which the near gain applies [m].
    pub switch_gap_m: f64,
    /// Highest voltage of the scheduled law once the flux rises (headroom for feedback) [V].
    pub boost_voltage_v: f64,
    pub supply_v: f64,
}

/// Gain of the proportional coil-current law [V/A] (the released coil held at zero after the
/// pulse, the start-up and recovery pulls), in the plan and in the controller alike.
pub const CURRENT_LAW_V_PER_A: f64 = 400.0;

/// The proportional coil-current law, r i_ref + k (i_ref - i) within the supply: the coil
/// reaches the target as fast as the supply allows (the law saturates until it is close). The
/// plan's flight and the controller drive the releasing coil, the start-up and the recovery
/// with it.
#[inline]
pub fn current_law_voltage(
    resistance_ohm: f64,
    supply_v: f64,
    target_a: f64,
    measured_a: f64,
) -> f64 {
    (resistance_ohm * target_a + CURRENT_LAW_V_PER_A * (target_a - measured_a))
        .clamp(-supply_v, supply_v)
}

/// Commands the flux loop keeps for its pipeline (the computation delay).
pub const FLUX_LOOP_PIPELINE: usize = 4;

impl FluxLoop {
    /// The scheduled catching voltage at a sample: feedforward r i + (d lambda/ds) v, plus the
    /// flux error against the schedule where the armature will be when the command acts, with
    /// the flux predicted over the commands still in the pipeline (newest first).
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn voltage(
        &self,
        schedule: &FluxSchedule,
        resistance_ohm: f64,
        z0: f64,
        s: f64,
        speed: f64,
        flux: f64,
        current: f64,
        pipeline: &[f64],
    ) -> f64 {
        let lead = (self.delay_samples as f64 + 0.5) * self.dt_s;
        let s_ahead = (s + speed * lead).min(z0);
        let gap_ahead = z0 - s_ahead;
        let (target, slope) = schedule.at_gap(gap_ahead);
        let n = self.delay_samples.min(pipeline.len());
        let flux_pred = flux
            + pipeline[..n]
                .iter()
                .map(|u| (u - resistance_ohm * current) * self.dt_s)
                .sum::<f64>();
        let gain = if z0 - s < self.switch_gap_m {
            self.near_gain_v_per_wb
        } else {
            self.far_gain_v_per_wb
        };
        let u = resistance_ohm * current + slope * speed.max(0.0) + gain * (target - flux_pred);
        let u = if gap_ahead < schedule.boost_gap_m {
            u.min(self.boost_voltage_v)
        } else {
            u
        };
        u.clamp(-self.supply_v, self.supply_v)
    }
}

/// One forward flight of the model under `schedule`: (touch: (time from departure, speed),
/// departure time from the command, trace every microsecond when `record`).
type PlanFlight = (Option<(f64, f64)>, Option<f64>, PlanTrace);

/// A recorded flight of the model: (time, position, speed, catching current, catching
/// voltage, catching flux) every microsecond, in the travel frame.
type PlanTrace = Vec<(f64, f64, f64, f64, f64, f64)>;

/// The flux offset the model's sensitivities to the learned offset are taken over [Wb].
const RAISED_OFFSET_WB: f64 = 2e-3;

fn fly(
    model: &ActuatorParams,
    to: Seat,
    plan: &ReferencePlan,
    schedule: &FluxSchedule,
    flux_loop: &FluxLoop,
    precharge_s: f64,
    record: bool,
) -> PlanFlight {
    let from = to.opposite();
    let d = to.direction();
    let z0 = model.mechanical.half_travel_m;
    let vs = model.driver.supply_v;
    let r = model.magnet.resistance_ohm;
    let mag = &model.magnet;
    let mut a = Actuator::new(
        *model,
        ActuatorState::held(model, from, plan.holding_current_a),
        Method::Rk4 { step_s: 1e-6 },
    );
    let per_sample = (flux_loop.dt_s / 1e-6).round().max(1.0) as usize;
    let h = flux_loop.dt_s / per_sample as f64;
    let mut pulse = true;
    // Commands issued, newest first: (catching voltage, releasing voltage).
    let mut issued = [(0.0_f64, 0.0_f64); FLUX_LOOP_PIPELINE + 1];
    let mut depart: Option<f64> = None;
    let mut touch: Option<(f64, f64)> = None;
    let mut trace = Vec::new();
    let mut k = 0usize;
    while a.state.time_s < 20e-3 {
        // A sample: read the state, compute a command; it acts after the delay.
        let ic = a.state.current(to);
        let gap = z0 - d * a.state.position_m;
        let s = d * a.state.position_m;
        let speed = d * a.state.velocity_mps;
        let flux = blocked_flux_linkage(mag, gap.max(0.0), ic);
        let precharging = a.state.time_s + 1e-12 < precharge_s;
        if a.state.current(from) <= 0.0 && !precharging {
            pulse = false;
        }
        let vc = if touch.is_some() {
            // After the touch: hold the touch flux.
            (r * ic + 0.5 / flux_loop.dt_s * (schedule.touch_wb - flux)).clamp(-vs, vs)
        } else {
            let pipeline: [f64; FLUX_LOOP_PIPELINE] = core::array::from_fn(|j| issued[j].0);
            flux_loop.voltage(schedule, r, z0, s, speed, flux, ic, &pipeline)
        };
        issued.copy_within(0..FLUX_LOOP_PIPELINE, 1);
        // The releasing coil as the controller drives it: held through the pre-charge, then
        // the reverse pulse, then its current held at zero.
        let i_release = a.state.current(from);
        let release = if precharging {
            current_law_voltage(r, vs, plan.holding_current_a, i_release)
        } else if pulse {
            -vs
        } else {
            current_law_voltage(r, vs, 0.0, i_release)
        };
        issued[0] = (vc, release);
        let (v_catch, v_release) = issued[flux_loop.delay_samples.min(FLUX_LOOP_PIPELINE)];
        let mut u = PlantInput::default()
            .with_voltage(from, v_release)
            .with_voltage(to, v_catch);
        if to == Seat::Lower && touch.is_none() {
            // Gas pushes towards the closed seat until the opening touches the open seat.
            u.gas_force_n = plan.opening_gas.at(z0 - a.state.position_m);
        }
        for _ in 0..per_sample {
            let events = a.advance(h, &u);
            for e in events.iter() {
                match *e {
                    SeatEvent::Depart { time_s, seat, .. } if seat == from => {
                        depart.get_or_insert(time_s);
                    }
                    SeatEvent::Touch {
                        time_s,
                        seat,
                        impact_velocity_mps,
                        ..
                    } if seat == to && touch.is_none() => {
                        touch = Some((time_s - depart.unwrap_or(0.0), impact_velocity_mps));
                    }
                    _ => {}
                }
            }
            if record {
                let ic = a.state.current(to);
                let gap = z0 - d * a.state.position_m;
                trace.push((
                    a.state.time_s,
                    d * a.state.position_m,
                    d * a.state.velocity_mps,
                    ic,
                    v_catch,
                    blocked_flux_linkage(mag, gap.max(0.0), ic),
                ));
            }
        }
        k += 1;
        let _ = k;
        let speed = d * a.state.velocity_mps;
        if let Some(t0) = depart {
            if let Some((tt, _)) = touch {
                if a.state.time_s - t0 > tt + 1e-3 {
                    break;
                }
            } else if speed < 0.0 && a.state.time_s - t0 > 1e-3 {
                // Turned back short of the seat.
                break;
            }
        }
    }
    (touch, depart, trace)
}

impl Reference {
    /// Plans the transition towards `to` for `model`, sampled every `dt_s`.
    pub fn plan(
        model: &ActuatorParams,
        to: Seat,
        plan: &ReferencePlan,
        flux_loop: &FluxLoop,
    ) -> Result<Self, ReferenceError> {
        let dt_s = flux_loop.dt_s;
        let z0 = model.mechanical.half_travel_m;
        let mag = &model.magnet;
        let needed = plan.holding_margin * 2.0 * model.mechanical.spring_n_per_m * z0;
        let max = mag.force(0.0, 30.0);
        if max <= needed {
            return Err(ReferenceError::TooWeak {
                needed_n: needed,
                max_n: max,
            });
        }
        let touch_wb = flux_for_force(mag, 0.0, needed);
        let cap = plan
            .balance_margin
            .map(|m| BalanceCap::new(model, to, plan, m));
        let schedule = |coast_wb: f64, cap: Option<BalanceCap>| FluxSchedule {
            coast_wb,
            touch_wb,
            boost_gap_m: plan.boost_gap_m,
            cap,
        };
        let infeasible = ReferenceError::Infeasible {
            to,
            boost_gap_mm: plan.boost_gap_m * 1e3,
            v_land: plan.contact_velocity_mps,
        };
        // Bisection on the coasting flux: more flux lands harder (or at all). The flux starts
        // above the touch flux too: against a gas force the magnet must pull harder in flight
        // than it needs to hold, and the schedule then falls to the touch flux near the seat.
        let softest =
            |target: f64, cap: Option<BalanceCap>, pre: f64| -> Result<f64, ReferenceError> {
                let lands_too_hard = |coast: f64| match fly(
                    model,
                    to,
                    plan,
                    &schedule(coast, cap),
                    flux_loop,
                    pre,
                    false,
                )
                .0
                {
                    Some((_, v)) => v > target,
                    None => false,
                };
                let (mut lo, mut hi) = (0.0_f64, MAX_COAST_OVER_TOUCH * touch_wb);
                if !lands_too_hard(hi) {
                    return Err(infeasible.clone());
                }
                for _ in 0..40 {
                    let mid = 0.5 * (lo + hi);
                    if lands_too_hard(mid) {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                Ok(hi)
            };
        // The softest landing that is still a flight. Against a gas force the contact velocity
        // asked for may lie past the edge where the model stalls just off the seat: the plan
        // found there creeps in over many milliseconds (20 ms against the engine's blowdown),
        // a reference the feedback brakes the real flight towards. Then the plan asks for a
        // harder landing, step by step, until it flies. A creep touches at about the speed the
        // edge gives, so the next target starts above that. The flight that decides is the one
        // recorded.
        //
        // The cap is for a plan that can land as softly as asked. One that must land harder
        // (it would creep) touches fast either way, and then needs the touch flux to hold
        // through the rebound: a capped plan that creeps at the speed asked is searched again
        // without the cap (`None` here), before any harder landing.
        //
        // Before that, the capped plan is searched again with the catching coil pre-charged
        // (`PRECHARGE_STEPS_S`, the shortest that flies): against the full-load blowdown the
        // supply cannot raise the catching current fast enough within the flight alone (its
        // inductance at the far gap, k1 / (k2 + 8 mm) - k3, is 65 mH), so even at full voltage from the command
        // the model only just reaches the seat's stall edge and is then pulled in hard. The
        // coil's current built up while the valve is still held gives the pull the flight
        // needs, and the cap then lands it as softly as asked.
        let search = |cap: Option<BalanceCap>,
                      pre: f64|
         -> Result<Option<(f64, PlanFlight)>, ReferenceError> {
            let mut target = plan.contact_velocity_mps;
            loop {
                let coast = softest(target, cap, pre)?;
                let flight = fly(model, to, plan, &schedule(coast, cap), flux_loop, pre, true);
                match flight.0 {
                    Some((t, v)) if t > MAX_PLANNED_FLIGHT_S && target < MAX_PLAN_CONTACT_MPS => {
                        if cap.is_some() {
                            return Ok(None);
                        }
                        target = (target * PLAN_CONTACT_STEP).max(v * PLAN_CONTACT_STEP);
                    }
                    _ => return Ok(Some((coast, flight))),
                }
            }
        };
        // A capped plan that finds no coasting flux at all (the gas takes more than the coil
        // charged within the flight can put back) is tried pre-charged too.
        let (cap, precharge_s, (coast, (touch, depart, trace))) = match search(cap, 0.0) {
            Ok(Some(found)) => (cap, 0.0, found),
            unprecharged => {
                let precharged = cap.and_then(|_| {
                    PRECHARGE_STEPS_S
                        .iter()
                        .find_map(|&pre| match search(cap, pre) {
                            Ok(Some(found)) => Some((cap, pre, found)),
                            _ => None,
                        })
                });
                match (precharged, unprecharged) {
                    (Some(found), _) => found,
                    (None, Err(e)) => return Err(e),
                    (None, Ok(_)) => (
                        None,
                        0.0,
                        search(None, 0.0)?.ok_or_else(|| infeasible.clone())?,
                    ),
                }
            }
        };
        let (t_touch, v_touch) = touch.ok_or(infeasible)?;
        let release_delay_s = depart.ok_or(ReferenceError::NoRelease {
            from: to.opposite(),
        })?;
        let mut samples = [ReferenceSample::default(); REFERENCE_CAPACITY];
        let n = ((trace.last().map_or(0.0, |s| s.0)) / dt_s).floor() as usize + 1;
        if n > REFERENCE_CAPACITY {
            return Err(ReferenceError::TooLong {
                capacity: REFERENCE_CAPACITY,
            });
        }
        let mut j = 0;
        for (k, sample) in samples.iter_mut().enumerate().take(n) {
            let tau = k as f64 * dt_s;
            while j + 1 < trace.len() && trace[j + 1].0 <= tau {
                j += 1;
            }
            let p = trace[j];
            *sample = ReferenceSample {
                position_m: p.1,
                velocity_mps: p.2,
                current_a: p.3,
                voltage_v: p.4,
                flux_wb: p.5,
            };
        }
        let contact_index =
            (((t_touch + release_delay_s) / dt_s).ceil() as usize).min(n.saturating_sub(1));
        Ok(Self {
            to,
            dt_s,
            samples,
            len: n,
            contact_index,
            contact_velocity_mps: v_touch,
            transition_s: t_touch,
            schedule: schedule(coast, cap),
            precharge_s,
            release_delay_s,
            flux_loop: *flux_loop,
        })
    }

    /// The learning instants over the last `window_m` before the seat, and the model's
    /// sensitivity of the weighted error to a flux offset of the schedule.
    pub fn learning_grid(
        &self,
        model: &ActuatorParams,
        plan: &ReferencePlan,
        window_m: f64,
    ) -> LearningGrid {
        let z0 = model.mechanical.half_travel_m;
        let entry_s = self.time_at_position(z0 - window_m);
        let touch_s = self.release_delay_s + self.transition_s;
        let window_s = (touch_s - entry_s).max(1e-6);
        // The model flown with the whole schedule raised by a small offset.
        let trace = self.flight_trace(model, plan, RAISED_OFFSET_WB);
        // The approach speed the position sensor would see, planned and raised, fitted the
        // same way as in flight (samples at the controller's rate).
        let band_speed = |samples: &mut dyn Iterator<Item = (f64, f64)>| {
            let mut fit = ApproachFit::default();
            for (time, s) in samples {
                fit.observe(z0, time, s);
            }
            fit.speed()
        };
        let every = (self.dt_s / 1e-6).round().max(1.0) as usize;
        let v_plan = band_speed(
            &mut self
                .samples()
                .iter()
                .enumerate()
                .map(|(k, r)| (k as f64 * self.dt_s, r.position_m)),
        )
        .unwrap_or(self.contact_velocity_mps);
        let v_raised =
            band_speed(&mut trace.iter().step_by(every).map(|p| (p.0, p.1))).unwrap_or(v_plan);
        LearningGrid {
            window_m,
            window_s,
            approach_sensitivity_mps_per_wb: (v_raised - v_plan) / RAISED_OFFSET_WB,
        }
    }

    /// How much later the model crosses `position_m` (travel frame, towards the target seat)
    /// per weber of flux offset on its schedule [s/Wb]: the plan flown again with the schedule
    /// raised by [`RAISED_OFFSET_WB`], as [`Reference::learning_grid`] flies it, against the
    /// plan flown the same way (both recorded every microsecond: the plan's own 50 us samples,
    /// interpolated, put the crossings a few microseconds off, which is as much as the offset
    /// moves them). A valve that times its commands by its own running estimates moves them
    /// by as much when its learning changes the offset, instead of learning the change a
    /// flight late. Zero where either flight does not get there.
    pub fn offset_time_shift(
        &self,
        model: &ActuatorParams,
        plan: &ReferencePlan,
        position_m: f64,
    ) -> f64 {
        let crossing = |offset_wb: f64| {
            let trace = self.flight_trace(model, plan, offset_wb);
            trace.windows(2).find_map(|w| {
                let (a, b) = (w[0], w[1]);
                (a.1 < position_m && b.1 >= position_m).then(|| {
                    let f = (position_m - a.1) / (b.1 - a.1).max(1e-15);
                    a.0 + f * (b.0 - a.0)
                })
            })
        };
        match (crossing(0.0), crossing(RAISED_OFFSET_WB)) {
            (Some(planned), Some(raised)) => (raised - planned) / RAISED_OFFSET_WB,
            _ => 0.0,
        }
    }

    /// The model's flight with the whole schedule raised by `offset_wb`, recorded: the trace
    /// the sensitivities to a learned offset are read from.
    fn flight_trace(
        &self,
        model: &ActuatorParams,
        plan: &ReferencePlan,
        offset_wb: f64,
    ) -> PlanTrace {
        let raised = self.schedule.raised(offset_wb);
        let (_, _, trace) = fly(
            model,
            self.to,
            plan,
            &raised,
            &self.flux_loop,
            self.precharge_s,
            true,
        );
        trace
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

    /// When the planned flight first reaches `position_m` (travel frame), from the command
    /// [s], interpolated between samples; the start or the touch where it lies outside.
    pub fn time_at_position(&self, position_m: f64) -> f64 {
        let flight = &self.samples[..=self.contact_index.min(self.len - 1)];
        let k = flight.partition_point(|r| r.position_m < position_m).max(1);
        let k = k.min(flight.len() - 1);
        let (a, b) = (flight[k - 1], flight[k]);
        let w = ((position_m - a.position_m) / (b.position_m - a.position_m).max(1e-15))
            .clamp(0.0, 1.0);
        (k as f64 - 1.0 + w) * self.dt_s
    }
}
