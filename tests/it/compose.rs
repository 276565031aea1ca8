//! Composite gates calibrate every part (the example's `Either` of a
//! target-rate UAIL and DAgger's mixing).

use uail::aggregation::{
    AggregationConfig, Aggregator, Budget, Dagger, Either, FirstThen, HeldOut, Uail, UailConfig,
};
use uail::policy::LinearLearner;
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::uncertainty::{Bootstrap, SampleVariance};

fn target_rate_uail() -> Uail {
    Uail::new(UailConfig {
        eta: 123.0,
        window: 5,
    })
    .unwrap()
    .with_target_rate(0.1, HeldOut::Training)
    .unwrap()
}

#[test]
fn both_parts_of_a_composite_are_calibrated() {
    let gate = Either::new(target_rate_uail(), Dagger::stochastic_mixing(0.8).unwrap());
    let mut aggregator = Aggregator::new(
        PointLane::new(PointLaneConfig::default()).unwrap(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        gate,
    )
    .with_uncertainty(
        Bootstrap::new(LinearLearner::default(), 5).unwrap(),
        SampleVariance,
    );
    let mut data = aggregator.demonstrations(Budget::frames(300), 1).unwrap();
    let config = AggregationConfig {
        rounds: 2,
        budget: Budget::frames(400),
        ..Default::default()
    };
    aggregator.run(&mut data, &config).unwrap();
    let (uail, _) = aggregator.gate().parts();
    // The placeholder η = 123 is replaced by the calibrated one (bootstrap
    // variances on PointLane are many orders of magnitude smaller).
    assert!(
        uail.eta() < 1.0,
        "UAIL inside Either kept η = {}",
        uail.eta()
    );
    assert!(uail.eta().is_finite());
}

#[test]
fn first_then_calibrates_the_second_gate_when_it_takes_over() {
    let gate = FirstThen::new(
        Dagger::stochastic_mixing(0.0).unwrap(),
        1,
        target_rate_uail(),
    );
    let mut aggregator = Aggregator::new(
        PointLane::new(PointLaneConfig::default()).unwrap(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        gate,
    )
    .with_uncertainty(
        Bootstrap::new(LinearLearner::default(), 5).unwrap(),
        SampleVariance,
    );
    let mut data = aggregator.demonstrations(Budget::frames(300), 2).unwrap();
    let config = AggregationConfig {
        rounds: 2,
        budget: Budget::frames(400),
        ..Default::default()
    };
    let outcome = aggregator.run(&mut data, &config).unwrap();
    // Round 0: mixing with no agent share, the expert drives everything.
    assert_eq!(outcome.rounds[0].expert_share(), 1.0);
    // Round 1: UAIL at a 10% target, the learner drives most frames.
    assert!(
        outcome.rounds[1].expert_share() < 0.9,
        "{:?}",
        outcome.rounds[1]
    );
}
