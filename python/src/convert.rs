//! Conversions between numpy arrays and the library's types, with errors that
//! name what is wrong.

use numpy::{
    PyArray1, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use uail::env::Observation;

/// Reads a float array (any shape) of `what` as `f32` values plus its shape.
/// Accepts float16/32/64 numpy arrays, Python floats and (nested) lists of
/// numbers; refuses integer, boolean, complex and object arrays.
pub fn float_array(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(Vec<usize>, Vec<f32>)> {
    if let Ok(a) = obj.cast::<PyArrayDyn<f32>>() {
        let ro = a.readonly();
        let view = ro.as_array();
        return Ok((view.shape().to_vec(), view.iter().copied().collect()));
    }
    if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
        let ro = a.readonly();
        let view = ro.as_array();
        let mut values = Vec::with_capacity(view.len());
        for (i, &v) in view.iter().enumerate() {
            values.push(to_f32(what, i, v)?);
        }
        return Ok((view.shape().to_vec(), values));
    }
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        let dtype = a.dtype();
        if dtype.kind() == b'f' {
            // float16 or longdouble: let numpy convert it (to float64, so
            // that a value beyond float32's range is reported, not made inf).
            let converted = a.call_method1("astype", ("float64",))?;
            return float_array(&converted, what);
        }
        return Err(PyTypeError::new_err(format!(
            "{what} must be a floating-point array (float32), got dtype {}",
            dtype.str()?
        )));
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let np = obj.py().import("numpy")?;
        let arr = np.call_method1("asarray", (obj,))?;
        if arr.cast::<PyUntypedArray>()?.dtype().kind() == b'O' {
            return Err(PyValueError::new_err(format!(
                "{what} must be a rectangular list of numbers"
            )));
        }
        let arr = match arr.cast::<PyUntypedArray>()?.dtype().kind() {
            b'i' | b'u' => arr.call_method1("astype", ("float32",))?,
            _ => arr,
        };
        return float_array(&arr, what);
    }
    if let Ok(v) = obj.extract::<f64>() {
        if !obj.is_instance_of::<pyo3::types::PyBool>() {
            return Ok((Vec::new(), vec![to_f32(what, 0, v)?]));
        }
    }
    Err(PyTypeError::new_err(format!(
        "{what} must be a numpy float array, got {}",
        obj.get_type().name()?
    )))
}

/// `v` as `f32`, refusing a finite value beyond `f32`'s range (it would
/// become an infinity and be reported as one). NaN and infinities pass, for
/// [`check_finite`] to report as they are.
fn to_f32(what: &str, index: usize, v: f64) -> PyResult<f32> {
    let x = v as f32;
    if v.is_finite() && !x.is_finite() {
        return Err(PyValueError::new_err(format!(
            "{what} holds {v:e} at flat index {index}, beyond float32's range (±{:e})",
            f32::MAX
        )));
    }
    Ok(x)
}

/// Reads one action: a 1-D float array of length `dim`.
pub fn action(obj: &Bound<'_, PyAny>, dim: usize) -> PyResult<Vec<f32>> {
    let (shape, values) = float_array(obj, "action")?;
    if shape.len() != 1 || shape[0] != dim {
        return Err(PyValueError::new_err(format!(
            "action must have shape ({dim},), got {shape:?}"
        )));
    }
    check_finite("action", &values)?;
    Ok(values)
}

/// Errors on the first NaN or infinity.
pub fn check_finite(what: &str, values: &[f32]) -> PyResult<()> {
    if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{what} holds a non-finite value {v} at flat index {i}"
        )));
    }
    Ok(())
}

/// The observation as Python: a float32 array of features, or with a camera a
/// dict `{"image": uint8 (H, W, 3), "features": float32 (F,)}`.
pub fn observation<'py>(py: Python<'py>, o: &Observation) -> PyResult<Bound<'py, PyAny>> {
    let features = PyArray1::from_slice(py, &o.features);
    match crate::sim::image_hwc(o) {
        None => Ok(features.into_any()),
        Some((h, w, c, bytes)) => {
            let image = PyArray1::from_vec(py, bytes).reshape([h, w, c])?;
            let d = PyDict::new(py);
            d.set_item("image", image)?;
            d.set_item("features", features)?;
            Ok(d.into_any())
        }
    }
}

/// The inverse of [`observation`]: features (and image) from a Python value.
pub fn observation_from(obj: &Bound<'_, PyAny>, command: u8) -> PyResult<Observation> {
    if let Ok(d) = obj.cast::<PyDict>() {
        let features = d
            .get_item("features")?
            .ok_or_else(|| PyValueError::new_err("observation dict needs `features`"))?;
        let (_, features) = float_array(&features, "observation features")?;
        let image = match d.get_item("image")? {
            None => None,
            Some(img) => {
                let arr = img.cast::<numpy::PyArray3<u8>>().map_err(|_| {
                    PyTypeError::new_err("observation image must be a uint8 (H, W, C) array")
                })?;
                let ro = arr.readonly();
                let v = ro.as_array();
                let (h, w, c) = v.dim();
                let mut pixels = vec![0u8; c * h * w];
                for ((row, col, ch), &p) in v.indexed_iter() {
                    pixels[(ch * h + row) * w + col] = p;
                }
                Some(uail::env::Image {
                    channels: c,
                    height: h,
                    width: w,
                    pixels,
                })
            }
        };
        return Ok(Observation {
            features,
            image,
            command,
        });
    }
    let (shape, features) = float_array(obj, "observation")?;
    if shape.len() != 1 {
        return Err(PyValueError::new_err(format!(
            "observation features must be 1-D, got shape {shape:?}"
        )));
    }
    Ok(Observation {
        features,
        image: None,
        command,
    })
}

/// Reads the integer parameter `name` in `[0, max]`: a Python int or a numpy
/// integer (not a float, which would be truncated, nor a bool), with an
/// error naming the parameter for anything else.
pub fn uint(obj: &Bound<'_, PyAny>, name: &str, max: u64) -> PyResult<u64> {
    let type_name = obj.get_type().name()?.to_string();
    if obj.is_instance_of::<pyo3::types::PyBool>() || !obj.hasattr("__index__")? {
        return Err(PyTypeError::new_err(format!(
            "{name} must be an int, got {type_name} {}",
            obj.repr()?
        )));
    }
    let index = obj.py().import("operator")?.call_method1("index", (obj,))?;
    match index.extract::<u64>() {
        Ok(v) if v <= max => Ok(v),
        _ => Err(PyValueError::new_err(format!(
            "{name} must lie in [0, {max}], got {}",
            index.str()?
        ))),
    }
}
