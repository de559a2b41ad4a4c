//! Linear-quadratic design of the catching-coil feedback: linearise the actuator model at an
//! operating point, discretise at the controller's sample time, and solve the discrete Riccati
//! equation (nalgebra). The feedback acts on the error state [position, velocity, catching-coil
//! flux linkage] relative to the reference trajectory. Flux rather than current: it is what the
//! voltage integrates and what sets the force, and it is estimated without the motional EMF.

use crate::observer::{flux_derivatives, flux_of_current};
use camless_physics::{ActuatorParams, Seat};
use nalgebra::{Matrix3, Matrix4, RowVector3, Vector3};
use serde::Serialize;

/// Weights of one LQ stage: the cost is sum of (e/scale)^2 over the states plus (u/scale)^2.
/// The flux scale is given as a current at the operating point (flux = chi2 x current), which is
/// easier to reason about.
/// Scales rather than raw weights: "a position error of `position_m` costs as much as a voltage
/// of `voltage_v`" is how one reasons about them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LqWeights {
    pub position_m: f64,
    pub velocity_mps: f64,
    pub current_a: f64,
    pub voltage_v: f64,
}

/// Where the model is linearised: air gap of the catching coil, its current, and velocity
/// towards the seat.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OperatingPoint {
    pub gap_m: f64,
    pub current_a: f64,
    pub velocity_mps: f64,
}

/// State feedback gains: u = -K [e_position, e_velocity, e_flux] [V/m, V/(m/s), V/Wb].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LqGains {
    pub k: [f64; 3],
    /// Spectral radius of the closed loop (< 1: stable at the operating point).
    pub closed_loop_radius: f64,
}

/// Why an LQ design failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LqError {
    #[error("the Riccati iteration did not converge in {iterations} iterations (operating point gap {gap_mm} mm)")]
    NoConvergence { iterations: usize, gap_mm: f64 },
    #[error("non-finite linearisation at gap {gap_mm} mm, current {current_a} A")]
    NonFinite { gap_mm: f64, current_a: f64 },
}

/// Continuous-time linearisation (A, B) of the catching-coil subsystem towards `to`, in the
/// frame s = d z (d = +1 for the upper seat) and flux coordinates [s, v, lambda], by central
/// differences of the observer's model equations. The releasing coil is taken as switched off.
/// In flux coordinates the input enters exactly, B = [0, 0, 1].
pub fn linearise(
    model: &ActuatorParams,
    to: Seat,
    op: &OperatingPoint,
) -> (Matrix3<f64>, Vector3<f64>) {
    let d = to.direction();
    let z0 = model.mechanical.half_travel_m;
    let s = z0 - op.gap_m;
    let flux = flux_of_current(&model.magnet, op.gap_m, op.current_a);
    let volts = model.magnet.resistance_ohm * op.current_a;
    let f = |xi: &Vector3<f64>| -> Vector3<f64> {
        let (y, vu, vl) = match to {
            Seat::Upper => ([d * xi[0], d * xi[1], xi[2], 0.0], volts, 0.0),
            Seat::Lower => ([d * xi[0], d * xi[1], 0.0, xi[2]], 0.0, volts),
        };
        let dy = flux_derivatives(model, &y, vu, vl).0;
        let dl = match to {
            Seat::Upper => dy[2],
            Seat::Lower => dy[3],
        };
        Vector3::new(d * dy[0], d * dy[1], dl)
    };
    let x0 = Vector3::new(s, op.velocity_mps, flux);
    let steps = [1e-7, 1e-4, 1e-5];
    let mut a = Matrix3::zeros();
    for j in 0..3 {
        let mut xp = x0;
        let mut xm = x0;
        xp[j] += steps[j];
        xm[j] -= steps[j];
        let col = (f(&xp) - f(&xm)) / (2.0 * steps[j]);
        a.set_column(j, &col);
    }
    (a, Vector3::new(0.0, 0.0, 1.0))
}

/// Zero-order-hold discretisation by the exponential of the augmented matrix [[A, B], [0, 0]] dt.
pub fn discretise(a: &Matrix3<f64>, b: &Vector3<f64>, dt: f64) -> (Matrix3<f64>, Vector3<f64>) {
    let mut m = Matrix4::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(a * dt));
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&(b * dt));
    // Scaling and squaring with a Taylor series: the norm of M is well below 1 after scaling.
    let norm = m.abs().max();
    let squarings = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as u32
    } else {
        0
    };
    let ms = m / 2f64.powi(squarings as i32);
    let mut term = Matrix4::identity();
    let mut e = Matrix4::identity();
    for k in 1..=12 {
        term = term * ms / k as f64;
        e += term;
    }
    for _ in 0..squarings {
        e = e * e;
    }
    (
        e.fixed_view::<3, 3>(0, 0).into_owned(),
        e.fixed_view::<3, 1>(0, 3).into_owned(),
    )
}

/// Solves the discrete algebraic Riccati equation by iteration and returns the LQ gains.
pub fn design(
    model: &ActuatorParams,
    to: Seat,
    op: &OperatingPoint,
    w: &LqWeights,
    dt: f64,
) -> Result<LqGains, LqError> {
    let (a, b) = linearise(model, to, op);
    if !(a.iter().all(|v| v.is_finite()) && b.iter().all(|v| v.is_finite())) {
        return Err(LqError::NonFinite {
            gap_mm: op.gap_m * 1e3,
            current_a: op.current_a,
        });
    }
    let (ad, bd) = discretise(&a, &b, dt);
    let flux_scale = flux_of_current(&model.magnet, op.gap_m, op.current_a + w.current_a)
        - flux_of_current(&model.magnet, op.gap_m, op.current_a);
    let q = Matrix3::from_diagonal(&Vector3::new(
        1.0 / (w.position_m * w.position_m),
        1.0 / (w.velocity_mps * w.velocity_mps),
        1.0 / (flux_scale * flux_scale),
    ));
    let r = 1.0 / (w.voltage_v * w.voltage_v);
    let mut p = q;
    const MAX: usize = 200_000;
    for it in 0..MAX {
        let btp = bd.transpose() * p;
        let s = r + (btp * bd)[(0, 0)];
        let k: RowVector3<f64> = (btp * ad) / s;
        let next = q + ad.transpose() * p * ad - ad.transpose() * p * bd * k;
        let next = 0.5 * (next + next.transpose());
        let change = (next - p).abs().max() / next.abs().max().max(1e-300);
        p = next;
        if change < 1e-12 {
            let closed = ad - bd * k;
            let radius = closed
                .complex_eigenvalues()
                .iter()
                .map(|c| c.norm())
                .fold(0.0, f64::max);
            return Ok(LqGains {
                k: [k[0], k[1], k[2]],
                closed_loop_radius: radius,
            });
        }
        if !change.is_finite() || it + 1 == MAX {
            break;
        }
    }
    Err(LqError::NoConvergence {
        iterations: MAX,
        gap_mm: op.gap_m * 1e3,
    })
}
