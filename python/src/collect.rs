//! Algorithm 1's collection with Python callbacks: the library's
//! [`Collector`] drives, a Python policy (and sampler, and optionally expert)
//! answers, the library's [`DatasetWriter`] stores crash-safe episodes.

use std::cell::RefCell;
use std::path::PathBuf;
use std::rc::Rc;

use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use uail::aggregation::{Budget, Collector, RoundStats};
use uail::dataset::{Dataset, DatasetWriter, Episode, EpisodeSink};
use uail::drive::DriveExpert;
use uail::env::{Action, Environment, Observation, Step};
use uail::expert::Expert;
use uail::policy::Policy;
use uail::rng::UailRng;
use uail::uncertainty::{Samples, UncertaintyEstimator};
use uail::{Error, Result};

use crate::env::parse_spec;
use crate::gates::{borrow_gate, samples_from, Gate, Score};
use crate::sim::{Sim, SimTemplate};
use crate::{convert, IntoPy, UailError};

/// The first Python exception a callback raised, kept so that it reaches
/// the caller unchanged (the library sees a plain error and stops).
#[derive(Clone, Default)]
pub struct CallbackError(Rc<RefCell<Option<PyErr>>>);

impl CallbackError {
    fn keep(&self, e: PyErr, what: &str) -> Error {
        let message = format!("the Python {what} raised: {e}");
        let mut slot = self.0.borrow_mut();
        if slot.is_none() {
            *slot = Some(e);
        }
        Error::user(message)
    }

    /// Fails once a callback has raised where the library could not be told
    /// (a `reset` method returns nothing), so that the collection stops at
    /// the next frame instead of running on.
    pub fn check(&self) -> Result<()> {
        if self.0.borrow().is_some() {
            return Err(Error::user("a Python callback raised (see the exception)"));
        }
        Ok(())
    }

    /// The callback's exception if one was raised, else `result` converted.
    pub fn raise_or<T>(&self, _py: Python<'_>, result: Result<T>) -> PyResult<T> {
        if let Some(e) = self.0.borrow_mut().take() {
            return Err(e);
        }
        result.py_err()
    }
}

type Stash = Rc<RefCell<Option<Samples>>>;

/// What a Python callback's actions must be: their length (when known here;
/// the collector checks its own) and the box they are clipped to (the
/// driving environment's `[-1, 1]`, so that the dataset's `executed` and
/// labels hold what the car executed).
#[derive(Debug, Clone, Copy, Default)]
pub struct ActionSpec {
    pub dim: Option<usize>,
    pub clip: Option<(f32, f32)>,
}

impl ActionSpec {
    /// The driving environment's actions: `[steer, throttle]`, clipped to [-1, 1].
    pub const DRIVE: ActionSpec = ActionSpec {
        dim: None,
        clip: Some((-1.0, 1.0)),
    };

    /// Reads one action of the callback `who` (`"policy"`, `"expert"`).
    pub fn action(&self, obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Action> {
        let (shape, mut action) = convert::float_array(obj, what)?;
        match self.dim {
            Some(d) if shape != [d] => {
                return Err(UailError::new_err(format!(
                    "{what} must have shape ({d},), got {shape:?}"
                )))
            }
            None if shape.len() != 1 => {
                return Err(UailError::new_err(format!(
                    "{what} must be 1-D, got shape {shape:?}"
                )))
            }
            _ => {}
        }
        if self.dim.is_some() {
            // A UailError like the collector's own check of the action.
            convert::check_finite(what, &action)
                .map_err(|e| UailError::new_err(e.value(obj.py()).to_string()))?;
        }
        if let Some((lo, hi)) = self.clip {
            // NaN stays NaN, for the collector to report.
            for v in &mut action {
                *v = v.clamp(lo, hi);
            }
        }
        Ok(action)
    }
}

/// Whether `obj` is one number (a Python or numpy scalar).
fn is_scalar(obj: &Bound<'_, PyAny>) -> bool {
    convert::float_array(obj, "").is_ok_and(|(shape, _)| shape.is_empty())
}

/// A policy's return value: an action, or `(action, samples)`. A tuple of
/// two numbers is an action (`(steer, throttle)`), not a pair.
pub fn policy_output(
    out: &Bound<'_, PyAny>,
    spec: &ActionSpec,
) -> PyResult<(Action, Option<Samples>)> {
    if let Ok(t) = out.cast::<PyTuple>() {
        if t.len() == 2 && !(is_scalar(&t.get_item(0)?) && is_scalar(&t.get_item(1)?)) {
            let action = spec.action(&t.get_item(0)?, "policy action (of (action, samples))")?;
            let samples = samples_from(&t.get_item(1)?)?;
            if samples.dim() != action.len() {
                return Err(UailError::new_err(format!(
                    "the policy's samples must have shape (N, {}) like its action, got {} columns",
                    action.len(),
                    samples.dim()
                )));
            }
            return Ok((action, Some(samples)));
        }
    }
    Ok((spec.action(out, "policy action")?, None))
}

/// A Python callable `policy(obs) -> action` or `-> (action, samples)`; its
/// `reset(seed)` method, when present, is called at each episode's start.
pub struct PyPolicy {
    callback: Py<PyAny>,
    stash: Stash,
    errors: CallbackError,
    spec: ActionSpec,
}

impl PyPolicy {
    pub fn new(callback: Py<PyAny>, errors: CallbackError) -> Self {
        PyPolicy {
            callback,
            stash: Stash::default(),
            errors,
            spec: ActionSpec::default(),
        }
    }

    /// Refuses actions of another length than `dim`, or with NaN or infinity.
    pub fn with_dim(mut self, dim: usize) -> Self {
        self.spec.dim = Some(dim);
        self
    }

    /// Reads actions as `spec` says.
    pub fn with_spec(mut self, spec: ActionSpec) -> Self {
        self.spec = spec;
        self
    }

    /// Where the samples a policy returned with its action wait for the estimator.
    pub fn stash(&self) -> Stash {
        Rc::clone(&self.stash)
    }

    /// The Python callable, for an estimator that asks it for (action, samples).
    pub fn callback(&self, py: Python<'_>) -> Py<PyAny> {
        self.callback.clone_ref(py)
    }
}

impl Policy for PyPolicy {
    fn reset(&mut self, seed: u64) {
        Python::attach(|py| {
            let cb = self.callback.bind(py);
            if let Ok(true) = cb.hasattr("reset") {
                if let Err(e) = cb.call_method1("reset", (seed,)) {
                    self.errors.keep(e, "policy's reset");
                }
            }
        });
        self.stash.borrow_mut().take();
    }

    fn act(&mut self, observation: &Observation) -> Result<Action> {
        self.errors.check()?;
        Python::attach(|py| -> PyResult<Action> {
            let obs = convert::observation(py, observation)?;
            let out = self.callback.bind(py).call1((obs,))?;
            let (action, samples) = policy_output(&out, &self.spec)?;
            if samples.is_some() {
                *self.stash.borrow_mut() = samples;
            }
            Ok(action)
        })
        .map_err(|e| self.errors.keep(e, "policy"))
    }
}

/// Samples for the gate: from a `sampler(obs) -> (N, A)` callable, or the
/// samples the policy returned with its action.
pub struct PyEstimator {
    sampler: Option<Py<PyAny>>,
    stash: Stash,
    errors: CallbackError,
    last_n: usize,
    /// The policy, asked for `(action, samples)` when the collector draws the
    /// samples before it asks for the action (one draw per frame).
    policy: Option<Py<PyAny>>,
    /// The action that came with the last samples.
    drawn: RefCell<Option<Action>>,
    /// What the policy's actions and the samples must be.
    spec: ActionSpec,
}

impl PyEstimator {
    pub fn new(sampler: Option<Py<PyAny>>, stash: Stash, errors: CallbackError) -> Self {
        PyEstimator {
            sampler,
            stash,
            errors,
            last_n: 0,
            policy: None,
            drawn: RefCell::new(None),
            spec: ActionSpec::default(),
        }
    }

    /// Refuses samples of another action length than `dim`.
    pub fn with_dim(mut self, dim: usize) -> Self {
        self.spec.dim = Some(dim);
        self
    }

    /// Reads the policy's actions as `spec` says.
    pub fn with_spec(mut self, spec: ActionSpec) -> Self {
        self.spec = spec;
        self
    }

    fn check(&self, samples: Samples) -> PyResult<Samples> {
        match self.spec.dim {
            Some(d) if samples.dim() != d => Err(UailError::new_err(format!(
                "samples must have shape (N, {d}) like the actions, got {} columns",
                samples.dim()
            ))),
            _ => Ok(samples),
        }
    }

    /// Samples from the policy's own `(action, samples)` return value.
    pub fn with_policy(mut self, policy: Py<PyAny>) -> Self {
        self.policy = Some(policy);
        self
    }

    fn ask_policy(&self, observation: &Observation) -> Result<Option<Samples>> {
        let Some(cb) = &self.policy else {
            return Ok(None);
        };
        let drawn = Python::attach(|py| -> PyResult<Option<(Action, Samples)>> {
            let obs = convert::observation(py, observation)?;
            let out = cb.bind(py).call1((obs,))?;
            match policy_output(&out, &self.spec)? {
                (action, Some(samples)) => Ok(Some((action, self.check(samples)?))),
                (_, None) => Ok(None),
            }
        })
        .map_err(|e| self.errors.keep(e, "policy"))?;
        Ok(drawn.map(|(action, samples)| {
            *self.drawn.borrow_mut() = Some(action);
            samples
        }))
    }
}

impl UncertaintyEstimator for PyEstimator {
    fn num_samples(&self) -> usize {
        self.last_n
    }

    fn sample(&mut self, observation: &Observation, _rng: &mut UailRng) -> Result<Samples> {
        self.errors.check()?;
        let samples = match &self.sampler {
            Some(cb) => Python::attach(|py| -> PyResult<Samples> {
                let obs = convert::observation(py, observation)?;
                self.check(samples_from(&cb.bind(py).call1((obs,))?)?)
            })
            .map_err(|e| self.errors.keep(e, "sampler"))?,
            None => match self.stash.borrow_mut().take() {
                Some(samples) => Some(samples),
                None => self.ask_policy(observation)?,
            }
            .ok_or_else(|| {
                Error::Inconsistent(
                    "the gate uses uncertainty: pass sampler=, or let the policy return (action, samples)"
                        .into(),
                )
            })?,
        };
        self.last_n = samples.len();
        Ok(samples)
    }

    fn action_from_samples(&self, _samples: &Samples) -> Option<Result<Vec<f32>>> {
        self.drawn.borrow_mut().take().map(Ok)
    }
}

/// The driving environment as the collector sees it.
pub struct CollectEnv {
    sim: Sim,
}

impl Environment for CollectEnv {
    fn action_dim(&self) -> usize {
        2
    }

    fn reset(&mut self, seed: u64) -> Result<Observation> {
        self.sim.reset_exact(seed, None, None)?;
        Ok(self.sim.observation.clone())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        self.sim.step_raw(action)
    }

    fn clip_action(&self, action: &mut [f32]) {
        self.sim.env.clip_action(action)
    }
}

/// The bundled expert, or a Python callable `expert(obs, info) -> action`
/// whose `info` holds the bundled expert's action, the command and the pose.
pub enum AnyExpert {
    Bundled(Box<DriveExpert>),
    Python(Py<PyAny>, CallbackError),
}

impl Expert<CollectEnv> for AnyExpert {
    fn reset(&mut self, seed: u64) {
        match self {
            AnyExpert::Bundled(x) => x.reset(seed),
            AnyExpert::Python(cb, errors) => Python::attach(|py| {
                let cb = cb.bind(py);
                if let Ok(true) = cb.hasattr("reset") {
                    if let Err(e) = cb.call_method1("reset", (seed,)) {
                        errors.keep(e, "expert's reset");
                    }
                }
            }),
        }
    }

    fn act(&mut self, env: &CollectEnv) -> Result<Action> {
        match self {
            AnyExpert::Bundled(x) => x.act(&env.sim.env),
            AnyExpert::Python(cb, errors) => Python::attach(|py| -> PyResult<Action> {
                errors.check().map_err(crate::to_py)?;
                let obs = convert::observation(py, &env.sim.observation)?;
                let info = PyDict::new(py);
                info.set_item(
                    "expert_action",
                    PyArray1::from_slice(py, &env.sim.last.expert_action),
                )?;
                info.set_item("command", env.sim.observation.command)?;
                info.set_item("pose", env.sim.pose())?;
                let out = cb.bind(py).call1((obs, info))?;
                // Clipped to the action space as the car clips it, so the
                // label and `executed` are what was executed.
                ActionSpec::DRIVE.action(&out, "expert action")
            })
            .map_err(|e| errors.keep(e, "expert")),
        }
    }

    fn on_control_change(&mut self, in_control: bool) {
        match self {
            AnyExpert::Bundled(x) => x.on_control_change(in_control),
            AnyExpert::Python(cb, errors) => Python::attach(|py| {
                let cb = cb.bind(py);
                if let Ok(true) = cb.hasattr("on_control_change") {
                    if let Err(e) = cb.call_method1("on_control_change", (in_control,)) {
                        errors.keep(e, "expert's on_control_change");
                    }
                }
            }),
        }
    }
}

/// Ends the collection after episode `end` (exclusive) and numbers episodes
/// by their index, so that a shard's episodes carry the ids a single run
/// would give them.
struct ShardSink<'a> {
    writer: &'a mut DatasetWriter,
    first: usize,
    end: Option<usize>,
    reached: bool,
}

impl EpisodeSink for ShardSink<'_> {
    fn next_episode_id(&self) -> u64 {
        self.writer.next_episode_id().max(self.first as u64)
    }

    fn accept(&mut self, episode: Episode, progress: &RoundStats) -> Result<()> {
        self.writer.accept(episode, progress)?;
        if self.end.is_some_and(|e| progress.episodes >= e) {
            self.reached = true;
            return Err(Error::State("episode budget reached".into()));
        }
        Ok(())
    }
}

/// Runs one round of collection (or one shard of it) into the dataset
/// directory `out`; returns the round's statistics as JSON.
#[pyfunction]
#[pyo3(signature = (env_spec, out, policy, gate, *, expert=None, sampler=None, score=None, seed=0, round=0, frames=None, labels=None, episodes=None, first_episode=0, max_episode_steps=None, collection=None))]
#[allow(clippy::too_many_arguments)]
fn collect(
    py: Python<'_>,
    env_spec: &str,
    out: PathBuf,
    policy: Py<PyAny>,
    gate: &Bound<'_, Gate>,
    expert: Option<Py<PyAny>>,
    sampler: Option<Py<PyAny>>,
    score: Option<PyRef<'_, Score>>,
    seed: u64,
    round: usize,
    frames: Option<usize>,
    labels: Option<usize>,
    episodes: Option<usize>,
    first_episode: usize,
    max_episode_steps: Option<usize>,
    collection: Option<&str>,
) -> PyResult<String> {
    if frames.is_none() && episodes.is_none() && labels.is_none() {
        return Err(UailError::new_err(
            "give a budget: frames=, labels= and/or episodes=",
        ));
    }
    if episodes == Some(0) {
        return Err(UailError::new_err("episodes must be >= 1"));
    }
    let budget = Budget {
        labels,
        frames: frames.unwrap_or(usize::MAX),
        max_episode_steps,
    };
    budget.validate().py_err()?;
    let spec = parse_spec(env_spec)?;
    let template = SimTemplate::new(&spec).py_err()?;
    let mut env = CollectEnv {
        sim: template.build().py_err()?,
    };
    let errors = CallbackError::default();
    let mut expert = match expert {
        None => AnyExpert::Bundled(Box::new(
            DriveExpert::new(env.sim.expert_config()).py_err()?,
        )),
        Some(cb) => AnyExpert::Python(cb, errors.clone()),
    };
    // The policy's actions are clipped to [-1, 1] as the car clips them, so
    // that the dataset's `executed` is what was executed.
    let mut policy = PyPolicy::new(policy, errors.clone()).with_spec(ActionSpec::DRIVE);
    let callback = policy.callback(py);
    // The samples (a sampler's or the policy's) must be of 2-D actions.
    let mut estimator = PyEstimator::new(sampler, policy.stash(), errors.clone())
        .with_policy(callback)
        .with_spec(ActionSpec {
            dim: Some(2),
            ..ActionSpec::DRIVE
        });
    let mut gate = borrow_gate(gate)?;
    let uses = gate.gate().uses_uncertainty();
    if uses && score.is_none() {
        return Err(UailError::new_err(format!(
            "gate `{}` uses uncertainty: pass score= (for example uail.scores.PaperScore())",
            gate.gate().name()
        )));
    }
    let mut writer = DatasetWriter::create(&out).py_err()?;
    if let Some(c) = collection {
        let value: serde_json::Value = serde_json::from_str(c)
            .map_err(|e| UailError::new_err(format!("collection metadata: {e}")))?;
        writer.set_collection(value).py_err()?;
    }
    let mut sink = ShardSink {
        writer: &mut writer,
        first: first_episode,
        end: episodes.map(|n| first_episode + n),
        reached: false,
    };
    let progress = RoundStats {
        round,
        episodes: first_episode,
        ..RoundStats::default()
    };
    let score_ref = score.as_ref().map(|s| &*s.inner);
    let uncertainty = match (uses, score_ref) {
        (true, Some(s)) => Some((
            &mut estimator as &mut dyn UncertaintyEstimator,
            s as &dyn uail::uncertainty::UncertaintyScore,
        )),
        _ => None,
    };
    gate.touch();
    let result = Collector::new(&mut env, &mut expert).resume(
        &mut policy,
        uncertainty,
        gate.gate(),
        &budget,
        seed,
        progress,
        &mut sink,
    );
    let reached = sink.reached;
    let stats = match result {
        Err(_) if reached && errors.0.borrow().is_none() => {
            // Stopped by the episode budget: the last progress recorded.
            writer
                .manifest()
                .progress
                .iter()
                .find(|p| p.round == round)
                .cloned()
                .unwrap_or_default()
        }
        other => errors.raise_or(py, other)?,
    };
    serde_json::to_string(&stats).map_err(|e| UailError::new_err(e.to_string()))
}

/// Merges shard datasets (in order) into a new dataset `out`; the episodes
/// keep their ids, the statistics of each round are summed (with the shards'
/// episode offsets removed). Returns the merged statistics as JSON.
#[pyfunction]
#[pyo3(signature = (shards, out, first_episodes, collection=None))]
fn merge(
    py: Python<'_>,
    shards: Vec<PathBuf>,
    out: PathBuf,
    first_episodes: Vec<usize>,
    collection: Option<&str>,
) -> PyResult<String> {
    if shards.len() != first_episodes.len() || shards.is_empty() {
        return Err(UailError::new_err(
            "merge needs one first episode per shard and at least one shard",
        ));
    }
    py.detach(|| -> Result<String> {
        let mut totals: Vec<RoundStats> = Vec::new();
        let mut all = Vec::new();
        for (dir, &first) in shards.iter().zip(&first_episodes) {
            let manifest = uail::dataset::Manifest::load(dir)?;
            for p in &manifest.progress {
                let mut p = p.clone();
                p.episodes = p.episodes.saturating_sub(first);
                match totals.iter_mut().find(|t| t.round == p.round) {
                    Some(t) => t.accumulate(&p),
                    None => totals.push(p),
                }
            }
            all.push(Dataset::load(dir)?);
        }
        let mut writer = DatasetWriter::create(&out)?;
        if let Some(c) = collection {
            let value: serde_json::Value =
                serde_json::from_str(c).map_err(|e| Error::json("collection metadata", e))?;
            writer.set_collection(value)?;
        }
        // Episodes first, then each round's totals: a statistics record may
        // count no more than the episodes already listed.
        for dataset in &all {
            for episode in dataset.episodes() {
                writer.append(episode)?;
            }
        }
        for total in &totals {
            writer.record_progress(total)?;
        }
        writer.finish()?;
        serde_json::to_string(&totals).map_err(|e| Error::json("the round totals", e))
    })
    .py_err()
}

/// A dataset directory as numpy arrays: a list of episode dicts.
#[pyfunction]
fn load_dataset<'py>(py: Python<'py>, dir: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let (dataset, manifest) = py
        .detach(|| -> Result<_> {
            Ok((Dataset::load(&dir)?, uail::dataset::Manifest::load(&dir)?))
        })
        .py_err()?;
    let episodes = pyo3::types::PyList::empty(py);
    for e in dataset.episodes() {
        let d = PyDict::new(py);
        let t = e.frames.len();
        let f = dataset.feature_dim().unwrap_or(0);
        let a = dataset.action_dim().unwrap_or(0);
        let mut obs = Vec::with_capacity(t * f);
        let mut labels = Vec::with_capacity(t * a);
        let mut executed = Vec::with_capacity(t * a);
        let mut controller = Vec::with_capacity(t);
        let mut uncertainty = Vec::with_capacity(t);
        let mut steps = Vec::with_capacity(t);
        let mut commands = Vec::with_capacity(t);
        for fr in &e.frames {
            obs.extend_from_slice(&fr.observation.features);
            labels.extend_from_slice(&fr.label);
            executed.extend_from_slice(&fr.executed);
            controller.push(u8::from(
                fr.controller == uail::aggregation::Controller::Expert,
            ));
            uncertainty.push(fr.uncertainty.unwrap_or(f64::NAN));
            steps.push(fr.step as u64);
            commands.push(fr.observation.command);
        }
        d.set_item("id", e.id)?;
        d.set_item("round", e.round)?;
        d.set_item("seed", e.seed)?;
        d.set_item("visited", e.visited)?;
        d.set_item("infractions", e.infractions)?;
        d.set_item("end", e.end.name())?;
        d.set_item("observations", PyArray1::from_vec(py, obs).reshape([t, f])?)?;
        d.set_item("labels", PyArray1::from_vec(py, labels).reshape([t, a])?)?;
        d.set_item(
            "executed",
            PyArray1::from_vec(py, executed).reshape([t, a])?,
        )?;
        d.set_item("expert_in_control", PyArray1::from_vec(py, controller))?;
        d.set_item("uncertainty", PyArray1::from_vec(py, uncertainty))?;
        d.set_item("steps", PyArray1::from_vec(py, steps))?;
        d.set_item("commands", PyArray1::from_vec(py, commands))?;
        episodes.append(d)?;
    }
    let result = PyDict::new(py);
    result.set_item("episodes", episodes)?;
    result.set_item(
        "progress",
        serde_json::to_string(&manifest.progress).map_err(|e| UailError::new_err(e.to_string()))?,
    )?;
    Ok(result.into_any())
}

/// What a dataset directory holds per part and in total (the crate's
/// `DatasetSummary`, what `uail inspect --json` prints), as JSON.
#[pyfunction]
fn dataset_summary(py: Python<'_>, dir: PathBuf) -> PyResult<String> {
    py.detach(|| -> Result<String> {
        let dataset = Dataset::load(&dir)?;
        let summary = uail::dataset::DatasetSummary::of(&dataset);
        serde_json::to_string(&summary).map_err(|e| Error::json("the dataset summary", e))
    })
    .py_err()
}

use numpy::PyArrayMethods;

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(collect, m)?)?;
    m.add_function(wrap_pyfunction!(merge, m)?)?;
    m.add_function(wrap_pyfunction!(load_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(dataset_summary, m)?)?;
    Ok(())
}
