//! What a session records beside the dataset: who drove every frame and the
//! takeover events.
//!
//! The labelled frames go into the dataset directory through
//! [`DatasetWriter`](crate::dataset::DatasetWriter) (one `.npz` per episode
//! plus the manifest, crash-safe). Next to them, `DIR/human/NNNNNN.json`
//! (the episode's id) holds an [`EpisodeLog`]: the controller of every
//! visited frame (labelled or not), the takeover events and the
//! infractions. It is written before the episode's `.npz`, to a temporary
//! name, synced and renamed into place, so a killed server leaves whole
//! files only; an orphan log (the server died between the two writes) is
//! ignored by [`load_logs`] because the manifest does not list its episode.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::aggregation::Controller;
use crate::dataset::Manifest;
use crate::{Error, Result};

/// Sub-directory of the dataset holding the episode logs.
pub const LOG_DIR: &str = "human";

/// Sub-directory of the dataset holding models trained during sessions.
pub const MODEL_DIR: &str = "models";

/// Who opened a takeover.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Initiator {
    /// The gate asked (UAIL's windowed score reached η, or another library gate).
    Gate,
    /// The person took over on their own (HG-DAgger: any input takes over).
    Person,
}

/// One takeover: asked, answered, handed back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TakeoverEvent {
    /// Who opened it.
    pub initiated_by: Initiator,
    /// Step at which the request was raised.
    pub requested_step: usize,
    /// Wall-clock time of the request, milliseconds since the session started.
    pub requested_ms: f64,
    /// The windowed score when the request was raised (gates with uncertainty).
    pub window_score: Option<f64>,
    /// Step at which the person took the controls (`None`: never, the gate
    /// withdrew the request first or the episode ended).
    pub responded_step: Option<usize>,
    /// Wall-clock time of the response, milliseconds since the session started.
    pub responded_ms: Option<f64>,
    /// `responded_ms - requested_ms` in seconds.
    pub reaction_s: Option<f64>,
    /// Step at which control went back to the learner (`None`: the episode
    /// ended under the person's control).
    pub handed_back_step: Option<usize>,
}

/// One visited frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameRecord {
    /// Step within the episode.
    pub step: usize,
    /// Who drove it.
    pub controller: Controller,
    /// Whether it is a labelled frame of the dataset.
    pub labelled: bool,
    /// Per-frame uncertainty score, when computed.
    pub score: Option<f64>,
    /// Sequence number of the page input executed in this frame, when the person drove.
    pub input_seq: Option<u64>,
}

/// The log of one recorded episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeLog {
    /// The dataset episode id.
    pub episode: u64,
    /// Seed the environment was reset with.
    pub seed: u64,
    /// The session mode (`demonstrate`, `uail`, `hg_dagger`, `gate`).
    pub mode: String,
    /// The gate's name.
    pub gate: String,
    /// `person` or `simulated`.
    pub expert: String,
    /// The model that drove (file stem), if any.
    pub model: Option<String>,
    /// The simulation step length in seconds.
    pub dt: f64,
    /// Every visited frame, in order.
    pub frames: Vec<FrameRecord>,
    /// The takeover events, in order.
    pub takeovers: Vec<TakeoverEvent>,
    /// Infractions as `(step, kind)`.
    pub infractions: Vec<(usize, String)>,
    /// How the episode ended: `goal`, `terminated`, `timeout`, `ended` (by
    /// the page or a mode change) or `shutdown`.
    pub outcome: String,
}

impl EpisodeLog {
    /// The file of episode `id` inside dataset `dir`.
    pub fn path(dir: &Path, id: u64) -> PathBuf {
        dir.join(LOG_DIR).join(format!("{id:06}.json"))
    }

    /// Writes the log atomically (temporary file, sync, rename, directory sync).
    pub fn write(&self, dir: &Path) -> Result<()> {
        let logs = dir.join(LOG_DIR);
        fs::create_dir_all(&logs).map_err(|source| Error::Io {
            path: logs.clone(),
            source,
        })?;
        let path = Self::path(dir, self.episode);
        let json = serde_json::to_vec_pretty(self)
            .map_err(|e| Error::json(format!("{}: the episode log", path.display()), e))?;
        let tmp = logs.join(format!(".{:06}.json.tmp", self.episode));
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| Error::Io { path, source }
        };
        {
            let mut file = File::create(&tmp).map_err(io(&tmp))?;
            file.write_all(&json).map_err(io(&tmp))?;
            file.sync_all().map_err(io(&tmp))?;
        }
        fs::rename(&tmp, &path).map_err(io(&path))?;
        if let Ok(d) = File::open(&logs) {
            let _ = d.sync_all();
        }
        Ok(())
    }

    /// Reads one log, naming the file in any error.
    pub fn read(path: &Path) -> Result<EpisodeLog> {
        let text = fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|e| Error::json(path.display().to_string(), e))
    }
}

/// The logs of the episodes the dataset in `dir` lists, in manifest order
/// (episodes without a log, such as those `uail collect` wrote, are skipped).
pub fn load_logs(dir: &Path) -> Result<Vec<EpisodeLog>> {
    let manifest = Manifest::load(dir)?;
    let mut logs = Vec::new();
    for entry in &manifest.episodes {
        let path = EpisodeLog::path(dir, entry.id);
        if path.exists() {
            logs.push(EpisodeLog::read(&path)?);
        }
    }
    Ok(logs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_round_trips_and_a_broken_one_is_named() {
        let dir = std::env::temp_dir().join(format!("uail-log-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let log = EpisodeLog {
            episode: 4,
            seed: 9,
            mode: "uail".into(),
            gate: "uail".into(),
            expert: "person".into(),
            model: None,
            dt: 0.1,
            frames: vec![FrameRecord {
                step: 0,
                controller: Controller::Expert,
                labelled: true,
                score: Some(0.5),
                input_seq: Some(3),
            }],
            takeovers: vec![],
            infractions: vec![(0, "offroad".into())],
            outcome: "goal".into(),
        };
        log.write(&dir).unwrap();
        assert_eq!(EpisodeLog::read(&EpisodeLog::path(&dir, 4)).unwrap(), log);
        fs::write(EpisodeLog::path(&dir, 5), "{").unwrap();
        let err = EpisodeLog::read(&EpisodeLog::path(&dir, 5)).unwrap_err();
        assert!(err.to_string().contains("000005.json"), "{err}");
        let _ = fs::remove_dir_all(&dir);
    }
}
