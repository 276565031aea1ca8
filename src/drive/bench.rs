//! Environment throughput measurement (for `uail bench env`).
//!
//! The expert drives a recording run first (untimed); the timed part replays
//! the recorded actions through `reset`/`step` on one thread, so only the
//! environment is measured (resets included, at their natural frequency).
//!
//! ```
//! use uail::drive::bench::{throughput, ThroughputConfig};
//! let report = throughput(&ThroughputConfig { frames: 500, ..Default::default() })?;
//! assert_eq!(report.modes.len(), 2);
//! assert!(report.modes.iter().all(|m| m.frames_per_second > 0.0));
//! # Ok::<(), uail::Error>(())
//! ```

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::env::{DriveConfig, DriveEnv};
use super::expert::{DriveExpert, ExpertConfig};
use super::observation::ObservationMode;
use crate::env::{Action, Environment};
use crate::expert::Expert;
use crate::Result;

/// What to measure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThroughputConfig {
    /// Town.
    pub town: String,
    /// NPC cars.
    pub npcs: usize,
    /// Timed frames per observation mode.
    pub frames: usize,
    /// Seed of the first episode.
    pub seed: u64,
    /// Modes to measure.
    pub modes: Vec<ObservationMode>,
    /// The difficulty preset (its traffic factor applies to `npcs`).
    pub difficulty: crate::drive::Difficulty,
    /// Walkers; `None` takes the preset's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pedestrians: Option<usize>,
}

impl Default for ThroughputConfig {
    fn default() -> Self {
        ThroughputConfig {
            town: "town1".into(),
            npcs: 20,
            frames: 200_000,
            seed: 0,
            modes: vec![ObservationMode::Features, ObservationMode::Camera],
            difficulty: crate::drive::Difficulty::Easy,
            pedestrians: None,
        }
    }
}

impl ThroughputConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        crate::error::check_positive("frames", self.frames)?;
        if self.npcs > super::traffic::MAX_NPCS {
            return Err(crate::Error::invalid(
                "npcs",
                self.npcs,
                "must be at most 62",
            ));
        }
        if self.modes.is_empty() {
            return Err(crate::Error::invalid(
                "modes",
                "[]",
                "name at least one observation mode",
            ));
        }
        Ok(())
    }
}

/// Throughput of one observation mode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModeThroughput {
    /// The mode.
    pub mode: ObservationMode,
    /// Frames stepped.
    pub frames: usize,
    /// Episodes (resets) during the timed run.
    pub episodes: usize,
    /// Wall seconds.
    pub seconds: f64,
    /// Frames per second on one thread.
    pub frames_per_second: f64,
}

/// The report of [`throughput`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThroughputReport {
    /// Town.
    pub town: String,
    /// NPC cars (after the difficulty's traffic factor).
    pub npcs: usize,
    /// The difficulty preset.
    #[serde(default)]
    pub difficulty: crate::drive::Difficulty,
    /// Walkers in the town.
    #[serde(default)]
    pub pedestrians: usize,
    /// Per mode.
    pub modes: Vec<ModeThroughput>,
}

/// Records expert episodes (seed, actions) covering at least `frames` frames.
pub fn record_expert(
    cfg: &DriveConfig,
    seed: u64,
    frames: usize,
) -> Result<Vec<(u64, Vec<Action>)>> {
    let mut env = DriveEnv::new(cfg.clone())?;
    let mut expert = DriveExpert::new(ExpertConfig::default())?;
    let mut out = Vec::new();
    let mut total = 0;
    let mut k = 0;
    while total < frames {
        let s = seed.wrapping_add(k);
        k += 1;
        env.reset(s)?;
        expert.reset(s);
        let mut actions = Vec::new();
        loop {
            let a = expert.act(&env)?;
            let done = env.step(&a)?.done();
            actions.push(a);
            if done {
                break;
            }
        }
        total += actions.len();
        out.push((s, actions));
    }
    Ok(out)
}

/// Replays recorded episodes; returns (frames, episodes).
pub fn replay(
    env: &mut DriveEnv,
    episodes: &[(u64, Vec<Action>)],
    frames: usize,
) -> Result<(usize, usize)> {
    let mut done_frames = 0;
    let mut count = 0;
    'outer: loop {
        for (seed, actions) in episodes {
            env.reset(*seed)?;
            count += 1;
            for a in actions {
                let step = env.step(a)?;
                std::hint::black_box(&step.observation);
                done_frames += 1;
                if done_frames >= frames {
                    break 'outer;
                }
                if step.done() {
                    break;
                }
            }
        }
    }
    Ok((done_frames, count))
}

/// Measures single-thread frames per second for each mode.
pub fn throughput(cfg: &ThroughputConfig) -> Result<ThroughputReport> {
    cfg.validate()?;
    let mut modes = Vec::new();
    for &mode in &cfg.modes {
        let env_cfg = DriveConfig {
            town: cfg.town.clone(),
            npcs: cfg.npcs,
            observation: mode,
            difficulty: cfg.difficulty,
            pedestrians: cfg.pedestrians,
            ..Default::default()
        };
        let recorded = record_expert(&env_cfg, cfg.seed, cfg.frames.min(20_000))?;
        let mut env = DriveEnv::new(env_cfg)?;
        let start = Instant::now();
        let (frames, episodes) = replay(&mut env, &recorded, cfg.frames)?;
        let seconds = start.elapsed().as_secs_f64();
        modes.push(ModeThroughput {
            mode,
            frames,
            episodes,
            seconds,
            frames_per_second: frames as f64 / seconds.max(1e-12),
        });
    }
    Ok(ThroughputReport {
        town: cfg.town.clone(),
        npcs: cfg.difficulty.preset().npcs(cfg.npcs),
        difficulty: cfg.difficulty,
        pedestrians: cfg
            .pedestrians
            .unwrap_or(cfg.difficulty.preset().pedestrians),
        modes,
    })
}
