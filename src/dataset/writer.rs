//! Writing a dataset directory as episodes arrive, and loading one.
//!
//! A [`DatasetWriter`] holds the directory's exclusive lock for its whole
//! life (see [`lock`](super::lock)). Each episode file is written to a
//! temporary name unique to the writer, synced and renamed into place; then
//! one line is appended (and synced) to the journal. A killed writer leaves
//! either the old or the new state, never a torn one, and the first thing a
//! new collection writes is a manifest that records its arguments, so the
//! directory is resumable from its first instant.

use std::collections::HashSet;
use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Component, Path, PathBuf};

use super::codec::{read_episode, write_episode};
use super::lock::{DirLock, LOCK_FILE};
use super::manifest::{
    EpisodeEntry, JournalRecord, Manifest, EPISODES_DIR, JOURNAL, MANIFEST, SCHEMA_VERSION,
};
use super::RoundStats;
use super::{Dataset, Episode, EpisodeSink};
use crate::files::{is_temp_name, refuse_link, sync_parent, write_atomic};
use crate::{Error, Result};

/// Writes episodes into a dataset directory as they arrive.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    manifest: Manifest,
    ids: HashSet<u64>,
    next_id: u64,
    /// The open journal, once one was started by this writer.
    journal: Option<File>,
    _lock: DirLock,
}

impl DatasetWriter {
    /// Starts a new dataset in `dir` (created if needed). The directory must
    /// not hold a dataset already, nor any file this writer did not make.
    pub fn create(dir: impl AsRef<Path>) -> Result<Self> {
        Self::create_recording(dir, None, None)
    }

    /// Like [`create`](Self::create), with the manifest's `collection`
    /// (how the data are collected) and `commands` (how many commands the
    /// task has) in the very first manifest written: a writer killed at any
    /// instant leaves a directory that records what it was doing.
    pub fn create_recording(
        dir: impl AsRef<Path>,
        collection: Option<serde_json::Value>,
        commands: Option<u32>,
    ) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        super::manifest::refuse_non_directory(&dir)?;
        fs::create_dir_all(&dir).map_err(|source| Error::Io {
            path: dir.clone(),
            source,
        })?;
        let lock = DirLock::acquire(&dir)?;
        check_creatable(&dir)?;
        let mut manifest = Manifest::empty();
        manifest.collection = collection;
        manifest.commands = commands;
        manifest.check().map_err(|reason| Error::InvalidFile {
            path: dir.join(MANIFEST),
            reason,
        })?;
        let mut writer = DatasetWriter {
            dir,
            manifest,
            ids: HashSet::new(),
            next_id: 0,
            journal: None,
            _lock: lock,
        };
        writer.write_snapshot()?;
        writer.episodes_dir()?;
        Ok(writer)
    }

    /// Reopens an existing dataset to append to it, after validating every
    /// file. Leftover temporary files of killed writers are removed and the
    /// journal is folded into the manifest.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        super::manifest::refuse_non_directory(&dir)?;
        let lock = DirLock::acquire(&dir)?;
        let manifest = Manifest::load(&dir)?;
        load_with(&dir, &manifest)?;
        let mut writer = DatasetWriter {
            ids: manifest.episodes.iter().map(|e| e.id).collect(),
            next_id: manifest.next_id(),
            dir,
            manifest,
            journal: None,
            _lock: lock,
        };
        writer.episodes_dir()?;
        writer.remove_temporaries()?;
        if writer.manifest.journal.is_some() {
            writer.write_snapshot()?;
        }
        Ok(writer)
    }

    /// The manifest as written so far.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The dataset directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Records how the data are being collected (saved with the manifest).
    pub fn set_collection(&mut self, collection: serde_json::Value) -> Result<()> {
        self.manifest.collection = Some(collection);
        self.write_snapshot()
    }

    /// Writes one episode file and records it.
    pub fn append(&mut self, episode: &Episode) -> Result<()> {
        self.add(episode, None)
    }

    /// Records a round's statistics without a new episode: for a merge of
    /// shards, whose totals are known only once all their episodes are in.
    /// The statistics must agree with the episodes already listed (the check
    /// [`Manifest::load`] makes), else nothing is written and the error says
    /// what disagrees.
    pub fn record_progress(&mut self, progress: &RoundStats) -> Result<()> {
        let record = JournalRecord {
            episode: None,
            progress: Some(progress.clone()),
        };
        let mut trial = self.manifest.clone();
        trial.apply(record.clone());
        trial.check().map_err(|reason| {
            Error::Inconsistent(format!("statistics for {}: {reason}", self.dir.display()))
        })?;
        self.append_journal(&record)?;
        self.commit(record);
        Ok(())
    }

    /// Folds the journal into `manifest.json`, so the manifest alone lists
    /// everything (what plain `json.load` in Python sees), and releases the
    /// lock.
    pub fn finish(mut self) -> Result<()> {
        self.write_snapshot()
    }

    fn add(&mut self, episode: &Episode, progress: Option<&RoundStats>) -> Result<()> {
        let mut record = JournalRecord {
            episode: None,
            progress: progress.cloned(),
        };
        let mut dims_changed = false;
        if !episode.frames.is_empty() {
            // Validate through the in-memory rules before touching the disk.
            let mut probe = Dataset::new();
            probe.feature_dim = self.manifest.feature_dim;
            probe.action_dim = self.manifest.action_dim;
            probe.push_episode(episode.clone())?;
            let image_shape = image_shape_of(episode, self.manifest.image_shape)?;
            if self.ids.contains(&episode.id) {
                return Err(Error::Inconsistent(format!(
                    "episode id {} is already in {}",
                    episode.id,
                    self.dir.display()
                )));
            }
            if episode.id == u64::MAX {
                return Err(Error::invalid(
                    "episode id",
                    episode.id,
                    "must be below u64::MAX (the next id must fit)",
                ));
            }
            if let Some(limit) = self.manifest.commands {
                if let Some(f) = episode
                    .frames
                    .iter()
                    .find(|f| u32::from(f.observation.command) >= limit)
                {
                    return Err(Error::Inconsistent(format!(
                        "command {} at episode {}, step {} is outside the task's 0..{limit}",
                        f.observation.command, episode.id, f.step
                    )));
                }
            }
            let mut header = Manifest::empty();
            header.feature_dim = probe.feature_dim;
            header.action_dim = probe.action_dim;
            header.image_shape = image_shape;
            header.check_dims().map_err(Error::Inconsistent)?;
            let file = format!("{EPISODES_DIR}/{:06}.npz", episode.id);
            write_episode(&self.dir.join(&file), episode, image_shape)?;
            dims_changed = (probe.feature_dim, probe.action_dim, image_shape)
                != (
                    self.manifest.feature_dim,
                    self.manifest.action_dim,
                    self.manifest.image_shape,
                );
            self.manifest.feature_dim = probe.feature_dim;
            self.manifest.action_dim = probe.action_dim;
            self.manifest.image_shape = image_shape;
            record.episode = Some(EpisodeEntry {
                id: episode.id,
                file,
                round: episode.round,
                seed: episode.seed,
                frames: episode.frames.len(),
                visited: episode.visited,
                infractions: episode.infractions,
                end: episode.end,
            });
        } else if progress.is_none() {
            return Ok(());
        }
        // An older dataset's first new entry carries this schema's fields
        // (`end`): it goes out in a snapshot of this version, so an older
        // reader refuses the directory by its version, not an unknown field.
        // Opening alone (a refused resume) leaves the directory as it was.
        let upgrade = record.episode.is_some() && self.manifest.schema_version < SCHEMA_VERSION;
        if upgrade {
            self.manifest.schema_version = SCHEMA_VERSION;
        }
        if dims_changed || upgrade {
            // Once per dataset: the header changes, so write a snapshot.
            self.commit(record);
            return self.write_snapshot();
        }
        self.append_journal(&record)?;
        self.commit(record);
        Ok(())
    }

    fn commit(&mut self, record: JournalRecord) {
        if let Some(entry) = &record.episode {
            self.ids.insert(entry.id);
            self.next_id = self.next_id.max(entry.id + 1);
        }
        self.manifest.apply(record);
    }

    fn append_journal(&mut self, record: &JournalRecord) -> Result<()> {
        let path = self.dir.join(JOURNAL);
        let io = |source| Error::Io {
            path: path.clone(),
            source,
        };
        if self.journal.is_none() {
            self.start_journal()?;
        }
        let mut line = serde_json::to_vec(record).map_err(|e| {
            Error::json(format!("{}: serialising a journal line", path.display()), e)
        })?;
        line.push(b'\n');
        let written = match self.journal.as_mut() {
            Some(file) => file.write_all(&line).and_then(|()| file.sync_data()),
            None => Ok(()),
        };
        if let Err(e) = written {
            // The line may be torn: start a fresh journal on the next append
            // (after a snapshot of what is known good).
            self.journal = None;
            return Err(io(e));
        }
        Ok(())
    }

    /// Starts an empty journal: first a snapshot naming none (so a stale
    /// journal is never read), then the empty file, then the manifest naming it.
    fn start_journal(&mut self) -> Result<()> {
        if self.manifest.journal.is_some() {
            self.write_snapshot()?;
        }
        let path = self.dir.join(JOURNAL);
        refuse_link(&path)?;
        let io = |source| Error::Io {
            path: path.clone(),
            source,
        };
        let file = OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(true)
            .open(&path)
            .map_err(io)?;
        file.sync_all().map_err(io)?;
        sync_parent(&path)?;
        let mut file = file;
        // Appends go to the end however the file was opened.
        use std::io::Seek;
        file.seek(std::io::SeekFrom::End(0)).map_err(io)?;
        self.manifest.journal = Some(JOURNAL.into());
        self.write_manifest()?;
        self.journal = Some(file);
        Ok(())
    }

    /// Writes the whole manifest with no journal, then removes the journal.
    fn write_snapshot(&mut self) -> Result<()> {
        self.journal = None;
        self.manifest.journal = None;
        self.write_manifest()?;
        let path = self.dir.join(JOURNAL);
        match fs::remove_file(&path) {
            Ok(()) => sync_parent(&path),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(source) => Err(Error::Io { path, source }),
        }
    }

    fn write_manifest(&self) -> Result<()> {
        let path = self.dir.join(MANIFEST);
        refuse_link(&path)?;
        let json = serde_json::to_vec_pretty(&self.manifest)
            .map_err(|e| Error::json(format!("{}: serialising the manifest", path.display()), e))?;
        write_atomic(&path, |w| w.write_all(&json))
    }

    fn episodes_dir(&self) -> Result<()> {
        let episodes = self.dir.join(EPISODES_DIR);
        refuse_link(&episodes)?;
        fs::create_dir_all(&episodes).map_err(|source| Error::Io {
            path: episodes,
            source,
        })
    }

    /// Removes temporary files of writers that were killed (only this
    /// writer can be writing: it holds the lock).
    fn remove_temporaries(&self) -> Result<()> {
        for dir in [self.dir.clone(), self.dir.join(EPISODES_DIR)] {
            let Ok(entries) = fs::read_dir(&dir) else {
                continue;
            };
            for entry in entries.flatten() {
                let name = entry.file_name();
                if is_temp_name(&name.to_string_lossy())
                    && entry.file_type().is_ok_and(|t| t.is_file())
                {
                    let _ = fs::remove_file(entry.path());
                }
            }
        }
        Ok(())
    }
}

/// A new dataset may go only where nothing but an earlier, killed attempt's
/// traces are (the lock file, temporary files, an empty `episodes/`).
fn check_creatable(dir: &Path) -> Result<()> {
    if fs::symlink_metadata(dir.join(MANIFEST)).is_ok() {
        return Err(Error::InvalidFile {
            path: dir.join(MANIFEST),
            reason: "a dataset already exists here; resume it or choose another directory".into(),
        });
    }
    let foreign = |path: PathBuf| Error::InvalidFile {
        path,
        reason: "is not part of a uail dataset; a new dataset needs an empty or new directory"
            .into(),
    };
    let list = |d: &Path| -> Result<Vec<fs::DirEntry>> {
        let entries = fs::read_dir(d).map_err(|source| Error::Io {
            path: d.to_path_buf(),
            source,
        })?;
        Ok(entries.flatten().collect())
    };
    for entry in list(dir)? {
        let name = entry.file_name().to_string_lossy().into_owned();
        let kind = entry.file_type().ok();
        let is_file = kind.is_some_and(|k| k.is_file());
        if (name == LOCK_FILE || is_temp_name(&name)) && is_file {
            continue;
        }
        if name == EPISODES_DIR && kind.is_some_and(|k| k.is_dir()) {
            for inner in list(&entry.path())? {
                let inner_name = inner.file_name().to_string_lossy().into_owned();
                if !is_temp_name(&inner_name) {
                    return Err(foreign(inner.path()));
                }
            }
            continue;
        }
        return Err(foreign(entry.path()));
    }
    Ok(())
}

impl EpisodeSink for DatasetWriter {
    fn next_episode_id(&self) -> u64 {
        self.next_id
    }

    fn accept(&mut self, episode: Episode, progress: &RoundStats) -> Result<()> {
        self.add(&episode, Some(progress))
    }
}

impl Dataset {
    /// Writes the dataset to a new directory `dir`.
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        let mut writer = DatasetWriter::create(dir)?;
        for episode in self.episodes() {
            writer.append(episode)?;
        }
        writer.finish()
    }

    /// Loads and validates a dataset directory. Its manifest, journal and
    /// episode files must be regular files inside it: symbolic links are
    /// refused.
    pub fn load(dir: impl AsRef<Path>) -> Result<Dataset> {
        Ok(Dataset::load_with_manifest(dir)?.0)
    }

    /// [`load`](Self::load), with the manifest it read: the two describe the
    /// same moment even while a collection appends to the directory.
    pub fn load_with_manifest(dir: impl AsRef<Path>) -> Result<(Dataset, Manifest)> {
        let dir = dir.as_ref();
        let manifest = Manifest::load(dir)?;
        let dataset = load_with(dir, &manifest)?;
        Ok((dataset, manifest))
    }
}

fn load_with(dir: &Path, manifest: &Manifest) -> Result<Dataset> {
    let mut dataset = Dataset::new();
    let mut checked: HashSet<PathBuf> = HashSet::new();
    for entry in &manifest.episodes {
        // No component on the way may be a link leading elsewhere.
        let mut at = dir.to_path_buf();
        let components: Vec<Component> = Path::new(&entry.file).components().collect();
        for c in &components[..components.len().saturating_sub(1)] {
            at.push(c);
            if checked.insert(at.clone()) {
                refuse_link(&at)?;
            }
        }
        let path = dir.join(&entry.file);
        let episode = read_episode(&path, entry, manifest)?;
        dataset
            .push_episode(episode)
            .map_err(|e| Error::InvalidFile {
                path: path.clone(),
                reason: e.to_string(),
            })?;
    }
    Ok(dataset)
}

fn image_shape_of(episode: &Episode, known: Option<[usize; 3]>) -> Result<Option<[usize; 3]>> {
    let mut shape = known;
    let mut any_without = false;
    for frame in &episode.frames {
        match &frame.observation.image {
            Some(image) => {
                let s = [image.channels, image.height, image.width];
                let pixels = s.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
                if pixels != Some(image.pixels.len()) {
                    return Err(Error::DimensionMismatch {
                        what: format!(
                            "image pixels at episode {}, step {}",
                            episode.id, frame.step
                        ),
                        expected: pixels.unwrap_or(usize::MAX),
                        got: image.pixels.len(),
                    });
                }
                if *shape.get_or_insert(s) != s {
                    return Err(Error::Inconsistent(format!(
                        "image shape {s:?} at episode {}, step {} differs from the dataset's {:?}",
                        episode.id,
                        frame.step,
                        shape.unwrap_or(s)
                    )));
                }
            }
            None => any_without = true,
        }
    }
    if shape.is_some() && any_without {
        return Err(Error::Inconsistent(format!(
            "episode {} mixes frames with and without camera images",
            episode.id
        )));
    }
    Ok(shape)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Frame;
    use crate::env::Observation;

    fn episode(id: u64, frames: usize) -> Episode {
        let mut e = Episode::new(id);
        e.visited = frames;
        for step in 0..frames {
            let o = Observation::from_features(vec![step as f32, 1.0]);
            e.push(Frame::expert(o, vec![0.5], step));
        }
        e
    }

    #[test]
    fn progress_recorded_after_the_episodes_must_count_them() {
        let dir = std::env::temp_dir().join(format!("uail-progress-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let mut writer = DatasetWriter::create(&dir).unwrap();
        writer.append(&episode(0, 3)).unwrap();
        writer.append(&episode(1, 4)).unwrap();
        let mut total = RoundStats {
            round: 0,
            episodes: 2,
            frames: 7,
            labels: 6,
            ..RoundStats::default()
        };
        let e = writer.record_progress(&total).unwrap_err().to_string();
        assert!(e.contains("counts 6 labels but the episodes hold 7"), "{e}");
        total.labels = 7;
        writer.record_progress(&total).unwrap();
        drop(writer);
        let manifest = Manifest::load(&dir).unwrap();
        assert_eq!(manifest.progress, vec![total]);
        assert_eq!(manifest.frames(), 7);
        fs::remove_dir_all(&dir).unwrap();
    }
}
