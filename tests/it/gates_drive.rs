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

/// The acceptance comparison at the example's settings (3 seeds here). On the same frame
/// budget UAIL (η from a 60% target expert rate) visits fewer infractions
/// during collection than stochastic mixing with 40% agent control. See
/// `examples/drive_collection_infractions.rs` for the full table.
#[test]
fn uail_visits_fewer_infractions_than_mixing_during_collection() {
    use uail::aggregation::{AggregationConfig, Aggregator, Budget};
    use uail::drive::{DriveConfig, DriveEnv, DriveExpert, ExpertConfig};
    use uail::policy::{NetworkLearner, NetworkLearnerConfig};
    use uail::uncertainty::{McDropoutBuilder, PaperScore};

    let parts = || {
        let mut learner = NetworkLearnerConfig::default();
        learner.network.hidden = vec![64, 64];
        learner.epochs = 20;
        (
            DriveEnv::new(DriveConfig {
                town: "town1".into(),
                ..DriveConfig::default()
            })
            .unwrap(),
            DriveExpert::new(ExpertConfig::default()).unwrap(),
            NetworkLearner::new(learner).unwrap(),
        )
    };
    let median = |mut v: Vec<usize>| {
        v.sort();
        v[v.len() / 2]
    };
    let (mut mixing, mut uail) = (Vec::new(), Vec::new());
    for seed in 0..3u64 {
        let (env, expert, learner) = parts();
        let mut demo = Aggregator::new(env, expert, learner, BehaviorCloning);
        let d0 = demo.demonstrations(Budget::frames(2_000), seed).unwrap();
        let held = demo
            .demonstrations(Budget::frames(1_000), seed ^ 0xABCD)
            .unwrap();
        let gates: [Box<dyn AggregationPolicy>; 2] = [
            Box::new(Dagger::stochastic_mixing(0.4).unwrap()),
            Box::new(
                Uail::new(UailConfig {
                    eta: 0.0,
                    window: 5,
                })
                .unwrap()
                .with_target_rate(0.6, HeldOut::Given(held))
                .unwrap(),
            ),
        ];
        for (k, gate) in gates.into_iter().enumerate() {
            let (env, expert, learner) = parts();
            let mut a = Aggregator::new(env, expert, learner, gate)
                .with_uncertainty(McDropoutBuilder { samples: 20 }, PaperScore::default());
            let mut data = d0.clone();
            let config = AggregationConfig {
                rounds: 3,
                budget: Budget::frames(2_000),
                train_final: false,
                seed,
            };
            let total = a.run(&mut data, &config).unwrap().total();
            assert_eq!(total.frames, 6_000);
            if k == 0 {
                mixing.push(total.infractions)
            } else {
                uail.push(total.infractions)
            }
        }
    }
    println!("infractions during collection: mixing {mixing:?}, uail {uail:?}");
    assert!(
        median(uail.clone()) < median(mixing.clone()),
        "mixing {mixing:?}, uail {uail:?}"
    );
}
