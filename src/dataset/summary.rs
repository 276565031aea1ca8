//! What a dataset holds, round by round: what `uail inspect` prints.

use std::collections::BTreeMap;

use serde::Serialize;

use super::{Controller, Dataset, Episode, EpisodeEnd, DEMONSTRATION_ROUND};

/// A dataset's contents per collection part (the initial demonstrations
/// `D_0`, then each aggregation round) and in total.
///
/// ```
/// use uail::aggregation::{Aggregator, BehaviorCloning, Budget};
/// use uail::dataset::{DatasetSummary, EpisodeEnd};
/// use uail::policy::LinearLearner;
/// use uail::tasks::{PointLane, PointLaneConfig, PointLaneExpert};
///
/// let env = PointLane::new(PointLaneConfig::default())?;
/// let demos = Aggregator::new(env, PointLaneExpert::default(), LinearLearner::default(), BehaviorCloning)
///     .demonstrations(Budget::frames(450), 3)?;
/// let summary = DatasetSummary::of(&demos);
/// assert_eq!(summary.total.labels, 450);
/// assert_eq!(summary.parts[0].round, None); // D_0
/// // 200-step episodes: two reach the time limit, the frame budget cuts the third.
/// assert_eq!(summary.total.ends["budget"], 1);
/// # Ok::<(), uail::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetSummary {
    /// Length of each observation's feature vector (`None` while empty).
    pub feature_dim: Option<usize>,
    /// Length of each action (`None` while empty).
    pub action_dim: Option<usize>,
    /// `[channels, height, width]` of the camera images, when frames have one.
    pub image_shape: Option<[usize; 3]>,
    /// One entry per part, `D_0` first, then the rounds in increasing order.
    pub parts: Vec<PartSummary>,
    /// Everything together.
    pub total: Counts,
}

/// One part of a dataset: the demonstrations or one aggregation round.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PartSummary {
    /// The aggregation round (`None`: the initial demonstrations `D_0`).
    pub round: Option<usize>,
    /// What it holds.
    #[serde(flatten)]
    pub counts: Counts,
}

/// Counts over a set of episodes.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Counts {
    /// Episodes stored.
    pub episodes: usize,
    /// Labelled frames stored.
    pub labels: usize,
    /// Frames visited while collecting them, labelled or not.
    pub visited: usize,
    /// Labelled frames the expert drove.
    pub expert_labels: usize,
    /// Labelled frames the agent drove.
    pub agent_labels: usize,
    /// Labelled frames whose executed action differs from the label while
    /// the expert drove: a perturbation (DART) or a clip of the label.
    pub perturbed_labels: usize,
    /// Infractions during the episodes.
    pub infractions: usize,
    /// Episodes by how they ended ([`EpisodeEnd::name`]; only ends that occur).
    pub ends: BTreeMap<String, usize>,
    /// Labelled frames by high-level command.
    pub labels_by_command: BTreeMap<u8, usize>,
    /// The labelled frames' uncertainty scores, where the gate computed one.
    pub uncertainty: Option<Spread>,
}

/// The spread of a set of scores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// How many scores.
    pub count: usize,
    /// The smallest.
    pub min: f64,
    /// The median (the lower middle value of an even count).
    pub median: f64,
    /// The 90th percentile (nearest rank).
    pub p90: f64,
    /// The largest.
    pub max: f64,
}

impl Spread {
    /// The spread of `values` (`None` when there are none). Non-finite values
    /// cannot occur in a [`Dataset`]; they sort by [`f64::total_cmp`].
    pub fn of(mut values: Vec<f64>) -> Option<Spread> {
        if values.is_empty() {
            return None;
        }
        values.sort_unstable_by(f64::total_cmp);
        let n = values.len();
        // Nearest rank: the smallest value with at least q of the values at or below it.
        let rank = |q: f64| ((q * n as f64).ceil() as usize).clamp(1, n) - 1;
        Some(Spread {
            count: n,
            min: values[0],
            median: values[rank(0.5)],
            p90: values[rank(0.9)],
            max: values[n - 1],
        })
    }
}

impl Counts {
    fn of<'a>(episodes: impl IntoIterator<Item = &'a Episode>) -> Counts {
        let mut counts = Counts::default();
        let mut scores = Vec::new();
        for episode in episodes {
            counts.episodes += 1;
            counts.labels += episode.frames.len();
            counts.visited += episode.visited;
            counts.infractions += episode.infractions;
            *counts.ends.entry(episode.end.name().into()).or_default() += 1;
            for frame in &episode.frames {
                match frame.controller {
                    Controller::Expert => {
                        counts.expert_labels += 1;
                        if frame.executed != frame.label {
                            counts.perturbed_labels += 1;
                        }
                    }
                    Controller::Agent => counts.agent_labels += 1,
                }
                *counts
                    .labels_by_command
                    .entry(frame.observation.command)
                    .or_default() += 1;
                scores.extend(frame.uncertainty);
            }
        }
        counts.uncertainty = Spread::of(scores);
        counts
    }

    /// How many episodes ended as `end`.
    pub fn ended(&self, end: EpisodeEnd) -> usize {
        self.ends.get(end.name()).copied().unwrap_or(0)
    }
}

impl DatasetSummary {
    /// Summarises `dataset`.
    pub fn of(dataset: &Dataset) -> DatasetSummary {
        let mut by_round: BTreeMap<usize, Vec<&Episode>> = BTreeMap::new();
        for episode in dataset.episodes() {
            by_round.entry(episode.round).or_default().push(episode);
        }
        // D_0 is stored as round usize::MAX: first, not last.
        let demonstrations = by_round.remove(&DEMONSTRATION_ROUND);
        let parts = demonstrations
            .map(|episodes| (None, episodes))
            .into_iter()
            .chain(by_round.into_iter().map(|(r, e)| (Some(r), e)))
            .map(|(round, episodes)| PartSummary {
                round,
                counts: Counts::of(episodes),
            })
            .collect();
        let image_shape = dataset
            .frames()
            .find_map(|f| f.observation.image.as_ref())
            .map(|image| [image.channels, image.height, image.width]);
        DatasetSummary {
            feature_dim: dataset.feature_dim(),
            action_dim: dataset.action_dim(),
            image_shape,
            parts,
            total: Counts::of(dataset.episodes()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Frame;
    use crate::env::Observation;

    #[test]
    fn nearest_rank_spread() {
        assert_eq!(Spread::of(Vec::new()), None);
        let s = Spread::of((1..=10).rev().map(f64::from).collect()).unwrap();
        assert_eq!(
            (s.count, s.min, s.median, s.p90, s.max),
            (10, 1.0, 5.0, 9.0, 10.0)
        );
        let one = Spread::of(vec![0.5]).unwrap();
        assert_eq!(
            (one.min, one.median, one.p90, one.max),
            (0.5, 0.5, 0.5, 0.5)
        );
    }

    #[test]
    fn parts_put_the_demonstrations_first_and_count_alike() {
        let episode = |id: u64, round: usize, end: EpisodeEnd, agent: bool| {
            let mut e = Episode::new(id);
            e.round = round;
            e.end = end;
            e.visited = 4;
            e.infractions = 1;
            for step in 0..3 {
                let mut frame =
                    Frame::expert(Observation::from_features(vec![0.0]), vec![0.5], step);
                frame.observation.command = step as u8;
                if agent {
                    frame.controller = Controller::Agent;
                    frame.uncertainty = Some(step as f64);
                } else if step == 2 {
                    frame.executed = vec![0.7];
                }
                e.push(frame);
            }
            e
        };
        let dataset = Dataset::from_episodes([
            episode(0, 1, EpisodeEnd::Truncated, true),
            episode(1, DEMONSTRATION_ROUND, EpisodeEnd::Budget, false),
            episode(2, 0, EpisodeEnd::Terminated, true),
            episode(3, 1, EpisodeEnd::Budget, false),
        ])
        .unwrap();
        let s = DatasetSummary::of(&dataset);
        let rounds: Vec<_> = s.parts.iter().map(|p| p.round).collect();
        assert_eq!(rounds, [None, Some(0), Some(1)]);
        let r1 = &s.parts[2].counts;
        assert_eq!(
            (r1.episodes, r1.labels, r1.visited, r1.infractions),
            (2, 6, 8, 2)
        );
        assert_eq!(
            (r1.expert_labels, r1.agent_labels, r1.perturbed_labels),
            (3, 3, 1)
        );
        assert_eq!(
            (
                r1.ended(EpisodeEnd::Budget),
                r1.ended(EpisodeEnd::Truncated)
            ),
            (1, 1)
        );
        assert_eq!(
            r1.labels_by_command,
            BTreeMap::from([(0, 2), (1, 2), (2, 2)])
        );
        assert_eq!(r1.uncertainty.unwrap().count, 3);
        assert_eq!(s.total.labels, 12);
        assert_eq!(s.total.ended(EpisodeEnd::Budget), 2);
        assert_eq!(s.total.ended(EpisodeEnd::Failed), 0);
        assert_eq!(s.feature_dim, Some(1));
        assert_eq!(s.image_shape, None);
        let json = serde_json::to_value(&s).unwrap();
        assert_eq!(json["parts"][0]["round"], serde_json::Value::Null);
        assert_eq!(json["parts"][1]["labels"], 3);
    }
}
