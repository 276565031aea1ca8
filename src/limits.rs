//! Bounds on sizes that come from input (a flag, a config, a model's header,
//! a Python argument), shared by every part that allocates from them, so a
//! number that cannot be honoured is an error naming the field, never an
//! abort. The whole list is in `docs/LIMITS.md`.

use crate::{Error, Result};

/// The most frames a windowed uncertainty sums (UAIL's `T`, a gate's or a
/// calibrator's window): a million frames is over 18 hours at 15 Hz.
pub const MAX_WINDOW: usize = 1_000_000;

/// The most stochastic output samples per decision (MC-Dropout's `N`):
/// the paper draws 20; each sample is a pass of the network.
pub const MAX_SAMPLES: usize = 4_096;

/// Fails unless `1 <= value <= max`, naming `name`, the value and the bound.
///
/// ```
/// use uail::limits::{check_count, MAX_WINDOW};
///
/// assert!(check_count("window", 5, MAX_WINDOW).is_ok());
/// let e = check_count("window", usize::MAX, MAX_WINDOW).unwrap_err();
/// assert!(e.to_string().contains("`window`"));
/// assert!(check_count("window", 0, MAX_WINDOW).is_err());
/// ```
pub fn check_count(name: &'static str, value: usize, max: usize) -> Result<()> {
    if (1..=max).contains(&value) {
        Ok(())
    } else {
        Err(Error::invalid(
            name,
            format!("{value} (allowed: 1 ..= {max})"),
            "is out of its range (docs/LIMITS.md)",
        ))
    }
}

/// Fails unless `value <= max` (0 allowed), naming `name`, the value and the bound.
pub fn check_at_most(name: &'static str, value: usize, max: usize) -> Result<()> {
    if value <= max {
        Ok(())
    } else {
        Err(Error::invalid(
            name,
            format!("{value} (allowed: 0 ..= {max})"),
            "is out of its range (docs/LIMITS.md)",
        ))
    }
}
