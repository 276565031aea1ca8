//! The exclusive lock a writer holds on a dataset directory.
//!
//! `DIR/.lock` is locked with an advisory exclusive lock (through `fs4`) for
//! as long as a [`DatasetWriter`](super::DatasetWriter) lives, and holds the
//! writer's process id. A second writer — another `uail collect`, a
//! `--resume` while a collection runs — fails at once with
//! [`Error::InUse`] naming that process. The operating system drops the lock
//! when the process ends, however it ends, so a killed writer never leaves a
//! stale lock behind; the file itself stays and is reused.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

use fs4::FileExt;

use crate::files::refuse_link;
use crate::{Error, Result};

/// File name of the lock inside a dataset directory.
pub const LOCK_FILE: &str = ".lock";

/// A held lock; dropping it releases the lock.
#[derive(Debug)]
pub(crate) struct DirLock {
    file: File,
}

impl DirLock {
    /// Takes the lock on `dir` (which must exist) or fails naming the holder.
    pub(crate) fn acquire(dir: &Path) -> Result<DirLock> {
        let path = dir.join(LOCK_FILE);
        refuse_link(&path)?;
        let io = |source| Error::Io {
            path: path.clone(),
            source,
        };
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match FileExt::try_lock(&file) {
            Ok(()) => {}
            Err(fs4::TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                return Err(Error::InUse {
                    path: dir.to_path_buf(),
                    pid: text.trim().parse().ok(),
                });
            }
            Err(fs4::TryLockError::Error(source)) => return Err(io(source)),
        }
        // Record who holds it (best effort: the lock itself is what counts).
        file.set_len(0).map_err(io)?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        writeln!(file, "{}", std::process::id()).map_err(io)?;
        Ok(DirLock { file })
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        let _ = FileExt::unlock(&self.file);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_names_the_holder() {
        let dir = std::env::temp_dir().join(format!("uail-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let held = DirLock::acquire(&dir).unwrap();
        // flock locks belong to the open file description, so a second open
        // in this process conflicts just as another process would.
        let err = DirLock::acquire(&dir).unwrap_err();
        let pid = std::process::id();
        assert!(
            matches!(err, Error::InUse { pid: Some(p), .. } if p == pid),
            "{err}"
        );
        assert!(err.to_string().contains(&format!("process {pid}")), "{err}");
        drop(held);
        assert!(DirLock::acquire(&dir).is_ok());
        assert!(dir.join(LOCK_FILE).exists());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
