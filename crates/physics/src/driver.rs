//! Coil voltage drivers: an averaged model and a switching PWM model with ±supply rails.

use crate::actuator::{Actuator, PlantInput, SeatEvents};
use crate::params::DriverParams;

/// How the commanded coil voltage reaches the coil.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriveMode {
    /// The coil sees the commanded voltage, clipped to the rails (the PWM average).
    #[default]
    Averaged,
    /// Edge-aligned PWM: each period starts at ±supply for duty = |command| / supply of the
    /// period, then 0 V (freewheeling); the polarity follows the command's sign.
    Pwm,
}

/// A pair of coil drivers (upper and lower) fed from one supply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoilDriver {
    pub params: DriverParams,
    pub mode: DriveMode,
}

impl CoilDriver {
    pub fn new(params: DriverParams, mode: DriveMode) -> Self {
        Self { params, mode }
    }

    /// Clips a commanded voltage to the rails.
    #[inline]
    pub fn clip(&self, volts: f64) -> f64 {
        volts.clamp(-self.params.supply_v, self.params.supply_v)
    }

    /// The instantaneous coil voltage the PWM stage outputs at time `t` for `command`.
    #[inline]
    pub fn pwm_output(&self, t: f64, command: f64) -> f64 {
        let period = 1.0 / self.params.pwm_hz;
        let phase = t.rem_euclid(period);
        let command = self.clip(command);
        let on = command.abs() / self.params.supply_v * period;
        if phase < on {
            command.signum() * self.params.supply_v
        } else {
            0.0
        }
    }

    /// Drives `plant` for `dt` with the commanded average voltages in `command` (gas force is
    /// passed through). In PWM mode the interval is split at every switching edge, so each
    /// sub-interval sees a constant rail voltage and the integrator never straddles an edge.
    pub fn drive(&self, plant: &mut Actuator, dt: f64, command: &PlantInput) -> SeatEvents {
        let mut u = *command;
        u.voltage_upper_v = self.clip(u.voltage_upper_v);
        u.voltage_lower_v = self.clip(u.voltage_lower_v);
        match self.mode {
            DriveMode::Averaged => plant.advance(dt, &u),
            DriveMode::Pwm => {
                let mut events = SeatEvents::default();
                let period = 1.0 / self.params.pwm_hz;
                let end = plant.state.time_s + dt;
                let dur = |v: f64| v.abs() / self.params.supply_v * period;
                let (on_u, on_l) = (dur(u.voltage_upper_v), dur(u.voltage_lower_v));
                while end - plant.state.time_s > 1e-13 {
                    let t = plant.state.time_s;
                    let k = (t / period + 1e-9).floor();
                    let start = k * period;
                    let phase = t - start;
                    // Next switching instant: an edge of either coil or the period end.
                    let mut next = start + period;
                    for on in [on_u, on_l] {
                        if on > phase + 1e-13 && start + on < next {
                            next = start + on;
                        }
                    }
                    let next = next.min(end);
                    let mid = 0.5 * (t + next);
                    let seg = PlantInput {
                        voltage_upper_v: self.pwm_output(mid, u.voltage_upper_v),
                        voltage_lower_v: self.pwm_output(mid, u.voltage_lower_v),
                        ..u
                    };
                    let ev = plant.advance(next - t, &seg);
                    events.extend(&ev);
                }
                events
            }
        }
    }
}
