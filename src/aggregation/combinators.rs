//! Gates built from gates: either, both, first-then, and a shared window.
//!
//! Every combinator forwards **every** hook to **every** part it owns — the
//! name, [`uses_uncertainty`](AggregationPolicy::uses_uncertainty),
//! [`prepare_round`](AggregationPolicy::prepare_round) (through
//! [`RoundContext::reborrow`], so a target-rate [`Uail`](super::Uail) inside a
//! composite is calibrated like a standalone one),
//! [`begin_episode`](AggregationPolicy::begin_episode) and
//! [`observe`](AggregationPolicy::observe) — and asks every part to decide
//! every frame, first part first, so windows and hysteresis stay current and
//! the random stream does not depend on what an earlier part decided.
//!
//! ```
//! use uail::aggregation::{AggregationPolicy, Dagger, Either, HeldOut, Uail, UailConfig, Windowed};
//!
//! // The expert drives when UAIL's windowed score calls for it, and otherwise
//! // with DAgger's probability β.
//! let gate = Either::new(
//!     Uail::new(UailConfig { eta: 0.0, window: 5 })?.with_target_rate(0.2, HeldOut::Training)?,
//!     Dagger::stochastic_mixing(0.8)?,
//! );
//! assert_eq!(gate.name(), "either(uail, dagger)");
//! assert!(gate.uses_uncertainty());
//! // Any threshold gate becomes windowed: it sees Σ U over the last 5 frames.
//! let windowed = Windowed::new(gate, 5)?;
//! assert_eq!(windowed.window(), 5);
//! # Ok::<(), uail::Error>(())
//! ```

use std::collections::VecDeque;

use super::{
    AggregationPolicy, BoxedGate, Controller, Decision, FrameUncertainty, GateInput, RoundContext,
    StepFeedback,
};
use crate::limits::{check_count, MAX_WINDOW};
use crate::rng::UailRng;
use crate::Result;

/// The expert drives when **either** part hands over.
///
/// Both parts decide every frame (first `A`, then `B`). The frame's decision
/// is that of the first part that hands over to the expert — its perturbation
/// included — or `A`'s when neither does. The frame is labelled when either
/// part labels it.
#[derive(Debug, Clone)]
pub struct Either<A, B> {
    first: A,
    second: B,
    name: String,
}

impl<A: AggregationPolicy, B: AggregationPolicy> Either<A, B> {
    /// `first` or `second`.
    pub fn new(first: A, second: B) -> Self {
        let name = format!("either({}, {})", first.name(), second.name());
        Either {
            first,
            second,
            name,
        }
    }

    /// The two parts.
    pub fn parts(&self) -> (&A, &B) {
        (&self.first, &self.second)
    }
}

/// The expert drives only when **both** parts hand over.
///
/// Both parts decide every frame (first `A`, then `B`). The frame's decision
/// is `A`'s when both hand over, otherwise that of the first part that keeps
/// the agent driving. The frame is labelled when either part labels it.
#[derive(Debug, Clone)]
pub struct Both<A, B> {
    first: A,
    second: B,
    name: String,
}

impl<A: AggregationPolicy, B: AggregationPolicy> Both<A, B> {
    /// `first` and `second`.
    pub fn new(first: A, second: B) -> Self {
        let name = format!("both({}, {})", first.name(), second.name());
        Both {
            first,
            second,
            name,
        }
    }

    /// The two parts.
    pub fn parts(&self) -> (&A, &B) {
        (&self.first, &self.second)
    }
}

/// Gate `A` for the first `rounds` aggregation rounds, gate `B` from then on
/// (for example plain DAgger while the learner is poor, then UAIL).
///
/// Only the part in charge of a round is prepared and consulted in it; the
/// composite [uses uncertainty](AggregationPolicy::uses_uncertainty) when
/// either part does.
#[derive(Debug, Clone)]
pub struct FirstThen<A, B> {
    first: A,
    then: B,
    rounds: usize,
    current_round: usize,
    name: String,
}

impl<A: AggregationPolicy, B: AggregationPolicy> FirstThen<A, B> {
    /// `first` in rounds `0..rounds`, `then` afterwards.
    pub fn new(first: A, rounds: usize, then: B) -> Self {
        let name = format!("{}-then-{}", first.name(), then.name());
        FirstThen {
            first,
            then,
            rounds,
            current_round: 0,
            name,
        }
    }

    fn first_in_charge(&self) -> bool {
        self.current_round < self.rounds
    }
}

/// Gives the inner gate UAIL's windowed score: `GateInput::uncertainty`'s
/// score becomes `Σ U` over the episode's last `window` frames, so a plain
/// threshold gate — or every part of a composite — judges the same window.
/// The window restarts with each episode.
#[derive(Debug, Clone)]
pub struct Windowed<G> {
    inner: G,
    window: usize,
    recent: VecDeque<f64>,
}

impl<G: AggregationPolicy> Windowed<G> {
    /// `inner`, judging sums over `window` frames (>= 1).
    pub fn new(inner: G, window: usize) -> Result<Self> {
        check_count("window", window, MAX_WINDOW)?;
        Ok(Windowed {
            inner,
            window,
            recent: VecDeque::with_capacity(window),
        })
    }

    /// The window length T.
    pub fn window(&self) -> usize {
        self.window
    }

    /// The wrapped gate.
    pub fn inner(&self) -> &G {
        &self.inner
    }
}

/// The first decision whose controller is `decisive` (else `a`), labelled
/// when either decision labels the frame.
fn pick(a: Decision, b: Decision, decisive: Controller) -> Decision {
    let (mut chosen, other) = if a.controller != decisive && b.controller == decisive {
        (b, a)
    } else {
        (a, b)
    };
    chosen.label |= other.label;
    chosen
}

/// `Either` and `Both` forward every hook to both parts and differ only in
/// which controller is decisive.
macro_rules! pair_gate {
    ($gate:ident, $decisive:expr) => {
        impl<A: AggregationPolicy, B: AggregationPolicy> AggregationPolicy for $gate<A, B> {
            fn name(&self) -> &str {
                &self.name
            }
            fn uses_uncertainty(&self) -> bool {
                self.first.uses_uncertainty() || self.second.uses_uncertainty()
            }
            fn prepare_round(&mut self, mut context: RoundContext<'_>) -> Result<()> {
                self.first.prepare_round(context.reborrow())?;
                self.second.prepare_round(context)
            }
            fn begin_episode(&mut self, seed: u64) {
                self.first.begin_episode(seed);
                self.second.begin_episode(seed);
            }
            fn decide(&mut self, input: &GateInput<'_>, rng: &mut UailRng) -> Result<Decision> {
                let a = self.first.decide(input, rng)?;
                let b = self.second.decide(input, rng)?;
                Ok(pick(a, b, $decisive))
            }
            fn observe(&mut self, feedback: &StepFeedback<'_>) {
                self.first.observe(feedback);
                self.second.observe(feedback);
            }
            /// Forks when both parts do.
            fn fork(&self) -> Option<BoxedGate> {
                Some(Box::new($gate {
                    first: self.first.fork()?,
                    second: self.second.fork()?,
                    name: self.name.clone(),
                }))
            }
        }
    };
}

// Either: the expert drives if any part hands over.
pair_gate!(Either, Controller::Expert);
// Both: the expert drives only if every part hands over.
pair_gate!(Both, Controller::Agent);

impl<A: AggregationPolicy, B: AggregationPolicy> AggregationPolicy for FirstThen<A, B> {
    fn name(&self) -> &str {
        &self.name
    }
    fn uses_uncertainty(&self) -> bool {
        // Static, as the loop checks it before any round: an estimator must
        // be there for whichever part will need it.
        self.first.uses_uncertainty() || self.then.uses_uncertainty()
    }
    fn prepare_round(&mut self, context: RoundContext<'_>) -> Result<()> {
        self.current_round = context.round;
        if self.first_in_charge() {
            self.first.prepare_round(context)
        } else {
            self.then.prepare_round(context)
        }
    }
    fn begin_episode(&mut self, seed: u64) {
        if self.first_in_charge() {
            self.first.begin_episode(seed)
        } else {
            self.then.begin_episode(seed)
        }
    }
    fn decide(&mut self, input: &GateInput<'_>, rng: &mut UailRng) -> Result<Decision> {
        // The loop's round is authoritative even if a round was never prepared.
        self.current_round = input.round;
        if self.first_in_charge() {
            self.first.decide(input, rng)
        } else {
            self.then.decide(input, rng)
        }
    }
    fn observe(&mut self, feedback: &StepFeedback<'_>) {
        if self.first_in_charge() {
            self.first.observe(feedback)
        } else {
            self.then.observe(feedback)
        }
    }
    /// Forks when both parts do (the round it tracks is the loop's).
    fn fork(&self) -> Option<BoxedGate> {
        Some(Box::new(FirstThen {
            first: self.first.fork()?,
            then: self.then.fork()?,
            rounds: self.rounds,
            current_round: self.current_round,
            name: self.name.clone(),
        }))
    }
}

impl<G: AggregationPolicy> AggregationPolicy for Windowed<G> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn uses_uncertainty(&self) -> bool {
        true
    }
    fn prepare_round(&mut self, context: RoundContext<'_>) -> Result<()> {
        self.inner.prepare_round(context)
    }
    fn begin_episode(&mut self, seed: u64) {
        self.recent.clear();
        self.inner.begin_episode(seed);
    }
    fn decide(&mut self, input: &GateInput<'_>, rng: &mut UailRng) -> Result<Decision> {
        let frame = input.require_uncertainty(self.inner.name())?;
        if self.recent.len() == self.window {
            self.recent.pop_front();
        }
        self.recent.push_back(frame.score);
        let windowed = GateInput {
            uncertainty: Some(FrameUncertainty {
                samples: frame.samples,
                score: self.recent.iter().sum(),
            }),
            ..*input
        };
        self.inner.decide(&windowed, rng)
    }
    fn observe(&mut self, feedback: &StepFeedback<'_>) {
        self.inner.observe(feedback)
    }
    /// Forks when the inner gate does (its window is cleared per episode).
    fn fork(&self) -> Option<BoxedGate> {
        Some(Box::new(Windowed {
            inner: self.inner.fork()?,
            window: self.window,
            recent: self.recent.clone(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Observation;
    use crate::rng::rng_from_seed;
    use crate::samples::Samples;

    /// Hands over when the score reaches `threshold`; records every hook.
    #[derive(Debug, Default)]
    struct Threshold {
        threshold: f64,
        label_agent: bool,
        prepared: Vec<usize>,
        episodes: usize,
        observed: usize,
    }

    impl AggregationPolicy for Threshold {
        fn name(&self) -> &str {
            "threshold"
        }
        fn uses_uncertainty(&self) -> bool {
            true
        }
        fn prepare_round(&mut self, context: RoundContext<'_>) -> Result<()> {
            self.prepared.push(context.round);
            Ok(())
        }
        fn begin_episode(&mut self, _seed: u64) {
            self.episodes += 1;
        }
        fn decide(&mut self, input: &GateInput<'_>, _rng: &mut UailRng) -> Result<Decision> {
            let u = input.require_uncertainty("threshold")?.score;
            let controller = if u >= self.threshold {
                Controller::Expert
            } else {
                Controller::Agent
            };
            Ok(Decision::new(controller)
                .with_label(controller == Controller::Expert || self.label_agent))
        }
        fn observe(&mut self, _feedback: &StepFeedback<'_>) {
            self.observed += 1;
        }
    }

    fn gate(threshold: f64) -> Threshold {
        Threshold {
            threshold,
            ..Default::default()
        }
    }

    fn decide(g: &mut impl AggregationPolicy, score: f64, round: usize) -> Decision {
        let samples = Samples::new(1, vec![0.0]).unwrap();
        let observation = Observation::default();
        let input = GateInput {
            round,
            episode_step: 0,
            observation: &observation,
            agent_action: &[0.0],
            expert_action: &[0.0],
            uncertainty: Some(FrameUncertainty {
                samples: &samples,
                score,
            }),
            previous: None,
        };
        g.decide(&input, &mut rng_from_seed(0)).unwrap()
    }

    fn prepare(g: &mut impl AggregationPolicy, round: usize) {
        let dataset = crate::dataset::Dataset::new();
        let mut policy = crate::policy::ZeroPolicy(1);
        g.prepare_round(RoundContext {
            round,
            dataset: &dataset,
            policy: &mut policy,
            estimator: None,
            score: None,
            seed: 0,
        })
        .unwrap();
    }

    #[test]
    fn either_hands_over_when_any_part_does_and_forwards_every_hook() {
        let mut g = Either::new(gate(1.0), gate(2.0));
        assert_eq!(decide(&mut g, 0.5, 0).controller, Controller::Agent);
        assert_eq!(decide(&mut g, 1.5, 0).controller, Controller::Expert);
        assert_eq!(decide(&mut g, 2.5, 0).controller, Controller::Expert);
        prepare(&mut g, 3);
        g.begin_episode(1);
        g.observe(&StepFeedback {
            executed: &[0.0],
            events: &[],
            terminated: false,
            truncated: false,
        });
        let (a, b) = g.parts();
        assert_eq!((a.prepared.clone(), b.prepared.clone()), (vec![3], vec![3]));
        assert_eq!(
            (a.episodes, b.episodes, a.observed, b.observed),
            (1, 1, 1, 1)
        );
    }

    #[test]
    fn both_hands_over_only_when_every_part_does() {
        let mut g = Both::new(gate(1.0), gate(2.0));
        assert_eq!(decide(&mut g, 1.5, 0).controller, Controller::Agent);
        assert_eq!(decide(&mut g, 2.5, 0).controller, Controller::Expert);
        prepare(&mut g, 0);
        assert_eq!(g.parts().0.prepared, vec![0]);
        assert_eq!(g.parts().1.prepared, vec![0]);
    }

    #[test]
    fn labels_merge_when_either_part_labels() {
        let labelling = Threshold {
            threshold: 10.0,
            label_agent: true,
            ..Default::default()
        };
        let mut g = Either::new(gate(10.0), labelling);
        let d = decide(&mut g, 0.0, 0);
        assert_eq!(d.controller, Controller::Agent);
        assert!(d.label);
        let mut g = Either::new(gate(10.0), gate(10.0));
        assert!(!decide(&mut g, 0.0, 0).label);
    }

    #[test]
    fn first_then_switches_at_the_given_round() {
        let mut g = FirstThen::new(gate(0.0), 2, gate(f64::INFINITY));
        for round in 0..4 {
            prepare(&mut g, round);
            let expected = if round < 2 {
                Controller::Expert
            } else {
                Controller::Agent
            };
            assert_eq!(
                decide(&mut g, 1.0, round).controller,
                expected,
                "round {round}"
            );
        }
        assert_eq!(g.first.prepared, vec![0, 1]);
        assert_eq!(g.then.prepared, vec![2, 3]);
    }

    #[test]
    fn windowed_sums_the_last_frames_and_restarts_per_episode() {
        let mut g = Windowed::new(gate(1.0), 3).unwrap();
        assert_eq!(decide(&mut g, 0.4, 0).controller, Controller::Agent); // 0.4
        assert_eq!(decide(&mut g, 0.4, 0).controller, Controller::Agent); // 0.8
        assert_eq!(decide(&mut g, 0.4, 0).controller, Controller::Expert); // 1.2
        assert_eq!(decide(&mut g, 0.0, 0).controller, Controller::Agent); // 0.8
        g.begin_episode(0);
        assert_eq!(decide(&mut g, 0.4, 0).controller, Controller::Agent);
        assert!(Windowed::new(gate(1.0), 0).is_err());
    }
}
