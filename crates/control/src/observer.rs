//! Nonlinear observer: a copy of the actuator model, driven by the applied coil voltages and
//! corrected linearly by the position error (the paper's "virtual sensing" of velocity and
//! current from a position sensor alone).
//!
//! The currents are weakly observable from position (their effect on the motion is small far
//! from the seats), so they are not corrected: they follow from the model driven by the known
//! voltages, started from the measured holding current at the release command.

use camless_physics::{Actuator, ActuatorParams, ActuatorState, Contact, Method, PlantInput};
use serde::Serialize;

/// Correction gains from the pole placement of the position-velocity error dynamics:
/// e'' + 2 zeta w e' + w^2 e = 0, i.e. l1 = 2 zeta w, l2 = w^2.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObserverGains {
    /// Bandwidth w of the error dynamics [rad/s].
    pub bandwidth_rad_s: f64,
    pub damping: f64,
}

impl Default for ObserverGains {
    /// 3000 rad/s, critically damped: fast against the 3 ms flight, slow enough that 5 um of
    /// position noise costs about 0.01 m/s of velocity estimate at 20 kHz.
    fn default() -> Self {
        Self {
            bandwidth_rad_s: 3000.0,
            damping: 1.0,
        }
    }
}

/// The observer: the model's state, advanced each sample and corrected.
#[derive(Debug, Clone)]
pub struct Observer {
    plant: Actuator,
    pub gains: ObserverGains,
    substeps: u32,
}

impl Observer {
    /// An observer of `model` starting from `state`.
    pub fn new(model: ActuatorParams, gains: ObserverGains, state: ActuatorState) -> Self {
        Self {
            plant: Actuator::new(
                model,
                state,
                Method::DormandPrince {
                    tolerance: 1e-6,
                    max_step_s: 50e-6,
                },
            ),
            gains,
            substeps: 1,
        }
    }

    /// Restarts from a known state (a seated armature with a measured current).
    pub fn reset(&mut self, state: ActuatorState) {
        self.plant.state = state;
    }

    /// The estimate.
    pub fn state(&self) -> &ActuatorState {
        &self.plant.state
    }

    /// One sample: predict over `dt` with the voltages applied during it, then correct with the
    /// position measured at its end.
    #[inline]
    pub fn update(&mut self, applied: &PlantInput, measured_position: f64, dt: f64) {
        for _ in 0..self.substeps {
            self.plant.advance(dt / self.substeps as f64, applied);
        }
        let z0 = self.plant.params.mechanical.half_travel_m;
        let s = &mut self.plant.state;
        let e = measured_position - s.position_m;
        let w = self.gains.bandwidth_rad_s;
        let l1 = 2.0 * self.gains.damping * w;
        let l2 = w * w;
        if let Contact::Seated(seat) = s.contact {
            // The model rests; the sensor says the armature has clearly left: follow it.
            if (seat.direction() * e) < -60e-6 {
                s.contact = Contact::Free;
            } else {
                return;
            }
        }
        s.position_m = (s.position_m + l1 * dt * e).clamp(-z0, z0);
        s.velocity_mps += l2 * dt * e;
    }
}
