//! The outside crate's checks: its gate passes `uail`'s conformance suite
//! alone and beside a target-rate UAIL (under proptest), UAIL is calibrated
//! inside the composite, and a trained network evaluates on a driving suite
//! in parallel.

use proptest::prelude::*;
use uail::aggregation::{AggregationConfig, Aggregator, Budget, Controller};
use uail::drive::benchmark::{Suite, SuiteConfig};
use uail::drive::{run_suite_policy, DriveConfig, DriveEnv, DriveExpert, ExpertConfig};
use uail::policy::network::ActionMode;
use uail::policy::{Learner, LinearLearner, NetworkLearner, NetworkLearnerConfig};
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::testing::strategies::{conformance_configs, point_lane_beds};
use uail::testing::{check_gate, record, ConformanceConfig, PointLaneBed};
use uail::uncertainty::{Bootstrap, SampleVariance};
use uail_outside::{composed, BudgetedDisagreement};

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    #[test]
    fn the_gate_and_the_composite_pass_the_conformance_suite(
        bed in point_lane_beds(),
        config in conformance_configs(),
        tolerance in 0.0f32..0.5,
        budget in 0usize..40,
        rate in 0.0f64..=1.0,
    ) {
        let alone = || BudgetedDisagreement::new(tolerance, budget).unwrap();
        if let Err(e) = check_gate(&bed, alone, &config) {
            prop_assert!(false, "alone on {bed:?}, {config:?}: {e}");
        }
        let both = || composed(tolerance, budget, rate).unwrap();
        if let Err(e) = check_gate(&bed, both, &config) {
            prop_assert!(false, "with UAIL on {bed:?}, {config:?}: {e}");
        }
    }
}

#[test]
fn the_budget_caps_expert_frames_per_episode() {
    let recording = record(
        &PointLaneBed::default(),
        // Tolerance 0: every frame strays, so the budget alone decides.
        &mut || BudgetedDisagreement::new(0.0, 3).unwrap(),
        &ConformanceConfig::default(),
    )
    .unwrap();
    assert!(!recording.episodes.is_empty());
    for episode in &recording.episodes {
        let expert = episode
            .frames
            .iter()
            .filter(|f| f.decision.controller == Controller::Expert)
            .count();
        assert_eq!(expert, 3.min(episode.frames.len()), "seed {}", episode.seed);
    }
}

#[test]
fn uail_is_calibrated_inside_the_composite() {
    let mut aggregator = Aggregator::new(
        PointLane::new(PointLaneConfig::default()).unwrap(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        composed(0.3, 10, 0.1).unwrap(),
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
    let (_, uail) = aggregator.gate().parts();
    // The placeholder η = 123 is replaced: bootstrap variances on PointLane
    // are orders of magnitude smaller.
    assert!(
        uail.eta() < 1.0 && uail.eta().is_finite(),
        "η = {}",
        uail.eta()
    );
}

#[test]
fn a_trained_network_evaluates_on_a_suite_in_parallel() {
    let env = DriveEnv::new(DriveConfig {
        town: "town2".into(),
        npcs: 0,
        ..DriveConfig::default()
    })
    .unwrap();
    let expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    let mut config = NetworkLearnerConfig::default();
    config.network.hidden = vec![32, 32];
    config.epochs = 3;
    config.action.mode = ActionMode::Deterministic;
    let mut learner = NetworkLearner::new(config.clone()).unwrap();
    let mut aggregator = Aggregator::new(
        env,
        expert,
        NetworkLearner::new(config).unwrap(),
        uail::aggregation::BehaviorCloning,
    );
    let data = aggregator.demonstrations(Budget::frames(1500), 3).unwrap();
    let policy = learner.fit(&data, 4).unwrap();
    assert_eq!(learner.history().len(), 3, "every epoch ran");
    let suite = |parallel| SuiteConfig {
        town: "town2".into(),
        suite: Suite::Intersections,
        episodes: 4,
        npcs: Some(0),
        parallel,
        ..SuiteConfig::default()
    };
    let parallel = run_suite_policy(&suite(true), "outside", &policy).unwrap();
    let serial = run_suite_policy(&suite(false), "outside", &policy).unwrap();
    assert_eq!(parallel.report.summary.episodes, 4);
    assert_eq!(parallel.driver, "outside");
    assert!(
        parallel.report.summary.distance_km > 0.0,
        "the network drove"
    );
    // Each worker drives its own clone: the results do not depend on the
    // threads.
    assert_eq!(parallel.report, serial.report);
}
