//! What the person's controls say, as the browser last reported them.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::drive::DriveEnv;
use crate::env::Action;
use crate::expert::Expert;
use crate::{Error, Result};

/// One reading of the person's controls: steering and throttle in [-1, 1]
/// (negative throttle brakes), already smoothed and dead-zoned by the page.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HumanInput {
    /// Steering, -1 (full left) to 1 (full right).
    pub steer: f64,
    /// Throttle, 1 full throttle, -1 full brake.
    pub throttle: f64,
    /// Whether the person is touching a control (a key held, an axis outside
    /// its dead zone): this is what "taking over" means.
    pub active: bool,
    /// The page's sequence number of this reading (echoed back with the
    /// frame that executed it, to measure input-to-action latency).
    pub seq: u64,
}

impl Default for HumanInput {
    fn default() -> Self {
        HumanInput {
            steer: 0.0,
            throttle: 0.0,
            active: false,
            seq: 0,
        }
    }
}

impl HumanInput {
    /// Checks that both axes are finite and within [-1, 1].
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [("steer", self.steer), ("throttle", self.throttle)] {
            if !v.is_finite() || !(-1.0..=1.0).contains(&v) {
                return Err(Error::invalid(name, v, "must be finite and in [-1, 1]"));
            }
        }
        Ok(())
    }

    /// The action `[steer, throttle]`.
    pub fn action(&self) -> Action {
        vec![self.steer as f32, self.throttle as f32]
    }
}

/// The latest reading plus when it arrived, shared between the web server
/// (writer) and the session thread (reader). Latest wins: the simulation
/// reads the controls once per frame, as a car would.
#[derive(Debug, Clone, Default)]
pub struct InputCell(Arc<Mutex<Option<(HumanInput, Instant)>>>);

impl InputCell {
    /// An empty cell (no reading yet: the controls at rest).
    pub fn new() -> Self {
        Self::default()
    }

    /// Stores a validated reading; a reading that fails validation is
    /// refused and the previous one kept.
    pub fn set(&self, input: HumanInput) -> Result<()> {
        input.validate()?;
        if let Ok(mut slot) = self.0.lock() {
            *slot = Some((input, Instant::now()));
        }
        Ok(())
    }

    /// The latest reading (controls at rest before the first).
    pub fn get(&self) -> HumanInput {
        self.0
            .lock()
            .ok()
            .and_then(|slot| slot.map(|(i, _)| i))
            .unwrap_or_default()
    }

    /// Releases the controls (the page disconnected).
    pub fn release(&self) {
        if let Ok(mut slot) = self.0.lock() {
            if let Some((input, at)) = slot.as_mut() {
                input.active = false;
                input.steer = 0.0;
                input.throttle = 0.0;
                *at = Instant::now();
            }
        }
    }
}

/// The person as an [`Expert`]: their action is whatever the controls say.
#[derive(Debug, Clone, Default)]
pub struct HumanExpert {
    cell: InputCell,
}

impl HumanExpert {
    /// An expert reading `cell`.
    pub fn new(cell: InputCell) -> Self {
        HumanExpert { cell }
    }

    /// The latest reading.
    pub fn input(&self) -> HumanInput {
        self.cell.get()
    }
}

impl Expert<DriveEnv> for HumanExpert {
    fn act(&mut self, _env: &DriveEnv) -> Result<Action> {
        Ok(self.cell.get().action())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_out_of_range_readings_and_keeps_the_last_good_one() {
        let cell = InputCell::new();
        assert_eq!(cell.get(), HumanInput::default());
        let good = HumanInput {
            steer: 0.5,
            throttle: -0.25,
            active: true,
            seq: 3,
        };
        cell.set(good).unwrap();
        for bad in [f64::NAN, 1.5, f64::INFINITY] {
            let err = cell.set(HumanInput { steer: bad, ..good }).unwrap_err();
            assert!(err.to_string().contains("steer"), "{err}");
        }
        assert_eq!(cell.get(), good);
        cell.release();
        assert!(!cell.get().active);
        assert_eq!(cell.get().action(), vec![0.0, 0.0]);
    }
}
