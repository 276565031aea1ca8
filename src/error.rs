//! The crate's one error type.
//!
//! Every fallible call in `uail` returns [`Result`]. Variants name *what* is wrong
//! (the parameter, the file, the step) so that a user can fix the input without
//! reading our source.

use std::path::PathBuf;

/// Result alias used throughout the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Any error, boxed: what [`Error::User`] carries and the source of the
/// variants whose cause comes from another library.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Everything that can go wrong in `uail`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A configuration value is outside its valid range.
    #[error("invalid parameter `{name}` = {value}: {reason}")]
    InvalidParameter {
        /// The field, as spelled in the config struct.
        name: &'static str,
        /// The offending value, formatted.
        value: String,
        /// What the value must satisfy.
        reason: &'static str,
    },

    /// Two things that must have the same length do not.
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    DimensionMismatch {
        /// What was being checked, e.g. "agent action".
        what: String,
        /// The length required.
        expected: usize,
        /// The length found.
        got: usize,
    },

    /// A NaN or infinity where a finite number is required.
    #[error("non-finite value in {what} (index {index}: {value})")]
    NonFinite {
        /// Where the value came from, e.g. "expert action at round 1, episode 3, step 17".
        what: String,
        /// Position of the first bad element.
        index: usize,
        /// The bad value.
        value: f64,
    },

    /// A learner or estimator was asked to fit on no data.
    #[error("empty dataset given to {what}")]
    EmptyDataset {
        /// Who needed the data.
        what: &'static str,
    },

    /// The gate needs uncertainty but no estimator was configured.
    #[error("aggregation policy `{gate}` needs an uncertainty estimator; call `with_uncertainty`")]
    MissingUncertainty {
        /// Name of the gate.
        gate: String,
    },

    /// A dataset, map or model file is malformed.
    #[error("{path}: {reason}")]
    InvalidFile {
        /// The file at fault.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },

    /// An error from a model back end (training failed to converge, a solver failed).
    #[error("{what} failed: {reason}")]
    Model {
        /// The model or solver.
        what: &'static str,
        /// Its message.
        reason: String,
    },

    /// A name that matches nothing known (a gate, a suite, a town).
    #[error("unknown {what} `{name}`; known: {known}")]
    UnknownName {
        /// What kind of thing was named.
        what: &'static str,
        /// The name given.
        name: String,
        /// The names that would be accepted, comma-separated.
        known: String,
    },

    /// An error raised by user code (an environment, expert, policy or gate
    /// of yours), boxed with its sources: `Error::User(your_error.into())`,
    /// or [`Error::user`]. `uail` itself never raises it.
    #[error(transparent)]
    User(BoxError),

    /// Inputs that are each valid but do not fit together (arguments that
    /// contradict each other, a dataset that does not suit the request); the
    /// message names them and what to change.
    #[error("{0}")]
    Inconsistent(String),

    /// A call that is not valid in the current state (an episode not
    /// started, a training run already in progress).
    #[error("{0}")]
    State(String),

    /// A fault inside `uail` itself — a broken invariant, not bad input;
    /// please report it.
    #[error("internal error in {what}: {reason}")]
    Internal {
        /// Where it happened.
        what: &'static str,
        /// What went wrong.
        reason: String,
    },

    /// A JSON document could not be parsed or written.
    #[error("{what}: {source}")]
    Json {
        /// What was being read or written.
        what: String,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },

    /// A solver of another library (linfa, smartcore, burn) failed.
    #[error("{what} failed: {source}")]
    Solver {
        /// The model or solver.
        what: &'static str,
        /// The library's error.
        #[source]
        source: BoxError,
    },

    /// The operating system refused something that has no path (a thread,
    /// the async runtime, randomness, a listening socket).
    #[error("{what}: {source}")]
    System {
        /// What was attempted.
        what: &'static str,
        /// The underlying error.
        #[source]
        source: BoxError,
    },

    /// A figure could not be drawn (plotters' error, kept as the source).
    #[error("{what}: cannot draw the figure: {source}")]
    Figure {
        /// The figure's file, or which view was being drawn.
        what: String,
        /// The drawing library's error.
        #[source]
        source: BoxError,
    },

    /// A dataset directory is locked by another writer.
    #[error("{} is in use by {}; wait for it to finish or stop it", .path.display(), holder(*.pid))]
    InUse {
        /// The directory.
        path: PathBuf,
        /// The process holding the lock, when it could be read.
        pid: Option<u32>,
    },

    /// An I/O error, with the path it concerned.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

impl Error {
    /// [`Error::User`] from any error of user code, or a message.
    pub fn user(error: impl Into<BoxError>) -> Self {
        Error::User(error.into())
    }

    /// [`Error::Json`] about `what`.
    pub fn json(what: impl Into<String>, source: serde_json::Error) -> Self {
        Error::Json {
            what: what.into(),
            source,
        }
    }

    /// Shorthand for [`Error::InvalidParameter`].
    pub fn invalid(
        name: &'static str,
        value: impl std::fmt::Display,
        reason: &'static str,
    ) -> Self {
        Error::InvalidParameter {
            name,
            value: value.to_string(),
            reason,
        }
    }
}

fn holder(pid: Option<u32>) -> String {
    pid.map_or_else(|| "another process".into(), |p| format!("process {p}"))
}

/// Fails with [`Error::DimensionMismatch`] unless `got == expected`.
pub fn check_len(what: impl FnOnce() -> String, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::DimensionMismatch {
            what: what(),
            expected,
            got,
        })
    }
}

/// Fails with [`Error::NonFinite`] at the first NaN or infinity in `values`.
pub fn check_finite(what: impl FnOnce() -> String, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite {
            what: what(),
            index,
            value: f64::from(values[index]),
        }),
    }
}

/// Fails unless `value` lies in the closed interval [0, 1].
pub fn check_probability(name: &'static str, value: f64) -> Result<()> {
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(Error::invalid(
            name,
            value,
            "must be a probability in [0, 1]",
        ))
    }
}

/// Fails unless `value` is >= 0 (not NaN; an infinity passes, as a threshold that is never reached).
pub fn check_non_negative(name: &'static str, value: f64) -> Result<()> {
    if value >= 0.0 && !value.is_nan() {
        Ok(())
    } else {
        Err(Error::invalid(name, value, "must be >= 0"))
    }
}

/// Fails unless `value` is finite and not negative (an infinity refused too).
pub fn check_finite_non_negative(name: &'static str, value: f64) -> Result<()> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(Error::invalid(name, value, "must be finite and >= 0"))
    }
}

/// Fails unless `value` is at least one.
pub fn check_positive(name: &'static str, value: usize) -> Result<()> {
    if value > 0 {
        Ok(())
    } else {
        Err(Error::invalid(name, value, "must be >= 1"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_the_field_and_value() {
        let e = Error::invalid("beta", 1.5, "must be a probability in [0, 1]");
        assert_eq!(
            e.to_string(),
            "invalid parameter `beta` = 1.5: must be a probability in [0, 1]"
        );
    }

    #[test]
    fn checks_reject_what_they_should() {
        assert!(check_probability("p", 0.0).is_ok());
        assert!(check_probability("p", 1.0).is_ok());
        assert!(check_probability("p", -0.01).is_err());
        assert!(check_probability("p", f64::NAN).is_err());
        assert!(check_non_negative("eta", f64::INFINITY).is_ok());
        assert!(check_non_negative("eta", -1.0).is_err());
        assert!(check_non_negative("eta", f64::NAN).is_err());
        assert!(check_finite_non_negative("t", 0.0).is_ok());
        assert!(check_finite_non_negative("t", f64::INFINITY).is_err());
        assert!(check_finite_non_negative("t", f64::NAN).is_err());
        assert!(check_positive("n", 0).is_err());
        let e = check_finite(|| "x".into(), &[1.0, f32::NAN]).unwrap_err();
        assert!(matches!(e, Error::NonFinite { index: 1, .. }));
        let e = check_len(|| "action".into(), 2, 3).unwrap_err();
        assert!(e.to_string().contains("expected 2, got 3"));
    }

    #[test]
    fn user_errors_and_library_errors_keep_their_sources() {
        use std::error::Error as _;
        #[derive(Debug, thiserror::Error)]
        #[error("sensor offline")]
        struct Sensor(#[source] std::io::Error);
        let inner = std::io::Error::other("cable");
        let e = Error::user(Sensor(inner));
        assert_eq!(e.to_string(), "sensor offline");
        // Transparent: the user's own error's source comes through.
        assert_eq!(e.source().unwrap().to_string(), "cable");
        assert!(matches!(&e, Error::User(b) if b.downcast_ref::<Sensor>().is_some()));
        let bad = serde_json::from_str::<u8>("x").unwrap_err();
        let e = Error::json("config.json", bad);
        assert!(e.to_string().starts_with("config.json: "));
        assert!(e
            .source()
            .unwrap()
            .downcast_ref::<serde_json::Error>()
            .is_some());
    }
}
