//! The uncertainty studies: Table I (median uncertainty by scenario and
//! command) and the per-frame signals behind Fig. 3's ROC curves.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::world::{CycleExpert, WeatherCycle};
use super::RocResult;
use crate::drive::benchmark::{cases, Suite};
use crate::drive::{DriveConfig, DriveEnv, ExpertConfig, Town, Weather};
use crate::env::{Environment, Event, Observation};
use crate::expert::Expert;
use crate::policy::network::NetworkPolicy;
use crate::report::{label_with_buffer, Bootstrap, Draw, Interval, Roc};
use crate::rng::{derive_seed, rng_from_seed};
use crate::uncertainty::{PaperScore, Samples};
use crate::Result;

/// MC-Dropout samples per frame, as in the paper.
pub(crate) const SAMPLES: usize = 20;
/// Episodes are cut here whatever the environment's own timeout.
const MAX_STEPS: usize = 5_000;
/// Command names by code.
pub(crate) const COMMANDS: [&str; 4] = ["follow", "left", "right", "straight"];

/// One Table I row: a scenario's median total uncertainty per command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Table1Row {
    /// `town1` or `town2`.
    pub town: String,
    /// Seen (training) or unseen weathers.
    pub seen_weather: bool,
    /// Whether other cars drive.
    pub agents: bool,
    /// Median `U_steer + α U_throttle` per command (follow, left, right,
    /// straight); `None` where no frame had the command.
    pub medians: [Option<f64>; 4],
    /// Frames per command.
    pub frames: [usize; 4],
    /// 95 % intervals of the medians: bootstrap over the scenario's
    /// episodes (`None` where the command had no frame, or too few episodes).
    #[serde(default)]
    pub median_intervals: [Option<Interval>; 4],
    /// Episodes the expert drove in this scenario.
    #[serde(default)]
    pub episodes: usize,
}

/// Table I with the paper's averages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Table1 {
    /// The five scenarios.
    pub rows: Vec<Table1Row>,
    /// Mean of the town1 rows' medians.
    pub town1_avg: f64,
    /// Mean of the town2 rows' medians.
    pub town2_avg: f64,
    /// Mean of the seen-weather rows' medians.
    pub seen_avg: f64,
    /// Mean of the unseen-weather rows' medians.
    pub unseen_avg: f64,
    /// `town2_avg − town1_avg` with a 95 % interval (episodes resampled
    /// within each scenario).
    #[serde(default)]
    pub town2_minus_town1: Option<Interval>,
    /// `unseen_avg − seen_avg` with a 95 % interval.
    #[serde(default)]
    pub unseen_minus_seen: Option<Interval>,
}

/// Resamples behind Table I's intervals (each replicate takes medians of
/// thousands of frames, so fewer than the comparison's 2,000).
const TABLE1_RESAMPLES: usize = 1_000;

/// The median of command `command`'s values in the drawn episodes.
fn drawn_median(
    values: &[Vec<[Vec<f64>; 4]>],
    draw: &Draw,
    command: usize,
    scratch: &mut Vec<f64>,
) -> f64 {
    scratch.clear();
    for &(g, m) in draw {
        scratch.extend_from_slice(&values[g][m][command]);
    }
    median(scratch).unwrap_or(f64::NAN)
}

/// What the starter model's uncertainty looked like at one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameSignals {
    /// The frame's command code.
    pub command: u8,
    /// `SD` of the steering samples.
    pub sd_steer: f64,
    /// `SD` of the throttle samples.
    pub sd_throttle: f64,
    /// The paper's total `U`.
    pub total_u: f64,
    /// Ego position (east, north), metres.
    pub position: (f64, f64),
    /// An infraction happened during this frame's step.
    pub infraction: bool,
}

fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    Some(if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    })
}

fn mean(values: impl IntoIterator<Item = f64>) -> f64 {
    let (sum, n) = values
        .into_iter()
        .fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
}

fn score_frame(
    score: &PaperScore,
    samples: &Samples,
    previous: Option<&Samples>,
) -> Result<(f64, f64, f64)> {
    let terms = score.terms(samples, previous)?;
    let sd = |j: usize| terms.get(j).map_or(0.0, |t| t.sd);
    Ok((sd(0), sd(1), score.total(&terms)))
}

/// A Table I scenario: the town, seen weathers or not, NPC cars.
type Scenario<'a> = (&'a Arc<Town>, bool, usize);

/// Table I: the expert drives each scenario while the model's MC-Dropout
/// uncertainty is measured at every frame.
pub fn table1(
    policy: &NetworkPolicy,
    towns: (&Arc<Town>, &Arc<Town>),
    base: &DriveConfig,
    frames: usize,
    seed: u64,
) -> Result<Table1> {
    let scenarios: [Scenario<'_>; 5] = [
        (towns.0, true, 0),
        (towns.0, true, 20),
        (towns.0, false, 20),
        (towns.1, true, 15),
        (towns.1, false, 15),
    ];
    // Each scenario has its own world, generator and copy of the model:
    // the scenarios run as independent jobs.
    let items: Vec<(usize, Scenario<'_>, NetworkPolicy)> = scenarios
        .iter()
        .enumerate()
        .map(|(index, &scenario)| (index, scenario, policy.clone()))
        .collect();
    let done = super::jobs::par_map(items, |(index, (town, seen, npcs), mut model)| {
        let score = PaperScore::default();
        let weathers: &[Weather] = if seen {
            &Weather::TRAIN
        } else {
            &Weather::TEST
        };
        let mut env = WeatherCycle::new(town, base, npcs, weathers)?;
        let mut expert = CycleExpert::new(ExpertConfig::default())?;
        let scenario_seed = derive_seed(seed, 0x7AB1E + index as u64);
        let mut rng = rng_from_seed(scenario_seed);
        let mut by_command: [Vec<f64>; 4] = Default::default();
        let mut per_episode: Vec<[Vec<f64>; 4]> = Vec::new();
        let mut collected = 0;
        for episode in 0.. {
            if collected >= frames {
                break;
            }
            per_episode.push(Default::default());
            let episode_seed = derive_seed(scenario_seed, episode);
            let mut observation = env.reset(episode_seed)?;
            expert.reset(episode_seed);
            let mut previous: Option<Samples> = None;
            for _ in 0..MAX_STEPS {
                let samples = model.sample(&observation, SAMPLES, &mut rng)?;
                let (_, _, u) = score_frame(&score, &samples, previous.as_ref())?;
                let command = usize::from(observation.command).min(3);
                by_command[command].push(u);
                if let Some(last) = per_episode.last_mut() {
                    last[command].push(u);
                }
                collected += 1;
                previous = Some(samples);
                let step = env.step(&expert.act(&env)?)?;
                if step.done() || collected >= frames {
                    break;
                }
                observation = step.observation;
            }
        }
        let frames_per_command = [0, 1, 2, 3].map(|c| by_command[c].len());
        let medians = by_command.map(|mut v| median(&mut v));
        let boot = Bootstrap {
            resamples: TABLE1_RESAMPLES,
            level: 0.95,
            seed: derive_seed(scenario_seed, 0xB007),
        };
        let grouped = vec![per_episode];
        let mut scratch = Vec::new();
        let median_intervals = [0, 1, 2, 3].map(|c| {
            medians[c]?;
            boot.stream(c as u64)
                .clustered(&[grouped[0].len()], |d| {
                    drawn_median(&grouped, d, c, &mut scratch)
                })
                .ok()
        });
        let row = Table1Row {
            town: town.name.clone(),
            seen_weather: seen,
            agents: npcs > 0,
            medians,
            frames: frames_per_command,
            median_intervals,
            episodes: grouped[0].len(),
        };
        Ok((row, grouped))
    })?;
    let mut rows = Vec::new();
    let mut scenario_episodes: Vec<Vec<[Vec<f64>; 4]>> = Vec::new();
    for (row, grouped) in done {
        rows.push(row);
        scenario_episodes.extend(grouped);
    }
    let avg = |keep: &dyn Fn(&Table1Row) -> bool| {
        mean(
            rows.iter()
                .filter(|r| keep(r))
                .flat_map(|r| r.medians.iter().flatten().copied()),
        )
    };
    // The two differences, episodes resampled within each scenario.
    let sizes: Vec<usize> = scenario_episodes.iter().map(Vec::len).collect();
    let boot = Bootstrap {
        resamples: TABLE1_RESAMPLES,
        level: 0.95,
        seed: derive_seed(seed, 0xB008),
    };
    let difference =
        |stream: u64, a: &dyn Fn(&Table1Row) -> bool, b: &dyn Fn(&Table1Row) -> bool| {
            let mut scratch = Vec::new();
            boot.stream(stream)
                .stratified(&sizes, |draw| {
                    let (mut sum, mut n) = ([0.0; 2], [0usize; 2]);
                    for (k, row) in rows.iter().enumerate() {
                        let picked: Vec<(usize, usize)> =
                            draw.iter().copied().filter(|&(g, _)| g == k).collect();
                        for c in 0..4 {
                            if row.medians[c].is_none() {
                                continue;
                            }
                            let m = drawn_median(&scenario_episodes, &picked, c, &mut scratch);
                            for (side, keep) in [a, b].iter().enumerate() {
                                if keep(row) && !m.is_nan() {
                                    sum[side] += m;
                                    n[side] += 1;
                                }
                            }
                        }
                    }
                    if n[0] == 0 || n[1] == 0 {
                        f64::NAN
                    } else {
                        sum[0] / n[0] as f64 - sum[1] / n[1] as f64
                    }
                })
                .ok()
        };
    let (t1, t2) = (towns.0.name.clone(), towns.1.name.clone());
    let town2_minus_town1 = difference(1, &|r| r.town == t2, &|r| r.town == t1);
    let unseen_minus_seen = difference(2, &|r| !r.seen_weather, &|r| r.seen_weather);
    Ok(Table1 {
        town1_avg: avg(&|r| r.town == towns.0.name),
        town2_avg: avg(&|r| r.town == towns.1.name),
        seen_avg: avg(&|r| r.seen_weather),
        unseen_avg: avg(&|r| !r.seen_weather),
        rows,
        town2_minus_town1,
        unseen_minus_seen,
    })
}

/// The model drives `episodes` cases of `town`'s `intersections` suite
/// (cycling through all six weathers) with its MC-Dropout mode as action; the
/// uncertainty signals of every frame are recorded.
pub fn drive_with_signals(
    policy: &NetworkPolicy,
    town: &Arc<Town>,
    base: &DriveConfig,
    npcs: usize,
    episodes: usize,
    seed: u64,
) -> Result<Vec<Vec<FrameSignals>>> {
    let suite = cases(town, Suite::Intersections)?;
    let config = DriveConfig {
        town: town.name.clone(),
        npcs,
        ..base.clone()
    };
    let mut env = DriveEnv::with_town(config, Arc::clone(town))?;
    let mut model = policy.clone();
    let score = PaperScore::default();
    let mut all = Vec::with_capacity(episodes);
    for episode in 0..episodes {
        let case = &suite[episode % suite.len()];
        env.set_case(Some(case.route))?;
        env.set_weather(Weather::ALL[episode % Weather::ALL.len()]);
        let episode_seed = derive_seed(seed, episode as u64);
        let mut rng = rng_from_seed(episode_seed);
        let mut observation: Observation = env.reset(episode_seed)?;
        let mut previous: Option<Samples> = None;
        let mut frames = Vec::new();
        for _ in 0..MAX_STEPS {
            let samples = model.sample(&observation, SAMPLES, &mut rng)?;
            let (sd_steer, sd_throttle, total_u) =
                score_frame(&score, &samples, previous.as_ref())?;
            let action = score.mode_action(&samples);
            let pos = env.ego().pos;
            let step = env.step(&action)?;
            frames.push(FrameSignals {
                command: observation.command,
                sd_steer,
                sd_throttle,
                total_u,
                position: (pos.x, pos.y),
                infraction: step
                    .events
                    .iter()
                    .any(|e| matches!(e, Event::Infraction(_))),
            });
            previous = Some(samples);
            if step.done() {
                break;
            }
            observation = step.observation;
        }
        all.push(frames);
    }
    Ok(all)
}

/// Fig. 3's curves from recorded episodes: each signal with 3-, 5- and
/// 10-step buffers, and total `U` per command with the 5-step buffer. A curve
/// whose frames hold only one class is left out.
pub fn roc_results(episodes: &[Vec<FrameSignals>]) -> Vec<RocResult> {
    type Signal = fn(&FrameSignals) -> f64;
    let signals: [(&str, Signal); 3] = [
        ("sd_steer", |f| f.sd_steer),
        ("sd_throttle", |f| f.sd_throttle),
        ("total_u", |f| f.total_u),
    ];
    let mut out = Vec::new();
    for buffer in [3, 5, 10] {
        let labels = buffered_labels(episodes, buffer);
        for (name, signal) in signals {
            let scores: Vec<f64> = episodes.iter().flatten().map(signal).collect();
            if let Ok(roc) = Roc::new(&scores, &labels) {
                out.push(RocResult {
                    signal: name.into(),
                    buffer,
                    command: None,
                    roc,
                });
            }
        }
    }
    let labels = buffered_labels(episodes, 5);
    for (code, command) in COMMANDS.iter().enumerate() {
        let (scores, keep): (Vec<f64>, Vec<bool>) = episodes
            .iter()
            .flatten()
            .zip(&labels)
            .filter(|(f, _)| usize::from(f.command) == code)
            .map(|(f, &l)| (f.total_u, l))
            .unzip();
        if let Ok(roc) = Roc::new(&scores, &keep) {
            out.push(RocResult {
                signal: "total_u".into(),
                buffer: 5,
                command: Some(command.to_string()),
                roc,
            });
        }
    }
    out
}

fn buffered_labels(episodes: &[Vec<FrameSignals>], buffer: usize) -> Vec<bool> {
    episodes
        .iter()
        .flat_map(|frames| {
            let steps: Vec<usize> = frames
                .iter()
                .enumerate()
                .filter(|(_, f)| f.infraction)
                .map(|(i, _)| i)
                .collect();
            label_with_buffer(&steps, frames.len(), buffer)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&mut []), None);
        assert_eq!(mean([1.0, 2.0]), 1.5);
        assert_eq!(mean(std::iter::empty()), 0.0);
    }
}
