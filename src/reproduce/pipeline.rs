//! The whole run: the paper's protocol, then the label-efficiency
//! comparison and the verdicts.

use super::efficiency::{self, CustomGate};
use super::jobs;
use super::protocol::{self, Progress, Run};
use super::{ReproduceConfig, Stages};
use crate::{Error, Result};

/// Runs the protocol of `docs/REPRODUCTION.md`: Tables I–II, Fig. 3, the
/// map views, the learning curves and, when configured, the label-efficiency
/// comparison with a verdict per claim.
pub fn run(config: &ReproduceConfig, progress: Progress<'_>) -> Result<Run> {
    run_with_gates(config, &[], progress, &|_, _| {})
}

/// [`run`], saving each finished stage of the paper's protocol in `stages`
/// and reusing those already there (a rerun continues where a killed run
/// stopped, with the same results).
pub fn run_resumable(
    config: &ReproduceConfig,
    progress: Progress<'_>,
    stages: &Stages,
) -> Result<Run> {
    run_with_gates_resumable(config, &[], progress, &|_, _| {}, stages)
}

/// [`run`], with gates written in code joining the label-efficiency
/// comparison beside the built-in ones, and `step(done, total)` called as the
/// comparison advances (for a progress bar with an ETA).
///
/// ```no_run
/// use uail::aggregation::{Dagger, AggregationPolicy};
/// use uail::reproduce::{run_with_gates, write_outputs, CustomGate, ReproduceConfig};
///
/// let mine = CustomGate {
///     name: "My gate".into(),
///     make: Box::new(|_setup| {
///         Ok(Box::new(Dagger::stochastic_mixing(0.2)?) as Box<dyn AggregationPolicy>)
///     }),
/// };
/// let run = run_with_gates(&ReproduceConfig::quick(), &[mine], &|_| {}, &|_, _| {})?;
/// write_outputs(&run, std::path::Path::new("out"))?;
/// # Ok::<(), uail::Error>(())
/// ```
pub fn run_with_gates(
    config: &ReproduceConfig,
    custom: &[CustomGate],
    progress: Progress<'_>,
    step: &(dyn Fn(usize, usize) + Sync),
) -> Result<Run> {
    run_with_gates_resumable(config, custom, progress, step, &Stages::none())
}

/// [`run_with_gates`] with the protocol's stages saved in and reused from
/// `stages` (the label-efficiency comparison itself is not checkpointed).
///
/// The run's independent jobs (collections, trainings with their
/// evaluations, studies, the comparison's seeds and entrants) share as many
/// threads as the rayon pool it is called from; the results are the same
/// for any number of threads.
pub fn run_with_gates_resumable(
    config: &ReproduceConfig,
    custom: &[CustomGate],
    progress: Progress<'_>,
    step: &(dyn Fn(usize, usize) + Sync),
    stages: &Stages,
) -> Result<Run> {
    config.validate()?;
    if config.efficiency.is_none() && !custom.is_empty() {
        return Err(Error::Inconsistent(
            "gates from code join the label-efficiency comparison, which this configuration skips (efficiency: null)".into(),
        ));
    }
    // The paper's protocol and the comparison share nothing but the
    // configuration (the comparison draws its own data from its own seeds):
    // they run at once, and their jobs share rayon's threads.
    let whole = || {
        jobs::join(
            || protocol::run_resumable(config, progress, stages),
            || {
                config
                    .efficiency
                    .as_ref()
                    .map(|eff| efficiency::run(config, eff, custom, progress, step))
                    .transpose()
            },
        )
    };
    // As many threads as the pool this is called from (rayon's global pool:
    // one per core, or `RAYON_NUM_THREADS`), with deeper stacks.
    let (mut run, comparison) = match rayon::ThreadPoolBuilder::new()
        .num_threads(rayon::current_num_threads())
        .stack_size(JOB_STACK)
        .build()
    {
        Ok(pool) => pool.install(whole),
        Err(_) => whole(),
    }?;
    if let (Some(eff), Some(mut results)) = (&config.efficiency, comparison) {
        results.claims = efficiency::claims(&results, &run.results.table1, &eff.bootstrap);
        run.results.efficiency = Some(results);
    }
    Ok(run)
}

/// Stack of each thread the run's jobs share: a thread waiting for a
/// nested job runs other jobs on its own stack meanwhile, so nesting can go
/// deeper than on one thread.
const JOB_STACK: usize = 64 << 20;
