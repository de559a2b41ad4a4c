//! Explicit one-step integrators over a fixed-size state: classic RK4 and the embedded
//! Dormand-Prince 5(4) pair. Inputs are held constant over a step (zero-order hold), so the
//! right-hand side is autonomous within it.

/// Dimension of the plant state: position, velocity, upper and lower coil current, energy,
/// blowdown exposure.
pub const N: usize = 6;
/// A plant state vector.
pub type Vector = [f64; N];

#[inline]
fn axpy(y: &Vector, h: f64, terms: &[(f64, &Vector)]) -> Vector {
    let mut out = *y;
    for (c, k) in terms {
        for j in 0..N {
            out[j] += h * c * k[j];
        }
    }
    out
}

/// One classic fourth-order Runge-Kutta step of size `h`.
#[inline]
pub fn rk4_step(f: &impl Fn(&Vector) -> Vector, y: &Vector, h: f64) -> Vector {
    let k1 = f(y);
    let k2 = f(&axpy(y, 0.5 * h, &[(1.0, &k1)]));
    let k3 = f(&axpy(y, 0.5 * h, &[(1.0, &k2)]));
    let k4 = f(&axpy(y, h, &[(1.0, &k3)]));
    axpy(
        y,
        h / 6.0,
        &[(1.0, &k1), (2.0, &k2), (2.0, &k3), (1.0, &k4)],
    )
}

/// One Dormand-Prince step of size `h`: the fifth-order solution and the difference to the
/// embedded fourth-order one (the local error estimate).
pub fn dopri5_step(f: &impl Fn(&Vector) -> Vector, y: &Vector, h: f64) -> (Vector, Vector) {
    let (y5, err, ()) = dopri5_step_from(&|y: &Vector| (f(y), ()), y, &f(y), h);
    (y5, err)
}

/// [`dopri5_step`] with the first stage `k1 = f(y)` given (a rejected step retries from the same
/// state, and a step starts where the last one ended). `f` also returns what it evaluated on
/// the way; that of the last stage, at the fifth-order solution, is returned with it.
#[inline]
pub fn dopri5_step_from<A>(
    f: &impl Fn(&Vector) -> (Vector, A),
    y: &Vector,
    k1: &Vector,
    h: f64,
) -> (Vector, Vector, A) {
    const A21: f64 = 1.0 / 5.0;
    const A31: f64 = 3.0 / 40.0;
    const A32: f64 = 9.0 / 40.0;
    const A41: f64 = 44.0 / 45.0;
    const A42: f64 = -56.0 / 15.0;
    const A43: f64 = 32.0 / 9.0;
    const A51: f64 = 19372.0 / 6561.0;
    const A52: f64 = -25360.0 / 2187.0;
    const A53: f64 = 64448.0 / 6561.0;
    const A54: f64 = -212.0 / 729.0;
    const A61: f64 = 9017.0 / 3168.0;
    const A62: f64 = -355.0 / 33.0;
    const A63: f64 = 46732.0 / 5247.0;
    const A64: f64 = 49.0 / 176.0;
    const A65: f64 = -5103.0 / 18656.0;
    const B1: f64 = 35.0 / 384.0;
    const B3: f64 = 500.0 / 1113.0;
    const B4: f64 = 125.0 / 192.0;
    const B5: f64 = -2187.0 / 6784.0;
    const B6: f64 = 11.0 / 84.0;
    // Differences b - b* of the fifth- and fourth-order weights.
    const E1: f64 = 71.0 / 57600.0;
    const E3: f64 = -71.0 / 16695.0;
    const E4: f64 = 71.0 / 1920.0;
    const E5: f64 = -17253.0 / 339200.0;
    const E6: f64 = 22.0 / 525.0;
    const E7: f64 = -1.0 / 40.0;

    let k2 = f(&axpy(y, h, &[(A21, k1)])).0;
    let k3 = f(&axpy(y, h, &[(A31, k1), (A32, &k2)])).0;
    let k4 = f(&axpy(y, h, &[(A41, k1), (A42, &k2), (A43, &k3)])).0;
    let k5 = f(&axpy(
        y,
        h,
        &[(A51, k1), (A52, &k2), (A53, &k3), (A54, &k4)],
    ))
    .0;
    let k6 = f(&axpy(
        y,
        h,
        &[(A61, k1), (A62, &k2), (A63, &k3), (A64, &k4), (A65, &k5)],
    ))
    .0;
    let y5 = axpy(
        y,
        h,
        &[(B1, k1), (B3, &k3), (B4, &k4), (B5, &k5), (B6, &k6)],
    );
    let (k7, last) = f(&y5);
    let mut err = [0.0; N];
    for j in 0..N {
        err[j] = h * (E1 * k1[j] + E3 * k3[j] + E4 * k4[j] + E5 * k5[j] + E6 * k6[j] + E7 * k7[j]);
    }
    (y5, err, last)
}

/// The integration method of a plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    /// Classic RK4 with a fixed step [s].
    Rk4 { step_s: f64 },
    /// Adaptive Dormand-Prince 5(4): `tolerance` is the relative local error per step, applied to
    /// each state scaled by its natural size (half travel, 1 m/s, 1 A); `max_step_s` caps the step.
    DormandPrince { tolerance: f64, max_step_s: f64 },
}

impl Default for Method {
    /// RK4 at 1 us: resolves the fastest magnetic-mechanical mode near the seat (tens of us).
    fn default() -> Self {
        Method::Rk4 { step_s: 1e-6 }
    }
}

/// Finds the root of `g` in `[0, h]` where `g(0) < 0 <= g(h)`, by the Illinois variant of regula
/// falsi (superlinear, bracketing, never leaves the interval). Returns (theta, value at theta).
pub(crate) fn locate_root<T: Copy>(
    mut g: impl FnMut(f64) -> (f64, T),
    h: f64,
    g0: f64,
    end: (f64, T),
    time_tol: f64,
) -> (f64, T) {
    let (mut a, mut fa) = (0.0, g0);
    let (mut b, (mut fb, mut vb)) = (h, end);
    let mut side = 0i8;
    for _ in 0..100 {
        if b - a <= time_tol {
            break;
        }
        let c = if fb != fa {
            (a * fb - b * fa) / (fb - fa)
        } else {
            0.5 * (a + b)
        };
        let c = c.clamp(a + 0.01 * (b - a), b - 0.01 * (b - a));
        let (fc, vc) = g(c);
        if fc >= 0.0 {
            b = c;
            fb = fc;
            vb = vc;
            if side == 1 {
                fa *= 0.5;
            }
            side = 1;
        } else {
            a = c;
            fa = fc;
            if side == -1 {
                fb *= 0.5;
            }
            side = -1;
        }
        if fc == 0.0 {
            break;
        }
    }
    (b, vb)
}
