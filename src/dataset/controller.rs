//! Who drove a frame.

use serde::{Deserialize, Serialize};

/// Who is driving a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Controller {
    /// The learner's policy.
    Agent,
    /// The expert (the human, in the paper).
    Expert,
}
