//! Aggregated demonstrations: the `D` of Algorithm 1.
//!
//! A [`Dataset`] is a list of [`Episode`]s ("data files" in the paper, which the
//! active filter ranks by accumulated uncertainty), each a list of labelled
//! [`Frame`]s. A frame keeps the observation, the expert's label, what was
//! actually executed, who was in control, and the learner's uncertainty there.
//!
//! Adding data is all-or-nothing: an episode whose frames disagree with the
//! dataset's dimensions, or hold a NaN, is rejected with an error and the data
//! already collected is untouched.
//!
//! ```
//! use uail::dataset::{Dataset, Episode, Frame};
//! use uail::env::Observation;
//!
//! let mut dataset = Dataset::new();
//! let mut episode = Episode::new(7);
//! episode.push(Frame::expert(Observation::from_features(vec![0.1, 0.2]), vec![0.5], 0));
//! dataset.push_episode(episode)?;
//!
//! // A frame of the wrong width is refused, and the dataset keeps what it had.
//! let mut bad = Episode::new(8);
//! bad.push(Frame::expert(Observation::from_features(vec![0.1]), vec![0.5], 0));
//! assert!(dataset.push_episode(bad).is_err());
//! assert_eq!(dataset.len(), 1);
//! # Ok::<(), uail::Error>(())
//! ```

mod codec;
mod controller;
mod episode;
mod episode_end;
mod lock;
mod manifest;
mod npy;
mod round_stats;
mod sink;
mod summary;
mod writer;

pub use codec::decode_episode;
pub use controller::Controller;
pub use episode::{Episode, Frame, DEMONSTRATION_ROUND};
pub use episode_end::EpisodeEnd;
pub use lock::LOCK_FILE;
pub use manifest::{
    EpisodeEntry, Manifest, JOURNAL, MANIFEST, MAX_DIM, MAX_IMAGE_PIXELS, MAX_JOURNAL_BYTES,
    MAX_MANIFEST_BYTES, OLDEST_SCHEMA_VERSION, SCHEMA_VERSION,
};
pub use npy::{parse_npy_header, NpyHeader};
pub use round_stats::RoundStats;
pub use sink::{EpisodeSink, Tee};
pub use summary::{Counts, DatasetSummary, PartSummary, Spread};
pub use writer::DatasetWriter;

// Where the submodules find who drove and the round statistics.

use rand::Rng;

use crate::error::{check_finite, check_len};
use crate::rng::rng_from_seed;
use crate::{Error, Result};

/// Labelled frames grouped into episodes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Dataset {
    episodes: Vec<Episode>,
    frames: usize,
    feature_dim: Option<usize>,
    action_dim: Option<usize>,
}

impl Dataset {
    /// An empty dataset.
    pub fn new() -> Self {
        Self::default()
    }

    /// Builds a dataset from episodes, validating each.
    pub fn from_episodes(episodes: impl IntoIterator<Item = Episode>) -> Result<Self> {
        let mut dataset = Dataset::new();
        for episode in episodes {
            dataset.push_episode(episode)?;
        }
        Ok(dataset)
    }

    /// Appends an episode after checking every frame; on error nothing changes.
    /// Empty episodes are accepted and kept (they still count as collected).
    pub fn push_episode(&mut self, episode: Episode) -> Result<()> {
        let mut feature_dim = self.feature_dim;
        let mut action_dim = self.action_dim;
        for frame in &episode.frames {
            let at = || format!("episode {}, step {}", episode.id, frame.step);
            let features = &frame.observation.features;
            check_len(
                || format!("observation features at {}", at()),
                *feature_dim.get_or_insert(features.len()),
                features.len(),
            )?;
            check_finite(|| format!("observation features at {}", at()), features)?;
            let dim = *action_dim.get_or_insert(frame.label.len());
            check_len(|| format!("label at {}", at()), dim, frame.label.len())?;
            check_len(
                || format!("executed action at {}", at()),
                dim,
                frame.executed.len(),
            )?;
            check_finite(|| format!("label at {}", at()), &frame.label)?;
            check_finite(|| format!("executed action at {}", at()), &frame.executed)?;
            if let Some(u) = frame.uncertainty {
                if !u.is_finite() {
                    return Err(Error::NonFinite {
                        what: format!("uncertainty at {}", at()),
                        index: 0,
                        value: u,
                    });
                }
            }
        }
        self.feature_dim = feature_dim;
        self.action_dim = action_dim;
        self.frames += episode.frames.len();
        self.episodes.push(episode);
        Ok(())
    }

    /// Appends all episodes of `other`.
    pub fn extend(&mut self, other: Dataset) -> Result<()> {
        for episode in other.episodes {
            self.push_episode(episode)?;
        }
        Ok(())
    }

    /// Number of labelled frames.
    pub fn len(&self) -> usize {
        self.frames
    }

    /// Whether there are no labelled frames.
    pub fn is_empty(&self) -> bool {
        self.frames == 0
    }

    /// The episodes, in the order they were added.
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// All frames, episode by episode.
    pub fn frames(&self) -> impl Iterator<Item = &Frame> + '_ {
        self.episodes.iter().flat_map(|e| e.frames.iter())
    }

    /// Length of every observation's feature vector (`None` while empty).
    pub fn feature_dim(&self) -> Option<usize> {
        self.feature_dim
    }

    /// Length of every label (`None` while empty).
    pub fn action_dim(&self) -> Option<usize> {
        self.action_dim
    }

    /// A resample of `len()` frames drawn with replacement (one pseudo-episode),
    /// for bootstrap ensembles.
    pub fn bootstrap(&self, seed: u64) -> Result<Dataset> {
        if self.is_empty() {
            return Err(Error::EmptyDataset { what: "bootstrap" });
        }
        let frames: Vec<&Frame> = self.frames().collect();
        let mut rng = rng_from_seed(seed);
        let mut episode = Episode::new(0);
        for step in 0..frames.len() {
            let mut frame = frames[rng.random_range(0..frames.len())].clone();
            frame.step = step;
            episode.push(frame);
        }
        Dataset::from_episodes([episode])
    }

    /// Splits whole episodes into (kept, held out), holding out about
    /// `fraction` of the episodes, chosen with `seed`.
    pub fn split_episodes(&self, fraction: f64, seed: u64) -> Result<(Dataset, Dataset)> {
        crate::error::check_probability("fraction", fraction)?;
        let mut rng = rng_from_seed(seed);
        let (mut kept, mut held) = (Dataset::new(), Dataset::new());
        for episode in &self.episodes {
            if rng.random_bool(fraction) {
                held.push_episode(episode.clone())?;
            } else {
                kept.push_episode(episode.clone())?;
            }
        }
        Ok((kept, held))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Observation;

    fn episode(id: u64, n: usize, width: usize) -> Episode {
        let mut e = Episode::new(id);
        for step in 0..n {
            e.push(Frame::expert(
                Observation::from_features(vec![step as f32; width]),
                vec![0.1],
                step,
            ));
        }
        e
    }

    #[test]
    fn rejects_bad_episodes_without_losing_data() {
        let mut d = Dataset::new();
        d.push_episode(episode(0, 3, 2)).unwrap();
        let err = d.push_episode(episode(1, 2, 3)).unwrap_err();
        assert!(err.to_string().contains("episode 1, step 0"), "{err}");
        let mut nan = episode(2, 2, 2);
        nan.frames[1].label[0] = f32::NAN;
        assert!(matches!(d.push_episode(nan), Err(Error::NonFinite { .. })));
        assert_eq!(d.len(), 3);
        assert_eq!(d.episodes().len(), 1);
    }

    #[test]
    fn bootstrap_and_split_are_seeded() {
        let d = Dataset::from_episodes((0..10).map(|i| episode(i, 5, 1))).unwrap();
        assert_eq!(d.bootstrap(3).unwrap(), d.bootstrap(3).unwrap());
        assert_eq!(d.bootstrap(3).unwrap().len(), 50);
        let (a, b) = d.split_episodes(0.3, 1).unwrap();
        assert_eq!(a.len() + b.len(), 50);
        assert_eq!(d.split_episodes(0.3, 1).unwrap(), (a, b));
        assert!(matches!(
            Dataset::new().bootstrap(0),
            Err(Error::EmptyDataset { .. })
        ));
    }
}
