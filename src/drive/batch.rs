//! Batched, parallel rollouts: many environments stepped across cores.
//!
//! Every environment owns its seeded generators, so a batch gives the same
//! trajectories whether it is stepped sequentially or on the rayon pool, and
//! whatever the number of threads.
//!
//! ```
//! use uail::drive::batch::{rollout_expert, Trajectory};
//! use uail::drive::DriveConfig;
//! let cfg = DriveConfig { town: "town2".into(), npcs: 5, ..Default::default() };
//! let parallel = rollout_expert(&cfg, &[1, 2, 3], 200, true)?;
//! let sequential = rollout_expert(&cfg, &[1, 2, 3], 200, false)?;
//! assert_eq!(parallel, sequential);
//! # Ok::<(), uail::Error>(())
//! ```

use std::sync::Arc;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::env::{DriveConfig, DriveEnv};
use super::expert::{DriveExpert, ExpertConfig};
use super::town::Town;
use crate::env::{Environment, Event, Observation, Step};
use crate::expert::Expert;
use crate::Result;

/// A batch of environments sharing one town.
#[derive(Debug, Clone)]
pub struct DriveBatch {
    envs: Vec<DriveEnv>,
}

impl DriveBatch {
    /// `n` environments with the same configuration.
    pub fn new(cfg: &DriveConfig, n: usize) -> Result<Self> {
        cfg.validate()?;
        let town: Arc<Town> = Town::named_or_file(&cfg.town)?;
        let envs = (0..n)
            .map(|_| DriveEnv::with_town(cfg.clone(), Arc::clone(&town)))
            .collect::<Result<_>>()?;
        Ok(DriveBatch { envs })
    }

    /// The environments.
    pub fn envs(&self) -> &[DriveEnv] {
        &self.envs
    }

    /// Mutable access to the environments.
    pub fn envs_mut(&mut self) -> &mut [DriveEnv] {
        &mut self.envs
    }

    /// Resets environment `i` with `seeds[i]`, in parallel.
    pub fn reset_all(&mut self, seeds: &[u64]) -> Result<Vec<Observation>> {
        crate::error::check_len(|| "batch seeds".into(), self.envs.len(), seeds.len())?;
        self.envs
            .par_iter_mut()
            .zip(seeds.par_iter())
            .map(|(e, &s)| e.reset(s))
            .collect()
    }

    /// Steps environment `i` with `actions[i]`, in parallel.
    pub fn step_all(&mut self, actions: &[Vec<f32>]) -> Result<Vec<Step>> {
        crate::error::check_len(|| "batch actions".into(), self.envs.len(), actions.len())?;
        self.envs
            .par_iter_mut()
            .zip(actions.par_iter())
            .map(|(e, a)| e.step(a))
            .collect()
    }
}

/// One recorded episode: poses, actions and events.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// The episode seed.
    pub seed: u64,
    /// Ego `(x, y, heading, speed)` after reset and after each step.
    pub states: Vec<[f64; 4]>,
    /// The actions taken.
    pub actions: Vec<Vec<f32>>,
    /// Every step's events.
    pub events: Vec<Vec<Event>>,
}

fn pose(env: &DriveEnv) -> [f64; 4] {
    let e = env.ego();
    [e.pos.x, e.pos.y, e.heading, e.speed]
}

/// Drives the default expert for one episode of at most `max_steps`.
pub fn expert_episode(env: &mut DriveEnv, seed: u64, max_steps: usize) -> Result<Trajectory> {
    let mut expert = DriveExpert::new(ExpertConfig::default())?;
    env.reset(seed)?;
    expert.reset(seed);
    let mut t = Trajectory {
        seed,
        states: vec![pose(env)],
        actions: Vec::new(),
        events: Vec::new(),
    };
    for _ in 0..max_steps {
        let a = expert.act(env)?;
        let step = env.step(&a)?;
        t.actions.push(a);
        t.states.push(pose(env));
        t.events.push(step.events);
        if step.terminated || step.truncated {
            break;
        }
    }
    Ok(t)
}

/// Expert rollouts of the given seeds, on the rayon pool or sequentially.
pub fn rollout_expert(
    cfg: &DriveConfig,
    seeds: &[u64],
    max_steps: usize,
    parallel: bool,
) -> Result<Vec<Trajectory>> {
    cfg.validate()?;
    let town = Town::named_or_file(&cfg.town)?;
    let one = |&seed: &u64| -> Result<Trajectory> {
        let mut env = DriveEnv::with_town(cfg.clone(), Arc::clone(&town))?;
        expert_episode(&mut env, seed, max_steps)
    };
    if parallel {
        seeds.par_iter().map(one).collect()
    } else {
        seeds.iter().map(one).collect()
    }
}
