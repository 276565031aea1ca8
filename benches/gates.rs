//! Per-frame cost of each gate's decision, and of a whole collection round on
//! PointLane. Run: `cargo bench --bench gates`.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use std::hint::black_box;
use uail::aggregation::*;
use uail::dataset::{Dataset, Episode, Frame};
use uail::env::Observation;
use uail::policy::{LinearLearner, LinearPolicy};
use uail::rng::rng_from_seed;
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::uncertainty::{Bootstrap, SampleVariance, Samples};

fn calibration() -> Dataset {
    let mut e = Episode::new(0);
    for step in 0..200 {
        let x = (step as f32 / 100.0) - 1.0;
        e.push(Frame::expert(
            Observation::from_features(vec![x, (3.0 * x).sin(), (step % 7) as f32 / 7.0]),
            vec![-x],
            step,
        ));
    }
    Dataset::from_episodes([e]).unwrap()
}

fn prepared<G: AggregationPolicy>(mut gate: G) -> G {
    let data = calibration();
    let mut policy = LinearPolicy {
        weights: vec![vec![-0.9, 0.0, 0.0]],
        bias: vec![0.0],
    };
    let mut ensemble = Bootstrap::new(LinearLearner::default(), 5)
        .unwrap()
        .fit(&data, 0)
        .unwrap();
    gate.prepare_round(RoundContext {
        round: 0,
        dataset: &data,
        policy: &mut policy,
        estimator: Some(&mut ensemble),
        score: Some(&SampleVariance),
        seed: 0,
    })
    .unwrap();
    gate
}

fn decide(c: &mut Criterion) {
    let obs = Observation::from_features(vec![0.3, 0.1, 0.1]);
    let samples = Samples::new(1, vec![-0.3, -0.28, -0.31, -0.27, -0.33]).unwrap();
    let input = GateInput {
        round: 0,
        episode_step: 7,
        observation: &obs,
        agent_action: &[-0.27],
        expert_action: &[-0.3],
        uncertainty: Some(FrameUncertainty {
            samples: &samples,
            score: 4e-4,
        }),
        previous: Some(Controller::Agent),
    };
    let mut group = c.benchmark_group("decide");
    // Every registry gate (UAIL at η = 1e-3), prepared on the calibration
    // data as a round would.
    let options = GateOptions {
        eta: Some(1e-3),
        ..GateOptions::default()
    };
    let gates: Vec<BoxedGate> = BUILTIN_GATES
        .iter()
        .map(|spec| prepared(spec.build(&options).unwrap()))
        .collect();
    for mut gate in gates {
        let name = gate.name().to_string();
        let mut rng = rng_from_seed(0);
        group.bench_function(name, |b| {
            b.iter(|| black_box(gate.decide(black_box(&input), &mut rng).unwrap()))
        });
    }
    group.finish();
}

fn collect_round(c: &mut Criterion) {
    let mut group = c.benchmark_group("collect_2000_frames");
    group.sample_size(20);
    let run = |gate: Box<dyn AggregationPolicy>| {
        let mut a = Aggregator::new(
            PointLane::new(PointLaneConfig::default()).unwrap(),
            PointLaneExpert::default(),
            LinearLearner::default(),
            gate,
        )
        .with_uncertainty(
            Bootstrap::new(LinearLearner::default(), 5).unwrap(),
            SampleVariance,
        );
        let data = a.demonstrations(Budget::frames(400), 0).unwrap();
        (a, data)
    };
    let config = AggregationConfig {
        rounds: 1,
        budget: Budget::frames(2_000),
        train_final: false,
        seed: 0,
    };
    // Three registry gates: one without uncertainty, UAIL (at an η that
    // suits PointLane's bootstrap variances), one that calibrates.
    let options = GateOptions {
        eta: Some(2e-4),
        ..GateOptions::default()
    };
    for name in ["dagger", "uail", "thrifty-dagger"] {
        let spec = find_gate(name).unwrap();
        group.bench_function(name, |b| {
            b.iter_batched(
                || run(spec.build(&options).unwrap()),
                |(mut a, mut data)| a.run(&mut data, &config).unwrap(),
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, decide, collect_round);
criterion_main!(benches);
