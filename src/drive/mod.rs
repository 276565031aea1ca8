//! The bundled driving simulator: a stand-in for the paper's CARLA setup.
//!
//! Towns are data ([`map`]): two-way roads with one lane per direction,
//! curbs and sidewalks, T and 4-way junctions with turning arcs; lanes carry
//! Frenet coordinates ([`geometry`]). The ego is a kinematic bicycle
//! ([`vehicle`]) following an A* route with CARLA-style commands ([`route`])
//! among IDM traffic that yields at junctions ([`traffic`]). Infractions are
//! measured as in CARLA's CoRL2017 benchmark ([`infraction`]). The learner
//! sees a feature vector or a bird's-eye raster under one of six weathers
//! ([`observation`], [`camera`], [`weather`]); the [`expert`] drives with
//! privileged state. [`benchmark`] has the suites (CoRL2017-style and the
//! paper's `intersections`), [`render`] draws map views, [`batch`] steps many
//! environments in parallel, [`bench`](mod@bench) measures throughput.
//!
//! ```
//! use uail::drive::{DriveConfig, DriveEnv};
//! use uail::env::Environment;
//!
//! let mut env = DriveEnv::new(DriveConfig { town: "town2".into(), ..Default::default() })?;
//! let obs = env.reset(7)?;
//! assert_eq!(obs.features.len(), uail::drive::observation::FEATURE_NAMES.len());
//! let step = env.step(&[0.0, 0.5])?;
//! assert!(!step.done());
//! # Ok::<(), uail::Error>(())
//! ```

pub mod batch;
pub mod bench;
pub mod benchmark;
pub mod camera;
pub mod centreline;
pub mod difficulty;
pub mod env;
pub mod expert;
pub mod geometry;
pub mod infraction;
pub mod map;
pub mod observation;
pub mod pedestrian;
#[cfg(feature = "plots")]
pub mod render;
pub mod route;
mod suite_policy;
pub mod town;
pub mod traffic;
pub mod vehicle;
pub mod weather;

pub use difficulty::{Difficulty, DifficultyPreset};
pub use env::{DriveConfig, DriveEnv, RouteCase};
pub use expert::{DriveExpert, ExpertConfig, HumanResponse, Style, StyleParams};
pub use observation::ObservationMode;
pub use route::{Command, Route};
pub use suite_policy::run_suite_policy;
pub use town::{LanePoint, Town};
pub use weather::{Weather, WeatherSet};
