//! The label-efficiency comparison: every algorithm from the same small
//! starter set at increasing label budgets, on paired seeds, with intervals,
//! curve areas, paired differences against UAIL and a verdict per claim of
//! the paper.
//!
//! Per seed, the simulated expert's passive demonstrations are split into a
//! small *starter set* and a *pool*. Every entrant starts from the starter
//! model. A gate collects `budgets[0]` new labels with it, the model is
//! retrained on starter + labels and evaluated; then it collects up to
//! `budgets[1]` with the new model, and so on (one aggregation round per
//! budget). Behaviour cloning instead adds the first `budget` frames of the
//! shuffled pool. All entrants of a seed share the starter set, the
//! collection seeds of every round, the training seed and the evaluation
//! routes, weathers and traffic, so their results are paired.

mod claims;
mod figure;
mod gates;
mod markdown;
mod summary;

pub use claims::{claims, Claim};
pub use gates::{
    CustomGate, GateFactory, GateKind, GateSetup, GateSpec, BUILT_IN, PASSIVE, REFERENCE,
};
pub use summary::{summarise, CurveSummary, EfficiencySummary, PointSummary, PooledAuc};

pub(crate) use figure::efficiency_figure;
pub(crate) use markdown::markdown;
pub use markdown::verdict_lines;

use std::sync::{Arc, Mutex};

use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use super::protocol::{
    append_renumbered, split_starter, train_ensemble, truncate_frames, with_frames, Context,
};
use super::{jobs, study, Progress, ReproduceConfig};
use crate::aggregation::{score_read_by, RoundStats, ScoreKind};
use crate::drive::benchmark::{run_suite_with, Suite, SuiteConfig};
use crate::drive::{Difficulty, DriveConfig, Town, WeatherSet};
use crate::eval::{Agent, PolicyAgent};
use crate::policy::network::NetworkPolicy;
use crate::report::Bootstrap;
use crate::rng::{derive_seed, rng_from_seed};
use crate::{Error, Result};

/// Sizes and settings of the label-efficiency comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EfficiencyConfig {
    /// Paired seeds (at least 5 for the full run).
    pub seeds: Vec<u64>,
    /// The simulator's difficulty preset, fixed for every entrant. `None`:
    /// the reproduction's (`ReproduceConfig::difficulty`, `paper` by default).
    #[serde(default)]
    pub difficulty: Option<Difficulty>,
    /// Passive frames collected per seed (starter set + pool; the pool must
    /// hold at least the largest budget for behaviour cloning).
    pub passive_frames: usize,
    /// Frames of the small starter set.
    pub starter_frames: usize,
    /// Label budgets, strictly increasing (new expert labels beyond the starter set).
    pub budgets: Vec<usize>,
    /// Evaluation episodes per model and town.
    pub eval_episodes: usize,
    /// Built-in entrants by name (see [`BUILT_IN`]).
    pub algorithms: Vec<String>,
    /// A user's own gates: one entry each joins the comparison.
    #[serde(default)]
    pub extra_gates: Vec<GateSpec>,
    /// Seeds (the first ones) whose starter model drives town2 for Fig. 3's
    /// pooled AUCs with intervals.
    pub fig3_seeds: usize,
    /// Town2 episodes per Fig. 3 seed.
    pub fig3_episodes: usize,
    /// Resampling for every interval.
    pub bootstrap: Bootstrap,
}

impl EfficiencyConfig {
    fn with(
        seeds: Vec<u64>,
        passive: usize,
        starter: usize,
        budgets: Vec<usize>,
        eval: usize,
    ) -> Self {
        EfficiencyConfig {
            seeds,
            difficulty: None,
            passive_frames: passive,
            starter_frames: starter,
            budgets,
            eval_episodes: eval,
            algorithms: BUILT_IN.iter().map(|s| s.to_string()).collect(),
            extra_gates: Vec::new(),
            fig3_seeds: 3,
            fig3_episodes: eval,
            bootstrap: Bootstrap::default(),
        }
    }

    /// The quick run's comparison.
    pub fn quick() -> Self {
        Self::with(vec![0, 1, 2], 5_000, 2_000, vec![500, 2_000], 20)
    }

    /// The comparison of the camera quick run
    /// ([`ReproduceConfig::quick_camera`](super::ReproduceConfig::quick_camera)):
    /// 2 seeds, budgets 200 and 600, 3 episodes.
    pub fn quick_camera() -> Self {
        let mut config = Self::with(vec![0, 1], 2_000, 600, vec![200, 600], 3);
        config.fig3_seeds = 2;
        config
    }

    /// The comparison of the full camera run
    /// ([`ReproduceConfig::full_camera`](super::ReproduceConfig::full_camera)):
    /// 3 seeds, budgets 200, 600 and 1,500, 5 episodes.
    pub fn full_camera() -> Self {
        Self::with(vec![0, 1, 2], 3_000, 600, vec![200, 600, 1_500], 5)
    }

    /// The full run's comparison: 5 seeds, budgets 250 … 8,000, 100 episodes.
    pub fn full() -> Self {
        Self::with(
            vec![0, 1, 2, 3, 4],
            11_000,
            2_000,
            vec![250, 500, 1_000, 2_000, 4_000, 8_000],
            100,
        )
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if self.seeds.is_empty() {
            return Err(Error::invalid(
                "efficiency.seeds",
                "[]",
                "needs at least one seed",
            ));
        }
        let mut sorted = self.seeds.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != self.seeds.len() {
            return Err(Error::invalid(
                "efficiency.seeds",
                format!("{:?}", self.seeds),
                "seeds must not repeat (paired seeds are distinct repetitions)",
            ));
        }
        crate::error::check_positive("efficiency.starter_frames", self.starter_frames)?;
        crate::error::check_positive("efficiency.eval_episodes", self.eval_episodes)?;
        crate::error::check_positive("efficiency.fig3_episodes", self.fig3_episodes)?;
        if self.budgets.is_empty()
            || self.budgets[0] == 0
            || self.budgets.windows(2).any(|w| w[1] <= w[0])
        {
            return Err(Error::invalid(
                "efficiency.budgets",
                format!("{:?}", self.budgets),
                "label budgets must be positive and strictly increasing",
            ));
        }
        let largest = self.budgets[self.budgets.len() - 1];
        if self.passive_frames < self.starter_frames + largest {
            return Err(Error::invalid(
                "efficiency.passive_frames",
                self.passive_frames,
                "must hold the starter set plus the largest budget (behaviour cloning draws that many passive frames)",
            ));
        }
        if self.fig3_seeds > self.seeds.len() {
            return Err(Error::invalid(
                "efficiency.fig3_seeds",
                self.fig3_seeds,
                "cannot exceed the number of seeds",
            ));
        }
        self.bootstrap.validate()?;
        gates::entrants(&self.algorithms, &self.extra_gates, &[]).map(|_| ())
    }

    /// Steps [`run`] reports progress in: one per seed (data and starter
    /// model), one per entrant and budget, one per Fig. 3 seed.
    pub fn steps(&self, custom: usize) -> usize {
        let entrants = self.algorithms.len() + self.extra_gates.len() + custom;
        self.seeds.len() * (1 + entrants * self.budgets.len()) + self.fig3_seeds
    }
}

/// Evaluation episodes of one model in one town, in route order (the same
/// routes, weathers and traffic for every entrant of a seed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TownEpisodes {
    /// Whether each episode reached its goal.
    pub success: Vec<bool>,
    /// Km driven in each episode.
    pub km: Vec<f64>,
    /// Infractions in each episode.
    pub infractions: Vec<usize>,
}

impl TownEpisodes {
    /// Share of episodes that succeeded.
    pub fn success_rate(&self) -> f64 {
        self.success.iter().filter(|&&s| s).count() as f64 / self.success.len().max(1) as f64
    }
}

/// The expert's effort over a collection so far (cumulative over rounds).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Effort {
    /// Labels recorded.
    pub labels: usize,
    /// Frames visited.
    pub frames: usize,
    /// Frames the expert drove.
    pub expert_frames: usize,
    /// Control switches between expert and agent.
    pub switches: usize,
    /// Infractions during collection.
    pub infractions: usize,
    /// Collection episodes.
    pub episodes: usize,
    /// Collection episodes with an infraction.
    pub episodes_with_infraction: usize,
}

impl Effort {
    fn add(&mut self, stats: &RoundStats) {
        self.labels += stats.labels;
        self.frames += stats.frames;
        self.expert_frames += stats.expert_frames;
        self.switches += stats.switches;
        self.infractions += stats.infractions;
        self.episodes += stats.episodes;
        self.episodes_with_infraction += stats.episodes_with_infraction;
    }
}

/// One entrant at one budget under one seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BudgetResult {
    /// The label budget.
    pub budget: usize,
    /// Frames in the training set (starter set + new labels).
    pub frames: usize,
    /// Collection effort so far (zero for behaviour cloning, whose labels
    /// are passive demonstrations).
    pub effort: Effort,
    /// Evaluation in town1.
    pub town1: TownEpisodes,
    /// Evaluation in the held-out town2.
    pub town2: TownEpisodes,
}

/// One entrant's curve under one seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeedCurve {
    /// The entrant.
    pub algorithm: String,
    /// One point per budget.
    pub points: Vec<BudgetResult>,
}

/// Everything one seed measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EfficiencySeed {
    /// The seed.
    pub seed: u64,
    /// Starter-set frames.
    pub starter_frames: usize,
    /// The starter model in town1.
    pub starter_town1: TownEpisodes,
    /// The starter model in town2.
    pub starter_town2: TownEpisodes,
    /// Every entrant's curve.
    pub curves: Vec<SeedCurve>,
}

/// Per-frame signals of one Fig. 3 episode (5-step labels are derived later).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignalEpisode {
    /// `SD_steer` per frame.
    pub sd_steer: Vec<f64>,
    /// `SD_throttle` per frame.
    pub sd_throttle: Vec<f64>,
    /// Total `U` per frame.
    pub total_u: Vec<f64>,
    /// Frames at which an infraction happened.
    pub infraction_steps: Vec<usize>,
}

/// The comparison's raw measurements and their summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EfficiencyResults {
    /// Per seed, everything measured.
    pub seeds: Vec<EfficiencySeed>,
    /// Fig. 3 episodes of the first `fig3_seeds` starter models, per seed,
    /// frame by frame (kept out of `results.json`: megabytes of signals;
    /// their AUCs are in the summary).
    #[serde(skip, default)]
    pub fig3_episodes: Vec<Vec<SignalEpisode>>,
    /// Intervals, areas, paired differences.
    pub summary: EfficiencySummary,
    /// The verdict per claim of the paper.
    pub claims: Vec<Claim>,
}

/// Runs the comparison (the paper's protocol settings — training, UAIL's
/// window and target rate, observations — come from `config`).
pub fn run(
    config: &ReproduceConfig,
    efficiency: &EfficiencyConfig,
    custom: &[CustomGate],
    progress: Progress<'_>,
    step: &(dyn Fn(usize, usize) + Sync),
) -> Result<EfficiencyResults> {
    efficiency.validate()?;
    let entrants = gates::entrants(&efficiency.algorithms, &efficiency.extra_gates, custom)?;
    let towns = (Town::named_or_file("town1")?, Town::named_or_file("town2")?);
    let difficulty = efficiency.difficulty.unwrap_or(config.difficulty);
    let base = DriveConfig {
        observation: config.observation,
        difficulty,
        ..DriveConfig::default()
    };
    let inner = ReproduceConfig {
        passive_frames: efficiency.passive_frames,
        difficulty,
        ..config.clone()
    };
    let ctx = Context {
        config: &inner,
        towns: &towns,
        base: &base,
        progress,
    };
    let total = efficiency.steps(custom.len());
    let done = Mutex::new(0);
    let tick = |what: String| {
        progress(&what);
        let mut done = match done.lock() {
            Ok(guard) => guard,
            Err(poisoned) => poisoned.into_inner(),
        };
        step(*done, total);
        *done += 1;
    };
    // Seeds share nothing, and within a seed every entrant's curve starts
    // from the seed's starter model with its own copies and the seed's
    // collection seeds: both run as independent jobs (same results on any
    // number of threads).
    let seed_jobs: Vec<(usize, u64)> = efficiency.seeds.iter().copied().enumerate().collect();
    let per_seed = jobs::par_map(seed_jobs, |(index, seed)| {
        let root = derive_seed(seed, 0xEFF1_C1E7);
        tick(format!(
            "efficiency, seed {seed}: passive data and starter model"
        ));
        let (passive, _) = ctx.passive(root)?;
        let fraction = (efficiency.starter_frames as f64 / passive.len() as f64).min(0.999);
        let (starter, pool) = split_starter(&passive, fraction, derive_seed(root, 1))?;
        let largest = efficiency.budgets[efficiency.budgets.len() - 1];
        if pool.len() < largest {
            return Err(Error::Inconsistent(format!(
                "efficiency: the passive pool holds {} frames after the starter set, fewer than the largest budget {largest}; raise efficiency.passive_frames",
                pool.len()
            )));
        }
        let held_out = truncate_frames(&pool, 1_000);
        let initial = ctx.train(&starter, root)?;
        let eval = |model: &NetworkPolicy| -> Result<(TownEpisodes, TownEpisodes)> {
            Ok((
                evaluate(
                    model,
                    &towns.0,
                    efficiency.eval_episodes,
                    config,
                    derive_seed(root, 5),
                )?,
                evaluate(
                    model,
                    &towns.1,
                    efficiency.eval_episodes,
                    config,
                    derive_seed(root, 6),
                )?,
            ))
        };
        let (starter_town1, starter_town2) = eval(&initial)?;
        let mut shuffled = pool.episodes().to_vec();
        shuffled.shuffle(&mut rng_from_seed(derive_seed(root, 2)));
        let mut offline = starter.clone();
        append_renumbered(&mut offline, held_out.episodes().iter().cloned())?;
        let setup = gates::GateSetup {
            held_out: &held_out,
            config,
            offline: &offline,
        };
        // Every entrant's first round starts from the starter set, so the
        // ensemble-based gates would all train the same first ensemble (same
        // data, same seed): it is trained once, here.
        let mut reads_variance = false;
        for entrant in entrants.iter() {
            reads_variance |= entrant
                .gate(&setup)?
                .is_some_and(|gate| matches!(score_read_by(&*gate), ScoreKind::Variance));
        }
        let first_ensemble = if reads_variance {
            Some(train_ensemble(config, &starter, derive_seed(root, 0xE0))?)
        } else {
            None
        };
        let curve_jobs: Vec<(&gates::Entrant<'_>, NetworkPolicy)> = entrants
            .iter()
            .map(|entrant| (entrant, initial.clone()))
            .collect();
        let curves_job = || {
            jobs::par_map(curve_jobs, |(entrant, mut model)| {
                let mut dataset = starter.clone();
                let mut effort = Effort::default();
                let mut points = Vec::with_capacity(efficiency.budgets.len());
                let mut previous = 0;
                for (round, &budget) in efficiency.budgets.iter().enumerate() {
                    tick(format!(
                        "efficiency, seed {seed}: {} at {budget} labels",
                        entrant.name()
                    ));
                    match entrant.gate(&setup)? {
                        None => dataset = with_frames(&starter, &shuffled, budget)?,
                        Some(mut gate) => {
                            // The ensemble-based gates read a deep ensemble
                            // trained, like the policy, on this round's data.
                            let ensemble = match score_read_by(&*gate) {
                                ScoreKind::Variance if round == 0 => first_ensemble.clone(),
                                ScoreKind::Variance => Some(train_ensemble(
                                    config,
                                    &dataset,
                                    derive_seed(root, 0xE0 + round as u64),
                                )?),
                                ScoreKind::Paper | ScoreKind::None => None,
                            };
                            let (collected, stats) = ctx.collect(
                                &mut *gate,
                                &model,
                                ensemble.as_ref(),
                                &dataset,
                                budget - previous,
                                round + 1,
                                derive_seed(root, 0xC0 + round as u64),
                            )?;
                            effort.add(&stats);
                            append_renumbered(&mut dataset, collected.episodes().iter().cloned())?;
                        }
                    }
                    previous = budget;
                    model = ctx.train(&dataset, root)?;
                    let (town1, town2) = eval(&model)?;
                    points.push(BudgetResult {
                        budget,
                        frames: dataset.len(),
                        effort: effort.clone(),
                        town1,
                        town2,
                    });
                }
                Ok(SeedCurve {
                    algorithm: entrant.name().to_string(),
                    points,
                })
            })
        };
        let fig3_job = {
            let (model, town2, base, tick) = (initial.clone(), &towns.1, &base, &tick);
            move || -> Result<Option<Vec<SignalEpisode>>> {
                if index >= efficiency.fig3_seeds {
                    return Ok(None);
                }
                tick(format!("efficiency, seed {seed}: Fig. 3 signals in town2"));
                let episodes = study::drive_with_signals(
                    &model,
                    town2,
                    base,
                    15,
                    efficiency.fig3_episodes,
                    derive_seed(root, 0xF163),
                )?;
                Ok(Some(episodes.iter().map(|e| signal_episode(e)).collect()))
            }
        };
        let (curves, fig3) = jobs::join(curves_job, fig3_job)?;
        Ok((
            EfficiencySeed {
                seed,
                starter_frames: starter.len(),
                starter_town1,
                starter_town2,
                curves,
            },
            fig3,
        ))
    })?;
    let mut seeds = Vec::with_capacity(per_seed.len());
    let mut fig3 = Vec::new();
    for (results, signals) in per_seed {
        seeds.push(results);
        fig3.extend(signals);
    }
    step(total, total);
    let summary = summarise(&seeds, &fig3, &efficiency.budgets, &efficiency.bootstrap)?;
    Ok(EfficiencyResults {
        seeds,
        fig3_episodes: fig3,
        summary,
        claims: Vec::new(),
    })
}

fn signal_episode(frames: &[study::FrameSignals]) -> SignalEpisode {
    SignalEpisode {
        sd_steer: frames.iter().map(|f| f.sd_steer).collect(),
        sd_throttle: frames.iter().map(|f| f.sd_throttle).collect(),
        total_u: frames.iter().map(|f| f.total_u).collect(),
        infraction_steps: frames
            .iter()
            .enumerate()
            .filter(|(_, f)| f.infraction)
            .map(|(i, _)| i)
            .collect(),
    }
}

/// The model drives `episodes` cases of the `intersections` suite; one
/// record per episode.
fn evaluate(
    model: &NetworkPolicy,
    town: &Arc<Town>,
    episodes: usize,
    config: &ReproduceConfig,
    seed: u64,
) -> Result<TownEpisodes> {
    let shared = Mutex::new(model.clone());
    let report = run_suite_with(
        &SuiteConfig {
            town: town.name.clone(),
            suite: Suite::Intersections,
            episodes,
            weathers: WeatherSet::All,
            npcs: None,
            observation: config.observation,
            seed,
            parallel: true,
            ..SuiteConfig::default()
        },
        "model",
        || -> Box<dyn Agent<crate::drive::DriveEnv> + Send> {
            let policy = match shared.lock() {
                Ok(guard) => guard.clone(),
                Err(poisoned) => poisoned.into_inner().clone(),
            };
            Box::new(PolicyAgent(policy))
        },
    )?;
    let e = &report.report.episodes;
    Ok(TownEpisodes {
        success: e.iter().map(|e| e.success).collect(),
        km: e.iter().map(|e| e.distance_m / 1000.0).collect(),
        infractions: e.iter().map(|e| e.infractions.values().sum()).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_hostile_settings_are_named() {
        EfficiencyConfig::quick().validate().unwrap();
        EfficiencyConfig::full().validate().unwrap();
        assert!(EfficiencyConfig::full().seeds.len() >= 5);
        let bad = |edit: &dyn Fn(&mut EfficiencyConfig), needle: &str| {
            let mut c = EfficiencyConfig::quick();
            edit(&mut c);
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(needle), "{e}");
        };
        bad(&|c| c.budgets = vec![500, 250], "budgets");
        bad(&|c| c.budgets = vec![], "budgets");
        bad(&|c| c.seeds = vec![1, 1], "seeds");
        bad(&|c| c.passive_frames = 100, "passive_frames");
        bad(
            &|c| c.algorithms.push("Nope".into()),
            "unknown algorithm `Nope`",
        );
        bad(&|c| c.algorithms.push("UAIL".into()), "named `UAIL`");
        bad(&|c| c.fig3_seeds = 9, "fig3_seeds");
        bad(&|c| c.bootstrap.resamples = 5, "resamples");
    }

    #[test]
    fn difficulty_names_the_presets_and_refuses_others() {
        let mut json = serde_json::to_value(EfficiencyConfig::quick()).unwrap();
        json["difficulty"] = "hard".into();
        let c: EfficiencyConfig = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(c.difficulty, Some(Difficulty::Hard));
        c.validate().unwrap();
        json["difficulty"] = "medium".into();
        let e = serde_json::from_value::<EfficiencyConfig>(json)
            .unwrap_err()
            .to_string();
        assert!(e.contains("medium"), "{e}");
    }

    #[test]
    fn a_users_gate_is_one_config_entry() {
        let mut c = EfficiencyConfig::quick();
        let json = serde_json::to_value(&c).unwrap();
        let mut json = json.as_object().unwrap().clone();
        json.insert(
            "extra_gates".into(),
            serde_json::json!([
                { "name": "UAIL, T = 10", "gate": { "uail": { "window": 10, "target_rate": 0.3 } } },
                { "name": "Cautious SafeDAgger", "gate": { "safe_dagger": {} } }
            ]),
        );
        let parsed: EfficiencyConfig = serde_json::from_value(json.clone().into()).unwrap();
        assert_eq!(parsed.extra_gates.len(), 2);
        parsed.validate().unwrap();
        assert_eq!(parsed.steps(0), c.steps(2));
        // Misspelt settings are refused, not ignored.
        json.insert(
            "extra_gates".into(),
            serde_json::json!([{ "name": "x", "gate": { "uail": { "windw": 10, "target_rate": 0.3 } } }]),
        );
        assert!(serde_json::from_value::<EfficiencyConfig>(json.into()).is_err());
        c.extra_gates.push(GateSpec {
            name: "UAIL".into(),
            gate: GateKind::StochasticMix { agent_share: 0.5 },
        });
        assert!(c.validate().is_err());
    }
}
