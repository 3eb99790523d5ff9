//! Writing a file so that readers only ever see the old or the new whole file:
//! write a temp file beside it, flush it to disk, rename it over the target.
//! A failed write (disk full, say) removes the temp file and leaves the old
//! file as it was. Every file gridnav replaces goes through here: run files,
//! checkpoints, plots, renders, rewritten TensorBoard event files.
//!
//! The temp file's name is hidden and never holds the target's name
//! (`.gridnav-PID-N.tmp`), so a tool that picks files by name (TensorBoard
//! loads whatever has "tfevents" in it) never loads a half-written one.
//! Errors are [`Error::Failed`]: writing is part of a run going.

use crate::error::{Context, Error, Result};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Writes `path` through `write`, atomically; an error reads
/// "cannot write PATH: cause".
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    replace(path, |w| write(w).map_err(Error::failed))
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Writes `bytes` to `path`, atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomically(path, |w| w.write_all(bytes))
}

/// Writes `path` through `write`, atomically, with no context on the error:
/// for writers that encode (a PNG, a GIF) and fail in their own classes, and
/// for callers that name the write their own way.
pub fn replace(path: &Path, write: impl FnOnce(&mut dyn Write) -> Result<()>) -> Result<()> {
    let tmp = temp_path(path);
    let result = (|| -> Result<()> {
        let file = File::create(&tmp).map_err(Error::failed)?;
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        let file = w.into_inner().map_err(|e| Error::failed(e.into_error()))?;
        file.sync_all().map_err(Error::failed)?;
        std::fs::rename(&tmp, path).map_err(Error::failed)
    })();
    if result.is_err() {
        // Best effort: the temp file may not even exist.
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// `.gridnav-PID-N.tmp` beside `path`, N counting this process's writes so
/// that two threads writing the same file do not share a temp file.
fn temp_path(path: &Path) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = format!(".gridnav-{}-{n}.tmp", std::process::id());
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir.join(name),
        _ => PathBuf::from(name),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_keeps_the_old_file_and_leaves_no_temp_file() {
        let dir = std::env::temp_dir().join(format!("gridnav-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ckpt.bin");
        write_bytes(&path, b"old contents").unwrap();
        let err = write_atomically(&path, |w| {
            w.write_all(b"half of the new")?;
            Err(std::io::Error::new(
                std::io::ErrorKind::StorageFull,
                "No space left on device",
            ))
        })
        .unwrap_err();
        assert!(matches!(err, Error::Failed(_)), "{err:?}");
        assert_eq!(
            err.to_string(),
            format!("cannot write {}: No space left on device", path.display())
        );
        assert_eq!(std::fs::read(&path).unwrap(), b"old contents");
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(left.len(), 1, "temp file left behind");
        write_bytes(&path, b"new").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn temp_files_are_hidden_and_do_not_hold_the_targets_name() {
        let target = Path::new("/runs/a/events.out.tfevents.1.host.gridnav");
        let (a, b) = (temp_path(target), temp_path(target));
        assert_ne!(a, b);
        assert_eq!(a.parent(), target.parent());
        let name = a.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            name.starts_with(".gridnav-") && name.ends_with(".tmp"),
            "{name}"
        );
        assert!(!name.contains("tfevents"), "{name}");
        assert_eq!(temp_path(Path::new("x.png")).parent(), Some(Path::new("")));
    }
}
