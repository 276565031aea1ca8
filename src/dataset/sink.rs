//! Where the collector puts finished episodes.

use super::RoundStats;
use crate::dataset::{Dataset, Episode};
use crate::Result;

/// Receives each finished episode as soon as it ends, with the round's
/// statistics so far, so that a crash loses at most the episode in flight.
pub trait EpisodeSink {
    /// The id the next episode gets (unique within the sink).
    fn next_episode_id(&self) -> u64;

    /// Takes a finished episode. Episodes without labelled frames arrive too:
    /// they count as collected (the statistics record them) but hold no data.
    fn accept(&mut self, episode: Episode, progress: &RoundStats) -> Result<()>;
}

impl EpisodeSink for Dataset {
    fn next_episode_id(&self) -> u64 {
        self.episodes()
            .iter()
            .map(|e| e.id.saturating_add(1))
            .max()
            .unwrap_or(0)
    }

    fn accept(&mut self, episode: Episode, _progress: &RoundStats) -> Result<()> {
        if episode.frames.is_empty() {
            return Ok(());
        }
        self.push_episode(episode)
    }
}

/// Sends every episode to two sinks, the first (say, the disk) before the second.
pub struct Tee<'a>(pub &'a mut dyn EpisodeSink, pub &'a mut dyn EpisodeSink);

impl EpisodeSink for Tee<'_> {
    fn next_episode_id(&self) -> u64 {
        self.0.next_episode_id().max(self.1.next_episode_id())
    }

    fn accept(&mut self, episode: Episode, progress: &RoundStats) -> Result<()> {
        self.0.accept(episode.clone(), progress)?;
        self.1.accept(episode, progress)
    }
}
