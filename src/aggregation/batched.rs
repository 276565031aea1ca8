//! One round of gated collection over `K` environments stepped in lockstep.
//!
//! [`BatchedCollector`] gives exactly the dataset, the sink calls and the
//! [`RoundStats`] of the sequential [`Collector`] with the same seeds, while
//! it makes one estimator call per lockstep step for all `K` environments
//! ([`UncertaintyEstimator::sample_each`]) and, with more than one thread,
//! runs the environments, experts and gates of the `K` lanes on rayon.
//!
//! [`BatchedCollector`]'s docs say how it stays identical and how much it
//! speculates.

use super::collector::{
    act_decide_step, budget_spent, episode_end, finish, is_bad_value, tally_frame, Drawn,
};
use super::{AggregationPolicy, BoxedGate, Budget, Collector, Controller, OnBadValue, RoundStats};
use crate::dataset::{Episode, EpisodeEnd, EpisodeSink, Frame};
use crate::env::{Environment, Event, Observation};
use crate::error::{check_finite, check_len, check_positive};
use crate::expert::Expert;
use crate::policy::Policy;
use crate::rng::{episode_seed, rng_from_seed, UailRng};
use crate::uncertainty::{Samples, UncertaintyEstimator, UncertaintyScore};
use crate::{Error, Result};

/// A policy's estimator and a score that lanes on other threads may share.
pub type SharedUncertaintyPair<'a> = (
    &'a mut dyn UncertaintyEstimator,
    &'a (dyn UncertaintyScore + Sync),
);

/// When [`BatchedCollector`] starts an episode it may have to discard; see
/// [its docs](BatchedCollector#how-much-it-speculates). Either way the round's
/// result is the sequential [`Collector`]'s.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Speculation {
    /// Start the next episode, and step a running one, while an estimate
    /// of the frames and labels before its next frame (running earlier
    /// episodes counted as at least the mean episode that ended in this
    /// round, plus one standard deviation of margin) is below the budget.
    #[default]
    Estimated,
    /// Start the next episode, and step a running one, while a lower bound
    /// on the frames and labels before its next frame is below the budget
    /// (every idle lane gets one).
    Bound,
}

/// Rolls out a policy under a gate in `K` environments at once, with
/// exactly the output of the sequential [`Collector`].
///
/// # How it stays identical
///
/// The sequential loop runs episode `k` from [`episode_seed`]`(seed, round, k)`
/// with a generator and a gate that start afresh at every episode, so episode
/// `k`'s frames do not depend on the episodes before it, only *where it stops*
/// does: a frame or label budget can end it mid-episode, and then no later
/// episode runs. The batched collector runs episodes `k, k+1, ...` on its
/// lanes at the same time, keeps each frame's outcome, and *commits* finished
/// episodes strictly in index order, replaying the sequential loop's
/// bookkeeping frame by frame: the episode the budget ends in is cut at the
/// same frame, and episodes run past it are discarded (speculation). A lane
/// stops early once a lower bound on the frames or labels before its frame
/// (the committed ones plus those already run by earlier, unfinished episodes)
/// reaches the budget.
///
/// # How much it speculates
///
/// Which episodes start is a question of cost only, never of the result. With
/// [`Speculation::Estimated`] (the default) an idle lane starts the next
/// episode only while an *estimate* of the frames and labels before it is
/// below the budget: finished earlier episodes count what they ran, every
/// earlier episode still running counts at least the mean frames and labels
/// of the episodes that ended so far in this call (committed or waiting to be
/// committed), and the `m` running ones together get one standard deviation
/// of margin, `σ · √(m + m² / n)` over `n` ended episodes (the spread of `m`
/// new lengths plus the error of their estimated mean). Before two episodes
/// ended there is no `σ`, and the margin is the whole budget: the first two
/// episodes of a call run one at a time. A running episode whose next frame
/// is past the budget by the same estimate is *held*: its lane waits, its
/// state kept, until the episodes before it end and the bound either cuts
/// it or lets it go on. When no earlier episode runs the estimate *is* the
/// exact bound, so the earliest running episode always steps, an idle round
/// always starts one, and the round never stalls. [`Speculation::Bound`]
/// starts and steps an episode whenever the lower bound allows: as many
/// lanes as possible, at the price of up to `K` episodes run past the budget
/// and discarded ([`BatchedCollector::frames_run`]).
///
/// That needs every lane's parts to have no state that crosses episodes. Each
/// lane gets its own copy of the gate ([`AggregationPolicy::fork`]) and of the
/// policy ([`Policy::fork`]), and the estimator must draw each sample set from
/// its observation and generator alone
/// ([`UncertaintyEstimator::independent_draws`]). When one of them says no
/// (the default for all three), the round runs on the sequential
/// [`Collector`] over the first environment instead, which is the same result
/// by definition; [`BatchedCollector::is_batched`] tells which will happen.
///
/// # Example
///
/// ```
/// use uail::aggregation::{BatchedCollector, Budget, Collector, Dagger, BetaSchedule};
/// use uail::dataset::Dataset;
/// use uail::policy::ZeroPolicy;
/// use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
///
/// let envs = (0..3).map(|_| PointLane::new(PointLaneConfig::default())).collect::<Result<Vec<_>, _>>()?;
/// let experts = vec![PointLaneExpert::default(); 3];
/// let mut batched = BatchedCollector::new(envs, experts)?;
/// let budget = Budget::labels(50, 500);
/// let mut gate = Dagger::new(BetaSchedule::Constant(0.5))?;
/// let mut a = Dataset::new();
/// let stats_a = batched.collect(&mut ZeroPolicy(1), None, &mut gate, &budget, 0, 7, &mut a)?;
///
/// let mut env = PointLane::new(PointLaneConfig::default())?;
/// let mut expert = PointLaneExpert::default();
/// let mut b = Dataset::new();
/// let stats_b = Collector::new(&mut env, &mut expert)
///     .collect(&mut ZeroPolicy(1), None, &mut gate, &budget, 0, 7, &mut b)?;
/// assert_eq!(stats_a, stats_b);
/// assert_eq!(a, b);
/// # Ok::<(), uail::Error>(())
/// ```
pub struct BatchedCollector<E, X> {
    envs: Vec<E>,
    experts: Vec<X>,
    threads: usize,
    on_bad_value: OnBadValue,
    speculation: Speculation,
    frames_run: usize,
}

/// One frame's outcome, kept until its episode is committed.
struct Record {
    controller: Controller,
    perturbed: bool,
    labelled: Option<Frame>,
    events: Vec<Event>,
    /// How the episode ended here, if it did (the task, the environment's
    /// time limit or `max_episode_steps`).
    end: Option<EpisodeEnd>,
}

/// How an episode's run ended.
enum End {
    /// Its last record ends it.
    Done,
    /// Stopped because the budget is surely spent by then.
    Cut,
    /// A bad value at the frame after the last record, dropped.
    Dropped,
    /// An error at the frame after the last record.
    Failed(Error),
    /// The environment's reset failed (no frames).
    ResetFailed(Error),
}

/// An episode in flight or finished, not yet committed.
struct Run {
    index: usize,
    seed: u64,
    rng: UailRng,
    observation: Observation,
    feature_dim: usize,
    previous: Option<Controller>,
    previous_samples: Option<Samples>,
    records: Vec<Record>,
    labels: usize,
    end: Option<End>,
    /// Not stepped this lockstep step: by the estimate its next frame is
    /// past the budget ([`Speculation::Estimated`]).
    held: bool,
    /// This step's expert action (between the phases of a step).
    expert_action: Option<Vec<f32>>,
    /// This step's samples (between the phases of a step).
    samples: Option<Result<Samples>>,
    /// The estimator's action on this step's samples, when it has one.
    drawn: Option<Result<Vec<f32>>>,
}

impl Run {
    /// Frames it counts towards the frame budget so far.
    fn frames(&self) -> usize {
        self.records.len() + usize::from(matches!(self.end, Some(End::Dropped)))
    }
}

/// What one lane owns: its environment, expert, policy and gate copies.
struct Lane<'e, E, X> {
    env: &'e mut E,
    expert: &'e mut X,
    policy: Box<dyn Policy + Send>,
    gate: BoxedGate,
    run: Option<Run>,
}

impl<E, X> BatchedCollector<E, X>
where
    E: Environment + Send,
    X: Expert<E> + Send,
{
    /// A collector over `envs` (`K` of them, at least one) with `experts`
    /// (one per environment) as labellers, on one thread.
    pub fn new(envs: Vec<E>, experts: Vec<X>) -> Result<Self> {
        check_positive("environments", envs.len())?;
        check_len(
            || "experts (one per environment)".into(),
            envs.len(),
            experts.len(),
        )?;
        Ok(BatchedCollector {
            envs,
            experts,
            threads: 1,
            on_bad_value: OnBadValue::Fail,
            speculation: Speculation::default(),
            frames_run: 0,
        })
    }

    /// Runs the lanes' environments, experts and gates on `threads` rayon
    /// threads (1, the default, steps them on the calling thread; without the
    /// `drive` feature there is no rayon and they always are). The result is
    /// the same for any number.
    pub fn threads(mut self, threads: usize) -> Result<Self> {
        check_positive("threads", threads)?;
        self.threads = threads;
        Ok(self)
    }

    /// Sets what happens on a bad value (see [`OnBadValue`]).
    pub fn on_bad_value(mut self, policy: OnBadValue) -> Self {
        self.on_bad_value = policy;
        self
    }

    /// Sets when a lane starts an episode that may be discarded (see
    /// [`Speculation`]; the result is the same either way).
    pub fn speculation(mut self, speculation: Speculation) -> Self {
        self.speculation = speculation;
        self
    }

    /// Frames the environments stepped in the last round, those of episodes
    /// run past the budget and discarded included (at least the round's
    /// `frames`; the excess is the price of speculation).
    pub fn frames_run(&self) -> usize {
        self.frames_run
    }

    /// The first environment and its expert (what the sequential fallback runs on).
    pub fn first_mut(&mut self) -> (&mut E, &mut X) {
        (&mut self.envs[0], &mut self.experts[0])
    }

    /// The number of environments `K`.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Always false (there is at least one environment).
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Whether a round with these parts runs batched (`true`) or falls back
    /// to the sequential loop over the first environment (`false`: the gate
    /// or the policy cannot [fork](AggregationPolicy::fork), or the estimator
    /// used by the gate does not draw [independently](UncertaintyEstimator::independent_draws)).
    pub fn is_batched(
        policy: &dyn Policy,
        estimator: Option<&dyn UncertaintyEstimator>,
        gate: &dyn AggregationPolicy,
    ) -> bool {
        let estimator_ok =
            !gate.uses_uncertainty() || estimator.is_none_or(|e| e.independent_draws());
        estimator_ok && gate.fork().is_some() && policy.fork().is_some()
    }

    /// Collects one round into `sink`, exactly as
    /// [`Collector::collect`] would with the first environment and expert.
    #[allow(clippy::too_many_arguments)]
    pub fn collect(
        &mut self,
        policy: &mut dyn Policy,
        uncertainty: Option<SharedUncertaintyPair<'_>>,
        gate: &mut dyn AggregationPolicy,
        budget: &Budget,
        round: usize,
        seed: u64,
        sink: &mut dyn EpisodeSink,
    ) -> Result<RoundStats> {
        let fresh = RoundStats {
            round,
            ..RoundStats::default()
        };
        self.resume(policy, uncertainty, gate, budget, seed, fresh, sink)
    }

    /// Continues a round from `progress`, exactly as [`Collector::resume`].
    #[allow(clippy::too_many_arguments)]
    pub fn resume(
        &mut self,
        policy: &mut dyn Policy,
        uncertainty: Option<SharedUncertaintyPair<'_>>,
        gate: &mut dyn AggregationPolicy,
        budget: &Budget,
        seed: u64,
        progress: RoundStats,
        sink: &mut dyn EpisodeSink,
    ) -> Result<RoundStats> {
        budget.validate()?;
        if gate.uses_uncertainty() && uncertainty.is_none() {
            return Err(Error::MissingUncertainty {
                gate: gate.name().into(),
            });
        }
        let estimator_ref = uncertainty
            .as_ref()
            .map(|(e, _)| &**e as &dyn UncertaintyEstimator);
        if !Self::is_batched(&*policy, estimator_ref, &*gate) {
            let mut collector = Collector::new(&mut self.envs[0], &mut self.experts[0])
                .on_bad_value(self.on_bad_value);
            let uncertainty = uncertainty.map(|(e, s)| (e, s as &dyn UncertaintyScore));
            let result = collector.resume(policy, uncertainty, gate, budget, seed, progress, sink);
            self.frames_run = result.as_ref().map_or(0, |s| s.frames + s.dropped_frames);
            return result;
        }
        let mut lanes = Vec::with_capacity(self.envs.len());
        for (env, expert) in self.envs.iter_mut().zip(self.experts.iter_mut()) {
            let (Some(policy), Some(gate)) = (policy.fork(), gate.fork()) else {
                return Err(Error::Inconsistent(
                    "a policy or gate that forked once refused a second fork".into(),
                ));
            };
            lanes.push(Lane {
                env,
                expert,
                policy,
                gate,
                run: None,
            });
        }
        let mut round = RoundLoop {
            round: progress.round,
            seed,
            budget,
            uses_uncertainty: gate.uses_uncertainty(),
            on_bad_value: self.on_bad_value,
            speculation: self.speculation,
            ended: Ended::default(),
            stats: progress,
            next_id: sink.next_episode_id(),
            next_to_start: 0,
            finished: std::collections::BTreeMap::new(),
            frames_run: 0,
        };
        round.next_to_start = round.stats.episodes;
        let pool = Pool::new(self.threads)?;
        let result = round.run(&mut lanes, uncertainty, sink, &pool);
        self.frames_run = round.frames_run;
        result
    }
}

/// Where the lanes' phases run: a rayon pool of more than one thread, or
/// the calling thread.
struct Pool {
    #[cfg(feature = "drive")]
    pool: Option<rayon::ThreadPool>,
}

impl Pool {
    fn new(threads: usize) -> Result<Self> {
        #[cfg(feature = "drive")]
        {
            let pool = if threads > 1 {
                Some(
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .map_err(|e| {
                            Error::Inconsistent(format!(
                                "cannot start {threads} collection threads: {e}"
                            ))
                        })?,
                )
            } else {
                None
            };
            Ok(Pool { pool })
        }
        #[cfg(not(feature = "drive"))]
        {
            let _ = threads;
            Ok(Pool {})
        }
    }

    /// Applies `f` to every lane.
    fn for_lanes<E: Send, X: Send>(
        &self,
        lanes: &mut [Lane<'_, E, X>],
        f: impl Fn(&mut Lane<'_, E, X>) + Sync + Send,
    ) {
        #[cfg(feature = "drive")]
        if let Some(pool) = &self.pool {
            use rayon::prelude::*;
            pool.install(|| lanes.par_iter_mut().for_each(f));
            return;
        }
        lanes.iter_mut().for_each(f);
    }
}

/// Sums over the episodes that ended in this call (their task, their
/// environment, `max_episode_steps` or a dropped frame ended them; not cut,
/// not failed): committed ones and those waiting for earlier ones.
#[derive(Debug, Clone, Copy, Default)]
struct Ended {
    episodes: usize,
    /// Frames (dropped ones included) and their squares.
    frames: f64,
    frames_sq: f64,
    /// Labels and their squares.
    labels: f64,
    labels_sq: f64,
}

impl Ended {
    fn add(&mut self, frames: usize, labels: usize) {
        let (f, l) = (frames as f64, labels as f64);
        self.episodes += 1;
        self.frames += f;
        self.frames_sq += f * f;
        self.labels += l;
        self.labels_sq += l * l;
    }

    /// The mean of `sum` over the ended episodes, and its sample standard
    /// deviation (`None` before two ended).
    fn moments(&self, sum: f64, sum_sq: f64) -> (f64, Option<f64>) {
        let n = self.episodes as f64;
        let mean = if self.episodes > 0 { sum / n } else { 0.0 };
        let sd =
            (self.episodes >= 2).then(|| ((sum_sq - n * mean * mean) / (n - 1.0)).max(0.0).sqrt());
        (mean, sd)
    }

    /// One standard deviation of the sum of `m` new episodes' values whose
    /// mean is estimated from the `n` ended ones: `σ · √(m + m² / n)`.
    fn margin(&self, sd: f64, m: usize) -> f64 {
        let m = m as f64;
        sd * (m + m * m / self.episodes as f64).sqrt()
    }
}

/// The uncommitted episodes of a [`RoundLoop`] at one moment, by index:
/// `sums[k]` holds the first `k` episodes' frames and labels (each counted
/// at least one frame), the same with running ones raised to the ended
/// episodes' means, and how many of them run.
struct Tally {
    indices: Vec<usize>,
    sums: Vec<[usize; 5]>,
}

impl Tally {
    /// [`RoundLoop::before`] from these sums.
    fn before(&self, round: &RoundLoop<'_>, index: usize, estimate: bool) -> (usize, usize) {
        let earlier = &self.sums[self.indices.partition_point(|&i| i < index)];
        let committed = round.stats.frames + round.stats.dropped_frames;
        let [frames, labels] = if estimate {
            [earlier[2], earlier[3]]
        } else {
            [earlier[0], earlier[1]]
        };
        let (mut frames, mut labels) = (
            committed.saturating_add(frames),
            round.stats.labels.saturating_add(labels),
        );
        let running = if estimate { earlier[4] } else { 0 };
        if running > 0 {
            let ended = &round.ended;
            let (_, sd_frames) = ended.moments(ended.frames, ended.frames_sq);
            let (_, sd_labels) = ended.moments(ended.labels, ended.labels_sq);
            let margin = |sd: Option<f64>, whole: usize| {
                sd.map_or(whole, |sd| ended.margin(sd, running).ceil() as usize)
            };
            frames = frames.saturating_add(margin(sd_frames, round.budget.frames));
            labels = labels.saturating_add(margin(sd_labels, round.budget.labels.unwrap_or(0)));
        }
        (frames, labels)
    }
}

/// The state of one batched round.
struct RoundLoop<'b> {
    round: usize,
    seed: u64,
    budget: &'b Budget,
    uses_uncertainty: bool,
    on_bad_value: OnBadValue,
    speculation: Speculation,
    /// The episodes that ended so far in this round (see [`Ended`]).
    ended: Ended,
    stats: RoundStats,
    next_id: u64,
    /// The index of the next episode to start.
    next_to_start: usize,
    /// Finished runs waiting for the episodes before them.
    finished: std::collections::BTreeMap<usize, Run>,
    /// Frames stepped so far, discarded ones included.
    frames_run: usize,
}

impl RoundLoop<'_> {
    fn run<E, X>(
        &mut self,
        lanes: &mut [Lane<'_, E, X>],
        mut uncertainty: Option<SharedUncertaintyPair<'_>>,
        sink: &mut dyn EpisodeSink,
        pool: &Pool,
    ) -> Result<RoundStats>
    where
        E: Environment + Send,
        X: Expert<E> + Send,
    {
        let scorer = uncertainty.as_ref().map(|(_, s)| *s);
        let action_dim = lanes[0].env.action_dim();
        loop {
            // Commit what can be committed, in order.
            if let Some(done) = self.commit(sink)? {
                return Ok(done);
            }
            // Start episodes on idle lanes while they may still be needed.
            let mut started_any = false;
            for i in 0..lanes.len() {
                if lanes[i].run.is_some() {
                    continue;
                }
                // Nothing it reads changes until an episode starts: once the
                // next episode is not needed, no idle lane starts it.
                if !self.may_start(lanes) {
                    break;
                }
                let run = self.start(&mut lanes[i]);
                if matches!(run.end, Some(End::ResetFailed(_))) {
                    // The sequential loop stops at that reset: start nothing after it.
                    self.next_to_start = usize::MAX;
                    self.finished.insert(run.index, run);
                } else {
                    lanes[i].run = Some(run);
                }
                started_any = true;
            }
            // Stop lanes whose next frame is surely past the budget, hold
            // those whose next frame probably is.
            self.cut(lanes);
            self.park(lanes);
            self.hold(lanes);
            let active = lanes
                .iter()
                .filter(|l| l.run.as_ref().is_some_and(|r| !r.held))
                .count();
            if active == 0 {
                if !started_any && !self.finished.contains_key(&self.stats.episodes) {
                    return Err(Error::Inconsistent(
                        "batched collection stalled before its budget was spent".into(),
                    ));
                }
                continue;
            }
            self.frames_run += active;
            self.step(lanes, &mut uncertainty, scorer, action_dim, pool);
            self.park(lanes);
        }
    }

    /// Starts the next episode on `lane`, as the sequential loop starts it.
    fn start<E: Environment, X: Expert<E>>(&mut self, lane: &mut Lane<'_, E, X>) -> Run {
        let index = self.next_to_start;
        self.next_to_start += 1;
        let seed_e = episode_seed(self.seed, self.round, index);
        let mut run = Run {
            index,
            seed: seed_e,
            rng: rng_from_seed(seed_e ^ 0x5EED),
            observation: Observation::default(),
            feature_dim: 0,
            previous: None,
            previous_samples: None,
            records: Vec::new(),
            labels: 0,
            end: None,
            held: false,
            expert_action: None,
            samples: None,
            drawn: None,
        };
        match lane.env.reset(seed_e) {
            Ok(o) => run.observation = o,
            Err(e) => {
                run.end = Some(End::ResetFailed(e));
                return run;
            }
        }
        lane.expert.reset(seed_e);
        lane.policy.reset(seed_e);
        lane.gate.begin_episode(seed_e);
        run.feature_dim = run.observation.features.len();
        run
    }

    /// Lower bounds on the frames (dropped ones included) and labels the
    /// sequential loop has counted before episode `index` begins, from the
    /// committed episodes and what earlier uncommitted ones have run so far.
    /// With `estimate`, earlier episodes still running count instead at least
    /// the mean ended episode each, plus their margin ([`Ended::margin`], or
    /// the whole budget before two episodes ended); finished ones count
    /// exactly what they ran either way, so with no earlier episode running
    /// the estimate is the bound.
    fn before<E, X>(
        &self,
        lanes: &[Lane<'_, E, X>],
        index: usize,
        estimate: bool,
    ) -> (usize, usize) {
        self.tally(lanes).before(self, index, estimate)
    }

    /// The earlier episodes' counts that [`before`](Self::before) sums, in
    /// index order and summed once, so that each lane's bound is a binary
    /// search rather than another pass over every lane.
    fn tally<E, X>(&self, lanes: &[Lane<'_, E, X>]) -> Tally {
        let (mean_frames, _) = self.ended.moments(self.ended.frames, self.ended.frames_sq);
        let (mean_labels, _) = self.ended.moments(self.ended.labels, self.ended.labels_sq);
        // Rounded up: the estimate never falls below the bound.
        let (mean_frames, mean_labels) = (mean_frames.ceil() as usize, mean_labels.ceil() as usize);
        let mut runs: Vec<(usize, [usize; 5])> =
            Vec::with_capacity(self.finished.len() + lanes.len());
        runs.extend(
            self.finished
                .values()
                .chain(lanes.iter().filter_map(|l| l.run.as_ref()))
                .map(|r| {
                    // An episode that was started counts at least one frame: its
                    // first frame is recorded, dropped, or fails (and then the
                    // sequential loop stops there, before any later index).
                    let (f, l) = (r.frames().max(1), r.labels);
                    let running = r.end.is_none();
                    let (ef, el) = if running {
                        (f.max(mean_frames), l.max(mean_labels))
                    } else {
                        (f, l)
                    };
                    (r.index, [f, l, ef, el, usize::from(running)])
                }),
        );
        runs.sort_unstable_by_key(|&(index, _)| index);
        // Saturating sums of non-negative counts: the same in any order.
        let mut sums: Vec<[usize; 5]> = Vec::with_capacity(runs.len() + 1);
        sums.push([0; 5]);
        for (_, counts) in &runs {
            let last = sums[sums.len() - 1];
            sums.push(std::array::from_fn(|k| last[k].saturating_add(counts[k])));
        }
        Tally {
            indices: runs.into_iter().map(|(index, _)| index).collect(),
            sums,
        }
    }

    fn spent(&self, frames: usize, labels: usize) -> bool {
        frames >= self.budget.frames || self.budget.labels.is_some_and(|b| labels >= b)
    }

    /// Whether the next episode may still be needed.
    fn may_start<E, X>(&self, lanes: &[Lane<'_, E, X>]) -> bool {
        if self.next_to_start == usize::MAX {
            return false;
        }
        let estimate = self.speculation == Speculation::Estimated;
        let (frames, labels) = self.before(lanes, self.next_to_start, estimate);
        !self.spent(frames, labels)
    }

    /// Ends (as [`End::Cut`]) every running episode whose next frame the
    /// sequential loop would never reach.
    fn cut<E, X>(&self, lanes: &mut [Lane<'_, E, X>]) {
        let tally = self.tally(lanes);
        let bounds: Vec<Option<(usize, usize)>> = lanes
            .iter()
            .map(|l| {
                l.run
                    .as_ref()
                    .filter(|r| r.end.is_none())
                    .map(|r| tally.before(self, r.index, false))
            })
            .collect();
        for (lane, bound) in lanes.iter_mut().zip(bounds) {
            if let (Some(run), Some((frames, labels))) = (lane.run.as_mut(), bound) {
                if self.spent(frames + run.frames(), labels + run.labels) {
                    run.end = Some(End::Cut);
                }
            }
        }
    }

    /// With [`Speculation::Estimated`], marks as held (not stepped this
    /// step) every running episode whose next frame is past the budget by
    /// the estimate of [`before`](Self::before). The earliest running
    /// episode is never held: nothing before it runs, so its estimate is
    /// the exact bound, below the budget after [`cut`](Self::cut).
    fn hold<E, X>(&self, lanes: &mut [Lane<'_, E, X>]) {
        // With `Bound` nothing is held, and no tally is needed.
        let tally = (self.speculation == Speculation::Estimated).then(|| self.tally(lanes));
        let held: Vec<bool> = lanes
            .iter()
            .map(|l| {
                let running = l.run.as_ref().filter(|r| r.end.is_none());
                let (Some(tally), Some(r)) = (&tally, running) else {
                    return false;
                };
                let (frames, labels) = tally.before(self, r.index, true);
                self.spent(
                    frames.saturating_add(r.frames()),
                    labels.saturating_add(r.labels),
                )
            })
            .collect();
        for (lane, held) in lanes.iter_mut().zip(held) {
            if let Some(run) = lane.run.as_mut() {
                run.held = held;
            }
        }
    }

    /// Moves the lanes' finished runs to `finished`, freeing the lanes.
    fn park<E, X>(&mut self, lanes: &mut [Lane<'_, E, X>]) {
        for lane in lanes.iter_mut() {
            if lane.run.as_ref().is_some_and(|r| r.end.is_some()) {
                if let Some(run) = lane.run.take() {
                    if matches!(run.end, Some(End::Done | End::Dropped)) {
                        self.ended.add(run.frames(), run.labels);
                    }
                    self.finished.insert(run.index, run);
                }
            }
        }
    }

    /// Commits finished episodes in index order; `Some(stats)` when the round is over.
    fn commit(&mut self, sink: &mut dyn EpisodeSink) -> Result<Option<RoundStats>> {
        loop {
            if budget_spent(self.budget, &self.stats) {
                return Ok(Some(std::mem::take(&mut self.stats)));
            }
            let index = self.stats.episodes;
            let Some(run) = self.finished.remove(&index) else {
                return Ok(None);
            };
            let Run {
                seed, records, end, ..
            } = run;
            if let Some(End::ResetFailed(e)) = end {
                // The sequential loop returns at the reset, before counting the episode.
                return Err(e);
            }
            let mut episode = Episode {
                id: self.next_id,
                round: self.round,
                seed,
                ..Episode::default()
            };
            self.next_id += 1;
            self.stats.episodes += 1;
            let mut previous: Option<Controller> = None;
            let mut closed = None;
            for rec in records {
                let stats = &mut self.stats;
                if previous.is_some_and(|p| p != rec.controller) {
                    stats.switches += 1;
                }
                previous = Some(rec.controller);
                tally_frame(
                    stats,
                    &mut episode,
                    rec.controller,
                    rec.perturbed,
                    rec.labelled,
                    &rec.events,
                );
                closed = episode_end(rec.end, false, self.budget, &self.stats);
                if closed.is_some() {
                    break;
                }
            }
            if let Some(closed) = closed {
                finish(&mut self.stats, sink, episode, closed)?;
                continue;
            }
            match end {
                Some(End::Dropped) => {
                    self.stats.dropped_frames += 1;
                    finish(&mut self.stats, sink, episode, EpisodeEnd::Dropped)?;
                }
                Some(End::Failed(e)) => {
                    finish(&mut self.stats, sink, episode, EpisodeEnd::Failed)?;
                    return Err(e);
                }
                _ => {
                    return Err(Error::Inconsistent(format!(
                        "batched collection: episode {index} stopped before the budget was spent"
                    )))
                }
            }
        }
    }

    /// One lockstep step of every running lane not held.
    fn step<E, X>(
        &self,
        lanes: &mut [Lane<'_, E, X>],
        uncertainty: &mut Option<SharedUncertaintyPair<'_>>,
        scorer: Option<&(dyn UncertaintyScore + Sync)>,
        action_dim: usize,
        pool: &Pool,
    ) where
        E: Environment + Send,
        X: Expert<E> + Send,
    {
        let on_bad_value = self.on_bad_value;
        let round = self.round;
        // Phase 1: check the observation, ask the expert.
        pool.for_lanes(lanes, |lane| {
            let Some(run) = lane.run.as_mut().filter(|r| r.end.is_none() && !r.held) else {
                return;
            };
            match expert_phase(lane.expert, lane.env, run, round, action_dim) {
                Ok(action) => run.expert_action = Some(action),
                Err(e) => end_with(run, e, on_bad_value),
            }
        });
        // Phase 2: one estimator call for every lane still going.
        if self.uses_uncertainty {
            if let Some((estimator, _)) = uncertainty.as_mut() {
                let mut observations = Vec::with_capacity(lanes.len());
                let mut rngs = Vec::with_capacity(lanes.len());
                let mut which = Vec::with_capacity(lanes.len());
                for (i, lane) in lanes.iter_mut().enumerate() {
                    if let Some(run) = lane.run.as_mut().filter(|r| r.end.is_none() && !r.held) {
                        let Run {
                            observation, rng, ..
                        } = run;
                        observations.push(&*observation);
                        rngs.push(rng);
                        which.push(i);
                    }
                }
                let sets = estimator.sample_each(&observations, &mut rngs);
                drop(observations);
                drop(rngs);
                let mut sets = sets.into_iter();
                for i in which {
                    let set = sets.next().unwrap_or_else(|| {
                        Err(Error::Inconsistent(
                            "sample_each returned fewer sample sets than observations".into(),
                        ))
                    });
                    if let Some(run) = lanes[i].run.as_mut() {
                        // A pure function of the samples: drawn here, used
                        // (or not, when the score fails) in phase 3.
                        run.drawn = set
                            .as_ref()
                            .ok()
                            .and_then(|s| estimator.action_from_samples(s));
                        run.samples = Some(set);
                    }
                }
            }
        }
        // Phase 3: score, act, decide, step.
        let budget = self.budget;
        pool.for_lanes(lanes, |lane| {
            let Lane {
                env,
                expert,
                policy,
                gate,
                run,
            } = lane;
            let Some(run) = run.as_mut().filter(|r| r.end.is_none() && !r.held) else {
                return;
            };
            match decide_phase(
                &mut **env,
                &mut **expert,
                policy.as_mut(),
                gate.as_mut(),
                scorer,
                run,
                round,
                action_dim,
            ) {
                Ok(record) => {
                    let step = run.records.len();
                    let truncated_here = budget.max_episode_steps.is_some_and(|m| step + 1 >= m);
                    let end = record
                        .end
                        .or(truncated_here.then_some(EpisodeEnd::Truncated));
                    run.labels += usize::from(record.labelled.is_some());
                    run.records.push(Record { end, ..record });
                    if end.is_some() {
                        run.end = Some(End::Done);
                    }
                }
                Err(e) => end_with(run, e, on_bad_value),
            }
        });
    }
}

fn end_with(run: &mut Run, e: Error, on_bad_value: OnBadValue) {
    run.expert_action = None;
    run.samples = None;
    run.drawn = None;
    run.end = Some(
        if on_bad_value == OnBadValue::DropFrame && is_bad_value(&e) {
            End::Dropped
        } else {
            End::Failed(e)
        },
    );
}

fn at(round: usize, step: usize, what: &str) -> String {
    format!("{what} at round {round}, step {step}")
}

/// The sequential frame's first part: the observation's checks and the expert.
fn expert_phase<E: Environment, X: Expert<E>>(
    expert: &mut X,
    env: &E,
    run: &Run,
    round: usize,
    action_dim: usize,
) -> Result<Vec<f32>> {
    let step = run.records.len();
    let observation = &run.observation;
    check_len(
        || at(round, step, "observation features"),
        run.feature_dim,
        observation.features.len(),
    )?;
    check_finite(
        || at(round, step, "observation features"),
        &observation.features,
    )?;
    let expert_action = expert.act(env)?;
    check_len(
        || at(round, step, "expert action"),
        action_dim,
        expert_action.len(),
    )?;
    check_finite(|| at(round, step, "expert action"), &expert_action)?;
    Ok(expert_action)
}

/// The sequential frame's rest, on this step's samples: score, act, decide, step.
#[allow(clippy::too_many_arguments)]
fn decide_phase<E: Environment, X: Expert<E>>(
    env: &mut E,
    expert: &mut X,
    policy: &mut (dyn Policy + Send),
    gate: &mut (dyn AggregationPolicy + Send),
    scorer: Option<&(dyn UncertaintyScore + Sync)>,
    run: &mut Run,
    round: usize,
    action_dim: usize,
) -> Result<Record> {
    let step = run.records.len();
    let expert_action = run.expert_action.take().ok_or_else(|| {
        Error::Inconsistent("batched collection: a lane lost its expert action".into())
    })?;
    let mut score = None;
    let mut samples = None;
    let mut drawn_action = None;
    if gate.uses_uncertainty() {
        if let (Some(scorer), Some(set)) = (scorer, run.samples.take()) {
            let s = set?;
            let u = scorer.score(&s, run.previous_samples.as_ref())?;
            if !u.is_finite() {
                return Err(Error::NonFinite {
                    what: at(round, step, "uncertainty score"),
                    index: 0,
                    value: u,
                });
            }
            drawn_action = run.drawn.take();
            score = Some(u);
            samples = Some(s);
        }
    }
    let previous = run.previous;
    let (decision, outcome) = act_decide_step(
        env,
        policy,
        gate,
        &mut run.observation,
        &mut run.previous_samples,
        expert_action,
        Drawn {
            samples,
            score,
            action: drawn_action,
        },
        (round, step, previous, action_dim),
        &mut run.rng,
    )?;
    // The sequential loop tells the expert after the frame, before the next.
    let controller = decision.controller;
    if previous != Some(controller) {
        expert.on_control_change(controller == Controller::Expert);
    }
    run.previous = Some(controller);
    Ok(Record {
        controller,
        perturbed: outcome.perturbed,
        labelled: outcome.labelled,
        events: outcome.events,
        end: outcome.end,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aggregation::{BetaSchedule, Dagger};
    use crate::policy::ZeroPolicy;
    use crate::tasks::{PointLane, PointLaneConfig, PointLaneExpert};

    fn run(index: usize, frames: usize, labels: usize, end: Option<End>) -> Run {
        // `before` reads the labels from `labels`, the frames from `records`.
        let record = |_| Record {
            controller: Controller::Expert,
            perturbed: false,
            labelled: None,
            events: Vec::new(),
            end: None,
        };
        Run {
            index,
            seed: 0,
            rng: rng_from_seed(0),
            observation: Observation::default(),
            feature_dim: 0,
            previous: None,
            previous_samples: None,
            records: (0..frames).map(record).collect(),
            labels,
            end,
            held: false,
            expert_action: None,
            samples: None,
            drawn: None,
        }
    }

    fn round(budget: &Budget, ended: Ended) -> RoundLoop<'_> {
        RoundLoop {
            round: 0,
            seed: 0,
            budget,
            uses_uncertainty: false,
            on_bad_value: OnBadValue::Fail,
            speculation: Speculation::Estimated,
            ended,
            stats: RoundStats {
                frames: 100,
                labels: 40,
                episodes: 1,
                ..RoundStats::default()
            },
            next_id: 0,
            next_to_start: 4,
            finished: std::collections::BTreeMap::new(),
            frames_run: 0,
        }
    }

    fn ended(episodes: &[(usize, usize)]) -> Ended {
        let mut ended = Ended::default();
        for &(frames, labels) in episodes {
            ended.add(frames, labels);
        }
        ended
    }

    #[test]
    fn the_estimate_is_the_exact_bound_when_no_lane_runs() {
        let budget = Budget::labels(1_000, 10_000);
        let mut env = PointLane::new(PointLaneConfig::default()).unwrap();
        let mut expert = PointLaneExpert::default();
        let policy: Box<dyn Policy + Send> = Box::new(ZeroPolicy(1));
        let gate: BoxedGate = Box::new(Dagger::new(BetaSchedule::Constant(1.0)).unwrap());
        // (ended episodes, what a running earlier episode with 10 frames
        // and 3 labels adds to the estimate)
        let cases = [
            // Every ended episode 100 frames, 30 labels: no spread.
            (vec![(100, 30); 3], (100, 30)),
            // 80, 100, 120 frames (σ = 20): margin 20 · √(1 + 1/3) = 23.09.
            (vec![(80, 30), (100, 30), (120, 30)], (100 + 24, 30)),
            // Before two episodes ended: the whole budget.
            (vec![(100, 30)], (100 + 10_000, 30 + 1_000)),
            (vec![], (10 + 10_000, 3 + 1_000)),
        ];
        for (episodes, (adds_frames, adds_labels)) in cases {
            let mut r = round(&budget, ended(&episodes));
            // Episodes 1 and 3 finished, waiting for episode 2's lane.
            r.finished.insert(1, run(1, 7, 2, Some(End::Done)));
            r.finished.insert(3, run(3, 4, 0, Some(End::Dropped)));
            let mut idle: Vec<Lane<'_, PointLane, PointLaneExpert>> = Vec::new();
            // No lane runs: the estimate is the bound, and exact (episode 3
            // counts its dropped frame).
            assert_eq!(r.before(&idle, 4, true), (100 + 7 + 5, 40 + 2));
            assert_eq!(r.before(&idle, 4, false), (100 + 7 + 5, 40 + 2));
            // Episode 2 runs with 10 frames and 3 labels so far.
            idle.push(Lane {
                env: &mut env,
                expert: &mut expert,
                policy: policy.fork().unwrap(),
                gate: gate.fork().unwrap(),
                run: Some(run(2, 10, 3, None)),
            });
            let lanes = idle;
            let bound = (100 + 7 + 5 + 10, 40 + 2 + 3);
            assert_eq!(r.before(&lanes, 4, false), bound);
            let estimate = r.before(&lanes, 4, true);
            assert_eq!(
                estimate,
                (100 + 7 + 5 + adds_frames, 40 + 2 + adds_labels),
                "{episodes:?}"
            );
            assert_eq!(r.may_start(&lanes), episodes.len() >= 2);
            // Episode 2 itself sees only what precedes it.
            assert_eq!(r.before(&lanes, 2, true), (100 + 7, 40 + 2));
        }
    }
}
