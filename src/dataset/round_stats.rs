//! Effort accounting for one round of collection.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// What one round of collection cost the expert and how safe it was.
///
/// The paper's fairness argument compares algorithms at equal collection time
/// (frames) and equal human effort (labels, takeovers, context switches).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RoundStats {
    /// Aggregation round, from 0.
    pub round: usize,
    /// Episodes started.
    pub episodes: usize,
    /// Frames visited (collection time).
    pub frames: usize,
    /// Expert labels recorded.
    pub labels: usize,
    /// Frames the expert drove.
    pub expert_frames: usize,
    /// Frames the agent drove.
    pub agent_frames: usize,
    /// Frames whose executed action was a perturbation.
    pub perturbed_frames: usize,
    /// Changes of controller between consecutive frames of an episode (a
    /// human's context-switch cost).
    pub switches: usize,
    /// Infractions during collection.
    pub infractions: usize,
    /// Infractions by kind.
    pub infractions_by_kind: BTreeMap<String, usize>,
    /// Episodes with at least one infraction.
    pub episodes_with_infraction: usize,
    /// Frames dropped for a bad value (see [`OnBadValue`](crate::aggregation::OnBadValue)).
    #[serde(default)]
    pub dropped_frames: usize,
    /// Distance driven, metres (from [`Event::Progress`](crate::env::Event::Progress)).
    pub distance_m: f64,
}

impl RoundStats {
    /// Share of frames the expert drove.
    pub fn expert_share(&self) -> f64 {
        ratio(self.expert_frames, self.frames)
    }

    /// Share of collection episodes that had an infraction (the paper's
    /// "infraction rate" of a collection).
    pub fn infraction_episode_rate(&self) -> f64 {
        ratio(self.episodes_with_infraction, self.episodes)
    }

    /// Infractions per kilometre driven (`None` when nothing was driven).
    pub fn infractions_per_km(&self) -> Option<f64> {
        (self.distance_m > 0.0).then(|| self.infractions as f64 / (self.distance_m / 1000.0))
    }

    /// Adds another round's counts to this one (for totals over rounds).
    pub fn accumulate(&mut self, other: &RoundStats) {
        self.episodes += other.episodes;
        self.frames += other.frames;
        self.labels += other.labels;
        self.expert_frames += other.expert_frames;
        self.agent_frames += other.agent_frames;
        self.perturbed_frames += other.perturbed_frames;
        self.switches += other.switches;
        self.infractions += other.infractions;
        for (kind, n) in &other.infractions_by_kind {
            *self.infractions_by_kind.entry(kind.clone()).or_default() += n;
        }
        self.episodes_with_infraction += other.episodes_with_infraction;
        self.dropped_frames += other.dropped_frames;
        self.distance_m += other.distance_m;
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}
