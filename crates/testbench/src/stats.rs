//! Statistics over runs, as the paper's Table 1 reports them (mean, sigma, max, min) plus the
//! 99th percentile and the failure counts.

use crate::runner::{RunResult, TransitionOutcome};
use serde::Serialize;

/// Mean, standard deviation, extremes and 99th percentile of one quantity over the runs that
/// have it; all `None` when none has.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Stat {
    pub mean: Option<f64>,
    /// Sample standard deviation (divides by n - 1; 0 for a single value).
    pub std: Option<f64>,
    pub max: Option<f64>,
    pub min: Option<f64>,
    /// Nearest-rank 99th percentile: the ceil(0.99 n)-th smallest value (the maximum below
    /// 100 values).
    pub p99: Option<f64>,
    /// How many values the figures are over.
    pub n: usize,
}

impl Stat {
    /// The statistics of `values` (non-finite values are not expected and would propagate).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.into_iter().collect();
        let n = v.len();
        if n == 0 {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let mean = v.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        let rank = ((0.99 * n as f64).ceil() as usize).clamp(1, n);
        Self {
            mean: Some(mean),
            std: Some(std),
            max: v.last().copied(),
            min: v.first().copied(),
            p99: Some(v[rank - 1]),
            n,
        }
    }
}

/// How many runs failed in each way (a run can fail in several).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct FailureCounts {
    pub not_held: usize,
    pub no_catch: usize,
    pub bounce: usize,
    pub late: usize,
}

/// The figures of a set of runs.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Summary {
    pub runs: usize,
    /// Over the runs that touched the target seat.
    pub contact_velocity_mps: Stat,
    /// Over the runs that left and touched.
    pub transition_ms: Stat,
    /// Over the runs that left the start seat.
    pub release_delay_ms: Stat,
    /// Over all runs.
    pub energy_j: Stat,
    /// Over all runs.
    pub peak_current_a: Stat,
    /// Runs that failed in any way.
    pub failures: usize,
    pub failures_by_kind: FailureCounts,
}

impl Summary {
    pub fn of(results: &[RunResult]) -> Self {
        Self::of_outcomes(results.iter().map(|r| &r.outcome))
    }

    /// The figures of a set of transitions.
    pub fn of_outcomes<'a>(outcomes: impl Iterator<Item = &'a TransitionOutcome> + Clone) -> Self {
        let o = || outcomes.clone();
        let mut by_kind = FailureCounts::default();
        for x in o() {
            let f = x.failures;
            by_kind.not_held += usize::from(f.not_held);
            by_kind.no_catch += usize::from(f.no_catch);
            by_kind.bounce += usize::from(f.bounce);
            by_kind.late += usize::from(f.late);
        }
        Self {
            runs: o().count(),
            contact_velocity_mps: Stat::of(o().filter_map(|x| x.contact_velocity_mps)),
            transition_ms: Stat::of(o().filter_map(|x| x.transition_ms)),
            release_delay_ms: Stat::of(o().filter_map(|x| x.release_delay_ms)),
            energy_j: Stat::of(o().map(|x| x.energy_j)),
            peak_current_a: Stat::of(o().map(|x| x.peak_current_a)),
            failures: o().filter(|x| x.failures.any()).count(),
            failures_by_kind: by_kind,
        }
    }
}
