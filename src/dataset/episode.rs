//! One episode and its frames.

use serde::{Deserialize, Serialize};

use super::{Controller, EpisodeEnd};
use crate::env::{Action, Observation};

/// One labelled frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// What the learner saw.
    pub observation: Observation,
    /// The expert's action in this state: the training target.
    pub label: Action,
    /// The action that was actually executed (the agent's, the expert's, or a
    /// perturbed one), as the environment clips it ([`Environment::clip_action`](crate::env::Environment::clip_action)).
    pub executed: Action,
    /// Who was in control.
    pub controller: Controller,
    /// The learner's per-frame uncertainty score, when one was computed.
    pub uncertainty: Option<f64>,
    /// Id of the episode the frame belongs to.
    pub episode: u64,
    /// Step within the episode, from 0.
    pub step: usize,
}

impl Frame {
    /// A frame where the expert drove and its own action is the label.
    pub fn expert(observation: Observation, label: Action, step: usize) -> Self {
        Frame {
            observation,
            executed: label.clone(),
            label,
            controller: Controller::Expert,
            uncertainty: None,
            episode: 0,
            step,
        }
    }
}

/// The round index of the initial expert demonstrations `D_0`
/// ([`Aggregator::demonstrations`](crate::aggregation::Aggregator::demonstrations)):
/// stored in [`Episode::round`] and mixed into their episode seeds, so they
/// never coincide with a collection round's (collection rounds count from 0).
pub const DEMONSTRATION_ROUND: usize = usize::MAX;

/// An episode's labelled frames plus where it came from.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Episode {
    /// Unique within a dataset.
    pub id: u64,
    /// The aggregation round that collected it, from 0
    /// ([`DEMONSTRATION_ROUND`] for the initial demonstrations).
    pub round: usize,
    /// The seed its environment was reset with.
    pub seed: u64,
    /// Frames visited in the episode, labelled or not.
    pub visited: usize,
    /// Infractions that happened during it.
    pub infractions: usize,
    /// How its collection ended.
    #[serde(default)]
    pub end: EpisodeEnd,
    /// The labelled frames.
    pub frames: Vec<Frame>,
}

impl Episode {
    /// An empty episode.
    pub fn new(id: u64) -> Self {
        Episode {
            id,
            ..Default::default()
        }
    }

    /// Appends a frame, stamping it with this episode's id.
    pub fn push(&mut self, mut frame: Frame) {
        frame.episode = self.id;
        self.frames.push(frame);
    }

    /// The sum of the frames' uncertainty scores: the active filter's ranking key.
    pub fn total_uncertainty(&self) -> f64 {
        self.frames.iter().filter_map(|f| f.uncertainty).sum()
    }
}
