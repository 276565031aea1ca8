//! Algorithm 1: alternate training and gated collection.

use serde::{Deserialize, Serialize};

use super::{AggregationPolicy, Budget, Collector, RoundContext, RoundStats};
use crate::dataset::{Dataset, EpisodeSink, DEMONSTRATION_ROUND};
use crate::env::Environment;
use crate::error::check_positive;
use crate::expert::Expert;
use crate::policy::Learner;
use crate::rng::derive_seed;
use crate::uncertainty::{EstimatorBuilder, NoUncertainty, UncertaintyEstimator, UncertaintyScore};
use crate::{Error, Result};

/// Parameters of [`Aggregator::run`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AggregationConfig {
    /// Learning episodes `E`: rounds of train-then-collect.
    pub rounds: usize,
    /// What each round may collect.
    pub budget: Budget,
    /// Fit a last model on the final dataset (Algorithm 1 returns the model
    /// of the last round, trained before that round's data arrived).
    pub train_final: bool,
    /// Master seed: training, rollouts and gates all derive from it.
    pub seed: u64,
}

impl Default for AggregationConfig {
    fn default() -> Self {
        AggregationConfig {
            rounds: 5,
            budget: Budget::labels(500, 5_000),
            train_final: true,
            seed: 0,
        }
    }
}

impl AggregationConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_positive("rounds", self.rounds)?;
        self.budget.validate()
    }
}

/// What [`Aggregator::run`] returns (the data are in the dataset it was given).
#[derive(Debug)]
pub struct Outcome<M> {
    /// The final policy.
    pub model: M,
    /// Per-round collection statistics.
    pub rounds: Vec<RoundStats>,
}

impl<M> Outcome<M> {
    /// Statistics summed over all rounds.
    pub fn total(&self) -> RoundStats {
        let mut total = RoundStats::default();
        for round in &self.rounds {
            total.accumulate(round);
        }
        total
    }
}

/// The generic data-aggregation loop, composed from an environment, an expert,
/// a learner, a gate and (optionally) an uncertainty estimator and score.
///
/// ```
/// use uail::aggregation::{AggregationConfig, Aggregator, Budget, Dagger};
/// use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
/// use uail::policy::LinearLearner;
///
/// let mut aggregator = Aggregator::new(
///     PointLane::new(PointLaneConfig::default())?,
///     PointLaneExpert::default(),
///     LinearLearner::default(),
///     Dagger::stochastic_mixing(0.4)?,
/// );
/// let mut dataset = aggregator.demonstrations(Budget::frames(400), 1)?;
/// let config = AggregationConfig { rounds: 2, budget: Budget::labels(300, 1_000), ..Default::default() };
/// let outcome = aggregator.run(&mut dataset, &config)?;
/// assert_eq!(dataset.len(), 400 + 2 * 300);
/// assert_eq!(outcome.rounds[1].labels, 300);
/// # Ok::<(), uail::Error>(())
/// ```
pub struct Aggregator<E, X, L, G, B = NoUncertainty, S = NoUncertainty> {
    env: E,
    expert: X,
    learner: L,
    gate: G,
    estimator: Option<B>,
    score: S,
}

impl<E, X, L, G> Aggregator<E, X, L, G>
where
    E: Environment,
    X: Expert<E>,
    L: Learner,
    G: AggregationPolicy,
{
    /// A loop without uncertainty (for BC, DAgger, DART...).
    pub fn new(env: E, expert: X, learner: L, gate: G) -> Self {
        Aggregator {
            env,
            expert,
            learner,
            gate,
            estimator: None,
            score: NoUncertainty,
        }
    }
}

impl<E, X, L, G, B, S> Aggregator<E, X, L, G, B, S>
where
    E: Environment,
    X: Expert<E>,
    L: Learner,
    G: AggregationPolicy,
    B: EstimatorBuilder<L::Model>,
    S: UncertaintyScore,
{
    /// Adds an uncertainty estimator (rebuilt each round by `builder`) and the
    /// score that turns its samples into the gate's per-frame `U`.
    pub fn with_uncertainty<B2, S2>(self, builder: B2, score: S2) -> Aggregator<E, X, L, G, B2, S2>
    where
        B2: EstimatorBuilder<L::Model>,
        S2: UncertaintyScore,
    {
        Aggregator {
            env: self.env,
            expert: self.expert,
            learner: self.learner,
            gate: self.gate,
            estimator: Some(builder),
            score,
        }
    }

    /// The environment.
    pub fn env_mut(&mut self) -> &mut E {
        &mut self.env
    }

    /// The gate.
    pub fn gate(&self) -> &G {
        &self.gate
    }

    /// Expert demonstrations (behaviour cloning rollouts) as the initial
    /// dataset `D_0`, collected as round [`DEMONSTRATION_ROUND`] (its
    /// episode seeds never coincide with a collection round's).
    pub fn demonstrations(&mut self, budget: Budget, seed: u64) -> Result<Dataset> {
        let mut dataset = Dataset::new();
        let mut bc = super::BehaviorCloning;
        let mut zero = crate::policy::ZeroPolicy(self.env.action_dim());
        Collector::new(&mut self.env, &mut self.expert).collect(
            &mut zero,
            None,
            &mut bc,
            &budget,
            DEMONSTRATION_ROUND,
            seed,
            &mut dataset as &mut dyn EpisodeSink,
        )?;
        Ok(dataset)
    }

    /// Runs `config.rounds` rounds of Algorithm 1, aggregating into `dataset`,
    /// which holds the initial demonstrations `D_0` (it must not be empty: the
    /// first round trains on it). On an error, every episode collected up to
    /// it is already in `dataset`.
    pub fn run(
        &mut self,
        dataset: &mut Dataset,
        config: &AggregationConfig,
    ) -> Result<Outcome<L::Model>> {
        config.validate()?;
        if dataset.is_empty() {
            return Err(Error::EmptyDataset {
                what: "Aggregator::run (initial demonstrations D0)",
            });
        }
        if self.gate.uses_uncertainty() && self.estimator.is_none() {
            return Err(Error::MissingUncertainty {
                gate: self.gate.name().into(),
            });
        }
        let mut last_model = None;
        let mut rounds = Vec::with_capacity(config.rounds);
        for round in 0..config.rounds {
            let round_seed = derive_seed(config.seed, round as u64);
            let mut model = self.learner.fit(dataset, derive_seed(round_seed, 1))?;
            let mut estimator = match self.estimator.as_mut() {
                Some(builder) => {
                    Some(builder.build(&model, dataset, derive_seed(round_seed, 2))?)
                }
                None => None,
            };
            let has_estimator = estimator.is_some();
            self.gate.prepare_round(RoundContext {
                round,
                dataset,
                policy: &mut model,
                estimator: estimator
                    .as_mut()
                    .map(|e| e as &mut dyn UncertaintyEstimator),
                score: has_estimator.then_some(&self.score as &dyn UncertaintyScore),
                seed: derive_seed(round_seed, 3),
            })?;
            let pair = estimator.as_mut().map(|e| {
                (
                    e as &mut dyn UncertaintyEstimator,
                    &self.score as &dyn UncertaintyScore,
                )
            });
            let stats = Collector::new(&mut self.env, &mut self.expert).collect(
                &mut model,
                pair,
                &mut self.gate,
                &config.budget,
                round,
                config.seed,
                &mut *dataset as &mut dyn EpisodeSink,
            )?;
            rounds.push(stats);
            last_model = Some(model);
        }
        let model = match last_model {
            Some(model) if !config.train_final => model,
            _ => self
                .learner
                .fit(dataset, derive_seed(config.seed, config.rounds as u64))?,
        };
        Ok(Outcome { model, rounds })
    }
}
