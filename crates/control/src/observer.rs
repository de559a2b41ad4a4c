//! Nonlinear observer: a copy of the actuator model, driven by the applied coil voltages and
//! corrected linearly by the position error (the paper's "virtual sensing" of velocity and
//! current from a position sensor alone).
//!
//! The model runs in flux coordinates: the states are position, velocity and the flux linkage
//! of each coil, d lambda/dt = V - r i, with the current an algebraic function i(lambda, x).
//! In current coordinates the motional EMF chi1 dx/dt enters the current equation directly, and
//! near the seat chi1 is so large that the noise of the velocity estimate becomes hundreds of
//! volts of spurious EMF; the flux integrates only the known voltage. The fluxes are weakly
//! observable from position (their force is small far from the seats), so only position and
//! velocity are corrected.

use camless_physics::actuator::friction_direction;
use camless_physics::identify::{blocked_current, blocked_flux_linkage};
use camless_physics::{ActuatorParams, MagnetParams, Seat};
use serde::Serialize;

/// Correction gains by pole placement. The observer also estimates a constant disturbance
/// acceleration (gas force, and what the model gets wrong: a mass 5 % off already biases a
/// plain two-state observer's velocity by about 0.15 m/s near the seat); the sampled error
/// dynamics have a triple pole at exp(-w dt) ([`ObserverGains::per_sample`]), the sampled
/// (s + w)^3 = 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObserverGains {
    /// Bandwidth w of the error dynamics [rad/s].
    pub bandwidth_rad_s: f64,
    /// Rate at which the measured coil current pulls the flux estimate [1/s]; 0 is the paper's
    /// observer from position alone. With a current sensor (every driver has one: the holding
    /// loop needs it) the fluxes become directly observable, and an error of the model's
    /// resistance or magnetic constants no longer drifts the force estimate.
    pub current_correction_per_s: f64,
    /// Near a pole face, the catching coil's current read as a second position sensor
    /// ([`SelfSensing`]); `None` is the paper's observer (and the default).
    pub self_sensing: Option<SelfSensing>,
}

/// Self-sensing: near a pole face the coil's current says where the armature is better than the
/// position sensor does. At a known flux (the observer integrates the applied voltage) the
/// current grows with the air gap, i = lambda / (k1 / (k2 + x) - k3) below the saturation onset: at
/// the plan's flux by 1.8 mA per micrometre at 0.5 mm and 5-7 over the last 0.1 mm, so the
/// current sensor's 10 mA of noise are 5.5 um of position at 0.5 mm and 1.4-2.0 um over the last
/// 0.1 mm, against the position sensor's 5 um (`lq_study --poles`, docs/control.md).
/// Near the seat that noise matters most: in flux coordinates the catching dynamics are
/// unstable there (the magnet at the saturation onset pulls harder the smaller the gap), and
/// the feedback that holds them turns the velocity estimate's noise into catching voltage.
///
/// The gap read from the current is fused with the measured position, each weighted by the
/// inverse of its noise variance, and the fused position corrects the observer instead. While a
/// coil's current is read as position it no longer corrects that coil's flux (one measurement
/// cannot correct both). A plant whose k1 is off the model's scales k2 + x as read from the
/// current; that scale is fitted within the flight against the position sensor while the gap
/// lies between `gap_m` and `scale_band_m`, and applied inside `gap_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SelfSensing {
    /// The current is read as position closer to the pole face than this [m].
    pub gap_m: f64,
    /// Farther than `gap_m` and closer than this, the scale of the gap read from the current is
    /// fitted against the position sensor [m].
    pub scale_band_m: f64,
    /// The position sensor's noise the fusion assumes [m rms].
    pub position_noise_m: f64,
    /// The current sensor's noise the fusion assumes [A rms].
    pub current_noise_a: f64,
}

impl Default for SelfSensing {
    /// The paper scenario's sensors (5 um, 10 mA rms), read inside 0.5 mm (the near stage),
    /// the scale fitted from 2.5 mm.
    fn default() -> Self {
        Self {
            gap_m: 0.5e-3,
            scale_band_m: 2.5e-3,
            position_noise_m: 5e-6,
            current_noise_a: 0.01,
        }
    }
}

/// Below this measured current a coil says too little about its gap to be read as position [A].
const SELF_SENSING_MIN_CURRENT_A: f64 = 0.1;
/// Step of the numerical derivative of the current over the gap [m].
const SELF_SENSING_GAP_STEP_M: f64 = 0.5e-6;

impl ObserverGains {
    /// The correction gains per sample of `dt` [1, 1/s, 1/s^2] that put the three poles of the
    /// sampled error dynamics (position, velocity, disturbance; predict, then correct) exactly
    /// at q = exp(-w dt): l1 = 1 - q^3, l2 = (3 a^2 - 1.5 a^3) / dt, l3 = a^3 / dt^2 with
    /// a = 1 - q (Ackermann's formula for the sampled triple integrator). For w dt << 1 these
    /// are the continuous gains 3 w, 3 w^2, w^3 times dt; at the bandwidths where the estimate
    /// is good enough to land softly (w dt of a few tenths) those would misplace the poles.
    pub fn per_sample(&self, dt: f64) -> [f64; 3] {
        let q = (-self.bandwidth_rad_s * dt).exp();
        let a = 1.0 - q;
        [
            1.0 - q * q * q,
            (3.0 * a * a - 1.5 * a * a * a) / dt,
            a * a * a / (dt * dt),
        ]
    }
}

impl Default for ObserverGains {
    /// 6000 rad/s (poles at 0.74 per sample at 20 kHz): an estimate that lags the deceleration
    /// near the seat lands harder, one that follows the 5 um of position noise too closely
    /// brakes late transitions further. Measured over the paper scenario and the engine
    /// (docs/control.md): 6000 lands softer than 2500 with the same robustness grid, 8000 and
    /// up makes engine valves fail.
    fn default() -> Self {
        Self {
            bandwidth_rad_s: 6000.0,
            current_correction_per_s: 2000.0,
            self_sensing: None,
        }
    }
}

/// The observer's state, in the lab frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ObservedState {
    pub position_m: f64,
    pub velocity_mps: f64,
    pub flux_upper_wb: f64,
    pub flux_lower_wb: f64,
    pub current_upper_a: f64,
    pub current_lower_a: f64,
    /// Estimated disturbance acceleration along +z [m/s^2] (gas force / mass, model error).
    pub disturbance_mps2: f64,
}

impl ObservedState {
    pub fn flux(&self, seat: Seat) -> f64 {
        match seat {
            Seat::Upper => self.flux_upper_wb,
            Seat::Lower => self.flux_lower_wb,
        }
    }

    pub fn current(&self, seat: Seat) -> f64 {
        match seat {
            Seat::Upper => self.current_upper_a,
            Seat::Lower => self.current_lower_a,
        }
    }
}

/// Current of a coil with flux linkage `flux` at `gap` (the model's lambda(x, i) inverted).
#[inline]
pub fn current_of_flux(mag: &MagnetParams, gap: f64, flux: f64) -> f64 {
    blocked_current(mag, gap.max(0.0), flux).unwrap_or(0.0)
}

/// Flux linkage of a coil carrying `current` at `gap`.
#[inline]
pub fn flux_of_current(mag: &MagnetParams, gap: f64, current: f64) -> f64 {
    blocked_flux_linkage(mag, gap.max(0.0), current)
}

/// Time derivative in flux coordinates [z, v, lambda_u, lambda_l] with voltages (vu, vl).
#[inline]
pub fn flux_derivatives(
    p: &ActuatorParams,
    y: &[f64; 4],
    vu: f64,
    vl: f64,
) -> ([f64; 4], f64, f64) {
    let z0 = p.mechanical.half_travel_m;
    let iu = current_of_flux(&p.magnet, z0 - y[0], y[2]);
    let il = current_of_flux(&p.magnet, z0 + y[0], y[3]);
    (flux_derivatives_at(p, y, iu, il, vu, vl), iu, il)
}

/// [`flux_derivatives`] with the coil currents at `y` already known.
#[inline]
fn flux_derivatives_at(
    p: &ActuatorParams,
    y: &[f64; 4],
    iu: f64,
    il: f64,
    vu: f64,
    vl: f64,
) -> [f64; 4] {
    let mech = &p.mechanical;
    let mag = &p.magnet;
    let z0 = mech.half_travel_m;
    let (xu, xl) = (z0 - y[0], z0 + y[0]);
    let f = mag.force(xu, iu)
        - mag.force(xl, il)
        - 2.0 * mech.spring_n_per_m * y[0]
        - mech.damping_n_s_per_m * y[1]
        - mech.friction_n * friction_direction(y[1]);
    let r = mag.resistance_ohm;
    [y[1], f / mech.mass_kg, vu - r * iu, vl - r * il]
}

/// RK4 substeps per controller sample of the observer's model: 25 us at 20 kHz. In flux
/// coordinates the model is slow (the springs' 1080 rad/s, the coil's R / chi2 at most
/// 100 1/s), so its own integration error stays far below what the sensor resolves: over a
/// release and 4.2 ms of flight without corrections, 0.06 um and 0.1 mm/s against 50 substeps
/// (1 substep: 0.7 um, under the 1 um quantum but not far; the unit test
/// `the_observer_s_substeps_integrate_its_model_far_below_the_sensor_s_quantum`). In a trial
/// with this constant changed (commit e89354a), 1, 2 and 5 gave the same closed-loop figures
/// to the digits reported (200 runs of the paper scenario, the engine at 1500 rpm seeds 1-2,
/// the robustness grid), and an LQ tick takes half the time it took with 5 (BENCHMARKS.md).
pub const OBSERVER_SUBSTEPS: u32 = 2;

/// The observer: the model's state, advanced each sample and corrected.
#[derive(Debug, Clone)]
pub struct Observer {
    model: ActuatorParams,
    pub gains: ObserverGains,
    y: [f64; 4],
    /// Disturbance acceleration estimate [m/s^2].
    disturbance: f64,
    state: ObservedState,
    /// Integration substeps per sample (RK4).
    substeps: u32,
    /// [`ObserverGains::per_sample`] with the sample period and bandwidth they were computed
    /// for (both fixed in a controller; the exponential is not worth a call every sample).
    per_sample: (f64, f64, [f64; 3]),
    /// Self-sensing's scale fit per coil (upper, lower): sums of (k2 + measured gap) times
    /// (k2 + gap read from the current), and of the latter squared.
    scale_sums: [[f64; 2]; 2],
}

impl Observer {
    /// An observer of `model`, resting on `seat` with no current.
    pub fn new(model: ActuatorParams, gains: ObserverGains, seat: Seat) -> Self {
        let mut o = Self {
            model,
            gains,
            y: [0.0; 4],
            disturbance: 0.0,
            state: ObservedState::default(),
            substeps: OBSERVER_SUBSTEPS,
            per_sample: (0.0, 0.0, [0.0; 3]),
            scale_sums: [[0.0; 2]; 2],
        };
        o.reset(seat, 0.0, 0.0);
        o
    }

    /// Restarts resting on `seat` with the measured currents of both coils.
    pub fn reset(&mut self, seat: Seat, current_upper: f64, current_lower: f64) {
        let z0 = self.model.mechanical.half_travel_m;
        let z = seat.direction() * z0;
        let mag = &self.model.magnet;
        self.y = [
            z,
            0.0,
            flux_of_current(mag, z0 - z, current_upper),
            flux_of_current(mag, z0 + z, current_lower),
        ];
        self.disturbance = 0.0;
        self.scale_sums = [[0.0; 2]; 2];
        self.refresh();
    }

    /// Restarts free at `position_m` with `velocity_mps`, both coils without flux.
    pub fn reset_at(&mut self, position_m: f64, velocity_mps: f64) {
        self.y = [position_m, velocity_mps, 0.0, 0.0];
        self.disturbance = 0.0;
        self.scale_sums = [[0.0; 2]; 2];
        self.refresh();
    }

    /// Sets the spring stiffness the observer's model uses [N/m] (the controller adapts it to
    /// the pace it measures in flight).
    pub fn set_spring(&mut self, spring_n_per_m: f64) {
        self.model.mechanical.spring_n_per_m = spring_n_per_m;
    }

    /// The estimate.
    pub fn state(&self) -> &ObservedState {
        &self.state
    }

    fn refresh(&mut self) {
        let z0 = self.model.mechanical.half_travel_m;
        let mag = &self.model.magnet;
        self.state = ObservedState {
            position_m: self.y[0],
            velocity_mps: self.y[1],
            flux_upper_wb: self.y[2],
            flux_lower_wb: self.y[3],
            current_upper_a: current_of_flux(mag, z0 - self.y[0], self.y[2]),
            current_lower_a: current_of_flux(mag, z0 + self.y[0], self.y[3]),
            disturbance_mps2: self.disturbance,
        };
    }

    /// One sample: predict over `dt` with the voltages applied during it, then correct with the
    /// position measured at its end. The seats bound the estimate: an armature pressed onto a
    /// seat rests there.
    #[inline]
    pub fn update(
        &mut self,
        voltage_upper: f64,
        voltage_lower: f64,
        measured_position: f64,
        measured_currents: Option<(f64, f64)>,
        dt: f64,
    ) {
        let p = self.model;
        let z0 = p.mechanical.half_travel_m;
        let h = dt / self.substeps as f64;
        let dist = self.disturbance;
        let with_dist = |mut dy: [f64; 4]| {
            dy[1] += dist;
            dy
        };
        let f = |y: &[f64; 4]| with_dist(flux_derivatives(&p, y, voltage_upper, voltage_lower).0);
        // `refresh` left the currents at `self.y` in the estimate: the first stage of the first
        // substep need not invert the fluxes again (the model's magnet never changes).
        let mut known = Some((self.state.current_upper_a, self.state.current_lower_a));
        for _ in 0..self.substeps {
            let y = self.y;
            let k1 = match known.take() {
                Some((iu, il)) => with_dist(flux_derivatives_at(
                    &p,
                    &y,
                    iu,
                    il,
                    voltage_upper,
                    voltage_lower,
                )),
                None => f(&y),
            };
            let y2 = add(&y, &k1, 0.5 * h);
            let k2 = f(&y2);
            let y3 = add(&y, &k2, 0.5 * h);
            let k3 = f(&y3);
            let y4 = add(&y, &k3, h);
            let k4 = f(&y4);
            for j in 0..4 {
                self.y[j] = y[j] + h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
            }
            self.bound(z0);
        }
        let (position, read) = match (self.gains.self_sensing, measured_currents) {
            (Some(sensing), Some(currents)) => {
                self.self_sensed_position(&sensing, measured_position, currents)
            }
            _ => (measured_position, [false; 2]),
        };
        let e = position - self.y[0];
        // While resting on a seat the model is right by construction (the seat holds it).
        let resting = self.y[0].abs() >= z0 && e.abs() < 20e-6;
        if !resting {
            let w = self.gains.bandwidth_rad_s;
            let (dt0, w0, _) = self.per_sample;
            if dt0.to_bits() != dt.to_bits() || w0.to_bits() != w.to_bits() {
                self.per_sample = (dt, w, self.gains.per_sample(dt));
            }
            let [l1, l2, l3] = self.per_sample.2;
            self.y[0] += l1 * e;
            self.y[1] += l2 * e;
            self.disturbance += l3 * e;
        }
        if let Some((iu, il)) = measured_currents {
            // Flux correction from the current error: d lambda = chi2 d i, with chi2 the
            // incremental inductance at the estimate (a fraction per sample, so noise averages).
            let k = (self.gains.current_correction_per_s * dt).min(1.0);
            if k > 0.0 {
                let mag = &self.model.magnet;
                let (xu, xl) = (z0 - self.y[0], z0 + self.y[0]);
                if !read[0] {
                    self.y[2] += k * (flux_of_current(mag, xu, iu.max(0.0)) - self.y[2]);
                }
                if !read[1] {
                    self.y[3] += k * (flux_of_current(mag, xl, il.max(0.0)) - self.y[3]);
                }
            }
        }
        self.bound(z0);
        self.refresh();
    }

    /// The measured position fused with the positions the coils' currents give at the
    /// predicted fluxes ([`SelfSensing`]), and which coils were read.
    fn self_sensed_position(
        &mut self,
        sensing: &SelfSensing,
        measured_position: f64,
        (current_upper, current_lower): (f64, f64),
    ) -> (f64, [bool; 2]) {
        let mag = &self.model.magnet;
        let z0 = self.model.mechanical.half_travel_m;
        let k2 = mag.k2_m;
        let weight_sensor = 1.0 / (sensing.position_noise_m * sensing.position_noise_m);
        let (mut sum, mut weights) = (weight_sensor * measured_position, weight_sensor);
        let mut read = [false; 2];
        let coils = [
            (self.y[0], self.y[2], current_upper, 1.0),
            (-self.y[0], self.y[3], current_lower, -1.0),
        ];
        for (k, (s, flux, measured_current, d)) in coils.into_iter().enumerate() {
            let gap = z0 - s;
            // Above the saturation onset the plant's current follows the paper's law, not a
            // flux linkage of the gap: read only below it.
            if gap >= sensing.scale_band_m
                || flux <= 0.0
                || measured_current < SELF_SENSING_MIN_CURRENT_A
                || measured_current >= mag.saturation_current(gap.max(0.0))
            {
                continue;
            }
            let h = SELF_SENSING_GAP_STEP_M;
            let g = gap.max(h);
            let slope =
                (current_of_flux(mag, g + h, flux) - current_of_flux(mag, g - h, flux)) / (2.0 * h);
            if slope <= 0.0 {
                continue;
            }
            let read_gap = g + (measured_current - current_of_flux(mag, g, flux)) / slope;
            let sums = &mut self.scale_sums[k];
            if gap >= sensing.gap_m {
                let measured_gap = z0 - d * measured_position;
                sums[0] += (k2 + measured_gap) * (k2 + read_gap);
                sums[1] += (k2 + read_gap) * (k2 + read_gap);
                continue;
            }
            let scale = if sums[1] > 0.0 {
                sums[0] / sums[1]
            } else {
                1.0
            };
            let sensed_gap = scale * (k2 + read_gap) - k2;
            let noise = sensing.current_noise_a / slope;
            let w = 1.0 / (noise * noise);
            sum += w * d * (z0 - sensed_gap);
            weights += w;
            read[k] = true;
        }
        (sum / weights, read)
    }

    fn bound(&mut self, z0: f64) {
        if self.y[0] >= z0 {
            self.y[0] = z0;
            self.y[1] = self.y[1].min(0.0);
        } else if self.y[0] <= -z0 {
            self.y[0] = -z0;
            self.y[1] = self.y[1].max(0.0);
        }
    }
}

#[inline]
fn add(y: &[f64; 4], k: &[f64; 4], h: f64) -> [f64; 4] {
    [
        y[0] + h * k[0],
        y[1] + h * k[1],
        y[2] + h * k[2],
        y[3] + h * k[3],
    ]
}

#[cfg(test)]
mod tests {
    use super::{Observer, ObserverGains, OBSERVER_SUBSTEPS};
    use camless_physics::{ActuatorParams, Seat};
    use nalgebra::{Matrix3, RowVector3, Vector3};

    /// The model integrated without corrections (bandwidth and current pull 0) over a release
    /// and a catching voltage, 84 samples at 20 kHz: the largest position and velocity
    /// differences from 50 substeps per sample.
    fn uncorrected_error(substeps: u32) -> (f64, f64) {
        let gains = ObserverGains {
            bandwidth_rad_s: 1e-9,
            current_correction_per_s: 0.0,
            self_sensing: None,
        };
        let flight = |n: u32| {
            let mut o = Observer::new(ActuatorParams::default(), gains, Seat::Upper);
            o.reset(Seat::Upper, 0.4, 0.0);
            o.substeps = n;
            let dt = 50e-6;
            (0..84)
                .map(|k| {
                    let t = k as f64 * dt;
                    let upper = if t < 0.3e-3 { -180.0 } else { 0.0 };
                    let lower = if t > 1.2e-3 {
                        180.0 * (1.0 - t / 12e-3)
                    } else {
                        0.0
                    };
                    let at = o.state().position_m;
                    o.update(upper, lower, at, None, dt);
                    (o.state().position_m, o.state().velocity_mps)
                })
                .collect::<Vec<_>>()
        };
        let (fine, coarse) = (flight(50), flight(substeps));
        coarse
            .iter()
            .zip(&fine)
            .fold((0.0, 0.0), |(dz, dv), (a, b)| {
                (
                    f64::max(dz, (a.0 - b.0).abs()),
                    f64::max(dv, (a.1 - b.1).abs()),
                )
            })
    }

    /// [`OBSERVER_SUBSTEPS`]' figures: 2 substeps keep the model's own error far below the
    /// 1 um quantum of the position sensor (0.06 um, 0.1 mm/s); 1 comes close to it (0.7 um).
    #[test]
    fn the_observer_s_substeps_integrate_its_model_far_below_the_sensor_s_quantum() {
        let (dz, dv) = uncorrected_error(OBSERVER_SUBSTEPS);
        assert!(
            dz < 0.1e-6 && dv < 0.2e-3,
            "{OBSERVER_SUBSTEPS} substeps: {dz} m, {dv} m/s"
        );
        let (dz1, _) = uncorrected_error(1);
        assert!(dz1 > 0.5e-6, "1 substep: {dz1} m");
    }

    /// The sampled error dynamics (I - L C) A of position, velocity and disturbance have their
    /// three poles at exp(-w dt): trace, sum of principal 2x2 minors and determinant are those
    /// of (z - q)^3.
    #[test]
    fn per_sample_gains_place_a_triple_pole_at_exp_minus_w_dt() {
        let dt = 50e-6;
        for w in [1_000.0, 6_000.0, 15_000.0] {
            let g = ObserverGains {
                bandwidth_rad_s: w,
                current_correction_per_s: 0.0,
                self_sensing: None,
            };
            let [l1, l2, l3] = g.per_sample(dt);
            let a = Matrix3::new(1.0, dt, 0.5 * dt * dt, 0.0, 1.0, dt, 0.0, 0.0, 1.0);
            let l = Vector3::new(l1, l2, l3);
            let c = RowVector3::new(1.0, 0.0, 0.0);
            let m = (Matrix3::identity() - l * c) * a;
            let minors = (0..3)
                .map(|k| {
                    let (i, j) = ((k + 1) % 3, (k + 2) % 3);
                    m[(i, i)] * m[(j, j)] - m[(i, j)] * m[(j, i)]
                })
                .sum::<f64>();
            let q = (-w * dt).exp();
            assert!(
                (m.trace() - 3.0 * q).abs() < 1e-9,
                "w {w}: trace {}",
                m.trace()
            );
            assert!(
                (minors - 3.0 * q * q).abs() < 1e-9,
                "w {w}: minors {minors}"
            );
            assert!((m.determinant() - q * q * q).abs() < 1e-9, "w {w}");
        }
    }

    /// For w dt << 1 the gains are the continuous ones, 3 w, 3 w^2 and w^3, times dt.
    #[test]
    fn per_sample_gains_tend_to_the_continuous_ones() {
        let (w, dt) = (100.0, 1e-6);
        let g = ObserverGains {
            bandwidth_rad_s: w,
            current_correction_per_s: 0.0,
            self_sensing: None,
        };
        let [l1, l2, l3] = g.per_sample(dt);
        for (got, want) in [
            (l1, 3.0 * w * dt),
            (l2, 3.0 * w * w * dt),
            (l3, w * w * w * dt),
        ] {
            assert!((got / want - 1.0).abs() < 1e-3, "{got} against {want}");
        }
    }
}
