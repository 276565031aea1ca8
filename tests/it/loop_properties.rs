//! Properties of the generic aggregation loop (Algorithm 1), on the toy task.

use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;

use proptest::prelude::*;
use rand::Rng;
use uail::aggregation::Collector;
use uail::aggregation::{
    AggregationConfig, AggregationPolicy, Aggregator, BehaviorCloning, Budget, Controller,
    Decision, GateInput,
};
use uail::dataset::{Dataset, EpisodeEnd};
use uail::env::Environment;
use uail::expert::Expert;
use uail::policy::{LinearLearner, ZeroPolicy};
use uail::rng::{episode_seed, UailRng};
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};

/// A gate that hands over and labels at random.
struct RandomGate {
    p_expert: f64,
    p_label: f64,
}

impl AggregationPolicy for RandomGate {
    fn name(&self) -> &str {
        "random"
    }
    fn decide(&mut self, _: &GateInput<'_>, rng: &mut UailRng) -> uail::Result<Decision> {
        let controller = if rng.random_bool(self.p_expert) {
            Controller::Expert
        } else {
            Controller::Agent
        };
        Ok(Decision::new(controller).with_label(rng.random_bool(self.p_label)))
    }
}

/// Expert actions by (episode seed, call index within the episode).
type ActionLog = Rc<RefCell<HashMap<(u64, usize), Vec<f32>>>>;

/// Remembers every action the expert gave, by (episode seed, call index).
#[derive(Clone, Default)]
struct RecordingExpert {
    inner: PointLaneExpert,
    seed: u64,
    calls: usize,
    log: ActionLog,
}

impl Expert<PointLane> for RecordingExpert {
    fn reset(&mut self, seed: u64) {
        self.seed = seed;
        self.calls = 0;
    }
    fn act(&mut self, env: &PointLane) -> uail::Result<Vec<f32>> {
        let action = self.inner.act(env)?;
        self.log
            .borrow_mut()
            .insert((self.seed, self.calls), action.clone());
        self.calls += 1;
        Ok(action)
    }
}

fn env() -> PointLane {
    PointLane::new(PointLaneConfig::default()).unwrap()
}

fn initial(seed: u64) -> Dataset {
    let mut aggregator = Aggregator::new(
        env(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        BehaviorCloning,
    );
    aggregator
        .demonstrations(Budget::frames(300), seed)
        .unwrap()
}

fn config(rounds: usize, labels: Option<usize>, frames: usize, seed: u64) -> AggregationConfig {
    AggregationConfig {
        rounds,
        budget: Budget {
            labels,
            frames,
            max_episode_steps: None,
        },
        train_final: true,
        seed,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Every episode records how it ended: the task (the zero policy drifts
    /// off the lane and crashes), a time limit (the environment's 200 steps
    /// or the budget's), or, for the round's last episode only, the budget.
    #[test]
    fn every_episode_records_how_it_ended(
        seed in any::<u64>(),
        frames in 1usize..3_000,
        max_steps in proptest::option::of(20usize..300),
        p_expert in 0.0f64..=1.0,
    ) {
        let mut env = env();
        let mut expert = PointLaneExpert::default();
        let budget = Budget { max_episode_steps: max_steps, ..Budget::frames(frames) };
        let mut dataset = Dataset::new();
        let mut gate = RandomGate { p_expert, p_label: 1.0 };
        let stats = Collector::new(&mut env, &mut expert)
            .collect(&mut ZeroPolicy(1), None, &mut gate, &budget, 0, seed, &mut dataset)
            .unwrap();
        let limit = max_steps.map_or(200, |m| m.min(200));
        let episodes = dataset.episodes();
        prop_assert_eq!(episodes.len(), stats.episodes);
        for (k, e) in episodes.iter().enumerate() {
            let last = k + 1 == episodes.len();
            match e.end {
                EpisodeEnd::Terminated => prop_assert!(e.visited <= limit),
                EpisodeEnd::Truncated => prop_assert_eq!(e.visited, limit),
                EpisodeEnd::Budget => {
                    prop_assert!(last, "episode {} of {} cut by the budget", k, episodes.len());
                    prop_assert!(e.visited < limit);
                    prop_assert_eq!(stats.frames, frames);
                }
                other => prop_assert!(false, "episode {} ended {}", k, other),
            }
        }
    }

    #[test]
    fn labels_are_the_experts_actions_and_the_budget_is_exact(
        seed in any::<u64>(),
        rounds in 1usize..4,
        labels in 1usize..400,
        p_expert in 0.0f64..=1.0,
        p_label in 0.2f64..=1.0,
    ) {
        let expert = RecordingExpert::default();
        let log = expert.log.clone();
        let mut aggregator = Aggregator::new(env(), expert, LinearLearner::default(), RandomGate { p_expert, p_label });
        let mut dataset = initial(seed);
        let before = dataset.len();
        // A frame cap large enough that the label budget binds.
        let outcome = aggregator.run(&mut dataset, &config(rounds, Some(labels), 1_000_000, seed)).unwrap();
        for round in &outcome.rounds {
            prop_assert_eq!(round.labels, labels);
            prop_assert_eq!(round.expert_frames + round.agent_frames, round.frames);
        }
        prop_assert_eq!(dataset.len(), before + rounds * labels);
        let log = log.borrow();
        for episode in dataset.episodes().iter().filter(|e| e.round != usize::MAX) {
            for frame in &episode.frames {
                let expected = log.get(&(episode.seed, frame.step));
                prop_assert_eq!(Some(&frame.label), expected);
                if frame.controller == Controller::Expert {
                    prop_assert_eq!(&frame.executed, &frame.label);
                }
            }
        }
    }

    #[test]
    fn an_always_expert_gate_is_behaviour_cloning_on_expert_rollouts(
        seed in any::<u64>(),
        rounds in 1usize..3,
        frames in 1usize..500,
    ) {
        let mut aggregator = Aggregator::new(env(), PointLaneExpert::default(), LinearLearner::default(), BehaviorCloning);
        let mut dataset = initial(seed);
        let d0 = dataset.len();
        aggregator.run(&mut dataset, &config(rounds, None, frames, seed)).unwrap();

        // Rebuild the same data with nothing but the environment and the expert.
        let mut expected = Vec::new();
        let (mut env, mut expert) = (env(), PointLaneExpert::default());
        for round in 0..rounds {
            let mut collected = 0;
            for k in 0.. {
                if collected == frames { break; }
                let mut observation = env.reset(episode_seed(seed, round, k)).unwrap();
                loop {
                    let action = expert.act(&env).unwrap();
                    expected.push((observation.clone(), action.clone()));
                    collected += 1;
                    let step = env.step(&action).unwrap();
                    let done = step.done();
                    observation = step.observation;
                    if done || collected == frames { break; }
                }
            }
        }
        let got: Vec<_> = dataset.frames().skip(d0).map(|f| (f.observation.clone(), f.label.clone())).collect();
        prop_assert_eq!(got, expected);
        prop_assert!(dataset.frames().skip(d0).all(|f| f.controller == Controller::Expert && f.executed == f.label));
    }

    #[test]
    fn a_gate_that_never_labels_stops_at_zero_labels(seed in any::<u64>(), frames in 1usize..2_000) {
        let gate = RandomGate { p_expert: 0.5, p_label: 0.0 };
        let mut aggregator = Aggregator::new(env(), PointLaneExpert::default(), LinearLearner::default(), gate);
        let mut dataset = initial(seed);
        let d0 = dataset.len();
        let outcome = aggregator.run(&mut dataset, &config(2, Some(10), frames, seed)).unwrap();
        prop_assert_eq!(dataset.len(), d0);
        for round in &outcome.rounds {
            prop_assert_eq!(round.labels, 0);
            prop_assert_eq!(round.frames, frames);
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_dataset(seed in any::<u64>(), p_expert in 0.0f64..=1.0) {
        let run = || {
            let mut aggregator = Aggregator::new(env(), PointLaneExpert::default(), LinearLearner::default(), RandomGate { p_expert, p_label: 0.7 });
            let mut dataset = initial(seed);
            let outcome = aggregator.run(&mut dataset, &config(2, Some(150), 10_000, seed)).unwrap();
            (dataset, outcome.rounds, outcome.model)
        };
        let (a, b) = (run(), run());
        prop_assert_eq!(a.0, b.0);
        prop_assert_eq!(a.1, b.1);
        prop_assert_eq!(a.2, b.2);
    }
}
