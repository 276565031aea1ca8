//! Bad configurations and bad values give errors that name what is wrong.

use uail::aggregation::{
    AggregationConfig, Aggregator, BehaviorCloning, Budget, Dagger, Uail, UailConfig,
};
use uail::dataset::Dataset;
use uail::env::Observation;
use uail::expert::Expert;
use uail::policy::{Learner, LinearLearner, Policy};
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::uncertainty::Bootstrap;
use uail::Error;

fn env() -> PointLane {
    PointLane::new(PointLaneConfig::default()).unwrap()
}

fn demonstrations() -> Dataset {
    Aggregator::new(
        env(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        BehaviorCloning,
    )
    .demonstrations(Budget::frames(300), 0)
    .unwrap()
}

fn field(err: Error) -> &'static str {
    match err {
        Error::InvalidParameter { name, .. } => name,
        other => panic!("expected InvalidParameter, got {other:?}"),
    }
}

#[test]
fn out_of_range_parameters_name_their_field() {
    assert_eq!(
        field(Bootstrap::new(LinearLearner::default(), 0).unwrap_err()),
        "members"
    );
    assert_eq!(
        field(Bootstrap::new(LinearLearner::default(), 1).unwrap_err()),
        "members"
    );
    assert_eq!(
        field(
            Uail::new(UailConfig {
                eta: -0.5,
                window: 5
            })
            .unwrap_err()
        ),
        "eta"
    );
    assert_eq!(
        field(
            Uail::new(UailConfig {
                eta: f64::NAN,
                window: 5
            })
            .unwrap_err()
        ),
        "eta"
    );
    assert_eq!(
        field(
            Uail::new(UailConfig {
                eta: 1.0,
                window: 0
            })
            .unwrap_err()
        ),
        "window"
    );
    assert_eq!(
        field(Dagger::stochastic_mixing(1.4).unwrap_err()),
        "agent_share"
    );
    assert_eq!(
        field(
            LinearLearner { alpha: -1.0 }
                .fit(&demonstrations(), 0)
                .unwrap_err()
        ),
        "alpha"
    );

    let mut aggregator = Aggregator::new(
        env(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        BehaviorCloning,
    );
    let mut dataset = demonstrations();
    for (config, name) in [
        (
            AggregationConfig {
                rounds: 0,
                ..Default::default()
            },
            "rounds",
        ),
        (
            AggregationConfig {
                budget: Budget::frames(0),
                ..Default::default()
            },
            "frames",
        ),
        (
            AggregationConfig {
                budget: Budget::labels(0, 10),
                ..Default::default()
            },
            "labels",
        ),
    ] {
        assert_eq!(
            field(aggregator.run(&mut dataset, &config).unwrap_err()),
            name
        );
    }
}

#[test]
fn a_gate_needing_uncertainty_without_an_estimator_is_refused() {
    let gate = Uail::new(UailConfig::default()).unwrap();
    let mut aggregator = Aggregator::new(
        env(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        gate,
    );
    let err = aggregator
        .run(&mut demonstrations(), &AggregationConfig::default())
        .unwrap_err();
    assert!(
        matches!(err, Error::MissingUncertainty { ref gate } if gate == "uail"),
        "{err}"
    );
}

#[test]
fn an_empty_initial_dataset_is_refused() {
    let mut aggregator = Aggregator::new(
        env(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        BehaviorCloning,
    );
    let err = aggregator
        .run(&mut Dataset::new(), &AggregationConfig::default())
        .unwrap_err();
    assert!(matches!(err, Error::EmptyDataset { .. }));
}

/// A learner whose policies answer with two action components for a 1-D task.
struct WideLearner;
#[derive(Debug)]
struct WidePolicy;
impl Policy for WidePolicy {
    fn act(&mut self, _: &Observation) -> uail::Result<Vec<f32>> {
        Ok(vec![0.0, 0.0])
    }
}
impl Learner for WideLearner {
    type Model = WidePolicy;
    fn fit(&mut self, _: &Dataset, _: u64) -> uail::Result<WidePolicy> {
        Ok(WidePolicy)
    }
}

#[test]
fn an_action_of_the_wrong_dimension_is_an_error_at_its_step() {
    let mut aggregator = Aggregator::new(
        env(),
        PointLaneExpert::default(),
        WideLearner,
        BehaviorCloning,
    );
    let err = aggregator
        .run(&mut demonstrations(), &AggregationConfig::default())
        .unwrap_err();
    match err {
        Error::DimensionMismatch {
            what,
            expected: 1,
            got: 2,
        } => {
            assert_eq!(what, "agent action at round 0, step 0")
        }
        other => panic!("unexpected {other:?}"),
    }
}

/// An expert that turns to NaN after a number of calls.
struct FailingExpert {
    calls: usize,
    fail_at: usize,
}
impl Expert<PointLane> for FailingExpert {
    fn act(&mut self, env: &PointLane) -> uail::Result<Vec<f32>> {
        self.calls += 1;
        if self.calls > self.fail_at {
            Ok(vec![f32::NAN])
        } else {
            PointLaneExpert::default().act(env)
        }
    }
}

#[test]
fn a_nan_from_the_expert_stops_collection_without_losing_frames() {
    let expert = FailingExpert {
        calls: 0,
        fail_at: 450,
    };
    let mut aggregator = Aggregator::new(env(), expert, LinearLearner::default(), BehaviorCloning);
    let mut dataset = demonstrations();
    let d0 = dataset.len();
    let config = AggregationConfig {
        rounds: 1,
        budget: Budget::labels(1_000, 2_000),
        ..Default::default()
    };
    let err = aggregator.run(&mut dataset, &config).unwrap_err();
    assert!(
        matches!(&err, Error::NonFinite { what, .. } if what == "expert action at round 0, step 50"),
        "{err}"
    );
    // Two full 200-step episodes plus the 50 good frames of the third are kept,
    // the third marked as cut by the error.
    assert_eq!(dataset.len(), d0 + 450);
    let ends: Vec<_> = dataset
        .episodes()
        .iter()
        .rev()
        .take(3)
        .map(|e| e.end)
        .collect();
    use uail::dataset::EpisodeEnd::{Failed, Truncated};
    assert_eq!(ends, [Failed, Truncated, Truncated]);
    assert!(dataset.frames().all(|f| f.label[0].is_finite()));
}

/// An expert that answers NaN on every 37th call.
struct FlakyExpert(usize);
impl Expert<PointLane> for FlakyExpert {
    fn act(&mut self, env: &PointLane) -> uail::Result<Vec<f32>> {
        self.0 += 1;
        if self.0.is_multiple_of(37) {
            Ok(vec![f32::NAN])
        } else {
            PointLaneExpert::default().act(env)
        }
    }
}

#[test]
fn bad_values_can_be_dropped_instead() {
    use uail::aggregation::{Collector, OnBadValue};
    let mut env = env();
    let mut expert = FlakyExpert(0);
    let mut policy = LinearLearner::default().fit(&demonstrations(), 0).unwrap();
    let mut dataset = Dataset::new();
    let stats = Collector::new(&mut env, &mut expert)
        .on_bad_value(OnBadValue::DropFrame)
        .collect(
            &mut policy,
            None,
            &mut BehaviorCloning,
            &Budget::frames(1_000),
            0,
            5,
            &mut dataset,
        )
        .unwrap();
    assert!(stats.dropped_frames > 0);
    assert_eq!(stats.frames + stats.dropped_frames, 1_000);
    assert_eq!(dataset.len(), stats.labels);
    // An episode closed by a dropped frame says so (one dropped at an
    // episode's first frame leaves nothing to store).
    let dropped = dataset
        .episodes()
        .iter()
        .filter(|e| e.end == uail::dataset::EpisodeEnd::Dropped)
        .count();
    assert!(dropped > 0 && dropped <= stats.dropped_frames, "{dropped}");
    assert!(dataset.frames().all(|f| f.label[0].is_finite()));
}

/// A PointLane whose observation grows a feature after ten steps.
struct GrowingObservation(PointLane, usize);
impl uail::env::Environment for GrowingObservation {
    fn action_dim(&self) -> usize {
        1
    }
    fn reset(&mut self, seed: u64) -> uail::Result<Observation> {
        self.1 = 0;
        self.0.reset(seed)
    }
    fn step(&mut self, action: &[f32]) -> uail::Result<uail::env::Step> {
        self.1 += 1;
        let mut step = self.0.step(action)?;
        if self.1 >= 10 {
            step.observation.features.push(0.0);
        }
        Ok(step)
    }
}
impl Expert<GrowingObservation> for PointLaneExpert {
    fn act(&mut self, env: &GrowingObservation) -> uail::Result<Vec<f32>> {
        Expert::<PointLane>::act(self, &env.0)
    }
}

#[test]
fn an_observation_that_changes_size_mid_episode_is_an_error_at_its_step() {
    use uail::aggregation::Collector;
    let mut env = GrowingObservation(env(), 0);
    let mut expert = PointLaneExpert::default();
    let mut policy = LinearLearner::default().fit(&demonstrations(), 0).unwrap();
    let mut dataset = Dataset::new();
    let err = Collector::new(&mut env, &mut expert)
        .collect(
            &mut policy,
            None,
            &mut BehaviorCloning,
            &Budget::frames(100),
            0,
            5,
            &mut dataset,
        )
        .unwrap_err();
    assert_eq!(
        err.to_string(),
        "dimension mismatch in observation features at round 0, step 10: expected 3, got 4"
    );
    assert_eq!(dataset.len(), 10);
}
