//! The driving environment with the crate's learning loop, and robustness of
//! the environment and expert in arbitrary states.

use proptest::prelude::*;
use uail::aggregation::{AggregationConfig, Aggregator, Budget, Dagger};
use uail::drive::benchmark::{run_suite_with, Suite, SuiteConfig};
use uail::drive::geometry::Vec2;
use uail::drive::vehicle::VehicleState;
use uail::drive::{DriveConfig, DriveEnv, DriveExpert, ExpertConfig};
use uail::env::Environment;
use uail::eval::{Agent, PolicyAgent, RandomAgent};
use uail::expert::Expert;
use uail::policy::LinearLearner;

#[test]
fn dagger_runs_on_the_driving_env_and_the_policy_is_evaluable() {
    let env = DriveEnv::new(DriveConfig {
        town: "town2".into(),
        npcs: 5,
        ..Default::default()
    })
    .unwrap();
    let expert = DriveExpert::new(ExpertConfig::default()).unwrap();
    let mut aggregator = Aggregator::new(
        env,
        expert,
        LinearLearner::default(),
        Dagger::stochastic_mixing(0.4).unwrap(),
    );
    // Enough frames for every command to occur: the ridge learner rejects
    // constant feature columns.
    let mut dataset = aggregator.demonstrations(Budget::frames(3000), 1).unwrap();
    let config = AggregationConfig {
        rounds: 2,
        budget: Budget::frames(400),
        seed: 2,
        ..Default::default()
    };
    let outcome = aggregator.run(&mut dataset, &config).unwrap();
    assert_eq!(outcome.rounds.len(), 2);
    assert!(outcome.rounds[1].agent_frames > 0);
    // The learned linear policy runs through the suite runner.
    let model = outcome.model;
    let report = run_suite_with(
        &SuiteConfig {
            town: "town2".into(),
            suite: Suite::Intersections,
            episodes: 3,
            ..Default::default()
        },
        "linear",
        || -> Box<dyn Agent<DriveEnv> + Send> { Box::new(PolicyAgent(model.clone())) },
    )
    .unwrap();
    assert_eq!(report.report.summary.episodes, 3);
    assert_eq!(report.driver, "linear");
}

#[test]
fn random_driving_keeps_observations_finite() {
    let mut env = DriveEnv::new(DriveConfig {
        town: "town1".into(),
        npcs: 20,
        ..Default::default()
    })
    .unwrap();
    let mut agent = RandomAgent::new(4);
    for seed in 0..20 {
        let mut obs = env.reset(seed).unwrap();
        Agent::<DriveEnv>::reset(&mut agent, seed);
        loop {
            assert!(
                obs.features.iter().all(|v| v.is_finite()),
                "{:?}",
                obs.features
            );
            let a = agent.act(&env, &obs).unwrap();
            let step = env.step(&a).unwrap();
            let done = step.done();
            obs = step.observation;
            if done {
                break;
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn the_expert_answers_in_any_state(x in -30.0f64..430.0, y in -30.0f64..250.0, heading in -3.2f64..3.2, speed in 0.0f64..15.0, seed in 0u64..1000) {
        let mut env = DriveEnv::new(DriveConfig { town: "town1".into(), npcs: 8, ..Default::default() }).unwrap();
        env.reset(seed).unwrap();
        let obs = env.place_ego(VehicleState { pos: Vec2::new(x, y), heading, speed, ..Default::default() }).unwrap();
        prop_assert!(obs.features.iter().all(|v| v.is_finite()));
        let mut expert = DriveExpert::new(ExpertConfig::default()).unwrap();
        expert.reset(seed);
        let a = expert.act(&env).unwrap();
        prop_assert!(a.len() == 2 && a.iter().all(|v| v.is_finite() && v.abs() <= 1.0));
        let step = env.step(&a).unwrap();
        prop_assert!(step.observation.features.iter().all(|v| v.is_finite()));
    }
}
