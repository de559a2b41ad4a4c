//! Parameter identification, following the paper's section "ACTUATOR MODEL", from four bench
//! experiments:
//!
//! 1. **Steady-state force** at fixed gaps and currents ([`ForceSample`], [`identify_force`]):
//!    k1, k2 by linear regression of sqrt(i^2 / 2F) on the gap over the linear-region points
//!    (eq. 4); per gap the saturation onset i_x and F_max (eq. 5, k_i follows from eq. 6); then
//!    k6, k7 by regression of i_x on x and F_max(0), x_F from 1/sqrt(F_max) = (1 + x/x_F)/sqrt(F_max(0)).
//! 2. **Spring** compression against force ([`SpringSample`], [`identify_spring`]): k_s.
//! 3. **Free oscillation**, coils off ([`PositionSample`], [`identify_mechanics`]): m, k_b, F_f
//!    given k_s, by least squares of m a + k_b v + F_f sign(v) = -2 k_s z on Savitzky-Golay
//!    derivatives.
//! 4. **Blocked-armature voltage steps** at fixed gaps ([`CircuitSample`], [`identify_circuit`]):
//!    r, k3 (eq. 8), chi2_min(x) and the decay of eq. 9. With dx/dt = 0 the paper's
//!    chi2 = (V - r i + chi1 dx/dt) / (di/dt) is the current derivative of the flux linkage
//!    lambda(t) = integral of (V - r i) dt. Rather than differentiate a noisy current (chi2 falls
//!    by a factor of 60 within a few mA at the seat: the smoothing a derivative needs would blur
//!    exactly that knee) we fit the same equation integrated over the current:
//!    lambda(t) = Lambda(x, i(t)), Lambda the integral of chi2 over i ([`blocked_flux_linkage`]).
//!    r enters linearly and no measured signal is differentiated.
//!
//! [`synthesize`] makes the four data sets from known parameters with the real simulator and
//! seeded noise, for tests and `camless identify --synthesize`. Pure computation: no I/O.

use crate::actuator::{Actuator, ActuatorState, Contact, PlantInput, Seat};
use crate::experiments::{free_oscillation, Bench, FreeOscillationSetup};
use crate::integrate::Method;
use crate::params::{ActuatorParams, MagnetParams, MechanicalParams, ParamError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

// ---------------------------------------------------------------------------------------------
// Measurements
// ---------------------------------------------------------------------------------------------

/// One steady-state force measurement: armature fixed at `gap_m`, constant `current_a`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ForceSample {
    /// Air gap x between armature and pole face [m].
    pub gap_m: f64,
    /// Coil current [A]; only |i| matters.
    pub current_a: f64,
    /// Magnetic attraction towards the pole face [N].
    pub force_n: f64,
}

/// One static spring measurement: compression from any fixed reference and the force.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SpringSample {
    /// Compression [m] (the reference is free: a preload is fitted).
    pub compression_m: f64,
    /// Spring force [N].
    pub force_n: f64,
}

/// One sample of a free-oscillation record (coils de-energised).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PositionSample {
    /// Time [s]; uniform sampling.
    pub time_s: f64,
    /// Armature position z [m] (a constant sensor offset is fitted).
    pub position_m: f64,
}

/// One sample of a blocked-armature voltage step. Consecutive samples with the same gap form
/// one record, which must start with the coil de-energised (zero flux).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CircuitSample {
    /// Time [s], increasing within a record.
    pub time_s: f64,
    /// Air gap at which the armature is blocked [m].
    pub gap_m: f64,
    /// Coil voltage [V].
    pub voltage_v: f64,
    /// Coil current [A].
    pub current_a: f64,
}

/// What the identification needs besides the base parameters.
#[derive(Debug, Clone, Copy)]
pub struct Measurements<'a> {
    pub force: &'a [ForceSample],
    pub oscillation: &'a [PositionSample],
    pub circuit: &'a [CircuitSample],
    /// Stiffness k_s of each spring [N/m], measured statically (see [`identify_spring`]).
    pub spring_n_per_m: f64,
}

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// Why identification (or synthesis) failed. Sample indices are 0-based positions in the slice.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error("{data} sample {index}: {field} = {value} is not a finite number")]
    NonFinite {
        data: &'static str,
        index: usize,
        field: &'static str,
        value: f64,
    },
    #[error("{data} sample {index}: {field} = {value} must be {expected}")]
    OutOfRange {
        data: &'static str,
        index: usize,
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("{what} has {got} points, at least {needed} are needed: {why}")]
    TooFewPoints {
        what: String,
        got: usize,
        needed: usize,
        why: &'static str,
    },
    #[error(
        "force data at gap {:.4} mm: no linear-region points ({detail}); measure down to \
         currents where F/i^2 is constant",
        .gap_m * 1e3
    )]
    NoLinearRegion { gap_m: f64, detail: String },
    #[error("{data} sample {index}: {detail}")]
    Sampling {
        data: &'static str,
        index: usize,
        detail: String,
    },
    #[error("{what}: {detail}")]
    Unidentifiable { what: &'static str, detail: String },
    #[error("synthesis plan: {field} = {value} must be {expected}")]
    BadPlan {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("the identified parameters are not a valid actuator: {0}")]
    Invalid(ParamError),
}

impl From<ParamError> for IdentifyError {
    fn from(e: ParamError) -> Self {
        IdentifyError::Invalid(e)
    }
}

impl IdentifyError {
    /// The data set and sample index the error points at, if it points at one (for callers
    /// that map samples back to file lines).
    pub fn sample(&self) -> Option<(&'static str, usize)> {
        match self {
            IdentifyError::NonFinite { data, index, .. }
            | IdentifyError::OutOfRange { data, index, .. }
            | IdentifyError::Sampling { data, index, .. } => Some((data, *index)),
            _ => None,
        }
    }
}

fn finite(
    data: &'static str,
    index: usize,
    field: &'static str,
    value: f64,
) -> Result<f64, IdentifyError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(IdentifyError::NonFinite {
            data,
            index,
            field,
            value,
        })
    }
}

fn non_negative(
    data: &'static str,
    index: usize,
    field: &'static str,
    value: f64,
) -> Result<f64, IdentifyError> {
    finite(data, index, field, value)?;
    if value >= 0.0 {
        Ok(value)
    } else {
        Err(IdentifyError::OutOfRange {
            data,
            index,
            field,
            value,
            expected: ">= 0",
        })
    }
}

/// `v > 0`, false for NaN: the form every "must be positive" check here takes.
fn positive(v: f64) -> bool {
    v > 0.0
}

fn too_few(what: impl Into<String>, got: usize, needed: usize, why: &'static str) -> IdentifyError {
    IdentifyError::TooFewPoints {
        what: what.into(),
        got,
        needed,
        why,
    }
}

// ---------------------------------------------------------------------------------------------
// Results
// ---------------------------------------------------------------------------------------------

/// The force law of one measured gap.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ForceGapFit {
    pub gap_m: f64,
    /// Measurements at this gap (zero currents excluded).
    pub points: usize,
    /// Of these, below the saturation onset (used for k1, k2).
    pub linear_points: usize,
    /// Onset of saturation i_x [A]; `None` when the data show no knee (all points linear).
    pub saturation_current_a: Option<f64>,
    /// Saturated force limit F_max [N], with the onset.
    pub force_max_n: Option<f64>,
    /// RMS of (model - measured) / measured of the final model at this gap.
    pub rms_relative_residual: f64,
}

/// Result of [`identify_force`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ForceFit {
    pub k1_h_m: f64,
    pub k2_m: f64,
    pub k6_a: f64,
    pub k7_a_per_m: f64,
    pub force_max_at_seat_n: f64,
    pub force_max_gap_m: f64,
    pub gaps: Vec<ForceGapFit>,
    /// What the fit had to assume or clamp.
    pub notes: Vec<String>,
}

/// Result of [`identify_spring`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SpringFit {
    pub spring_n_per_m: f64,
    /// Force at zero compression [N].
    pub preload_n: f64,
    pub rms_residual_n: f64,
}

/// Result of [`identify_mechanics`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MechanicalFit {
    pub mass_kg: f64,
    pub damping_n_s_per_m: f64,
    pub friction_n: f64,
    /// Sensor reading at the spring equilibrium [m].
    pub position_offset_m: f64,
    /// Undamped natural frequency sqrt(2 k_s / m) / 2 pi [Hz].
    pub natural_frequency_hz: f64,
    /// Savitzky-Golay half window of the starting regression [samples].
    pub smoothing_half_window: usize,
    /// Samples in the final fit.
    pub samples_used: usize,
    /// RMS of (model - measured) position [m]: about the sensor noise when the fit is good.
    pub rms_residual_m: f64,
    pub notes: Vec<String>,
}

/// One blocked-armature record as fitted.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CircuitRecordFit {
    pub gap_m: f64,
    /// Index of its first sample in the input.
    pub first_sample: usize,
    pub samples: usize,
    pub peak_current_a: f64,
    /// Whether the current passed the saturation onset (the record informs chi2_min).
    pub saturated: bool,
    /// RMS of (model - measured) current [A].
    pub rms_residual_a: f64,
}

/// Result of [`identify_circuit`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CircuitFit {
    pub resistance_ohm: f64,
    pub k3_h: f64,
    pub chi2_min_at_seat_h: f64,
    pub chi2_min_gap_m: f64,
    pub chi2_decay_per_a: f64,
    pub records: Vec<CircuitRecordFit>,
    pub notes: Vec<String>,
}

/// Everything [`identify`] found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Identification {
    /// The complete, validated parameter set (non-identified fields from the base set).
    pub params: ActuatorParams,
    pub force: ForceFit,
    pub mechanics: MechanicalFit,
    pub circuit: CircuitFit,
}

impl Identification {
    /// All notes of the stages, in order.
    pub fn notes(&self) -> Vec<String> {
        let mut v = self.force.notes.clone();
        v.extend(self.mechanics.notes.iter().cloned());
        v.extend(self.circuit.notes.iter().cloned());
        v
    }
}

// ---------------------------------------------------------------------------------------------
// The whole procedure
// ---------------------------------------------------------------------------------------------

/// Runs the four stages in the paper's order and assembles a validated parameter set.
/// Half travel, restitution and the driver are not identifiable here and come from `base`.
pub fn identify(
    data: &Measurements<'_>,
    base: &ActuatorParams,
) -> Result<Identification, IdentifyError> {
    let force = identify_force(data.force)?;
    let mechanics = identify_mechanics(data.oscillation, data.spring_n_per_m)?;
    let circuit = identify_circuit(data.circuit, &force)?;
    let params = assemble(base, data.spring_n_per_m, &force, &mechanics, &circuit)?;
    Ok(Identification {
        params,
        force,
        mechanics,
        circuit,
    })
}

/// Combines the stage results with the non-identifiable fields of `base` and validates.
pub fn assemble(
    base: &ActuatorParams,
    spring_n_per_m: f64,
    force: &ForceFit,
    mechanics: &MechanicalFit,
    circuit: &CircuitFit,
) -> Result<ActuatorParams, IdentifyError> {
    let params = ActuatorParams {
        mechanical: MechanicalParams {
            mass_kg: mechanics.mass_kg,
            spring_n_per_m,
            damping_n_s_per_m: mechanics.damping_n_s_per_m,
            friction_n: mechanics.friction_n,
            ..base.mechanical
        },
        magnet: MagnetParams {
            resistance_ohm: circuit.resistance_ohm,
            k1_h_m: force.k1_h_m,
            k2_m: force.k2_m,
            k3_h: circuit.k3_h,
            k6_a: force.k6_a,
            k7_a_per_m: force.k7_a_per_m,
            force_max_at_seat_n: force.force_max_at_seat_n,
            force_max_gap_m: force.force_max_gap_m,
            chi2_min_at_seat_h: circuit.chi2_min_at_seat_h,
            chi2_min_gap_m: circuit.chi2_min_gap_m,
            chi2_decay_per_a: circuit.chi2_decay_per_a,
            saturation: true,
        },
        driver: base.driver,
    };
    params.validate()?;
    Ok(params)
}

// ---------------------------------------------------------------------------------------------
// 1. Force
// ---------------------------------------------------------------------------------------------

/// Rows whose gaps differ by less than this are one curve [m].
pub const GAP_TOLERANCE_M: f64 = 1e-7;

/// Force of the paper's law at one gap, in the per-gap parameters a = k1 / (2 (k2 + x)^2),
/// onset i_x and the saturated rise delta = F_max - a i_x^2 (eqs. 3-6).
fn knee_force(a: f64, ix: f64, delta: f64, i: f64) -> f64 {
    if i <= ix {
        a * i * i
    } else {
        let fl = a * ix * ix;
        let ki = 2.0 * fl / (ix * delta);
        fl + delta * (-(-ki * (i - ix)).exp_m1())
    }
}

/// One gap's points, sorted by current, with the weights of relative residuals.
struct GapPoints {
    gap: f64,
    current: Vec<f64>,
    force: Vec<f64>,
    /// Residual scale per point: |F| plus a floor, so near-zero forces do not dominate.
    scale: Vec<f64>,
}

impl GapPoints {
    fn len(&self) -> usize {
        self.current.len()
    }

    fn sse(&self, a: f64, knee: Option<(f64, f64)>) -> f64 {
        self.current
            .iter()
            .zip(&self.force)
            .zip(&self.scale)
            .map(|((&i, &f), &s)| {
                let m = match knee {
                    Some((ix, delta)) => knee_force(a, ix, delta, i),
                    None => a * i * i,
                };
                ((m - f) / s).powi(2)
            })
            .sum()
    }

    /// Least-squares a of F = a i^2 over the first `k` points.
    fn linear_a(&self, k: usize) -> f64 {
        let (mut num, mut den) = (0.0, 0.0);
        for j in 0..k {
            let (i2, s2) = (self.current[j].powi(2), self.scale[j].powi(2));
            num += i2 * self.force[j] / s2;
            den += i2 * i2 / s2;
        }
        num / den
    }
}

/// Per-gap model: (i_x, F_max) if the data show saturation.
#[derive(Debug, Clone, Copy)]
struct GapCurve {
    knee: Option<(f64, f64)>,
}

/// Fits the per-gap law with a free a: the linear-region points are those below the fitted
/// onset, which is how they are picked robustly (no tolerance on F/i^2 to tune).
fn fit_gap_free(p: &GapPoints) -> Result<GapCurve, IdentifyError> {
    let n = p.len();
    let a_lin = p.linear_a(n);
    let sse_lin = p.sse(a_lin, None);
    if n < 5 {
        return Ok(GapCurve { knee: None });
    }
    // Start: scan the split between linear and saturated points, then refine all three.
    let mut best = (f64::INFINITY, a_lin, 0.0, 0.0);
    for k in 2..=n - 2 {
        let a = p.linear_a(k);
        for frac in [0.0, 0.5] {
            let ix = p.current[k - 1] + frac * (p.current[k] - p.current[k - 1]);
            let fl = a * ix * ix;
            for g in 0..30 {
                let delta = fl * 10f64.powf(-4.0 + 5.0 * g as f64 / 29.0);
                let sse = p.sse(a, Some((ix, delta)));
                if sse < best.0 {
                    best = (sse, a, ix, delta);
                }
            }
        }
    }
    let start = [best.1.ln(), best.2.ln(), best.3.ln()];
    let fit = levenberg_marquardt(&start, &[1e-7; 3], 200, |q, r| {
        let (a, ix, delta) = (q[0].exp(), q[1].exp(), q[2].exp());
        r.clear();
        for ((&i, &f), &s) in p.current.iter().zip(&p.force).zip(&p.scale) {
            r.push((knee_force(a, ix, delta, i) - f) / s);
        }
        true
    });
    let Some(fit) = fit else {
        return Ok(GapCurve { knee: None });
    };
    let (a, ix, delta) = (
        fit.params[0].exp(),
        fit.params[1].exp(),
        fit.params[2].exp(),
    );
    let sse_knee = fit.cost;
    // Keep the knee only if it explains clearly more than the one-parameter parabola
    // (an F test with a generous threshold) and is not exact-fit noise.
    let dof = (n - 3) as f64;
    let significant =
        sse_lin > 1e-12 * n as f64 && (sse_lin - sse_knee) / 2.0 > 20.0 * sse_knee / dof;
    if !significant || ix >= p.current[n - 1] {
        return Ok(GapCurve { knee: None });
    }
    let below = p.current.iter().filter(|&&i| i <= ix).count();
    if below < 2 {
        return Err(IdentifyError::NoLinearRegion {
            gap_m: p.gap,
            detail: format!(
                "the saturation onset fitted at {ix:.4} A leaves {below} of {n} points below it \
                 (lowest current {:.4} A), at least 2 are needed",
                p.current[0]
            ),
        });
    }
    Ok(GapCurve {
        knee: Some((ix, a * ix * ix + delta)),
    })
}

/// Refits (i_x, delta) of one gap with a fixed from (k1, k2), from the free fit's (i_x, F_max).
fn fit_gap_fixed_a(p: &GapPoints, a: f64, knee: (f64, f64)) -> (f64, f64) {
    let (ix0, fmax0) = knee;
    let delta_start = (fmax0 - a * ix0 * ix0).max(1e-3 * a * ix0 * ix0);
    let fit = levenberg_marquardt(&[ix0.ln(), delta_start.ln()], &[1e-7; 2], 200, |q, r| {
        let (ix, delta) = (q[0].exp(), q[1].exp());
        r.clear();
        for ((&i, &f), &s) in p.current.iter().zip(&p.force).zip(&p.scale) {
            r.push((knee_force(a, ix, delta, i) - f) / s);
        }
        true
    });
    match fit {
        Some(f) => (f.params[0].exp(), f.params[1].exp()),
        None => (ix0, delta_start),
    }
}

/// Identifies k1, k2, k6, k7, F_max(0) and x_F from steady-state force data at three or more
/// gaps. Each gap needs points in the linear region; saturation must be seen at two or more.
pub fn identify_force(samples: &[ForceSample]) -> Result<ForceFit, IdentifyError> {
    const D: &str = "force";
    let mut rows = Vec::with_capacity(samples.len());
    for (index, s) in samples.iter().enumerate() {
        let gap = non_negative(D, index, "gap_m", s.gap_m)?;
        let current = finite(D, index, "current_a", s.current_a)?.abs();
        let force = finite(D, index, "force_n", s.force_n)?;
        if current > 0.0 {
            rows.push((gap, current, force));
        }
    }
    if rows.len() < 15 {
        return Err(too_few(
            "force data (non-zero currents)",
            rows.len(),
            15,
            "three or more gaps with five or more currents each",
        ));
    }
    rows.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    // Cluster gaps.
    let mut groups: Vec<Vec<(f64, f64, f64)>> = Vec::new();
    for r in rows {
        match groups.last_mut() {
            Some(g) if (r.0 - g[0].0).abs() <= GAP_TOLERANCE_M => g.push(r),
            _ => groups.push(vec![r]),
        }
    }
    if groups.len() < 3 {
        return Err(too_few(
            "force data",
            groups.len(),
            3,
            "distinct gaps (k1, k2 and the saturation laws are regressions over the gap)",
        ));
    }
    let mut gaps = Vec::with_capacity(groups.len());
    for g in &groups {
        let gap = g.iter().map(|r| r.0).sum::<f64>() / g.len() as f64;
        let mut pts: Vec<(f64, f64)> = g.iter().map(|r| (r.1, r.2)).collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        if pts.len() < 3 {
            return Err(too_few(
                format!("force data at gap {:.4} mm", gap * 1e3),
                pts.len(),
                3,
                "currents per gap (a linear-region law needs at least 3)",
            ));
        }
        let fabs = pts.iter().map(|p| p.1.abs()).fold(0.0, f64::max);
        if fabs <= 0.0 {
            return Err(IdentifyError::Unidentifiable {
                what: "force data",
                detail: format!("every force at gap {:.4} mm is zero", gap * 1e3),
            });
        }
        let floor = 2e-3 * fabs;
        gaps.push(GapPoints {
            gap,
            current: pts.iter().map(|p| p.0).collect(),
            force: pts.iter().map(|p| p.1).collect(),
            scale: pts.iter().map(|p| p.1.abs() + floor).collect(),
        });
    }
    let curves: Vec<GapCurve> = gaps.iter().map(fit_gap_free).collect::<Result<_, _>>()?;

    // k1, k2: the paper's regression of sqrt(i^2 / 2F) = (k2 + x) / sqrt(k1) on the gap,
    // relative weights (the force noise scales with the force).
    let mut a_rows = Vec::new();
    let mut b = Vec::new();
    for (p, c) in gaps.iter().zip(&curves) {
        let limit = c.knee.map_or(f64::INFINITY, |k| k.0);
        for (&i, &f) in p.current.iter().zip(&p.force) {
            if i <= limit && f > 0.0 {
                let y = (i * i / (2.0 * f)).sqrt();
                a_rows.extend_from_slice(&[1.0 / y, p.gap / y]);
                b.push(1.0);
            }
        }
    }
    let coef = least_squares(&a_rows, 2, &b).ok_or_else(|| IdentifyError::Unidentifiable {
        what: "force linear region",
        detail: "the regression of sqrt(i^2/2F) on the gap is singular".into(),
    })?;
    let (c0, c1) = (coef[0], coef[1]);
    if !positive(c1) {
        return Err(IdentifyError::Unidentifiable {
            what: "force linear region",
            detail: format!(
                "sqrt(i^2/2F) does not grow with the gap (slope {c1:.4e} sqrt(1/(H m))); expected \
                 the force to fall as the gap opens"
            ),
        });
    }
    let k1 = 1.0 / (c1 * c1);
    let k2 = c0 / c1;
    if !positive(k2) {
        return Err(IdentifyError::Unidentifiable {
            what: "force linear region",
            detail: format!(
                "the regression of sqrt(i^2/2F) on the gap gives k2 = {k2:.4e} m, expected > 0; \
                 measure closer to the seat"
            ),
        });
    }

    // Per-gap onset and limit with a from (k1, k2).
    let mut knees = Vec::new();
    let mut fits = Vec::with_capacity(gaps.len());
    for (p, c) in gaps.iter().zip(&curves) {
        let d = k2 + p.gap;
        let a = k1 / (2.0 * d * d);
        let knee = c.knee.map(|k| fit_gap_fixed_a(p, a, k));
        let sse = p.sse(a, knee);
        if let Some((ix, delta)) = knee {
            knees.push((p.gap, ix, a * ix * ix + delta));
        }
        let limit = knee.map_or(f64::INFINITY, |k| k.0);
        fits.push(ForceGapFit {
            gap_m: p.gap,
            points: p.len(),
            linear_points: p.current.iter().filter(|&&i| i <= limit).count(),
            saturation_current_a: knee.map(|k| k.0),
            force_max_n: knee.map(|(ix, delta)| a * ix * ix + delta),
            rms_relative_residual: (sse / p.len() as f64).sqrt(),
        });
    }
    if knees.len() < 2 {
        return Err(too_few(
            "force data with saturation",
            knees.len(),
            2,
            "gaps where the force visibly saturates (needed for k6, k7 and F_max(x)); measure \
             to higher currents",
        ));
    }

    // i_x = k6 + k7 x, relative weights (the onset is known to a fraction of itself).
    let mut a_rows = Vec::new();
    let mut b = Vec::new();
    for &(x, ix, _) in &knees {
        a_rows.extend_from_slice(&[1.0 / ix, x / ix]);
        b.push(1.0);
    }
    let onset = least_squares(&a_rows, 2, &b).ok_or_else(|| IdentifyError::Unidentifiable {
        what: "saturation onset",
        detail: "the regression of i_x on the gap is singular".into(),
    })?;
    let (k6, k7) = (onset[0], onset[1]);
    if !positive(k6) || k7.is_nan() || k7 < 0.0 {
        return Err(IdentifyError::Unidentifiable {
            what: "saturation onset",
            detail: format!(
                "i_x = k6 + k7 x regression gives k6 = {k6:.4e} A, k7 = {k7:.4e} A/m; expected \
                 k6 > 0 and k7 >= 0 (onsets: {})",
                knees
                    .iter()
                    .map(|k| format!("{:.3} A at {:.3} mm", k.1, k.0 * 1e3))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        });
    }

    // F_max(x) = F0 / (1 + x/x_F)^2, i.e. 1/sqrt(F_max) = c0 + c1 x with x_F = c0/c1. The gap is
    // centred so the fit stays well conditioned when x_F >> the travel (F_max nearly flat).
    let mut notes = Vec::new();
    let xm = knees.iter().map(|k| k.0).sum::<f64>() / knees.len() as f64;
    let mut a_rows = Vec::new();
    let mut b = Vec::new();
    for &(x, _, fmax) in &knees {
        let y = 1.0 / fmax.sqrt();
        a_rows.extend_from_slice(&[1.0 / y, (x - xm) / y]);
        b.push(1.0);
    }
    let lim = least_squares(&a_rows, 2, &b).ok_or_else(|| IdentifyError::Unidentifiable {
        what: "saturated force limit",
        detail: "the regression of 1/sqrt(F_max) on the gap is singular".into(),
    })?;
    let (c1, c0) = (lim[1], lim[0] - lim[1] * xm);
    let (force_max_at_seat_n, force_max_gap_m) = if c0 > 0.0 && c1 > c0 * 1.0 {
        (1.0 / (c0 * c0), c0 / c1)
    } else {
        // Flat or rising F_max: take the flattest allowed law and refit its level.
        let xf = 1.0;
        let (mut num, mut den) = (0.0, 0.0);
        for &(x, _, fmax) in &knees {
            let w = (1.0 + x / xf).powi(-2);
            num += w * fmax;
            den += w * w;
        }
        notes.push(format!(
            "F_max barely changes over the measured gaps: force_max_gap_m set to the largest \
             allowed {xf} m (fitted slope {c1:.3e}, intercept {c0:.3e})"
        ));
        (num / den, xf)
    };
    Ok(ForceFit {
        k1_h_m: k1,
        k2_m: k2,
        k6_a: k6,
        k7_a_per_m: k7,
        force_max_at_seat_n,
        force_max_gap_m,
        gaps: fits,
        notes,
    })
}

// ---------------------------------------------------------------------------------------------
// 2. Spring
// ---------------------------------------------------------------------------------------------

/// Spring stiffness as the slope of force over compression (intercept = preload).
pub fn identify_spring(samples: &[SpringSample]) -> Result<SpringFit, IdentifyError> {
    const D: &str = "spring";
    if samples.len() < 3 {
        return Err(too_few(
            "spring data",
            samples.len(),
            3,
            "compressions for a slope with a preload",
        ));
    }
    let mut a = Vec::new();
    let mut b = Vec::new();
    for (index, s) in samples.iter().enumerate() {
        let c = finite(D, index, "compression_m", s.compression_m)?;
        let f = finite(D, index, "force_n", s.force_n)?;
        a.extend_from_slice(&[1.0, c]);
        b.push(f);
    }
    let coef = least_squares(&a, 2, &b).ok_or_else(|| IdentifyError::Unidentifiable {
        what: "spring data",
        detail: "all compressions are equal: the slope is undefined".into(),
    })?;
    if !positive(coef[1]) {
        return Err(IdentifyError::Unidentifiable {
            what: "spring data",
            detail: format!(
                "the force does not grow with compression (slope {:.4e} N/m)",
                coef[1]
            ),
        });
    }
    let rms = (b
        .iter()
        .enumerate()
        .map(|(j, f)| (coef[0] + coef[1] * a[2 * j + 1] - f).powi(2))
        .sum::<f64>()
        / b.len() as f64)
        .sqrt();
    Ok(SpringFit {
        spring_n_per_m: coef[1],
        preload_n: coef[0],
        rms_residual_n: rms,
    })
}

// ---------------------------------------------------------------------------------------------
// 3. Free oscillation
// ---------------------------------------------------------------------------------------------

/// Checks a time column: finite, strictly increasing, uniform within 1 %. Returns the interval.
fn uniform_interval(data: &'static str, times: &[f64]) -> Result<f64, IdentifyError> {
    for (index, &t) in times.iter().enumerate() {
        finite(data, index, "time_s", t)?;
    }
    let mut dts: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    for (index, &dt) in dts.iter().enumerate() {
        if !positive(dt) {
            return Err(IdentifyError::Sampling {
                data,
                index: index + 1,
                detail: format!(
                    "time_s = {} does not increase (previous sample {})",
                    times[index + 1],
                    times[index]
                ),
            });
        }
    }
    dts.sort_by(f64::total_cmp);
    let h = dts[dts.len() / 2];
    for (index, w) in times.windows(2).enumerate() {
        let dt = w[1] - w[0];
        if (dt - h).abs() > 0.01 * h {
            return Err(IdentifyError::Sampling {
                data,
                index: index + 1,
                detail: format!(
                    "sampling interval {dt:.6e} s differs from the median {h:.6e} s by more than \
                     1 % (a uniformly sampled record is expected)"
                ),
            });
        }
    }
    Ok(h)
}

/// Identifies m, k_b and F_f from a free oscillation with coils off, given the stiffness k_s
/// of each spring: least squares of m a + k_b v + F_f sign(v) - 2 k_s z_0 = -2 k_s z, with a
/// and v from a quartic Savitzky-Golay fit over 1/8 of a period (short enough that the
/// smoothing bias on a sinusoid is ~1e-4, long enough to average micrometre noise).
pub fn identify_mechanics(
    samples: &[PositionSample],
    spring_n_per_m: f64,
) -> Result<MechanicalFit, IdentifyError> {
    const D: &str = "oscillation";
    if !(spring_n_per_m.is_finite() && spring_n_per_m > 0.0) {
        return Err(IdentifyError::Unidentifiable {
            what: "spring stiffness",
            detail: format!("k_s = {spring_n_per_m} N/m, expected a finite value > 0"),
        });
    }
    const MIN: usize = 200;
    if samples.len() < MIN {
        return Err(too_few(
            "oscillation record",
            samples.len(),
            MIN,
            "samples (two periods or more)",
        ));
    }
    let times: Vec<f64> = samples.iter().map(|s| s.time_s).collect();
    let h = uniform_interval(D, &times)?;
    let mut z = Vec::with_capacity(samples.len());
    for (index, s) in samples.iter().enumerate() {
        z.push(finite(D, index, "position_m", s.position_m)?);
    }
    let n = z.len();
    // Period from mean crossings with hysteresis (robust to noise).
    let mean = z.iter().sum::<f64>() / n as f64;
    let (lo, hi) = z
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, u), &v| {
            (l.min(v), u.max(v))
        });
    let band = 0.1 * 0.5 * (hi - lo);
    let mut state = 0i8;
    let mut flips = Vec::new();
    for (j, &v) in z.iter().enumerate() {
        let s = if v - mean > band {
            1
        } else if v - mean < -band {
            -1
        } else {
            state
        };
        if s != state && state != 0 {
            flips.push(j as f64 * h);
        }
        if s != 0 {
            state = s;
        }
    }
    if flips.len() < 3 || !positive(band) {
        return Err(IdentifyError::Unidentifiable {
            what: "oscillation record",
            detail: format!(
                "{} mean crossings found, at least 3 (one and a half periods) are needed; is the \
                 armature oscillating?",
                flips.len()
            ),
        });
    }
    let period = 2.0 * (flips[flips.len() - 1] - flips[0]) / (flips.len() - 1) as f64;
    let half = ((period / (16.0 * h)).round() as usize).clamp(3, n / 8);
    let wz = savitzky_golay(half, 4, 0, h);
    let wv = savitzky_golay(half, 4, 1, h);
    let wa = savitzky_golay(half, 4, 2, h);
    let mut rows = Vec::new();
    let mut target = Vec::new();
    let mut filtered = Vec::with_capacity(n);
    for c in half..n - half {
        let window = &z[c - half..=c + half];
        let dot = |w: &[f64]| w.iter().zip(window).map(|(a, b)| a * b).sum::<f64>();
        filtered.push((dot(&wz), dot(&wv), dot(&wa)));
    }
    let vmax = filtered.iter().map(|f| f.1.abs()).fold(0.0, f64::max);
    // Near the turning points sign(v) is unresolved by the noise; a stuck tail has no motion.
    for &(zf, vf, af) in &filtered {
        if vf.abs() > 0.02 * vmax {
            rows.extend_from_slice(&[af, vf, vf.signum(), 1.0]);
            target.push(-2.0 * spring_n_per_m * zf);
        }
    }
    if target.len() < 50 {
        return Err(too_few(
            "oscillation record (moving samples)",
            target.len(),
            50,
            "samples with clear motion after smoothing",
        ));
    }
    let coef = least_squares(&rows, 4, &target).ok_or_else(|| IdentifyError::Unidentifiable {
        what: "oscillation record",
        detail:
            "the regression of the spring force on acceleration, velocity and sign(v) is singular"
                .into(),
    })?;
    let (mass0, damping0, friction0, c) = (coef[0], coef[1], coef[2], coef[3]);
    if !positive(mass0) {
        return Err(IdentifyError::Unidentifiable {
            what: "oscillation record",
            detail: format!("the fitted mass is {mass0:.4e} kg, expected > 0"),
        });
    }
    // Refinement: the derivative regression has both a smoothing bias and the noise of a
    // second derivative; the decay envelope that separates k_b from F_f is better read by
    // fitting the exact solution (damped half-cycles about +-F_f/2k_s) to the positions.
    let ks2 = 2.0 * spring_n_per_m;
    // Initial state at the first filtered sample (`half` <= n/8, so there is one).
    let (z_start, v_start, _) = filtered[0];
    let t_fit = &times[half..];
    let z_fit = &z[half..];
    let start = [mass0, damping0, friction0, -c / ks2, z_start, v_start];
    let scale = [
        mass0,
        damping0.abs() + mass0,
        friction0.abs() + 1.0,
        1e-3,
        1e-3,
        1.0,
    ];
    let steps: Vec<f64> = scale.iter().map(|s| 1e-7 * s).collect();
    let mut model = Vec::with_capacity(t_fit.len());
    let fit = levenberg_marquardt(&start, &steps, 100, |q, r| {
        if !coulomb_oscillation(q[0], q[1], q[2], ks2, q[3], q[4], q[5], t_fit, &mut model) {
            return false;
        }
        r.clear();
        r.extend(model.iter().zip(z_fit).map(|(m, z)| m - z));
        true
    });
    let q = fit.map_or(start.to_vec(), |f| f.params);
    let (mass, mut damping, mut friction, offset) = (q[0], q[1], q[2], q[3]);
    let rms = if coulomb_oscillation(q[0], q[1], q[2], ks2, q[3], q[4], q[5], t_fit, &mut model) {
        (model
            .iter()
            .zip(z_fit)
            .map(|(m, z)| (m - z).powi(2))
            .sum::<f64>()
            / z_fit.len() as f64)
            .sqrt()
    } else {
        f64::NAN
    };
    if !positive(mass) {
        return Err(IdentifyError::Unidentifiable {
            what: "oscillation record",
            detail: format!("the fitted mass is {mass:.4e} kg, expected > 0"),
        });
    }
    let mut notes = Vec::new();
    if damping < 0.0 {
        notes.push(format!(
            "fitted damping {damping:.3e} N s/m < 0 (noise): set to 0"
        ));
        damping = 0.0;
    }
    if friction < 0.0 {
        notes.push(format!(
            "fitted Coulomb friction {friction:.3e} N < 0 (noise): set to 0"
        ));
        friction = 0.0;
    }
    Ok(MechanicalFit {
        mass_kg: mass,
        damping_n_s_per_m: damping,
        friction_n: friction,
        position_offset_m: offset,
        natural_frequency_hz: (ks2 / mass).sqrt() / (2.0 * std::f64::consts::PI),
        smoothing_half_window: half,
        samples_used: z_fit.len(),
        rms_residual_m: rms,
        notes,
    })
}

/// Positions at `times` of m z'' + k_b z' + F_f sign(z') + 2k_s (z - z_eq) = 0 (paper eq. 2, coils
/// off) from (`z0`, `v0`) at `times[0]`, exactly: between velocity reversals the motion is a
/// damped sinusoid about z_eq -+ F_f / 2k_s; at a reversal where the spring cannot overcome
/// F_f the armature sticks. `false` if the parameters do not oscillate (overdamped, m <= 0).
#[allow(clippy::too_many_arguments)]
fn coulomb_oscillation(
    m: f64,
    kb: f64,
    ff: f64,
    ks2: f64,
    z_eq: f64,
    z0: f64,
    v0: f64,
    times: &[f64],
    out: &mut Vec<f64>,
) -> bool {
    out.clear();
    if !positive(m) || times.is_empty() {
        return false;
    }
    let w2 = ks2 / m;
    let sigma = kb / (2.0 * m);
    let wd2 = w2 - sigma * sigma;
    if !positive(wd2) {
        return false;
    }
    let wd = wd2.sqrt();
    let (mut ts, mut zs, mut vs) = (times[0], z0, v0);
    let mut k = 0;
    while k < times.len() {
        let dir = if vs != 0.0 {
            vs.signum()
        } else {
            let spring = -ks2 * (zs - z_eq);
            if spring.abs() <= ff {
                // Stuck for good.
                out.extend(std::iter::repeat_n(zs, times.len() - k));
                return true;
            }
            spring.signum()
        };
        let e = z_eq - dir * ff / ks2;
        let c1 = zs - e;
        let c2 = (vs + sigma * c1) / wd;
        // v(tau) = exp(-sigma tau) (P cos(wd tau) - Q sin(wd tau)); next zero after tau = 0.
        let (p, q) = (vs, wd * c1 + sigma * c2);
        let phi = q.atan2(p);
        let mut x = (std::f64::consts::FRAC_PI_2 - phi).rem_euclid(std::f64::consts::PI);
        if x < 1e-9 {
            x += std::f64::consts::PI;
        }
        let tau_end = x / wd;
        let pos = |tau: f64| {
            let (sn, cs) = (wd * tau).sin_cos();
            e + (-sigma * tau).exp() * (c1 * cs + c2 * sn)
        };
        while k < times.len() && times[k] - ts <= tau_end {
            out.push(pos(times[k] - ts));
            k += 1;
        }
        zs = pos(tau_end);
        vs = 0.0;
        ts += tau_end;
    }
    true
}

// ---------------------------------------------------------------------------------------------
// 4. Circuit (blocked armature)
// ---------------------------------------------------------------------------------------------

/// Flux linkage of the coil with the armature blocked at `gap`: the integral of chi2 over the
/// current from 0 to `current` (eqs. 8-9) [Wb]. Odd in the current.
pub fn blocked_flux_linkage(m: &MagnetParams, gap: f64, current: f64) -> f64 {
    let a = current.abs();
    let lin = m.chi2_linear(gap);
    let ix = m.saturation_current(gap);
    let lam = if !m.saturation || a <= ix {
        lin * a
    } else {
        let lmin = m.chi2_min(gap);
        let k = m.chi2_decay_per_a;
        let s = a - ix;
        lin * ix + lmin * s + (lin - lmin) * (-(-k * s).exp_m1()) / k
    };
    lam.copysign(current)
}

/// Inverse of [`blocked_flux_linkage`]: the current at which the blocked coil links `flux`.
/// `None` if the parameters make the flux linkage non-monotonic (chi2 <= 0).
pub fn blocked_current(m: &MagnetParams, gap: f64, flux: f64) -> Option<f64> {
    let target = flux.abs();
    let lin = m.chi2_linear(gap);
    if !positive(lin) {
        return None;
    }
    let ix = m.saturation_current(gap);
    let lam_x = lin * ix;
    if !m.saturation || target <= lam_x {
        return Some((target / lin).copysign(flux));
    }
    let lmin = m.chi2_min(gap);
    let k = m.chi2_decay_per_a;
    if !(positive(lmin) && positive(k)) {
        return None;
    }
    let d = lin - lmin;
    // g(s) is monotonic and concave (convex if d < 0): Newton from the asymptote's root
    // converges monotonically without overshoot.
    let mut s = ((target - lam_x - d / k) / lmin).max(0.0);
    for _ in 0..100 {
        let e = (-k * s).exp();
        let g = lam_x + lmin * s + d * (-(-k * s).exp_m1()) / k - target;
        let step = g / (lmin + d * e);
        s = (s - step).max(0.0);
        if step.abs() <= 1e-14 * (s + ix) {
            break;
        }
    }
    Some((ix + s).copysign(flux))
}

/// Starts of the blocked-armature records: a new one wherever the gap changes.
fn circuit_records(samples: &[CircuitSample]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for j in 1..=samples.len() {
        if j == samples.len() || (samples[j].gap_m - samples[start].gap_m).abs() > GAP_TOLERANCE_M {
            out.push(start..j);
            start = j;
        }
    }
    out
}

/// One record prepared for the fit: flux integrals at every sample.
struct StepRecord {
    gap: f64,
    range: std::ops::Range<usize>,
    current: Vec<f64>,
    /// Integral of V dt from the record start [V s].
    volt_int: Vec<f64>,
    /// Integral of i dt from the record start [A s].
    curr_int: Vec<f64>,
    onset: f64,
    peak: f64,
}

/// Identifies r, k3, chi2_min(0), x_L and the decay of eq. 9 from blocked-armature voltage
/// steps, with k1, k2, k6, k7 from the force fit. Each record is a run of samples at one gap
/// starting de-energised; the steps must saturate the coil at two or more gaps.
pub fn identify_circuit(
    samples: &[CircuitSample],
    force: &ForceFit,
) -> Result<CircuitFit, IdentifyError> {
    const D: &str = "circuit";
    for (index, s) in samples.iter().enumerate() {
        finite(D, index, "time_s", s.time_s)?;
        non_negative(D, index, "gap_m", s.gap_m)?;
        finite(D, index, "voltage_v", s.voltage_v)?;
        finite(D, index, "current_a", s.current_a)?;
    }
    let base = MagnetParams {
        k1_h_m: force.k1_h_m,
        k2_m: force.k2_m,
        k6_a: force.k6_a,
        k7_a_per_m: force.k7_a_per_m,
        saturation: true,
        ..MagnetParams::default()
    };
    const MIN: usize = 50;
    let mut records = Vec::new();
    for range in circuit_records(samples) {
        let rec = &samples[range.clone()];
        let gap = rec[0].gap_m;
        if rec.len() < MIN {
            return Err(too_few(
                format!(
                    "circuit record at gap {:.4} mm (samples {}..{})",
                    gap * 1e3,
                    range.start,
                    range.end - 1
                ),
                rec.len(),
                MIN,
                "samples per blocked-armature step (a record is a run of samples with the same gap_m)",
            ));
        }
        for (k, w) in rec.windows(2).enumerate() {
            if !positive(w[1].time_s - w[0].time_s) {
                return Err(IdentifyError::Sampling {
                    data: D,
                    index: range.start + k + 1,
                    detail: format!(
                        "time_s = {} does not increase within the record at gap {:.4} mm",
                        w[1].time_s,
                        gap * 1e3
                    ),
                });
            }
        }
        let peak = rec.iter().map(|s| s.current_a.abs()).fold(0.0, f64::max);
        if !positive(peak) || rec[0].current_a.abs() > 0.1 * peak {
            return Err(IdentifyError::Sampling {
                data: D,
                index: range.start,
                detail: format!(
                    "the record at gap {:.4} mm starts at {} A with a peak of {peak} A; a \
                     blocked-armature step must start de-energised (|i| below 10 % of the peak)",
                    gap * 1e3,
                    rec[0].current_a
                ),
            });
        }
        let mut volt_int = vec![0.0; rec.len()];
        let mut curr_int = vec![0.0; rec.len()];
        for k in 1..rec.len() {
            let dt = rec[k].time_s - rec[k - 1].time_s;
            volt_int[k] = volt_int[k - 1] + 0.5 * dt * (rec[k].voltage_v + rec[k - 1].voltage_v);
            curr_int[k] = curr_int[k - 1] + 0.5 * dt * (rec[k].current_a + rec[k - 1].current_a);
        }
        records.push(StepRecord {
            gap,
            range,
            current: rec.iter().map(|s| s.current_a).collect(),
            volt_int,
            curr_int,
            onset: base.saturation_current(gap),
            peak,
        });
    }
    if records.is_empty() {
        return Err(too_few(
            "circuit data",
            0,
            MIN,
            "samples of blocked-armature steps",
        ));
    }
    let saturated = |r: &StepRecord| {
        r.current
            .iter()
            .filter(|i| i.abs() > 1.05 * r.onset)
            .count()
            >= 10
    };
    let mut sat_gaps: Vec<f64> = records
        .iter()
        .filter(|r| saturated(r))
        .map(|r| r.gap)
        .collect();
    sat_gaps.dedup_by(|a, b| (*a - *b).abs() <= GAP_TOLERANCE_M);
    if sat_gaps.len() < 2 {
        return Err(too_few(
            "circuit data with saturation",
            sat_gaps.len(),
            2,
            "gaps where the current exceeds the saturation onset i_x = k6 + k7 x (needed for \
             chi2_min(x)); step to higher voltages at small gaps",
        ));
    }

    // Starting values. r: steady state at the end of each record.
    let mut rs = Vec::new();
    for (r, rec) in records.iter().zip(circuit_records(samples)) {
        let tail = &samples[rec.end - (rec.len() / 10).max(1)..rec.end];
        let v = tail.iter().map(|s| s.voltage_v).sum::<f64>();
        let i = tail.iter().map(|s| s.current_a).sum::<f64>();
        if i.abs() > 0.5 * r.peak {
            rs.push(v / i);
        }
    }
    rs.retain(|r| *r > 0.0);
    rs.sort_by(f64::total_cmp);
    let r0 = rs
        .get(rs.len() / 2)
        .copied()
        .ok_or_else(|| IdentifyError::Unidentifiable {
            what: "circuit data",
            detail: "no record settles to a steady current, so the resistance is unknown; record \
                 each step until the current is constant"
                .into(),
        })?;
    let flux = |r: &StepRecord, k: usize, res: f64| r.volt_int[k] - res * r.curr_int[k];
    // k3: chi2_lin = k1/(k2+x) - k3 from the unsaturated part, weighted to large gaps where
    // the k1 term (and its error) is small.
    let (mut num, mut den) = (0.0, 0.0);
    for r in &records {
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for (k, &i) in r.current.iter().enumerate() {
            if i.abs() < 0.8 * r.onset && i.abs() > 0.2 * r.peak.min(r.onset) {
                sxy += flux(r, k, r0) * i;
                sxx += i * i;
            }
        }
        if sxx > 0.0 {
            let kx = base.k1_h_m / (base.k2_m + r.gap);
            let w = 1.0 / (kx * kx);
            num += w * (kx - sxy / sxx);
            den += w;
        }
    }
    let k3_0 = if den > 0.0 { num / den } else { 0.0 };
    // chi2_min(x): slope of flux over current high in the saturated range.
    let mut lmins = Vec::new();
    for r in records.iter().filter(|r| saturated(r)) {
        let cut = r.onset + 0.5 * (r.peak - r.onset);
        let mut a = Vec::new();
        let mut b = Vec::new();
        for (k, &i) in r.current.iter().enumerate() {
            if i.abs() > cut {
                a.extend_from_slice(&[1.0, i.abs()]);
                b.push(flux(r, k, r0).abs());
            }
        }
        if let Some(c) = least_squares(&a, 2, &b) {
            if c[1] > 0.0 {
                lmins.push((r.gap, c[1], c[0]));
            }
        }
    }
    let (cmin0, xl0) = {
        let mut a = Vec::new();
        let mut b = Vec::new();
        for &(x, l, _) in &lmins {
            a.extend_from_slice(&[1.0, x]);
            b.push(1.0 / l);
        }
        match least_squares(&a, 2, &b) {
            Some(c) if c[0] > 0.0 && c[1] > 0.0 => (1.0 / c[0], c[0] / c[1]),
            Some(c) if c[0] > 0.0 => (1.0 / c[0], 1e-3),
            _ => (0.05, 1e-3),
        }
    };
    // Decay k: the saturated flux is offset by (chi2_lin - chi2_min)(i_x + 1/k).
    let k0 = lmins
        .iter()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .and_then(|&(x, l, c)| {
            let lin = base.k1_h_m / (base.k2_m + x) - k3_0;
            let ix = base.saturation_current(x);
            let inv = c / (lin - l) - ix;
            (inv > 0.0).then(|| 1.0 / inv)
        })
        .unwrap_or(10.0 / base.saturation_current(0.0))
        .clamp(1e-2, 1e5);

    // Output-error fit in current: i_model = Lambda^-1(x, integral of V - r i).
    const PER_RECORD: usize = 2500;
    let strides: Vec<usize> = records
        .iter()
        .map(|r| r.current.len().div_ceil(PER_RECORD))
        .collect();
    let magnet = |q: &[f64]| MagnetParams {
        resistance_ohm: q[0],
        k3_h: q[1],
        chi2_min_at_seat_h: q[2].exp(),
        chi2_min_gap_m: q[3].exp(),
        chi2_decay_per_a: q[4].exp(),
        ..base
    };
    let in_bounds = |q: &[f64]| {
        q[0] > 0.0
            && (1e-6f64.ln()..=100f64.ln()).contains(&q[2])
            && (1e-6f64.ln()..=0.0).contains(&q[3])
            && (1e-3f64.ln()..=1e5f64.ln()).contains(&q[4])
    };
    let residuals = |q: &[f64], out: &mut Vec<f64>| {
        out.clear();
        if !in_bounds(q) {
            return false;
        }
        let m = magnet(q);
        for (r, &stride) in records.iter().zip(&strides) {
            for k in (0..r.current.len()).step_by(stride) {
                match blocked_current(&m, r.gap, flux(r, k, q[0])) {
                    Some(i) => out.push(i - r.current[k]),
                    None => return false,
                }
            }
        }
        true
    };
    let start = [
        r0,
        k3_0,
        cmin0.clamp(1e-5, 50.0).ln(),
        xl0.clamp(1e-5, 0.5).ln(),
        k0.ln(),
    ];
    let steps = [1e-7 * r0, 1e-8, 1e-6, 1e-6, 1e-6];
    let fit = levenberg_marquardt(&start, &steps, 100, residuals).ok_or_else(|| {
        IdentifyError::Unidentifiable {
            what: "circuit data",
            detail: format!(
                "the flux-linkage model cannot be evaluated at the starting values (r = {r0:.4} \
                 ohm, k3 = {k3_0:.4e} H): chi2_lin = k1/(k2+x) - k3 must stay positive"
            ),
        }
    })?;
    let q = fit.params;
    let m = magnet(&q);
    let mut fits = Vec::with_capacity(records.len());
    for r in &records {
        let sse: f64 = (0..r.current.len())
            .map(|k| {
                blocked_current(&m, r.gap, flux(r, k, q[0]))
                    .map_or(f64::INFINITY, |i| (i - r.current[k]).powi(2))
            })
            .sum();
        fits.push(CircuitRecordFit {
            gap_m: r.gap,
            first_sample: r.range.start,
            samples: r.current.len(),
            peak_current_a: r.peak,
            saturated: saturated(r),
            rms_residual_a: (sse / r.current.len() as f64).sqrt(),
        });
    }
    let mut notes = Vec::new();
    if m.chi2_decay_per_a > 0.99e5 {
        notes.push(format!(
            "the chi2 knee is sharper than the circuit data resolve: chi2_decay_per_a stopped at \
             its bound {:.3e} 1/A",
            m.chi2_decay_per_a
        ));
    }
    if m.chi2_min_gap_m > 0.99 {
        notes.push(format!(
            "chi2_min barely changes with the gap: chi2_min_gap_m stopped at its bound {:.3} m",
            m.chi2_min_gap_m
        ));
    }
    Ok(CircuitFit {
        resistance_ohm: m.resistance_ohm,
        k3_h: m.k3_h,
        chi2_min_at_seat_h: m.chi2_min_at_seat_h,
        chi2_min_gap_m: m.chi2_min_gap_m,
        chi2_decay_per_a: m.chi2_decay_per_a,
        records: fits,
        notes,
    })
}

// ---------------------------------------------------------------------------------------------
// 5. Synthetic data
// ---------------------------------------------------------------------------------------------

/// Measurement noise of the synthetic bench (Gaussian, standard deviations).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoiseLevels {
    /// Load cell, relative to the reading.
    pub force_relative: f64,
    /// Load cell, absolute [N].
    pub force_n: f64,
    /// Spring rig force [N].
    pub spring_force_n: f64,
    /// Position sensor [m].
    pub position_m: f64,
    /// Current transducer [A].
    pub current_a: f64,
    /// Voltage measurement [V].
    pub voltage_v: f64,
}

impl NoiseLevels {
    /// A realistic bench: 0.5 % + 0.2 N load cell, 3 um position, 5 mA current, 50 mV voltage.
    pub const REALISTIC: NoiseLevels = NoiseLevels {
        force_relative: 5e-3,
        force_n: 0.2,
        spring_force_n: 1.0,
        position_m: 3e-6,
        current_a: 5e-3,
        voltage_v: 0.05,
    };
    /// Exact data.
    pub const NONE: NoiseLevels = NoiseLevels {
        force_relative: 0.0,
        force_n: 0.0,
        spring_force_n: 0.0,
        position_m: 0.0,
        current_a: 0.0,
        voltage_v: 0.0,
    };

    /// Every level multiplied by `factor`.
    pub fn scaled(self, factor: f64) -> Self {
        Self {
            force_relative: self.force_relative * factor,
            force_n: self.force_n * factor,
            spring_force_n: self.spring_force_n * factor,
            position_m: self.position_m * factor,
            current_a: self.current_a * factor,
            voltage_v: self.voltage_v * factor,
        }
    }
}

/// The synthetic bench programme: which gaps, currents, records.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthesisPlan {
    pub noise: NoiseLevels,
    /// Gaps of the steady-state force curves [m] (within the travel 2 z_0).
    pub force_gaps_m: Vec<f64>,
    /// Currents per gap below the onset (0.15 .. 0.95 i_x).
    pub force_points_linear: usize,
    /// Currents per gap above the onset (i_x + 0.3/k_i .. i_x + 6/k_i): the bench operator
    /// raises the current until the force stops growing.
    pub force_points_saturated: usize,
    /// Spring compressions [m].
    pub spring_compressions_m: Vec<f64>,
    pub spring_preload_n: f64,
    /// Initial displacement of the free oscillation [m].
    pub oscillation_amplitude_m: f64,
    pub oscillation_duration_s: f64,
    pub oscillation_sample_hz: f64,
    /// Gaps of the blocked-armature steps [m].
    pub circuit_gaps_m: Vec<f64>,
    pub circuit_sample_hz: f64,
    /// A step record ends when the current has settled (plus a quarter), or at this length [s].
    pub circuit_max_duration_s: f64,
    /// Integration method of the simulated dynamic experiments.
    pub method: Method,
}

impl Default for SynthesisPlan {
    fn default() -> Self {
        let mm = |v: &[f64]| v.iter().map(|x| x * 1e-3).collect();
        Self {
            noise: NoiseLevels::REALISTIC,
            force_gaps_m: mm(&[0.0, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 6.0, 8.0]),
            force_points_linear: 8,
            force_points_saturated: 8,
            spring_compressions_m: mm(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0]),
            spring_preload_n: 150.0,
            oscillation_amplitude_m: 3.5e-3,
            oscillation_duration_s: 0.08,
            oscillation_sample_hz: 100_000.0,
            circuit_gaps_m: mm(&[0.0, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0]),
            circuit_sample_hz: 50_000.0,
            circuit_max_duration_s: 0.3,
            method: Method::DormandPrince {
                tolerance: 1e-9,
                max_step_s: 10e-6,
            },
        }
    }
}

/// The four synthetic data sets.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SyntheticData {
    pub force: Vec<ForceSample>,
    pub spring: Vec<SpringSample>,
    pub oscillation: Vec<PositionSample>,
    pub circuit: Vec<CircuitSample>,
}

impl SyntheticData {
    /// The measurements [`identify`] takes, with k_s from the spring data.
    pub fn measurements(&self, spring_n_per_m: f64) -> Measurements<'_> {
        Measurements {
            force: &self.force,
            oscillation: &self.oscillation,
            circuit: &self.circuit,
            spring_n_per_m,
        }
    }
}

fn plan_check(
    field: &'static str,
    value: f64,
    ok: bool,
    expected: &'static str,
) -> Result<(), IdentifyError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(IdentifyError::BadPlan {
            field,
            value,
            expected,
        })
    }
}

/// Gaussian noise source; a zero level gives exact values.
struct Noise(ChaCha8Rng);

impl Noise {
    fn new(seed: u64, stream: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        Self(rng)
    }

    fn add(&mut self, value: f64, sigma: f64) -> f64 {
        match Normal::new(0.0, sigma) {
            Ok(d) if sigma > 0.0 => value + d.sample(&mut self.0),
            _ => value,
        }
    }
}

/// Simulates the four bench experiments on `params` and adds seeded noise: force from the
/// magnet law, spring from k_s, the free oscillation and the blocked-armature steps from the
/// plant simulator ([`Actuator`]). Same seed, same data.
pub fn synthesize(
    params: &ActuatorParams,
    plan: &SynthesisPlan,
    seed: u64,
) -> Result<SyntheticData, IdentifyError> {
    params.validate()?;
    let travel = 2.0 * params.mechanical.half_travel_m;
    for &g in plan.force_gaps_m.iter().chain(&plan.circuit_gaps_m) {
        plan_check(
            "gap_m",
            g,
            (0.0..=travel).contains(&g),
            "within the travel 0..=2 z_0",
        )?;
    }
    let nz = &plan.noise;
    for (f, v) in [
        ("noise.force_relative", nz.force_relative),
        ("noise.force_n", nz.force_n),
        ("noise.spring_force_n", nz.spring_force_n),
        ("noise.position_m", nz.position_m),
        ("noise.current_a", nz.current_a),
        ("noise.voltage_v", nz.voltage_v),
    ] {
        plan_check(f, v, v >= 0.0, ">= 0")?;
    }
    let z0 = params.mechanical.half_travel_m;
    plan_check(
        "oscillation_amplitude_m",
        plan.oscillation_amplitude_m,
        plan.oscillation_amplitude_m.abs() < z0 && plan.oscillation_amplitude_m != 0.0,
        "non-zero and inside the half travel",
    )?;
    for (f, v) in [
        ("oscillation_duration_s", plan.oscillation_duration_s),
        ("oscillation_sample_hz", plan.oscillation_sample_hz),
        ("circuit_sample_hz", plan.circuit_sample_hz),
        ("circuit_max_duration_s", plan.circuit_max_duration_s),
    ] {
        plan_check(f, v, v > 0.0, "> 0")?;
    }
    let mag = &params.magnet;
    let mut data = SyntheticData::default();

    let mut noise = Noise::new(seed, 1);
    for &x in &plan.force_gaps_m {
        let ix = mag.saturation_current(x);
        let ki = mag.force_saturation_rate(x);
        let nl = plan.force_points_linear;
        let mut currents: Vec<f64> = (0..nl)
            .map(|j| ix * (0.15 + 0.8 * j as f64 / (nl.max(2) - 1) as f64))
            .collect();
        let ns = plan.force_points_saturated;
        currents.extend((0..ns).map(|j| ix + (0.3 + 5.7 * j as f64 / (ns.max(2) - 1) as f64) / ki));
        for i in currents {
            let f = mag.force(x, i);
            let sigma = (nz.force_relative * f).hypot(nz.force_n);
            data.force.push(ForceSample {
                gap_m: x,
                current_a: i,
                force_n: noise.add(f, sigma),
            });
        }
    }

    let mut noise = Noise::new(seed, 2);
    for &c in &plan.spring_compressions_m {
        let f = plan.spring_preload_n + params.mechanical.spring_n_per_m * c;
        data.spring.push(SpringSample {
            compression_m: c,
            force_n: noise.add(f, nz.spring_force_n),
        });
    }

    let mut noise = Noise::new(seed, 3);
    let bench = Bench {
        method: plan.method,
        sample_s: 1.0 / plan.oscillation_sample_hz,
        ..Bench::new(*params)
    };
    let osc = free_oscillation(
        &bench,
        &FreeOscillationSetup {
            amplitude_m: plan.oscillation_amplitude_m,
            duration_s: plan.oscillation_duration_s,
        },
    );
    data.oscillation = osc
        .trace
        .samples
        .iter()
        .map(|s| PositionSample {
            time_s: s.time_s,
            position_m: noise.add(s.position_m, nz.position_m),
        })
        .collect();

    let mut noise = Noise::new(seed, 4);
    let r = mag.resistance_ohm;
    let supply = params.driver.supply_v;
    let h = 1.0 / plan.circuit_sample_hz;
    // The fixture pins the armature: in the model, resting contact with an external force that
    // keeps it pressed (contact freezes the mechanics at the chosen position).
    let clamp = 4.0 * params.mechanical.spring_n_per_m * z0 + 1.0;
    for &x in &plan.circuit_gaps_m {
        let ix = mag.saturation_current(x);
        let target = (1.5 * ix).max(ix + 1.0).min(supply / r);
        let volts = r * target;
        let state = ActuatorState {
            position_m: z0 - x,
            contact: Contact::Seated(Seat::Upper),
            ..ActuatorState::free(z0 - x, 0.0)
        };
        let mut plant = Actuator::new(*params, state, plan.method);
        let input = PlantInput {
            voltage_upper_v: volts,
            voltage_lower_v: 0.0,
            gas_force_n: clamp,
            blowdown_tau_s: 0.0,
        };
        let mut settled_at: Option<f64> = None;
        loop {
            let s = plant.state;
            data.circuit.push(CircuitSample {
                time_s: s.time_s,
                gap_m: x,
                voltage_v: noise.add(volts, nz.voltage_v),
                current_a: noise.add(s.current_upper_a, nz.current_a),
            });
            if settled_at.is_none() && (s.current_upper_a - target).abs() < 2e-3 * target {
                settled_at = Some(s.time_s);
            }
            let end = settled_at.map_or(plan.circuit_max_duration_s, |t| 1.25 * t);
            if s.time_s + 0.5 * h >= end.min(plan.circuit_max_duration_s) {
                break;
            }
            plant.advance(h, &input);
        }
        debug_assert!(
            plant.state.contact == Contact::Seated(Seat::Upper) && plant.state.position_m == z0 - x,
            "the blocked armature must not move"
        );
    }
    Ok(data)
}

// ---------------------------------------------------------------------------------------------
// Numerics
// ---------------------------------------------------------------------------------------------

/// Least squares min |A c - b| (A row-major, `cols` columns) by Householder QR on unit-norm
/// columns. `None` if A is (numerically) rank deficient or not finite.
fn least_squares(a: &[f64], cols: usize, b: &[f64]) -> Option<Vec<f64>> {
    let rows = b.len();
    if rows < cols || a.len() != rows * cols {
        return None;
    }
    let mut m = a.to_vec();
    let mut rhs = b.to_vec();
    let mut scale = vec![0.0; cols];
    for (c, sc) in scale.iter_mut().enumerate() {
        let norm = (0..rows)
            .map(|r| m[r * cols + c].powi(2))
            .sum::<f64>()
            .sqrt();
        if !(norm.is_finite() && norm > 0.0) {
            return None;
        }
        *sc = norm;
        for r in 0..rows {
            m[r * cols + c] /= norm;
        }
    }
    for k in 0..cols {
        let norm = (k..rows)
            .map(|r| m[r * cols + k].powi(2))
            .sum::<f64>()
            .sqrt();
        if norm < 1e-11 {
            return None;
        }
        let alpha = if m[k * cols + k] > 0.0 { -norm } else { norm };
        let mut v: Vec<f64> = (k..rows).map(|r| m[r * cols + k]).collect();
        v[0] -= alpha;
        let vv: f64 = v.iter().map(|x| x * x).sum();
        if vv == 0.0 {
            continue;
        }
        for c in k..cols {
            let dot: f64 = v
                .iter()
                .enumerate()
                .map(|(j, vj)| vj * m[(k + j) * cols + c])
                .sum();
            let f = 2.0 * dot / vv;
            for (j, vj) in v.iter().enumerate() {
                m[(k + j) * cols + c] -= f * vj;
            }
        }
        let dot: f64 = v.iter().enumerate().map(|(j, vj)| vj * rhs[k + j]).sum();
        let f = 2.0 * dot / vv;
        for (j, vj) in v.iter().enumerate() {
            rhs[k + j] -= f * vj;
        }
    }
    let mut x = vec![0.0; cols];
    for k in (0..cols).rev() {
        let s = rhs[k] - ((k + 1)..cols).map(|c| m[k * cols + c] * x[c]).sum::<f64>();
        x[k] = s / m[k * cols + k];
    }
    for (xc, sc) in x.iter_mut().zip(&scale) {
        *xc /= sc;
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Solves the symmetric positive definite n x n system `a x = b` in place (Cholesky).
fn solve_spd(a: &mut [f64], n: usize, b: &mut [f64]) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !positive(d) {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i * n + k] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= a[k * n + i] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    b.iter().all(|v| v.is_finite())
}

/// Result of [`levenberg_marquardt`]: parameters and the sum of squared residuals.
struct LmFit {
    params: Vec<f64>,
    cost: f64,
}

/// Minimises the sum of squares of `residuals(p)` from `p0` (forward-difference Jacobian with
/// `steps`). `residuals` returns false where the model is undefined; such trial steps are
/// rejected. `None` if the start itself is undefined.
fn levenberg_marquardt(
    p0: &[f64],
    steps: &[f64],
    max_iter: usize,
    mut residuals: impl FnMut(&[f64], &mut Vec<f64>) -> bool,
) -> Option<LmFit> {
    let n = p0.len();
    let mut p = p0.to_vec();
    let mut r = Vec::new();
    if !residuals(&p, &mut r) {
        return None;
    }
    let sumsq = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>();
    let mut cost = sumsq(&r);
    if !cost.is_finite() {
        return None;
    }
    let m = r.len();
    let mut jac = vec![0.0; n * m];
    let mut trial = Vec::with_capacity(m);
    let mut lambda = 1e-3;
    for _ in 0..max_iter {
        for k in 0..n {
            let mut q = p.clone();
            let mut h = steps[k];
            q[k] += h;
            if !residuals(&q, &mut trial) || trial.len() != m {
                h = -h;
                q[k] = p[k] + h;
                if !residuals(&q, &mut trial) || trial.len() != m {
                    return Some(LmFit { params: p, cost });
                }
            }
            for j in 0..m {
                jac[k * m + j] = (trial[j] - r[j]) / h;
            }
        }
        let mut jtj = vec![0.0; n * n];
        let mut jtr = vec![0.0; n];
        for a in 0..n {
            let ja = &jac[a * m..(a + 1) * m];
            jtr[a] = ja.iter().zip(&r).map(|(x, y)| x * y).sum();
            for b in 0..=a {
                let jb = &jac[b * m..(b + 1) * m];
                let s: f64 = ja.iter().zip(jb).map(|(x, y)| x * y).sum();
                jtj[a * n + b] = s;
                jtj[b * n + a] = s;
            }
        }
        let mut accepted = None;
        for _ in 0..30 {
            let mut a = jtj.clone();
            for k in 0..n {
                a[k * n + k] += lambda * jtj[k * n + k].max(1e-300);
            }
            let mut d: Vec<f64> = jtr.iter().map(|x| -x).collect();
            if solve_spd(&mut a, n, &mut d) {
                let q: Vec<f64> = p.iter().zip(&d).map(|(x, y)| x + y).collect();
                if residuals(&q, &mut trial) && trial.len() == m {
                    let c = sumsq(&trial);
                    if c.is_finite() && c < cost {
                        accepted = Some((q, c));
                        lambda = (lambda / 3.0).max(1e-12);
                        break;
                    }
                }
            }
            lambda *= 4.0;
        }
        let Some((q, c)) = accepted else { break };
        let small = cost - c <= 1e-12 * cost;
        p = q;
        cost = c;
        std::mem::swap(&mut r, &mut trial);
        if small {
            break;
        }
    }
    Some(LmFit { params: p, cost })
}

/// Savitzky-Golay weights for the `deriv`-th derivative at the centre of a window of
/// 2 `half` + 1 samples spaced `h`, polynomial of degree `order`.
fn savitzky_golay(half: usize, order: usize, deriv: usize, h: f64) -> Vec<f64> {
    let n = order + 1;
    let ts: Vec<f64> = (0..=2 * half)
        .map(|j| (j as f64 - half as f64) / half as f64)
        .collect();
    // Gram matrix of the monomials in the normalised abscissa t in [-1, 1].
    let mut g = vec![0.0; n * n];
    for a in 0..n {
        for b in 0..n {
            g[a * n + b] = ts.iter().map(|t| t.powi((a + b) as i32)).sum();
        }
    }
    // Row `deriv` of G^-1 (G symmetric): solve G y = e_deriv.
    let mut y = vec![0.0; n];
    y[deriv] = 1.0;
    let ok = solve_spd(&mut g, n, &mut y);
    debug_assert!(
        ok,
        "the Savitzky-Golay Gram matrix is positive definite for 2 half >= order"
    );
    let factorial: f64 = (1..=deriv).map(|k| k as f64).product();
    let unit = (half as f64 * h).powi(deriv as i32);
    ts.iter()
        .map(|t| factorial * (0..n).map(|k| y[k] * t.powi(k as i32)).sum::<f64>() / unit)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn savitzky_golay_differentiates_polynomials_exactly() {
        let h = 1e-3;
        let f = |t: f64| 1.0 + 2.0 * t - 3.0 * t * t + 0.5 * t.powi(3) + 0.25 * t.powi(4);
        let half = 5;
        let t0 = 0.1;
        let window: Vec<f64> = (0..=2 * half)
            .map(|j| f(t0 + (j as f64 - half as f64) * h))
            .collect();
        let apply = |w: Vec<f64>| w.iter().zip(&window).map(|(a, b)| a * b).sum::<f64>();
        assert!((apply(savitzky_golay(half, 4, 0, h)) - f(t0)).abs() < 1e-9);
        let d1 = 2.0 - 6.0 * t0 + 1.5 * t0 * t0 + t0.powi(3);
        assert!((apply(savitzky_golay(half, 4, 1, h)) - d1).abs() < 1e-6);
        let d2 = -6.0 + 3.0 * t0 + 3.0 * t0 * t0;
        assert!((apply(savitzky_golay(half, 4, 2, h)) - d2).abs() < 1e-3);
    }

    #[test]
    fn least_squares_recovers_a_line() {
        let xs = [0.0, 1.0, 2.0, 3.0];
        let a: Vec<f64> = xs.iter().flat_map(|&x| [1.0, x]).collect();
        let b: Vec<f64> = xs.iter().map(|x| 2.0 - 0.5 * x).collect();
        let c = least_squares(&a, 2, &b).expect("full rank");
        assert!((c[0] - 2.0).abs() < 1e-12 && (c[1] + 0.5).abs() < 1e-12);
        assert!(least_squares(&[1.0, 1.0, 1.0, 1.0], 2, &[1.0, 2.0]).is_none());
    }

    #[test]
    fn flux_linkage_inverts() {
        let m = MagnetParams::default();
        for gap in [0.0, 1e-4, 1e-3, 4e-3] {
            for i in [0.01, 0.1, 0.2, 1.0, 5.0, 20.0, -3.0] {
                let lam = blocked_flux_linkage(&m, gap, i);
                let back = blocked_current(&m, gap, lam).expect("monotonic");
                assert!(
                    (back - i).abs() < 1e-9 * (1.0 + i.abs()),
                    "gap {gap} i {i}: {back}"
                );
            }
        }
    }
}
