//! TensorBoard event files (`run.tensorboard`): one scalar per metric per
//! update, in the run directory itself, so `tensorboard --logdir runs` shows
//! each run (and each agent of a population, in `agents/agent-NNNN`) as a run
//! of its own.
//!
//! The format is TensorFlow's: a file of TFRecords (u64 LE length, masked
//! CRC32C of the length, the bytes, masked CRC32C of the bytes), each an
//! `Event` protobuf. The first event holds `file_version = "brain.Event:2"`;
//! then one event per update with `wall_time`, `step` = the metrics'
//! `env_steps` (as CleanRL's `global_step`) and a `Summary` of one
//! `simple_value` per metric, tagged `charts/NAME` or `losses/NAME` with the
//! names of `metrics.jsonl`; metrics that are null are left out.
//!
//! The few protobuf fields are written by hand: the crates that do this pull
//! in protobuf code generation and image codecs; the checksums are the
//! `crc32c` crate's. The test `tests/tensorboard.rs`
//! reads the files back with TensorBoard's own reader.
//!
//! A resume opens a new file (TensorBoard merges the files of a directory in
//! name order) after rewriting the earlier files without the events of updates
//! past the checkpoint, as the metrics files drop their rows. Without that the
//! old run's later points and the resumed run's would both be shown at the
//! same steps: TensorBoard only drops such points on a `SessionLog.START`
//! event, and not in every loader.
//!
//! Errors: an earlier file of the run directory that cannot be read is an
//! [`Error::Checkpoint`] (the run to resume is unreadable); creating,
//! writing, rewriting or copying files is an [`Error::Failed`].

use crate::error::{Classify, Context, Error, Result};
use crate::out::atomic;
use crate::out::metrics::Metrics;
use std::io::Write;
use std::path::{Path, PathBuf};

const FILE_VERSION: &str = "brain.Event:2";

/// The tag of each metric (`Metrics::NAMES`), grouped as CleanRL's are.
pub fn tag(name: &str) -> String {
    let group = match name {
        "actor_loss" | "critic_loss" | "entropy" | "approx_kl" | "clip_frac"
        | "explained_variance" | "grad_norm" => "losses",
        _ => "charts",
    };
    format!("{group}/{name}")
}

/// Appends one event per update to a new events file in a run directory.
pub struct TensorBoardLog {
    file: std::fs::File,
    path: PathBuf,
}

impl TensorBoardLog {
    /// Drops the events of updates after `keep_through` from the directory's
    /// earlier event files, then starts a new one.
    pub fn open(dir: &Path, keep_through: u32) -> Result<Self> {
        for old in event_files(dir)? {
            truncate_after(&old, keep_through)?;
        }
        let path = new_file_path(dir)?;
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .or_failed(format_args!("cannot create {}", path.display()))?;
        let mut first = Vec::new();
        field_double(&mut first, 1, now());
        field_bytes(&mut first, 3, FILE_VERSION.as_bytes());
        file.write_all(&record(&first))
            .or_failed(format_args!("cannot write {}", path.display()))?;
        Ok(TensorBoardLog { file, path })
    }

    /// The events file this log writes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// One event with every metric of the update that has a value. A single
    /// unbuffered write, so a crash keeps every update logged before it.
    pub fn append(&mut self, m: &Metrics) -> Result<()> {
        let json = serde_json::to_value(m).map_err(Error::failed)?;
        let mut summary = Vec::new();
        for name in Metrics::NAMES {
            if let Some(v) = json[name].as_f64() {
                let mut value = Vec::new();
                field_bytes(&mut value, 1, tag(name).as_bytes());
                value.push(2 << 3 | 5); // simple_value: float, fixed32
                value.extend_from_slice(&(v as f32).to_le_bytes());
                field_bytes(&mut summary, 1, &value);
            }
        }
        let mut event = Vec::new();
        field_double(&mut event, 1, now());
        event.push(2 << 3); // step: int64, varint
        varint(&mut event, m.env_steps);
        field_bytes(&mut event, 5, &summary);
        self.file
            .write_all(&record(&event))
            .and_then(|_| self.file.flush())
            .or_failed(format_args!("cannot write {}", self.path.display()))
    }
}

/// Copies a run's event files into another run directory (a resume with
/// `--out NEW` starts with the metrics so far).
pub fn copy_events(from: &Path, to: &Path) -> Result<()> {
    for src in event_files(from)? {
        let dst = to.join(src.file_name().expect("a file in a directory"));
        std::fs::copy(&src, &dst).or_failed(format_args!(
            "cannot copy {} to {}",
            src.display(),
            dst.display()
        ))?;
    }
    Ok(())
}

/// The event files of a directory, in the order TensorBoard reads them (by name).
pub fn event_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).or_checkpoint(format_args!("cannot read {}", dir.display())),
    };
    let mut files: Vec<PathBuf> = entries
        .flatten()
        .filter(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.starts_with("events.out.tfevents.") && e.path().is_file()
        })
        .map(|e| e.path())
        .collect();
    files.sort();
    Ok(files)
}

/// `events.out.tfevents.SECONDS.HOST.gridnav`, TensorFlow's pattern. A file
/// of the same second gets `.2`, `.3`, ... so that the name order stays the
/// order in which the sessions wrote.
fn new_file_path(dir: &Path) -> Result<PathBuf> {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let base = format!("events.out.tfevents.{secs:010}.{}.gridnav", hostname());
    let mut path = dir.join(&base);
    for i in 2..1000 {
        if !path.exists() {
            return Ok(path);
        }
        path = dir.join(format!("{base}.{i:03}"));
    }
    crate::bail!(
        Failed,
        "{} has too many event files of this second",
        dir.display()
    )
}

/// The host name in file-name-safe characters.
fn hostname() -> String {
    let raw = ["/proc/sys/kernel/hostname", "/etc/hostname"]
        .iter()
        .find_map(|p| std::fs::read_to_string(p).ok())
        .or_else(|| std::env::var("COMPUTERNAME").ok())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_default();
    let name: String = raw
        .trim()
        .chars()
        .map(|c| match c {
            'a'..='z' | 'A'..='Z' | '0'..='9' | '-' | '_' | '.' => c,
            _ => '_',
        })
        .collect();
    if name.is_empty() {
        "localhost".into()
    } else {
        name
    }
}

fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Rewrites an events file without the events of updates after
/// `keep_through` (an update's event is known by its `charts/update` value).
/// A record cut short by a crash ends the file there.
fn truncate_after(path: &Path, keep_through: u32) -> Result<()> {
    let bytes =
        std::fs::read(path).or_checkpoint(format_args!("cannot read {}", path.display()))?;
    let mut kept = Vec::with_capacity(bytes.len());
    let mut changed = false;
    let mut rest = &bytes[..];
    while !rest.is_empty() {
        let Some((data, len)) = read_record(rest) else {
            changed = true;
            break;
        };
        if update_of(data).is_some_and(|u| u > keep_through as f32) {
            changed = true;
        } else {
            kept.extend_from_slice(&rest[..len]);
        }
        rest = &rest[len..];
    }
    if !changed {
        return Ok(());
    }
    // The temp file's name has no "tfevents" in it (atomic's never holds the
    // target's name), so a TensorBoard watching the directory does not load
    // it as a run's file.
    atomic::replace(path, |w| w.write_all(&kept).map_err(Error::failed))
        .with_context(|| format!("cannot rewrite {}", path.display()))
}

/// One TFRecord: its data and its whole length, or `None` when the bytes do
/// not hold a whole record with good checksums.
fn read_record(bytes: &[u8]) -> Option<(&[u8], usize)> {
    let header = bytes.get(..8)?;
    let len = u64::from_le_bytes(header.try_into().ok()?);
    let len = usize::try_from(len).ok()?;
    let crc = |b: &[u8]| Some(u32::from_le_bytes(b.try_into().ok()?));
    if crc(bytes.get(8..12)?)? != masked_crc32c(header) {
        return None;
    }
    let end = 12usize.checked_add(len)?;
    let data = bytes.get(12..end)?;
    if crc(bytes.get(end..end.checked_add(4)?)?)? != masked_crc32c(data) {
        return None;
    }
    Some((data, end + 4))
}

/// The `charts/update` value of an event's summary, if it has one.
fn update_of(event: &[u8]) -> Option<f32> {
    let summary = fields(event).find(|f| f.0 == 5)?.1?;
    let want = tag("update");
    fields(summary)
        .filter(|f| f.0 == 1)
        .filter_map(|f| f.1)
        .find_map(|value| {
            let mut has_tag = false;
            let mut simple = None;
            let mut r = value;
            while let Some((number, wire)) = read_varint(&mut r).map(|k| (k >> 3, k & 7)) {
                match (number, wire) {
                    (1, 2) => has_tag = read_len(&mut r)? == want.as_bytes(),
                    (2, 5) => {
                        simple = Some(f32::from_le_bytes(r.get(..4)?.try_into().ok()?));
                        r = &r[4..];
                    }
                    _ => skip(&mut r, wire)?,
                }
            }
            has_tag.then_some(simple).flatten()
        })
}

/// The fields of a message: number and, for length-delimited ones, the bytes.
/// Stops at the first malformed field.
fn fields(mut msg: &[u8]) -> impl Iterator<Item = (u64, Option<&[u8]>)> {
    std::iter::from_fn(move || {
        let key = read_varint(&mut msg)?;
        let (number, wire) = (key >> 3, key & 7);
        if wire == 2 {
            return Some((number, Some(read_len(&mut msg)?)));
        }
        skip(&mut msg, wire)?;
        Some((number, None))
    })
}

fn read_varint(r: &mut &[u8]) -> Option<u64> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let (&b, rest) = r.split_first()?;
        *r = rest;
        v |= u64::from(b & 0x7f) << shift;
        if b & 0x80 == 0 {
            return Some(v);
        }
    }
    None
}

fn read_len<'a>(r: &mut &'a [u8]) -> Option<&'a [u8]> {
    let len = usize::try_from(read_varint(r)?).ok()?;
    let bytes = r.get(..len)?;
    *r = &r[len..];
    Some(bytes)
}

fn skip(r: &mut &[u8], wire: u64) -> Option<()> {
    let n = match wire {
        0 => return read_varint(r).map(drop),
        1 => 8,
        2 => return read_len(r).map(drop),
        5 => 4,
        _ => return None,
    };
    *r = r.get(n..)?;
    Some(())
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push(v as u8 | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn field_bytes(out: &mut Vec<u8>, number: u64, bytes: &[u8]) {
    varint(out, number << 3 | 2);
    varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

fn field_double(out: &mut Vec<u8>, number: u64, v: f64) {
    varint(out, number << 3 | 1);
    out.extend_from_slice(&v.to_le_bytes());
}

/// A TFRecord around `data`.
fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

/// TFRecord's checksum: CRC32C (Castagnoli), rotated and offset so that a
/// CRC of bytes holding CRCs stays well mixed.
fn masked_crc32c(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_standard_check_values() {
        // The CRC catalogue's check value, and RFC 3720's 32 zero bytes.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(crc32c::crc32c(&[0u8; 32]), 0x8a91_36aa);
        assert_eq!(crc32c::crc32c(&[0xffu8; 32]), 0x62a8_ab43);
    }

    #[test]
    fn masked_crcs_match_tensorboards_reader() {
        // Values from TensorBoard's Python `masked_crc32c`.
        assert_eq!(masked_crc32c(b"123456789"), 0xc78a_b0e5);
        assert_eq!(masked_crc32c(&24u64.to_le_bytes()), 0x224b_7fa3);
    }

    fn metrics(update: u32) -> Metrics {
        Metrics {
            update,
            env_steps: 1000 * update as u64,
            mean_return: (update > 1).then_some(update as f64 * 1.5),
            ..Metrics::default()
        }
    }

    fn updates_in(path: &Path) -> Vec<f32> {
        let bytes = std::fs::read(path).unwrap();
        let mut rest = &bytes[..];
        let mut out = Vec::new();
        while let Some((data, len)) = read_record(rest) {
            out.extend(update_of(data));
            rest = &rest[len..];
        }
        assert!(
            rest.is_empty(),
            "{} ends in a broken record",
            path.display()
        );
        out
    }

    #[test]
    fn a_resume_drops_later_updates_and_a_torn_record_then_starts_a_new_file() {
        let dir = std::env::temp_dir().join(format!("gridnav-tb-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut log = TensorBoardLog::open(&dir, 0).unwrap();
        for u in 1..=5 {
            log.append(&metrics(u)).unwrap();
        }
        let first = log.path().to_path_buf();
        drop(log);
        assert_eq!(updates_in(&first), [1.0, 2.0, 3.0, 4.0, 5.0]);
        // A crash in the middle of a write.
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&first)
            .unwrap();
        f.write_all(&record(b"cut short")[..7]).unwrap();
        drop(f);

        let mut log = TensorBoardLog::open(&dir, 3).unwrap();
        log.append(&metrics(4)).unwrap();
        assert_ne!(log.path(), first);
        assert_eq!(updates_in(&first), [1.0, 2.0, 3.0]);
        assert_eq!(updates_in(log.path()), [4.0]);
        assert_eq!(
            event_files(&dir).unwrap(),
            [first.clone(), log.path().to_path_buf()],
            "the resumed session's file sorts after the first"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn null_metrics_are_left_out_and_tags_are_grouped() {
        assert_eq!(tag("mean_return"), "charts/mean_return");
        assert_eq!(tag("actor_loss"), "losses/actor_loss");
        let dir = std::env::temp_dir().join(format!("gridnav-tb-null-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut log = TensorBoardLog::open(&dir, 0).unwrap();
        log.append(&metrics(1)).unwrap();
        let bytes = std::fs::read(log.path()).unwrap();
        let (_, first_len) = read_record(&bytes).unwrap();
        let (event, _) = read_record(&bytes[first_len..]).unwrap();
        let summary = fields(event).find(|f| f.0 == 5).unwrap().1.unwrap();
        let values = fields(summary).filter(|f| f.0 == 1).count();
        // 15 metrics less mean_return, targets, collisions and explained variance.
        assert_eq!(values, Metrics::NAMES.len() - 4);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
