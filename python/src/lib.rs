//! `uail._native`: the compiled half of the `uail` Python package.
//!
//! Everything here is private API: the pure-Python package `uail` wraps it in
//! Gymnasium environments, gates, scores and the collector. Errors of the
//! Rust library become `uail.UailError` (a `ValueError`), I/O errors
//! `OSError`; nothing panics across the boundary.

use pyo3::create_exception;
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;

mod collect;
mod convert;
mod env;
mod gates;
mod params;
mod sim;
mod vector;

create_exception!(
    _native,
    UailError,
    PyValueError,
    "An error reported by the uail library: bad input, a malformed file, a missing part."
);

/// Converts a library error into a Python exception.
pub(crate) fn to_py(error: uail::Error) -> PyErr {
    match error {
        uail::Error::Io { .. } => PyOSError::new_err(error.to_string()),
        other => UailError::new_err(other.to_string()),
    }
}

/// Shorthand for results crossing into Python.
pub(crate) trait IntoPy<T> {
    fn py_err(self) -> PyResult<T>;
}

impl<T> IntoPy<T> for uail::Result<T> {
    fn py_err(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}

/// Names of the bundled suites (one Gymnasium id each).
#[pyfunction]
fn suite_names() -> Vec<&'static str> {
    uail::drive::benchmark::Suite::ALL
        .iter()
        .map(|s| s.name())
        .collect()
}

/// Names of the weathers.
#[pyfunction]
fn weather_names() -> Vec<&'static str> {
    uail::drive::Weather::ALL.iter().map(|w| w.name()).collect()
}

/// Names of the feature vector's entries.
#[pyfunction]
fn feature_names() -> Vec<&'static str> {
    uail::drive::observation::FEATURE_NAMES.to_vec()
}

/// `uail::rng::episode_seed(seed, round, episode)`.
#[pyfunction]
fn episode_seed(seed: u64, round: usize, episode: usize) -> u64 {
    uail::rng::episode_seed(seed, round, episode)
}

/// `uail::rng::derive_seed(parent, stream)`.
#[pyfunction]
fn derive_seed(parent: u64, stream: u64) -> u64 {
    uail::rng::derive_seed(parent, stream)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("UailError", m.py().get_type::<UailError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(suite_names, m)?)?;
    m.add_function(wrap_pyfunction!(weather_names, m)?)?;
    m.add_function(wrap_pyfunction!(feature_names, m)?)?;
    m.add_function(wrap_pyfunction!(episode_seed, m)?)?;
    m.add_function(wrap_pyfunction!(derive_seed, m)?)?;
    env::register(m)?;
    vector::register(m)?;
    gates::register(m)?;
    collect::register(m)?;
    Ok(())
}
