//! A gate written outside `uail`: the expert takes over when the learner's
//! action strays from the expert's by more than a tolerance, for at most a
//! budget of frames per episode; only the frames it drives are labelled.
//!
//! [`composed`] puts it beside UAIL at a target rate with [`Either`]: the
//! expert drives where either part asks, and both parts are prepared each
//! round, so UAIL's η is recalibrated inside the composite.

use uail::prelude::*;

/// A disagreement gate with a per-episode budget of expert frames.
#[derive(Debug, Clone)]
pub struct BudgetedDisagreement {
    tolerance: f32,
    budget: usize,
    used: usize,
}

impl BudgetedDisagreement {
    /// Hands over when `|agent − expert|` exceeds `tolerance` on any
    /// component, at most `budget` frames per episode.
    pub fn new(tolerance: f32, budget: usize) -> Result<Self> {
        if !(tolerance.is_finite() && tolerance >= 0.0) {
            return Err(Error::invalid(
                "tolerance",
                tolerance,
                "must be finite and >= 0",
            ));
        }
        Ok(BudgetedDisagreement {
            tolerance,
            budget,
            used: 0,
        })
    }

    /// Expert frames taken in the current episode.
    pub fn used(&self) -> usize {
        self.used
    }
}

impl AggregationPolicy for BudgetedDisagreement {
    fn name(&self) -> &str {
        "budgeted-disagreement"
    }

    fn begin_episode(&mut self, _seed: u64) {
        self.used = 0;
    }

    fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
        let strays = input
            .agent_action
            .iter()
            .zip(input.expert_action)
            .any(|(a, e)| (a - e).abs() > self.tolerance);
        let expert = strays && self.used < self.budget;
        if expert {
            self.used += 1;
        }
        let controller = if expert {
            Controller::Expert
        } else {
            Controller::Agent
        };
        Ok(Decision::new(controller).with_label(expert))
    }
}

/// The gate beside UAIL, whose η follows `rate` of the training frames.
pub fn composed(
    tolerance: f32,
    budget: usize,
    rate: f64,
) -> Result<Either<BudgetedDisagreement, uail::aggregation::Uail>> {
    use uail::aggregation::{Uail, UailConfig};
    let uail = Uail::new(UailConfig {
        // A placeholder the first calibration replaces.
        eta: 123.0,
        window: 5,
    })?
    .with_target_rate(rate, HeldOut::Training)?;
    Ok(Either::new(
        BudgetedDisagreement::new(tolerance, budget)?,
        uail,
    ))
}
