//! How an episode's collection ended.

use std::fmt;

use serde::{Deserialize, Serialize};

/// Why the collector closed an episode: Gymnasium's `terminated` and
/// `truncated`, and the reasons outside the task a collection stops one
/// early. A dataset keeps it per episode (the manifest's `end`), so a
/// reader can tell an episode the task ended from one the budget cut.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeEnd {
    /// The task ended it (`terminated`: a crash, the goal).
    Terminated,
    /// A time limit cut it short: the environment's (`truncated`) or the
    /// budget's `max_episode_steps`.
    Truncated,
    /// The round's frame or label budget ran out during it.
    Budget,
    /// A frame with a bad value (a NaN, a wrong length) was dropped and the
    /// episode closed ([`OnBadValue::DropFrame`](crate::aggregation::OnBadValue)).
    Dropped,
    /// An error stopped the collection during it; its frames up to the error
    /// are kept.
    Failed,
    /// Whoever drove stopped it (a person ending a session on the page).
    Stopped,
    /// Not recorded: a dataset written before episodes kept their end, or an
    /// episode put together by hand.
    #[default]
    Unknown,
}

impl EpisodeEnd {
    /// Every variant, in declaration order.
    pub const ALL: [EpisodeEnd; 7] = [
        EpisodeEnd::Terminated,
        EpisodeEnd::Truncated,
        EpisodeEnd::Budget,
        EpisodeEnd::Dropped,
        EpisodeEnd::Failed,
        EpisodeEnd::Stopped,
        EpisodeEnd::Unknown,
    ];

    /// The end of a step that closed its episode inside the task: `None`
    /// when the step ended nothing. `terminated` wins over `truncated`, as in
    /// Gymnasium (a crash on the last allowed step is a crash).
    pub fn of_step(terminated: bool, truncated: bool) -> Option<EpisodeEnd> {
        if terminated {
            Some(EpisodeEnd::Terminated)
        } else if truncated {
            Some(EpisodeEnd::Truncated)
        } else {
            None
        }
    }

    /// The name used in manifests and in Python (`"terminated"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            EpisodeEnd::Terminated => "terminated",
            EpisodeEnd::Truncated => "truncated",
            EpisodeEnd::Budget => "budget",
            EpisodeEnd::Dropped => "dropped",
            EpisodeEnd::Failed => "failed",
            EpisodeEnd::Stopped => "stopped",
            EpisodeEnd::Unknown => "unknown",
        }
    }

    /// Whether the task itself ended the episode (its last frame is terminal:
    /// nothing follows it to bootstrap from).
    pub fn is_terminal(self) -> bool {
        self == EpisodeEnd::Terminated
    }

    pub(crate) fn is_unknown(&self) -> bool {
        *self == EpisodeEnd::Unknown
    }
}

impl fmt::Display for EpisodeEnd {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_the_serde_names() {
        for end in EpisodeEnd::ALL {
            let json = serde_json::to_string(&end).unwrap();
            assert_eq!(json, format!("\"{}\"", end.name()));
            assert_eq!(serde_json::from_str::<EpisodeEnd>(&json).unwrap(), end);
        }
    }

    #[test]
    fn terminated_wins_over_truncated() {
        assert_eq!(
            EpisodeEnd::of_step(true, true),
            Some(EpisodeEnd::Terminated)
        );
        assert_eq!(
            EpisodeEnd::of_step(false, true),
            Some(EpisodeEnd::Truncated)
        );
        assert_eq!(EpisodeEnd::of_step(false, false), None);
        let terminal: Vec<_> = EpisodeEnd::ALL
            .into_iter()
            .filter(|e| e.is_terminal())
            .collect();
        assert_eq!(terminal, [EpisodeEnd::Terminated]);
    }
}
