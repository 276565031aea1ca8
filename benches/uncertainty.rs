//! One UAIL decision: 20 MC-Dropout samples of the default feature network
//! (16-128-128, 4 heads of 2, p = 0.5) plus the paper's score.
//!
//! `cargo bench --bench uncertainty`

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use uail::policy::network::Masks;
use uail::rng::rng_from_seed;
use uail::uncertainty::bench::{bench_network, bench_observations, LatencyConfig};
use uail::uncertainty::{McDropout, PaperScore, Samples, UncertaintyEstimator, UncertaintyScore};

fn decisions(c: &mut Criterion) {
    let config = LatencyConfig::default();
    let policy = bench_network(&config).unwrap();
    let score = PaperScore::default();
    let mut rng = rng_from_seed(1);
    let observations = bench_observations(config.features, config.batch, &mut rng);
    let mut estimator = McDropout::new(policy.clone(), config.samples).unwrap();

    let mut group = c.benchmark_group("decision");
    group.throughput(Throughput::Elements(1));
    let previous = estimator.sample(&observations[0], &mut rng).unwrap();
    let mut i = 0;
    group.bench_function("single_20_samples_plus_score", |b| {
        b.iter(|| {
            i = (i + 1) % observations.len();
            let now = estimator.sample(&observations[i], &mut rng).unwrap();
            score.score(&now, Some(&previous)).unwrap()
        })
    });
    let previous_batch = estimator.sample_batch(&observations, &mut rng).unwrap();
    group.throughput(Throughput::Elements(config.batch as u64));
    group.bench_function("batched_64_envs_20_samples_plus_score", |b| {
        b.iter(|| {
            let now = estimator.sample_batch(&observations, &mut rng).unwrap();
            now.iter()
                .zip(&previous_batch)
                .map(|(n, p)| score.score(n, Some(p)).unwrap())
                .sum::<f64>()
        })
    });
    group.throughput(Throughput::Elements(1));
    let plan = policy.plan().clone();
    group.bench_function("burn_reference_single_20_samples_plus_score", |b| {
        b.iter_batched(
            || plan.draw(config.samples, &mut rng),
            |masks: Masks| {
                let out = policy
                    .forward_masked_burn(&observations[..1], config.samples, &masks)
                    .unwrap();
                score.score(&Samples::new(2, out).unwrap(), None).unwrap()
            },
            BatchSize::SmallInput,
        )
    });
    group.finish();

    let mut group = c.benchmark_group("parts");
    group.bench_function("paper_score_20x2", |b| {
        // Fresh sample sets each call, as in a rollout: scoring one set over
        // and over lets the branch predictor learn it.
        let sets: Vec<Samples> = (0..512)
            .map(|i| estimator.sample(&observations[i % 64], &mut rng).unwrap())
            .collect();
        let mut i = 0;
        b.iter(|| {
            i = (i + 1) % sets.len();
            score
                .score(&sets[i], Some(&sets[(i + 1) % sets.len()]))
                .unwrap()
        })
    });
    group.bench_function("masks_20_rows", |b| {
        let mut masks = Masks::default();
        b.iter(|| plan.draw_into(config.samples, &mut rng, &mut masks))
    });
    group.finish();
}

criterion_group!(benches, decisions);
criterion_main!(benches);
