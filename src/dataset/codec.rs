//! One episode as one uncompressed `.npz` archive, and back.
//!
//! ```text
//! observations f32 [T,F], images u8 [T,C,H,W] (with a camera), commands u8 [T],
//! labels f32 [T,A], executed f32 [T,A], controller u8 [T] (0 agent, 1 expert),
//! uncertainty f64 [T], has_uncertainty u8 [T], steps u64 [T]
//! ```
//!
//! Reading checks, before anything is allocated from the file: that it is a
//! regular file (not a link, FIFO or device) no larger than the manifest's
//! entry allows, and that every array's `.npy` header declares the dtype size
//! and shape the manifest implies. Then values are checked: controller and
//! flag values, commands below the task's count, finite numbers.

use std::io::{Cursor, Read, Seek};
use std::path::{Path, PathBuf};

use ndarray::{Array1, Array2, Array4, Ix1, Ix2, Ix4, OwnedRepr};
use ndarray_npy::{NpzReader, NpzWriter};

use super::manifest::{EpisodeEntry, Manifest};
use super::npy::{parse_npy_header, MAX_HEADER_BYTES};
use super::Controller;
use super::{Episode, Frame};
use crate::env::{Image, Observation};
use crate::files::{read_capped, write_atomic_with, Links, WriteError};
use crate::{Error, Result};

/// Bytes allowed beyond the arrays' data (zip records and `.npy` headers).
const ARCHIVE_SLACK: u64 = 64 * 1024;

/// The largest size an episode file of `entry` can legitimately have.
pub(crate) fn max_episode_bytes(
    entry: &EpisodeEntry,
    manifest: &Manifest,
) -> std::result::Result<u64, String> {
    let f = manifest.feature_dim.unwrap_or(0) as u64;
    let a = manifest.action_dim.unwrap_or(0) as u64;
    let pixels = manifest
        .image_shape
        .map_or(0, |s| s.iter().map(|&d| d as u64).product::<u64>());
    // observations, labels + executed, commands, controller, uncertainty,
    // has_uncertainty, steps, images.
    let per_frame = 4 * f + 8 * a + 1 + 1 + 8 + 1 + 8 + pixels;
    (entry.frames as u64)
        .checked_mul(per_frame)
        .and_then(|n| n.checked_add(ARCHIVE_SLACK))
        .ok_or_else(|| {
            format!(
                "episode {} claims {} frames, more than any file can hold",
                entry.id, entry.frames
            )
        })
}

/// Reads and decodes one episode file of a dataset directory.
pub(crate) fn read_episode(
    path: &Path,
    entry: &EpisodeEntry,
    manifest: &Manifest,
) -> Result<Episode> {
    let invalid = |reason: String| Error::InvalidFile {
        path: path.to_path_buf(),
        reason,
    };
    let cap = max_episode_bytes(entry, manifest).map_err(invalid)?;
    let bytes = read_capped(path, cap, Links::Refuse).map_err(|e| match e {
        Error::Io { source, .. } => invalid(format!("cannot open episode {}: {source}", entry.id)),
        other => other,
    })?;
    decode(&bytes, entry, manifest).map_err(invalid)
}

/// Decodes and validates one episode file's bytes against its manifest entry
/// (what [`Dataset::load`](super::Dataset::load) does for each file; public
/// for fuzzing and for reading episodes from elsewhere than a directory).
pub fn decode_episode(bytes: &[u8], entry: &EpisodeEntry, manifest: &Manifest) -> Result<Episode> {
    let invalid = |reason| Error::InvalidFile {
        path: PathBuf::from(&entry.file),
        reason,
    };
    let cap = max_episode_bytes(entry, manifest).map_err(invalid)?;
    if bytes.len() as u64 > cap {
        return Err(invalid(format!(
            "is {} bytes, more than the {cap} bytes episode {} can hold",
            bytes.len(),
            entry.id
        )));
    }
    decode(bytes, entry, manifest).map_err(invalid)
}

/// Writes one episode file atomically.
pub(crate) fn write_episode(
    path: &Path,
    episode: &Episode,
    image_shape: Option<[usize; 3]>,
) -> Result<()> {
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
    let other = |e: String| WriteError::Other(e);
    let shape_err = |e: ndarray::ShapeError| other(e.to_string());
    write_atomic_with(path, |w| {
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
        let add = |e: ndarray_npy::WriteNpzError| other(e.to_string());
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

/// Checks every array's `.npy` header (element size and shape) against
/// what the manifest implies, before any array is read.
fn check_headers(
    bytes: &[u8],
    arrays: &[(&str, u64, Vec<u64>)],
) -> std::result::Result<(), String> {
    let mut zip =
        zip::ZipArchive::new(Cursor::new(bytes)).map_err(|e| format!("not an npz archive: {e}"))?;
    for (name, item, shape) in arrays {
        let file = format!("{name}.npy");
        let index = zip
            .index_for_name(&file)
            .or_else(|| zip.index_for_name(name))
            .ok_or_else(|| format!("array `{name}` is missing"))?;
        let mut entry = zip
            .by_index(index)
            .map_err(|e| format!("array `{name}`: {e}"))?;
        let size = entry.size();
        // Read exactly the header (never to the end of the entry: the data
        // are neither needed nor allocated here).
        let at = |e: std::io::Error| format!("array `{name}`: {e}");
        let mut head = vec![0u8; 12.min(usize::try_from(size).unwrap_or(12))];
        entry.read_exact(&mut head).map_err(at)?;
        let header_len = match head.get(6) {
            Some(1) if head.len() >= 10 => 10 + usize::from(u16::from_le_bytes([head[8], head[9]])),
            Some(2 | 3) if head.len() >= 12 => {
                let len = u32::from_le_bytes([head[8], head[9], head[10], head[11]]);
                12 + usize::try_from(len)
                    .unwrap_or(usize::MAX)
                    .min(MAX_HEADER_BYTES + 1)
            }
            _ => head.len(),
        };
        let header_len = header_len.min(usize::try_from(size).unwrap_or(usize::MAX));
        if header_len > head.len() {
            let mut rest = vec![0u8; header_len - head.len()];
            entry.read_exact(&mut rest).map_err(at)?;
            head.extend_from_slice(&rest);
        }
        let header = parse_npy_header(&head).map_err(|e| format!("array `{name}`: {e}"))?;
        if &header.shape != shape {
            return Err(format!(
                "array `{name}` has shape {:?}, manifest says {:?}",
                header.shape, shape
            ));
        }
        let data = header.elements().and_then(|n| n.checked_mul(*item));
        if data.and_then(|d| d.checked_add(header.data_offset as u64)) != Some(size) {
            return Err(format!(
                "array `{name}` holds {size} bytes, which does not match its header (shape {:?}, dtype {})",
                header.shape, header.descr
            ));
        }
    }
    Ok(())
}

fn decode(
    bytes: &[u8],
    entry: &EpisodeEntry,
    manifest: &Manifest,
) -> std::result::Result<Episode, String> {
    let t = entry.frames;
    let f = manifest.feature_dim.unwrap_or(0);
    let a = manifest.action_dim.unwrap_or(0);
    let (t64, f64_, a64) = (t as u64, f as u64, a as u64);
    let mut arrays = vec![
        ("observations", 4, vec![t64, f64_]),
        ("labels", 4, vec![t64, a64]),
        ("executed", 4, vec![t64, a64]),
        ("commands", 1, vec![t64]),
        ("controller", 1, vec![t64]),
        ("uncertainty", 8, vec![t64]),
        ("has_uncertainty", 1, vec![t64]),
        ("steps", 8, vec![t64]),
    ];
    if let Some([c, h, w]) = manifest.image_shape {
        arrays.push(("images", 1, vec![t64, c as u64, h as u64, w as u64]));
    }
    check_headers(bytes, &arrays)?;

    let mut npz =
        NpzReader::new(Cursor::new(bytes)).map_err(|e| format!("not an npz archive: {e}"))?;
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
        end: entry.end,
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
        if let Some(limit) = manifest.commands {
            if u32::from(commands[i]) >= limit {
                return Err(format!(
                    "array `commands` holds {} at frame {i}; the task has commands 0..{limit}",
                    commands[i]
                ));
            }
        }
        let image = images.as_ref().map(|images| {
            let view = images.index_axis(ndarray::Axis(0), i);
            Image {
                channels: view.shape()[0],
                height: view.shape()[1],
                width: view.shape()[2],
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
