//! The single environment's native core (`uail.envs.DriveEnv` wraps it).

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::sim::{parse_weathers, Sim, SimSpec, SimTemplate, INFRACTIONS};
use crate::{convert, IntoPy, UailError};

/// Parses the JSON of an environment's keyword arguments.
pub fn parse_spec(spec_json: &str) -> PyResult<SimSpec> {
    serde_json::from_str(spec_json)
        .map_err(|e| UailError::new_err(format!("environment keyword arguments: {e}")))
}

/// `(obs, reward, terminated, truncated, info)`.
type StepTuple<'py> = (Bound<'py, PyAny>, f64, bool, bool, Bound<'py, PyDict>);

/// One driving environment.
#[pyclass(module = "uail._native")]
pub struct DriveCore {
    template: SimTemplate,
    sim: Sim,
}

/// The info dict of the current state.
pub fn info<'py>(py: Python<'py>, sim: &Sim, reset: bool) -> PyResult<Bound<'py, PyDict>> {
    let last = &sim.last;
    let d = PyDict::new(py);
    d.set_item("command", last.command)?;
    d.set_item(
        "expert_action",
        PyArray1::from_slice(py, &last.expert_action),
    )?;
    if reset {
        d.set_item("seed", last.seed)?;
        d.set_item("case", last.case)?;
        d.set_item("weather", last.weather.name())?;
    } else {
        d.set_item("progress_m", last.progress_m)?;
        d.set_item("goal_reached", last.goal)?;
        let mut kinds: Vec<&str> = Vec::new();
        for (k, &n) in INFRACTIONS.iter().zip(&last.infractions) {
            for _ in 0..n {
                kinds.push(k);
            }
        }
        kinds.extend(last.other.iter().map(String::as_str));
        d.set_item("infractions", PyTuple::new(py, kinds)?)?;
    }
    Ok(d)
}

#[pymethods]
impl DriveCore {
    /// Builds the environment from the JSON of its keyword arguments.
    #[new]
    fn new(spec_json: &str) -> PyResult<Self> {
        let spec = parse_spec(spec_json)?;
        let template = SimTemplate::new(&spec).py_err()?;
        let sim = template.build().py_err()?;
        Ok(DriveCore { template, sim })
    }

    /// Length of the feature vector.
    #[getter]
    fn feature_dim(&self) -> usize {
        self.template.feature_dim()
    }

    /// Whether observations carry a camera image.
    #[getter]
    fn camera(&self) -> bool {
        self.template.camera()
    }

    /// Number of suite cases (0 for random routes).
    #[getter]
    fn num_cases(&self) -> usize {
        self.template.num_cases()
    }

    /// Starts an episode: `seed` starts a new seed sequence, `None` continues it.
    #[pyo3(signature = (seed=None, case=None, weather=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
        case: Option<usize>,
        weather: Option<&str>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyDict>)> {
        let weather = match weather {
            None => None,
            Some(name) => {
                let ws = parse_weathers(name).py_err()?;
                if ws.len() != 1 {
                    return Err(UailError::new_err(format!(
                        "options['weather'] must name one weather, got the set `{name}`"
                    )));
                }
                Some(ws[0])
            }
        };
        self.sim.reset(seed, case, weather).py_err()?;
        Ok((
            convert::observation(py, &self.sim.observation)?,
            info(py, &self.sim, true)?,
        ))
    }

    /// One control step; returns `(obs, reward, terminated, truncated, info)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<StepTuple<'py>> {
        let a = convert::action(action, 2)?;
        self.sim.step(&a).py_err()?;
        let last = &self.sim.last;
        Ok((
            convert::observation(py, &self.sim.observation)?,
            last.reward,
            last.terminated,
            last.truncated,
            info(py, &self.sim, false)?,
        ))
    }

    /// The bird's-eye view as a `(64·scale, 64·scale, 3)` uint8 array.
    #[pyo3(signature = (scale=4))]
    fn render<'py>(&mut self, py: Python<'py>, scale: usize) -> PyResult<Bound<'py, PyAny>> {
        if !(1..=16).contains(&scale) {
            return Err(UailError::new_err(format!(
                "render scale must lie in [1, 16], got {scale}"
            )));
        }
        let side = 64 * scale;
        let bytes = self.sim.render(scale);
        Ok(PyArray1::from_vec(py, bytes)
            .reshape([side, side, 3])?
            .into_any())
    }

    /// Ego `[x, y, heading, speed]` (privileged state, for tests and plots).
    fn pose(&self) -> [f64; 4] {
        self.sim.pose()
    }

    /// Frames since the reset.
    fn frame(&self) -> u64 {
        self.sim.env.frame()
    }
}

/// Expert rollouts computed by the Rust library alone
/// (`uail::drive::batch::rollout_expert`), for comparisons: a list of
/// `(poses (T+1, 4), actions (T, 2))` per seed.
#[pyfunction]
#[pyo3(signature = (town, traffic, seeds, max_steps, difficulty="easy"))]
#[allow(clippy::type_complexity)]
fn rust_expert_rollouts(
    py: Python<'_>,
    town: &str,
    traffic: usize,
    seeds: Vec<u64>,
    max_steps: usize,
    difficulty: &str,
) -> PyResult<Vec<(Vec<[f64; 4]>, Vec<Vec<f32>>)>> {
    let cfg = uail::drive::DriveConfig {
        town: town.into(),
        npcs: traffic,
        difficulty: uail::drive::Difficulty::from_name(difficulty).py_err()?,
        ..Default::default()
    };
    let out = py
        .detach(|| uail::drive::batch::rollout_expert(&cfg, &seeds, max_steps, true))
        .py_err()?;
    Ok(out.into_iter().map(|t| (t.states, t.actions)).collect())
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<DriveCore>()?;
    m.add_function(wrap_pyfunction!(rust_expert_rollouts, m)?)?;
    Ok(())
}
