//! Public proptest strategies for gates, their parameters and the test bed.

use proptest::prelude::*;

use super::{ConformanceConfig, PointLaneBed};
use crate::aggregation::{Controller, FrameUncertainty, GateInput, UailConfig};
use crate::env::Observation;
use crate::tasks::PointLaneConfig;
use crate::uncertainty::Samples;

/// Run configurations: any seed, 1–2 rounds, varied budgets and episode limits.
pub fn conformance_configs() -> impl Strategy<Value = ConformanceConfig> {
    (
        any::<u64>(),
        1usize..=2,
        10usize..=120,
        50usize..=400,
        prop::option::of(20usize..=150),
    )
        .prop_map(
            |(seed, rounds, labels, frames, max_episode_steps)| ConformanceConfig {
                seed,
                rounds,
                labels,
                frames,
                max_episode_steps,
                ..ConformanceConfig::default()
            },
        )
}

/// PointLane beds with varied sensor noise, road curvature and ensemble size.
pub fn point_lane_beds() -> impl Strategy<Value = PointLaneBed> {
    (0.0f64..0.5, 0.5f64..2.5, 2usize..=5).prop_map(|(noise, curvature, members)| PointLaneBed {
        env: PointLaneConfig {
            observation_noise: noise,
            curvature_amplitude: curvature,
            ..PointLaneConfig::default()
        },
        ensemble_members: members,
    })
}

/// Valid probabilities in [0, 1] (β, target rates), endpoints included.
pub fn probabilities() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), Just(1.0), 0.0f64..=1.0]
}

/// Values that are not probabilities: below 0, above 1, NaN, infinities.
pub fn invalid_probabilities() -> impl Strategy<Value = f64> {
    prop_oneof![
        -1e6f64..-1e-9,
        (1.0f64 + 1e-9)..1e6,
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
    ]
}

/// Values a threshold must refuse: negative or NaN.
pub fn invalid_thresholds() -> impl Strategy<Value = f64> {
    prop_oneof![-1e6f64..-1e-9, Just(f64::NAN), Just(f64::NEG_INFINITY)]
}

/// Valid UAIL configurations: η = 0, η = ∞, or log-uniform in [1e-7, 10]
/// (scores of different estimators span many orders of magnitude); T in 1..=20.
pub fn uail_configs() -> impl Strategy<Value = UailConfig> {
    let eta = prop_oneof![
        1 => Just(0.0),
        1 => Just(f64::INFINITY),
        6 => (-7.0f64..1.0).prop_map(|x| 10f64.powf(x)),
    ];
    (eta, 1usize..=20).prop_map(|(eta, window)| UailConfig { eta, window })
}

/// The owned parts of a [`GateInput`], for unit-testing a gate's `decide`
/// without an environment; borrow them with [`OwnedGateInput::input`].
#[derive(Debug, Clone, PartialEq)]
pub struct OwnedGateInput {
    /// Aggregation round.
    pub round: usize,
    /// Step within the episode.
    pub episode_step: usize,
    /// The observation.
    pub observation: Observation,
    /// The learner's action.
    pub agent_action: Vec<f32>,
    /// The expert's action.
    pub expert_action: Vec<f32>,
    /// Uncertainty samples and score, when present.
    pub uncertainty: Option<(Samples, f64)>,
    /// Who drove the previous frame.
    pub previous: Option<Controller>,
}

impl OwnedGateInput {
    /// The borrowed view a gate receives.
    pub fn input(&self) -> GateInput<'_> {
        GateInput {
            round: self.round,
            episode_step: self.episode_step,
            observation: &self.observation,
            agent_action: &self.agent_action,
            expert_action: &self.expert_action,
            uncertainty: self
                .uncertainty
                .as_ref()
                .map(|(samples, score)| FrameUncertainty {
                    samples,
                    score: *score,
                }),
            previous: self.previous,
        }
    }
}

/// Gate inputs with `features` observation features and `action_dim`-long
/// actions in [-1, 1], with 2–8 uncertainty samples and a non-negative score.
pub fn gate_inputs(features: usize, action_dim: usize) -> impl Strategy<Value = OwnedGateInput> {
    let action = move || prop::collection::vec(-1.0f32..=1.0, action_dim);
    (
        0usize..5,
        0usize..500,
        prop::collection::vec(-3.0f32..3.0, features),
        action(),
        action(),
        (2usize..=8).prop_flat_map(move |n| prop::collection::vec(-1.0f32..=1.0, n * action_dim)),
        0.0f64..2.0,
        prop::option::of(prop_oneof![
            Just(Controller::Agent),
            Just(Controller::Expert)
        ]),
    )
        .prop_map(
            move |(round, episode_step, x, agent, expert, values, score, previous)| {
                OwnedGateInput {
                    round,
                    episode_step,
                    observation: Observation::from_features(x),
                    agent_action: agent,
                    expert_action: expert,
                    uncertainty: Samples::new(action_dim.max(1), values)
                        .ok()
                        .map(|s| (s, score)),
                    previous,
                }
            },
        )
}

/// Sets of 2–`max_len` feature observations (`features` values in [-3, 3],
/// commands below `commands`), for [`check_estimator`](super::check_estimator)
/// under proptest.
pub fn observation_sets(
    features: usize,
    commands: u8,
    max_len: usize,
) -> impl Strategy<Value = Vec<Observation>> {
    let observation = (
        prop::collection::vec(-3.0f32..3.0, features),
        0..commands.max(1),
    )
        .prop_map(|(x, command)| Observation {
            command,
            ..Observation::from_features(x)
        });
    prop::collection::vec(observation, 2..=max_len.max(2))
}
