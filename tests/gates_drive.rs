//! Every built-in gate through the generic loop on the driving simulator,
//! with the paper's learner (branched network, MC-Dropout, the paper's score),
//! passing the conformance suite.

use uail::aggregation::{
    AggregationPolicy, BehaviorCloning, BetaSchedule, Dagger, Dart, EnsembleDagger,
    EnsembleDaggerConfig, GaussianNoise, HeadingNoise, HeldOut, HgDagger, HgDaggerConfig,
    LazyDagger, LazyDaggerConfig, SafeDagger, SafeDaggerConfig, ThriftyDagger, ThriftyDaggerConfig,
    Uail, UailConfig,
};
use uail::testing::{
    check_always_hands_over, check_equivalent, check_gate, check_never_hands_over,
    ConformanceConfig, DriveBed,
};

type GateFactory = Box<dyn Fn() -> Box<dyn AggregationPolicy>>;

fn gates() -> Vec<(&'static str, GateFactory)> {
    let uail_target = |rate| {
        Uail::new(UailConfig {
            eta: 0.0,
            window: 5,
        })
        .unwrap()
        .with_target_rate(rate, HeldOut::Training)
        .unwrap()
    };
    vec![
        ("bc", Box::new(|| Box::new(BehaviorCloning))),
        (
            "dagger",
            Box::new(|| Box::new(Dagger::stochastic_mixing(0.4).unwrap())),
        ),
        (
            "dart-heading",
            Box::new(|| Box::new(Dart::heading(HeadingNoise::default()).unwrap())),
        ),
        (
            "dart-gaussian",
            Box::new(|| {
                Box::new(Dart::gaussian(GaussianNoise::default(), HeldOut::Training).unwrap())
            }),
        ),
        (
            "safe-dagger",
            Box::new(|| Box::new(SafeDagger::new(SafeDaggerConfig::default()).unwrap())),
        ),
        ("uail-target", Box::new(move || Box::new(uail_target(0.3)))),
        (
            "uail-per-command",
            Box::new(move || Box::new(uail_target(0.3).per_command(true))),
        ),
        (
            "hg-dagger",
            Box::new(|| Box::new(HgDagger::new(HgDaggerConfig::default()).unwrap())),
        ),
        (
            "ensemble-dagger",
            Box::new(|| {
                Box::new(
                    EnsembleDagger::new(EnsembleDaggerConfig {
                        tau: 0.1,
                        chi: 0.5,
                        label_all: true,
                    })
                    .unwrap(),
                )
            }),
        ),
        (
            "lazy-dagger",
            Box::new(|| Box::new(LazyDagger::new(LazyDaggerConfig::default()).unwrap())),
        ),
        (
            "thrifty-dagger",
            Box::new(|| {
                Box::new(
                    ThriftyDagger::new(ThriftyDaggerConfig {
                        target_rate: 0.1,
                        ..Default::default()
                    })
                    .unwrap(),
                )
            }),
        ),
    ]
}

#[test]
fn every_builtin_gate_passes_on_the_driving_simulator() {
    let bed = DriveBed::default();
    let config = ConformanceConfig::default();
    for (name, make) in gates() {
        let report = check_gate(&bed, &*make, &config).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(
            report.frames > 0 && report.total.distance_m > 0.0,
            "{name}: {report:?}"
        );
    }
}

#[test]
fn extremes_degenerate_on_the_driving_simulator() {
    let bed = DriveBed::default();
    let config = ConformanceConfig {
        rounds: 1,
        ..ConformanceConfig::default()
    };
    check_never_hands_over(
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
    check_equivalent(
        &bed,
        || Dagger::new(BetaSchedule::Constant(1.0)).unwrap(),
        || BehaviorCloning,
        &config,
    )
    .unwrap();
}
