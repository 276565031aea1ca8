//! Every built-in uncertainty estimator passes `check_estimator`, and broken
//! estimators are caught, each by the rule it breaks.

use std::sync::atomic::{AtomicU64, Ordering};

use proptest::prelude::*;
use rand::Rng;
use uail::aggregation::{Aggregator, BehaviorCloning, Budget};
use uail::dataset::Dataset;
use uail::env::{Image, Observation};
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
    Aggregator::new(
        PointLane::new(PointLaneConfig::default()).unwrap(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        BehaviorCloning,
    )
    .demonstrations(Budget::frames(360), 0)
    .unwrap()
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

/// What a test estimator gets wrong.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    /// Nothing: it must pass.
    None,
    /// `sample` draws from a counter shared by every copy: not reproducible.
    DriftingSample,
    /// Claims independent draws but keeps a generator of its own.
    OwnGenerator,
    /// `sample_each` shares the first generator among all observations.
    SharedEach,
    /// `sample_batch` forgets the last observation.
    ShortBatch,
    /// `sample_batch` draws from a counter shared by every copy.
    DriftingBatch,
    /// Says five samples, gives four.
    Miscounted,
    /// Claims independent draws, but each `sample_each` call shifts the
    /// samples of the next (state kept across lockstep steps).
    EachCarries,
}

static DRIFT: AtomicU64 = AtomicU64::new(0);

struct Faulty {
    fault: Fault,
    own: UailRng,
    each_calls: usize,
}

fn faulty(fault: Fault) -> impl FnMut() -> uail::Result<Faulty> {
    move || {
        Ok(Faulty {
            fault,
            own: rng_from_seed(3),
            each_calls: 0,
        })
    }
}

impl UncertaintyEstimator for Faulty {
    fn num_samples(&self) -> usize {
        if self.fault == Fault::Miscounted {
            5
        } else {
            4
        }
    }
    fn sample(&mut self, o: &Observation, rng: &mut UailRng) -> uail::Result<Samples> {
        Ok(match self.fault {
            Fault::DriftingSample => {
                let offset = DRIFT.fetch_add(1, Ordering::Relaxed) as f32;
                draw(o, 4, rng, offset)
            }
            Fault::OwnGenerator => draw(o, 4, &mut self.own, 0.0),
            _ => draw(o, 4, rng, 0.0),
        })
    }
    fn sample_batch(
        &mut self,
        observations: &[Observation],
        rng: &mut UailRng,
    ) -> uail::Result<Vec<Samples>> {
        let (kept, offset) = match self.fault {
            Fault::ShortBatch => (&observations[..observations.len() - 1], 0.0),
            Fault::DriftingBatch => (observations, DRIFT.fetch_add(1, Ordering::Relaxed) as f32),
            _ => (observations, 0.0),
        };
        Ok(kept.iter().map(|o| draw(o, 4, rng, offset)).collect())
    }
    fn sample_each(
        &mut self,
        observations: &[&Observation],
        rngs: &mut [&mut UailRng],
    ) -> Vec<uail::Result<Samples>> {
        if self.fault == Fault::SharedEach {
            let first = &mut *rngs[0];
            return observations
                .iter()
                .map(|o| Ok(draw(o, 4, first, 0.0)))
                .collect();
        }
        if self.fault == Fault::EachCarries {
            let offset = self.each_calls as f32;
            self.each_calls += 1;
            return observations
                .iter()
                .zip(rngs.iter_mut())
                .map(|(o, rng)| Ok(draw(o, 4, rng, offset)))
                .collect();
        }
        observations
            .iter()
            .zip(rngs.iter_mut())
            .map(|(o, rng)| self.sample(o, rng))
            .collect()
    }
    fn independent_draws(&self) -> bool {
        matches!(
            self.fault,
            Fault::None | Fault::OwnGenerator | Fault::EachCarries
        )
    }
}

/// The rule a broken estimator is caught by.
fn caught(fault: Fault) -> &'static str {
    match check_estimator(faulty(fault), &lane_observations(), 1) {
        Err(EstimatorError::Violation { rule, .. }) => rule,
        other => panic!("{fault:?} passed: {other:?}"),
    }
}

#[test]
fn broken_estimators_are_caught_by_the_rule_they_break() {
    check_estimator(faulty(Fault::None), &lane_observations(), 1).unwrap();
    assert!(caught(Fault::DriftingSample).contains("same seed"));
    assert!(caught(Fault::OwnGenerator).contains("independent_draws"));
    assert!(caught(Fault::SharedEach).contains("`sample_each`"));
    assert!(caught(Fault::ShortBatch).contains("one sample set per observation"));
    assert!(caught(Fault::DriftingBatch).contains("same seed"));
    assert!(caught(Fault::Miscounted).contains("num_samples()"));
    assert!(caught(Fault::EachCarries).contains("independent_draws"));
    // One observation could not show an order's effect.
    let e = check_estimator(faulty(Fault::None), &lane_observations()[..1], 1).unwrap_err();
    assert!(
        matches!(e, EstimatorError::TooFewObservations { given: 1 }),
        "{e}"
    );
    // A failing build is reported as such.
    let e = check_estimator(
        || -> uail::Result<Faulty> { Err(uail::Error::State("no model".into())) },
        &lane_observations(),
        1,
    )
    .unwrap_err();
    assert!(matches!(e, EstimatorError::Run { call: "make", .. }), "{e}");
}
