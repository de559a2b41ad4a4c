//! Current loop that holds the armature on a seat at the holding current.

/// PI current regulator: V = r i_ref + kp e + ki int(e), with anti-windup by clamping the
/// integral to what the supply can deliver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurrentLoop {
    pub resistance_ohm: f64,
    /// Proportional gain [V/A]. With the ~50 mH saturated seat inductance, 400 V/A gives a
    /// closed-loop bandwidth of about 8000 rad/s (0.4 per sample at 20 kHz); below saturation
    /// (2.9 H on the seat) the loop saturates at the supply and raises the flux as fast as it can,
    /// which is what a freshly landed armature needs.
    pub kp_v_per_a: f64,
    /// Integral gain [V/(A s)]: removes the error left by a wrong resistance in the model.
    pub ki_v_per_a_s: f64,
    pub supply_v: f64,
    integral_v: f64,
}

impl CurrentLoop {
    pub fn new(resistance_ohm: f64, supply_v: f64) -> Self {
        Self {
            resistance_ohm,
            kp_v_per_a: 400.0,
            ki_v_per_a_s: 5_000.0,
            supply_v,
            integral_v: 0.0,
        }
    }

    /// Clears the integral (on entering a new holding phase).
    pub fn reset(&mut self) {
        self.integral_v = 0.0;
    }

    /// One sample of the loop: the voltage that drives `measured` towards `reference`.
    #[inline]
    pub fn step(&mut self, reference: f64, measured: f64, dt: f64) -> f64 {
        let e = reference - measured;
        self.integral_v =
            (self.integral_v + self.ki_v_per_a_s * e * dt).clamp(-self.supply_v, self.supply_v);
        (self.resistance_ohm * reference + self.kp_v_per_a * e + self.integral_v)
            .clamp(-self.supply_v, self.supply_v)
    }
}
