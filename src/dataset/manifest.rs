//! The manifest: what a dataset directory holds, and the journal that
//! extends it while a collection runs.
//!
//! `DIR/manifest.json` is a snapshot. While a writer appends, each finished
//! episode adds one line to `DIR/journal.jsonl` (named by the manifest's
//! `journal` field) instead of rewriting the whole manifest, so an episode
//! costs the same whether it is the 100th or the 100,000th. Loading replays
//! the journal onto the snapshot; a last line torn by a kill is ignored (its
//! episode is collected again on resume). Finishing a collection folds the
//! journal back into `manifest.json`.
//!
//! Every cross-reference and range is checked on load; see [`Manifest::parse`].

use std::collections::{BTreeMap, HashSet};
use std::path::{Component, Path};

use serde::{Deserialize, Serialize};

use super::{EpisodeEnd, RoundStats};
use crate::files::{read_text_capped, refuse_link, Links};
use crate::{Error, Result};

/// The schema version this build writes and the newest it reads.
pub const SCHEMA_VERSION: u32 = 3;

/// The oldest schema version this build reads.
pub const OLDEST_SCHEMA_VERSION: u32 = 1;

/// File name of the manifest inside a dataset directory.
pub const MANIFEST: &str = "manifest.json";

/// File name of the journal inside a dataset directory.
pub const JOURNAL: &str = "journal.jsonl";

/// The directory of the episode files inside a dataset directory.
pub(crate) const EPISODES_DIR: &str = "episodes";

/// Largest manifest read (a million episodes take about 200 MB).
pub const MAX_MANIFEST_BYTES: u64 = 1 << 30;

/// Largest journal read.
pub const MAX_JOURNAL_BYTES: u64 = 4 << 30;

/// Largest `feature_dim` and `action_dim` accepted.
pub const MAX_DIM: usize = 1 << 20;

/// Largest number of pixels in one camera image (`channels × height × width`).
pub const MAX_IMAGE_PIXELS: usize = 1 << 24;

/// The manifest: what the directory holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Schema version of the files.
    pub schema_version: u32,
    /// Length of each observation's feature vector (`None` while empty).
    pub feature_dim: Option<usize>,
    /// Length of each action (`None` while empty).
    pub action_dim: Option<usize>,
    /// `[channels, height, width]` of the camera images, when observations have one.
    pub image_shape: Option<[usize; 3]>,
    /// How many commands the task has: every frame's command is below it
    /// (`None`: any `u8`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub commands: Option<u32>,
    /// The episodes, in order.
    pub episodes: Vec<EpisodeEntry>,
    /// Collection progress: the latest statistics of every round so far (what
    /// `uail collect --resume` continues from).
    #[serde(default)]
    pub progress: Vec<RoundStats>,
    /// Free-form description of how the data were collected (the CLI stores
    /// its arguments here so a resume can check it continues the same run).
    #[serde(default)]
    pub collection: Option<serde_json::Value>,
    /// The journal file that extends this snapshot (`None`: the snapshot is
    /// complete). Only [`JOURNAL`] is accepted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub journal: Option<String>,
}

/// One episode file's metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeEntry {
    /// Episode id.
    pub id: u64,
    /// File name, relative to the dataset directory.
    pub file: String,
    /// Aggregation round that collected it.
    pub round: usize,
    /// The seed its environment was reset with.
    pub seed: u64,
    /// Labelled frames in the file.
    pub frames: usize,
    /// Frames visited during the episode.
    pub visited: usize,
    /// Infractions during the episode.
    pub infractions: usize,
    /// How its collection ended (absent in manifests written before
    /// episodes kept it: [`EpisodeEnd::Unknown`]).
    #[serde(default, skip_serializing_if = "EpisodeEnd::is_unknown")]
    pub end: EpisodeEnd,
}

/// One line of the journal: an episode (when it had labelled frames) and
/// the round's statistics after it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct JournalRecord {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episode: Option<EpisodeEntry>,
    /// The collection's progress after this record; absent for episodes
    /// appended outside a collection ([`DatasetWriter::append`](super::DatasetWriter::append)),
    /// which must not reset a round's progress on replay.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub progress: Option<RoundStats>,
}

/// Fails if `dir` exists but is not a directory (a model file given as a
/// dataset, say), naming what a dataset is instead of the OS's "Not a
/// directory" on a path inside it.
pub(crate) fn refuse_non_directory(dir: &Path) -> Result<()> {
    match std::fs::metadata(dir) {
        Ok(meta) if !meta.is_dir() => Err(Error::InvalidFile {
            path: dir.to_path_buf(),
            reason: "is a file, not a dataset directory (a dataset is a directory holding \
                     manifest.json and episodes/)"
                .into(),
        }),
        _ => Ok(()),
    }
}

impl Manifest {
    pub(crate) fn empty() -> Self {
        Manifest {
            schema_version: SCHEMA_VERSION,
            feature_dim: None,
            action_dim: None,
            image_shape: None,
            commands: None,
            episodes: Vec::new(),
            progress: Vec::new(),
            collection: None,
            journal: None,
        }
    }

    /// Reads and checks `DIR/manifest.json` and replays its journal. The
    /// manifest and the journal must be regular files, not links.
    pub fn load(dir: &Path) -> Result<Manifest> {
        refuse_non_directory(dir)?;
        let path = dir.join(MANIFEST);
        let text = read_text_capped(&path, MAX_MANIFEST_BYTES, Links::Refuse)?;
        let invalid = |reason| Error::InvalidFile {
            path: path.clone(),
            reason,
        };
        let mut manifest = Manifest::parse(&text).map_err(invalid)?;
        if let Some(name) = manifest.journal.clone() {
            let journal = dir.join(&name);
            match std::fs::symlink_metadata(&journal) {
                // Not yet created: a kill between the two steps of starting one.
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                _ => {
                    refuse_link(&journal)?;
                    let text = read_text_capped(&journal, MAX_JOURNAL_BYTES, Links::Refuse)?;
                    manifest
                        .replay(&text)
                        .map_err(|reason| Error::InvalidFile {
                            path: journal.clone(),
                            reason,
                        })?;
                }
            }
            manifest.check().map_err(|reason| Error::InvalidFile {
                path: journal,
                reason,
            })?;
        }
        Ok(manifest)
    }

    /// Parses a manifest's text and checks it: the schema version (0 and
    /// versions newer than this build are refused), unknown fields (also
    /// inside `progress`), episode ids (unique, below `u64::MAX`), file names
    /// (unique, relative, inside the directory), frame counts, dimensions
    /// (at most [`MAX_DIM`], images at most [`MAX_IMAGE_PIXELS`]), and that
    /// `progress` agrees with the episodes listed. The error says what is
    /// wrong and where.
    pub fn parse(text: &str) -> std::result::Result<Manifest, String> {
        // Check the version before the strict parse, so a manifest from a newer
        // uail is reported as such rather than as an unknown field.
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| format!("not valid JSON: {e}"))?;
        let version = value
            .get("schema_version")
            .ok_or("missing field `schema_version`")?
            .as_u64()
            .ok_or("`schema_version` must be a non-negative integer")?;
        if version > u64::from(SCHEMA_VERSION) {
            return Err(format!(
                "schema version {version} is newer than this uail supports ({SCHEMA_VERSION}); upgrade uail"
            ));
        }
        if version < u64::from(OLDEST_SCHEMA_VERSION) {
            return Err(format!(
                "schema version {version} does not exist (versions start at {OLDEST_SCHEMA_VERSION})"
            ));
        }
        if let Some(progress) = value.get("progress").and_then(|p| p.as_array()) {
            for (i, p) in progress.iter().enumerate() {
                check_progress_fields(p).map_err(|e| format!("progress[{i}]: {e}"))?;
            }
        }
        let manifest: Manifest = serde_json::from_value(value).map_err(|e| e.to_string())?;
        if version < 2 && (manifest.journal.is_some() || manifest.commands.is_some()) {
            return Err(format!(
                "schema version {version} has no `journal` or `commands` fields"
            ));
        }
        if version < 3 {
            if let Some(e) = manifest.episodes.iter().find(|e| !e.end.is_unknown()) {
                return Err(format!(
                    "schema version {version} has no `end` field (episode {} has one)",
                    e.id
                ));
            }
        }
        if let Some(journal) = &manifest.journal {
            if journal != JOURNAL {
                return Err(format!("`journal` must be `{JOURNAL}`, not `{journal}`"));
            }
        }
        manifest.check()?;
        Ok(manifest)
    }

    /// Applies the journal's complete lines; an incomplete last line (a torn
    /// append) is ignored.
    fn replay(&mut self, text: &str) -> std::result::Result<(), String> {
        let complete = text.rfind('\n').map_or("", |end| &text[..end]);
        for (n, line) in complete.lines().enumerate() {
            let at = |e: String| format!("line {}: {e}", n + 1);
            let value: serde_json::Value =
                serde_json::from_str(line).map_err(|e| at(format!("not valid JSON: {e}")))?;
            if let Some(p) = value.get("progress") {
                check_progress_fields(p).map_err(|e| at(format!("progress: {e}")))?;
            }
            let record: JournalRecord =
                serde_json::from_value(value).map_err(|e| at(e.to_string()))?;
            if record.episode.is_none() && record.progress.is_none() {
                return Err(at(
                    "a journal line names neither an episode nor progress".into()
                ));
            }
            self.apply(record);
        }
        Ok(())
    }

    pub(crate) fn apply(&mut self, record: JournalRecord) {
        if let Some(entry) = record.episode {
            self.episodes.push(entry);
        }
        if let Some(progress) = record.progress {
            self.record_progress(progress);
        }
    }

    pub(crate) fn record_progress(&mut self, progress: RoundStats) {
        let round = progress.round;
        if let Some(slot) = self.progress.iter_mut().find(|p| p.round == round) {
            *slot = progress;
        } else {
            self.progress.push(progress);
        }
    }

    /// The dimensions are within their bounds.
    pub(crate) fn check_dims(&self) -> std::result::Result<(), String> {
        for (name, dim) in [
            ("feature_dim", self.feature_dim),
            ("action_dim", self.action_dim),
        ] {
            if dim.is_some_and(|d| d > MAX_DIM) {
                return Err(format!(
                    "`{name}` {} is larger than the {MAX_DIM} allowed",
                    dim.unwrap_or(0)
                ));
            }
        }
        if let Some(shape) = self.image_shape {
            if shape.contains(&0) {
                return Err(format!("`image_shape` {shape:?} has a zero dimension"));
            }
            let pixels = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
            if pixels.is_none_or(|p| p > MAX_IMAGE_PIXELS) {
                return Err(format!(
                    "`image_shape` {shape:?} has more than the {MAX_IMAGE_PIXELS} pixels allowed"
                ));
            }
        }
        Ok(())
    }

    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        self.check_dims()?;
        if self.commands == Some(0) || self.commands.is_some_and(|c| c > 256) {
            return Err(format!(
                "`commands` {} must lie in 1..=256",
                self.commands.unwrap_or(0)
            ));
        }
        let mut ids = HashSet::with_capacity(self.episodes.len());
        let mut files = HashSet::with_capacity(self.episodes.len());
        for entry in &self.episodes {
            if entry.id == u64::MAX {
                return Err(format!(
                    "episode id {} leaves no id for the next episode",
                    entry.id
                ));
            }
            if !ids.insert(entry.id) {
                return Err(format!("episode id {} appears twice", entry.id));
            }
            let file = Path::new(&entry.file);
            let inside = file.components().all(|c| matches!(c, Component::Normal(_)));
            if !inside || entry.file.is_empty() {
                return Err(format!(
                    "episode file `{}` is not a relative path inside the dataset",
                    entry.file
                ));
            }
            // Normalised (`a//b` and `a/b` are one file).
            let key: Vec<_> = file.components().collect();
            if !files.insert(key) {
                return Err(format!(
                    "episode file `{}` is listed twice (episode {})",
                    entry.file, entry.id
                ));
            }
            if entry.frames == 0 {
                return Err(format!("episode {} lists zero frames", entry.id));
            }
        }
        if !self.episodes.is_empty() && (self.feature_dim.is_none() || self.action_dim.is_none()) {
            return Err(
                "`feature_dim` and `action_dim` are required when episodes are listed".into(),
            );
        }
        self.check_progress()
    }

    /// `progress` must agree with the episodes: every round listed once, and
    /// per round no more episodes, labels or visited frames on disk than the
    /// statistics counted (else a resume would collect seeds again that are
    /// already present).
    fn check_progress(&self) -> std::result::Result<(), String> {
        if self.progress.is_empty() {
            return Ok(());
        }
        #[derive(Default)]
        struct Sums {
            episodes: usize,
            frames: usize,
            visited: usize,
        }
        let mut sums: BTreeMap<usize, Sums> = BTreeMap::new();
        for entry in &self.episodes {
            let s = sums.entry(entry.round).or_default();
            s.episodes += 1;
            s.frames = s.frames.saturating_add(entry.frames);
            s.visited = s.visited.saturating_add(entry.visited);
        }
        let mut rounds = HashSet::new();
        for p in &self.progress {
            if !rounds.insert(p.round) {
                return Err(format!("`progress` lists round {} twice", p.round));
            }
            let s = sums.remove(&p.round).unwrap_or_default();
            if s.episodes > p.episodes {
                return Err(format!(
                    "`progress` of round {} counts {} episodes but {} are listed",
                    p.round, p.episodes, s.episodes
                ));
            }
            if s.frames != p.labels {
                return Err(format!(
                    "`progress` of round {} counts {} labels but the episodes hold {}",
                    p.round, p.labels, s.frames
                ));
            }
            if s.visited > p.frames {
                return Err(format!(
                    "`progress` of round {} counts {} frames but the episodes visited {}",
                    p.round, p.frames, s.visited
                ));
            }
        }
        if let Some(round) = sums.keys().next() {
            return Err(format!(
                "episodes of round {round} are listed but `progress` has no such round"
            ));
        }
        Ok(())
    }

    /// Total labelled frames listed.
    pub fn frames(&self) -> usize {
        self.episodes.iter().map(|e| e.frames).sum()
    }

    /// The id after the largest listed (ids are checked below `u64::MAX`).
    pub(crate) fn next_id(&self) -> u64 {
        self.episodes
            .iter()
            .map(|e| e.id.saturating_add(1))
            .max()
            .unwrap_or(0)
    }
}

/// Unknown fields inside a `progress` object are an error, like everywhere
/// else in the manifest.
fn check_progress_fields(value: &serde_json::Value) -> std::result::Result<(), String> {
    let known = serde_json::to_value(RoundStats::default()).map_err(|e| e.to_string())?;
    let (Some(known), Some(given)) = (known.as_object(), value.as_object()) else {
        return Err("must be an object of round statistics".into());
    };
    match given.keys().find(|k| !known.contains_key(*k)) {
        Some(key) => Err(format!("unknown field `{key}`")),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest(episodes: &str, progress: &str) -> String {
        format!(
            r#"{{"schema_version":2,"feature_dim":3,"action_dim":1,"image_shape":null,
               "episodes":[{episodes}],"progress":[{progress}]}}"#
        )
    }

    fn entry(id: u64, file: &str) -> String {
        format!(
            r#"{{"id":{id},"file":"{file}","round":0,"seed":0,"frames":2,"visited":2,"infractions":0}}"#
        )
    }

    fn progress(episodes: usize, labels: usize) -> String {
        let mut p = serde_json::to_value(RoundStats {
            episodes,
            labels,
            frames: labels,
            ..RoundStats::default()
        })
        .unwrap();
        p["round"] = 0.into();
        p.to_string()
    }

    #[test]
    fn cross_references_and_ranges_are_checked() {
        let two = format!(
            "{},{}",
            entry(0, "episodes/a.npz"),
            entry(1, "episodes/b.npz")
        );
        assert!(Manifest::parse(&manifest(&two, &progress(2, 4))).is_ok());
        let cases = [
            (
                manifest(
                    &format!(
                        "{},{}",
                        entry(0, "episodes/a.npz"),
                        entry(1, "episodes//a.npz")
                    ),
                    "",
                ),
                "listed twice",
            ),
            (
                manifest(&entry(u64::MAX, "e/a.npz"), ""),
                "no id for the next",
            ),
            (manifest(&two, &progress(1, 4)), "counts 1 episodes"),
            (manifest(&two, &progress(2, 3)), "counts 3 labels"),
            (
                manifest(
                    &two,
                    &progress(2, 4).replace("\"round\"", "\"x\":1,\"round\""),
                ),
                "unknown field `x`",
            ),
            (
                manifest("", "").replace("\"schema_version\":2", "\"schema_version\":0"),
                "does not exist",
            ),
            (
                manifest("", "")
                    .replace("\"feature_dim\":3", "\"feature_dim\":18446744073709551615"),
                "larger than",
            ),
            (
                manifest("", "").replace(
                    "\"image_shape\":null",
                    "\"image_shape\":[4294967296,4294967296,16]",
                ),
                "pixels allowed",
            ),
            (
                manifest("", "").replace("\"episodes\"", "\"journal\":\"../x\",\"episodes\""),
                "`journal` must be",
            ),
        ];
        for (text, want) in cases {
            let err = Manifest::parse(&text).unwrap_err();
            assert!(err.contains(want), "{err} (wanted {want})");
        }
    }

    #[test]
    fn journal_replay_ignores_a_torn_last_line() {
        let mut m = Manifest::parse(&manifest("", "")).unwrap();
        let record = JournalRecord {
            episode: serde_json::from_str(&entry(0, "episodes/a.npz")).ok(),
            progress: serde_json::from_str(&progress(1, 2)).unwrap(),
        };
        let line = serde_json::to_string(&record).unwrap();
        m.replay(&format!("{line}\n{}", &line[..line.len() / 2]))
            .unwrap();
        assert_eq!(m.episodes.len(), 1);
        assert_eq!(m.progress[0].labels, 2);
        m.check().unwrap();
        assert!(m.clone().replay("{}\n").unwrap_err().contains("line 1"));
    }
}
