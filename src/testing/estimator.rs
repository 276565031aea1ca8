//! Conformance checks for uncertainty estimators, your own included.
//!
//! The collectors rely on more than "returns samples": that a seed replays
//! the draws (the crate's reproducibility), that the batched entry points
//! give what the single calls give (batched collection equals sequential
//! collection only then), that `sample_batch` is as reproducible as
//! `sample`, and that an estimator claiming
//! [`independent_draws`](UncertaintyEstimator::independent_draws) really
//! draws from nothing but its observation and generator (batched collection
//! interleaves the calls of several episodes). [`check_estimator`] tests each.

use rand::RngCore;

use crate::env::Observation;
use crate::rng::{derive_seed, rng_from_seed, UailRng};
use crate::uncertainty::{Samples, UncertaintyEstimator};
use crate::Error;

/// A rule an estimator broke, or a call that failed.
#[derive(Debug, thiserror::Error)]
pub enum EstimatorError {
    /// A call returned an error (or building the estimator failed).
    #[error("estimator: {call} failed at observation {index}: {source}")]
    Run {
        /// The call: `sample`, `sample_batch`, `sample_each`, `make`.
        call: &'static str,
        /// The observation's index in the checked set.
        index: usize,
        /// The error.
        #[source]
        source: Error,
    },
    /// Fewer than two observations to check on: the rules about the order
    /// of calls could not bite.
    #[error("check_estimator needs at least 2 observations, got {given}")]
    TooFewObservations {
        /// How many were given.
        given: usize,
    },
    /// A rule was broken.
    #[error("estimator breaks \"{rule}\" at observation {index}: {detail}")]
    Violation {
        /// The rule, in words.
        rule: &'static str,
        /// The observation's index in the checked set.
        index: usize,
        /// What was seen.
        detail: String,
    },
}

/// What a passing [`check_estimator`] saw.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorReport {
    /// Observations checked.
    pub observations: usize,
    /// Samples per observation (`N`).
    pub samples: usize,
    /// The samples' dimension (the action length).
    pub dim: usize,
    /// Whether the estimator claims, and passed, independent draws.
    pub independent_draws: bool,
    /// Whether it gives the action of its own draw (`action_from_samples`).
    pub acts_on_its_samples: bool,
}

type Checked<T> = std::result::Result<T, EstimatorError>;

fn violation<T>(rule: &'static str, index: usize, detail: String) -> Checked<T> {
    Err(EstimatorError::Violation {
        rule,
        index,
        detail,
    })
}

fn ran<T>(call: &'static str, index: usize, result: crate::Result<T>) -> Checked<T> {
    result.map_err(|source| EstimatorError::Run {
        call,
        index,
        source,
    })
}

/// The generator of observation `i` in the checks: one stream per observation.
fn generator(seed: u64, i: usize) -> UailRng {
    rng_from_seed(derive_seed(seed, i as u64))
}

/// Draws the observations of `order` from `estimator`, each from its own
/// generator, and requires the reference sets; `(rule, detail)` name a miss.
fn replays<U: UncertaintyEstimator>(
    estimator: &mut U,
    observations: &[Observation],
    order: impl Iterator<Item = usize>,
    seed: u64,
    reference: &[Samples],
    (rule, detail): (&'static str, &str),
) -> Checked<()> {
    for i in order {
        let samples = ran(
            "sample",
            i,
            estimator.sample(&observations[i], &mut generator(seed, i)),
        )?;
        if samples != reference[i] {
            return violation(rule, i, detail.into());
        }
    }
    Ok(())
}

/// Checks estimators from `make` (called once for every fresh copy a rule
/// needs) on `observations` (at least two), all randomness from `seed`:
///
/// 1. `sample` gives `num_samples()` samples of one dimension for every
///    observation (finite: a [`Samples`] holds nothing else);
/// 2. a fresh estimator and a generator from the same seed give the same
///    samples (the draws are reproducible);
/// 3. `sample_batch(observations, rng)` gives one set of `num_samples()`
///    samples per observation, the same sets (and generator state)
///    for the same seed; the sets need not equal the `sample` calls' (an
///    estimator may order its draws differently when it batches);
/// 4. `sample_each(observations, rngs)` gives entry `i` equal to
///    `sample(observations[i], rngs[i])`, and advances each generator as
///    that call does;
/// 5. when `independent_draws()` is true, a sample set depends only on its
///    observation and generator: drawn after the other observations' calls,
///    in reverse order, each set is the one a fresh estimator draws, and so
///    is each set of a second `sample_each` call on a subset of them;
/// 6. `action_from_samples`, where it gives an action, gives a finite one of
///    the samples' dimension.
///
/// ```
/// use uail::env::Observation;
/// use uail::policy::{Learner, LinearLearner};
/// use uail::testing::check_estimator;
/// use uail::uncertainty::Bootstrap;
/// # use uail::aggregation::{Aggregator, BehaviorCloning, Budget};
/// # use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
/// # let env = PointLane::new(PointLaneConfig::default())?;
/// # let demos = Aggregator::new(env, PointLaneExpert::default(), LinearLearner::default(), BehaviorCloning)
/// #     .demonstrations(Budget::frames(400), 1)?;
///
/// let observations: Vec<Observation> =
///     (0..8).map(|i| Observation::from_features(vec![0.1 * i as f32, 0.0, -0.2])).collect();
/// let report = check_estimator(
///     || Bootstrap::new(LinearLearner::default(), 5)?.fit(&demos, 7),
///     &observations,
///     42,
/// )
/// .map_err(|e| e.to_string())?;
/// assert_eq!((report.samples, report.dim), (5, 1));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn check_estimator<U, F>(
    mut make: F,
    observations: &[Observation],
    seed: u64,
) -> Checked<EstimatorReport>
where
    U: UncertaintyEstimator,
    F: FnMut() -> crate::Result<U>,
{
    if observations.len() < 2 {
        return Err(EstimatorError::TooFewObservations {
            given: observations.len(),
        });
    }
    let mut fresh = || ran("make", 0, make());
    let mut estimator = fresh()?;
    let n = estimator.num_samples();
    let independent = estimator.independent_draws();

    // Rules 1 and 6: the reference draws, one generator per observation.
    let mut reference: Vec<Samples> = Vec::with_capacity(observations.len());
    // Each generator as its `sample` call left it.
    let mut after: Vec<UailRng> = Vec::with_capacity(observations.len());
    let mut dim = None;
    let mut acts = false;
    for (i, observation) in observations.iter().enumerate() {
        let mut rng = generator(seed, i);
        let samples = ran("sample", i, estimator.sample(observation, &mut rng))?;
        after.push(rng);
        if samples.len() != n {
            return violation(
                "`sample` gives num_samples() samples",
                i,
                format!("{} samples, num_samples() is {n}", samples.len()),
            );
        }
        if *dim.get_or_insert(samples.dim()) != samples.dim() {
            return violation(
                "every sample set has one dimension",
                i,
                format!("dimension {}, earlier {}", samples.dim(), dim.unwrap_or(0)),
            );
        }
        if let Some(action) = estimator.action_from_samples(&samples) {
            let action = ran("action_from_samples", i, action)?;
            acts = true;
            if action.len() != samples.dim() || action.iter().any(|a| !a.is_finite()) {
                return violation(
                    "the action of a draw is finite, of the samples' dimension",
                    i,
                    format!("{action:?} for samples of dimension {}", samples.dim()),
                );
            }
        }
        reference.push(samples);
    }

    // Rule 2: a fresh estimator replays them.
    replays(
        &mut fresh()?,
        observations,
        0..observations.len(),
        seed,
        &reference,
        (
            "the same seed gives the same samples",
            "a fresh estimator with the same generator drew other samples",
        ),
    )?;

    // Rule 3: `sample_batch` is reproducible, one set of N per observation.
    // (Its draws need not be the `sample` loop's: MC-Dropout draws all the
    // observations' masks site by site.)
    let shared = derive_seed(seed, u64::MAX);
    let mut batches = Vec::with_capacity(2);
    for _ in 0..2 {
        let mut rng = rng_from_seed(shared);
        let sets = ran(
            "sample_batch",
            0,
            fresh()?.sample_batch(observations, &mut rng),
        )?;
        batches.push((sets, rng.next_u64()));
    }
    let (sets, state) = &batches[0];
    if sets.len() != observations.len() {
        return violation(
            "`sample_batch` gives one sample set per observation",
            0,
            format!(
                "{} sets for {} observations",
                sets.len(),
                observations.len()
            ),
        );
    }
    for (i, set) in sets.iter().enumerate() {
        if set.len() != n || Some(set.dim()) != dim {
            return violation(
                "`sample_batch` gives num_samples() samples of the samples' dimension",
                i,
                format!("{} samples of dimension {}", set.len(), set.dim()),
            );
        }
    }
    if let Some(i) = (0..sets.len()).find(|&i| sets[i] != batches[1].0[i]) {
        return violation(
            "the same seed gives the same samples",
            i,
            "two `sample_batch` calls of fresh estimators with the same generator differ".into(),
        );
    }
    if *state != batches[1].1 {
        return violation(
            "the same seed gives the same samples",
            0,
            "two `sample_batch` calls leave the same generator in different states".into(),
        );
    }

    // Rule 4: `sample_each` is `sample` with each observation's own generator.
    let mut each = fresh()?;
    let mut rngs: Vec<UailRng> = (0..observations.len())
        .map(|i| generator(seed, i))
        .collect();
    let views: Vec<&Observation> = observations.iter().collect();
    let mut handles: Vec<&mut UailRng> = rngs.iter_mut().collect();
    let results = each.sample_each(&views, &mut handles);
    if results.len() != observations.len() {
        return violation(
            "`sample_each` gives one result per observation",
            0,
            format!(
                "{} results for {} observations",
                results.len(),
                observations.len()
            ),
        );
    }
    for (i, result) in results.into_iter().enumerate() {
        if ran("sample_each", i, result)? != reference[i] {
            return violation(
                "`sample_each` entry i equals `sample(observations[i], rngs[i])`",
                i,
                "the samples differ".into(),
            );
        }
    }
    for (i, (rng, after_sample)) in rngs.iter_mut().zip(&mut after).enumerate() {
        if rng.next_u64() != after_sample.next_u64() {
            return violation(
                "`sample_each` advances each generator as `sample` does",
                i,
                "the generator ends in another state".into(),
            );
        }
    }

    // Rule 5: independent draws do not depend on the calls before them:
    // neither `sample`'s (a fresh estimator, in reverse order) nor
    // `sample_each`'s (a second call on the same estimator, on a subset in
    // reverse order, as the batched collector makes them step after step).
    if independent {
        let subset: Vec<usize> = (1..observations.len()).rev().collect();
        let views: Vec<&Observation> = subset.iter().map(|&i| &observations[i]).collect();
        let mut rngs: Vec<UailRng> = subset.iter().map(|&i| generator(seed, i)).collect();
        let mut handles: Vec<&mut UailRng> = rngs.iter_mut().collect();
        for (&i, result) in subset.iter().zip(each.sample_each(&views, &mut handles)) {
            if ran("sample_each", i, result)? != reference[i] {
                return violation(
                    "with independent_draws(), a sample set depends only on its observation and generator",
                    i,
                    "a second `sample_each` call, on other lanes, drew other samples".into(),
                );
            }
        }
        replays(
            &mut fresh()?,
            observations,
            (0..observations.len()).rev(),
            seed,
            &reference,
            (
                "with independent_draws(), a sample set depends only on its observation and generator",
                "drawn after other calls, the samples differ",
            ),
        )?;
    }

    Ok(EstimatorReport {
        observations: observations.len(),
        samples: n,
        dim: dim.unwrap_or(0),
        independent_draws: independent,
        acts_on_its_samples: acts,
    })
}
