//! The driving world of the protocol: a [`DriveEnv`] whose weather is drawn
//! per episode from a set, so one collection spans several weathers.

use std::sync::Arc;

use crate::drive::{DriveConfig, DriveEnv, DriveExpert, ExpertConfig, Town, Weather};
use crate::env::{Action, Environment, Observation, Step};
use crate::expert::Expert;
use crate::rng::derive_seed;
use crate::Result;

/// A [`DriveEnv`] that picks its weather from `weathers` at every reset
/// (a pure function of the episode seed).
pub struct WeatherCycle {
    env: DriveEnv,
    weathers: Vec<Weather>,
}

impl WeatherCycle {
    /// `npcs` cars in `town`, random routes, weathers drawn from `weathers`.
    pub fn new(
        town: &Arc<Town>,
        base: &DriveConfig,
        npcs: usize,
        weathers: &[Weather],
    ) -> Result<Self> {
        let config = DriveConfig {
            town: town.name.clone(),
            npcs,
            ..base.clone()
        };
        Ok(WeatherCycle {
            env: DriveEnv::with_town(config, Arc::clone(town))?,
            weathers: weathers.to_vec(),
        })
    }

    /// The simulator inside.
    pub fn inner(&self) -> &DriveEnv {
        &self.env
    }
}

impl Environment for WeatherCycle {
    fn action_dim(&self) -> usize {
        self.env.action_dim()
    }

    fn reset(&mut self, seed: u64) -> Result<Observation> {
        let pick = derive_seed(seed, 0x57EA_7E12) as usize % self.weathers.len().max(1);
        if let Some(&weather) = self.weathers.get(pick) {
            self.env.set_weather(weather);
        }
        self.env.reset(seed)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        self.env.step(action)
    }

    fn clip_action(&self, action: &mut [f32]) {
        self.env.clip_action(action)
    }
}

/// The driving expert, acting on a [`WeatherCycle`].
pub struct CycleExpert(pub DriveExpert);

impl CycleExpert {
    /// An expert of the given configuration.
    pub fn new(config: ExpertConfig) -> Result<Self> {
        Ok(CycleExpert(DriveExpert::new(config)?))
    }
}

impl Expert<WeatherCycle> for CycleExpert {
    fn reset(&mut self, seed: u64) {
        self.0.reset(seed)
    }
    fn act(&mut self, env: &WeatherCycle) -> Result<Action> {
        self.0.act(&env.env)
    }
    fn on_control_change(&mut self, in_control: bool) {
        self.0.on_control_change(in_control)
    }
}
