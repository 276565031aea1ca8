//! Infractions *during collection* on the driving simulator: UAIL (the
//! paper's learner: branched network, MC-Dropout with 20 samples, the paper's
//! score U) against stochastic mixing with 40% agent control, at the same
//! frame budget. Median over seeds.
//!
//! Run: `cargo run --release --example drive_collection_infractions -- [seeds] [frames_per_round]`
//! (defaults: 3 seeds, 2,000 frames per round, 3 rounds, 2,000 demonstration frames).

use uail::aggregation::{
    AggregationConfig, AggregationPolicy, Aggregator, BehaviorCloning, Budget, Dagger, HeldOut,
    RoundStats, Uail, UailConfig,
};
use uail::drive::{DriveConfig, DriveEnv, DriveExpert, ExpertConfig};
use uail::policy::{NetworkLearner, NetworkLearnerConfig};
use uail::uncertainty::{McDropoutBuilder, PaperScore};

const ROUNDS: usize = 3;
const DEMO_FRAMES: usize = 2_000;
const WINDOW: usize = 5;

fn parts() -> uail::Result<(DriveEnv, DriveExpert, NetworkLearner)> {
    let env = DriveEnv::new(DriveConfig {
        town: "town1".into(),
        ..DriveConfig::default()
    })?;
    let mut learner = NetworkLearnerConfig::default();
    learner.network.hidden = vec![64, 64];
    learner.epochs = 20;
    Ok((
        env,
        DriveExpert::new(ExpertConfig::default())?,
        NetworkLearner::new(learner)?,
    ))
}

fn run(
    gate: Box<dyn AggregationPolicy>,
    seed: u64,
    frames: usize,
    d0: &uail::dataset::Dataset,
) -> uail::Result<RoundStats> {
    let (env, expert, learner) = parts()?;
    let mut a = Aggregator::new(env, expert, learner, gate)
        .with_uncertainty(McDropoutBuilder { samples: 20 }, PaperScore::default());
    let mut data = d0.clone();
    let config = AggregationConfig {
        rounds: ROUNDS,
        budget: Budget::frames(frames),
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
    let seeds: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(3);
    let frames: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(2_000);
    println!("DriveEnv town1, 20 cars; {ROUNDS} rounds x {frames} frames; D0 {DEMO_FRAMES} expert frames; MC-Dropout N=20, PaperScore, T={WINDOW}; {seeds} seeds");
    let names = [
        "mixing (40% agent)",
        "uail (target 60% expert)",
        "uail (target 30% expert)",
        "uail (target 20% expert)",
    ];
    let mut results: Vec<Vec<RoundStats>> = vec![Vec::new(); names.len()];
    for seed in 0..seeds {
        let (env, expert, learner) = parts()?;
        let mut demo = Aggregator::new(env, expert, learner, BehaviorCloning);
        let d0 = demo.demonstrations(Budget::frames(DEMO_FRAMES), seed)?;
        let held = demo.demonstrations(Budget::frames(DEMO_FRAMES / 2), seed ^ 0xABCD)?;
        let uail = |rate: f64| -> uail::Result<Box<dyn AggregationPolicy>> {
            Ok(Box::new(
                Uail::new(UailConfig {
                    eta: 0.0,
                    window: WINDOW,
                })?
                .with_target_rate(rate, HeldOut::Given(held.clone()))?,
            ))
        };
        let gates: Vec<Box<dyn AggregationPolicy>> = vec![
            Box::new(Dagger::stochastic_mixing(0.4)?),
            uail(0.6)?,
            uail(0.3)?,
            uail(0.2)?,
        ];
        for (k, gate) in gates.into_iter().enumerate() {
            let t = std::time::Instant::now();
            let s = run(gate, seed, frames, &d0)?;
            println!(
                "  seed {seed} {:<26} infractions {:>3} ({:?}) km {:.2} episodes {}/{} expert {:.3} switches {} [{:.0}s]",
                names[k], s.infractions, s.infractions_by_kind, s.distance_m / 1000.0, s.episodes_with_infraction, s.episodes, s.expert_share(), s.switches, t.elapsed().as_secs_f64()
            );
            results[k].push(s);
        }
    }
    println!(
        "{:<28} {:>12} {:>12} {:>16} {:>12}",
        "median over seeds", "infractions", "per km", "episodes w/ inf", "expert share"
    );
    for (name, stats) in names.iter().zip(&results) {
        let col = |f: &dyn Fn(&RoundStats) -> f64| median(stats.iter().map(f).collect());
        println!(
            "{:<28} {:>12.1} {:>12.2} {:>16.3} {:>12.3}",
            name,
            col(&|s| s.infractions as f64),
            col(&|s| s.infractions_per_km().unwrap_or(0.0)),
            col(&|s| s.infraction_episode_rate()),
            col(&|s| s.expert_share()),
        );
    }
    Ok(())
}
