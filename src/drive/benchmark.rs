//! Benchmark suites and the suite runner.
//!
//! * `intersections` (the paper's): every junction approach of the town with
//!   each turn it allows, balanced to equal numbers of left, right and
//!   straight cases; each starts 40 m before the junction at rest and ends
//!   25 m into the exit road. Traffic: 20 cars in town1, 15 in town2.
//! * CoRL2017-style `straight`, `one_turn`, `navigation` (no traffic) and
//!   `navigation_dynamic` (traffic): 25 start/goal pairs each, drawn from the
//!   town's spawn points with a fixed seed and classified by the turns of
//!   the planned route.
//!
//! [`run_suite`] runs a driver for N episodes (case `i mod cases`, weather
//! cycling through the chosen set) in parallel with rayon; every episode is
//! seeded from the suite seed and its index, so the report is the same on
//! any number of threads.
//!
//! ```
//! use uail::drive::benchmark::{run_suite, Driver, Suite, SuiteConfig};
//! let report = run_suite(&SuiteConfig {
//!     town: "town2".into(),
//!     suite: Suite::Intersections,
//!     episodes: 3,
//!     driver: Driver::Expert(Default::default()),
//!     ..Default::default()
//! })?;
//! assert_eq!(report.report.summary.episodes, 3);
//! # Ok::<(), uail::Error>(())
//! ```

use std::sync::Arc;

use rand::seq::SliceRandom;
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::difficulty::Difficulty;
use super::env::{Disturbance, DriveConfig, DriveEnv, RouteCase};
use super::expert::{DriveExpert, ExpertConfig, Style};
use super::observation::ObservationMode;
use super::route::{Command, Route};
use super::town::{LaneKind, Town, Turn};
use super::weather::{Weather, WeatherSet};
use crate::eval::{
    self, Agent, EpisodeReport, EpisodeSpec, EvalReport, ExpertAgent, RandomAgent, ZeroAgent,
};
use crate::rng::{derive_seed, rng_from_seed};
use crate::{Error, Result};

/// A benchmark suite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Suite {
    /// The paper's junction suite: equal left, right and straight cases.
    #[default]
    Intersections,
    /// CoRL2017 "straight": no turn.
    Straight,
    /// CoRL2017 "one turn".
    OneTurn,
    /// CoRL2017 "navigation": any route, no traffic.
    Navigation,
    /// CoRL2017 "navigation with dynamic obstacles".
    NavigationDynamic,
    /// Lane keeping (after highway-env's lane-keeping-v0): long routes
    /// driven under lateral gusts and a road crown, no traffic.
    LaneKeeping,
}

impl Suite {
    /// All suites.
    pub const ALL: [Suite; 6] = [
        Suite::Intersections,
        Suite::Straight,
        Suite::OneTurn,
        Suite::Navigation,
        Suite::NavigationDynamic,
        Suite::LaneKeeping,
    ];

    /// The snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            Suite::Intersections => "intersections",
            Suite::Straight => "straight",
            Suite::OneTurn => "one_turn",
            Suite::Navigation => "navigation",
            Suite::NavigationDynamic => "navigation_dynamic",
            Suite::LaneKeeping => "lane_keeping",
        }
    }

    /// Parses a name as printed by [`name`](Self::name).
    pub fn from_name(name: &str) -> Result<Self> {
        Suite::ALL
            .into_iter()
            .find(|s| s.name() == name)
            .ok_or_else(|| {
                Error::invalid(
                    "suite",
                    name,
                    "unknown suite (intersections, straight, one_turn, navigation, navigation_dynamic, lane_keeping)",
                )
            })
    }

    /// Default traffic in `town`: CoRL2017 uses 20 cars in town 1 and 15 in
    /// town 2 for the dynamic task; the static tasks have none.
    pub fn default_npcs(self, town: &str) -> usize {
        match self {
            Suite::Intersections | Suite::NavigationDynamic => {
                if town == "town2" {
                    15
                } else {
                    20
                }
            }
            _ => 0,
        }
    }
}

/// One benchmark case.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Case {
    /// Start and goal.
    pub route: RouteCase,
    /// Group label: the turn for intersection cases, the suite name otherwise.
    pub label: String,
    /// Planned route length (metres).
    pub length_m: f64,
}

/// The cases of `suite` in `town`, in a fixed order.
pub fn cases(town: &Town, suite: Suite) -> Result<Vec<Case>> {
    match suite {
        Suite::Intersections => intersection_cases(town),
        Suite::LaneKeeping => lane_keeping_cases(town),
        _ => corl_cases(town, suite),
    }
}

/// Whether `suite` can be built in `town`: the junction suites need
/// junctions (the lane-keeping track has none).
pub fn applicable(town: &Town, suite: Suite) -> bool {
    cases(town, suite).is_ok()
}

/// 25 routes (fixed-seed draws between spawn points) whose length is a
/// quarter to a half of the town's road length.
fn lane_keeping_cases(town: &Town) -> Result<Vec<Case>> {
    let sp = &town.spawn_points;
    let total = town.road_length_m();
    let (lo, hi) = (0.25 * total, 0.5 * total);
    let mut rng = rng_from_seed(derive_seed(0x1A4E_C0DE, 6));
    let mut out: Vec<Case> = Vec::new();
    for _ in 0..20_000 {
        if out.len() == 25 {
            break;
        }
        let a = sp[rng.random_range(0..sp.len())];
        let b = sp[rng.random_range(0..sp.len())];
        let Ok(route) = Route::plan(town, a, b) else {
            continue;
        };
        if (lo..=hi).contains(&route.length)
            && !out.iter().any(|c| c.route.start == a && c.route.goal == b)
        {
            out.push(Case {
                route: RouteCase { start: a, goal: b },
                label: Suite::LaneKeeping.name().to_string(),
                length_m: route.length,
            });
        }
    }
    if out.len() < 25 {
        return Err(Error::invalid(
            "town",
            &town.name,
            "has too few long routes for the lane_keeping suite (need 25)",
        ));
    }
    Ok(out)
}

fn intersection_cases(town: &Town) -> Result<Vec<Case>> {
    let mut by_turn: [Vec<Case>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    for (id, lane) in town.lanes.iter().enumerate() {
        let Some((_, turn)) = town.junction_turn(id) else {
            continue;
        };
        let LaneKind::Connector { from, .. } = lane.kind else {
            continue;
        };
        let exit = lane.succ[0];
        let len_in = town.lanes[from].length();
        let start = town.point_before(from, len_in, 40.0);
        let goal = town.point_after(exit, 25.0);
        let route = Route::plan(town, start, goal)?;
        let k = match turn {
            Turn::Left => 0,
            Turn::Right => 1,
            Turn::Straight => 2,
        };
        by_turn[k].push(Case {
            route: RouteCase { start, goal },
            label: Command::from_turn(turn).name().to_string(),
            length_m: route.length,
        });
    }
    let n = by_turn.iter().map(Vec::len).min().unwrap_or(0);
    if n == 0 {
        return Err(Error::invalid(
            "town",
            &town.name,
            "needs junctions with left, right and straight connections for the intersections suite",
        ));
    }
    // Balance: a fixed-seed choice of n cases of each turn, interleaved.
    let mut rng = rng_from_seed(0x1A7E_25EC);
    for list in &mut by_turn {
        list.shuffle(&mut rng);
        list.truncate(n);
    }
    let mut out = Vec::with_capacity(3 * n);
    for i in 0..n {
        for list in &by_turn {
            out.push(list[i].clone());
        }
    }
    Ok(out)
}

fn corl_cases(town: &Town, suite: Suite) -> Result<Vec<Case>> {
    let sp = &town.spawn_points;
    // Navigation with and without traffic share their poses, as in CoRL2017.
    let key = if suite == Suite::NavigationDynamic {
        Suite::Navigation
    } else {
        suite
    };
    let mut rng = rng_from_seed(derive_seed(0xC0_2017, key as u64));
    let mut out = Vec::new();
    let scale = town.road_length_m() / 2000.0;
    for _ in 0..20_000 {
        if out.len() == 25 {
            break;
        }
        let a = sp[rng.random_range(0..sp.len())];
        let b = sp[rng.random_range(0..sp.len())];
        let Ok(route) = Route::plan(town, a, b) else {
            continue;
        };
        let turns = route.turns(town);
        let bends = route
            .lanes
            .iter()
            .filter(|&&l| {
                matches!(town.lanes[l].kind, LaneKind::Connector { .. })
                    && town.lanes[l].seg.curvature() != 0.0
            })
            .count();
        let non_straight = turns.iter().filter(|t| **t != Turn::Straight).count();
        let ok = match suite {
            Suite::Straight => {
                bends == 0 && (60.0..=250.0 * scale.max(0.5)).contains(&route.length)
            }
            Suite::OneTurn => {
                bends == 1 && non_straight == 1 && route.length <= 400.0 * scale.max(0.5)
            }
            _ => non_straight >= 2 && route.length >= 150.0 * scale.min(1.0),
        };
        if ok
            && !out
                .iter()
                .any(|c: &Case| c.route.start == a && c.route.goal == b)
        {
            out.push(Case {
                route: RouteCase { start: a, goal: b },
                label: suite.name().to_string(),
                length_m: route.length,
            });
        }
    }
    if out.len() < 25 {
        return Err(Error::invalid(
            "town",
            &town.name,
            "has too few routes of this suite's kind (need 25)",
        ));
    }
    Ok(out)
}

/// Who drives.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Driver {
    /// The expert with its configuration.
    Expert(ExpertConfig),
    /// Always `[0, 0]`.
    Zero,
    /// Uniform random actions.
    Random,
}

impl Driver {
    /// Parses `expert` (normal style), `expert:cautious`, `expert:normal`,
    /// `expert:sporty`, `zero` or `random` (for command lines).
    pub fn from_name(name: &str) -> Result<Self> {
        let style = |s| {
            Driver::Expert(ExpertConfig {
                style: s,
                ..Default::default()
            })
        };
        match name {
            "expert" | "expert:normal" => Ok(style(Style::Normal)),
            "expert:cautious" => Ok(style(Style::Cautious)),
            "expert:sporty" => Ok(style(Style::Sporty)),
            "zero" => Ok(Driver::Zero),
            "random" => Ok(Driver::Random),
            _ => Err(Error::invalid(
                "driver",
                name,
                "unknown driver (expert, expert:cautious, expert:normal, expert:sporty, zero, random)",
            )),
        }
    }
}

impl Default for Driver {
    fn default() -> Self {
        Driver::Expert(ExpertConfig::default())
    }
}

/// What [`run_suite`] runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuiteConfig {
    /// `town1`, `town2` or a map file.
    pub town: String,
    /// The suite.
    pub suite: Suite,
    /// Number of episodes (cycling through the cases).
    pub episodes: usize,
    /// The driver (for a learner's policy use [`run_suite_with`]).
    pub driver: Driver,
    /// Weathers to cycle through.
    pub weathers: WeatherSet,
    /// NPC count; `None` uses [`Suite::default_npcs`].
    pub npcs: Option<usize>,
    /// Observation mode.
    pub observation: ObservationMode,
    /// Master seed.
    pub seed: u64,
    /// Run episodes on the rayon pool (results are identical either way).
    pub parallel: bool,
    /// Lateral disturbances; `None` uses the suite's
    /// ([`Disturbance::lane_keeping`] for `lane_keeping`, none otherwise).
    pub disturbance: Option<Disturbance>,
    /// The difficulty preset (its traffic factor applies to `npcs`).
    pub difficulty: Difficulty,
    /// Walkers; `None` takes the preset's (40 in `hard`, else 0).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pedestrians: Option<usize>,
}

impl Default for SuiteConfig {
    fn default() -> Self {
        SuiteConfig {
            town: "town1".into(),
            suite: Suite::Intersections,
            episodes: 100,
            driver: Driver::default(),
            weathers: WeatherSet::All,
            npcs: None,
            observation: ObservationMode::Features,
            seed: 0,
            parallel: true,
            disturbance: None,
            difficulty: Difficulty::Easy,
            pedestrians: None,
        }
    }
}

impl SuiteConfig {
    /// Checks every field (the town is checked when it is loaded).
    pub fn validate(&self) -> Result<()> {
        crate::error::check_positive("episodes", self.episodes)?;
        if let Some(n) = self.npcs {
            if n > super::traffic::MAX_NPCS {
                return Err(Error::invalid("npcs", n, "must be at most 62"));
            }
        }
        if let Driver::Expert(e) = self.driver {
            e.validate()?;
        }
        Ok(())
    }
}

/// The result of a suite run (serde-serialisable for `--json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteReport {
    /// Town name.
    pub town: String,
    /// Suite name.
    pub suite: String,
    /// Driver description.
    pub driver: String,
    /// NPC count (after the difficulty's traffic factor).
    pub npcs: usize,
    /// The difficulty preset.
    #[serde(default)]
    pub difficulty: Difficulty,
    /// Weathers used.
    pub weathers: Vec<Weather>,
    /// Number of distinct cases.
    pub cases: usize,
    /// Summary, per-label (command) summaries and per-episode results.
    pub report: EvalReport,
    /// Per-weather summaries.
    pub by_weather: std::collections::BTreeMap<String, eval::Summary>,
}

/// The infraction kinds the driving suites report (even at zero).
pub const INFRACTION_KINDS: [&str; 4] = ["collision", "offroad", "opposite_lane", "red_light"];

/// The kinds reported where walkers run (`hard`): pedestrian collisions too.
pub const INFRACTION_KINDS_WITH_PEDESTRIANS: [&str; 5] = [
    "collision",
    "offroad",
    "opposite_lane",
    "pedestrian_collision",
    "red_light",
];

/// The kinds a suite reports with `pedestrians` walkers (the pedestrian
/// kind only where walkers run, so `easy` and `paper` reports are as before).
pub fn infraction_kinds(pedestrians: usize) -> &'static [&'static str] {
    if pedestrians > 0 {
        &INFRACTION_KINDS_WITH_PEDESTRIANS
    } else {
        &INFRACTION_KINDS
    }
}

/// Runs a built-in driver on a suite.
pub fn run_suite(cfg: &SuiteConfig) -> Result<SuiteReport> {
    let name = match cfg.driver {
        Driver::Expert(e) => format!("expert:{:?}", e.style).to_lowercase(),
        Driver::Zero => "zero".into(),
        Driver::Random => "random".into(),
    };
    cfg.validate()?;
    let driver = cfg.driver;
    run_suite_with(cfg, &name, move || -> Box<dyn Agent<DriveEnv> + Send> {
        match driver {
            // Validated above.
            Driver::Expert(e) => match DriveExpert::new(e) {
                Ok(x) => Box::new(ExpertAgent(x)),
                Err(_) => Box::new(ZeroAgent),
            },
            Driver::Zero => Box::new(ZeroAgent),
            Driver::Random => Box::new(RandomAgent::new(0x5A4D)),
        }
    })
}

/// Runs any agent on a suite; `make_agent` builds one agent per worker
/// (agents are reset with each episode's seed, so results do not depend on
/// which worker ran an episode).
pub fn run_suite_with<A, F>(
    cfg: &SuiteConfig,
    driver_name: &str,
    make_agent: F,
) -> Result<SuiteReport>
where
    A: Agent<DriveEnv> + ?Sized,
    F: Fn() -> Box<A> + Sync,
{
    cfg.validate()?;
    let town = Town::named_or_file(&cfg.town)?;
    let all_cases = cases(&town, cfg.suite)?;
    let weathers = cfg.weathers.weathers();
    let npcs = cfg.npcs.unwrap_or(cfg.suite.default_npcs(&cfg.town));
    let disturbance = cfg
        .disturbance
        .unwrap_or(if cfg.suite == Suite::LaneKeeping {
            Disturbance::lane_keeping()
        } else {
            Disturbance::default()
        });
    let base = DriveConfig {
        town: cfg.town.clone(),
        npcs,
        observation: cfg.observation,
        disturbance,
        difficulty: cfg.difficulty,
        pedestrians: cfg.pedestrians,
        ..Default::default()
    };
    base.validate()?;
    let plan: Vec<(usize, Weather, EpisodeSpec)> = (0..cfg.episodes)
        .map(|i| {
            let c = i % all_cases.len();
            let w = weathers[(i + i / all_cases.len()) % weathers.len()];
            let seed = derive_seed(cfg.seed, i as u64);
            (c, w, EpisodeSpec::labeled(seed, all_cases[c].label.clone()))
        })
        .collect();
    let run = |chunk: &[(usize, Weather, EpisodeSpec)]| -> Result<Vec<(Weather, EpisodeReport)>> {
        let mut env = DriveEnv::with_town(base.clone(), Arc::clone(&town))?;
        let mut agent = make_agent();
        chunk
            .iter()
            .map(|(c, w, spec)| {
                env.set_weather(*w);
                env.set_case(Some(all_cases[*c].route))?;
                let max = 100_000;
                eval::run_episode(&mut env, &mut *agent, spec, max).map(|r| (*w, r))
            })
            .collect()
    };
    let results: Vec<(Weather, EpisodeReport)> = if cfg.parallel {
        plan.par_chunks(4)
            .map(run)
            .collect::<Result<Vec<_>>>()?
            .into_iter()
            .flatten()
            .collect()
    } else {
        run(&plan)?
    };
    let mut by_weather_eps: std::collections::BTreeMap<String, Vec<EpisodeReport>> =
        Default::default();
    for (w, r) in &results {
        by_weather_eps
            .entry(w.name().to_string())
            .or_default()
            .push(r.clone());
    }
    let kinds = infraction_kinds(base.pedestrian_count());
    let by_weather = by_weather_eps
        .into_iter()
        .map(|(w, eps)| (w, eval::summarize_with_kinds(&eps, kinds)))
        .collect();
    let episodes: Vec<EpisodeReport> = results.into_iter().map(|(_, r)| r).collect();
    Ok(SuiteReport {
        town: town.name.clone(),
        suite: cfg.suite.name().to_string(),
        driver: driver_name.to_string(),
        npcs: cfg.difficulty.preset().npcs(npcs),
        difficulty: cfg.difficulty,
        weathers: weathers.to_vec(),
        cases: all_cases.len(),
        report: eval::report(episodes, kinds),
        by_weather,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_reports_serialise() {
        assert_eq!(Suite::from_name("one_turn").unwrap(), Suite::OneTurn);
        assert!(Suite::from_name("loop").is_err());
        assert_eq!(Driver::from_name("zero").unwrap(), Driver::Zero);
        assert!(
            matches!(Driver::from_name("expert:sporty").unwrap(), Driver::Expert(c) if c.style == Style::Sporty)
        );
        assert!(Driver::from_name("human").is_err());
        let r = run_suite(&SuiteConfig {
            town: "town2".into(),
            episodes: 3,
            parallel: false,
            ..Default::default()
        })
        .unwrap();
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["report"]["summary"]["episodes"], 3);
        assert!(json["report"]["summary"]["km_per_infraction_text"]
            .as_str()
            .unwrap()
            .starts_with("> "));
        assert_eq!(r.report.by_label.len(), 3);
        // Parallel and sequential runs agree.
        let p = run_suite(&SuiteConfig {
            town: "town2".into(),
            episodes: 3,
            ..Default::default()
        })
        .unwrap();
        assert_eq!(p, r);
        let e = run_suite(&SuiteConfig {
            episodes: 0,
            ..Default::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("episodes"));
    }
}
