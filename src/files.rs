//! Checked file access for everything `uail` reads from or writes to a user's
//! disk.
//!
//! Reading: only regular files are opened (a FIFO, a device such as
//! `/dev/zero` or a directory is refused before it is opened, so nothing
//! blocks or reads without end), a symbolic link is refused where the caller
//! says so, and no more than a stated number of bytes is read.
//!
//! Writing: [`write_atomic`] writes a temporary file whose name is unique to
//! the process and the call, syncs it, renames it over the target and syncs
//! the directory, so a reader (or a crash) sees the old file or the new one,
//! never a mix.
//!
//! ```
//! let dir = std::env::temp_dir().join(format!("uail-files-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir)?;
//! let path = dir.join("note.txt");
//! uail::files::write_atomic(&path, |w| std::io::Write::write_all(w, b"hello"))?;
//! let bytes = uail::files::read_capped(&path, 1024, uail::files::Links::Refuse)?;
//! assert_eq!(bytes, b"hello");
//! // More than the cap is an error naming the file and the cap.
//! assert!(uail::files::read_capped(&path, 3, uail::files::Links::Refuse).is_err());
//! // A device is refused without being opened.
//! # #[cfg(unix)]
//! assert!(uail::files::read_capped("/dev/zero", 1024, uail::files::Links::Follow).is_err());
//! # std::fs::remove_dir_all(&dir)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::fs::{self, File};
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::{Error, Result};

/// Whether a symbolic link may stand at the path itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Links {
    /// Follow a link (a file the user names on the command line).
    Follow,
    /// Refuse a link (a file inside a dataset directory: it must not lead
    /// outside it).
    Refuse,
}

fn invalid(path: &Path, reason: impl Into<String>) -> Error {
    Error::InvalidFile {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Fails unless `path` is a regular file (after following a link when
/// `links` allows it); returns its length.
pub fn check_regular(path: impl AsRef<Path>, links: Links) -> Result<u64> {
    let path = path.as_ref();
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let meta = fs::symlink_metadata(path).map_err(io)?;
    let meta = if meta.file_type().is_symlink() {
        if links == Links::Refuse {
            return Err(invalid(
                path,
                "is a symbolic link; links are refused here so that nothing is read or written outside the directory",
            ));
        }
        fs::metadata(path).map_err(io)?
    } else {
        meta
    };
    if !meta.is_file() {
        let kind = if meta.is_dir() {
            "a directory"
        } else {
            "not a regular file (a FIFO, socket or device)"
        };
        return Err(invalid(path, format!("is {kind}; expected a regular file")));
    }
    Ok(meta.len())
}

/// Reads a regular file of at most `cap` bytes.
pub fn read_capped(path: impl AsRef<Path>, cap: u64, links: Links) -> Result<Vec<u8>> {
    let path = path.as_ref();
    let len = check_regular(path, links)?;
    if len > cap {
        return Err(too_large(path, len, cap));
    }
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io)?;
    // The file may grow between the check and the read: never read past the cap.
    let mut bytes = Vec::with_capacity(usize::try_from(len).unwrap_or(0));
    file.take(cap.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > cap {
        return Err(too_large(path, bytes.len() as u64, cap));
    }
    Ok(bytes)
}

/// Reads a regular UTF-8 text file of at most `cap` bytes.
pub fn read_text_capped(path: impl AsRef<Path>, cap: u64, links: Links) -> Result<String> {
    let path = path.as_ref();
    let bytes = read_capped(path, cap, links)?;
    String::from_utf8(bytes).map_err(|e| invalid(path, format!("is not UTF-8 text: {e}")))
}

fn too_large(path: &Path, len: u64, cap: u64) -> Error {
    invalid(
        path,
        format!("is {len} bytes, more than the {cap} bytes allowed for it"),
    )
}

/// Fails if `path` exists as a symbolic link (a directory inside a dataset,
/// say, that must not lead elsewhere).
pub fn refuse_link(path: impl AsRef<Path>) -> Result<()> {
    let path = path.as_ref();
    match fs::symlink_metadata(path) {
        Ok(meta) if meta.file_type().is_symlink() => Err(invalid(
            path,
            "is a symbolic link; links are refused here so that nothing is read or written outside the directory",
        )),
        _ => Ok(()),
    }
}

/// A temporary name beside `path`, unique to this process and call: two
/// writers (in one process or two) never share one.
pub fn temp_path(path: &Path) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = path
        .file_name()
        .map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    path.with_file_name(format!(".{name}.tmp-{}-{n}", std::process::id()))
}

/// Whether `name` is a temporary name made by [`temp_path`].
pub fn is_temp_name(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp-")
}

/// Writes `path` through a synced temporary file and a rename, then syncs the
/// directory so the rename itself survives a power cut. On an error the
/// temporary file is removed and `path` is untouched.
pub fn write_atomic(
    path: impl AsRef<Path>,
    write: impl FnOnce(&mut BufWriter<&mut File>) -> std::io::Result<()>,
) -> Result<()> {
    write_atomic_with(path.as_ref(), |w| write(w).map_err(WriteError::Io))
}

/// What a writer callback of [`write_atomic_with`] can fail with.
#[derive(Debug)]
pub(crate) enum WriteError {
    Io(std::io::Error),
    Other(String),
}

pub(crate) fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<&mut File>) -> std::result::Result<(), WriteError>,
) -> Result<()> {
    let tmp = temp_path(path);
    let result = write_and_rename(path, &tmp, write);
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

fn write_and_rename(
    path: &Path,
    tmp: &Path,
    write: impl FnOnce(&mut BufWriter<&mut File>) -> std::result::Result<(), WriteError>,
) -> Result<()> {
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut file = fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(tmp)
        .map_err(io)?;
    {
        let mut buffered = BufWriter::new(&mut file);
        write(&mut buffered).map_err(|e| match e {
            WriteError::Io(source) => io(source),
            WriteError::Other(reason) => invalid(path, reason),
        })?;
        buffered.flush().map_err(io)?;
    }
    file.sync_all().map_err(io)?;
    drop(file);
    fs::rename(tmp, path).map_err(io)?;
    sync_parent(path)
}

/// Syncs the directory holding `path` (so a rename or a new file in it is durable).
pub fn sync_parent(path: &Path) -> Result<()> {
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    File::open(parent)
        .and_then(|d| d.sync_all())
        .map_err(|source| Error::Io {
            path: parent.to_path_buf(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("uail-files-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn refuses_links_devices_directories_and_large_files() {
        let d = dir("refuse");
        let file = d.join("a");
        fs::write(&file, b"12345").unwrap();
        assert_eq!(read_capped(&file, 5, Links::Refuse).unwrap(), b"12345");
        let err = read_capped(&file, 4, Links::Refuse).unwrap_err();
        assert!(err.to_string().contains("more than the 4 bytes"), "{err}");
        let err = read_capped(&d, 100, Links::Follow).unwrap_err();
        assert!(err.to_string().contains("directory"), "{err}");
        #[cfg(unix)]
        {
            let link = d.join("link");
            std::os::unix::fs::symlink(&file, &link).unwrap();
            assert!(read_capped(&link, 100, Links::Follow).is_ok());
            let err = read_capped(&link, 100, Links::Refuse).unwrap_err();
            assert!(err.to_string().contains("symbolic link"), "{err}");
            let err = read_capped("/dev/zero", 100, Links::Follow).unwrap_err();
            assert!(err.to_string().contains("not a regular file"), "{err}");
        }
        fs::remove_dir_all(d).unwrap();
    }

    #[test]
    fn atomic_writes_leave_no_temporary_file() {
        let d = dir("atomic");
        let path = d.join("x.json");
        write_atomic(&path, |w| w.write_all(b"one")).unwrap();
        write_atomic(&path, |w| w.write_all(b"two")).unwrap();
        let failed = write_atomic(&path, |_| Err(std::io::Error::other("boom")));
        assert!(failed.is_err());
        assert_eq!(fs::read(&path).unwrap(), b"two");
        let names: Vec<_> = fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        assert_ne!(temp_path(&path), temp_path(&path));
        assert!(is_temp_name(
            &temp_path(&path).file_name().unwrap().to_string_lossy()
        ));
        fs::remove_dir_all(d).unwrap();
    }
}
