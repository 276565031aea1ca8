//! The vector environment's native core: N simulations stepped on the rayon
//! pool with the GIL released, NEXT_STEP autoreset.

use numpy::ndarray::{Array2, Array4};
use numpy::{PyArray1, PyArray2, PyArray4, PyArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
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

/// One environment's entries in the batch's scalar columns, copied out by
/// the thread that stepped it: the calling thread then reads one contiguous
/// array instead of N simulations last touched by other cores.
#[derive(Debug, Clone, Copy, Default)]
struct Row {
    reward: f64,
    progress_m: f64,
    terminated: bool,
    truncated: bool,
    goal: bool,
    infractions: [u8; 3],
    command: u8,
    expert_action: [f32; 2],
    seed: u64,
}

impl Row {
    fn of(sim: &Sim) -> Self {
        let last = &sim.last;
        Row {
            reward: last.reward,
            progress_m: last.progress_m,
            terminated: last.terminated,
            truncated: last.truncated,
            goal: last.goal,
            infractions: last.infractions,
            command: last.command,
            expert_action: last.expert_action,
            seed: last.seed,
        }
    }
}

/// A batch's outputs, written in place by the threads that stepped it.
struct Batch {
    rows: Vec<Row>,
    /// N × feature_dim.
    features: Vec<f32>,
    /// N × height × width × 3 with the camera, else empty.
    images: Vec<u8>,
}

impl Batch {
    fn new(n: usize, feature_dim: usize, camera: bool) -> Self {
        let side = uail::drive::camera::SIZE;
        Batch {
            rows: vec![Row::default(); n],
            features: vec![0.0; n * feature_dim],
            images: if camera {
                vec![0; n * side * side * 3]
            } else {
                Vec::new()
            },
        }
    }

    /// Runs `advance` on every slot with its `per_slot` inputs, on the rayon
    /// pool, each thread copying its slots' outputs into their rows of the
    /// batch right after.
    fn fill<I: Sync>(
        &mut self,
        slots: &mut [Slot],
        inputs: &[I],
        per_slot: usize,
        advance: impl Fn(&mut Slot, &[I]) -> uail::Result<()> + Sync,
    ) -> uail::Result<()> {
        let feature_dim = self.features.len() / slots.len().max(1);
        let image_len = self.images.len() / slots.len().max(1);
        let rows = slots
            .par_iter_mut()
            .zip(inputs.par_chunks(per_slot))
            .zip(self.rows.par_iter_mut())
            .zip(self.features.par_chunks_mut(feature_dim.max(1)));
        rows.try_for_each(|(((slot, input), row), features)| {
            advance(slot, input)?;
            *row = Row::of(&slot.sim);
            copy_features(&slot.sim, features)
        })?;
        if image_len > 0 {
            slots
                .par_iter()
                .zip(self.images.par_chunks_mut(image_len))
                .for_each(|(slot, image)| {
                    crate::sim::write_image_hwc(&slot.sim.observation, image)
                });
        }
        Ok(())
    }
}

/// One field of every row as a numpy vector.
fn column<'py, T: numpy::Element>(
    py: Python<'py>,
    rows: &[Row],
    field: impl Fn(&Row) -> T,
) -> Bound<'py, PyArray1<T>> {
    PyArray1::from_vec(py, rows.iter().map(field).collect())
}

fn copy_features(sim: &Sim, out: &mut [f32]) -> uail::Result<()> {
    let features = &sim.observation.features;
    if features.len() != out.len() {
        return Err(uail::Error::invalid(
            "observation",
            format!("{} features (the batch has {})", features.len(), out.len()),
            "differs from the environment's feature dimension",
        ));
    }
    out.copy_from_slice(features);
    Ok(())
}

/// The most environments of one batch (`uail.vector.MAX_NUM_ENVS`).
const MAX_NUM_ENVS: usize = 65_536;

/// N driving environments.
#[pyclass(module = "uail._native")]
pub struct VecCore {
    template: SimTemplate,
    /// The simulations, each with its NEXT_STEP flag (see [`Slot`]).
    sims: Vec<Slot>,
}

/// Borrows the vector environment mutably, or says it is in use by another
/// thread (a step releases the GIL while the simulations run).
fn borrow<'py>(slf: &Bound<'py, VecCore>) -> PyResult<PyRefMut<'py, VecCore>> {
    slf.try_borrow_mut().map_err(|_| {
        PyRuntimeError::new_err(
            "this uail vector environment is being stepped or reset by another thread: a vector \
             environment is not thread-safe; give each thread its own (its N environments already \
             step in parallel)",
        )
    })
}

impl VecCore {
    fn n(&self) -> usize {
        self.sims.len()
    }

    fn batch(&self) -> Batch {
        Batch::new(
            self.n(),
            self.template.feature_dim(),
            self.template.camera(),
        )
    }

    /// The batch as a dict of numpy arrays (the buffers move into numpy, no copy).
    fn outputs<'py>(
        &self,
        py: Python<'py>,
        batch: Batch,
        reset: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let n = self.n();
        let f = self.template.feature_dim();
        let shape_error = |e: numpy::ndarray::ShapeError| UailError::new_err(e.to_string());
        let d = PyDict::new(py);
        let features = Array2::from_shape_vec((n, f), batch.features).map_err(shape_error)?;
        let features = PyArray2::from_owned_array(py, features);
        if self.template.camera() {
            let side = uail::drive::camera::SIZE;
            let images =
                Array4::from_shape_vec((n, side, side, 3), batch.images).map_err(shape_error)?;
            let o = PyDict::new(py);
            o.set_item("image", PyArray4::from_owned_array(py, images))?;
            o.set_item("features", features)?;
            d.set_item("obs", o)?;
        } else {
            d.set_item("obs", features)?;
        }
        let rows = &batch.rows;
        let expert: Vec<f32> = rows.iter().flat_map(|r| r.expert_action).collect();
        let expert = Array2::from_shape_vec((n, 2), expert).map_err(shape_error)?;
        d.set_item("expert_action", PyArray2::from_owned_array(py, expert))?;
        d.set_item("command", column(py, rows, |r| r.command))?;
        if !reset {
            let infractions: Vec<u8> = rows.iter().flat_map(|r| r.infractions).collect();
            let infractions = Array2::from_shape_vec((n, 3), infractions).map_err(shape_error)?;
            d.set_item("reward", column(py, rows, |r| r.reward))?;
            d.set_item("terminated", column(py, rows, |r| r.terminated))?;
            d.set_item("truncated", column(py, rows, |r| r.truncated))?;
            d.set_item("progress_m", column(py, rows, |r| r.progress_m))?;
            d.set_item("goal_reached", column(py, rows, |r| r.goal))?;
            d.set_item("infractions", PyArray2::from_owned_array(py, infractions))?;
        }
        d.set_item("seed", column(py, rows, |r| r.seed))?;
        Ok(d)
    }
}

#[pymethods]
impl VecCore {
    /// `num_envs` environments built from the JSON of their keyword arguments.
    #[new]
    fn new(spec_json: &str, num_envs: usize) -> PyResult<Self> {
        if !(1..=MAX_NUM_ENVS).contains(&num_envs) {
            return Err(UailError::new_err(format!(
                "num_envs must lie in [1, {MAX_NUM_ENVS}], got {num_envs}"
            )));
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
        Ok(VecCore { template, sims })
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
    fn reset<'py>(slf: &Bound<'py, Self>, seeds: Vec<Option<u64>>) -> PyResult<Bound<'py, PyDict>> {
        let py = slf.py();
        let mut this = borrow(slf)?;
        let this = &mut *this;
        if seeds.len() != this.n() {
            return Err(PyValueError::new_err(format!(
                "reset needs {} seeds, got {}",
                this.n(),
                seeds.len()
            )));
        }
        let mut batch = this.batch();
        let sims = &mut this.sims;
        py.detach(|| {
            batch.fill(sims, &seeds, 1, |slot, seed| {
                slot.pending_reset = false;
                slot.sim.reset(seed[0], None, None)
            })
        })
        .py_err()?;
        this.outputs(py, batch, true)
    }

    /// Steps every environment with its row of `actions` (shape (N, 2),
    /// floating point, finite). Environments that ended on the previous step
    /// are reset instead (their action is ignored; reward 0, not done).
    fn step<'py>(
        slf: &Bound<'py, Self>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let py = slf.py();
        let mut this = borrow(slf)?;
        let this = &mut *this;
        let n = this.n();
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
        let mut batch = this.batch();
        let sims = &mut this.sims;
        py.detach(|| {
            batch.fill(sims, &actions, 2, |slot, action| {
                if slot.pending_reset {
                    slot.sim.reset(None, None, None)?;
                    slot.pending_reset = false;
                } else {
                    slot.sim.step(action)?;
                    slot.pending_reset = slot.sim.done();
                }
                Ok(())
            })
        })
        .py_err()?;
        this.outputs(py, batch, false)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VecCore>()?;
    Ok(())
}
