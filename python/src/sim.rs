//! The simulation core shared by the single and the vector environment and by
//! the collector: a [`DriveEnv`] with its expert, the suite's cases and
//! weathers, the episode-seed scheme and the last step's facts.

use std::sync::Arc;

use serde::Deserialize;
use uail::drive::benchmark::{cases, Suite};
use uail::drive::camera::{Camera, CameraExtras, SIZE};
use uail::drive::{
    Difficulty, DriveConfig, DriveEnv, DriveExpert, ExpertConfig, ObservationMode, RouteCase,
};
use uail::drive::{Town, Weather, WeatherSet};
use uail::env::{Environment, Event, InfractionKind, Observation};
use uail::expert::Expert;
use uail::rng::derive_seed;
use uail::{Error, Result};

/// The keyword arguments of an environment, as JSON from Python.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSpec {
    /// `town1`, `town2` or a map file.
    #[serde(default = "default_town")]
    pub town: String,
    /// A suite name (its cases are the episodes' routes) or `None` for random routes.
    #[serde(default)]
    pub suite: Option<String>,
    /// NPC cars; `None` is the suite's default (20 without a suite).
    #[serde(default)]
    pub traffic: Option<usize>,
    /// A weather name, or `all`, `train`, `test`.
    #[serde(default = "default_weather")]
    pub weather: String,
    /// `features` or `camera`.
    #[serde(default = "default_observation")]
    pub observation: String,
    /// `normal`, `cautious` or `sporty`.
    #[serde(default = "default_style")]
    pub expert: String,
    /// End the episode at the first collision.
    #[serde(default)]
    pub collision_terminates: bool,
    /// The difficulty preset: `easy`, `paper` or `hard` (docs/DRIVE.md).
    #[serde(default = "default_difficulty")]
    pub difficulty: String,
}

fn default_town() -> String {
    "town1".into()
}
fn default_weather() -> String {
    "clear_noon".into()
}
fn default_observation() -> String {
    "features".into()
}
fn default_style() -> String {
    "normal".into()
}
fn default_difficulty() -> String {
    "easy".into()
}

/// Parses a weather name or set name.
pub fn parse_weathers(name: &str) -> Result<Vec<Weather>> {
    let set = match name {
        "all" => Some(WeatherSet::All),
        "train" => Some(WeatherSet::Train),
        "test" => Some(WeatherSet::Test),
        _ => None,
    };
    if let Some(set) = set {
        return Ok(set.weathers().to_vec());
    }
    Weather::ALL
        .into_iter()
        .find(|w| w.name() == name)
        .map(|w| vec![w])
        .ok_or_else(|| {
            Error::invalid(
                "weather",
                name,
                "unknown weather (clear_noon, after_rain_noon, heavy_rain_noon, clear_sunset, cloudy_after_rain, soft_rain_sunset, or the sets all, train, test)",
            )
        })
}

/// Everything needed to build [`Sim`]s; one town shared by many.
#[derive(Debug, Clone)]
pub struct SimTemplate {
    config: DriveConfig,
    town: Arc<Town>,
    cases: Vec<RouteCase>,
    weathers: Vec<Weather>,
    expert: ExpertConfig,
}

impl SimTemplate {
    /// Validates the spec and loads the town and the suite's cases.
    pub fn new(spec: &SimSpec) -> Result<Self> {
        let observation = match spec.observation.as_str() {
            "features" => ObservationMode::Features,
            "camera" => ObservationMode::Camera,
            other => {
                return Err(Error::invalid(
                    "observation",
                    other,
                    "must be `features` or `camera`",
                ))
            }
        };
        let suite = spec.suite.as_deref().map(Suite::from_name).transpose()?;
        let weathers = parse_weathers(&spec.weather)?;
        let expert = match spec.expert.as_str() {
            "expert" | "normal" => ExpertConfig::default(),
            other => match uail::drive::benchmark::Driver::from_name(&format!("expert:{other}")) {
                Ok(uail::drive::benchmark::Driver::Expert(e)) => e,
                _ => {
                    return Err(Error::invalid(
                        "expert",
                        other,
                        "must be `normal`, `cautious` or `sporty`",
                    ))
                }
            },
        };
        let difficulty = Difficulty::from_name(&spec.difficulty)?;
        if let Some(n) = spec.traffic {
            // Checked here so that the error names the keyword (`traffic`),
            // not the crate's field (`npcs`).
            if n > uail::drive::traffic::MAX_NPCS {
                return Err(Error::invalid(
                    "traffic",
                    n,
                    "must be at most 62 (NPC cars)",
                ));
            }
        }
        let npcs = spec
            .traffic
            .unwrap_or_else(|| suite.map_or(20, |s| s.default_npcs(&spec.town)));
        // The suite's lateral disturbances, as the crate's suite runner
        // applies them (gusts and road crown for lane keeping, else none).
        let disturbance = match suite {
            Some(Suite::LaneKeeping) => uail::drive::env::Disturbance::lane_keeping(),
            _ => uail::drive::env::Disturbance::default(),
        };
        let config = DriveConfig {
            town: spec.town.clone(),
            npcs,
            observation,
            weather: weathers[0],
            collision_terminates: spec.collision_terminates,
            difficulty,
            disturbance,
            ..Default::default()
        };
        config.validate()?;
        let town = Town::named_or_file(&spec.town)?;
        let cases = match suite {
            Some(s) => cases(&town, s)?.into_iter().map(|c| c.route).collect(),
            None => Vec::new(),
        };
        Ok(SimTemplate {
            config,
            town,
            cases,
            weathers,
            expert,
        })
    }

    /// A fresh simulation.
    pub fn build(&self) -> Result<Sim> {
        let env = DriveEnv::with_town(self.config.clone(), Arc::clone(&self.town))?;
        let expert = DriveExpert::new(self.expert)?;
        let mut sim = Sim {
            env,
            expert,
            expert_cfg: self.expert,
            cases: self.cases.clone(),
            weathers: self.weathers.clone(),
            base_seed: 0,
            episode: 0,
            observation: Observation::default(),
            last: StepFacts::default(),
            camera: Camera::default(),
        };
        sim.reset(Some(0), None, None)?;
        Ok(sim)
    }

    /// Length of the feature vector.
    pub fn feature_dim(&self) -> usize {
        match self.config.observation {
            ObservationMode::Features => uail::drive::observation::FEATURE_NAMES.len(),
            ObservationMode::Camera => uail::drive::observation::CAMERA_FEATURES,
        }
    }

    /// Whether observations carry a camera image.
    pub fn camera(&self) -> bool {
        self.config.observation == ObservationMode::Camera
    }

    /// Number of suite cases (0 for random routes).
    pub fn num_cases(&self) -> usize {
        self.cases.len()
    }
}

/// What one step (or reset) produced besides the observation.
#[derive(Debug, Clone, Default)]
pub struct StepFacts {
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    /// Infractions of the step: collision, offroad, opposite lane.
    pub infractions: [u8; 3],
    /// Other infraction kinds (user maps never produce them today).
    pub other: Vec<String>,
    pub progress_m: f64,
    pub goal: bool,
    pub expert_action: [f32; 2],
    pub command: u8,
    pub case: Option<usize>,
    pub weather: Weather,
    pub seed: u64,
}

/// One environment, its expert and its episode bookkeeping.
#[derive(Debug, Clone)]
pub struct Sim {
    pub env: DriveEnv,
    pub expert: DriveExpert,
    expert_cfg: ExpertConfig,
    cases: Vec<RouteCase>,
    weathers: Vec<Weather>,
    base_seed: u64,
    episode: u64,
    pub observation: Observation,
    pub last: StepFacts,
    camera: Camera,
}

/// Index names of [`StepFacts::infractions`].
pub const INFRACTIONS: [&str; 3] = ["collision", "offroad", "opposite_lane"];

impl Sim {
    /// Starts an episode. `seed = Some(s)` starts a new seed sequence at `s`;
    /// `None` continues it (episode `k` of base seed `s` runs on
    /// `derive_seed(s, k)`). `case` and `weather` override the choice drawn
    /// from the episode's seed. A reset that fails (a case out of range)
    /// leaves the seed sequence as it was.
    pub fn reset(
        &mut self,
        seed: Option<u64>,
        case: Option<usize>,
        weather: Option<Weather>,
    ) -> Result<()> {
        let (base, episode) = match seed {
            Some(s) => (s, 0),
            None => (self.base_seed, self.episode.wrapping_add(1)),
        };
        let episode_seed = match seed {
            Some(s) => s,
            None => derive_seed(base, episode),
        };
        self.reset_exact(episode_seed, case, weather)?;
        self.base_seed = base;
        self.episode = episode;
        Ok(())
    }

    /// Starts an episode on exactly `episode_seed` (the collector's seeds).
    pub fn reset_exact(
        &mut self,
        episode_seed: u64,
        case: Option<usize>,
        weather: Option<Weather>,
    ) -> Result<()> {
        let case = match case {
            Some(c) if c >= self.cases.len() => {
                return Err(Error::Inconsistent(format!(
                    "invalid parameter `case` = {c}: must be below the number of suite cases ({})",
                    self.cases.len()
                )))
            }
            Some(c) => Some(c),
            None if self.cases.is_empty() => None,
            None => Some((derive_seed(episode_seed, 0xCA5E) % self.cases.len() as u64) as usize),
        };
        let weather = weather.unwrap_or_else(|| {
            self.weathers[(derive_seed(episode_seed, 0x3EA7) % self.weathers.len() as u64) as usize]
        });
        self.env.set_case(case.map(|c| self.cases[c]))?;
        self.env.set_weather(weather);
        self.observation = self.env.reset(episode_seed)?;
        self.expert.reset(episode_seed);
        self.last = StepFacts {
            case,
            weather,
            seed: episode_seed,
            ..StepFacts::default()
        };
        self.refresh_expert()?;
        Ok(())
    }

    fn refresh_expert(&mut self) -> Result<()> {
        let a = self.expert.act(&self.env)?;
        self.last.expert_action = [a[0], a[1]];
        self.last.command = self.observation.command;
        Ok(())
    }

    /// Steps with `action` (checked by the environment: length 2, finite).
    pub fn step(&mut self, action: &[f32]) -> Result<()> {
        let mut step = self.env.step(action)?;
        self.observation = std::mem::take(&mut step.observation);
        self.record(&step)
    }

    /// Like [`step`](Self::step), also returning the library's step.
    pub fn step_raw(&mut self, action: &[f32]) -> Result<uail::env::Step> {
        let step = self.env.step(action)?;
        self.observation = step.observation.clone();
        self.record(&step)?;
        Ok(step)
    }

    /// The step's facts into `last`, and the expert's action for the new state.
    fn record(&mut self, step: &uail::env::Step) -> Result<()> {
        let last = &mut self.last;
        last.reward = step.reward;
        last.terminated = step.terminated;
        last.truncated = step.truncated;
        last.infractions = [0; 3];
        last.other.clear();
        last.progress_m = 0.0;
        last.goal = false;
        for event in &step.events {
            match event {
                Event::Infraction(InfractionKind::Collision) => last.infractions[0] += 1,
                Event::Infraction(InfractionKind::Offroad) => last.infractions[1] += 1,
                Event::Infraction(InfractionKind::OppositeLane) => last.infractions[2] += 1,
                Event::Infraction(InfractionKind::RedLight) => last.other.push("red_light".into()),
                Event::Infraction(InfractionKind::PedestrianCollision) => {
                    last.other.push("pedestrian_collision".into())
                }
                Event::Infraction(InfractionKind::Other(name)) => last.other.push(name.clone()),
                Event::Progress { meters } => last.progress_m += meters,
                Event::GoalReached => last.goal = true,
            }
        }
        self.refresh_expert()
    }

    /// The bundled expert's configuration.
    pub fn expert_config(&self) -> ExpertConfig {
        self.expert_cfg
    }

    /// Whether the episode is over.
    pub fn done(&self) -> bool {
        self.last.terminated || self.last.truncated
    }

    /// Ego `[x, y, heading, speed]`.
    pub fn pose(&self) -> [f64; 4] {
        let e = self.env.ego();
        [e.pos.x, e.pos.y, e.heading, e.speed]
    }

    /// The bird's-eye view (clear weather, no noise) as `scale·64 × scale·64 × 3`
    /// RGB bytes, row-major.
    pub fn render(&mut self, scale: usize) -> Vec<u8> {
        let mut image = uail::env::Image::zeros(3, SIZE, SIZE);
        // The walkers, crosswalks and lights as the simulation has them.
        let extras = CameraExtras {
            walkers: self.env.pedestrians(),
            crosswalks: !self.env.pedestrians().is_empty(),
            time_s: self.env.time_s(),
        };
        self.camera.render(
            self.env.town(),
            self.env.ego(),
            self.env.npcs(),
            &extras,
            &Weather::ClearNoon.effect(),
            0,
            &mut image,
        );
        let side = SIZE * scale;
        let mut out = vec![0u8; side * side * 3];
        for row in 0..side {
            for col in 0..side {
                for c in 0..3 {
                    out[(row * side + col) * 3 + c] = image.get(c, row / scale, col / scale);
                }
            }
        }
        out
    }
}

/// The observation's image as height × width × channels bytes.
pub fn image_hwc(observation: &Observation) -> Option<(usize, usize, usize, Vec<u8>)> {
    let image = observation.image.as_ref()?;
    let (c, h, w) = (image.channels, image.height, image.width);
    let mut out = vec![0u8; c * h * w];
    write_image_hwc(observation, &mut out);
    Some((h, w, c, out))
}

/// [`image_hwc`] into `out` (left as it is without an image or when its
/// length is not the image's).
pub fn write_image_hwc(observation: &Observation, out: &mut [u8]) {
    let Some(image) = observation.image.as_ref() else {
        return;
    };
    let (c, h, w) = (image.channels, image.height, image.width);
    if out.len() != c * h * w {
        return;
    }
    for ch in 0..c {
        for row in 0..h {
            for col in 0..w {
                out[(row * w + col) * c + ch] = image.pixels[(ch * h + row) * w + col];
            }
        }
    }
}
