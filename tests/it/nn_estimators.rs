//! Deep ensembles and bootstrapped trees behind the estimator traits, and the
//! neural pieces inside the paper's Algorithm 1.

use uail::aggregation::{AggregationConfig, Aggregator, Budget, Uail, UailConfig};
use uail::dataset::{Dataset, Episode, Frame};
use uail::env::{Environment, Observation};
use uail::expert::Expert;
use uail::policy::network::{ActionConfig, ActionMode, NetworkConfig};
use uail::policy::{NetworkLearner, NetworkLearnerConfig};
use uail::rng::rng_from_seed;
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::uncertainty::{
    bootstrapped_trees, DeepEnsemble, EnsembleDisagreement, McDropoutBuilder, PaperScore,
    TreeConfig, UncertaintyEstimator, UncertaintyScore,
};

fn demonstrations(seeds: std::ops::Range<u64>) -> Dataset {
    let mut env = PointLane::new(PointLaneConfig::default()).unwrap();
    let mut expert = PointLaneExpert::default();
    let mut episodes = Vec::new();
    for seed in seeds {
        let mut obs = env.reset(seed).unwrap();
        let mut episode = Episode::new(seed);
        for step in 0..200 {
            let action = expert.act(&env).unwrap();
            episode.push(Frame::expert(obs, action.clone(), step));
            let s = env.step(&action).unwrap();
            let done = s.done();
            obs = s.observation;
            if done {
                break;
            }
        }
        episodes.push(episode);
    }
    Dataset::from_episodes(episodes).unwrap()
}

fn small_config() -> NetworkLearnerConfig {
    NetworkLearnerConfig {
        network: NetworkConfig {
            hidden: vec![32, 32],
            dropout_fc: 0.1,
            ..NetworkConfig::default()
        },
        epochs: 15,
        ..NetworkLearnerConfig::default()
    }
}

/// Mean disagreement on frames like the training data and on frames far outside it.
fn in_and_out(estimator: &mut impl UncertaintyEstimator, data: &Dataset) -> (f64, f64) {
    let mut rng = rng_from_seed(0);
    let inside: Vec<Observation> = data
        .frames()
        .step_by(10)
        .map(|f| f.observation.clone())
        .collect();
    let outside: Vec<Observation> = inside
        .iter()
        .map(|o| Observation::from_features(o.features.iter().map(|v| v * 8.0 + 4.0).collect()))
        .collect();
    let mean = |obs: &[Observation], e: &mut dyn UncertaintyEstimator, rng: &mut _| {
        let sets = e.sample_batch(obs, rng).unwrap();
        sets.iter()
            .map(|s| EnsembleDisagreement.score(s, None).unwrap())
            .sum::<f64>()
            / sets.len() as f64
    };
    (
        mean(&inside, estimator, &mut rng),
        mean(&outside, estimator, &mut rng),
    )
}

#[test]
fn deep_ensemble_disagrees_more_off_the_data() {
    let data = demonstrations(0..8);
    let mut builder = DeepEnsemble::new(small_config(), 4).unwrap();
    let mut members = builder.fit(&data, 3).unwrap();
    assert_eq!(members.num_samples(), 4);
    let (inside, outside) = in_and_out(&mut members, &data);
    println!("deep ensemble disagreement: in {inside:.4}, out {outside:.4}");
    assert!(outside > 2.0 * inside, "in {inside}, out {outside}");
    // Same seed, same members.
    let obs = data.frames().next().unwrap().observation.clone();
    let mut again = DeepEnsemble::new(small_config(), 4)
        .unwrap()
        .fit(&data, 3)
        .unwrap();
    let mut rng = rng_from_seed(0);
    assert_eq!(
        members.sample(&obs, &mut rng).unwrap(),
        again.sample(&obs, &mut rng).unwrap()
    );
}

#[test]
fn bootstrapped_trees_disagree_more_off_the_data() {
    let data = demonstrations(0..8);
    let mut bag = bootstrapped_trees(TreeConfig::default(), 10)
        .unwrap()
        .fit(&data, 1)
        .unwrap();
    let (inside, outside) = in_and_out(&mut bag, &data);
    println!("trees disagreement: in {inside:.4}, out {outside:.4}");
    assert!(outside > inside, "in {inside}, out {outside}");
    assert!(bootstrapped_trees(TreeConfig::default(), 1).is_err());
    let bad = TreeConfig {
        min_samples_split: 1,
        ..TreeConfig::default()
    };
    assert!(bootstrapped_trees(bad, 5).is_err());
    let wrong = Observation::from_features(vec![0.0; 7]);
    assert!(bag.sample(&wrong, &mut rng_from_seed(0)).is_err());
}

#[test]
fn mc_dropout_scores_drive_uail_rounds() {
    // The paper's combination: MC-Dropout + U, gating an aggregation run.
    let mut config = small_config();
    config.network.dropout_fc = 0.3;
    config.epochs = 5;
    config.action = ActionConfig {
        mode: ActionMode::Deterministic,
        ..ActionConfig::default()
    };
    let mut aggregator = Aggregator::new(
        PointLane::new(PointLaneConfig::default()).unwrap(),
        PointLaneExpert::default(),
        NetworkLearner::new(config).unwrap(),
        Uail::new(UailConfig {
            eta: 0.5,
            window: 5,
        })
        .unwrap(),
    )
    .with_uncertainty(McDropoutBuilder::default(), PaperScore::default());
    let mut dataset = aggregator.demonstrations(Budget::frames(400), 7).unwrap();
    let run = AggregationConfig {
        rounds: 2,
        budget: Budget::labels(300, 1_500),
        ..AggregationConfig::default()
    };
    let outcome = aggregator.run(&mut dataset, &run).unwrap();
    assert_eq!(outcome.rounds.len(), 2);
    let scored: Vec<f64> = dataset.frames().filter_map(|f| f.uncertainty).collect();
    assert!(!scored.is_empty() && scored.iter().all(|u| u.is_finite() && *u >= 0.0));
    assert!(scored.iter().any(|&u| u > 0.0));
}
