//! Properties of the force and inductance laws over the whole travel and current range.
#![allow(clippy::unwrap_used)]

use camless_physics::MagnetParams;
use proptest::prelude::*;

fn magnet() -> MagnetParams {
    camless_physics::ActuatorParams::default().magnet
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// F is continuous and C1 at the saturation onset i_x, for every gap (eq. 6).
    #[test]
    fn force_is_smooth_at_saturation_onset(gap in 0.0f64..8e-3) {
        let m = magnet();
        let ix = m.saturation_current(gap);
        let eps = ix * 1e-9;
        let (below, above) = (m.force(gap, ix - eps), m.force(gap, ix + eps));
        prop_assert!((above - below).abs() <= 1e-6 * below.max(1.0), "jump {below} -> {above}");
        let (d_below, d_above) = (m.chi1(gap, ix - eps), m.chi1(gap, ix + eps));
        prop_assert!((d_above - d_below).abs() <= 1e-6 * d_below.abs().max(1.0), "kink {d_below} -> {d_above}");
    }

    /// The fused evaluation the state equations use is the separate laws bit for bit (both
    /// branches, both signs, negative gaps clamped), with and without saturation.
    #[test]
    fn force_chi1_chi2_is_the_separate_laws_bit_for_bit(gap in -1e-3f64..9e-3, current in -30.0f64..30.0) {
        for m in [magnet(), magnet().without_saturation()] {
            let (f, chi1, chi2) = m.force_chi1_chi2(gap, current);
            let (f_sep, chi1_sep) = m.force_and_chi1(gap, current);
            prop_assert_eq!(f.to_bits(), f_sep.to_bits());
            prop_assert_eq!(chi1.to_bits(), chi1_sep.to_bits());
            prop_assert_eq!(chi2.to_bits(), m.chi2(gap, current).to_bits());
        }
    }

    /// chi1 = dF/di, checked by central differences anywhere (both branches, both signs).
    #[test]
    fn chi1_is_the_current_derivative_of_force(gap in 0.0f64..8e-3, current in -30.0f64..30.0) {
        let m = magnet();
        prop_assume!(current.abs() > 1e-3);
        let h = 1e-6 * current.abs().max(1e-2);
        let fd = (m.force(gap, current + h) - m.force(gap, current - h)) / (2.0 * h);
        let chi1 = m.chi1(gap, current);
        prop_assert!((fd - chi1).abs() <= 1e-5 * chi1.abs().max(1.0), "fd {fd} vs chi1 {chi1}");
    }

    /// Saturation only ever lowers the force below the linear law, and force grows with current.
    #[test]
    fn saturated_force_is_below_linear_and_monotone(gap in 0.0f64..8e-3, current in 0.0f64..30.0) {
        let m = magnet();
        let f = m.force(gap, current);
        prop_assert!(f <= m.force_linear(gap, current) * (1.0 + 1e-12));
        prop_assert!(m.force(gap, current * 1.01 + 1e-6) >= f);
        prop_assert!(f <= m.force_max(gap) * (1.0 + 1e-12));
    }

    /// The incremental inductance is positive and never below its saturated floor.
    #[test]
    fn chi2_is_positive_and_bounded(gap in 0.0f64..8e-3, current in -30.0f64..30.0) {
        let m = magnet();
        let l = m.chi2(gap, current);
        prop_assert!(l > 0.0);
        prop_assert!(l >= m.chi2_min(gap) * (1.0 - 1e-12));
        prop_assert!(l <= m.chi2_linear(gap) * (1.0 + 1e-12));
    }
}

#[test]
fn force_is_symmetric_in_current_and_falls_with_gap() {
    let m = magnet();
    for i in [0.05, 0.4, 3.0, 10.0] {
        assert_eq!(m.force(0.5e-3, i), m.force(0.5e-3, -i));
        assert!(m.force(0.2e-3, i) > m.force(1.0e-3, i));
    }
}

#[test]
fn without_saturation_is_the_linear_law() {
    let m = magnet().without_saturation();
    for (x, i) in [(0.0, 0.4), (0.1e-3, 5.0), (2e-3, 20.0)] {
        assert_eq!(m.force(x, i), m.force_linear(x, i));
        assert_eq!(m.chi2(x, i), m.chi2_linear(x));
    }
}
