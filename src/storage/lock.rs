//! The data folder's exclusive lock: one server per folder. Two servers on one folder
//! would run each other's jobs twice and race on the same files; the second refuses to
//! start with a message naming the folder instead.

use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};

use super::StorageError;

/// The lock file's name in the data folder.
pub const LOCK_FILE: &str = "photonstore.lock";

/// An exclusive advisory lock on a data folder, released when dropped (or when the process
/// dies: the operating system drops it with the file handle, so a crash leaves no stale
/// lock).
#[derive(Debug)]
pub struct DataLock {
    _file: File,
    path: PathBuf,
}

impl DataLock {
    /// Takes the lock of folder `data`, without waiting.
    ///
    /// # Errors
    /// [`StorageError::Locked`] when another process holds it; I/O errors.
    pub fn acquire(data: &Path) -> Result<DataLock, StorageError> {
        let path = data.join(LOCK_FILE);
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(super::error::io_error(&path))?;
        match file.try_lock() {
            Ok(()) => Ok(DataLock { _file: file, path }),
            Err(std::fs::TryLockError::WouldBlock) => Err(StorageError::Locked {
                folder: data.to_path_buf(),
            }),
            Err(std::fs::TryLockError::Error(e)) => Err(super::error::io_error(&path)(e)),
        }
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_on_one_folder_is_refused_until_the_first_is_dropped() {
        let dir = std::env::temp_dir().join(format!("photonstore-lock-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let first = DataLock::acquire(&dir).unwrap();
        let err = DataLock::acquire(&dir).unwrap_err();
        assert!(matches!(err, StorageError::Locked { .. }), "{err}");
        assert!(err.to_string().contains("another photonstore"), "{err}");
        drop(first);
        DataLock::acquire(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
