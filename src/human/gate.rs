//! The gates a session can run: the person's own gate (HG-DAgger with a real
//! human) and every gate of [`crate::aggregation`], by name.

use crate::aggregation::{
    find_gate, AggregationPolicy, Controller, Decision, GateInput, GateOptions,
};
use crate::rng::UailRng;
use crate::Result;

/// A library gate from the registry ([`BUILTIN_GATES`](crate::aggregation::BUILTIN_GATES),
/// by CLI name or label) with its default parameters, UAIL with `eta` and
/// `window`.
///
/// With a person as the expert the gate's expert action is what the person's
/// controls say, so gates that compare the learner with the expert
/// (`hg-dagger`, `ensemble-dagger`, ...) compare it with the person.
pub fn gate_by_name(name: &str, eta: f64, window: usize) -> Result<Box<dyn AggregationPolicy>> {
    let options = GateOptions {
        eta: Some(eta),
        window: Some(window),
        ..GateOptions::default()
    };
    Ok(find_gate(name)?.build(&options)?)
}

/// HG-DAgger with a real person: any input takes over. The person keeps
/// control while touching a control and for `release_frames` frames after
/// letting go, then the learner drives again. Only frames the person drove
/// are labelled.
#[derive(Debug, Clone)]
pub struct HumanGate {
    release_frames: usize,
    idle: usize,
    active: bool,
}

impl HumanGate {
    /// A gate that hands back after `release_frames` frames without input.
    pub fn new(release_frames: usize) -> Self {
        HumanGate {
            release_frames,
            idle: 0,
            active: false,
        }
    }

    /// Tells the gate whether the person touches a control this frame
    /// (called before [`AggregationPolicy::decide`]).
    pub fn set_active(&mut self, active: bool) {
        self.active = active;
    }
}

impl AggregationPolicy for HumanGate {
    fn name(&self) -> &str {
        "hg-dagger (person)"
    }

    fn begin_episode(&mut self, _seed: u64) {
        self.idle = 0;
        self.active = false;
    }

    fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
        let controller = if self.active {
            self.idle = 0;
            Controller::Expert
        } else if input.previous == Some(Controller::Expert) && self.idle < self.release_frames {
            self.idle += 1;
            Controller::Expert
        } else {
            Controller::Agent
        };
        Ok(Decision::new(controller).with_label(controller == Controller::Expert))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Observation;
    use crate::rng::rng_from_seed;

    #[test]
    fn every_name_builds_and_unknown_names_are_refused() {
        for name in crate::aggregation::gate_names() {
            assert!(gate_by_name(name, 0.1, 5).is_ok(), "{name}");
        }
        let err = gate_by_name("../etc", 0.1, 5).err().unwrap().to_string();
        assert!(err.contains("unknown gate `../etc`"), "{err}");
        assert!(gate_by_name("uail", f64::NAN, 5).is_err());
    }

    #[test]
    fn any_input_takes_over_and_control_returns_after_the_release_time() {
        let mut gate = HumanGate::new(2);
        let obs = Observation::default();
        let mut rng = rng_from_seed(0);
        let mut previous = None;
        let mut who = Vec::new();
        for active in [false, true, false, false, false, false] {
            gate.set_active(active);
            let input = GateInput {
                round: 0,
                episode_step: 0,
                observation: &obs,
                agent_action: &[0.0],
                expert_action: &[0.0],
                uncertainty: None,
                previous,
            };
            let d = gate.decide(&input, &mut rng).unwrap();
            assert_eq!(d.label, d.controller == Controller::Expert);
            previous = Some(d.controller);
            who.push(d.controller == Controller::Expert);
        }
        assert_eq!(who, [false, true, true, true, false, false]);
    }
}
