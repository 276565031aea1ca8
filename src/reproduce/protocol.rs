//! The protocol itself: data, selections, collections, training, evaluation.

use std::sync::{Arc, Mutex};

use rand::seq::SliceRandom;

use super::jobs;
use super::map_trace::MapTrace;
use super::stages::{FirstState, Stages};
use super::study::{self, SAMPLES};
use super::world::{CycleExpert, WeatherCycle};
use super::{
    CollectionEffort, Curve, CurvePoint, DatasetResult, Driving, ReproduceConfig, Results,
    RocResult, SeedResults, Table2Row,
};
use crate::aggregation::{
    find_gate, score_read_by, AggregationPolicy, BehaviorCloning, Budget, Collector, GateOptions,
    HeldOut, RoundContext, RoundStats, ScoreKind,
};
use crate::dataset::{Dataset, Episode};
use crate::drive::benchmark::{run_suite_with, Suite, SuiteConfig};
use crate::drive::{DriveConfig, ExpertConfig, Style, Town, Weather, WeatherSet};
use crate::eval::{Agent, PolicyAgent};
use crate::policy::network::{NetworkLearner, NetworkPolicy};
use crate::policy::Learner;
use crate::report::MeanStd;
use crate::rng::{derive_seed, rng_from_seed};
use crate::uncertainty::{
    DeepEnsemble, DeepEnsembleMembers, McDropout, PaperScore, SampleVariance, Samples,
    UncertaintyEstimator, UncertaintyScore,
};
use crate::{Error, Result};

/// Receives a line of progress for each stage (the CLI shows it on a spinner).
pub type Progress<'a> = &'a (dyn Fn(&str) + Sync);

/// NPC cars in the training town (CARLA's benchmark used 20 in Town1).
const NPCS_TOWN1: usize = 20;
/// Frame cap of a collection, as a multiple of its label budget.
const FRAME_CAP: usize = 6;
/// Members of the deep ensemble that EnsembleDAgger, ThriftyDAgger and
/// HG-DAgger read (ThriftyDAgger's reference code: `num_nets=5`).
pub(crate) const ENSEMBLE_MEMBERS: usize = 5;

/// The drivers behind the passive dataset (the paper's came from several people).
const STYLES: [Style; 3] = [Style::Cautious, Style::Normal, Style::Sporty];

/// What [`run`](crate::reproduce::run) returns: the results, plus the ROC
/// study's per-frame signals (not part of `results.json`; the map view's
/// share of them is, as [`Results::map`]).
#[derive(Debug, Clone)]
pub struct Run {
    /// Everything measured.
    pub results: Results,
    /// The starter model's town2 episodes of the ROC study, frame by frame.
    pub town2_episodes: Vec<Vec<study::FrameSignals>>,
}

/// The protocol's two towns: town1 (training) and town2 (unseen).
pub(super) type Towns = (Arc<Town>, Arc<Town>);

/// The checked config's two towns and the driving config every stage
/// starts from.
fn setup(config: &ReproduceConfig) -> Result<(Towns, DriveConfig)> {
    config.validate()?;
    let towns = (Town::named_or_file("town1")?, Town::named_or_file("town2")?);
    let base = DriveConfig {
        observation: config.observation,
        difficulty: config.difficulty,
        ..DriveConfig::default()
    };
    Ok((towns, base))
}

/// Runs the whole protocol, saving each finished stage in `stages` and
/// reusing the stages already there (a rerun continues where a killed run
/// stopped, with the same results).
pub fn run_resumable(
    config: &ReproduceConfig,
    progress: Progress<'_>,
    stages: &Stages,
) -> Result<Run> {
    let (towns, base) = setup(config)?;
    let ctx = Context {
        config,
        towns: &towns,
        base: &base,
        progress,
    };
    // Seeds share nothing: they run as jobs at once, each saving its stage
    // when it ends (a rerun reuses the saved ones, in any order).
    let saved_first: Option<FirstSeed> = stages.load_first()?;
    let needs_first = saved_first.is_none();
    let seed_jobs: Vec<(usize, u64)> = config.seeds.iter().copied().enumerate().collect();
    let per_seed = jobs::par_map(seed_jobs, |(i, seed)| {
        let name = format!("seed-{seed}");
        let needs_state = i == 0 && needs_first;
        if let Some(results) = stages.load::<SeedResults>(&name)? {
            if !needs_state {
                progress(&format!("seed {seed}: saved stage reused"));
                return Ok((results, None));
            }
        }
        let (results, state) = ctx.run_seed(seed)?;
        stages.save(&name, &results)?;
        if needs_state {
            stages.save_first(&state)?;
            return Ok((results, Some(state)));
        }
        Ok((results, None))
    })?;
    let mut seeds = Vec::with_capacity(per_seed.len());
    let mut first = saved_first;
    for (results, state) in per_seed {
        seeds.push(results);
        if state.is_some() {
            first = state;
        }
    }
    let first = first.ok_or(Error::EmptyDataset {
        what: "reproduce: seeds",
    })?;

    // Table I, Fig. 3's episodes and the learning curves read the first
    // seed's state and nothing of one another: they run as jobs at once,
    // each on its own copy of that state.
    let (for_table1, for_roc) = (first.clone(), first.clone());
    let (towns, base, ctx) = (&towns, &base, &ctx);
    let table1_job = move || -> Result<study::Table1> {
        match stages.load("table1")? {
            Some(table1) => Ok(table1),
            None => {
                progress("Table I: uncertainty by scenario and command");
                let table1 = study::table1(
                    &for_table1.initial,
                    (&towns.0, &towns.1),
                    base,
                    config.table1_frames,
                    derive_seed(for_table1.seed, 0x7AB1E),
                )?;
                stages.save("table1", &table1)?;
                Ok(table1)
            }
        }
    };
    let roc_job = move || -> Result<(Vec<RocResult>, Vec<Vec<study::FrameSignals>>)> {
        match stages.load("roc")? {
            Some(saved) => Ok(saved),
            None => {
                progress("Fig. 3: the starter model drives town2 for the ROC curves");
                let saved = ctx.roc(&for_roc)?;
                stages.save("roc", &saved)?;
                Ok(saved)
            }
        }
    };
    let curves_job = move || -> Result<Vec<Curve>> {
        match stages.load("curves")? {
            Some(curves) => Ok(curves),
            None => {
                progress("learning curves over aggregation rounds");
                let curves = ctx.curves(&first)?;
                stages.save("curves", &curves)?;
                Ok(curves)
            }
        }
    };
    let (table1, ((roc, roc_episodes), curves)) =
        jobs::join(table1_job, || jobs::join(roc_job, curves_job))?;

    let (table2, table2_extra) = summarise(&seeds);
    Ok(Run {
        results: Results {
            config: config.clone(),
            seeds,
            table2,
            table2_extra,
            table1,
            roc,
            curves,
            efficiency: None,
            map: Some(MapTrace::from_episodes(&roc_episodes)),
        },
        town2_episodes: roc_episodes,
    })
}

/// What [`starter_check`] measured: the difficulty acceptance figure.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StarterCheck {
    /// The difficulty preset.
    pub difficulty: crate::drive::Difficulty,
    /// The seed (as a Table II seed of the reproduction).
    pub seed: u64,
    /// Passive frames kept and the starter set's frames.
    pub passive_frames: usize,
    /// Frames of the starter set.
    pub starter_frames: usize,
    /// Episodes on town2's `intersections` suite per driver.
    pub episodes: usize,
    /// Behaviour cloning on the starter set, on town2's `intersections`.
    pub bc: Driving,
    /// The expert (normal style) on the same routes.
    pub expert: Driving,
}

/// Builds the reproduction's passive data and starter set for `seed`
/// exactly as [`run`](super::run) does, trains behaviour cloning on the
/// starter set and drives town2's `intersections` suite with it and with
/// the expert: the difficulty criterion of docs/DRIVE.md.
pub fn starter_check(
    config: &ReproduceConfig,
    seed: u64,
    progress: Progress<'_>,
) -> Result<StarterCheck> {
    let (towns, base) = setup(config)?;
    let ctx = Context {
        config,
        towns: &towns,
        base: &base,
        progress,
    };
    ctx.say(seed, "passive demonstrations from three driving styles");
    let (passive, _) = ctx.passive(seed)?;
    let (starter, _) = split_starter(&passive, config.starter_fraction, derive_seed(seed, 1))?;
    ctx.say(
        seed,
        &format!("training the starter model on {} frames", starter.len()),
    );
    let model = ctx.train(&starter, seed)?;
    ctx.say(seed, "the starter model drives town2");
    let bc = ctx.evaluate(&model, &towns.1, derive_seed(seed, 6))?;
    ctx.say(seed, "the expert drives town2");
    let report = crate::drive::benchmark::run_suite(&SuiteConfig {
        town: towns.1.name.clone(),
        suite: Suite::Intersections,
        episodes: config.eval_episodes,
        weathers: WeatherSet::All,
        observation: config.observation,
        difficulty: config.difficulty,
        seed: derive_seed(seed, 6),
        ..SuiteConfig::default()
    })?;
    let s = &report.report.summary;
    Ok(StarterCheck {
        difficulty: config.difficulty,
        seed,
        passive_frames: passive.len(),
        starter_frames: starter.len(),
        episodes: config.eval_episodes,
        bc,
        expert: Driving {
            success_rate: s.success_rate,
            km: s.distance_km,
            infractions: s.total_infractions,
            km_per_infraction: s.km_per_infraction.km,
            km_per_infraction_lower_bound: s.km_per_infraction.lower_bound,
        },
    })
}

/// What the studies reuse from the first seed.
type FirstSeed = FirstState;

pub(super) struct Context<'a> {
    pub(super) config: &'a ReproduceConfig,
    pub(super) towns: &'a Towns,
    pub(super) base: &'a DriveConfig,
    pub(super) progress: Progress<'a>,
}

/// The gates of Table II's bottom half, then the extra table's.
const PAPER_GATES: [&str; 3] = ["Stochastic mix", "Random noise", "UAIL"];
const EXTRA_GATES: [&str; 5] = [
    "SafeDAgger",
    "HG-DAgger",
    "EnsembleDAgger",
    "LazyDAgger",
    "ThriftyDAgger",
];
const TOP_ROWS: [&str; 4] = ["Passive (full)", "Baseline", "Starter set", "Active filter"];

impl Context<'_> {
    fn say(&self, seed: u64, what: &str) {
        (self.progress)(&format!("seed {seed}: {what}"));
    }

    fn town1_world(&self, npcs: usize) -> Result<WeatherCycle> {
        WeatherCycle::new(&self.towns.0, self.base, npcs, &Weather::TRAIN)
    }

    pub(super) fn train(&self, dataset: &Dataset, seed: u64) -> Result<NetworkPolicy> {
        NetworkLearner::new(self.config.training.clone())?.fit(dataset, derive_seed(seed, 0x7EA1))
    }

    fn run_seed(&self, seed: u64) -> Result<(SeedResults, FirstSeed)> {
        let config = self.config;
        self.say(seed, "passive demonstrations from three driving styles");
        let (passive, dropped) = self.passive(seed)?;
        let (starter, pool) =
            split_starter(&passive, config.starter_fraction, derive_seed(seed, 1))?;
        // UAIL's η and the gates' calibration use passive data the model never saw.
        let held_out = truncate_frames(&pool, config.extra_frames.max(1_000));
        self.say(
            seed,
            &format!("training the starter model on {} frames", starter.len()),
        );
        self.say(
            seed,
            &format!("training a {ENSEMBLE_MEMBERS}-member deep ensemble on the starter set"),
        );
        let (initial, ensemble) = jobs::join(
            || self.train(&starter, seed),
            || train_ensemble(config, &starter, seed),
        )?;
        // LazyDAgger's classifier reads all offline data, as its reference code.
        let mut offline = starter.clone();
        append_renumbered(&mut offline, held_out.episodes().iter().cloned())?;

        // The dataset, its collection effort, and its model where one is
        // already trained (the starter set's is the starter model).
        let mut named: Vec<(
            String,
            Dataset,
            Option<CollectionEffort>,
            Option<NetworkPolicy>,
        )> = Vec::new();
        let mut shuffled = pool.episodes().to_vec();
        shuffled.shuffle(&mut rng_from_seed(derive_seed(seed, 2)));
        let baseline = with_frames(&starter, &shuffled, config.extra_frames)?;
        self.say(seed, "ranking passive episodes by accumulated uncertainty");
        let ranked = rank_by_uncertainty(&initial, &pool, derive_seed(seed, 3))?;
        let active = with_frames(&starter, &ranked, config.extra_frames)?;
        named.push((TOP_ROWS[0].into(), passive.clone(), None, None));
        named.push((TOP_ROWS[1].into(), baseline, None, None));
        named.push((
            TOP_ROWS[2].into(),
            starter.clone(),
            None,
            Some(initial.clone()),
        ));
        named.push((TOP_ROWS[3].into(), active, None, None));

        // Every gate collects from the same starter model and seed, each on
        // its own copies: the collections run as independent jobs.
        let gates: Vec<(&str, NetworkPolicy, DeepEnsembleMembers)> = PAPER_GATES
            .iter()
            .chain(&EXTRA_GATES)
            .map(|&name| (name, initial.clone(), ensemble.clone()))
            .collect();
        let collections = jobs::par_map(gates, |(name, initial, ensemble)| {
            self.say(
                seed,
                &format!("collecting {} new labels with {name}", config.extra_frames),
            );
            let collect_seed = derive_seed(seed, 4);
            let mut gate = make_gate(name, config, &held_out, &offline)?;
            let (collected, stats) = self.collect(
                &mut *gate,
                &initial,
                Some(&ensemble),
                &starter,
                config.extra_frames,
                0,
                collect_seed,
            )?;
            let mut dataset = starter.clone();
            append_renumbered(&mut dataset, collected.episodes().iter().cloned())?;
            Ok((name, dataset, effort(&stats), gate.threshold()))
        })?;
        let mut uail_eta = f64::NAN;
        for (name, dataset, collection, threshold) in collections {
            // The map views mark the first seed's UAIL η.
            if name == "UAIL" {
                uail_eta = threshold.unwrap_or(f64::NAN);
            }
            named.push((name.to_string(), dataset, Some(collection), None));
        }

        // Each dataset's model trains from the same seed and drives the same
        // routes: independent jobs too.
        let datasets = jobs::par_map(named, |(name, dataset, collection, trained)| {
            let what = if trained.is_some() {
                "evaluating"
            } else {
                "training and evaluating"
            };
            self.say(seed, &format!("{what} `{name}` ({} frames)", dataset.len()));
            let model = match trained {
                Some(model) => model,
                None => self.train(&dataset, seed)?,
            };
            let town1 = self.evaluate(&model, &self.towns.0, derive_seed(seed, 5))?;
            let town2 = self.evaluate(&model, &self.towns.1, derive_seed(seed, 6))?;
            Ok(DatasetResult {
                name,
                frames: dataset.len(),
                collection,
                town1,
                town2,
            })
        })?;
        let results = SeedResults {
            seed,
            passive_frames: passive.len(),
            passive_dropped_episodes: dropped,
            starter_frames: starter.len(),
            uail_eta,
            datasets,
        };
        Ok((
            results,
            FirstSeed {
                seed,
                starter,
                held_out,
                initial,
            },
        ))
    }

    /// Expert demonstrations in town1 under the seen weathers with traffic,
    /// a third from each driving style; episodes with an infraction dropped.
    pub(super) fn passive(&self, seed: u64) -> Result<(Dataset, usize)> {
        let per_style = self.config.passive_frames.div_ceil(STYLES.len());
        let mut passive = Dataset::new();
        let mut dropped = 0;
        for (i, style) in STYLES.into_iter().enumerate() {
            let mut env = self.town1_world(NPCS_TOWN1)?;
            let mut expert = CycleExpert::new(ExpertConfig {
                style,
                ..ExpertConfig::default()
            })?;
            let mut idle = crate::policy::ZeroPolicy(2);
            let mut part = Dataset::new();
            Collector::new(&mut env, &mut expert).collect(
                &mut idle,
                None,
                &mut BehaviorCloning,
                &Budget::frames(per_style),
                0,
                derive_seed(seed, 100 + i as u64),
                &mut part,
            )?;
            let (clean, dirty): (Vec<_>, Vec<_>) = part
                .episodes()
                .iter()
                .cloned()
                .partition(|e| e.infractions == 0);
            dropped += dirty.len();
            append_renumbered(&mut passive, clean)?;
        }
        if passive.is_empty() {
            return Err(Error::EmptyDataset {
                what: "reproduce: passive dataset (every episode had an infraction)",
            });
        }
        Ok((passive, dropped))
    }

    /// One round of collection in town1 with `gate`, starting from `policy`
    /// trained on `dataset`; the ensemble-based gates read `ensemble`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn collect(
        &self,
        gate: &mut dyn AggregationPolicy,
        policy: &NetworkPolicy,
        ensemble: Option<&DeepEnsembleMembers>,
        dataset: &Dataset,
        labels: usize,
        round: usize,
        seed: u64,
    ) -> Result<(Dataset, RoundStats)> {
        let mut env = self.town1_world(NPCS_TOWN1)?;
        let mut expert = CycleExpert::new(ExpertConfig::default())?;
        let mut model = policy.clone();
        let reads = score_read_by(gate);
        let mut estimator = gate_estimator(reads, gate.name(), policy, ensemble)?;
        // UAIL reads the paper's score; the ensemble-style gates a variance.
        let paper = PaperScore::default();
        let score: &dyn UncertaintyScore = match reads {
            ScoreKind::Paper => &paper,
            ScoreKind::Variance | ScoreKind::None => &SampleVariance,
        };
        gate.prepare_round(RoundContext {
            round,
            dataset,
            policy: &mut model,
            estimator: Some(&mut *estimator),
            score: Some(score),
            seed: derive_seed(seed, 9),
        })?;
        let mut collected = Dataset::new();
        let budget = Budget::labels(labels, labels * FRAME_CAP);
        let uncertainty = gate
            .uses_uncertainty()
            .then_some((&mut *estimator as &mut dyn UncertaintyEstimator, score));
        let stats = Collector::new(&mut env, &mut expert).collect(
            &mut model,
            uncertainty,
            gate,
            &budget,
            round,
            seed,
            &mut collected,
        )?;
        Ok((collected, stats))
    }

    fn evaluate(&self, model: &NetworkPolicy, town: &Arc<Town>, seed: u64) -> Result<Driving> {
        let shared = Mutex::new(model.clone());
        let report = run_suite_with(
            &SuiteConfig {
                town: town.name.clone(),
                suite: Suite::Intersections,
                episodes: self.config.eval_episodes,
                weathers: WeatherSet::All,
                npcs: None,
                observation: self.config.observation,
                difficulty: self.config.difficulty,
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
        let s = &report.report.summary;
        Ok(Driving {
            success_rate: s.success_rate,
            km: s.distance_km,
            infractions: s.total_infractions,
            km_per_infraction: s.km_per_infraction.km,
            km_per_infraction_lower_bound: s.km_per_infraction.lower_bound,
        })
    }

    fn roc(&self, first: &FirstSeed) -> Result<(Vec<RocResult>, Vec<Vec<study::FrameSignals>>)> {
        let episodes = study::drive_with_signals(
            &first.initial,
            &self.towns.1,
            self.base,
            15,
            self.config.roc_episodes,
            derive_seed(first.seed, 0xF163),
        )?;
        let out = study::roc_results(&episodes);
        Ok((out, episodes))
    }

    fn curves(&self, first: &FirstSeed) -> Result<Vec<Curve>> {
        let config = self.config;
        let base_success = self
            .evaluate(&first.initial, &self.towns.0, derive_seed(first.seed, 0xC0))?
            .success_rate;
        // One chain of rounds per gate, each from its own copy of the
        // starter state: independent jobs.
        let chains: Vec<(&str, NetworkPolicy)> = PAPER_GATES
            .iter()
            .map(|&name| (name, first.initial.clone()))
            .collect();
        let (starter, held_out, first_seed) = (&first.starter, &first.held_out, first.seed);
        jobs::par_map(chains, |(name, mut model)| {
            let mut dataset = starter.clone();
            let mut expert_labels = 0;
            let mut points = vec![CurvePoint {
                round: 0,
                labels: dataset.len(),
                expert_labels: 0,
                success_town1: base_success,
            }];
            for round in 1..=config.curve_rounds {
                (self.progress)(&format!("learning curve: {name}, round {round}"));
                let mut gate = make_gate(name, config, held_out, &dataset)?;
                let seed = derive_seed(first_seed, 0xC1 + round as u64);
                let (collected, stats) = self.collect(
                    &mut *gate,
                    &model,
                    None,
                    &dataset,
                    config.curve_labels,
                    round,
                    seed,
                )?;
                expert_labels += stats.labels;
                append_renumbered(&mut dataset, collected.episodes().iter().cloned())?;
                model = self.train(&dataset, seed)?;
                let success = self
                    .evaluate(&model, &self.towns.0, derive_seed(first_seed, 0xC0))?
                    .success_rate;
                points.push(CurvePoint {
                    round,
                    labels: dataset.len(),
                    expert_labels,
                    success_town1: success,
                });
            }
            Ok(Curve {
                algorithm: name.to_string(),
                points,
            })
        })
    }
}

/// The deep ensemble of the ensemble-based gates: [`ENSEMBLE_MEMBERS`]
/// networks trained like every model of the protocol, each from its own seed
/// and on its own bootstrap resample of `dataset` ([`DeepEnsemble`]).
pub(super) fn train_ensemble(
    config: &ReproduceConfig,
    dataset: &Dataset,
    seed: u64,
) -> Result<DeepEnsembleMembers> {
    DeepEnsemble::new(config.training.clone(), ENSEMBLE_MEMBERS)?
        .fit(dataset, derive_seed(seed, 0xE45E))
}

/// The estimator a gate reads during collection: MC-Dropout samples of the
/// acting network for UAIL (the paper's score), the deep ensemble's members
/// for the gates that read a variance (EnsembleDAgger, ThriftyDAgger,
/// HG-DAgger).
fn gate_estimator(
    reads: ScoreKind,
    gate: &str,
    policy: &NetworkPolicy,
    ensemble: Option<&DeepEnsembleMembers>,
) -> Result<Box<dyn UncertaintyEstimator>> {
    match reads {
        ScoreKind::Variance => {
            let members = ensemble.ok_or(Error::MissingUncertainty {
                gate: format!("{gate} (reproduce: no deep ensemble trained)"),
            })?;
            Ok(Box::new(members.clone()))
        }
        _ => Ok(Box::new(McDropout::new(policy.clone(), SAMPLES)?)),
    }
}

/// The built-in gate labelled (or named) `name`, from the registry
/// ([`find_gate`]): UAIL with the reproduction's window and η set in
/// `prepare_round` from its target expert-control rate, the calibrating
/// gates on `held_out` passive data, LazyDAgger's classifier on `offline`,
/// all offline (passive) data of the collection, as its reference code.
pub(super) fn make_gate(
    name: &str,
    config: &ReproduceConfig,
    held_out: &Dataset,
    offline: &Dataset,
) -> Result<Box<dyn AggregationPolicy>> {
    let options = GateOptions {
        eta: None,
        window: Some(config.uail_window),
        target_rate: Some(config.uail_target_rate),
        held_out: HeldOut::Given(held_out.clone()),
        offline: Some(HeldOut::Given(offline.clone())),
        // The paper's one-step stochastic mixing.
        beta: None,
    };
    Ok(find_gate(name)?.build(&options)?)
}

fn effort(stats: &RoundStats) -> CollectionEffort {
    CollectionEffort {
        frames: stats.frames,
        labels: stats.labels,
        expert_share: stats.expert_share(),
        switches: stats.switches,
        infractions: stats.infractions,
        infraction_rate: stats.infraction_episode_rate(),
        infractions_per_km: stats.infractions_per_km().unwrap_or(0.0),
    }
}

/// Appends episodes with fresh ids (datasets collected apart reuse ids).
pub(super) fn append_renumbered(
    dataset: &mut Dataset,
    episodes: impl IntoIterator<Item = Episode>,
) -> Result<()> {
    for mut episode in episodes {
        let id = crate::dataset::EpisodeSink::next_episode_id(dataset);
        episode.id = id;
        for frame in &mut episode.frames {
            frame.episode = id;
        }
        dataset.push_episode(episode)?;
    }
    Ok(())
}

/// Whole episodes, shuffled by `seed`, until `fraction` of the frames: the
/// starter set; the rest is the pool the selections draw from.
pub(super) fn split_starter(
    passive: &Dataset,
    fraction: f64,
    seed: u64,
) -> Result<(Dataset, Dataset)> {
    let mut episodes = passive.episodes().to_vec();
    episodes.shuffle(&mut rng_from_seed(seed));
    let target = (passive.len() as f64 * fraction).ceil() as usize;
    let (mut starter, mut pool) = (Dataset::new(), Dataset::new());
    for episode in episodes {
        if starter.len() < target {
            starter.push_episode(episode)?;
        } else {
            pool.push_episode(episode)?;
        }
    }
    if pool.is_empty() {
        return Err(Error::invalid(
            "starter_fraction",
            fraction,
            "leaves no passive episode to select from; lower it or collect more passive frames",
        ));
    }
    Ok((starter, pool))
}

/// The first `frames` frames of `dataset`, episode by episode.
pub(super) fn truncate_frames(dataset: &Dataset, frames: usize) -> Dataset {
    let mut out = Dataset::new();
    let mut left = frames;
    for episode in dataset.episodes() {
        if left == 0 {
            break;
        }
        let mut episode = episode.clone();
        episode.frames.truncate(left);
        left -= episode.frames.len();
        // Frames come from a validated dataset, so this cannot fail.
        let _ = out.push_episode(episode);
    }
    out
}

/// `starter` plus whole `episodes` in order until exactly `extra` more frames
/// (the last episode is cut).
pub(super) fn with_frames(
    starter: &Dataset,
    episodes: &[Episode],
    extra: usize,
) -> Result<Dataset> {
    let mut out = starter.clone();
    let pool = Dataset::from_episodes(episodes.iter().cloned())?;
    append_renumbered(
        &mut out,
        truncate_frames(&pool, extra).episodes().iter().cloned(),
    )?;
    Ok(out)
}

/// Pool episodes by accumulated uncertainty of the model, highest first (the
/// paper's active filter over data files).
fn rank_by_uncertainty(model: &NetworkPolicy, pool: &Dataset, seed: u64) -> Result<Vec<Episode>> {
    // Episode `k` draws from its own generator: one job per episode, on a
    // copy of the model per thread's share (a full run's pool has hundreds
    // of episodes, and a camera network is megabytes).
    let items: Vec<(usize, &Episode)> = pool.episodes().iter().enumerate().collect();
    let mut scored = jobs::par_map_with(items, model, |model, (k, episode)| {
        let score = PaperScore::default();
        let mut rng = rng_from_seed(derive_seed(seed, k as u64));
        let mut previous: Option<Samples> = None;
        let mut total = 0.0;
        for frame in &episode.frames {
            let samples = model.sample(&frame.observation, SAMPLES, &mut rng)?;
            total += score.score(&samples, previous.as_ref())?;
            previous = Some(samples);
        }
        Ok((total, episode.clone()))
    })?;
    // Stable sort: ties keep the pool's order, so the ranking is reproducible.
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    Ok(scored.into_iter().map(|(_, e)| e).collect())
}

fn summarise(seeds: &[SeedResults]) -> (Vec<Table2Row>, Vec<Table2Row>) {
    let row = |name: &str| -> Option<Table2Row> {
        let rows: Vec<&DatasetResult> = seeds
            .iter()
            .filter_map(|s| s.datasets.iter().find(|d| d.name == name))
            .collect();
        let stat = |f: &dyn Fn(&DatasetResult) -> f64| {
            MeanStd::of(&rows.iter().map(|d| f(d)).collect::<Vec<_>>())
        };
        let collected = rows.iter().all(|d| d.collection.is_some());
        let effort = |f: &dyn Fn(&CollectionEffort) -> f64| {
            if collected {
                MeanStd::of(
                    &rows
                        .iter()
                        .filter_map(|d| d.collection.as_ref().map(f))
                        .collect::<Vec<_>>(),
                )
            } else {
                None
            }
        };
        Some(Table2Row {
            name: name.to_string(),
            infraction_rate: effort(&|c| c.infraction_rate),
            expert_share: effort(&|c| c.expert_share),
            success_town1: stat(&|d| d.town1.success_rate)?,
            success_town2: stat(&|d| d.town2.success_rate)?,
            km_per_infraction_town1: stat(&|d| d.town1.km_per_infraction)?,
            km_per_infraction_town2: stat(&|d| d.town2.km_per_infraction)?,
        })
    };
    let paper = TOP_ROWS
        .iter()
        .chain(&PAPER_GATES)
        .filter_map(|n| row(n))
        .collect();
    let extra = EXTRA_GATES.iter().filter_map(|n| row(n)).collect();
    (paper, extra)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Frame;
    use crate::env::Observation;
    use crate::policy::network::NetworkLearnerConfig;

    /// Issue 17, item 2: EnsembleDAgger, ThriftyDAgger and HG-DAgger read
    /// `K >= 5` distinct deterministic ensemble members, not MC-Dropout
    /// draws of one network; UAIL keeps its MC-Dropout samples.
    #[test]
    fn ensemble_gates_get_k_distinct_members() {
        let mut episode = Episode::new(0);
        for step in 0..60 {
            let x = step as f32 / 30.0 - 1.0;
            episode.push(Frame::expert(
                Observation::from_features(vec![x, x * x]),
                vec![-x, 0.5 * x],
                step,
            ));
        }
        let data = Dataset::from_episodes([episode]).unwrap();
        let mut config = ReproduceConfig::quick();
        config.training = NetworkLearnerConfig {
            epochs: 2,
            ..NetworkLearnerConfig::default()
        };
        config.training.network.hidden = vec![8];
        let policy = NetworkLearner::new(config.training.clone())
            .unwrap()
            .fit(&data, 0)
            .unwrap();
        let ensemble = train_ensemble(&config, &data, 0).unwrap();
        let obs = Observation::from_features(vec![0.3, 0.09]);
        for gate in ["ensemble-dagger", "thrifty-dagger", "hg-dagger"] {
            let reads = find_gate(gate).unwrap().score;
            let mut estimator = gate_estimator(reads, gate, &policy, Some(&ensemble)).unwrap();
            const { assert!(ENSEMBLE_MEMBERS >= 5) };
            assert_eq!(estimator.num_samples(), ENSEMBLE_MEMBERS, "{gate}");
            let a = estimator.sample(&obs, &mut rng_from_seed(1)).unwrap();
            let b = estimator.sample(&obs, &mut rng_from_seed(2)).unwrap();
            assert_eq!(a, b, "{gate}: members are deterministic networks");
            assert_eq!(a.len(), ENSEMBLE_MEMBERS);
            for i in 0..a.len() {
                for j in 0..i {
                    assert_ne!(a.row(i), a.row(j), "{gate}: members {i} and {j} agree");
                }
            }
        }
        let mc = gate_estimator(ScoreKind::Paper, "uail", &policy, Some(&ensemble)).unwrap();
        assert_eq!(mc.num_samples(), SAMPLES);
        assert!(gate_estimator(ScoreKind::Variance, "thrifty-dagger", &policy, None).is_err());
    }
}
