//! Infractions *during collection*: UAIL against stochastic mixing with 40%
//! agent control (the paper's one-step DAgger), at the same frame budget,
//! on PointLane with noisy sensors. Median over seeds.
//!
//! Run: `cargo run --release --example collection_infractions -- [seeds] [noise]`
//! (defaults: 5 seeds, observation noise 0.8).

use uail::aggregation::{
    AggregationConfig, AggregationPolicy, Aggregator, Budget, Dagger, HeldOut, RoundStats, Uail,
    UailConfig,
};
use uail::policy::LinearLearner;
use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use uail::uncertainty::{Bootstrap, SampleVariance};

const ROUNDS: usize = 3;
const FRAMES_PER_ROUND: usize = 2_000;
const DEMO_FRAMES: usize = 300;

fn run<G: AggregationPolicy>(
    gate: impl FnOnce(HeldOut) -> G,
    env: &PointLaneConfig,
    seed: u64,
) -> uail::Result<RoundStats> {
    // The same demonstrations for every gate: D0, and separate held-out ones for UAIL's η.
    let mut demo = Aggregator::new(
        PointLane::new(env.clone())?,
        PointLaneExpert::default(),
        LinearLearner::default(),
        Dagger::stochastic_mixing(0.0)?,
    );
    let mut data = demo.demonstrations(Budget::frames(DEMO_FRAMES), seed)?;
    let held = demo.demonstrations(Budget::frames(DEMO_FRAMES), seed ^ 0xABCD)?;
    let mut a = Aggregator::new(
        PointLane::new(env.clone())?,
        PointLaneExpert::default(),
        LinearLearner::default(),
        gate(HeldOut::Given(held)),
    )
    .with_uncertainty(Bootstrap::new(LinearLearner::default(), 5)?, SampleVariance);
    let config = AggregationConfig {
        rounds: ROUNDS,
        budget: Budget::frames(FRAMES_PER_ROUND),
        train_final: false,
        seed,
    };
    Ok(a.run(&mut data, &config)?.total())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn main() -> uail::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let seeds: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let noise: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0.8);
    let env = PointLaneConfig {
        observation_noise: noise,
        curvature_amplitude: 2.5,
        ..PointLaneConfig::default()
    };
    println!("PointLane noise {noise}, {ROUNDS} rounds x {FRAMES_PER_ROUND} frames, {DEMO_FRAMES} demo frames, {seeds} seeds");
    println!(
        "{:<28} {:>12} {:>12} {:>14} {:>12}",
        "gate", "infractions", "per km", "episodes w/ inf", "expert share"
    );
    type Make = Box<dyn Fn(HeldOut) -> Box<dyn AggregationPolicy>>;
    let gates: Vec<(&str, Make)> = vec![
        (
            "mixing (40% agent)",
            Box::new(|_| Box::new(Dagger::stochastic_mixing(0.4).unwrap())),
        ),
        (
            "uail (target 60% expert)",
            Box::new(|h| {
                Box::new(
                    Uail::new(UailConfig {
                        eta: 0.0,
                        window: 5,
                    })
                    .unwrap()
                    .with_target_rate(0.6, h)
                    .unwrap(),
                )
            }),
        ),
        (
            "uail (target 30% expert)",
            Box::new(|h| {
                Box::new(
                    Uail::new(UailConfig {
                        eta: 0.0,
                        window: 5,
                    })
                    .unwrap()
                    .with_target_rate(0.3, h)
                    .unwrap(),
                )
            }),
        ),
    ];
    for (name, make) in &gates {
        let stats = (0..seeds)
            .map(|s| run(make, &env, s))
            .collect::<uail::Result<Vec<_>>>()?;
        let col = |f: &dyn Fn(&RoundStats) -> f64| median(stats.iter().map(f).collect());
        println!(
            "{:<28} {:>12.1} {:>12.2} {:>14.3} {:>12.3}",
            name,
            col(&|s| s.infractions as f64),
            col(&|s| s.infractions_per_km().unwrap_or(0.0)),
            col(&|s| s.infraction_episode_rate()),
            col(&|s| s.expert_share()),
        );
    }
    Ok(())
}
