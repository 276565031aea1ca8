//! The branched network learns from expert demonstrations (PointLane).

use uail::dataset::{Dataset, Episode, Frame};
use uail::env::Environment;
use uail::expert::Expert;
use uail::policy::network::{ActionConfig, ActionMode, Loss, NetworkConfig};
use uail::policy::{Learner, NetworkLearner, NetworkLearnerConfig, Policy, TrainingStart};
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};

fn demonstrations(seeds: std::ops::Range<u64>) -> Dataset {
    let mut env = PointLane::new(PointLaneConfig::default()).unwrap();
    let mut expert = PointLaneExpert::default();
    let mut episodes = Vec::new();
    for seed in seeds {
        let mut obs = env.reset(seed).unwrap();
        Expert::<PointLane>::reset(&mut expert, seed);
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

fn config(loss: Loss) -> NetworkLearnerConfig {
    NetworkLearnerConfig {
        network: NetworkConfig {
            hidden: vec![64, 64],
            dropout_fc: 0.1,
            ..NetworkConfig::default()
        },
        epochs: 40,
        loss,
        action: ActionConfig {
            mode: ActionMode::Deterministic,
            ..ActionConfig::default()
        },
        ..NetworkLearnerConfig::default()
    }
}

fn mse(policy: &mut impl Policy, data: &Dataset) -> f64 {
    let frames: Vec<&Frame> = data.frames().collect();
    let obs: Vec<_> = frames.iter().map(|f| f.observation.clone()).collect();
    let actions = policy.act_batch(&obs).unwrap();
    frames
        .iter()
        .zip(&actions)
        .map(|(f, a)| f64::from(f.label[0] - a[0]).powi(2))
        .sum::<f64>()
        / frames.len() as f64
}

fn constant_mse(train: &Dataset, held_out: &Dataset) -> f64 {
    let mean = train.frames().map(|f| f64::from(f.label[0])).sum::<f64>() / train.len() as f64;
    held_out
        .frames()
        .map(|f| (f64::from(f.label[0]) - mean).powi(2))
        .sum::<f64>()
        / held_out.len() as f64
}

#[test]
fn beats_a_constant_predictor_on_held_out_episodes() {
    let train = demonstrations(0..20);
    let held_out = demonstrations(1000..1005);
    let baseline = constant_mse(&train, &held_out);
    for loss in [Loss::Mse, Loss::L1] {
        let mut learner = NetworkLearner::new(config(loss)).unwrap();
        let mut policy = learner.fit(&train, 1).unwrap();
        let err = mse(&mut policy, &held_out);
        println!("{loss:?}: held-out MSE {err:.5} vs constant {baseline:.5}");
        assert!(
            err < 0.1 * baseline,
            "{loss:?}: {err} vs constant {baseline}"
        );
        // MC-Dropout's mode drives nearly as well as the deterministic pass.
        let mut mode = policy.clone().with_action(ActionConfig::default()).unwrap();
        mode.reset(0);
        assert!(mse(&mut mode, &held_out) < 0.2 * baseline);
    }
}

#[test]
fn same_seed_same_network_and_warm_start_continues() {
    let train = demonstrations(0..5);
    let probe = demonstrations(50..51);
    let mut cfg = config(Loss::Mse);
    cfg.epochs = 5;
    let a = mse(
        &mut NetworkLearner::new(cfg.clone())
            .unwrap()
            .fit(&train, 4)
            .unwrap(),
        &probe,
    );
    let b = mse(
        &mut NetworkLearner::new(cfg.clone())
            .unwrap()
            .fit(&train, 4)
            .unwrap(),
        &probe,
    );
    assert_eq!(a, b);
    let mut warm = NetworkLearner::new(cfg.clone()).unwrap();
    warm.fit(&train, 4).unwrap();
    let first_end = warm.history().last().unwrap().train;
    warm.fit(&train, 5).unwrap();
    let second_start = warm.history()[0].train;
    cfg.start = TrainingStart::Scratch;
    let mut scratch = NetworkLearner::new(cfg).unwrap();
    scratch.fit(&train, 4).unwrap();
    scratch.fit(&train, 5).unwrap();
    let scratch_start = scratch.history()[0].train;
    // Warm: the second fit starts where the first ended, far below a fresh start.
    assert!(
        second_start < 0.5 * scratch_start,
        "{second_start} vs {scratch_start} (first ended {first_end})"
    );
}

#[test]
fn drives_better_than_a_zero_policy() {
    let train = demonstrations(0..20);
    let mut policy = NetworkLearner::new(config(Loss::Mse))
        .unwrap()
        .fit(&train, 2)
        .unwrap();
    let mut env = PointLane::new(PointLaneConfig::default()).unwrap();
    let mut drive = |act: &mut dyn FnMut(&uail::env::Observation) -> Vec<f32>| {
        let mut infractions = 0;
        for seed in 500..510 {
            let mut obs = env.reset(seed).unwrap();
            loop {
                let s = env.step(&act(&obs)).unwrap();
                infractions += s
                    .events
                    .iter()
                    .filter(|e| matches!(e, uail::env::Event::Infraction(_)))
                    .count();
                let done = s.done();
                obs = s.observation;
                if done {
                    break;
                }
            }
        }
        infractions
    };
    let learned = drive(&mut |o| policy.act(o).unwrap());
    let zero = drive(&mut |_| vec![0.0]);
    println!("infractions: learned {learned}, zero {zero}");
    assert!(
        zero > 0 && learned < zero,
        "learned {learned} vs zero {zero}"
    );
}

#[test]
fn bad_configs_and_data_are_errors() {
    let c = NetworkLearnerConfig {
        lr: -1.0,
        ..NetworkLearnerConfig::default()
    };
    assert!(NetworkLearner::new(c).is_err());
    let c = NetworkLearnerConfig {
        validation_fraction: 1.0,
        ..NetworkLearnerConfig::default()
    };
    assert!(NetworkLearner::new(c).is_err());
    let c = NetworkLearnerConfig {
        network: NetworkConfig {
            dropout_fc: 1.0,
            ..NetworkConfig::default()
        },
        ..NetworkLearnerConfig::default()
    };
    assert!(NetworkLearner::new(c).is_err());
    assert!(NetworkLearner::default().fit(&Dataset::new(), 0).is_err());
    let json = r#"{"epochs": 3, "bogus": 1}"#;
    assert!(serde_json::from_str::<NetworkLearnerConfig>(json).is_err());
}

#[test]
fn early_stopping_in_the_first_epochs_is_reported_with_a_warning() {
    let data = demonstrations(0..3);
    // A step too small to move any f32 weight: the validation loss never
    // improves after epoch 1, so patience 1 stops at epoch 2.
    let mut stalled = config(Loss::Mse);
    stalled.lr = 1e-15;
    stalled.patience = Some(1);
    let mut learner = NetworkLearner::new(stalled.clone()).unwrap();
    learner.fit(&data, 0).unwrap();
    let stop = learner.early_stop().expect("early stopping fired");
    assert_eq!((stop.epochs_run, stop.best_epoch), (2, 1), "{stop:?}");
    assert_eq!(stop.max_epochs, stalled.epochs);
    let warning = learner.early_stop_warning().expect("a warning");
    assert!(
        warning.contains("after 2 of 40 epochs") && warning.contains("patience"),
        "{warning}"
    );
    // Without patience every epoch runs and nothing is reported.
    stalled.patience = None;
    stalled.epochs = 3;
    let mut learner = NetworkLearner::new(stalled).unwrap();
    learner.fit(&data, 0).unwrap();
    assert_eq!(learner.history().len(), 3);
    assert!(learner.early_stop().is_none() && learner.early_stop_warning().is_none());
}
