//! Every built-in gate passes the conformance suite, the degenerate settings
//! degenerate, and broken gates are caught.

use std::sync::atomic::{AtomicU64, Ordering};

use proptest::prelude::*;
use uail::aggregation::{
    AggregationPolicy, BehaviorCloning, BetaSchedule, Controller, Dagger, Dart, Decision,
    GateInput, GateOptions, HeadingNoise, HeldOut, SafeDagger, SafeDaggerConfig, Uail, UailConfig,
    BUILTIN_GATES,
};
use uail::rng::UailRng;
use uail::testing::strategies::{conformance_configs, point_lane_beds, uail_configs};
use uail::testing::{
    check_always_hands_over, check_equivalent, check_gate, check_never_hands_over,
    ConformanceConfig, ConformanceError, PointLaneBed,
};

/// Builds a fresh gate for each run.
type GateFactory = Box<dyn Fn() -> Box<dyn AggregationPolicy>>;

/// Every gate of the registry (UAIL at an η that suits PointLane's variances),
/// then the variants the registry does not list, by name, as boxed factories.
pub fn builtin_gates() -> Vec<(&'static str, GateFactory)> {
    let registry = BUILTIN_GATES.iter().map(|spec| {
        let make: GateFactory = Box::new(move || {
            let options = GateOptions {
                eta: Some(2e-4),
                ..Default::default()
            };
            spec.build(&options).unwrap() as Box<dyn AggregationPolicy>
        });
        (spec.name, make)
    });
    registry
        .chain::<Vec<(&'static str, GateFactory)>>(vec![
            (
                "dagger-linear",
                Box::new(|| Box::new(Dagger::new(BetaSchedule::Linear { rounds: 2 }).unwrap())),
            ),
            (
                "dart-heading-held",
                Box::new(|| {
                    Box::new(
                        Dart::heading(HeadingNoise {
                            hold: 5,
                            ..Default::default()
                        })
                        .unwrap(),
                    )
                }),
            ),
            (
                "safe-dagger",
                Box::new(|| {
                    Box::new(
                        SafeDagger::new(SafeDaggerConfig {
                            tau: 0.02,
                            threshold: 0.3,
                            ..Default::default()
                        })
                        .unwrap(),
                    )
                }),
            ),
            (
                "uail-target",
                Box::new(|| {
                    Box::new(
                        Uail::new(UailConfig {
                            eta: 0.0,
                            window: 5,
                        })
                        .unwrap()
                        .with_target_rate(0.25, HeldOut::Training)
                        .unwrap(),
                    )
                }),
            ),
        ])
        .collect()
}

#[test]
fn every_builtin_gate_passes_on_the_default_bed() {
    let bed = PointLaneBed::default();
    for (name, make) in builtin_gates() {
        let report = check_gate(&bed, &*make, &ConformanceConfig::default())
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(report.frames > 0, "{name}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

    #[test]
    fn every_builtin_gate_passes_on_random_beds(bed in point_lane_beds(), config in conformance_configs()) {
        for (name, make) in builtin_gates() {
            if let Err(e) = check_gate(&bed, &*make, &config) {
                prop_assert!(false, "{name} on {bed:?}, {config:?}: {e}");
            }
        }
    }

    #[test]
    fn uail_passes_at_any_threshold(uail in uail_configs(), bed in point_lane_beds(), config in conformance_configs()) {
        let make = || Uail::new(uail.clone()).unwrap();
        if let Err(e) = check_gate(&bed, make, &config) {
            prop_assert!(false, "{uail:?}: {e}");
        }
    }
}

#[test]
fn extremes_degenerate_to_the_right_algorithm() {
    let config = ConformanceConfig::default();
    let bed = PointLaneBed::default();
    let never = check_never_hands_over(
        &bed,
        || {
            Uail::new(UailConfig {
                eta: f64::INFINITY,
                window: 5,
            })
            .unwrap()
        },
        &config,
    )
    .unwrap();
    assert!(never.total().agent_frames > 0);
    check_always_hands_over(
        &bed,
        || {
            Uail::new(UailConfig {
                eta: 0.0,
                window: 5,
            })
            .unwrap()
        },
        &config,
    )
    .unwrap();
    check_never_hands_over(
        &bed,
        || Dagger::new(BetaSchedule::Constant(0.0)).unwrap(),
        &config,
    )
    .unwrap();
    check_always_hands_over(
        &bed,
        || Dagger::new(BetaSchedule::Constant(1.0)).unwrap(),
        &config,
    )
    .unwrap();
    check_equivalent(
        &bed,
        || Dagger::new(BetaSchedule::Constant(1.0)).unwrap(),
        || BehaviorCloning,
        &config,
    )
    .unwrap();
    // And the suite can tell gates apart: mixing is not behaviour cloning.
    assert!(check_equivalent(
        &bed,
        || Dagger::stochastic_mixing(0.4).unwrap(),
        || BehaviorCloning,
        &config
    )
    .is_err());
    assert!(
        check_always_hands_over(&bed, || Dagger::stochastic_mixing(0.4).unwrap(), &config).is_err()
    );
}

#[test]
fn dagger_mixing_is_per_frame_not_per_episode() {
    let bed = PointLaneBed::default();
    // Pinned granularity: one Bernoulli draw per frame (imitation's per-env,
    // per-step semantics), so an episode mixes both controllers.
    let rec = uail::testing::record(
        &bed,
        &mut || Dagger::stochastic_mixing(0.4).unwrap(),
        &ConformanceConfig::default(),
    )
    .unwrap();
    let mixed = rec
        .episodes
        .iter()
        .filter(|e| {
            let agent = e
                .frames
                .iter()
                .filter(|f| f.decision.controller == Controller::Agent)
                .count();
            agent > 0 && agent < e.frames.len()
        })
        .count();
    assert_eq!(
        mixed,
        rec.episodes.iter().filter(|e| e.frames.len() >= 20).count()
    );
    let share = rec.total().agent_frames as f64 / rec.total().frames as f64;
    assert!((share - 0.4).abs() < 0.08, "agent share {share}");
}

/// A gate with state that leaks across runs: non-reproducible.
struct Leaky;
static CALLS: AtomicU64 = AtomicU64::new(0);
impl AggregationPolicy for Leaky {
    fn name(&self) -> &str {
        "leaky"
    }
    fn decide(&mut self, _: &GateInput<'_>, _: &mut UailRng) -> uail::Result<Decision> {
        let n = CALLS.fetch_add(1, Ordering::Relaxed);
        Ok(Decision::new(if n % 7 == 3 {
            Controller::Expert
        } else {
            Controller::Agent
        }))
    }
}

/// A legal oddity the suite must accept: labels every third frame, and on odd
/// steps executes a declared perturbation (half the expert's action).
struct Honest;
impl AggregationPolicy for Honest {
    fn name(&self) -> &str {
        "honest"
    }
    fn decide(&mut self, input: &GateInput<'_>, _: &mut UailRng) -> uail::Result<Decision> {
        let d = Decision::new(Controller::Agent).with_label(input.episode_step.is_multiple_of(3));
        Ok(if input.episode_step % 2 == 1 {
            d.perturbed(input.expert_action.iter().map(|a| a * 0.5).collect())
        } else {
            d
        })
    }
}

#[test]
fn broken_gates_are_caught() {
    let config = ConformanceConfig::default();
    let bed = PointLaneBed::default();
    match check_gate(&bed, || Leaky, &config) {
        Err(ConformanceError::Violation { rule, .. }) => {
            assert!(rule.contains("same seed"), "{rule}")
        }
        other => panic!("leaky gate passed: {other:?}"),
    }
    check_gate(&bed, || Honest, &config).unwrap();
    // A perturbation of the wrong length is refused by the loop, and reported.
    struct WrongLength;
    impl AggregationPolicy for WrongLength {
        fn name(&self) -> &str {
            "wrong-length"
        }
        fn decide(&mut self, _: &GateInput<'_>, _: &mut UailRng) -> uail::Result<Decision> {
            Ok(Decision::new(Controller::Expert).perturbed(vec![0.0, 0.0]))
        }
    }
    assert!(matches!(
        check_gate(&bed, || WrongLength, &config),
        Err(ConformanceError::Run { .. })
    ));
}

/// A legal gate whose perturbation overshoots the action box: the loop must
/// step with, and store, the action as the environment clips it.
struct Overshoot;
impl AggregationPolicy for Overshoot {
    fn name(&self) -> &str {
        "overshoot"
    }
    fn decide(&mut self, input: &GateInput<'_>, _: &mut UailRng) -> uail::Result<Decision> {
        let kick = if input.episode_step.is_multiple_of(2) {
            3.0
        } else {
            -3.0
        };
        Ok(Decision::new(Controller::Expert)
            .perturbed(input.expert_action.iter().map(|a| a + kick).collect()))
    }
}

#[test]
fn executed_actions_are_recorded_as_the_environment_clips_them() {
    let config = ConformanceConfig::default();
    let bed = PointLaneBed::default();
    check_gate(&bed, || Overshoot, &config).unwrap();
    let rec = uail::testing::record(&bed, &mut || Overshoot, &config).unwrap();
    let ep = &rec.episodes[0];
    assert!(ep.requested.iter().any(|a| a[0].abs() > 1.0));
    assert!(
        ep.executed.iter().all(|a| a[0].abs() == 1.0),
        "{:?}",
        ep.executed
    );
    let frames: Vec<_> = rec.dataset.frames().skip(rec.demonstrations).collect();
    assert!(!frames.is_empty());
    for frame in frames {
        assert_eq!(frame.executed[0].abs(), 1.0, "stored {:?}", frame.executed);
    }
    // A loop that stepped with something else than the clip is caught.
    let mut edited = rec.clone();
    edited.episodes[0].clipped[2][0] = 0.25;
    let err = uail::testing::check_recording(&edited, &config).unwrap_err();
    assert!(err.to_string().contains("as it clips it"), "{err}");
    let mut edited = rec;
    edited.episodes[0].requested[2][0] = 0.25;
    let err = uail::testing::check_recording(&edited, &config).unwrap_err();
    assert!(err.to_string().contains("declared perturbation"), "{err}");
}

#[test]
fn the_label_budget_check_bites() {
    // A recording edited after the fact must fail the checks it breaks.
    let config = ConformanceConfig::default();
    let bed = PointLaneBed::default();
    let mut rec = uail::testing::record(
        &bed,
        &mut || Dagger::stochastic_mixing(0.4).unwrap(),
        &config,
    )
    .unwrap();
    uail::testing::check_recording(&rec, &config).unwrap();
    rec.rounds[0].labels += 1;
    let err = uail::testing::check_recording(&rec, &config).unwrap_err();
    assert!(err.to_string().contains("label budget"), "{err}");

    let mut rec = uail::testing::record(
        &bed,
        &mut || Dagger::stochastic_mixing(0.4).unwrap(),
        &config,
    )
    .unwrap();
    rec.episodes[0].executed[3][0] += 0.5;
    let err = uail::testing::check_recording(&rec, &config).unwrap_err();
    assert!(err.to_string().contains("executed action"), "{err}");

    let mut rec = uail::testing::record(
        &bed,
        &mut || Dagger::stochastic_mixing(0.4).unwrap(),
        &config,
    )
    .unwrap();
    rec.episodes[0].expert_calls[2][0] += 0.5;
    assert!(uail::testing::check_recording(&rec, &config).is_err());

    let mut rec = uail::testing::record(
        &bed,
        &mut || Dagger::stochastic_mixing(0.4).unwrap(),
        &config,
    )
    .unwrap();
    rec.episodes[1].observed.pop();
    let err = uail::testing::check_recording(&rec, &config).unwrap_err();
    assert!(
        err.to_string().contains("told of every executed action"),
        "{err}"
    );
}
