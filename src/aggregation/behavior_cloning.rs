//! Behaviour cloning as a gate.

use super::{AggregationPolicy, Controller, Decision, GateInput};
use crate::rng::UailRng;
use crate::Result;

/// Behaviour cloning (Pomerleau, 1989): the expert always drives and every
/// frame is labelled, so the data follow the expert's own state distribution.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BehaviorCloning;

impl AggregationPolicy for BehaviorCloning {
    fn name(&self) -> &str {
        "bc"
    }

    /// Its state is set by `prepare_round` or reset per episode.
    fn fork(&self) -> Option<super::BoxedGate> {
        Some(Box::new(*self))
    }

    fn decide(&mut self, _input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
        Ok(Decision::new(Controller::Expert))
    }
}
