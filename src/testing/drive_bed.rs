//! The driving test bed (features `drive` and `nn`).

use serde::{Deserialize, Serialize};

use super::{BedParts, TestBed};
use crate::drive::{DriveConfig, DriveEnv, DriveExpert, ExpertConfig};
use crate::limits::{check_count, MAX_SAMPLES};
use crate::policy::network::ActionMode;
use crate::policy::{NetworkLearner, NetworkLearnerConfig};
use crate::uncertainty::{McDropoutBuilder, PaperScore};
use crate::Result;

/// The bundled driving simulator with the paper's learner: a [`DriveEnv`]
/// (features), its [`DriveExpert`], a branched [`NetworkLearner`] sampled by
/// MC-Dropout ([`McDropoutBuilder`]) and scored by [`PaperScore`]. The
/// default is sized for tests: town2, 5 cars, a 64-64 trunk trained 10
/// epochs, deterministic actions, 20 MC samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriveBed {
    /// The environment.
    pub env: DriveConfig,
    /// The expert.
    pub expert: ExpertConfig,
    /// The learner.
    pub learner: NetworkLearnerConfig,
    /// MC-Dropout samples per frame.
    pub samples: usize,
}

impl Default for DriveBed {
    fn default() -> Self {
        let mut learner = NetworkLearnerConfig::default();
        learner.network.hidden = vec![64, 64];
        learner.epochs = 10;
        learner.action.mode = ActionMode::Deterministic;
        DriveBed {
            env: DriveConfig {
                town: "town2".into(),
                npcs: 5,
                ..DriveConfig::default()
            },
            expert: ExpertConfig::default(),
            learner,
            samples: 20,
        }
    }
}

impl TestBed for DriveBed {
    type Env = DriveEnv;
    type Expert = DriveExpert;
    type Learner = NetworkLearner;
    type Estimator = McDropoutBuilder;
    type Score = PaperScore;

    fn build(
        &self,
    ) -> Result<BedParts<DriveEnv, DriveExpert, NetworkLearner, McDropoutBuilder, PaperScore>> {
        check_count("samples", self.samples, MAX_SAMPLES)?;
        Ok(BedParts {
            env: DriveEnv::new(self.env.clone())?,
            expert: DriveExpert::new(self.expert)?,
            learner: NetworkLearner::new(self.learner.clone())?,
            estimator: McDropoutBuilder {
                samples: self.samples,
            },
            score: PaperScore::default(),
        })
    }
}
