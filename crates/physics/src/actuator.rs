//! The actuator plant: state equations of both coils and the armature, seat contact, and
//! time stepping with exact event location.
//!
//! Position z is along the valve stem, z = +z0 is the upper seat (upper coil, valve closed) and
//! z = -z0 the lower seat (lower coil, valve open). Air gaps: x_u = z0 - z, x_l = z0 + z.

use crate::integrate::{dopri5_step, dopri5_step_from, locate_root, rk4_step, Method, Vector};
use crate::params::{ActuatorParams, MagnetParams};

/// Friction is regularised as F_f tanh(v / v_s) so the right-hand side stays Lipschitz; this
/// velocity is far below anything a sensor resolves.
pub const FRICTION_SMOOTHING_MPS: f64 = 1e-3;

/// tanh(v / [`FRICTION_SMOOTHING_MPS`]), the direction of the regularised friction. Beyond 22
/// smoothing speeds tanh is exactly +-1 in f64 (glibc returns `1 - tiny` there): most of a
/// flight then costs no transcendental call, with the same value bit for bit.
#[inline]
pub fn friction_direction(v_mps: f64) -> f64 {
    let x = v_mps / FRICTION_SMOOTHING_MPS;
    if x >= 22.0 {
        1.0
    } else if x <= -22.0 {
        -1.0
    } else {
        x.tanh()
    }
}
/// A rebound slower than this ends in resting contact instead of another flight.
pub const REST_VELOCITY_MPS: f64 = 0.01;
/// Event times are located to this precision [s].
pub const EVENT_TIME_TOLERANCE_S: f64 = 1e-12;
/// Below this step the adaptive method stops cutting and crosses with a fixed step [s].
pub const MIN_ADAPTIVE_STEP_S: f64 = 1e-10;
/// The fixed RK4 step that crosses a discontinuity the error control cannot pass [s].
pub const FALLBACK_STEP_S: f64 = 1e-7;
/// A seated coil is solved exactly where its inductance is constant to this fraction over the
/// step (far below the 1e-9 a Dormand-Prince step is held to).
pub const SEATED_EXACT_REL_TOL: f64 = 1e-13;

/// One of the two seats (pole faces) that end the travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Seat {
    /// z = +z0: upper coil, valve closed.
    Upper,
    /// z = -z0: lower coil, valve open.
    Lower,
}

impl Seat {
    /// +1 for the upper seat, -1 for the lower: the direction of z towards this seat.
    #[inline]
    pub fn direction(self) -> f64 {
        match self {
            Seat::Upper => 1.0,
            Seat::Lower => -1.0,
        }
    }

    /// The other seat.
    pub fn opposite(self) -> Seat {
        match self {
            Seat::Upper => Seat::Lower,
            Seat::Lower => Seat::Upper,
        }
    }
}

/// Whether the armature flies or rests on a seat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Contact {
    Free,
    Seated(Seat),
}

/// The complete plant state. `Copy`, so a controller or a test can keep snapshots freely.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorState {
    /// Simulated time [s].
    pub time_s: f64,
    /// Armature position z [m].
    pub position_m: f64,
    /// Armature velocity dz/dt [m/s].
    pub velocity_mps: f64,
    /// Upper coil current [A].
    pub current_upper_a: f64,
    /// Lower coil current [A].
    pub current_lower_a: f64,
    /// Electrical energy delivered into both coils since t = 0, the integral of V i [J].
    pub energy_j: f64,
    /// The integral of the lift fraction over time [s] (0 on the upper seat, the valve's
    /// closed one, 1 on the lower): how far a blowdown has let the cylinder out, which sets a
    /// decaying gas force ([`PlantInput::blowdown_tau_s`]). Integrated with the state, so the
    /// force follows the lift inside every step; the owner sets it to 0 when a blowdown begins.
    pub blowdown_exposure_s: f64,
    pub contact: Contact,
}

impl ActuatorState {
    /// At rest on `seat` with no current (the state after start-up, before holding).
    pub fn seated(params: &ActuatorParams, seat: Seat) -> Self {
        Self {
            time_s: 0.0,
            position_m: seat.direction() * params.mechanical.half_travel_m,
            velocity_mps: 0.0,
            current_upper_a: 0.0,
            current_lower_a: 0.0,
            energy_j: 0.0,
            blowdown_exposure_s: 0.0,
            contact: Contact::Seated(seat),
        }
    }

    /// Resting on `seat`, held by `current` in that seat's coil (steady state).
    pub fn held(params: &ActuatorParams, seat: Seat, current: f64) -> Self {
        let mut s = Self::seated(params, seat);
        match seat {
            Seat::Upper => s.current_upper_a = current,
            Seat::Lower => s.current_lower_a = current,
        }
        s
    }

    /// Free at `position` with `velocity`, coils off.
    pub fn free(position: f64, velocity: f64) -> Self {
        Self {
            time_s: 0.0,
            position_m: position,
            velocity_mps: velocity,
            current_upper_a: 0.0,
            current_lower_a: 0.0,
            energy_j: 0.0,
            blowdown_exposure_s: 0.0,
            contact: Contact::Free,
        }
    }

    fn vector(&self) -> Vector {
        [
            self.position_m,
            self.velocity_mps,
            self.current_upper_a,
            self.current_lower_a,
            self.energy_j,
            self.blowdown_exposure_s,
        ]
    }

    fn set_vector(&mut self, y: &Vector) {
        self.position_m = y[0];
        self.velocity_mps = y[1];
        self.current_upper_a = y[2];
        self.current_lower_a = y[3];
        self.energy_j = y[4];
        self.blowdown_exposure_s = y[5];
    }

    /// Current in the coil of `seat` [A].
    pub fn current(&self, seat: Seat) -> f64 {
        match seat {
            Seat::Upper => self.current_upper_a,
            Seat::Lower => self.current_lower_a,
        }
    }
}

/// What acts on the plant during a step, held constant over it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantInput {
    /// Voltage across the upper coil [V].
    pub voltage_upper_v: f64,
    /// Voltage across the lower coil [V].
    pub voltage_lower_v: f64,
    /// External (gas) force along +z, i.e. towards the closed seat [N]. Cylinder pressure at
    /// exhaust valve opening is positive: it opposes the opening. With a blowdown, the force
    /// at zero exposure.
    pub gas_force_n: f64,
    /// Time constant of a blowdown [s]: the gas force decays as
    /// `gas_force_n exp(-exposure / tau)` with the state's [`ActuatorState::blowdown_exposure_s`]
    /// (a cylinder empties through the open valve, faster the wider it is open). 0: the force
    /// is constant.
    pub blowdown_tau_s: f64,
}

impl PlantInput {
    /// The gas force at blowdown exposure `exposure_s` [N].
    #[inline]
    pub fn gas_force_at(&self, exposure_s: f64) -> f64 {
        if self.blowdown_tau_s > 0.0 {
            self.gas_force_n * (-exposure_s / self.blowdown_tau_s).exp()
        } else {
            self.gas_force_n
        }
    }

    /// The voltage on the coil of `seat`.
    pub fn voltage(&self, seat: Seat) -> f64 {
        match seat {
            Seat::Upper => self.voltage_upper_v,
            Seat::Lower => self.voltage_lower_v,
        }
    }

    /// Sets the voltage on the coil of `seat`.
    pub fn with_voltage(mut self, seat: Seat, volts: f64) -> Self {
        match seat {
            Seat::Upper => self.voltage_upper_v = volts,
            Seat::Lower => self.voltage_lower_v = volts,
        }
        self
    }
}

/// A seat event found inside a step, at its exact instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SeatEvent {
    /// The armature reached `seat`; `impact_velocity_mps` is the speed towards it (>= 0).
    /// `rebound` says whether it bounced off (restitution) rather than coming to rest.
    Touch {
        time_s: f64,
        seat: Seat,
        impact_velocity_mps: f64,
        rebound: bool,
    },
    /// The magnetic force no longer held the armature on `seat`: motion starts.
    /// `holding_current_a` is the current in that seat's coil at this instant.
    Depart {
        time_s: f64,
        seat: Seat,
        holding_current_a: f64,
    },
}

/// The seat events of one [`Actuator::advance`], in time order. Fixed capacity, no allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeatEvents {
    items: [Option<SeatEvent>; SeatEvents::CAPACITY],
    len: usize,
    /// Events beyond the capacity (only possible when one advance spans many bounces).
    pub overflow: u32,
}

impl Default for SeatEvents {
    fn default() -> Self {
        Self {
            items: [None; Self::CAPACITY],
            len: 0,
            overflow: 0,
        }
    }
}

impl SeatEvents {
    pub const CAPACITY: usize = 16;

    fn push(&mut self, e: SeatEvent) {
        if self.len < Self::CAPACITY {
            self.items[self.len] = Some(e);
            self.len += 1;
        } else {
            self.overflow += 1;
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Appends the events of `other` (a later interval).
    pub fn extend(&mut self, other: &SeatEvents) {
        for e in other.iter() {
            self.push(*e);
        }
        self.overflow += other.overflow;
    }

    pub fn iter(&self) -> impl Iterator<Item = &SeatEvent> {
        self.items[..self.len].iter().flatten()
    }
}

/// The part of [`derivatives`] that depends on the state alone, not on the input: the force
/// laws (all the transcendental calls). The first stage of a Dormand-Prince step evaluates the
/// state the previous step ended in (under a new input, usually), so [`Actuator`] keeps these.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateTerms {
    /// Force [N], chi1 [N/A] and chi2 [H] of the upper and the lower coil, in pairs (as the
    /// state equations use them). Seated, only chi2 is evaluated.
    force: [f64; 2],
    chi1: [f64; 2],
    chi2: [f64; 2],
    /// [`friction_direction`] of the velocity (0 when seated).
    friction: f64,
}

impl StateTerms {
    /// The terms at `y` in `contact`.
    #[inline]
    pub fn at(p: &ActuatorParams, contact: Contact, y: &Vector) -> Self {
        let (z, v, iu, il) = (y[0], y[1], y[2], y[3]);
        let mag = &p.magnet;
        let z0 = p.mechanical.half_travel_m;
        let (xu, xl) = (z0 - z, z0 + z);
        match contact {
            Contact::Free => {
                let (fu, chi1u, chi2u) = mag.force_chi1_chi2(xu, iu);
                let (fl, chi1l, chi2l) = mag.force_chi1_chi2(xl, il);
                Self {
                    force: [fu, fl],
                    chi1: [chi1u, chi1l],
                    chi2: [chi2u, chi2l],
                    friction: friction_direction(v),
                }
            }
            // Seated: no motion, so no motional voltage and no force to integrate (the seat
            // force is checked at the step ends by `finish_step`). Most of an engine valve's
            // life is spent here; skipping the force law halves the cost of a held step.
            Contact::Seated(_) => Self {
                force: [0.0; 2],
                chi1: [0.0; 2],
                chi2: [mag.chi2(xu, iu), mag.chi2(xl, il)],
                friction: 0.0,
            },
        }
    }
}

/// Time derivative of the plant state (the paper's eq. 11 with its signs made consistent).
/// In resting contact the armature does not move: only the circuits evolve.
#[inline]
pub fn derivatives(p: &ActuatorParams, contact: Contact, y: &Vector, u: &PlantInput) -> Vector {
    derivatives_with(p, contact, y, u, &StateTerms::at(p, contact, y))
}

/// [`derivatives`] from the state terms at `y` already evaluated.
#[inline]
pub fn derivatives_with(
    p: &ActuatorParams,
    contact: Contact,
    y: &Vector,
    u: &PlantInput,
    t: &StateTerms,
) -> Vector {
    let (z, v, iu, il) = (y[0], y[1], y[2], y[3]);
    let mech = &p.mechanical;
    let mag = &p.magnet;
    let power = u.voltage_upper_v * iu + u.voltage_lower_v * il;
    let (diu, dil) = (mag.resistance_ohm * iu, mag.resistance_ohm * il);
    let ([fu, fl], [chi1u, chi1l], [chi2u, chi2l]) = (t.force, t.chi1, t.chi2);
    let Contact::Free = contact else {
        let diu = (u.voltage_upper_v - diu) / chi2u;
        let dil = (u.voltage_lower_v - dil) / chi2l;
        return [0.0, 0.0, diu, dil, power, lift_fraction(p, z)];
    };
    // dlambda/dt = -chi1 dx/dt + chi2 di/dt, with dx_u/dt = -v and dx_l/dt = +v.
    let diu = (u.voltage_upper_v - diu - chi1u * v) / chi2u;
    let dil = (u.voltage_lower_v - dil + chi1l * v) / chi2l;
    let dv = (fu
        - fl
        - 2.0 * mech.spring_n_per_m * z
        - mech.damping_n_s_per_m * v
        - mech.friction_n * t.friction
        + u.gas_force_at(y[5]))
        / mech.mass_kg;
    [v, dv, diu, dil, power, lift_fraction(p, z)]
}

/// Lift over the full travel at position `z`: 0 on the upper seat, 1 on the lower.
#[inline]
fn lift_fraction(p: &ActuatorParams, z: f64) -> f64 {
    let z0 = p.mechanical.half_travel_m;
    (0.5 * (z0 - z) / z0).clamp(0.0, 1.0)
}

/// Net force pressing the armature onto `seat`, friction not counted [N]. Below -F_f it leaves.
#[inline]
pub fn seat_force(p: &ActuatorParams, seat: Seat, y: &Vector, u: &PlantInput) -> f64 {
    let z0 = p.mechanical.half_travel_m;
    let z = seat.direction() * z0;
    let fu = p.magnet.force(z0 - z, y[2]);
    let fl = p.magnet.force(z0 + z, y[3]);
    seat.direction() * (fu - fl - 2.0 * p.mechanical.spring_n_per_m * z + u.gas_force_at(y[5]))
}

/// The simulated actuator: parameters, state and integration method.
#[derive(Debug, Clone)]
pub struct Actuator {
    pub params: ActuatorParams,
    pub state: ActuatorState,
    pub method: Method,
    /// Step size the adaptive method proposes next.
    adaptive_step_s: f64,
    /// Steps rejected by the adaptive method's error control (diagnostic).
    pub rejected_steps: u64,
    /// Steps taken (accepted), for cost measurements.
    pub accepted_steps: u64,
    /// Of those, seated steps solved exactly ([`Actuator::seated_exact`]).
    pub exact_steps: u64,
    /// Extremes over the accepted steps since the last [`Actuator::take_excursion`].
    excursion: Excursion,
    /// The state terms at the end of the last adaptive step: the first stage of the next one.
    last_terms: Option<KnownTerms>,
}

/// [`StateTerms`] evaluated at a state, with all they depend on (the fields of the plant are
/// public: a changed magnet or travel makes them stale).
#[derive(Debug, Clone, Copy)]
struct KnownTerms {
    y: Vector,
    contact: Contact,
    magnet: MagnetParams,
    half_travel_m: f64,
    terms: StateTerms,
}

impl KnownTerms {
    /// The terms, if they were evaluated at exactly `y` in `contact` with the parameters `p`.
    fn at(&self, p: &ActuatorParams, contact: Contact, y: &Vector) -> Option<StateTerms> {
        let same = |a: f64, b: f64| a.to_bits() == b.to_bits();
        let hit = (0..4).all(|j| same(self.y[j], y[j]))
            && self.contact == contact
            && same(self.half_travel_m, p.mechanical.half_travel_m)
            && self.magnet.same_bits(&p.magnet);
        hit.then_some(self.terms)
    }
}

/// Extremes of the state over the accepted steps of an interval: what a monitor would see
/// sampling at every step, without cutting the integration into short intervals to look.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Excursion {
    /// Largest |current| of either coil [A].
    pub peak_current_a: f64,
    /// Lowest and highest armature position [m], since the last seat touch if one happened in
    /// the interval (so a rebound is measured from the seat it left).
    pub min_position_m: f64,
    pub max_position_m: f64,
}

impl Excursion {
    fn at(state: &ActuatorState) -> Self {
        Self {
            peak_current_a: state.current_upper_a.abs().max(state.current_lower_a.abs()),
            min_position_m: state.position_m,
            max_position_m: state.position_m,
        }
    }
}

impl Actuator {
    pub fn new(params: ActuatorParams, state: ActuatorState, method: Method) -> Self {
        let adaptive_step_s = match method {
            Method::Rk4 { step_s } => step_s,
            Method::DormandPrince { max_step_s, .. } => max_step_s.min(1e-6),
        };
        Self {
            params,
            state,
            method,
            adaptive_step_s,
            rejected_steps: 0,
            accepted_steps: 0,
            exact_steps: 0,
            excursion: Excursion::at(&state),
            last_terms: None,
        }
    }

    /// Advances the plant by `dt` seconds with `input` held constant, locating every seat
    /// touch and departure at its exact instant inside the steps.
    pub fn advance(&mut self, dt: f64, input: &PlantInput) -> SeatEvents {
        let mut events = SeatEvents::default();
        let t_end = self.state.time_s + dt;
        // Steps shorter than this at the end of an interval are merged: avoids 1e-20 s steps.
        let min_step = 1e-13_f64.max(t_end.abs() * 1e-15);
        while t_end - self.state.time_s > min_step {
            let remaining = t_end - self.state.time_s;
            let (h, y1) = match self.method {
                Method::Rk4 { step_s } => {
                    let h = step_s.min(remaining);
                    (h, self.step(h, input))
                }
                Method::DormandPrince {
                    tolerance,
                    max_step_s,
                } => {
                    // A seated armature does not move: only the coil currents evolve, smoothly,
                    // and the seat force is checked at the step end, so the error control alone
                    // sets the step (the cap is for locating events in flight). Where each coil
                    // keeps one inductance over the step, the step is solved exactly instead.
                    match self.state.contact {
                        Contact::Free => {
                            self.adaptive_step(remaining, tolerance, max_step_s, input)
                        }
                        Contact::Seated(_) => match self.seated_exact(remaining, input) {
                            Some(y1) => {
                                self.exact_steps += 1;
                                self.last_terms = None;
                                (remaining, y1)
                            }
                            None => self.adaptive_step(remaining, tolerance, remaining, input),
                        },
                    }
                }
            };
            self.accepted_steps += 1;
            self.finish_step(h, y1, input, &mut events);
        }
        self.state.time_s = t_end;
        events
    }

    /// One step of the configured method from the current state, without committing it (the
    /// seated exact solution where [`Actuator::advance`] would take it).
    fn step(&self, h: f64, u: &PlantInput) -> Vector {
        let p = &self.params;
        let c = self.state.contact;
        let f = |y: &Vector| derivatives(p, c, y, u);
        let y0 = self.state.vector();
        match self.method {
            Method::Rk4 { .. } => rk4_step(&f, &y0, h),
            Method::DormandPrince { .. } => {
                let exact = match c {
                    Contact::Seated(_) => self.seated_exact(h, u),
                    Contact::Free => None,
                };
                exact.unwrap_or_else(|| dopri5_step(&f, &y0, h).0)
            }
        }
    }

    /// The state `h` on, seated, if each coil keeps one inductance all the way: then its
    /// current is the exact first-order response i(t) = i_inf + (i0 - i_inf) e^(-t R / L) to
    /// the held voltage, i_inf = u / R, and the energy drawn its exact integral. That holds
    /// below the saturation onset (chi2 is the linear inductance) and far enough above it that
    /// chi2 is chi2_min to [`SEATED_EXACT_REL_TOL`] (a holding current at the seat: 0.4 A is
    /// 0.29 A past the onset, where the excess term is 1e-61 of chi2_min). The response is
    /// monotone, so both ends in one regime put the whole step in it. `None` where a coil
    /// crosses or nears the onset (a release pulse, a current rising to hold): the adaptive
    /// step takes those. Most of an engine valve's life is held on a seat; one exact step per
    /// sample costs two exponentials instead of a Dormand-Prince step's six evaluations of
    /// both coils' inductances. Only for a seated plant (both callers match on the contact).
    fn seated_exact(&self, h: f64, u: &PlantInput) -> Option<Vector> {
        debug_assert!(matches!(self.state.contact, Contact::Seated(_)));
        let p = &self.params;
        let mag = &p.magnet;
        let z0 = p.mechanical.half_travel_m;
        let y0 = self.state.vector();
        let z = y0[0];
        let coil = |gap: f64, i0: f64, volts: f64| -> Option<(f64, f64)> {
            let r = mag.resistance_ohm;
            let i_inf = volts / r;
            // i(h) and the integral of i over the step, for an inductance l.
            let respond = |l: f64| {
                let tau = l / r;
                let decay = (-h / tau).exp_m1(); // e^(-h/tau) - 1, exact for short steps
                let i1 = i0 + (i0 - i_inf) * decay;
                let charge = i_inf * h - (i0 - i_inf) * tau * decay;
                (i1, charge)
            };
            let lin = mag.chi2_linear(gap);
            let (a0, ix) = (i0.abs(), mag.saturation_current(gap));
            if !mag.saturation {
                return Some(respond(lin));
            }
            if a0 <= ix {
                let (i1, q) = respond(lin);
                return (i1.abs() <= ix).then_some((i1, q));
            }
            let lmin = mag.chi2_min(gap);
            // Past the onset by this much, chi2 is chi2_min to the tolerance.
            let margin = ((lin - lmin) / (SEATED_EXACT_REL_TOL * lmin)).ln() / mag.chi2_decay_per_a;
            let (i1, q) = respond(lmin);
            let deep = |i: f64| i.abs() - ix >= margin;
            (deep(i0) && deep(i1) && i0.signum() == i1.signum()).then_some((i1, q))
        };
        let (iu, qu) = coil(z0 - z, y0[2], u.voltage_upper_v)?;
        let (il, ql) = coil(z0 + z, y0[3], u.voltage_lower_v)?;
        let energy = u.voltage_upper_v * qu + u.voltage_lower_v * ql;
        Some([
            y0[0],
            y0[1],
            iu,
            il,
            y0[4] + energy,
            y0[5] + lift_fraction(p, z) * h,
        ])
    }

    fn adaptive_step(
        &mut self,
        remaining: f64,
        tolerance: f64,
        max_step: f64,
        u: &PlantInput,
    ) -> (f64, Vector) {
        let p = &self.params;
        let c = self.state.contact;
        let f = |y: &Vector| derivatives(p, c, y, u);
        let g = |y: &Vector| {
            let t = StateTerms::at(p, c, y);
            (derivatives_with(p, c, y, u, &t), t)
        };
        let y0 = self.state.vector();
        let t0 = self
            .last_terms
            .and_then(|k| k.at(p, c, &y0))
            .unwrap_or_else(|| StateTerms::at(p, c, &y0));
        let k1 = derivatives_with(p, c, &y0, u, &t0);
        let scale = [p.mechanical.half_travel_m, 1.0, 1.0, 1.0];
        let mut h = self.adaptive_step_s.min(max_step).min(remaining);
        loop {
            let (y5, err, t5) = dopri5_step_from(&g, &y0, &k1, h);
            let mut norm: f64 = 0.0;
            for j in 0..4 {
                let sc = tolerance * (scale[j] + y0[j].abs().max(y5[j].abs()));
                norm = norm.max(err[j].abs() / sc);
            }
            // 0.9 norm^-0.2 reaches the growth cap of 5 below norm = 1.89e-4: below 1.8e-4 the
            // power is not needed to know the result (the same factor, bit for bit).
            let factor = if norm < 1.8e-4 {
                5.0
            } else {
                (0.9 * norm.powf(-0.2)).clamp(0.2, 5.0)
            };
            if norm <= 1.0 {
                // Only grow the proposal when this step was not cut short by the interval end.
                if h < remaining || factor < 1.0 {
                    self.adaptive_step_s = (h * factor).min(max_step);
                }
                self.last_terms = Some(KnownTerms {
                    y: y5,
                    contact: c,
                    magnet: p.magnet,
                    half_travel_m: p.mechanical.half_travel_m,
                    terms: t5,
                });
                return (h, y5);
            }
            if h <= MIN_ADAPTIVE_STEP_S {
                // The error does not fall with the step: the state sits on a discontinuity of
                // the right-hand side (the saturation onset i_x of chi2, held there by a current
                // loop). Error control cannot pass it; cross with one fixed RK4 step, whose
                // error is bounded by the jump, instead of crawling at the floor.
                let h = FALLBACK_STEP_S.min(remaining);
                self.adaptive_step_s = FALLBACK_STEP_S.min(max_step);
                return (h, rk4_step(&f, &y0, h));
            }
            self.rejected_steps += 1;
            h *= factor;
        }
    }

    /// Commits a step of length `h` ending in `y1`, or the part of it up to a seat event.
    fn finish_step(&mut self, h: f64, y1: Vector, u: &PlantInput, events: &mut SeatEvents) {
        let z0 = self.params.mechanical.half_travel_m;
        let t0 = self.state.time_s;
        match self.state.contact {
            Contact::Free => {
                // Strictly beyond the seat: an armature that has just left it and has not yet
                // moved by one rounding unit is not touching it again (otherwise a departure
                // and a zero-speed touch at the same instant repeat without end).
                let crossed = if y1[0] > z0 {
                    Some(Seat::Upper)
                } else if y1[0] < -z0 {
                    Some(Seat::Lower)
                } else {
                    None
                };
                let Some(seat) = crossed else {
                    self.commit(t0 + h, &y1);
                    return;
                };
                let d = seat.direction();
                let g0 = d * self.state.position_m - z0;
                let (theta, y) = if g0 >= 0.0 {
                    (0.0, self.state.vector())
                } else {
                    locate_root(
                        |th| {
                            let y = self.step(th, u);
                            (d * y[0] - z0, y)
                        },
                        h,
                        g0,
                        (d * y1[0] - z0, y1),
                        EVENT_TIME_TOLERANCE_S,
                    )
                };
                let mut y = y;
                let impact = (d * y[1]).max(0.0);
                y[0] = d * z0;
                let rebound_speed = self.params.mechanical.restitution * impact;
                let rebound = rebound_speed >= REST_VELOCITY_MPS;
                self.commit(t0 + theta, &y);
                self.excursion.min_position_m = y[0];
                self.excursion.max_position_m = y[0];
                events.push(SeatEvent::Touch {
                    time_s: t0 + theta,
                    seat,
                    impact_velocity_mps: impact,
                    rebound,
                });
                if rebound {
                    self.state.velocity_mps = -d * rebound_speed;
                } else {
                    self.state.velocity_mps = 0.0;
                    self.state.contact = Contact::Seated(seat);
                }
            }
            Contact::Seated(seat) => {
                let p = &self.params;
                let ff = p.mechanical.friction_n;
                let hold = |y: &Vector| seat_force(p, seat, y, u) + ff;
                let g1 = hold(&y1);
                if g1 >= 0.0 {
                    self.commit(t0 + h, &y1);
                    return;
                }
                let y0 = self.state.vector();
                let g0 = hold(&y0);
                // Root of -hold: negative while held, >= 0 once released.
                let (theta, y) = if g0 < 0.0 {
                    (0.0, y0)
                } else {
                    locate_root(
                        |th| {
                            let y = self.step(th, u);
                            (-hold(&y), y)
                        },
                        h,
                        -g0,
                        (-g1, y1),
                        EVENT_TIME_TOLERANCE_S,
                    )
                };
                self.commit(t0 + theta, &y);
                self.state.contact = Contact::Free;
                events.push(SeatEvent::Depart {
                    time_s: t0 + theta,
                    seat,
                    holding_current_a: self.state.current(seat),
                });
            }
        }
    }

    fn commit(&mut self, t: f64, y: &Vector) {
        self.state.set_vector(y);
        self.state.time_s = t;
        let e = &mut self.excursion;
        e.peak_current_a = e.peak_current_a.max(y[2].abs()).max(y[3].abs());
        e.min_position_m = e.min_position_m.min(y[0]);
        e.max_position_m = e.max_position_m.max(y[0]);
    }

    /// The extremes since the last call (or since the plant was made), restarting them from
    /// the state now.
    pub fn take_excursion(&mut self) -> Excursion {
        std::mem::replace(&mut self.excursion, Excursion::at(&self.state))
    }

    /// Mechanical energy: kinetic plus the two springs' potential relative to mid travel [J].
    pub fn mechanical_energy_j(&self) -> f64 {
        let m = &self.params.mechanical;
        let s = &self.state;
        0.5 * m.mass_kg * s.velocity_mps * s.velocity_mps
            + m.spring_n_per_m * s.position_m * s.position_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reusing the state terms of the last step changes no bit: a release, flight and catch in
    /// short intervals with a new input each, against a plant that evaluates every first stage
    /// afresh; a magnet changed between intervals is not served stale terms.
    #[test]
    fn known_terms_change_no_bit() {
        const HITS: usize = 243;
        const EXACT: u64 = 156;
        let p = ActuatorParams::default();
        let method = Method::DormandPrince {
            tolerance: 1e-9,
            max_step_s: 50e-6,
        };
        let start = ActuatorState::held(&p, Seat::Upper, 1.0);
        let (mut reused, mut fresh) = (
            Actuator::new(p, start, method),
            Actuator::new(p, start, method),
        );
        let mut hits = 0;
        for k in 0..400 {
            let t = k as f64 * 25e-6;
            let u = PlantInput {
                voltage_upper_v: if t < 0.3e-3 { -180.0 } else { 0.0 },
                voltage_lower_v: if t > 1.5e-3 {
                    180.0 * (1.0 - t / 10e-3)
                } else {
                    0.0
                },
                gas_force_n: 0.0,
                blowdown_tau_s: 0.0,
            };
            if k == 200 {
                reused.params.magnet.k7_a_per_m *= 1.01;
                fresh.params.magnet.k7_a_per_m *= 1.01;
            }
            let y0 = reused.state.vector();
            let known = reused.last_terms;
            let hit = known.and_then(|t| t.at(&reused.params, reused.state.contact, &y0));
            // Nothing to reuse at the start and after the magnet changed.
            assert!(!(hit.is_some() && (k == 0 || k == 200)), "reuse at {k}");
            hits += usize::from(hit.is_some());
            fresh.last_terms = None;
            let (a, b) = (reused.advance(25e-6, &u), fresh.advance(25e-6, &u));
            assert_eq!(a, b, "events at {t}");
            assert_eq!(
                format!("{:?}", reused.state),
                format!("{:?}", fresh.state),
                "at {t}"
            );
            assert_eq!(
                reused.state.vector().map(f64::to_bits),
                fresh.state.vector().map(f64::to_bits)
            );
        }
        // Held at 1 A, deep in saturation, the first intervals of the release pulse are solved
        // exactly (an exact step leaves no terms); the pulse crossing the onset, the flight and
        // the landing are not, except once the armature rests on the lower seat again.
        assert_eq!((hits, reused.exact_steps), (HITS, EXACT));
        // It flew: released from the upper seat, it ends bouncing on the lower one.
        assert!(reused.state.position_m < -0.99 * p.mechanical.half_travel_m);
    }

    #[test]
    fn friction_direction_is_tanh_bit_for_bit() {
        // Across the shortcut's edges and far beyond, both signs.
        for k in 0..=200_000 {
            let v = (k as f64 - 100_000.0) * 1e-6 * 0.4; // -40..40 mm/s in 0.4 um/s steps
            let tanh = (v / FRICTION_SMOOTHING_MPS).tanh();
            assert_eq!(friction_direction(v).to_bits(), tanh.to_bits(), "v = {v}");
        }
        for v in [0.021_999_9, 0.022, 0.022_000_1, 1.0, 3.0, -0.022, -5.0] {
            let tanh = (v / FRICTION_SMOOTHING_MPS).tanh();
            assert_eq!(friction_direction(v).to_bits(), tanh.to_bits(), "v = {v}");
        }
    }
}
