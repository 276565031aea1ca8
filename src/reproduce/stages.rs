//! Finished stages of a `reproduce` run, saved so that a rerun continues
//! where an interrupted one stopped.
//!
//! ```text
//! OUT/stages/config.json       the configuration the stages belong to
//! OUT/stages/seed-<s>.json     one seed's Table II results
//! OUT/stages/first/            the first seed's starter and held-out data and starter model
//! OUT/stages/first.json        written last: the first seed's state is complete
//! OUT/stages/table1.json, roc.json, curves.json
//! ```
//!
//! Every file is written atomically; a stage is used only when its file is
//! there, so a kill loses at most the stage in flight. Stages of another
//! configuration are refused rather than mixed in.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::ReproduceConfig;
use crate::dataset::Dataset;
use crate::files::{read_text_capped, write_atomic, Links};
use crate::policy::network::NetworkPolicy;
use crate::{Error, Result};

/// Largest stage file read.
const MAX_STAGE_BYTES: u64 = 1 << 30;

/// Where finished stages go (or nowhere).
#[derive(Debug, Clone, Default)]
pub struct Stages {
    dir: Option<PathBuf>,
}

/// The first seed's state that the studies after Table II reuse.
#[derive(Clone)]
pub(crate) struct FirstState {
    pub seed: u64,
    pub starter: Dataset,
    pub held_out: Dataset,
    pub initial: NetworkPolicy,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FirstMarker {
    seed: u64,
}

impl Stages {
    /// Keeps nothing (every run starts from scratch).
    pub fn none() -> Self {
        Stages { dir: None }
    }

    /// Keeps stages in `dir` (created if needed). Stages already there must
    /// belong to `config`, else the error says so.
    pub fn open(dir: impl AsRef<Path>, config: &ReproduceConfig) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        std::fs::create_dir_all(&dir).map_err(|source| Error::Io {
            path: dir.clone(),
            source,
        })?;
        let stages = Stages {
            dir: Some(dir.clone()),
        };
        match stages.load::<ReproduceConfig>("config")? {
            Some(saved) if saved != *config => Err(Error::InvalidFile {
                path: dir.join("config.json"),
                reason: "the saved stages belong to another configuration; choose another --out \
                         or remove this stages directory to start over"
                    .into(),
            }),
            Some(_) => Ok(stages),
            None => {
                stages.save("config", config)?;
                Ok(stages)
            }
        }
    }

    fn path(&self, name: &str) -> Option<PathBuf> {
        self.dir.as_ref().map(|d| d.join(format!("{name}.json")))
    }

    /// A saved stage, if there is one.
    pub(crate) fn load<T: DeserializeOwned>(&self, name: &str) -> Result<Option<T>> {
        let Some(path) = self.path(name) else {
            return Ok(None);
        };
        if std::fs::symlink_metadata(&path).is_err() {
            return Ok(None);
        }
        let text = read_text_capped(&path, MAX_STAGE_BYTES, Links::Refuse)?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| Error::json(format!("{}: saved stage", path.display()), e))
    }

    /// Saves a finished stage.
    pub(crate) fn save<T: Serialize>(&self, name: &str, value: &T) -> Result<()> {
        let Some(path) = self.path(name) else {
            return Ok(());
        };
        let json = serde_json::to_vec_pretty(value)
            .map_err(|e| Error::json(format!("{}: serialising the stage", path.display()), e))?;
        write_atomic(&path, |w| std::io::Write::write_all(w, &json))
    }

    /// The first seed's saved state, if complete.
    pub(crate) fn load_first(&self) -> Result<Option<FirstState>> {
        let (Some(dir), Some(marker)) = (&self.dir, self.load::<FirstMarker>("first")?) else {
            return Ok(None);
        };
        let first = dir.join("first");
        Ok(Some(FirstState {
            seed: marker.seed,
            starter: Dataset::load(first.join("starter"))?,
            held_out: Dataset::load(first.join("held_out"))?,
            initial: NetworkPolicy::load(first.join("initial.model"))?,
        }))
    }

    /// Saves the first seed's state (the marker last).
    pub(crate) fn save_first(&self, state: &FirstState) -> Result<()> {
        let Some(dir) = &self.dir else {
            return Ok(());
        };
        let first = dir.join("first");
        // Leftovers of a run killed while saving: only this stage's files.
        if first.exists() {
            std::fs::remove_dir_all(&first).map_err(|source| Error::Io {
                path: first.clone(),
                source,
            })?;
        }
        std::fs::create_dir_all(&first).map_err(|source| Error::Io {
            path: first.clone(),
            source,
        })?;
        state.starter.save(first.join("starter"))?;
        state.held_out.save(first.join("held_out"))?;
        state.initial.save(first.join("initial.model"))?;
        // Mark the stage done only if it reads back exactly (else a rerun
        // recomputes it rather than continue from something different).
        let same = Dataset::load(first.join("starter"))? == state.starter
            && Dataset::load(first.join("held_out"))? == state.held_out;
        if !same {
            return Ok(());
        }
        self.save("first", &FirstMarker { seed: state.seed })
    }
}
