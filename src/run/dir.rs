//! A run's directory: `config.toml` (resolved), `metrics.csv` and
//! `metrics.jsonl` (one row per update, appended and flushed as each update
//! ends), TensorBoard's `events.out.tfevents.*` ([`crate::out::tensorboard`]),
//! `curve.png`, `summary.json` and `checkpoints/update-NNNNNN.safetensors`.
//! A population's directory has the same files for the population as a whole
//! (metrics are the mean over its agents) and one such directory per agent in
//! `agents/agent-NNNN`, holding that agent's config, metrics and checkpoints.

use crate::bail;
use crate::config::Config;
use crate::error::{Classify, Error, Result};
use crate::out::metrics::Metrics;
use crate::run::summary::RunSummary;
use std::io::Write;
use std::path::{Path, PathBuf};

pub struct RunDir {
    pub path: PathBuf,
}

impl RunDir {
    /// Makes a new run directory; one that already holds a run is refused.
    pub fn create(path: &Path) -> Result<Self> {
        if path.join("config.toml").exists() {
            bail!(
                Input,
                "{} already holds a run: continue it with --resume {0}, or pick another --out",
                path.display()
            );
        }
        std::fs::create_dir_all(path.join("checkpoints"))
            .or_input_with(|| format!("cannot create the run directory {}", path.display()))?;
        let probe = path.join(".write-test");
        std::fs::write(&probe, b"")
            .or_input_with(|| format!("the run directory {} is not writable", path.display()))?;
        let _ = std::fs::remove_file(probe);
        Ok(RunDir {
            path: path.to_path_buf(),
        })
    }

    /// An existing run directory, for a resume.
    pub fn open(path: &Path) -> Result<Self> {
        if !path.is_dir() {
            bail!(Input, "{} is not a run directory", path.display());
        }
        std::fs::create_dir_all(path.join("checkpoints"))
            .or_input_with(|| format!("{} is not writable", path.display()))?;
        Ok(RunDir {
            path: path.to_path_buf(),
        })
    }

    /// `runs/<name>-<UTC timestamp>`, with a suffix if that exists already.
    pub fn default_path(name: &str) -> PathBuf {
        let stamp = utc_stamp(std::time::SystemTime::now());
        let base = PathBuf::from("runs").join(format!("{name}-{stamp}"));
        let mut path = base.clone();
        let mut i = 2;
        while path.exists() {
            path = PathBuf::from(format!("{}-{i}", base.display()));
            i += 1;
        }
        path
    }

    pub fn write_config(&self, cfg: &Config) -> Result<()> {
        crate::out::atomic::write_bytes(&self.path.join("config.toml"), cfg.to_toml().as_bytes())
    }

    pub fn checkpoint_path(&self, update: u32) -> PathBuf {
        self.path
            .join("checkpoints")
            .join(format!("update-{update:06}.safetensors"))
    }

    /// Checkpoint files with their update index, oldest first.
    pub fn checkpoints(&self) -> Vec<(u32, PathBuf)> {
        let mut found: Vec<(u32, PathBuf)> = std::fs::read_dir(self.path.join("checkpoints"))
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                let update = name
                    .strip_prefix("update-")?
                    .strip_suffix(".safetensors")?
                    .parse()
                    .ok()?;
                Some((update, e.path()))
            })
            .collect();
        found.sort();
        found
    }

    /// The newest checkpoint file.
    pub fn latest_checkpoint(&self) -> Option<PathBuf> {
        self.checkpoints().pop().map(|c| c.1)
    }

    /// The run directory a checkpoint file sits in (`DIR/checkpoints/FILE`).
    pub fn of_checkpoint(file: &Path) -> Option<PathBuf> {
        file.parent()
            .filter(|p| p.file_name().is_some_and(|n| n == "checkpoints"))
            .and_then(Path::parent)
            .map(Path::to_path_buf)
    }

    /// Agent `k`'s own run directory inside a population's
    /// (`agents/agent-NNNN`): a single-agent run directory of its own.
    pub fn agent_path(&self, k: usize) -> PathBuf {
        self.path.join("agents").join(format!("agent-{k:04}"))
    }

    /// Whether this directory holds a population (agent directories).
    pub fn is_population(&self) -> bool {
        self.path.join("agents").is_dir()
    }

    /// The population directory an agent's run directory sits in, with the agent's index.
    pub fn population_of(agent_dir: &Path) -> Option<(PathBuf, usize)> {
        let k = agent_dir
            .file_name()?
            .to_str()?
            .strip_prefix("agent-")?
            .parse()
            .ok()?;
        let agents = agent_dir.parent()?;
        (agents.file_name()? == "agents" && agents.parent()?.join("config.toml").exists())
            .then(|| (agents.parent().map(Path::to_path_buf), k))
            .and_then(|(p, k)| p.map(|p| (p, k)))
    }

    /// `summary.json`, when there is a readable one of this schema.
    pub fn read_summary(&self) -> Option<RunSummary> {
        RunSummary::read(&self.path.join("summary.json")).ok()
    }

    /// Removes the checkpoints of updates after `update`.
    pub fn remove_checkpoints_after(&self, update: u32) {
        for (u, path) in self.checkpoints() {
            if u > update {
                let _ = std::fs::remove_file(path);
            }
        }
    }

    /// Copies another run's metrics files here (a resume into a new directory;
    /// `metrics_log` then drops the rows past the checkpoint).
    pub fn copy_metrics_from(&self, src: &Path) -> Result<()> {
        for name in ["metrics.csv", "metrics.jsonl", "summary.json"] {
            let from = src.join(name);
            if from.exists() {
                std::fs::copy(&from, self.path.join(name)).or_checkpoint_with(|| {
                    format!(
                        "cannot copy {} into {}",
                        from.display(),
                        self.path.display()
                    )
                })?;
            }
        }
        Ok(())
    }

    /// Removes all but the newest `keep` checkpoints.
    pub fn prune_checkpoints(&self, keep: u32) {
        let all = self.checkpoints();
        let n = all.len().saturating_sub(keep as usize);
        for (_, path) in &all[..n] {
            let _ = std::fs::remove_file(path);
        }
    }

    /// Opens the metrics files for appending, after dropping any row past
    /// `keep_through` (rows a crashed run wrote after its last checkpoint).
    pub fn metrics_log(&self, keep_through: u32) -> Result<MetricsLog> {
        let csv = self.path.join("metrics.csv");
        let jsonl = self.path.join("metrics.jsonl");
        let header = Metrics::NAMES.join(",");
        for (path, is_csv) in [(&csv, true), (&jsonl, false)] {
            let old = std::fs::read_to_string(path).unwrap_or_default();
            let mut kept = String::new();
            if is_csv {
                kept.push_str(&header);
                kept.push('\n');
            }
            for line in old.lines().skip(is_csv as usize) {
                let update = if is_csv {
                    line.split(',').next().and_then(|u| u.parse::<u32>().ok())
                } else {
                    serde_json::from_str::<serde_json::Value>(line)
                        .ok()
                        .and_then(|v| v["update"].as_u64())
                        .map(|u| u as u32)
                };
                if update.is_some_and(|u| u <= keep_through) {
                    kept.push_str(line);
                    kept.push('\n');
                }
            }
            crate::out::atomic::write_bytes(path, kept.as_bytes())?;
        }
        let open = |p: &Path| {
            std::fs::OpenOptions::new()
                .append(true)
                .open(p)
                .or_failed_with(|| format!("cannot append to {}", p.display()))
        };
        Ok(MetricsLog {
            csv: open(&csv)?,
            jsonl: open(&jsonl)?,
            dir: self.path.clone(),
        })
    }

    /// The rows of `metrics.jsonl`.
    pub fn read_metrics(&self) -> Result<Vec<serde_json::Value>> {
        let path = self.path.join("metrics.jsonl");
        let text = std::fs::read_to_string(&path)
            .or_checkpoint_with(|| format!("cannot read {}", path.display()))?;
        text.lines()
            .map(|l| {
                serde_json::from_str(l)
                    .or_checkpoint_with(|| format!("{} has a bad line", path.display()))
            })
            .collect()
    }

    pub fn write_summary(&self, summary: &RunSummary) -> Result<()> {
        summary.write(&self.path.join("summary.json"))
    }
}

/// Appends one row per update to both metrics files.
pub struct MetricsLog {
    csv: std::fs::File,
    jsonl: std::fs::File,
    dir: PathBuf,
}

impl MetricsLog {
    pub fn append(&mut self, m: &Metrics) -> Result<()> {
        let json = serde_json::to_value(m).map_err(Error::failed)?;
        let row: Vec<String> = Metrics::NAMES
            .iter()
            .map(|k| match &json[*k] {
                serde_json::Value::Null => String::new(),
                v => v.to_string(),
            })
            .collect();
        writeln!(self.csv, "{}", row.join(","))
            .and_then(|_| writeln!(self.jsonl, "{json}"))
            .or_failed_with(|| format!("cannot write the metrics in {}", self.dir.display()))
    }
}

/// `YYYYMMDD-HHMMSS` in UTC.
pub fn utc_stamp(t: std::time::SystemTime) -> String {
    let secs = t
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86400) as i64, secs % 86400);
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + (m <= 2) as i64;
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamps_match_known_dates() {
        let at = |s: u64| utc_stamp(std::time::UNIX_EPOCH + std::time::Duration::from_secs(s));
        assert_eq!(at(0), "19700101-000000");
        assert_eq!(at(951_782_400), "20000229-000000");
        assert_eq!(at(1_797_211_845), "20261214-013045");
    }
}
