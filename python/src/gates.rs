//! Gates and scores on numpy arrays (`uail.gates`, `uail.scores` wrap them).

use numpy::PyArray1;
use pyo3::exceptions::PyValueError;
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
use crate::{convert, IntoPy, UailError};

fn config<T: for<'de> Deserialize<'de>>(kind: &str, json: &str) -> PyResult<T> {
    serde_json::from_str(json).map_err(|e| UailError::new_err(format!("{kind} parameters: {e}")))
}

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

/// Builds a gate from its kind and JSON parameters.
pub fn build_gate(kind: &str, json: &str) -> PyResult<Box<dyn AggregationPolicy + Send>> {
    Ok(match kind {
        "bc" => {
            if !json_is_empty(json) {
                return Err(UailError::new_err("bc takes no parameters"));
            }
            Box::new(BehaviorCloning)
        }
        "uail" => Box::new(Uail::new(config::<UailConfig>(kind, json)?).py_err()?),
        "dagger" => {
            let s: DaggerSpec = config(kind, json)?;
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
        "dart" => Box::new(Dart::new(config::<DartNoise>(kind, json)?).py_err()?),
        "safe_dagger" => Box::new(SafeDagger::new(config::<SafeDaggerConfig>(kind, json)?).py_err()?),
        "hg_dagger" => Box::new(HgDagger::new(config::<HgDaggerConfig>(kind, json)?).py_err()?),
        "ensemble_dagger" => {
            Box::new(EnsembleDagger::new(config::<EnsembleDaggerConfig>(kind, json)?).py_err()?)
        }
        "lazy_dagger" => Box::new(LazyDagger::new(config::<LazyDaggerConfig>(kind, json)?).py_err()?),
        "thrifty_dagger" => {
            Box::new(ThriftyDagger::new(config::<ThriftyDaggerConfig>(kind, json)?).py_err()?)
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
            "controller must be `agent` or `expert`, got `{other}`"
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

impl Gate {
    /// The library's gate (the lock is never contended: methods hold `&mut`).
    pub(crate) fn gate(&mut self) -> &mut (dyn AggregationPolicy + Send) {
        self.inner
            .get_mut()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .as_mut()
    }
}

#[pymethods]
impl Gate {
    /// A gate of `kind` with JSON parameters.
    #[new]
    fn new(kind: &str, config_json: &str) -> PyResult<Self> {
        Ok(Gate {
            inner: std::sync::Mutex::new(build_gate(kind, config_json)?),
            rng: rng_from_seed(0x5EED),
            step: 0,
            previous: None,
            round: 0,
        })
    }

    #[getter]
    fn name(&mut self) -> String {
        self.gate().name().to_string()
    }

    #[getter]
    fn uses_uncertainty(&mut self) -> bool {
        self.gate().uses_uncertainty()
    }

    /// Starts an episode: clears the gate's windows and hysteresis, resets the
    /// frame counter and seeds the random stream as the collector does
    /// (`seed ^ 0x5EED`).
    fn begin_episode(&mut self, seed: u64) {
        self.gate().begin_episode(seed);
        self.rng = rng_from_seed(seed ^ 0x5EED);
        self.step = 0;
        self.previous = None;
    }

    /// Decides one frame; returns `(controller, label, perturbation)`.
    #[pyo3(signature = (agent_action, expert_action, *, observation=None, command=0, samples=None, score=None, step=None, round=None, previous=None))]
    #[allow(clippy::too_many_arguments)]
    fn decide<'py>(
        &mut self,
        py: Python<'py>,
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
        if let Some(s) = score {
            if !s.is_finite() {
                return Err(PyValueError::new_err(format!(
                    "score must be finite, got {s}"
                )));
            }
        }
        let uses = self.gate().uses_uncertainty();
        let uncertainty = match (&samples, score) {
            (Some(samples), Some(score)) => Some(FrameUncertainty { samples, score }),
            _ if !uses => None,
            (None, _) => {
                return Err(UailError::new_err(format!(
                    "gate `{}` uses uncertainty: pass samples= (N, action_dim) and score=",
                    self.gate().name()
                )))
            }
            (_, None) => {
                return Err(UailError::new_err(format!(
                    "gate `{}` uses uncertainty: pass score= (for example uail.scores.PaperScore().score(samples, previous))",
                    self.gate().name()
                )))
            }
        };
        let previous = match previous {
            Some(p) => Some(parse_controller(p)?),
            None if step == Some(0) => None,
            None => self.previous,
        };
        let episode_step = step.unwrap_or(self.step);
        let input = GateInput {
            round: round.unwrap_or(self.round),
            episode_step,
            observation: &observation,
            agent_action: &agent,
            expert_action: &expert,
            uncertainty,
            previous,
        };
        let gate = self
            .inner
            .get_mut()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        let decision = gate.decide(&input, &mut self.rng).py_err()?;
        self.previous = Some(decision.controller);
        self.step = episode_step + 1;
        Ok((
            controller_name(decision.controller),
            decision.label,
            decision.perturbation.map(|p| PyArray1::from_vec(py, p)),
        ))
    }

    /// Tells the gate what the executed frame led to.
    #[pyo3(signature = (executed, *, terminated=false, truncated=false, infractions=Vec::new(), progress_m=0.0, goal_reached=false))]
    fn observe(
        &mut self,
        executed: &Bound<'_, PyAny>,
        terminated: bool,
        truncated: bool,
        infractions: Vec<String>,
        progress_m: f64,
        goal_reached: bool,
    ) -> PyResult<()> {
        let (_, executed) = convert::float_array(executed, "executed")?;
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
        self.gate().observe(&StepFeedback {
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
        &mut self,
        py: Python<'_>,
        observations: &Bound<'_, PyAny>,
        labels: &Bound<'_, PyAny>,
        policy: Py<PyAny>,
        sampler: Option<Py<PyAny>>,
        score: Option<PyRef<'_, Score>>,
        round: usize,
        seed: u64,
    ) -> PyResult<()> {
        let (oshape, obs) = convert::float_array(observations, "observations")?;
        let (lshape, lab) = convert::float_array(labels, "labels")?;
        if oshape.len() != 2 || lshape.len() != 2 || oshape[0] != lshape[0] || oshape[0] == 0 {
            return Err(PyValueError::new_err(format!(
                "observations (n, F) and labels (n, A) need one n >= 1, got {oshape:?} and {lshape:?}"
            )));
        }
        let (f, a) = (oshape[1], lshape[1]);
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
        let mut policy = PyPolicy::new(policy, errors.clone());
        let mut estimator =
            sampler.map(|s| PyEstimator::new(Some(s), policy.stash(), errors.clone()));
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
        let result = self.gate().prepare_round(context);
        errors.raise_or(py, result)?;
        self.round = round;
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
    /// A score of `kind` with JSON parameters.
    #[new]
    fn new(kind: &str, config_json: &str) -> PyResult<Self> {
        let empty = |k: &str| -> PyResult<()> {
            if json_is_empty(config_json) {
                Ok(())
            } else {
                Err(UailError::new_err(format!("{k} takes no parameters")))
            }
        };
        let inner: Box<dyn UncertaintyScore + Send + Sync> = match kind {
            "paper" => Box::new(PaperScore::new(config::<PaperScoreConfig>(kind, config_json)?).py_err()?),
            "sample_variance" => {
                empty(kind)?;
                Box::new(SampleVariance)
            }
            "ensemble_disagreement" => {
                empty(kind)?;
                Box::new(EnsembleDisagreement)
            }
            "control_deviation" => {
                let s: ControlSpec = config(kind, config_json)?;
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

fn json_is_empty(json: &str) -> bool {
    serde_json::from_str::<serde_json::Map<String, serde_json::Value>>(json)
        .is_ok_and(|m| m.is_empty())
}

/// The sum of the last `window` scores.
#[pyclass(name = "WindowedSum", module = "uail._native")]
pub struct PyWindowedSum {
    inner: WindowedSum,
}

#[pymethods]
impl PyWindowedSum {
    #[new]
    fn new(window: usize) -> PyResult<Self> {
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
