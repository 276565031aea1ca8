//! The paper's experiments end to end: Tables I–II, Fig. 3's ROC curves,
//! Fig. 4-style map views, and a learning curve over several rounds.
//!
//! [`run`] executes the protocol of `docs/REPRODUCTION.md` and returns
//! [`Results`]; [`write_outputs`] writes `results.json`, `REPORT.md` and the
//! PNG figures. Everything derives from the configured seeds, and nothing
//! time-dependent enters the results, so two runs with the same
//! configuration write byte-identical `results.json`.

pub mod collect_bench;
pub mod efficiency;
mod figures;
mod jobs;
mod map_trace;
mod pipeline;
mod protocol;
mod report;
mod stages;
mod study;
mod world;

pub use efficiency::{CustomGate, EfficiencyConfig, EfficiencyResults, GateKind, GateSpec};
pub use map_trace::{MapFrame, MapTrace, MAP_EPISODES};
pub use pipeline::{run, run_resumable, run_with_gates, run_with_gates_resumable};
pub use protocol::{starter_check, Progress, Run, StarterCheck};
pub use report::{write_outputs, write_report};
pub use stages::Stages;
pub use study::{drive_with_signals, roc_results, table1, FrameSignals, Table1, Table1Row};
pub use world::{CycleExpert, WeatherCycle};

use serde::{Deserialize, Serialize};

use crate::drive::{Difficulty, ObservationMode};
use crate::error::{check_positive, check_probability};
use crate::limits::check_at_most;
use crate::policy::network::NetworkLearnerConfig;
use crate::report::{MeanStd, Roc};
use crate::{Error, Result};

/// Sizes and settings of the protocol.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReproduceConfig {
    /// One full repetition of Table II per seed (Table I, Fig. 3 and the
    /// learning curve use the first seed).
    pub seeds: Vec<u64>,
    /// Feature vector or camera raster for the learner.
    pub observation: ObservationMode,
    /// The simulator's difficulty preset for every stage (`paper` unless
    /// given; the published town1/town2 figures of before the presets were
    /// measured at what is now `easy`).
    #[serde(default = "paper")]
    pub difficulty: Difficulty,
    /// Frames of expert demonstrations collected for the passive dataset
    /// (before episodes with an infraction are dropped).
    pub passive_frames: usize,
    /// Share of the passive episodes that form the starter set.
    pub starter_fraction: f64,
    /// `M`: frames added to the starter set by every Table II method.
    pub extra_frames: usize,
    /// Evaluation episodes per model and town on the `intersections` suite.
    pub eval_episodes: usize,
    /// Frames per Table I scenario (the paper used 9,600).
    pub table1_frames: usize,
    /// Episodes the starter model drives in town2 for the ROC curves.
    pub roc_episodes: usize,
    /// UAIL's target share of expert control, from which η is set on
    /// held-out passive data.
    pub uail_target_rate: f64,
    /// UAIL's window `T`.
    pub uail_window: usize,
    /// Rounds of the learning curve.
    pub curve_rounds: usize,
    /// New labels per learning-curve round.
    pub curve_labels: usize,
    /// How every model is trained (the same budget for all datasets).
    pub training: NetworkLearnerConfig,
    /// The label-efficiency comparison (`None`: skipped).
    #[serde(default)]
    pub efficiency: Option<EfficiencyConfig>,
}

impl ReproduceConfig {
    /// The reduced protocol of `uail reproduce --quick` (a few minutes on 2 cores).
    pub fn quick() -> Self {
        let training = NetworkLearnerConfig {
            epochs: 6,
            patience: Some(2),
            ..NetworkLearnerConfig::default()
        };
        ReproduceConfig {
            seeds: vec![0],
            observation: ObservationMode::Features,
            difficulty: Difficulty::Paper,
            passive_frames: 12_000,
            starter_fraction: 0.3,
            extra_frames: 2_000,
            eval_episodes: 24,
            table1_frames: 1_200,
            roc_episodes: 24,
            uail_target_rate: 0.4,
            uail_window: 5,
            curve_rounds: 2,
            curve_labels: 1_000,
            training,
            efficiency: Some(EfficiencyConfig::quick()),
        }
    }

    /// The reduced protocol of `uail reproduce --quick --obs camera`: the
    /// quick protocol on camera observations at smaller sizes, the same for
    /// every method (docs/REPRODUCTION.md, "Camera observations"). A camera
    /// decision and a camera training step cost hundreds of times the
    /// feature network's, and at the quick sizes the camera run needed over
    /// an hour of CPU.
    pub fn quick_camera() -> Self {
        let mut config = Self::quick();
        config.observation = ObservationMode::Camera;
        config.passive_frames = 4_000;
        config.extra_frames = 500;
        config.eval_episodes = 4;
        config.table1_frames = 400;
        config.roc_episodes = 6;
        config.curve_labels = 250;
        config.training.epochs = 4;
        config.efficiency = Some(EfficiencyConfig::quick_camera());
        config
    }

    /// The quick protocol for these observations: [`quick`](Self::quick)
    /// with features, [`quick_camera`](Self::quick_camera) with the camera.
    pub fn quick_for(observation: ObservationMode) -> Self {
        match observation {
            ObservationMode::Features => Self::quick(),
            ObservationMode::Camera => Self::quick_camera(),
        }
    }

    /// The full protocol of `uail reproduce` (three seeds).
    pub fn full() -> Self {
        let training = NetworkLearnerConfig {
            epochs: 15,
            patience: Some(3),
            ..NetworkLearnerConfig::default()
        };
        ReproduceConfig {
            seeds: vec![0, 1, 2],
            observation: ObservationMode::Features,
            difficulty: Difficulty::Paper,
            passive_frames: 40_000,
            starter_fraction: 0.3,
            extra_frames: 8_000,
            eval_episodes: 60,
            table1_frames: 9_600,
            roc_episodes: 60,
            uail_target_rate: 0.4,
            uail_window: 5,
            curve_rounds: 4,
            curve_labels: 3_000,
            training,
            efficiency: Some(EfficiencyConfig::full()),
        }
    }

    /// The full protocol of `uail reproduce --obs camera`: three Table II
    /// seeds like [`full`](Self::full), at sizes between the camera quick
    /// run's and the feature run's, chosen so the whole run fits in two
    /// hours on 2 cores (docs/REPRODUCTION.md, "The full camera run"). At
    /// the feature run's sizes every camera decision and training step
    /// would make it a run of many hours.
    pub fn full_camera() -> Self {
        let mut config = Self::full();
        config.observation = ObservationMode::Camera;
        config.passive_frames = 6_000;
        config.extra_frames = 1_000;
        config.eval_episodes = 12;
        config.table1_frames = 800;
        config.roc_episodes = 12;
        config.curve_rounds = 3;
        config.curve_labels = 400;
        config.training.epochs = 6;
        config.training.patience = Some(2);
        config.efficiency = Some(EfficiencyConfig::full_camera());
        config
    }

    /// The full protocol for these observations: [`full`](Self::full) with
    /// features, [`full_camera`](Self::full_camera) with the camera.
    pub fn full_for(observation: ObservationMode) -> Self {
        match observation {
            ObservationMode::Features => Self::full(),
            ObservationMode::Camera => Self::full_camera(),
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if self.seeds.is_empty() {
            return Err(Error::invalid("seeds", "[]", "needs at least one seed"));
        }
        check_positive("passive_frames", self.passive_frames)?;
        check_probability("starter_fraction", self.starter_fraction)?;
        if self.starter_fraction == 0.0 || self.starter_fraction == 1.0 {
            return Err(Error::invalid(
                "starter_fraction",
                self.starter_fraction,
                "must lie strictly between 0 and 1",
            ));
        }
        check_positive("extra_frames", self.extra_frames)?;
        check_positive("eval_episodes", self.eval_episodes)?;
        check_positive("table1_frames", self.table1_frames)?;
        check_positive("roc_episodes", self.roc_episodes)?;
        check_probability("uail_target_rate", self.uail_target_rate)?;
        check_positive("uail_window", self.uail_window)?;
        check_positive("curve_rounds", self.curve_rounds)?;
        check_positive("curve_labels", self.curve_labels)?;
        // Bounds before anything is sized from these numbers.
        check_at_most("seeds", self.seeds.len(), 1_000)?;
        // A repeated seed would count one run twice in every mean and spread.
        let mut distinct = self.seeds.clone();
        distinct.sort_unstable();
        if let Some(pair) = distinct.windows(2).find(|pair| pair[0] == pair[1]) {
            return Err(Error::invalid(
                "seeds",
                format!("{:?} (seed {} repeats)", self.seeds, pair[0]),
                "must be distinct: a repeated seed counts one run twice",
            ));
        }
        check_at_most("passive_frames", self.passive_frames, MAX_FRAMES)?;
        check_at_most("extra_frames", self.extra_frames, MAX_FRAMES)?;
        check_at_most("eval_episodes", self.eval_episodes, MAX_EPISODES)?;
        check_at_most("table1_frames", self.table1_frames, MAX_FRAMES)?;
        check_at_most("roc_episodes", self.roc_episodes, MAX_EPISODES)?;
        check_at_most("uail_window", self.uail_window, crate::limits::MAX_WINDOW)?;
        check_at_most("curve_rounds", self.curve_rounds, 1_000)?;
        check_at_most("curve_labels", self.curve_labels, MAX_FRAMES)?;
        if let Some(efficiency) = &self.efficiency {
            efficiency.validate()?;
        }
        self.training.validate()
    }
}

fn paper() -> Difficulty {
    Difficulty::Paper
}

/// Most frames a `reproduce` config may ask for in one place.
const MAX_FRAMES: usize = 100_000_000;
/// Most episodes a `reproduce` config may ask for in one place.
const MAX_EPISODES: usize = 1_000_000;

/// A model's driving on the `intersections` suite of one town.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Driving {
    /// Share of episodes that reached the goal.
    pub success_rate: f64,
    /// Km driven.
    pub km: f64,
    /// Infractions of all kinds.
    pub infractions: usize,
    /// Km per infraction (km driven when there were none).
    pub km_per_infraction: f64,
    /// Whether `km_per_infraction` is a lower bound (no infraction happened).
    pub km_per_infraction_lower_bound: bool,
}

/// What a collection (Table II's bottom half) cost and how safe it was.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollectionEffort {
    /// Frames visited.
    pub frames: usize,
    /// Labels recorded.
    pub labels: usize,
    /// Share of frames the expert drove.
    pub expert_share: f64,
    /// Control switches.
    pub switches: usize,
    /// Infractions during collection.
    pub infractions: usize,
    /// Share of collection episodes with an infraction (the paper's "infraction rate").
    pub infraction_rate: f64,
    /// Infractions per km driven during collection.
    pub infractions_per_km: f64,
}

/// One dataset of Table II under one seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetResult {
    /// Row name, as in the paper.
    pub name: String,
    /// Labelled frames in the dataset.
    pub frames: usize,
    /// The collection's effort, for collected datasets.
    pub collection: Option<CollectionEffort>,
    /// Driving in town1.
    pub town1: Driving,
    /// Driving in town2.
    pub town2: Driving,
}

/// One seed's repetition of Table II.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeedResults {
    /// The seed.
    pub seed: u64,
    /// Passive frames kept after dropping episodes with infractions.
    pub passive_frames: usize,
    /// Passive episodes dropped for an infraction.
    pub passive_dropped_episodes: usize,
    /// Starter-set frames.
    pub starter_frames: usize,
    /// UAIL's η, set from the target rate on held-out passive data.
    pub uail_eta: f64,
    /// Every dataset's row.
    pub datasets: Vec<DatasetResult>,
}

/// A Table II row summarised over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Table2Row {
    /// Row name.
    pub name: String,
    /// Collection infraction rate (collected datasets only).
    pub infraction_rate: Option<MeanStd>,
    /// Expert share during collection (collected datasets only).
    pub expert_share: Option<MeanStd>,
    /// Success rate in town1.
    pub success_town1: MeanStd,
    /// Success rate in town2.
    pub success_town2: MeanStd,
    /// Km per infraction in town1.
    pub km_per_infraction_town1: MeanStd,
    /// Km per infraction in town2.
    pub km_per_infraction_town2: MeanStd,
}

/// A ROC curve of one signal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RocResult {
    /// The signal (`sd_steer`, `sd_throttle`, `total_u`).
    pub signal: String,
    /// The time-step buffer.
    pub buffer: usize,
    /// The command the frames were restricted to (`None`: all frames).
    pub command: Option<String>,
    /// The curve.
    pub roc: Roc,
}

/// One point of a learning curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurvePoint {
    /// Aggregation round (0: the starter model).
    pub round: usize,
    /// Labels in the training set.
    pub labels: usize,
    /// Expert labels added by collection so far.
    pub expert_labels: usize,
    /// Success rate on town1's `intersections`.
    pub success_town1: f64,
}

/// A learning curve of one algorithm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Curve {
    /// The algorithm.
    pub algorithm: String,
    /// Its points, round by round.
    pub points: Vec<CurvePoint>,
}

/// Everything a run measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Results {
    /// The configuration that produced it.
    pub config: ReproduceConfig,
    /// Table II per seed.
    pub seeds: Vec<SeedResults>,
    /// Table II (paper's rows) over seeds.
    pub table2: Vec<Table2Row>,
    /// The other built-in algorithms under the same budget, over seeds.
    pub table2_extra: Vec<Table2Row>,
    /// Table I (first seed's starter model).
    pub table1: Table1,
    /// Fig. 3's ROC curves (first seed's starter model in town2).
    pub roc: Vec<RocResult>,
    /// Success against expert labels over several aggregation rounds (first seed).
    pub curves: Vec<Curve>,
    /// The label-efficiency comparison, when configured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub efficiency: Option<EfficiencyResults>,
    /// The frames of Fig. 4's map view (first seed's starter model in
    /// town2); absent from a `results.json` written before it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<MapTrace>,
}

impl Results {
    /// Checks results read back (`uail report`) before anything is drawn from
    /// them: a valid configuration, one [`SeedResults`] per configured seed,
    /// in order (the means and spreads are taken over them), and the
    /// label-efficiency comparison exactly when it is configured, with one
    /// seed's measurements per configured seed.
    pub fn validate(&self) -> Result<()> {
        self.config.validate()?;
        let measured: Vec<u64> = self.seeds.iter().map(|s| s.seed).collect();
        if measured != self.config.seeds {
            return Err(Error::invalid(
                "seeds",
                format!("{measured:?} (config.seeds {:?})", self.config.seeds),
                "must hold the results of config.seeds, one per seed, in order",
            ));
        }
        match (&self.config.efficiency, &self.efficiency) {
            (None, None) => {}
            (Some(config), Some(efficiency)) => {
                let measured: Vec<u64> = efficiency.seeds.iter().map(|s| s.seed).collect();
                if measured != config.seeds {
                    return Err(Error::invalid(
                        "efficiency.seeds",
                        format!("{measured:?} (config.efficiency.seeds {:?})", config.seeds),
                        "must hold the results of config.efficiency.seeds, one per seed, in order",
                    ));
                }
            }
            (configured, _) => {
                return Err(Error::invalid(
                    "efficiency",
                    if configured.is_some() {
                        "configured, not measured"
                    } else {
                        "measured, not configured"
                    },
                    "results hold the label-efficiency comparison exactly when config.efficiency asks for it",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeated_seeds_are_refused() {
        let mut config = ReproduceConfig::quick();
        config.seeds = vec![3, 1, 3];
        let e = config.validate().unwrap_err().to_string();
        assert!(e.contains("`seeds`") && e.contains("seed 3 repeats"), "{e}");
        config.seeds = vec![3, 1];
        config.validate().unwrap();
    }

    /// `--quick --obs camera` is the quick protocol on the camera at
    /// smaller sizes; the feature quick run is untouched; both are valid.
    #[test]
    fn the_camera_quick_preset_is_the_quick_protocol_smaller() {
        let features = ReproduceConfig::quick_for(ObservationMode::Features);
        assert_eq!(features, ReproduceConfig::quick());
        let camera = ReproduceConfig::quick_for(ObservationMode::Camera);
        assert_eq!(camera, ReproduceConfig::quick_camera());
        camera.validate().unwrap();
        assert_eq!(camera.observation, ObservationMode::Camera);
        let quick = ReproduceConfig::quick();
        // Only sizes change: the settings every method shares stay.
        assert_eq!(camera.seeds, quick.seeds);
        assert_eq!(camera.uail_target_rate, quick.uail_target_rate);
        assert_eq!(camera.uail_window, quick.uail_window);
        assert_eq!(camera.training.network, quick.training.network);
        assert_eq!(camera.training.lr, quick.training.lr);
        assert_eq!(camera.training.patience, quick.training.patience);
        assert!(camera.passive_frames < quick.passive_frames);
        assert!(camera.eval_episodes < quick.eval_episodes);
        assert!(camera.training.epochs <= quick.training.epochs);
        let (e, q) = (camera.efficiency.unwrap(), EfficiencyConfig::quick());
        assert_eq!(e.algorithms, q.algorithms);
        assert_eq!(e.bootstrap, q.bootstrap);
        assert!(e.seeds.len() >= 2 && e.seeds.len() <= q.seeds.len());
        assert!(e.fig3_seeds <= e.seeds.len());
    }

    /// `--obs camera` without `--quick` runs the full camera preset: the
    /// full run's seeds and settings, at sizes between the camera quick
    /// run's and the feature run's.
    #[test]
    fn the_camera_full_preset_lies_between_the_camera_quick_and_the_full_run() {
        assert_eq!(
            ReproduceConfig::full_for(ObservationMode::Features),
            ReproduceConfig::full()
        );
        let camera = ReproduceConfig::full_for(ObservationMode::Camera);
        assert_eq!(camera, ReproduceConfig::full_camera());
        camera.validate().unwrap();
        assert_eq!(camera.observation, ObservationMode::Camera);
        let (full, quick) = (ReproduceConfig::full(), ReproduceConfig::quick_camera());
        assert_eq!(camera.seeds, full.seeds);
        assert_eq!(camera.difficulty, full.difficulty);
        assert_eq!(camera.uail_target_rate, full.uail_target_rate);
        assert_eq!(camera.uail_window, full.uail_window);
        assert_eq!(camera.training.network, full.training.network);
        assert_eq!(camera.training.lr, full.training.lr);
        let sizes = |c: &ReproduceConfig| {
            [
                ("passive", c.passive_frames),
                ("extra", c.extra_frames),
                ("eval", c.eval_episodes),
                ("table1", c.table1_frames),
                ("roc", c.roc_episodes),
                ("epochs", c.training.epochs),
            ]
        };
        for ((name, c), ((_, q), (_, f))) in sizes(&camera)
            .into_iter()
            .zip(sizes(&quick).into_iter().zip(sizes(&full)))
        {
            assert!(q <= c && c <= f, "{name}: {q} <= {c} <= {f}");
        }
        let (e, f) = (camera.efficiency.unwrap(), EfficiencyConfig::full());
        assert_eq!(e.algorithms, f.algorithms);
        assert_eq!(e.bootstrap, f.bootstrap);
        assert!(e.seeds.len() >= 3 && e.fig3_seeds <= e.seeds.len());
        assert!(e.budgets.len() > EfficiencyConfig::quick_camera().budgets.len());
    }
}
