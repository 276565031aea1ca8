//! HG-DAgger, EnsembleDAgger, LazyDAgger and ThriftyDAgger through the
//! generic loop on PointLane: each gate's rule holds frame by frame.

use uail::aggregation::{
    discrepancy, AggregationConfig, Aggregator, Budget, Controller, EnsembleDagger,
    EnsembleDaggerConfig, HgDagger, HgDaggerConfig, LazyDagger, LazyDaggerConfig, ThriftyDagger,
    ThriftyDaggerConfig,
};
use uail::policy::LinearLearner;
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::testing::{record, ConformanceConfig, PointLaneBed, Recording};
use uail::uncertainty::{Bootstrap, SampleVariance};

fn bed() -> ConformanceConfig {
    ConformanceConfig {
        rounds: 3,
        labels: 400,
        frames: 800,
        max_episode_steps: Some(200),
        ..ConformanceConfig::default()
    }
}

fn controllers(rec: &Recording) -> (usize, usize) {
    let t = rec.total();
    (t.agent_frames, t.expert_frames)
}

#[test]
fn hg_dagger_takes_over_on_the_margin_and_labels_only_its_frames() {
    let config = HgDaggerConfig {
        takeover_margin: 0.05,
        handback_margin: 0.02,
        handback_frames: 3,
        ..HgDaggerConfig::default()
    };
    let rec = record(
        &PointLaneBed::default(),
        &mut || HgDagger::new(config.clone()).unwrap(),
        &bed(),
    )
    .unwrap();
    let (agent, expert) = controllers(&rec);
    assert!(agent > 0 && expert > 0, "agent {agent}, expert {expert}");
    for e in &rec.episodes {
        for w in e.frames.windows(2) {
            let gap = discrepancy(&w[1].agent_action, &w[1].expert_action).sqrt();
            if w[0].decision.controller == Controller::Agent
                && w[1].decision.controller == Controller::Expert
            {
                assert!(gap > config.takeover_margin, "took over at gap {gap}");
            }
            if w[0].decision.controller == Controller::Expert
                && w[1].decision.controller == Controller::Agent
            {
                assert!(gap <= config.handback_margin, "handed back at gap {gap}");
            }
        }
        assert!(e
            .frames
            .iter()
            .all(|f| f.decision.label == (f.decision.controller == Controller::Expert)));
    }
}

#[test]
fn ensemble_dagger_lets_the_novice_act_only_when_both_tests_pass() {
    for label_all in [true, false] {
        let config = EnsembleDaggerConfig {
            tau: 0.05,
            chi: 1e-4,
            label_all,
        };
        let rec = record(
            &PointLaneBed::default(),
            &mut || EnsembleDagger::new(config.clone()).unwrap(),
            &bed(),
        )
        .unwrap();
        let (agent, expert) = controllers(&rec);
        assert!(agent > 0 && expert > 0, "agent {agent}, expert {expert}");
        for f in rec.frames() {
            let gap = discrepancy(&f.agent_action, &f.expert_action).sqrt();
            let score = f.score.expect("ensemble-dagger gets a score");
            let novice = gap <= config.tau && score <= config.chi;
            assert_eq!(f.decision.controller == Controller::Agent, novice);
            assert_eq!(f.decision.label, label_all || !novice);
        }
    }
}

#[test]
fn lazy_dagger_switches_back_only_below_the_strict_bound() {
    let config = LazyDaggerConfig {
        tau_sup: 1e-4,
        threshold: 0.3,
        noise: 0.1,
        ..Default::default()
    };
    let back = config.tau_sup * config.tau_auto * 4.0;
    let rec = record(
        &PointLaneBed::default(),
        &mut || LazyDagger::new(config.clone()).unwrap(),
        &bed(),
    )
    .unwrap();
    let (agent, expert) = controllers(&rec);
    assert!(agent > 0 && expert > 0, "agent {agent}, expert {expert}");
    for e in &rec.episodes {
        for w in e.frames.windows(2) {
            if w[0].decision.controller == Controller::Expert
                && w[1].decision.controller == Controller::Agent
            {
                // The switch back is decided on the expert's last frame.
                assert!(discrepancy(&w[0].agent_action, &w[0].expert_action) < back);
            }
        }
        for f in &e.frames {
            let expert = f.decision.controller == Controller::Expert;
            assert_eq!(f.decision.label, expert);
            // Noise only on the expert's frames, within [-1, 1]; the
            // switch-back frame is executed clean.
            if f.decision.perturbation.is_none() && expert {
                assert!(discrepancy(&f.agent_action, &f.expert_action) < back);
            }
            assert!(f.decision.perturbation.is_none() || expert);
            if let Some(p) = &f.decision.perturbation {
                assert!(p.iter().all(|v| v.abs() <= 1.0));
            }
        }
    }
}

#[test]
fn thrifty_dagger_learns_a_critic_once_it_has_seen_failures() {
    // A noisy-sensor lane where a linear learner from 100 frames does leave the lane.
    let env_config = PointLaneConfig {
        observation_noise: 0.8,
        curvature_amplitude: 2.5,
        ..PointLaneConfig::default()
    };
    let gate = ThriftyDagger::new(ThriftyDaggerConfig {
        target_rate: 0.1,
        ..Default::default()
    })
    .unwrap();
    let mut a = Aggregator::new(
        PointLane::new(env_config).unwrap(),
        PointLaneExpert::default(),
        LinearLearner::default(),
        gate,
    )
    .with_uncertainty(
        Bootstrap::new(LinearLearner::default(), 5).unwrap(),
        SampleVariance,
    );
    let mut d = a.demonstrations(Budget::frames(100), 0).unwrap();
    let cfg = AggregationConfig {
        rounds: 3,
        budget: Budget::frames(2_000),
        train_final: false,
        seed: 0,
    };
    let out = a.run(&mut d, &cfg).unwrap();
    let total = out.total();
    assert!(
        total.infractions > 0,
        "the bed must produce failures: {total:?}"
    );
    let gate = a.gate();
    assert!(gate.has_critic(), "failures seen but no critic");
    let c = gate.counters();
    assert!(c.to_novel > 0, "{c:?}");
    // Every switch is a counted hand-over or hand-back. Not every count is a
    // switch: a hand-over at an episode's first frame has no previous
    // controller, and the hand-back frame is still the expert's, so a
    // hand-back followed at once by a hand-over (or the episode's end)
    // changes no controller.
    let counted = c.to_novel + c.to_risk + c.back;
    assert!(counted >= total.switches, "{c:?} vs {total:?}");
    assert!(c.back <= c.to_novel + c.to_risk, "{c:?}");
    assert_eq!(total.labels, total.expert_frames);
    let (delta_h, delta_r, beta_h, beta_r) = gate.thresholds();
    assert!(delta_h.is_finite() && delta_r > 0.0);
    assert!((0.0..=1.0).contains(&beta_h) && (0.0..=1.0).contains(&beta_r));
}
