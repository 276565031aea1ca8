//! `uail demo`: the aggregation loop on the toy lane-keeping task.

use clap::Args;
use serde::Serialize;

use crate::aggregation::{
    AggregationConfig, AggregationPolicy, Aggregator, BehaviorCloning, Budget, Dagger, RoundStats,
    Uail, UailConfig,
};
use crate::env::{Environment, Event};
use crate::policy::{LinearLearner, LinearPolicy, Policy};
use crate::rng::derive_seed;
use crate::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
use crate::uncertainty::{Bootstrap, SampleVariance};
use crate::Result;

/// Arguments of `uail demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Aggregation rounds (E).
    #[arg(long, default_value_t = 4, value_parser = super::bounds::count(super::bounds::MAX_ROUNDS))]
    pub rounds: usize,
    /// New labels per round (B).
    #[arg(long, default_value_t = 400, value_parser = super::bounds::count(super::bounds::MAX_FRAMES))]
    pub labels: usize,
    /// Frames of expert demonstrations in the initial dataset D0.
    #[arg(long, default_value_t = 200, value_parser = super::bounds::count(super::bounds::MAX_FRAMES))]
    pub demonstrations: usize,
    /// UAIL's threshold on the windowed ensemble variance.
    #[arg(long, default_value_t = 0.002, value_parser = super::bounds::finite_non_negative())]
    pub eta: f64,
    /// Evaluation episodes per final policy.
    #[arg(long, default_value_t = 50, value_parser = super::bounds::count(super::bounds::MAX_EPISODES))]
    pub eval_episodes: usize,
    /// Master seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print JSON instead of tables.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct AlgorithmReport {
    algorithm: String,
    rounds: Vec<RoundStats>,
    evaluation: Evaluation,
}

#[derive(Debug, Serialize)]
struct Evaluation {
    episodes: usize,
    km: f64,
    infractions: usize,
    episodes_without_infraction: usize,
}

/// Runs the demo.
pub fn run(args: &DemoArgs) -> Result<()> {
    let config = AggregationConfig {
        rounds: args.rounds,
        budget: Budget::labels(args.labels, 20 * args.labels.max(1)),
        train_final: true,
        seed: args.seed,
    };
    let gates: Vec<Box<dyn AggregationPolicy>> = vec![
        Box::new(BehaviorCloning),
        Box::new(Dagger::stochastic_mixing(0.4)?),
        Box::new(Uail::new(UailConfig {
            eta: args.eta,
            window: 5,
        })?),
    ];
    let mut reports = Vec::new();
    for gate in gates {
        let name = gate.name().to_string();
        let aggregator = Aggregator::new(
            PointLane::new(PointLaneConfig::default())?,
            PointLaneExpert::default(),
            LinearLearner::default(),
            gate,
        );
        let mut aggregator = aggregator
            .with_uncertainty(Bootstrap::new(LinearLearner::default(), 5)?, SampleVariance);
        let mut dataset = aggregator.demonstrations(
            Budget::frames(args.demonstrations),
            derive_seed(args.seed, 99),
        )?;
        let mut outcome = aggregator.run(&mut dataset, &config)?;
        let evaluation = evaluate(&mut outcome.model, args.eval_episodes, args.seed)?;
        reports.push(AlgorithmReport {
            algorithm: name,
            rounds: outcome.rounds,
            evaluation,
        });
    }
    if args.json {
        super::print_json(&reports)
    } else {
        print_tables(&reports)
    }
}

fn evaluate(policy: &mut LinearPolicy, episodes: usize, seed: u64) -> Result<Evaluation> {
    let mut env = PointLane::new(PointLaneConfig::default())?;
    let mut evaluation = Evaluation {
        episodes,
        km: 0.0,
        infractions: 0,
        episodes_without_infraction: 0,
    };
    for k in 0..episodes {
        // Evaluation seeds live in their own stream, apart from collection's.
        let mut observation = env.reset(derive_seed(derive_seed(seed, 1 << 40), k as u64))?;
        let mut clean = true;
        loop {
            let step = env.step(&policy.act(&observation)?)?;
            for event in &step.events {
                match event {
                    Event::Infraction(_) => {
                        evaluation.infractions += 1;
                        clean = false;
                    }
                    Event::Progress { meters } => evaluation.km += meters / 1000.0,
                    Event::GoalReached => {}
                }
            }
            if step.done() {
                break;
            }
            observation = step.observation;
        }
        evaluation.episodes_without_infraction += usize::from(clean);
    }
    Ok(evaluation)
}

fn print_tables(reports: &[AlgorithmReport]) -> crate::Result<()> {
    outln!(
        "{:<8} {:>5} {:>7} {:>7} {:>8} {:>8} {:>11}",
        "gate",
        "round",
        "frames",
        "labels",
        "expert%",
        "switches",
        "infractions"
    )?;
    for report in reports {
        for r in &report.rounds {
            outln!(
                "{:<8} {:>5} {:>7} {:>7} {:>7.1}% {:>8} {:>11}",
                report.algorithm,
                r.round,
                r.frames,
                r.labels,
                100.0 * r.expert_share(),
                r.switches,
                r.infractions
            )?;
        }
    }
    outln!("")?;
    outln!(
        "{:<8} {:>9} {:>8} {:>11} {:>14}",
        "gate",
        "episodes",
        "km",
        "infractions",
        "clean episodes"
    )?;
    for report in reports {
        let e = &report.evaluation;
        outln!(
            "{:<8} {:>9} {:>8.2} {:>11} {:>14}",
            report.algorithm,
            e.episodes,
            e.km,
            e.infractions,
            e.episodes_without_infraction
        )?;
    }
    Ok(())
}
