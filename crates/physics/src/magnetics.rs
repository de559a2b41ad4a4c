//! Magnetic force and flux-linkage derivatives of one coil, with saturation (paper eqs. 3-9).
//!
//! Conventions: `gap` is the air gap x >= 0 between armature and this coil's pole face [m];
//! `current` may be of either sign (the H-bridge driver can reverse it), force and inductance
//! depend on |i|. The force is the magnitude of the attraction towards the pole face.
//!
//! chi1 = dF/di (paper: chi1 = d lambda / dx = dF / di). Physically the flux linkage falls as the
//! gap opens, so d lambda / dt = -chi1 dx/dt + chi2 di/dt: the sign the paper's eq. 11 leaves loose.

use crate::params::{MagnetParams, ParamError};

impl MagnetParams {
    /// Onset of saturation i_x(x) = k6 + k7 x [A].
    #[inline]
    pub fn saturation_current(&self, gap: f64) -> f64 {
        self.k6_a + self.k7_a_per_m * gap.max(0.0)
    }

    /// Unsaturated force k1 i^2 / (2 (k2 + x)^2) [N] (eq. 4).
    #[inline]
    pub fn force_linear(&self, gap: f64, current: f64) -> f64 {
        let d = self.k2_m + gap.max(0.0);
        self.k1_h_m * current * current / (2.0 * d * d)
    }

    /// Saturated force limit F_max(x) [N].
    #[inline]
    pub fn force_max(&self, gap: f64) -> f64 {
        let s = 1.0 + gap.max(0.0) / self.force_max_gap_m;
        self.force_max_at_seat_n / (s * s)
    }

    /// k_i(x) of eq. 5, chosen by eq. 6 so that dF/di is continuous at i_x [1/A].
    #[inline]
    pub fn force_saturation_rate(&self, gap: f64) -> f64 {
        let ix = self.saturation_current(gap);
        let fl = self.force_linear(gap, ix);
        2.0 * fl / (ix * (self.force_max(gap) - fl))
    }

    /// Magnetic force magnitude F(x, i) [N] (eq. 3).
    #[inline]
    pub fn force(&self, gap: f64, current: f64) -> f64 {
        self.force_and_chi1(gap, current).0
    }

    /// chi1 = dF/di [N/A] = [Wb/m].
    #[inline]
    pub fn chi1(&self, gap: f64, current: f64) -> f64 {
        self.force_and_chi1(gap, current).1
    }

    /// Force and its current derivative in one evaluation (the state equations need both).
    #[inline]
    pub fn force_and_chi1(&self, gap: f64, current: f64) -> (f64, f64) {
        let (f, df, _) = self.force_parts(gap.max(0.0), current);
        (f, df)
    }

    /// Force, chi1 and chi2 in one evaluation: what the state equations in flight need. The
    /// saturation onset and the gap terms are computed once; each value is bit for bit that of
    /// [`Self::force_and_chi1`] and [`Self::chi2`] (the same operations in the same order).
    #[inline]
    pub fn force_chi1_chi2(&self, gap: f64, current: f64) -> (f64, f64, f64) {
        let gap = gap.max(0.0);
        let (f, df, saturated_by) = self.force_parts(gap, current);
        (f, df, self.chi2_past_onset(gap, saturated_by))
    }

    /// Force and chi1 at a gap already clamped to >= 0, and by how much |i| exceeds the
    /// saturation onset (None below it, or without saturation): the part of the force law that
    /// [`Self::force_and_chi1`] and [`Self::force_chi1_chi2`] share.
    #[inline]
    fn force_parts(&self, gap: f64, current: f64) -> (f64, f64, Option<f64>) {
        let a = current.abs();
        let ix = self.saturation_current(gap);
        let d = self.k2_m + gap;
        if !self.saturation || a <= ix {
            let f = self.k1_h_m * a * a / (2.0 * d * d);
            let df = self.k1_h_m * current / (d * d);
            return (f, df, None);
        }
        let fl = self.k1_h_m * ix * ix / (2.0 * d * d);
        let fmax = self.force_max(gap);
        let ki = 2.0 * fl / (ix * (fmax - fl));
        let e = (-ki * (a - ix)).exp();
        let f = fmax - (fmax - fl) * e;
        let df = ki * (fmax - fl) * e * current.signum();
        (f, df, Some(a - ix))
    }

    /// Whether `other` is this magnet bit for bit (a cached evaluation is valid for it; `==`
    /// would take -0 for +0). The destructuring is exhaustive: a new field must be added here.
    pub fn same_bits(&self, other: &Self) -> bool {
        let MagnetParams {
            resistance_ohm,
            k1_h_m,
            k2_m,
            k3_h,
            k6_a,
            k7_a_per_m,
            force_max_at_seat_n,
            force_max_gap_m,
            chi2_min_at_seat_h,
            chi2_min_gap_m,
            chi2_decay_per_a,
            saturation,
        } = *self;
        let same = |a: f64, b: f64| a.to_bits() == b.to_bits();
        same(resistance_ohm, other.resistance_ohm)
            && same(k1_h_m, other.k1_h_m)
            && same(k2_m, other.k2_m)
            && same(k3_h, other.k3_h)
            && same(k6_a, other.k6_a)
            && same(k7_a_per_m, other.k7_a_per_m)
            && same(force_max_at_seat_n, other.force_max_at_seat_n)
            && same(force_max_gap_m, other.force_max_gap_m)
            && same(chi2_min_at_seat_h, other.chi2_min_at_seat_h)
            && same(chi2_min_gap_m, other.chi2_min_gap_m)
            && same(chi2_decay_per_a, other.chi2_decay_per_a)
            && saturation == other.saturation
    }

    /// Unsaturated incremental inductance k1 / (k2 + x) - k3 [H] (eq. 8).
    #[inline]
    pub fn chi2_linear(&self, gap: f64) -> f64 {
        self.k1_h_m / (self.k2_m + gap.max(0.0)) - self.k3_h
    }

    /// Saturated inductance floor chi2_min(x) [H].
    #[inline]
    pub fn chi2_min(&self, gap: f64) -> f64 {
        self.chi2_min_at_seat_h / (1.0 + gap.max(0.0) / self.chi2_min_gap_m)
    }

    /// Incremental inductance chi2 = d lambda / di [H] (eqs. 8-9).
    #[inline]
    pub fn chi2(&self, gap: f64, current: f64) -> f64 {
        let gap = gap.max(0.0);
        let a = current.abs();
        let ix = self.saturation_current(gap);
        let excess = (self.saturation && a > ix).then_some(a - ix);
        self.chi2_past_onset(gap, excess)
    }

    /// chi2 at a gap already clamped to >= 0, `excess` the amount |i| exceeds the saturation
    /// onset by (None below it, or without saturation): eq. 9 above the onset, eq. 8 below.
    #[inline]
    fn chi2_past_onset(&self, gap: f64, excess: Option<f64>) -> f64 {
        let lin = self.chi2_linear(gap);
        match excess {
            None => lin,
            Some(excess) => {
                let lmin = self.chi2_min(gap);
                (lin - lmin) * (-self.chi2_decay_per_a * excess).exp() + lmin
            }
        }
    }

    /// This magnet without saturation: the paper's simplified model (for P8).
    pub fn without_saturation(mut self) -> Self {
        self.saturation = false;
        self
    }

    /// The saturated branches must be well defined over the whole travel: F_max above the
    /// linear force at onset (else k_i <= 0) and chi2_min below the linear inductance (> 0).
    pub(crate) fn check_curves(&self, max_gap: f64) -> Result<(), ParamError> {
        const N: usize = 200;
        for k in 0..=N {
            let x = max_gap * k as f64 / N as f64;
            let ix = self.saturation_current(x);
            let fl = self.force_linear(x, ix);
            let fmax = self.force_max(x);
            if fmax <= fl * 1.000_001 {
                return Err(ParamError::Inconsistent {
                    what: "magnet.force_max_at_seat_n / force_max_gap_m",
                    detail: format!(
                        "F_max({:.3} mm) = {fmax:.1} N must exceed the linear force at saturation onset \
                         F_lin(x, i_x) = {fl:.1} N (raise F_max or lower k6/k7)",
                        x * 1e3
                    ),
                });
            }
            let lin = self.chi2_linear(x);
            if lin <= 0.0 {
                return Err(ParamError::Inconsistent {
                    what: "magnet.k3_h",
                    detail: format!(
                        "chi2_lin({:.3} mm) = k1/(k2+x) - k3 = {lin:.3e} H must be > 0 (lower k3)",
                        x * 1e3
                    ),
                });
            }
            let lmin = self.chi2_min(x);
            if lmin >= lin {
                return Err(ParamError::Inconsistent {
                    what: "magnet.chi2_min_at_seat_h / chi2_min_gap_m",
                    detail: format!(
                        "chi2_min({:.3} mm) = {lmin:.3e} H must be below chi2_lin = {lin:.3e} H",
                        x * 1e3
                    ),
                });
            }
        }
        Ok(())
    }
}
