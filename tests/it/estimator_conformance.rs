//! Every built-in uncertainty estimator passes `check_estimator`, and broken
//! estimators are caught, each by the rule it breaks.

use std::sync::atomic::{AtomicU64, Ordering};

use proptest::prelude::*;
use rand::Rng;
use uail::dataset::{Dataset, Episode, Frame};
use uail::env::{Environment, Image, Observation};
use uail::expert::Expert;
use uail::policy::network::{ActionConfig, InputShape, NetworkConfig, NetworkPolicy};
use uail::policy::{LinearLearner, NetworkLearnerConfig};
use uail::rng::{rng_from_seed, UailRng};
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::testing::strategies::observation_sets;
use uail::testing::{check_estimator, EstimatorError};
use uail::uncertainty::{
    bootstrapped_trees, Bootstrap, DeepEnsemble, McDropout, Samples, TreeConfig,
    UncertaintyEstimator,
};

fn demonstrations() -> Dataset {
    let mut env = PointLane::new(PointLaneConfig::default()).unwrap();
    let mut expert = PointLaneExpert::default();
    let mut episodes = Vec::new();
    for seed in 0..3 {
        let mut obs = env.reset(seed).unwrap();
        let mut episode = Episode::new(seed);
        for step in 0..120 {
            let action = expert.act(&env).unwrap();
            episode.push(Frame::expert(obs, action.clone(), step));
            let s = env.step(&action).unwrap();
            obs = s.observation;
            if s.terminated || s.truncated {
                break;
            }
        }
        episodes.push(episode);
    }
    Dataset::from_episodes(episodes).unwrap()
}

fn lane_observations() -> Vec<Observation> {
    (0..6)
        .map(|i| Observation::from_features(vec![0.15 * i as f32 - 0.4, 0.05, -0.1 * i as f32]))
        .collect()
}

#[test]
fn builtin_estimators_pass() {
    let data = demonstrations();
    let obs = lane_observations();

    let report = check_estimator(
        || Bootstrap::new(LinearLearner::default(), 4)?.fit(&data, 1),
        &obs,
        3,
    )
    .unwrap();
    assert_eq!((report.samples, report.dim), (4, 1));

    let report = check_estimator(
        || bootstrapped_trees(TreeConfig::default(), 5)?.fit(&data, 2),
        &obs,
        4,
    )
    .unwrap();
    assert_eq!(report.samples, 5);

    // MC-Dropout on the feature path: independent draws, acts on its samples.
    let shape = InputShape {
        features: 3,
        image: None,
        actions: 1,
    };
    let config = NetworkConfig {
        hidden: vec![16, 16],
        dropout_fc: 0.3,
        ..NetworkConfig::default()
    };
    let policy = NetworkPolicy::init(config, shape, ActionConfig::default(), 9).unwrap();
    let report = check_estimator(|| McDropout::new(policy.clone(), 20), &obs, 5).unwrap();
    assert!(report.independent_draws && report.acts_on_its_samples);
    assert_eq!((report.samples, report.dim), (20, 1));

    // A deep ensemble, trained once and copied for every fresh estimator.
    let members = DeepEnsemble::new(
        NetworkLearnerConfig {
            network: NetworkConfig {
                hidden: vec![16],
                ..NetworkConfig::default()
            },
            epochs: 2,
            ..NetworkLearnerConfig::default()
        },
        3,
    )
    .unwrap()
    .fit(&data, 6)
    .unwrap();
    let report = check_estimator(|| Ok(members.clone()), &obs, 6).unwrap();
    assert_eq!(report.samples, 3);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// MC-Dropout's batched fast path (`sample_each`, one forward pass for
    /// every lane) equals its single calls on any observations, commands,
    /// sample counts, dropout rates and seeds.
    #[test]
    fn mc_dropout_passes_on_any_observations(
        observations in observation_sets(5, 3, 12),
        samples in 1usize..40,
        dropout in 0.0f64..0.9,
        init in any::<u64>(),
        seed in any::<u64>(),
    ) {
        let shape = InputShape { features: 5, image: None, actions: 2 };
        let config = NetworkConfig {
            hidden: vec![24, 16],
            num_commands: 3,
            dropout_fc: dropout,
            ..NetworkConfig::default()
        };
        let policy = NetworkPolicy::init(config, shape, ActionConfig::default(), init).unwrap();
        let report = check_estimator(|| McDropout::new(policy.clone(), samples), &observations, seed);
        prop_assert!(report.is_ok(), "{:?}", report);
    }
}

#[test]
fn camera_mc_dropout_passes() {
    let image = [3, 24, 32];
    let shape = InputShape {
        features: 1,
        image: Some(image),
        actions: 2,
    };
    let config = NetworkConfig {
        hidden: vec![16],
        dropout_conv: 0.2,
        dropout_fc: 0.4,
        ..NetworkConfig::default()
    };
    let policy = NetworkPolicy::init(config, shape, ActionConfig::default(), 4).unwrap();
    let obs: Vec<Observation> = (0..4)
        .map(|k| {
            let mut picture = Image::zeros(image[0], image[1], image[2]);
            for (i, p) in picture.pixels.iter_mut().enumerate() {
                *p = ((i + 11 * k) * 37 % 256) as u8;
            }
            Observation {
                features: vec![0.1 * k as f32],
                image: Some(picture),
                command: (k % 4) as u8,
            }
        })
        .collect();
    let report = check_estimator(|| McDropout::new(policy.clone(), 8), &obs, 8).unwrap();
    assert_eq!((report.samples, report.dim), (8, 2));
}

/// Samples `[offset + observation's first feature + noise]`, `n` of them.
fn draw(observation: &Observation, n: usize, rng: &mut UailRng, offset: f32) -> Samples {
    let x = observation.features[0];
    Samples::new(
        1,
        (0..n).map(|_| offset + x + rng.random::<f32>()).collect(),
    )
    .unwrap()
}

/// The rule a broken estimator is caught by.
fn caught<U: UncertaintyEstimator>(make: impl FnMut() -> uail::Result<U>) -> &'static str {
    match check_estimator(make, &lane_observations(), 1) {
        Err(EstimatorError::Violation { rule, .. }) => rule,
        other => panic!("a broken estimator passed: {other:?}"),
    }
}

struct Honest;
impl UncertaintyEstimator for Honest {
    fn num_samples(&self) -> usize {
        4
    }
    fn sample(&mut self, o: &Observation, rng: &mut UailRng) -> uail::Result<Samples> {
        Ok(draw(o, 4, rng, 0.0))
    }
    fn independent_draws(&self) -> bool {
        true
    }
}

/// Draws from a counter shared by every copy: not reproducible.
static DRIFT: AtomicU64 = AtomicU64::new(0);
struct Drifting;
impl UncertaintyEstimator for Drifting {
    fn num_samples(&self) -> usize {
        4
    }
    fn sample(&mut self, o: &Observation, rng: &mut UailRng) -> uail::Result<Samples> {
        let offset = DRIFT.fetch_add(1, Ordering::Relaxed) as f32;
        Ok(draw(o, 4, rng, offset))
    }
}

/// Claims independent draws but keeps a generator of its own.
struct OwnGenerator(UailRng);
impl UncertaintyEstimator for OwnGenerator {
    fn num_samples(&self) -> usize {
        4
    }
    fn sample(&mut self, o: &Observation, _: &mut UailRng) -> uail::Result<Samples> {
        Ok(draw(o, 4, &mut self.0, 0.0))
    }
    fn independent_draws(&self) -> bool {
        true
    }
}

/// A `sample_each` that shares the first generator among all observations.
struct SharedEach;
impl UncertaintyEstimator for SharedEach {
    fn num_samples(&self) -> usize {
        4
    }
    fn sample(&mut self, o: &Observation, rng: &mut UailRng) -> uail::Result<Samples> {
        Ok(draw(o, 4, rng, 0.0))
    }
    fn sample_each(
        &mut self,
        observations: &[&Observation],
        rngs: &mut [&mut UailRng],
    ) -> Vec<uail::Result<Samples>> {
        let first = &mut *rngs[0];
        observations
            .iter()
            .map(|o| Ok(draw(o, 4, first, 0.0)))
            .collect()
    }
}

/// A `sample_batch` that forgets the last observation.
struct ShortBatch;
impl UncertaintyEstimator for ShortBatch {
    fn num_samples(&self) -> usize {
        4
    }
    fn sample(&mut self, o: &Observation, rng: &mut UailRng) -> uail::Result<Samples> {
        Ok(draw(o, 4, rng, 0.0))
    }
    fn sample_batch(
        &mut self,
        observations: &[Observation],
        rng: &mut UailRng,
    ) -> uail::Result<Vec<Samples>> {
        let kept = &observations[..observations.len() - 1];
        kept.iter().map(|o| self.sample(o, rng)).collect()
    }
}

/// A `sample_batch` that draws from a counter shared by every copy.
struct DriftingBatch;
impl UncertaintyEstimator for DriftingBatch {
    fn num_samples(&self) -> usize {
        4
    }
    fn sample(&mut self, o: &Observation, rng: &mut UailRng) -> uail::Result<Samples> {
        Ok(draw(o, 4, rng, 0.0))
    }
    fn sample_batch(
        &mut self,
        observations: &[Observation],
        rng: &mut UailRng,
    ) -> uail::Result<Vec<Samples>> {
        let offset = BATCH_DRIFT.fetch_add(1, Ordering::Relaxed) as f32;
        Ok(observations
            .iter()
            .map(|o| draw(o, 4, rng, offset))
            .collect())
    }
}
static BATCH_DRIFT: AtomicU64 = AtomicU64::new(0);

/// Says five samples, gives four.
struct Miscounted;
impl UncertaintyEstimator for Miscounted {
    fn num_samples(&self) -> usize {
        5
    }
    fn sample(&mut self, o: &Observation, rng: &mut UailRng) -> uail::Result<Samples> {
        Ok(draw(o, 4, rng, 0.0))
    }
}

#[test]
fn broken_estimators_are_caught_by_the_rule_they_break() {
    check_estimator(|| Ok(Honest), &lane_observations(), 1).unwrap();
    assert!(caught(|| Ok(Drifting)).contains("same seed"));
    assert!(caught(|| Ok(OwnGenerator(rng_from_seed(3)))).contains("independent_draws"));
    assert!(caught(|| Ok(SharedEach)).contains("`sample_each`"));
    assert!(caught(|| Ok(ShortBatch)).contains("one sample set per observation"));
    assert!(caught(|| Ok(DriftingBatch)).contains("same seed"));
    assert!(caught(|| Ok(Miscounted)).contains("num_samples()"));
    // A failing build is reported as such.
    let e = check_estimator(
        || -> uail::Result<Honest> { Err(uail::Error::State("no model".into())) },
        &lane_observations(),
        1,
    )
    .unwrap_err();
    assert!(matches!(e, EstimatorError::Run { call: "make", .. }), "{e}");
}
