//! The on-disk dataset: one `.npz` per episode plus a JSON manifest.
//!
//! ```text
//! DIR/manifest.json          schema version, shapes, per-episode metadata, collection progress
//! DIR/episodes/000042.npz    observations f32 [T,F], images u8 [T,C,H,W] (with a camera),
//!                            commands u8 [T], labels f32 [T,A], executed f32 [T,A],
//!                            controller u8 [T] (0 agent, 1 expert), uncertainty f64 [T],
//!                            has_uncertainty u8 [T], steps u64 [T]
//! ```
//!
//! Every file is written to a temporary name, synced, and renamed into place,
//! and the directory is synced after the rename: a killed writer leaves either
//! the old or the new file, never a torn one. Loading validates everything and
//! names the file and the fault. The schema is documented in `docs/DATASET.md`.

use std::fs::{self, File};
use std::io::{BufReader, BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};

use ndarray::{Array1, Array2, Array4, Ix1, Ix2, Ix4, OwnedRepr};
use ndarray_npy::{NpzReader, NpzWriter};
use serde::{Deserialize, Serialize};

use super::{Controller, RoundStats};
use super::{Dataset, Episode, EpisodeSink, Frame};
use crate::env::{Image, Observation};
use crate::{Error, Result};

/// The schema version this build writes and the newest it reads.
pub const SCHEMA_VERSION: u32 = 1;

const MANIFEST: &str = "manifest.json";
const EPISODES: &str = "episodes";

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
}

impl Manifest {
    fn empty() -> Self {
        Manifest {
            schema_version: SCHEMA_VERSION,
            feature_dim: None,
            action_dim: None,
            image_shape: None,
            episodes: Vec::new(),
            progress: Vec::new(),
            collection: None,
        }
    }

    /// Reads and checks `DIR/manifest.json`.
    pub fn load(dir: &Path) -> Result<Manifest> {
        let path = dir.join(MANIFEST);
        let text = fs::read_to_string(&path).map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
        Manifest::parse(&text).map_err(|reason| Error::InvalidFile { path, reason })
    }

    /// Parses a manifest's text; the error says what is wrong (and where).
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
        let manifest: Manifest = serde_json::from_str(text).map_err(|e| e.to_string())?;
        manifest.check()?;
        Ok(manifest)
    }

    fn check(&self) -> std::result::Result<(), String> {
        let mut ids = std::collections::HashSet::new();
        for entry in &self.episodes {
            if !ids.insert(entry.id) {
                return Err(format!("episode id {} appears twice", entry.id));
            }
            let file = Path::new(&entry.file);
            let inside = file
                .components()
                .all(|c| matches!(c, std::path::Component::Normal(_)));
            if !inside || entry.file.is_empty() {
                return Err(format!(
                    "episode file `{}` is not a relative path inside the dataset",
                    entry.file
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
        if let Some(shape) = self.image_shape {
            if shape.contains(&0) {
                return Err(format!("`image_shape` {shape:?} has a zero dimension"));
            }
        }
        Ok(())
    }

    /// Total labelled frames listed.
    pub fn frames(&self) -> usize {
        self.episodes.iter().map(|e| e.frames).sum()
    }
}

/// Writes episodes into a dataset directory as they arrive.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    manifest: Manifest,
}

impl DatasetWriter {
    /// Starts a new dataset in `dir` (created if needed; it must not already
    /// hold a manifest).
    pub fn create(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        if dir.join(MANIFEST).exists() {
            return Err(Error::InvalidFile {
                path: dir.join(MANIFEST),
                reason: "a dataset already exists here; resume it or choose another directory"
                    .into(),
            });
        }
        let episodes = dir.join(EPISODES);
        fs::create_dir_all(&episodes).map_err(|source| Error::Io {
            path: episodes,
            source,
        })?;
        let writer = DatasetWriter {
            dir,
            manifest: Manifest::empty(),
        };
        writer.write_manifest()?;
        Ok(writer)
    }

    /// Reopens an existing dataset to append to it (after validating it).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        // Loading checks every file against the manifest.
        load_dir(&dir)?;
        let manifest = Manifest::load(&dir)?;
        Ok(DatasetWriter { dir, manifest })
    }

    /// The manifest as written so far.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Records how the data are being collected (saved with the manifest).
    pub fn set_collection(&mut self, collection: serde_json::Value) -> Result<()> {
        self.manifest.collection = Some(collection);
        self.write_manifest()
    }

    /// Writes one episode file and the updated manifest.
    pub fn append(&mut self, episode: &Episode) -> Result<()> {
        if episode.frames.is_empty() {
            return Ok(());
        }
        // Validate through the in-memory rules before touching the disk.
        let mut probe = Dataset::new();
        probe.feature_dim = self.manifest.feature_dim;
        probe.action_dim = self.manifest.action_dim;
        probe.push_episode(episode.clone())?;
        let image_shape = image_shape_of(episode, self.manifest.image_shape)?;
        if self.manifest.episodes.iter().any(|e| e.id == episode.id) {
            return Err(Error::User(format!(
                "episode id {} is already in {}",
                episode.id,
                self.dir.display()
            )));
        }
        let file = format!("{EPISODES}/{:06}.npz", episode.id);
        write_episode(&self.dir.join(&file), episode, image_shape)?;
        self.manifest.feature_dim = probe.feature_dim;
        self.manifest.action_dim = probe.action_dim;
        self.manifest.image_shape = image_shape;
        self.manifest.episodes.push(EpisodeEntry {
            id: episode.id,
            file,
            round: episode.round,
            seed: episode.seed,
            frames: episode.frames.len(),
            visited: episode.visited,
            infractions: episode.infractions,
        });
        self.write_manifest()
    }

    fn record_progress(&mut self, progress: &RoundStats) {
        let round = progress.round;
        if let Some(slot) = self.manifest.progress.iter_mut().find(|p| p.round == round) {
            *slot = progress.clone();
        } else {
            self.manifest.progress.push(progress.clone());
        }
    }

    fn write_manifest(&self) -> Result<()> {
        let path = self.dir.join(MANIFEST);
        let json = serde_json::to_vec_pretty(&self.manifest).map_err(|e| Error::InvalidFile {
            path: path.clone(),
            reason: format!("cannot serialise the manifest: {e}"),
        })?;
        write_atomic(&path, |w| w.write_all(&json).map_err(|e| e.to_string()))
    }
}

impl EpisodeSink for DatasetWriter {
    fn next_episode_id(&self) -> u64 {
        self.manifest
            .episodes
            .iter()
            .map(|e| e.id + 1)
            .max()
            .unwrap_or(0)
    }

    fn accept(&mut self, episode: Episode, progress: &RoundStats) -> Result<()> {
        self.record_progress(progress);
        if episode.frames.is_empty() {
            // No data, but the progress (an episode was used up) must persist.
            return self.write_manifest();
        }
        self.append(&episode)
    }
}

impl Dataset {
    /// Writes the dataset to a new directory `dir`.
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        let mut writer = DatasetWriter::create(dir)?;
        for episode in self.episodes() {
            writer.append(episode)?;
        }
        Ok(())
    }

    /// Loads and validates a dataset directory.
    pub fn load(dir: impl AsRef<Path>) -> Result<Dataset> {
        load_dir(dir.as_ref())
    }
}

fn load_dir(dir: &Path) -> Result<Dataset> {
    let manifest = Manifest::load(dir)?;
    let mut dataset = Dataset::new();
    for entry in &manifest.episodes {
        let path = dir.join(&entry.file);
        let episode = read_episode(&path, entry, &manifest)?;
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
                if image.pixels.len() != s.iter().product::<usize>() {
                    return Err(Error::DimensionMismatch {
                        what: format!(
                            "image pixels at episode {}, step {}",
                            episode.id, frame.step
                        ),
                        expected: s.iter().product(),
                        got: image.pixels.len(),
                    });
                }
                if *shape.get_or_insert(s) != s {
                    return Err(Error::User(format!(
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
        return Err(Error::User(format!(
            "episode {} mixes frames with and without camera images",
            episode.id
        )));
    }
    Ok(shape)
}

fn write_episode(path: &Path, episode: &Episode, image_shape: Option<[usize; 3]>) -> Result<()> {
    let t = episode.frames.len();
    let features = episode
        .frames
        .first()
        .map_or(0, |f| f.observation.features.len());
    let actions = episode.frames.first().map_or(0, |f| f.label.len());
    let rows = |get: &dyn Fn(&Frame) -> &[f32], width: usize| {
        let flat: Vec<f32> = episode
            .frames
            .iter()
            .flat_map(|f| get(f).iter().copied())
            .collect();
        Array2::from_shape_vec((t, width), flat)
    };
    let shape_err = |e: ndarray::ShapeError| e.to_string();
    write_atomic(path, |w| {
        let mut npz = NpzWriter::new(w);
        let observations = rows(&|f| &f.observation.features, features).map_err(shape_err)?;
        let labels = rows(&|f| &f.label, actions).map_err(shape_err)?;
        let executed = rows(&|f| &f.executed, actions).map_err(shape_err)?;
        let commands: Array1<u8> = episode
            .frames
            .iter()
            .map(|f| f.observation.command)
            .collect();
        let controller: Array1<u8> = episode
            .frames
            .iter()
            .map(|f| u8::from(f.controller == Controller::Expert))
            .collect();
        let uncertainty: Array1<f64> = episode
            .frames
            .iter()
            .map(|f| f.uncertainty.unwrap_or(0.0))
            .collect();
        let has_uncertainty: Array1<u8> = episode
            .frames
            .iter()
            .map(|f| u8::from(f.uncertainty.is_some()))
            .collect();
        let steps: Array1<u64> = episode.frames.iter().map(|f| f.step as u64).collect();
        let add = |e: ndarray_npy::WriteNpzError| e.to_string();
        npz.add_array("observations", &observations).map_err(add)?;
        if let Some([c, h, wd]) = image_shape {
            let pixels: Vec<u8> = episode
                .frames
                .iter()
                .flat_map(|f| {
                    f.observation
                        .image
                        .iter()
                        .flat_map(|i| i.pixels.iter().copied())
                })
                .collect();
            let images = Array4::from_shape_vec((t, c, h, wd), pixels).map_err(shape_err)?;
            npz.add_array("images", &images).map_err(add)?;
        }
        npz.add_array("commands", &commands).map_err(add)?;
        npz.add_array("labels", &labels).map_err(add)?;
        npz.add_array("executed", &executed).map_err(add)?;
        npz.add_array("controller", &controller).map_err(add)?;
        npz.add_array("uncertainty", &uncertainty).map_err(add)?;
        npz.add_array("has_uncertainty", &has_uncertainty)
            .map_err(add)?;
        npz.add_array("steps", &steps).map_err(add)?;
        npz.finish().map_err(add)?;
        Ok(())
    })
}

fn read_episode(path: &Path, entry: &EpisodeEntry, manifest: &Manifest) -> Result<Episode> {
    let invalid = |reason: String| Error::InvalidFile {
        path: path.to_path_buf(),
        reason,
    };
    let file =
        File::open(path).map_err(|e| invalid(format!("cannot open episode {}: {e}", entry.id)))?;
    decode(BufReader::new(file), entry, manifest).map_err(invalid)
}

/// Decodes and validates one episode file's bytes against its manifest entry
/// (what [`Dataset::load`] does for each file; public for fuzzing and for
/// reading episodes from elsewhere than a directory).
pub fn decode_episode(bytes: &[u8], entry: &EpisodeEntry, manifest: &Manifest) -> Result<Episode> {
    decode(std::io::Cursor::new(bytes), entry, manifest).map_err(|reason| Error::InvalidFile {
        path: PathBuf::from(&entry.file),
        reason,
    })
}

fn decode<R: Read + Seek>(
    reader: R,
    entry: &EpisodeEntry,
    manifest: &Manifest,
) -> std::result::Result<Episode, String> {
    let mut npz = NpzReader::new(reader).map_err(|e| format!("not an npz archive: {e}"))?;
    let t = entry.frames;
    let f = manifest.feature_dim.unwrap_or(0);
    let a = manifest.action_dim.unwrap_or(0);

    let observations: Array2<f32> = array2(&mut npz, "observations", [t, f])?;
    let labels: Array2<f32> = array2(&mut npz, "labels", [t, a])?;
    let executed: Array2<f32> = array2(&mut npz, "executed", [t, a])?;
    let commands: Array1<u8> = array1(&mut npz, "commands", t)?;
    let controller: Array1<u8> = array1(&mut npz, "controller", t)?;
    let uncertainty: Array1<f64> = array1(&mut npz, "uncertainty", t)?;
    let has_uncertainty: Array1<u8> = array1(&mut npz, "has_uncertainty", t)?;
    let steps: Array1<u64> = array1(&mut npz, "steps", t)?;
    let images: Option<Array4<u8>> = match manifest.image_shape {
        Some([c, h, w]) => {
            let images: Array4<u8> = npz
                .by_name::<OwnedRepr<u8>, Ix4>("images")
                .map_err(|e| format!("array `images`: {e}"))?;
            if images.shape() != [t, c, h, w] {
                return Err(format!(
                    "array `images` has shape {:?}, manifest says {:?}",
                    images.shape(),
                    [t, c, h, w]
                ));
            }
            Some(images)
        }
        None => None,
    };

    let mut episode = Episode {
        id: entry.id,
        round: entry.round,
        seed: entry.seed,
        visited: entry.visited,
        infractions: entry.infractions,
        frames: Vec::with_capacity(t),
    };
    for i in 0..t {
        let controller = match controller[i] {
            0 => Controller::Agent,
            1 => Controller::Expert,
            other => {
                return Err(format!(
                    "array `controller` holds {other} at frame {i}; expected 0 or 1"
                ))
            }
        };
        let uncertainty = match has_uncertainty[i] {
            0 => None,
            1 => Some(uncertainty[i]),
            other => {
                return Err(format!(
                    "array `has_uncertainty` holds {other} at frame {i}; expected 0 or 1"
                ))
            }
        };
        let image = images.as_ref().map(|images| {
            let view = images.index_axis(ndarray::Axis(0), i);
            let [_, c, h, w] = [t, view.shape()[0], view.shape()[1], view.shape()[2]];
            Image {
                channels: c,
                height: h,
                width: w,
                pixels: view.iter().copied().collect(),
            }
        });
        let step = usize::try_from(steps[i])
            .map_err(|_| format!("step {} does not fit in usize", steps[i]))?;
        episode.push(Frame {
            observation: Observation {
                features: observations.row(i).to_vec(),
                image,
                command: commands[i],
            },
            label: labels.row(i).to_vec(),
            executed: executed.row(i).to_vec(),
            controller,
            uncertainty,
            episode: entry.id,
            step,
        });
    }
    Ok(episode)
}

fn array2<T: ndarray_npy::ReadableElement, R: Read + Seek>(
    npz: &mut NpzReader<R>,
    name: &str,
    shape: [usize; 2],
) -> std::result::Result<Array2<T>, String> {
    let array: Array2<T> = npz
        .by_name::<OwnedRepr<T>, Ix2>(name)
        .map_err(|e| format!("array `{name}`: {e}"))?;
    if array.shape() != shape {
        return Err(format!(
            "array `{name}` has shape {:?}, manifest says {:?}",
            array.shape(),
            shape
        ));
    }
    Ok(array)
}

fn array1<T: ndarray_npy::ReadableElement, R: Read + Seek>(
    npz: &mut NpzReader<R>,
    name: &str,
    len: usize,
) -> std::result::Result<Array1<T>, String> {
    let array: Array1<T> = npz
        .by_name::<OwnedRepr<T>, Ix1>(name)
        .map_err(|e| format!("array `{name}`: {e}"))?;
    if array.len() != len {
        return Err(format!(
            "array `{name}` has {} entries, manifest says {len}",
            array.len()
        ));
    }
    Ok(array)
}

/// Writes `path` through a synced temporary file and a rename, then syncs the
/// directory so the rename itself survives a power cut.
fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<&mut File>) -> std::result::Result<(), String>,
) -> Result<()> {
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let tmp = path.with_extension("tmp");
    let mut file = File::create(&tmp).map_err(io)?;
    {
        let mut buffered = BufWriter::new(&mut file);
        write(&mut buffered).map_err(|reason| Error::InvalidFile {
            path: path.to_path_buf(),
            reason,
        })?;
        buffered.flush().map_err(io)?;
    }
    file.sync_all().map_err(io)?;
    fs::rename(&tmp, path).map_err(io)?;
    if let Some(parent) = path.parent() {
        File::open(parent).and_then(|d| d.sync_all()).map_err(io)?;
    }
    Ok(())
}
