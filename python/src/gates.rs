//! Gates and scores on numpy arrays (`uail.gates`, `uail.scores` wrap them).

use numpy::PyArray1;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use serde::Deserialize;
use uail::aggregation::{
    AggregationPolicy, BehaviorCloning, BetaSchedule, Controller, Dagger, Dart, DartNoise,
    EnsembleDagger, EnsembleDaggerConfig, FrameUncertainty, GateInput, HgDagger, HgDaggerConfig,
    LazyDagger, LazyDaggerConfig, RoundContext, SafeDagger, SafeDaggerConfig, StepFeedback,
    ThriftyDagger, ThriftyDaggerConfig, Uail, UailConfig,
};
use uail::dataset::{Dataset, Episode, Frame};
use uail::env::{Event, InfractionKind, Observation};
use uail::rng::{rng_from_seed, UailRng};
use uail::uncertainty::{
    ControlDeviation, EnsembleDisagreement, PaperScore, PaperScoreConfig, SampleVariance, Samples,
    UncertaintyEstimator, UncertaintyScore, WindowedSum,
};

use crate::collect::{CallbackError, PyEstimator, PyPolicy};
use crate::params::{config, Param};
use crate::{convert, IntoPy, UailError};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DaggerSpec {
    #[serde(default)]
    beta: Option<f64>,
    #[serde(default)]
    agent_share: Option<f64>,
    #[serde(default = "constant")]
    schedule: String,
    #[serde(default)]
    rounds: Option<usize>,
    #[serde(default)]
    p: Option<f64>,
}

fn constant() -> String {
    "constant".into()
}

fn missing(kind: &str, what: &str) -> PyErr {
    UailError::new_err(format!("{kind} needs `{what}`"))
}

/// Fails when `schedule` is given a parameter of another schedule (it would
/// be ignored).
fn only_for(schedule: &str, given: &[(&str, bool)]) -> PyResult<()> {
    match given.iter().find(|(_, set)| *set) {
        Some((name, _)) => Err(UailError::new_err(format!(
            "dagger: `{name}` does not apply to schedule=\"{schedule}\" (constant takes `beta` or `agent_share`, linear `rounds`, exponential `p`)"
        ))),
        None => Ok(()),
    }
}

/// Builds a gate from its kind and parameters (a dict, see [`crate::params`]).
pub fn build_gate(kind: &str, params: &Param) -> PyResult<Box<dyn AggregationPolicy + Send>> {
    Ok(match kind {
        "bc" => {
            if !params.is_empty_map() {
                return Err(UailError::new_err("bc takes no parameters"));
            }
            Box::new(BehaviorCloning)
        }
        "uail" => Box::new(Uail::new(config::<UailConfig>(kind, params)?).py_err()?),
        "dagger" => {
            let s: DaggerSpec = config(kind, params)?;
            let (beta, share) = (s.beta.is_some(), s.agent_share.is_some());
            let (rounds, p) = (s.rounds.is_some(), s.p.is_some());
            match s.schedule.as_str() {
                "constant" => only_for("constant", &[("rounds", rounds), ("p", p)])?,
                "linear" => only_for("linear", &[("beta", beta), ("agent_share", share), ("p", p)])?,
                "exponential" => only_for(
                    "exponential",
                    &[("beta", beta), ("agent_share", share), ("rounds", rounds)],
                )?,
                _ => {}
            }
            let schedule = match s.schedule.as_str() {
                "constant" => {
                    if s.beta.is_some() && s.agent_share.is_some() {
                        return Err(UailError::new_err(
                            "dagger takes `beta` or `agent_share`, not both",
                        ));
                    }
                    let beta = s
                        .beta
                        .or(s.agent_share.map(|a| 1.0 - a))
                        .unwrap_or(0.6);
                    BetaSchedule::Constant(beta)
                }
                "linear" => BetaSchedule::Linear {
                    rounds: s.rounds.ok_or_else(|| missing(kind, "rounds"))?,
                },
                "exponential" => BetaSchedule::Exponential {
                    p: s.p.ok_or_else(|| missing(kind, "p"))?,
                },
                other => {
                    return Err(UailError::new_err(format!(
                        "dagger schedule `{other}` is unknown (constant, linear, exponential)"
                    )))
                }
            };
            if let Some(a) = s.agent_share {
                if !(0.0..=1.0).contains(&a) {
                    return Err(UailError::new_err(format!(
                        "invalid parameter `agent_share` = {a}: must lie in [0, 1]"
                    )));
                }
            }
            Box::new(Dagger::new(schedule).py_err()?)
        }
        "dart" => Box::new(Dart::new(config::<DartNoise>(kind, params)?).py_err()?),
        "safe_dagger" => Box::new(SafeDagger::new(config::<SafeDaggerConfig>(kind, params)?).py_err()?),
        "hg_dagger" => Box::new(HgDagger::new(config::<HgDaggerConfig>(kind, params)?).py_err()?),
        "ensemble_dagger" => {
            Box::new(EnsembleDagger::new(config::<EnsembleDaggerConfig>(kind, params)?).py_err()?)
        }
        "lazy_dagger" => Box::new(LazyDagger::new(config::<LazyDaggerConfig>(kind, params)?).py_err()?),
        "thrifty_dagger" => {
            Box::new(ThriftyDagger::new(config::<ThriftyDaggerConfig>(kind, params)?).py_err()?)
        }
        other => {
            return Err(UailError::new_err(format!(
                "unknown gate `{other}` (bc, uail, dagger, dart, safe_dagger, hg_dagger, ensemble_dagger, lazy_dagger, thrifty_dagger)"
            )))
        }
    })
}

/// `(controller, label, perturbation)`.
type DecisionTuple<'py> = (&'static str, bool, Option<Bound<'py, PyArray1<f32>>>);

/// A gate of the DAgger family with its own random stream and frame counter.
#[pyclass(module = "uail._native")]
pub struct Gate {
    inner: std::sync::Mutex<Box<dyn AggregationPolicy + Send>>,
    rng: UailRng,
    step: usize,
    previous: Option<Controller>,
    round: usize,
    /// The action length of the last decision (what `observe` must get).
    action_dim: Option<usize>,
    /// Whether the gate holds state beyond its parameters (prepared, or in
    /// an episode): a copy then needs the crate's `fork`.
    touched: bool,
}

fn controller_name(c: Controller) -> &'static str {
    match c {
        Controller::Agent => "agent",
        Controller::Expert => "expert",
    }
}

fn parse_controller(name: &str) -> PyResult<Controller> {
    match name {
        "agent" => Ok(Controller::Agent),
        "expert" => Ok(Controller::Expert),
        other => Err(PyValueError::new_err(format!(
            "previous must be `agent` or `expert`, got `{other}`"
        ))),
    }
}

/// Reads an `(N, A)` float array of samples.
pub fn samples_from(obj: &Bound<'_, PyAny>) -> PyResult<Samples> {
    let (shape, values) = convert::float_array(obj, "samples")?;
    if shape.len() != 2 || shape[0] == 0 || shape[1] == 0 {
        return Err(PyValueError::new_err(format!(
            "samples must have shape (N, action_dim) with N >= 1, got {shape:?}"
        )));
    }
    Samples::new(shape[1], values).py_err()
}

/// The error of a gate used while it is already in use: from another
/// thread, or from a callback of the collect or prepare_round running on it.
pub fn gate_busy() -> PyErr {
    PyRuntimeError::new_err(
        "this uail gate is already in use (a collect, prepare_round or decide in progress, on \
         another thread or in a callback of that call): a gate is not thread-safe and not \
         reentrant; give each thread its own gate",
    )
}

/// Borrows the gate mutably, or says it is in use by another thread.
pub fn borrow_gate<'py>(slf: &Bound<'py, Gate>) -> PyResult<PyRefMut<'py, Gate>> {
    slf.try_borrow_mut().map_err(|_| gate_busy())
}

impl Gate {
    /// The library's gate (the lock is never contended: methods hold `&mut`).
    pub(crate) fn gate(&mut self) -> &mut (dyn AggregationPolicy + Send) {
        self.inner
            .get_mut()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .as_mut()
    }

    /// Marks the gate as holding state (the collector ran it).
    pub(crate) fn touch(&mut self) {
        self.touched = true;
    }
}

#[pymethods]
impl Gate {
    /// A gate of `kind` with its parameters (a dict).
    #[new]
    fn new(kind: &str, params: &Bound<'_, PyAny>) -> PyResult<Self> {
        let params = crate::params::from_py(params, "")?;
        Ok(Gate {
            inner: std::sync::Mutex::new(build_gate(kind, &params)?),
            rng: rng_from_seed(0x5EED),
            step: 0,
            previous: None,
            round: 0,
            action_dim: None,
            touched: false,
        })
    }

    #[getter]
    fn name(slf: &Bound<'_, Self>) -> PyResult<String> {
        Ok(borrow_gate(slf)?.gate().name().to_string())
    }

    #[getter]
    fn uses_uncertainty(slf: &Bound<'_, Self>) -> PyResult<bool> {
        Ok(borrow_gate(slf)?.gate().uses_uncertainty())
    }

    /// Whether the gate holds state beyond its parameters.
    #[getter]
    fn touched(slf: &Bound<'_, Self>) -> PyResult<bool> {
        Ok(borrow_gate(slf)?.touched)
    }

    /// A copy with all its state (the crate's `fork`), or `None` where the
    /// crate cannot copy this gate (it keeps state across episodes).
    fn fork(slf: &Bound<'_, Self>) -> PyResult<Option<Gate>> {
        let mut this = borrow_gate(slf)?;
        let Some(inner) = this.gate().fork() else {
            return Ok(None);
        };
        Ok(Some(Gate {
            inner: std::sync::Mutex::new(inner),
            rng: this.rng.clone(),
            step: this.step,
            previous: this.previous,
            round: this.round,
            action_dim: this.action_dim,
            touched: this.touched,
        }))
    }

    /// Starts an episode: clears the gate's windows and hysteresis, resets the
    /// frame counter and seeds the random stream as the collector does
    /// (`seed ^ 0x5EED`).
    fn begin_episode(slf: &Bound<'_, Self>, seed: u64) -> PyResult<()> {
        let mut this = borrow_gate(slf)?;
        this.gate().begin_episode(seed);
        this.rng = rng_from_seed(seed ^ 0x5EED);
        this.step = 0;
        this.previous = None;
        this.action_dim = None;
        this.touched = true;
        Ok(())
    }

    /// Decides one frame; returns `(controller, label, perturbation)`.
    #[pyo3(signature = (agent_action, expert_action, *, observation=None, command=0, samples=None, score=None, step=None, round=None, previous=None))]
    #[allow(clippy::too_many_arguments)]
    fn decide<'py>(
        slf: &Bound<'py, Self>,
        agent_action: &Bound<'py, PyAny>,
        expert_action: &Bound<'py, PyAny>,
        observation: Option<&Bound<'py, PyAny>>,
        command: u8,
        samples: Option<&Bound<'py, PyAny>>,
        score: Option<f64>,
        step: Option<usize>,
        round: Option<usize>,
        previous: Option<&str>,
    ) -> PyResult<DecisionTuple<'py>> {
        let py = slf.py();
        let (ashape, agent) = convert::float_array(agent_action, "agent_action")?;
        let (eshape, expert) = convert::float_array(expert_action, "expert_action")?;
        if ashape.len() != 1 || ashape != eshape {
            return Err(PyValueError::new_err(format!(
                "agent_action and expert_action must be 1-D of one length, got {ashape:?} and {eshape:?}"
            )));
        }
        convert::check_finite("agent_action", &agent)?;
        convert::check_finite("expert_action", &expert)?;
        let observation = match observation {
            Some(o) => convert::observation_from(o, command)?,
            None => Observation {
                command,
                ..Observation::default()
            },
        };
        convert::check_finite("observation", &observation.features)?;
        let samples = samples.map(samples_from).transpose()?;
        if let Some(s) = &samples {
            if s.dim() != agent.len() {
                return Err(PyValueError::new_err(format!(
                    "samples must have shape (N, {}) like the actions, got {} columns",
                    agent.len(),
                    s.dim()
                )));
            }
        }
        if let Some(s) = score {
            if !s.is_finite() {
                return Err(PyValueError::new_err(format!(
                    "score must be finite, got {s}"
                )));
            }
        }
        let mut this = borrow_gate(slf)?;
        let uses = this.gate().uses_uncertainty();
        let uncertainty = match (&samples, score) {
            (Some(samples), Some(score)) => Some(FrameUncertainty { samples, score }),
            _ if !uses => None,
            (None, _) => {
                return Err(UailError::new_err(format!(
                    "gate `{}` uses uncertainty: pass samples= (N, action_dim) and score=",
                    this.gate().name()
                )))
            }
            (_, None) => {
                return Err(UailError::new_err(format!(
                    "gate `{}` uses uncertainty: pass score= (for example uail.scores.PaperScore().score(samples, previous))",
                    this.gate().name()
                )))
            }
        };
        let previous = match previous {
            Some(p) => Some(parse_controller(p)?),
            None if step == Some(0) => None,
            None => this.previous,
        };
        let episode_step = step.unwrap_or(this.step);
        let input = GateInput {
            round: round.unwrap_or(this.round),
            episode_step,
            observation: &observation,
            agent_action: &agent,
            expert_action: &expert,
            uncertainty,
            previous,
        };
        let this = &mut *this;
        this.touched = true;
        let gate = this
            .inner
            .get_mut()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        let decision = gate.decide(&input, &mut this.rng).py_err()?;
        this.previous = Some(decision.controller);
        this.step = episode_step + 1;
        this.action_dim = Some(agent.len());
        Ok((
            controller_name(decision.controller),
            decision.label,
            decision.perturbation.map(|p| PyArray1::from_vec(py, p)),
        ))
    }

    /// Tells the gate what the executed frame led to.
    #[pyo3(signature = (executed, *, terminated=false, truncated=false, infractions=Vec::new(), progress_m=0.0, goal_reached=false))]
    fn observe(
        slf: &Bound<'_, Self>,
        executed: &Bound<'_, PyAny>,
        terminated: bool,
        truncated: bool,
        infractions: Vec<String>,
        progress_m: f64,
        goal_reached: bool,
    ) -> PyResult<()> {
        let (shape, executed) = convert::float_array(executed, "executed")?;
        if shape.len() != 1 || shape[0] == 0 {
            return Err(PyValueError::new_err(format!(
                "executed must be the 1-D executed action, got shape {shape:?}"
            )));
        }
        convert::check_finite("executed", &executed)?;
        if !(progress_m.is_finite() && progress_m >= 0.0) {
            return Err(PyValueError::new_err(format!(
                "progress_m must be a finite number of metres >= 0, got {progress_m}"
            )));
        }
        let mut this = borrow_gate(slf)?;
        match this.action_dim {
            None => {
                return Err(PyValueError::new_err(
                    "observe reports what the frame of the last decide led to: call decide \
                     first in this episode",
                ))
            }
            Some(dim) if dim != executed.len() => {
                return Err(PyValueError::new_err(format!(
                    "executed must have shape ({dim},) like the actions of the last decide, got {shape:?}"
                )));
            }
            Some(_) => {}
        }
        let mut events: Vec<Event> = infractions
            .into_iter()
            .map(|k| {
                Event::Infraction(match k.as_str() {
                    "collision" => InfractionKind::Collision,
                    "offroad" => InfractionKind::Offroad,
                    "opposite_lane" => InfractionKind::OppositeLane,
                    "red_light" => InfractionKind::RedLight,
                    "pedestrian_collision" => InfractionKind::PedestrianCollision,
                    _ => InfractionKind::Other(k),
                })
            })
            .collect();
        if progress_m > 0.0 {
            events.push(Event::Progress { meters: progress_m });
        }
        if goal_reached {
            events.push(Event::GoalReached);
        }
        this.touched = true;
        this.gate().observe(&StepFeedback {
            executed: &executed,
            events: &events,
            terminated,
            truncated,
        });
        Ok(())
    }

    /// Prepares a round from the aggregated data (`observations` (n, F),
    /// `labels` (n, A)), the round's policy (a callable) and optionally its
    /// sampler and score (SafeDAgger, LazyDAgger fit their classifier here,
    /// ThriftyDAgger calibrates, DAgger moves its β).
    #[pyo3(signature = (observations, labels, policy, *, sampler=None, score=None, round=0, seed=0))]
    #[allow(clippy::too_many_arguments)]
    fn prepare_round(
        slf: &Bound<'_, Self>,
        observations: &Bound<'_, PyAny>,
        labels: &Bound<'_, PyAny>,
        policy: Py<PyAny>,
        sampler: Option<Py<PyAny>>,
        score: Option<PyRef<'_, Score>>,
        round: usize,
        seed: u64,
    ) -> PyResult<()> {
        let py = slf.py();
        let (oshape, obs) = convert::float_array(observations, "observations")?;
        let (lshape, lab) = convert::float_array(labels, "labels")?;
        if oshape.len() != 2 || lshape.len() != 2 || oshape[0] != lshape[0] || oshape[0] == 0 {
            return Err(PyValueError::new_err(format!(
                "observations (n, F) and labels (n, A) need one n >= 1, got {oshape:?} and {lshape:?}"
            )));
        }
        convert::check_finite("observations", &obs)?;
        convert::check_finite("labels", &lab)?;
        let (f, a) = (oshape[1], lshape[1]);
        if a == 0 {
            return Err(PyValueError::new_err(
                "labels (n, A) need A >= 1 action components",
            ));
        }
        let mut episode = Episode::new(0);
        for i in 0..oshape[0] {
            episode.push(Frame::expert(
                Observation::from_features(obs[i * f..(i + 1) * f].to_vec()),
                lab[i * a..(i + 1) * a].to_vec(),
                i,
            ));
        }
        let dataset = Dataset::from_episodes([episode]).py_err()?;
        let errors = CallbackError::default();
        // The policy's and the sampler's outputs are checked against the
        // labels' length (and for NaN) before the gate learns from them.
        let mut policy = PyPolicy::new(policy, errors.clone()).with_dim(a);
        let mut estimator =
            sampler.map(|s| PyEstimator::new(Some(s), policy.stash(), errors.clone()).with_dim(a));
        let mut this = borrow_gate(slf)?;
        let context = RoundContext {
            round,
            dataset: &dataset,
            policy: &mut policy,
            estimator: estimator
                .as_mut()
                .map(|e| e as &mut dyn UncertaintyEstimator),
            score: score.as_ref().map(|s| &*s.inner as &dyn UncertaintyScore),
            seed,
        };
        let result = this.gate().prepare_round(context);
        errors.raise_or(py, result)?;
        this.round = round;
        this.touched = true;
        Ok(())
    }
}

/// An uncertainty score.
#[pyclass(module = "uail._native")]
pub struct Score {
    pub(crate) inner: Box<dyn UncertaintyScore + Send + Sync>,
    name: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ControlSpec {
    #[serde(default)]
    control: usize,
}

#[pymethods]
impl Score {
    /// A score of `kind` with its parameters (a dict).
    #[new]
    fn new(kind: &str, params: &Bound<'_, PyAny>) -> PyResult<Self> {
        let params = crate::params::from_py(params, "")?;
        let empty = |k: &str| -> PyResult<()> {
            if params.is_empty_map() {
                Ok(())
            } else {
                Err(UailError::new_err(format!("{k} takes no parameters")))
            }
        };
        let inner: Box<dyn UncertaintyScore + Send + Sync> = match kind {
            "paper" => Box::new(PaperScore::new(config::<PaperScoreConfig>(kind, &params)?).py_err()?),
            "sample_variance" => {
                empty(kind)?;
                Box::new(SampleVariance)
            }
            "ensemble_disagreement" => {
                empty(kind)?;
                Box::new(EnsembleDisagreement)
            }
            "control_deviation" => {
                let s: ControlSpec = config(kind, &params)?;
                Box::new(ControlDeviation::new(s.control))
            }
            other => {
                return Err(UailError::new_err(format!(
                    "unknown score `{other}` (paper, sample_variance, control_deviation, ensemble_disagreement)"
                )))
            }
        };
        Ok(Score {
            inner,
            name: kind.to_string(),
        })
    }

    #[getter]
    fn name(&self) -> String {
        self.name.clone()
    }

    /// The score of `samples` (N, A), given the previous step's samples.
    #[pyo3(signature = (samples, previous=None))]
    fn score(
        &self,
        samples: &Bound<'_, PyAny>,
        previous: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<f64> {
        let current = samples_from(samples)?;
        let previous = previous.map(samples_from).transpose()?;
        self.inner.score(&current, previous.as_ref()).py_err()
    }
}

/// The sum of the last `window` scores.
#[pyclass(name = "WindowedSum", module = "uail._native")]
pub struct PyWindowedSum {
    inner: WindowedSum,
}

#[pymethods]
impl PyWindowedSum {
    #[new]
    fn new(window: &Bound<'_, PyAny>) -> PyResult<Self> {
        let window = convert::uint(window, "window", usize::MAX as u64)? as usize;
        Ok(PyWindowedSum {
            inner: WindowedSum::new(window).py_err()?,
        })
    }

    /// Adds a score; returns the sum over the window.
    fn push(&mut self, score: f64) -> PyResult<f64> {
        self.inner.push(score).py_err()
    }

    /// The current sum.
    fn sum(&self) -> f64 {
        self.inner.sum()
    }

    /// Empties the window (at an episode's start).
    fn clear(&mut self) {
        self.inner.clear()
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Gate>()?;
    m.add_class::<Score>()?;
    m.add_class::<PyWindowedSum>()?;
    Ok(())
}
