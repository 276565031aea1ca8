//! The vector environment's native core: N simulations stepped on the rayon
//! pool with the GIL released, NEXT_STEP autoreset.

use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

use crate::env::parse_spec;
use crate::sim::{Sim, SimTemplate};
use crate::{convert, IntoPy, UailError};

/// One simulation of the batch and whether its last step ended its episode:
/// the next step resets it instead of stepping (Gymnasium's NEXT_STEP
/// autoreset). The flag lives beside its simulation, not in a shared vector
/// whose neighbouring entries two threads would write at every step.
#[derive(Debug)]
struct Slot {
    sim: Sim,
    pending_reset: bool,
}

/// N driving environments.
#[pyclass(module = "uail._native")]
pub struct VecCore {
    template: SimTemplate,
    /// The simulations, each with its NEXT_STEP flag (see [`Slot`]).
    sims: Vec<Slot>,
    // Output buffers, reused between steps.
    obs: Vec<f32>,
    images: Vec<u8>,
}

impl VecCore {
    fn n(&self) -> usize {
        self.sims.len()
    }

    fn outputs<'py>(&mut self, py: Python<'py>, reset: bool) -> PyResult<Bound<'py, PyDict>> {
        let n = self.n();
        let f = self.template.feature_dim();
        let camera = self.template.camera();
        self.obs.clear();
        self.images.clear();
        for s in self.sims.iter().map(|l| &l.sim) {
            self.obs.extend_from_slice(&s.observation.features);
            if camera {
                if let Some((_, _, _, bytes)) = crate::sim::image_hwc(&s.observation) {
                    self.images.extend_from_slice(&bytes);
                }
            }
        }
        let d = PyDict::new(py);
        let features = PyArray1::from_slice(py, &self.obs).reshape([n, f])?;
        if camera {
            let side = uail::drive::camera::SIZE;
            let img = PyArray1::from_slice(py, &self.images).reshape([n, side, side, 3])?;
            let o = PyDict::new(py);
            o.set_item("image", img)?;
            o.set_item("features", features)?;
            d.set_item("obs", o)?;
        } else {
            d.set_item("obs", features)?;
        }
        let mut expert = Vec::with_capacity(2 * n);
        for s in self.sims.iter().map(|l| &l.sim) {
            expert.extend_from_slice(&s.last.expert_action);
        }
        d.set_item(
            "expert_action",
            PyArray1::from_vec(py, expert).reshape([n, 2])?,
        )?;
        let col =
            |g: &dyn Fn(&Sim) -> u8| -> Vec<u8> { self.sims.iter().map(|l| g(&l.sim)).collect() };
        d.set_item("command", PyArray1::from_vec(py, col(&|s| s.last.command)))?;
        if !reset {
            let rewards: Vec<f64> = self.sims.iter().map(|l| l.sim.last.reward).collect();
            let progress: Vec<f64> = self.sims.iter().map(|l| l.sim.last.progress_m).collect();
            let term: Vec<bool> = self.sims.iter().map(|l| l.sim.last.terminated).collect();
            let trunc: Vec<bool> = self.sims.iter().map(|l| l.sim.last.truncated).collect();
            let goal: Vec<bool> = self.sims.iter().map(|l| l.sim.last.goal).collect();
            let mut inf = Vec::with_capacity(3 * n);
            for s in self.sims.iter().map(|l| &l.sim) {
                inf.extend_from_slice(&s.last.infractions);
            }
            d.set_item("reward", PyArray1::from_vec(py, rewards))?;
            d.set_item("terminated", PyArray1::from_vec(py, term))?;
            d.set_item("truncated", PyArray1::from_vec(py, trunc))?;
            d.set_item("progress_m", PyArray1::from_vec(py, progress))?;
            d.set_item("goal_reached", PyArray1::from_vec(py, goal))?;
            d.set_item("infractions", PyArray1::from_vec(py, inf).reshape([n, 3])?)?;
        }
        let seeds: Vec<u64> = self.sims.iter().map(|l| l.sim.last.seed).collect();
        d.set_item("seed", PyArray1::from_vec(py, seeds))?;
        Ok(d)
    }
}

#[pymethods]
impl VecCore {
    /// `num_envs` environments built from the JSON of their keyword arguments.
    #[new]
    fn new(spec_json: &str, num_envs: usize) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(UailError::new_err("num_envs must be >= 1"));
        }
        let spec = parse_spec(spec_json)?;
        let template = SimTemplate::new(&spec).py_err()?;
        let sims = (0..num_envs)
            .map(|_| {
                template.build().map(|sim| Slot {
                    sim,
                    pending_reset: false,
                })
            })
            .collect::<uail::Result<Vec<_>>>()
            .py_err()?;
        Ok(VecCore {
            template,
            sims,
            obs: Vec::new(),
            images: Vec::new(),
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.n()
    }

    #[getter]
    fn feature_dim(&self) -> usize {
        self.template.feature_dim()
    }

    #[getter]
    fn camera(&self) -> bool {
        self.template.camera()
    }

    /// Resets every environment: environment `i` gets `seeds[i]` (`None`
    /// continues its seed sequence). Returns a dict of batched arrays.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Vec<Option<u64>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        if seeds.len() != self.n() {
            return Err(PyValueError::new_err(format!(
                "reset needs {} seeds, got {}",
                self.n(),
                seeds.len()
            )));
        }
        let sims = &mut self.sims;
        py.detach(|| {
            sims.par_iter_mut()
                .zip(seeds.par_iter())
                .try_for_each(|(l, &seed)| {
                    l.pending_reset = false;
                    l.sim.reset(seed, None, None)
                })
        })
        .py_err()?;
        self.outputs(py, true)
    }

    /// Steps every environment with its row of `actions` (shape (N, 2),
    /// floating point, finite). Environments that ended on the previous step
    /// are reset instead (their action is ignored; reward 0, not done).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let n = self.n();
        let actions: Vec<f32> = if let Ok(a) = actions.cast::<PyArray2<f32>>() {
            let ro = a.readonly();
            let v = ro.as_array();
            if v.dim() != (n, 2) {
                return Err(PyValueError::new_err(format!(
                    "actions must have shape ({n}, 2), got {:?}",
                    v.shape()
                )));
            }
            v.iter().copied().collect()
        } else {
            let (shape, values) = convert::float_array(actions, "actions")?;
            if shape != [n, 2] {
                return Err(PyValueError::new_err(format!(
                    "actions must have shape ({n}, 2), got {shape:?}"
                )));
            }
            values
        };
        convert::check_finite("actions", &actions)?;
        let sims = &mut self.sims;
        py.detach(|| {
            sims.par_iter_mut().zip(actions.par_chunks(2)).try_for_each(
                |(l, a)| -> uail::Result<()> {
                    if l.pending_reset {
                        l.sim.reset(None, None, None)?;
                        l.pending_reset = false;
                    } else {
                        l.sim.step(a)?;
                        l.pending_reset = l.sim.done();
                    }
                    Ok(())
                },
            )
        })
        .py_err()?;
        self.outputs(py, false)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VecCore>()?;
    Ok(())
}
