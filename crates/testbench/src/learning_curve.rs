//! Learning curves: the cycle-to-cycle learning of `lq-learn` flown cycle by cycle, on one plant
//! or on many at once. One plant's curve (the paper's Fig. 16) is as noisy as one transition:
//! it cannot say whether, or by which cycle, the learning has settled. The figures of each
//! cycle over many plants can.

use crate::runner::{Direction, RunError, Session, Testbench, TransitionOutcome, TransitionTrace};
use crate::stats::{Stat, Summary};
use rayon::prelude::*;
use serde::Serialize;
use std::ops::Range;

/// One learning cycle: the measured transition in `direction` (traced into `trace` if given),
/// then the way back, which the controller learns from too. A session resting on the other
/// seat first goes over to the measured transition's start seat.
pub fn learning_cycle(
    session: &mut Session<'_>,
    direction: Direction,
    trace: Option<&mut TransitionTrace>,
) -> TransitionOutcome {
    if session.seat() != direction.from_seat() {
        session.transition(None);
    }
    let outcome = session.transition(trace);
    session.transition(None);
    outcome
}

/// The figures of one cycle over the runs of a learning curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleFigures {
    /// 1 for the first transition flown.
    pub cycle: u32,
    /// The measured transitions of this cycle, one per run.
    #[serde(flatten)]
    pub summary: Summary,
    /// The controller's weighted position error over the last millimetre [um].
    pub error_norm_um: Stat,
}

/// Runs `runs` (each its own plant and noise, as [`Testbench::run`] draws them), each learning
/// from scratch for `cycles` cycles in `direction`, in parallel; the figures per cycle. The same
/// for any number of threads.
pub fn learning_curve(
    bench: &Testbench<'_>,
    runs: Range<u64>,
    cycles: u32,
    direction: Direction,
) -> Result<Vec<CycleFigures>, RunError> {
    let method = crate::runner::DEFAULT_METHOD;
    let per_run: Vec<Result<Vec<TransitionOutcome>, RunError>> = runs
        .into_par_iter()
        .map(|run| {
            let mut session = bench.session(run, method, direction.from_seat())?;
            Ok((0..cycles)
                .map(|_| learning_cycle(&mut session, direction, None))
                .collect())
        })
        .collect();
    let per_run = per_run.into_iter().collect::<Result<Vec<_>, _>>()?;
    Ok((0..cycles as usize)
        .map(|c| {
            let outcomes = || per_run.iter().map(move |r| &r[c]);
            CycleFigures {
                cycle: c as u32 + 1,
                summary: Summary::of_outcomes(outcomes()),
                error_norm_um: Stat::of(outcomes().filter_map(|o| o.error_norm_m.map(|e| e * 1e6))),
            }
        })
        .collect())
}
