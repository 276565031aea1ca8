//! A driving session: the simulator stepped one frame at a time by whoever
//! drives (the person, a loaded model, or the simulated human-response
//! expert), recorded into a dataset directory.
//!
//! The session is synchronous and knows nothing of the web: the server calls
//! [`Session::tick`] at the simulation rate with the wall-clock time, and the
//! person's controls arrive through the [`InputCell`] given at construction.
//! It can therefore be tested (and scripted) without a browser.
//!
//! [`Session`]'s docs say who drives each frame in each mode.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use clap::ValueEnum;
use serde::{Deserialize, Serialize};

use super::gate::{gate_by_name, HumanGate};
use super::input::{HumanExpert, HumanInput, InputCell};
use super::record::{EpisodeLog, FrameRecord, Initiator, TakeoverEvent, LOG_DIR};
use crate::aggregation::{
    AggregationPolicy, BehaviorCloning, Controller, FrameUncertainty, GateInput, RoundContext,
    StepFeedback,
};
use crate::dataset::{
    Dataset, DatasetWriter, Episode, EpisodeEnd, EpisodeSink, Frame, Manifest, JOURNAL, LOCK_FILE,
    MANIFEST,
};
use crate::drive::observation::FEATURE_NAMES;
use crate::drive::traffic::MAX_NPCS;
use crate::drive::{DriveConfig, DriveEnv, DriveExpert, ExpertConfig, HumanResponse, Weather};
use crate::env::{Environment, Event, Observation};
use crate::error::{check_finite, check_finite_non_negative, check_len};
use crate::expert::Expert;
use crate::limits::{check_count, MAX_SAMPLES, MAX_WINDOW};
use crate::policy::network::NetworkPolicy;
use crate::policy::Policy;
use crate::rng::{episode_seed, rng_from_seed, UailRng};
use crate::uncertainty::{McDropout, PaperScore, Samples, UncertaintyEstimator, UncertaintyScore};
use crate::{Error, Result};

/// How a session hands out control.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The person drives; every frame is an expert label.
    Demonstrate,
    /// The model drives; the person is asked to take over when the windowed
    /// uncertainty reaches η.
    Uail,
    /// The model drives; any input from the person takes over (HG-DAgger).
    HgDagger,
    /// Any library gate, by name.
    Gate,
}

impl Mode {
    /// The name used in logs and on the page.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Demonstrate => "demonstrate",
            Mode::Uail => "uail",
            Mode::HgDagger => "hg_dagger",
            Mode::Gate => "gate",
        }
    }
}

/// Everything a session is made of.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    /// The dataset directory (created if it holds no dataset, appended to otherwise).
    pub dir: PathBuf,
    /// `town1`, `town2` or a map file.
    pub town: String,
    /// NPC cars.
    pub npcs: usize,
    /// The weather.
    pub weather: Weather,
    /// Master seed of episode routes, traffic and the estimator's sampling.
    pub seed: u64,
    /// The starting mode.
    pub mode: Mode,
    /// The gate of [`Mode::Gate`].
    pub gate: Option<String>,
    /// UAIL's threshold η on the windowed score.
    pub eta: f64,
    /// UAIL's window T (frames).
    pub window: usize,
    /// A saved model file to drive with.
    pub model: Option<PathBuf>,
    /// Drive with the simulated human-response expert instead of a person.
    pub simulated_expert: bool,
    /// MC-Dropout samples per frame.
    pub samples: usize,
    /// After responding to a request the person keeps control at least this long (s).
    pub min_hold_s: f64,
    /// HG-DAgger: control returns this long after the person lets go (s).
    pub release_s: f64,
    /// The simulator's difficulty preset.
    #[serde(default)]
    pub difficulty: crate::drive::Difficulty,
}

impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig {
            dir: PathBuf::from("human-data"),
            town: "town1".into(),
            npcs: 20,
            weather: Weather::ClearNoon,
            seed: 0,
            mode: Mode::Demonstrate,
            gate: None,
            eta: 0.002,
            window: 5,
            model: None,
            simulated_expert: false,
            samples: 20,
            min_hold_s: 1.5,
            release_s: 1.0,
            difficulty: crate::drive::Difficulty::Easy,
        }
    }
}

impl SessionConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        check_finite_non_negative("eta", self.eta)?;
        check_count("window", self.window, MAX_WINDOW)?;
        check_count("samples", self.samples, MAX_SAMPLES)?;
        check_finite_non_negative("min_hold_s", self.min_hold_s)?;
        check_finite_non_negative("release_s", self.release_s)?;
        if self.npcs > MAX_NPCS {
            return Err(Error::invalid("npcs", self.npcs, "must be at most 62"));
        }
        if self.mode == Mode::Gate && self.gate.is_none() {
            return Err(Error::Inconsistent("mode `gate` needs a gate name".into()));
        }
        Ok(())
    }
}

/// Where a takeover stands at the current frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TakeoverStatus {
    /// The learner drives (or, in `demonstrate`, the person always does).
    None,
    /// The gate asked for the person, who has not responded yet.
    Requested,
    /// The person drives after a takeover.
    Active,
}

/// What the page shows of one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameReport {
    /// Episode id.
    pub episode: u64,
    /// Step within the episode (the frame just executed).
    pub step: usize,
    /// Simulated seconds since the episode started.
    pub t: f64,
    /// Ego position, heading (rad) and speed (m/s) after the step.
    pub ego: [f64; 4],
    /// NPC cars: x, y, heading.
    pub npcs: Vec<[f32; 3]>,
    /// Walkers on the street: x, y (none unless the preset or config has
    /// walkers; left out of the JSON then).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub walkers: Vec<[f32; 2]>,
    /// Traffic lights where they run: stop-line x, y, heading and state
    /// (0 red, 1 amber, 2 green); left out of the JSON when there are none.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub lights: Vec<[f32; 4]>,
    /// The executed action `[steer, throttle]`.
    pub executed: [f32; 2],
    /// Who drove the frame.
    pub controller: Controller,
    /// The current command (the next turn).
    pub command: &'static str,
    /// Infraction counts so far: opposite lane, offroad, collision.
    pub infractions: [u32; 3],
    /// Infractions that happened in this frame.
    pub new_infractions: Vec<String>,
    /// The per-frame uncertainty score, when the gate uses one.
    pub score: Option<f64>,
    /// The windowed score (sum of the last T per-frame scores).
    pub window_score: Option<f64>,
    /// The threshold the windowed score is compared with (UAIL).
    pub eta: Option<f64>,
    /// The takeover state after this frame.
    pub takeover: TakeoverStatus,
    /// Sequence number of the page input executed in this frame, if the person drove.
    pub input_seq: Option<u64>,
    /// Labelled frames of the episode so far.
    pub labels: usize,
    /// Fraction of the route driven.
    pub progress: f64,
    /// Set when the frame ended the episode: how.
    pub done: Option<String>,
}

/// What the page needs to draw an episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeInfo {
    /// Episode id.
    pub id: u64,
    /// Seed.
    pub seed: u64,
    /// The route's centreline, sampled every 2 m.
    pub route: Vec<[f32; 2]>,
    /// The goal.
    pub goal: [f32; 2],
    /// Mode and gate of the episode.
    pub mode: Mode,
    /// The gate's name.
    pub gate: String,
    /// The model driving, if any.
    pub model: Option<String>,
    /// Simulation step (s).
    pub dt: f64,
}

/// Counts shown on the page.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SessionStatus {
    /// The mode of the next (or current) episode.
    pub mode: Mode,
    /// Its gate.
    pub gate: String,
    /// η.
    pub eta: f64,
    /// The model that drives, if any.
    pub model: Option<String>,
    /// `person` or `simulated`.
    pub expert: &'static str,
    /// Episodes in the dataset directory.
    pub episodes: usize,
    /// Labelled frames in the dataset directory.
    pub frames: usize,
    /// The dataset directory.
    pub dir: PathBuf,
}

struct Model {
    policy: NetworkPolicy,
    estimator: McDropout,
    score: PaperScore,
    name: String,
}

enum Gate {
    Library(Box<dyn AggregationPolicy>),
    Person(HumanGate),
}

impl Gate {
    fn as_dyn(&mut self) -> &mut dyn AggregationPolicy {
        match self {
            Gate::Library(g) => g.as_mut(),
            Gate::Person(g) => g,
        }
    }
}

enum SessionExpert {
    Person(HumanExpert),
    Simulated(Box<DriveExpert>),
}

impl SessionExpert {
    fn input(&self) -> HumanInput {
        match self {
            SessionExpert::Person(p) => p.input(),
            SessionExpert::Simulated(_) => HumanInput::default(),
        }
    }
    fn reset(&mut self, seed: u64) {
        match self {
            SessionExpert::Person(p) => p.reset(seed),
            SessionExpert::Simulated(s) => s.reset(seed),
        }
    }
    fn act(&mut self, env: &DriveEnv) -> Result<Vec<f32>> {
        match self {
            SessionExpert::Person(p) => p.act(env),
            SessionExpert::Simulated(s) => s.act(env),
        }
    }
    fn on_control_change(&mut self, in_control: bool) {
        if let SessionExpert::Simulated(s) = self {
            s.on_control_change(in_control);
        }
    }
    fn is_person(&self) -> bool {
        matches!(self, SessionExpert::Person(_))
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Takeover {
    Idle,
    Requested(usize),
    Active { event: usize, since: usize },
}

struct Live {
    episode: Episode,
    log: EpisodeLog,
    observation: Observation,
    previous: Option<Controller>,
    previous_samples: Option<Samples>,
    window: VecDeque<f64>,
    takeover: Takeover,
    step: usize,
    rng: UailRng,
}

/// A driving session.
///
/// **Who drives a frame** depends on the [`Mode`]:
/// - `demonstrate`: the person (or the simulated expert) drives every frame,
///   every frame is a label;
/// - `uail`: the model drives; when the windowed uncertainty reaches η the
///   session raises a takeover request. The learner keeps driving until the
///   person touches a control (the response, whose reaction time is
///   recorded); from then on the person's controls are the action and the
///   label, for at least `min_hold_s`, until the gate hands back;
/// - `hg_dagger`: the model drives and any input from the person takes over
///   at once; control returns `release_s` after the person lets go;
/// - `gate`: any library gate by name ([`gate_by_name`]), with the same
///   request / response protocol as `uail` whenever the gate asks for the expert.
///
/// With a person, frames the learner drove are not labelled (the person's
/// resting controls are not a demonstration). With the simulated expert the
/// gate's own labelling rule applies, exactly as in
/// [`Collector`](crate::aggregation::Collector).
pub struct Session {
    cfg: SessionConfig,
    env: DriveEnv,
    expert: SessionExpert,
    model: Option<Model>,
    pending_model: Option<(Model, Option<Mode>)>,
    mode: Mode,
    gate_name: Option<String>,
    eta: f64,
    gate: Gate,
    writer: DatasetWriter,
    live: Option<Live>,
    episodes_begun: usize,
    seed_offset: usize,
}

impl Session {
    /// Opens (or creates) the dataset directory, loads the model if one is
    /// given, and prepares the first mode. `input` carries the person's controls.
    ///
    /// Everything that can be checked is checked before the directory is
    /// touched: the config, the town, the model (it must drive on the
    /// observations drive-ui records) and whether an existing dataset can
    /// take drive-ui's frames ([`check_dataset_fits`]). If the session still
    /// fails to start, what this call created is removed again (never data
    /// that was there before).
    pub fn new(cfg: SessionConfig, input: InputCell) -> Result<Self> {
        cfg.validate()?;
        let env = DriveEnv::new(DriveConfig {
            town: cfg.town.clone(),
            npcs: cfg.npcs,
            weather: cfg.weather,
            difficulty: cfg.difficulty,
            ..Default::default()
        })
        .map_err(|e| match e {
            Error::Io { ref path, .. } if path == Path::new(&cfg.town) => Error::invalid(
                "town",
                &cfg.town,
                "is neither a bundled town (town1, town2, town3, track) nor a map file that exists",
            ),
            e => e,
        })?;
        let expert = if cfg.simulated_expert {
            SessionExpert::Simulated(Box::new(DriveExpert::new(ExpertConfig {
                human: Some(HumanResponse::default()),
                ..Default::default()
            })?))
        } else {
            SessionExpert::Person(HumanExpert::new(input))
        };
        let model = match &cfg.model {
            Some(stem) => {
                let policy = NetworkPolicy::load(stem)?;
                check_model_fits(stem, &policy)?;
                Some(Self::make_model(policy, stem, cfg.samples)?)
            }
            None => None,
        };
        let existing = cfg.dir.join(MANIFEST).exists();
        if existing {
            check_dataset_fits(&cfg.dir, &Manifest::load(&cfg.dir)?)?;
        }
        let before = Created::before(&cfg.dir);
        let writer = if existing {
            DatasetWriter::open(&cfg.dir)
        } else {
            DatasetWriter::create_recording(
                &cfg.dir,
                Some(serde_json::json!({
                    "source": "uail drive-ui",
                    "town": cfg.town,
                    "npcs": cfg.npcs,
                    "difficulty": cfg.difficulty,
                    "seed": cfg.seed,
                    "logs": LOG_DIR,
                })),
                Some(RECORDED_COMMANDS),
            )
        };
        let writer = match writer {
            Ok(w) => w,
            Err(e) => {
                before.undo();
                return Err(e);
            }
        };
        let seed_offset = writer.manifest().episodes.len();
        let mut session = Session {
            mode: cfg.mode,
            gate_name: cfg.gate.clone(),
            eta: cfg.eta,
            cfg,
            env,
            expert,
            model,
            pending_model: None,
            gate: Gate::Library(Box::new(BehaviorCloning)),
            writer,
            live: None,
            episodes_begun: 0,
            seed_offset,
        };
        match session.build_gate(session.mode, session.gate_name.clone(), session.eta) {
            Ok(gate) => {
                session.gate = gate;
                Ok(session)
            }
            Err(e) => {
                // Release the lock before removing what this call made.
                drop(session);
                if !existing {
                    before.undo();
                }
                Err(e)
            }
        }
    }

    fn make_model(policy: NetworkPolicy, stem: &Path, samples: usize) -> Result<Model> {
        let name = stem
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| stem.display().to_string());
        Ok(Model {
            estimator: McDropout::new(policy.clone(), samples)?,
            policy,
            score: PaperScore::default(),
            name,
        })
    }

    /// The dataset directory.
    pub fn dir(&self) -> &Path {
        &self.cfg.dir
    }

    /// The environment (for drawing the town).
    pub fn env(&self) -> &DriveEnv {
        &self.env
    }

    /// Whether an episode is in flight.
    pub fn in_episode(&self) -> bool {
        self.live.is_some()
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Counts for the page.
    pub fn status(&self) -> SessionStatus {
        let manifest: &Manifest = self.writer.manifest();
        SessionStatus {
            mode: self.mode,
            gate: self.gate_label(),
            eta: self.eta,
            model: self.model.as_ref().map(|m| m.name.clone()),
            expert: if self.expert.is_person() {
                "person"
            } else {
                "simulated"
            },
            episodes: manifest.episodes.len(),
            frames: manifest.frames(),
            dir: self.cfg.dir.clone(),
        }
    }

    fn gate_label(&self) -> String {
        match self.mode {
            Mode::Demonstrate => "bc".into(),
            Mode::Uail => "uail".into(),
            Mode::HgDagger => "hg-dagger".into(),
            Mode::Gate => self.gate_name.clone().unwrap_or_default(),
        }
    }

    fn build_gate(&mut self, mode: Mode, gate: Option<String>, eta: f64) -> Result<Gate> {
        if mode == Mode::Gate {
            // An unknown name is the first thing to report.
            let name = gate
                .as_deref()
                .ok_or_else(|| Error::Inconsistent("mode `gate` needs a gate name".into()))?;
            gate_by_name(name, eta, self.cfg.window)?;
        }
        let without_model =
            mode == Mode::Demonstrate || (mode == Mode::Gate && gate.as_deref() == Some("bc"));
        let needs_model = !without_model;
        if needs_model && self.model.is_none() {
            return Err(Error::State(format!(
                "mode `{}` needs a model that drives: start with --model FILE (from `uail train --out`) or train on what you drove first",
                mode.name()
            )));
        }
        let mut built = match mode {
            Mode::Demonstrate => Gate::Library(Box::new(BehaviorCloning)),
            Mode::Uail => Gate::Library(gate_by_name("uail", eta, self.cfg.window)?),
            Mode::HgDagger if self.expert.is_person() => {
                let frames = (self.cfg.release_s / self.env.dt()).round() as usize;
                Gate::Person(HumanGate::new(frames))
            }
            Mode::HgDagger => Gate::Library(gate_by_name("hg-dagger", eta, self.cfg.window)?),
            Mode::Gate => {
                let name = gate
                    .as_deref()
                    .ok_or_else(|| Error::Inconsistent("mode `gate` needs a gate name".into()))?;
                Gate::Library(gate_by_name(name, eta, self.cfg.window)?)
            }
        };
        // Gates that learn from the data (SafeDAgger's classifier, ...) are
        // prepared on what the directory holds.
        if let Some(model) = self.model.as_mut() {
            let dataset = if self.writer.manifest().episodes.is_empty() {
                Dataset::new()
            } else {
                Dataset::load(&self.cfg.dir)?
            };
            built.as_dyn().prepare_round(RoundContext {
                round: 0,
                dataset: &dataset,
                policy: &mut model.policy,
                estimator: Some(&mut model.estimator),
                score: Some(&model.score),
                seed: self.cfg.seed,
            })?;
        }
        Ok(built)
    }

    /// Switches mode (and gate / η). The episode in flight, if any, is ended
    /// and recorded first. On error nothing changes.
    pub fn set_mode(&mut self, mode: Mode, gate: Option<String>, eta: Option<f64>) -> Result<()> {
        let eta = eta.unwrap_or(self.eta);
        check_finite_non_negative("eta", eta)?;
        let built = self.build_gate(mode, gate.clone(), eta)?;
        self.end_episode("ended")?;
        self.gate = built;
        self.mode = mode;
        self.gate_name = gate;
        self.eta = eta;
        Ok(())
    }

    /// Hands over a newly trained model: it drives from the next episode on
    /// (in `then`, or in UAIL if the session was demonstrating).
    pub fn set_model(
        &mut self,
        policy: NetworkPolicy,
        stem: &Path,
        then: Option<Mode>,
    ) -> Result<()> {
        let model = Self::make_model(policy, stem, self.cfg.samples)?;
        self.pending_model = Some((model, then));
        if self.live.is_none() {
            self.apply_pending_model()?;
        }
        Ok(())
    }

    fn apply_pending_model(&mut self) -> Result<()> {
        let Some((model, then)) = self.pending_model.take() else {
            return Ok(());
        };
        let old = self.model.replace(model);
        let mode = then.unwrap_or(if self.mode == Mode::Demonstrate {
            Mode::Uail
        } else {
            self.mode
        });
        match self.build_gate(mode, self.gate_name.clone(), self.eta) {
            Ok(gate) => {
                self.gate = gate;
                self.mode = mode;
                Ok(())
            }
            Err(e) => {
                self.model = old;
                Err(e)
            }
        }
    }

    fn begin_episode(&mut self) -> Result<EpisodeInfo> {
        self.apply_pending_model()?;
        let seed = episode_seed(self.cfg.seed, 0, self.seed_offset + self.episodes_begun);
        self.episodes_begun += 1;
        let observation = self.env.reset(seed)?;
        self.expert.reset(seed);
        if let Some(m) = self.model.as_mut() {
            m.policy.reset(seed);
        }
        self.gate.as_dyn().begin_episode(seed);
        let id = self.writer.next_episode_id();
        let gate = self.gate_label();
        let model = self.model.as_ref().map(|m| m.name.clone());
        let dt = self.env.dt();
        self.live = Some(Live {
            episode: Episode {
                id,
                round: 0,
                seed,
                ..Episode::default()
            },
            log: EpisodeLog {
                episode: id,
                seed,
                mode: self.mode.name().into(),
                gate: gate.clone(),
                expert: self.status().expert.into(),
                model: model.clone(),
                dt,
                frames: Vec::new(),
                takeovers: Vec::new(),
                infractions: Vec::new(),
                outcome: String::new(),
            },
            observation,
            previous: None,
            previous_samples: None,
            window: VecDeque::new(),
            takeover: Takeover::Idle,
            step: 0,
            rng: rng_from_seed(seed ^ 0x5EED),
        });
        Ok(self.episode_info(id, seed, gate, model))
    }

    fn episode_info(&self, id: u64, seed: u64, gate: String, model: Option<String>) -> EpisodeInfo {
        let town = self.env.town();
        let route = self.env.route();
        let mut points = Vec::new();
        for &lane in &route.lanes {
            let seg = &town.lanes[lane].seg;
            let n = (seg.length() / 2.0).ceil().max(1.0) as usize;
            for k in 0..=n {
                let p = seg.position(seg.length() * k as f64 / n as f64, 0.0);
                points.push([p.x as f32, p.y as f32]);
            }
        }
        let goal = route.goal_pos;
        EpisodeInfo {
            id,
            seed,
            route: points,
            goal: [goal.x as f32, goal.y as f32],
            mode: self.mode,
            gate,
            model,
            dt: self.env.dt(),
        }
    }

    /// Starts an episode if none is in flight; returns its description
    /// (`None` if one was already running).
    pub fn ensure_episode(&mut self) -> Result<Option<EpisodeInfo>> {
        if self.live.is_some() {
            return Ok(None);
        }
        self.begin_episode().map(Some)
    }

    /// Ends the episode in flight (if any), recording it with `outcome`.
    /// The dataset keeps its [`EpisodeEnd`]: `goal` and `terminated` are
    /// terminated, `timeout` truncated, `error` failed, anything else
    /// (`ended`, `shutdown`) stopped.
    pub fn end_episode(&mut self, outcome: &str) -> Result<()> {
        let Some(mut live) = self.live.take() else {
            return Ok(());
        };
        // An open takeover keeps `handed_back_step: None`.
        live.log.outcome = outcome.into();
        live.episode.end = match outcome {
            "goal" | "terminated" => EpisodeEnd::Terminated,
            "timeout" => EpisodeEnd::Truncated,
            "error" => EpisodeEnd::Failed,
            _ => EpisodeEnd::Stopped,
        };
        if live.episode.frames.is_empty() {
            return Ok(());
        }
        // The log first: an orphan log is ignored, a missing one would lose
        // the takeover events of a listed episode.
        let recorded = live
            .log
            .write(&self.cfg.dir)
            .and_then(|()| self.writer.append(&live.episode));
        let Err(error) = recorded else {
            return Ok(());
        };
        // Never lose a driven episode: keep it aside and say where.
        let id = live.episode.id;
        let labels = live.episode.frames.len();
        let dir = self.cfg.dir.display();
        Err(match keep_aside(&self.cfg.dir, &live.episode, &live.log) {
            Ok(kept) => Error::State(format!(
                "episode {id} ({labels} labelled frames) could not be added to {dir}: {error}; \
                 it is kept in {} ({}, see docs/HUMAN.md)",
                kept.display(),
                if kept.is_dir() {
                    "a dataset of its own"
                } else {
                    "the episode and its log as JSON"
                }
            )),
            Err(why) => Error::State(format!(
                "episode {id} ({labels} labelled frames) could not be added to {dir}: {error}; \
                 keeping it aside failed too ({why}), so it is lost"
            )),
        })
    }

    /// Steps one frame (starting an episode first if needed). `now_ms` is
    /// the wall-clock time in milliseconds since the session started, used
    /// for reaction times.
    pub fn tick(&mut self, now_ms: f64) -> Result<FrameReport> {
        self.ensure_episode()?;
        let result = self.step_frame(now_ms);
        if let Err(e) = &result {
            // Keep what was driven; the state behind the error is not trusted.
            if let Err(saving) = self.end_episode("error") {
                return Err(Error::State(format!(
                    "{e}; then, recording the episode: {saving}"
                )));
            }
        }
        result
    }

    fn step_frame(&mut self, now_ms: f64) -> Result<FrameReport> {
        let Some(live) = self.live.as_mut() else {
            return Err(Error::State("no episode in flight".into()));
        };
        let step = live.step;
        let at = |what: &str| format!("{what} at step {step}");
        let input = self.expert.input();
        let agent_action = match self.model.as_mut() {
            Some(m) => m.policy.act(&live.observation)?,
            None => vec![0.0; 2],
        };
        check_len(|| at("agent action"), 2, agent_action.len())?;
        check_finite(|| at("agent action"), &agent_action)?;
        let expert_action = self.expert.act(&self.env)?;
        check_finite(|| at("expert action"), &expert_action)?;

        let gate = self.gate.as_dyn();
        let mut score = None;
        let mut samples = None;
        if gate.uses_uncertainty() {
            let model = self
                .model
                .as_mut()
                .ok_or_else(|| Error::MissingUncertainty {
                    gate: gate.name().into(),
                })?;
            let s = model.estimator.sample(&live.observation, &mut live.rng)?;
            let u = model.score.score(&s, live.previous_samples.as_ref())?;
            if !u.is_finite() {
                return Err(Error::NonFinite {
                    what: at("uncertainty score"),
                    index: 0,
                    value: u,
                });
            }
            live.window.push_back(u);
            while live.window.len() > self.cfg.window {
                live.window.pop_front();
            }
            score = Some(u);
            samples = Some(s);
        }
        let window_score = score.map(|_| live.window.iter().sum::<f64>());
        if let Gate::Person(g) = &mut self.gate {
            g.set_active(input.active);
        }
        let gate = self.gate.as_dyn();
        let decision = gate.decide(
            &GateInput {
                round: 0,
                episode_step: step,
                observation: &live.observation,
                agent_action: &agent_action,
                expert_action: &expert_action,
                uncertainty: samples
                    .as_ref()
                    .zip(score)
                    .map(|(samples, score)| FrameUncertainty { samples, score }),
                previous: live.previous,
            },
            &mut live.rng,
        )?;

        // Who drives: the gate's decision, except that with a person a
        // request stays open until the person touches a control.
        let wants_expert = decision.controller == Controller::Expert;
        let hold = (self.cfg.min_hold_s / self.env.dt()).round() as usize;
        let person = self.expert.is_person();
        let self_gated = matches!(self.gate, Gate::Person(_));
        let log = &mut live.log;
        let open = |log: &mut EpisodeLog, by: Initiator, responded: bool| {
            log.takeovers.push(TakeoverEvent {
                initiated_by: by,
                requested_step: step,
                requested_ms: now_ms,
                window_score,
                responded_step: responded.then_some(step),
                responded_ms: responded.then_some(now_ms),
                reaction_s: responded.then_some(0.0),
                handed_back_step: None,
            });
            log.takeovers.len() - 1
        };
        let (controller, label) = if self.mode == Mode::Demonstrate {
            (decision.controller, decision.label)
        } else if !person || self_gated {
            // The gate's rule as is; takeovers are the switches to the expert.
            match (live.takeover, wants_expert) {
                (Takeover::Idle, true) => {
                    let by = if self_gated {
                        Initiator::Person
                    } else {
                        Initiator::Gate
                    };
                    let event = open(log, by, true);
                    live.takeover = Takeover::Active { event, since: step };
                }
                (Takeover::Active { event, .. }, false) => {
                    log.takeovers[event].handed_back_step = Some(step);
                    live.takeover = Takeover::Idle;
                }
                _ => {}
            }
            (decision.controller, decision.label)
        } else {
            if let (Takeover::Idle, true) = (live.takeover, wants_expert) {
                live.takeover = Takeover::Requested(open(log, Initiator::Gate, false));
            }
            match live.takeover {
                Takeover::Requested(event) if !wants_expert => {
                    // The gate withdrew the request before the person answered.
                    log.takeovers[event].handed_back_step = Some(step);
                    live.takeover = Takeover::Idle;
                }
                Takeover::Requested(event) if input.active => {
                    let e = &mut log.takeovers[event];
                    e.responded_step = Some(step);
                    e.responded_ms = Some(now_ms);
                    e.reaction_s = Some((now_ms - e.requested_ms) / 1000.0);
                    live.takeover = Takeover::Active { event, since: step };
                }
                Takeover::Active { event, since } if !wants_expert && step - since >= hold => {
                    log.takeovers[event].handed_back_step = Some(step);
                    live.takeover = Takeover::Idle;
                }
                _ => {}
            }
            if matches!(live.takeover, Takeover::Active { .. }) {
                (Controller::Expert, true)
            } else {
                (Controller::Agent, false)
            }
        };
        if live.previous != Some(controller) {
            self.expert
                .on_control_change(controller == Controller::Expert);
        }
        let mut executed = match (&decision.perturbation, controller) {
            (Some(action), c) if c == decision.controller => action.clone(),
            (_, Controller::Agent) => agent_action,
            (_, Controller::Expert) => expert_action.clone(),
        };
        check_len(|| at("executed action"), 2, executed.len())?;
        self.env.clip_action(&mut executed);
        check_finite(|| at("executed action"), &executed)?;
        let result = self.env.step(&executed)?;
        self.gate.as_dyn().observe(&StepFeedback {
            executed: &executed,
            events: &result.events,
            terminated: result.terminated,
            truncated: result.truncated,
        });
        let old_observation = std::mem::replace(&mut live.observation, result.observation);
        live.previous_samples = samples;
        live.previous = Some(controller);
        let person_drove = person && controller == Controller::Expert;
        let input_seq = person_drove.then_some(input.seq);
        live.log.frames.push(FrameRecord {
            step,
            controller,
            labelled: label,
            score,
            input_seq,
        });
        if label {
            live.episode.push(Frame {
                observation: old_observation,
                label: expert_action,
                executed: executed.clone(),
                controller,
                uncertainty: score,
                episode: 0,
                step,
            });
        }
        live.episode.visited += 1;
        let mut new_infractions = Vec::new();
        for event in &result.events {
            if let Event::Infraction(kind) = event {
                live.episode.infractions += 1;
                live.log.infractions.push((step, kind.to_string()));
                new_infractions.push(kind.to_string());
            }
        }
        live.step += 1;
        let done = if result.events.contains(&Event::GoalReached) {
            Some("goal")
        } else if result.terminated {
            Some("terminated")
        } else if result.truncated {
            Some("timeout")
        } else {
            None
        };
        let ego = self.env.ego();
        let report = FrameReport {
            episode: live.episode.id,
            step,
            t: live.step as f64 * self.env.dt(),
            ego: [ego.pos.x, ego.pos.y, ego.heading, ego.speed],
            npcs: self
                .env
                .npcs()
                .iter()
                .map(|c| [c.pos.x as f32, c.pos.y as f32, c.heading as f32])
                .collect(),
            walkers: self
                .env
                .pedestrians()
                .iter()
                .filter(|w| w.present())
                .map(|w| [w.pos.x as f32, w.pos.y as f32])
                .collect(),
            lights: {
                let town = self.env.town();
                let t = self.env.time_s();
                town.stop_lines
                    .iter()
                    .map(|l| {
                        let state = match town.lights[l.light].state(l.road, t).0 {
                            crate::drive::town::LightState::Red => 0.0,
                            crate::drive::town::LightState::Amber => 1.0,
                            crate::drive::town::LightState::Green => 2.0,
                        };
                        [l.pos.x as f32, l.pos.y as f32, l.heading as f32, state]
                    })
                    .collect()
            },
            executed: [executed[0], executed[1]],
            controller,
            command: self.env.command().name(),
            infractions: self.env.infraction_counts(),
            new_infractions,
            score,
            window_score,
            eta: (self.mode == Mode::Uail).then_some(self.eta),
            takeover: match live.takeover {
                Takeover::Idle => TakeoverStatus::None,
                Takeover::Requested(_) => TakeoverStatus::Requested,
                Takeover::Active { .. } => TakeoverStatus::Active,
            },
            input_seq,
            labels: live.episode.frames.len(),
            progress: (self.env.scene().u / self.env.route().length.max(1e-9)).clamp(0.0, 1.0),
            done: done.map(String::from),
        };
        if let Some(outcome) = done {
            self.end_episode(outcome)?;
        }
        Ok(report)
    }
}

/// Feature count of the observations drive-ui records (the simulator's
/// feature vector, `drive::observation::FEATURE_NAMES`).
pub const RECORDED_FEATURES: usize = FEATURE_NAMES.len();
/// Action dimension drive-ui records: steer, throttle.
pub const RECORDED_ACTIONS: usize = 2;
/// Commands of the driving task (follow, left, right, straight).
pub const RECORDED_COMMANDS: u32 = 4;
/// Where an episode that could not be appended is kept, inside `DATA/human`.
pub const UNSAVED_DIR: &str = "unsaved";

/// What drive-ui records, for the refusals below.
const RECORDS: &str = "drive-ui records the driving simulator's feature observations \
     (28 features, no camera image), 2-dimensional actions (steer, throttle) and commands 0..4";

/// Fails unless the dataset `manifest` (of directory `dir`) can take the
/// frames drive-ui records: an episode driven into a dataset of other
/// observations could never be appended. The error names what the dataset
/// holds and what drive-ui records.
pub fn check_dataset_fits(dir: &Path, manifest: &Manifest) -> Result<()> {
    let held = if let Some([c, h, w]) = manifest.image_shape {
        Some(format!("camera observations ({c}x{h}x{w} images)"))
    } else if let Some(f) = manifest.feature_dim.filter(|&f| f != RECORDED_FEATURES) {
        Some(format!("observations of {f} features"))
    } else if let Some(a) = manifest.action_dim.filter(|&a| a != RECORDED_ACTIONS) {
        Some(format!("actions of {a} dimension(s)"))
    } else {
        manifest
            .commands
            .filter(|&c| c < RECORDED_COMMANDS)
            .map(|c| format!("a task of {c} command(s)"))
    };
    match held {
        None => Ok(()),
        Some(held) => Err(Error::InvalidFile {
            path: dir.join(MANIFEST),
            reason: format!(
                "this dataset holds {held}, but {RECORDS}, so no driven episode could be \
                 added to it; choose a new --data directory (or one drive-ui wrote)"
            ),
        }),
    }
}

/// Fails unless the model at `stem` drives on the observations drive-ui records.
fn check_model_fits(stem: &Path, policy: &NetworkPolicy) -> Result<()> {
    let shape = policy.shape();
    let takes = if let Some([c, h, w]) = shape.image {
        Some(format!("camera observations ({c}x{h}x{w} images)"))
    } else if shape.features != RECORDED_FEATURES {
        Some(format!("observations of {} features", shape.features))
    } else if shape.actions != RECORDED_ACTIONS {
        Some(format!("actions of {} dimension(s)", shape.actions))
    } else if policy.config().num_commands < RECORDED_COMMANDS as usize {
        Some(format!("{} command(s)", policy.config().num_commands))
    } else {
        None
    };
    match takes {
        None => Ok(()),
        Some(takes) => Err(Error::InvalidFile {
            path: stem.to_path_buf(),
            reason: format!(
                "this model is made for {takes}, but {RECORDS}; give a model trained on \
                 such data (`uail collect --env drive`)"
            ),
        }),
    }
}

/// What a dataset directory held before a session created its dataset, so
/// a failed start removes exactly what it made.
struct Created {
    dir: PathBuf,
    /// The directories that did not exist yet, the deepest first.
    missing: Vec<PathBuf>,
    had_lock: bool,
    had_episodes: bool,
}

impl Created {
    fn before(dir: &Path) -> Created {
        let missing = dir
            .ancestors()
            .take_while(|d| !d.as_os_str().is_empty() && std::fs::symlink_metadata(d).is_err())
            .map(Path::to_path_buf)
            .collect();
        Created {
            dir: dir.to_path_buf(),
            missing,
            had_lock: std::fs::symlink_metadata(dir.join(LOCK_FILE)).is_ok(),
            had_episodes: std::fs::symlink_metadata(dir.join("episodes")).is_ok(),
        }
    }

    /// Removes the new dataset's files and the directories made for it
    /// (a directory is only removed while empty).
    fn undo(&self) {
        let _ = std::fs::remove_file(self.dir.join(MANIFEST));
        let _ = std::fs::remove_file(self.dir.join(JOURNAL));
        if !self.had_lock {
            let _ = std::fs::remove_file(self.dir.join(LOCK_FILE));
        }
        if !self.had_episodes {
            let _ = std::fs::remove_dir(self.dir.join("episodes"));
        }
        for d in &self.missing {
            let _ = std::fs::remove_dir(d);
        }
    }
}

/// Keeps an episode that could not be appended: first as a dataset of its
/// own in `DATA/human/unsaved/NNNNNN` (with its log), else as one JSON file
/// (`{"episode": ..., "log": ...}`) there, else the same in the system's
/// temporary directory. Returns where it went, or why nothing worked.
fn keep_aside(
    dir: &Path,
    episode: &Episode,
    log: &EpisodeLog,
) -> std::result::Result<PathBuf, String> {
    let bases = [
        dir.join(LOG_DIR).join(UNSAVED_DIR),
        std::env::temp_dir().join(format!("uail-drive-ui-unsaved-{}", std::process::id())),
    ];
    let mut failures = Vec::new();
    for base in bases {
        let free = (0..1000).map(|k| {
            if k == 0 {
                format!("{:06}", episode.id)
            } else {
                format!("{:06}-{k}", episode.id)
            }
        });
        let Some(name) = free.clone().find(|n| {
            std::fs::symlink_metadata(base.join(n)).is_err()
                && std::fs::symlink_metadata(base.join(format!("{n}.json"))).is_err()
        }) else {
            failures.push(format!("{}: no free name", base.display()));
            continue;
        };
        let target = base.join(&name);
        let as_dataset = (|| -> Result<()> {
            let mut writer = DatasetWriter::create_recording(
                &target,
                Some(serde_json::json!({
                    "source": "uail drive-ui",
                    "unsaved_from": dir,
                    "logs": LOG_DIR,
                })),
                None,
            )?;
            log.write(&target)?;
            writer.append(episode)?;
            writer.finish()
        })();
        match as_dataset {
            Ok(()) => return Ok(target),
            Err(e) => failures.push(format!("{}: {e}", target.display())),
        }
        let file = base.join(format!("{name}.json"));
        let as_json = serde_json::to_vec(&serde_json::json!({ "episode": episode, "log": log }))
            .map_err(|e| e.to_string())
            .and_then(|bytes| {
                std::fs::create_dir_all(&base).map_err(|e| format!("{}: {e}", base.display()))?;
                crate::files::write_atomic(&file, |w| std::io::Write::write_all(w, &bytes))
                    .map_err(|e| e.to_string())
            });
        match as_json {
            Ok(()) => return Ok(file),
            Err(e) => failures.push(format!("{}: {e}", file.display())),
        }
    }
    Err(failures.join("; "))
}

impl Drop for Session {
    fn drop(&mut self) {
        // A graceful stop keeps the episode in flight (a kill loses only it).
        let _ = self.end_episode("shutdown");
    }
}
