//! The paper's algorithms and baselines through the generic loop on PointLane:
//! DART (both noise models), SafeDAgger, UAIL with a target expert rate.

use uail::aggregation::{
    AggregationConfig, AggregationPolicy, Aggregator, Budget, Dart, GaussianNoise, HeadingNoise,
    HeldOut, SafeDagger, SafeDaggerConfig, Uail, UailConfig,
};
use uail::dataset::Dataset;
use uail::policy::LinearLearner;
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::uncertainty::{Bootstrap, SampleVariance};
use uail::Error;

fn env() -> PointLane {
    PointLane::new(PointLaneConfig::default()).unwrap()
}

fn config(rounds: usize) -> AggregationConfig {
    AggregationConfig {
        rounds,
        budget: Budget::labels(300, 1_500),
        train_final: true,
        seed: 11,
    }
}

fn demos<G: AggregationPolicy>(
    a: &mut Aggregator<PointLane, PointLaneExpert, LinearLearner, G>,
) -> Dataset {
    a.demonstrations(Budget::frames(400), 3).unwrap()
}

#[test]
fn dart_heading_labels_clean_and_perturbs_every_fifth_frame() {
    let mut a = Aggregator::new(
        env(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        Dart::heading(HeadingNoise::default()).unwrap(),
    );
    let mut d = demos(&mut a);
    let before = d.len();
    let out = a.run(&mut d, &config(2)).unwrap();
    for round in &out.rounds {
        assert_eq!(
            round.expert_frames, round.frames,
            "the expert always drives"
        );
        assert_eq!(round.labels, round.frames, "every frame labelled");
        // One kick per 5 frames of each episode (episodes start at step 0).
        let expected: usize = round.frames.div_ceil(5);
        assert!(
            round.perturbed_frames.abs_diff(expected) <= round.episodes,
            "{round:?}"
        );
    }
    let mut perturbed = 0;
    for f in d.frames().skip(before) {
        if f.executed != f.label {
            perturbed += 1;
            assert_eq!(f.step % 5, 0);
            assert!((f.executed[0] - f.label[0]).abs() <= 30.0 / 70.0 + 1e-6);
        }
    }
    assert!(perturbed > 0);
}

#[test]
fn dart_gaussian_estimates_the_learner_error() {
    let (train, held) = {
        let mut a = Aggregator::new(
            env(),
            PointLaneExpert::default(),
            LinearLearner::default(),
            Dart::gaussian(GaussianNoise::default(), HeldOut::Training).unwrap(),
        );
        let all = a.demonstrations(Budget::frames(1_000), 5).unwrap();
        all.split_episodes(0.3, 1).unwrap()
    };
    assert!(!held.is_empty() && !train.is_empty());
    let gate = Dart::gaussian(GaussianNoise::default(), HeldOut::Given(held)).unwrap();
    let mut a = Aggregator::new(
        env(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        gate,
    );
    let mut d = train;
    let out = a.run(&mut d, &config(2)).unwrap();
    let cov = a.gate().covariance().expect("estimated").to_vec();
    assert_eq!(cov.len(), 1);
    assert!(
        cov[0][0] > 0.0 && cov[0][0] < 0.25,
        "variance {}",
        cov[0][0]
    );
    for round in &out.rounds {
        assert_eq!(
            round.perturbed_frames, round.frames,
            "DART perturbs every frame"
        );
        assert_eq!(round.labels, round.frames);
    }
}

#[test]
fn safe_dagger_labels_exactly_where_the_expert_drives() {
    let gate = SafeDagger::new(SafeDaggerConfig {
        tau: 0.02,
        threshold: 0.3,
        ..Default::default()
    })
    .unwrap();
    let mut a = Aggregator::new(
        env(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        gate,
    );
    let mut d = demos(&mut a);
    let before = d.len();
    let cfg = AggregationConfig {
        budget: Budget::frames(1_500),
        ..config(2)
    };
    let out = a.run(&mut d, &cfg).unwrap();
    for round in &out.rounds {
        assert_eq!(round.labels, round.expert_frames, "{round:?}");
        assert_eq!(round.frames, 1_500);
    }
    assert!(d
        .frames()
        .skip(before)
        .all(|f| f.controller == uail::aggregation::Controller::Expert));
    // The classifier is not degenerate on this task: both controllers drive.
    let total = out.total();
    assert!(
        total.expert_frames > 0 && total.agent_frames > 0,
        "{total:?}"
    );
}

#[test]
fn safe_dagger_on_an_empty_dataset_is_an_error() {
    let mut gate = SafeDagger::new(SafeDaggerConfig::default()).unwrap();
    let mut policy = uail::policy::LinearPolicy {
        weights: vec![vec![0.0; 3]],
        bias: vec![0.0],
    };
    let err = gate
        .fit_classifier(&Dataset::new(), &mut policy)
        .unwrap_err();
    assert!(matches!(err, Error::EmptyDataset { what } if what.contains("SafeDagger")));
}

#[test]
fn uail_target_rate_tracks_the_expert_share() {
    let rate = 0.3;
    let mut shares = Vec::new();
    for seed in [1u64, 2] {
        let (train, held) = {
            let mut a = Aggregator::new(
                env(),
                PointLaneExpert::default(),
                LinearLearner::default(),
                uail::aggregation::BehaviorCloning,
            );
            a.demonstrations(Budget::frames(1_200), seed)
                .unwrap()
                .split_episodes(0.34, seed)
                .unwrap()
        };
        let gate = Uail::new(UailConfig {
            eta: 0.0,
            window: 5,
        })
        .unwrap()
        .with_target_rate(rate, HeldOut::Given(held))
        .unwrap();
        let mut a = Aggregator::new(
            env(),
            PointLaneExpert::default(),
            LinearLearner::default(),
            gate,
        )
        .with_uncertainty(
            Bootstrap::new(LinearLearner::default(), 5).unwrap(),
            SampleVariance,
        );
        let mut d = train;
        let cfg = AggregationConfig {
            budget: Budget::frames(1_000),
            seed,
            ..config(1)
        };
        let out = a.run(&mut d, &cfg).unwrap();
        assert!(a.gate().eta().is_finite() && a.gate().eta() > 0.0);
        shares.push(out.rounds[0].expert_share());
    }
    // Collection visits states the ensemble knows less than its held-out
    // demonstrations, so the realised share sits at or above the target.
    for s in &shares {
        assert!(
            *s > 0.5 * rate && *s < 0.95,
            "expert share {s} for target {rate}"
        );
    }
}
