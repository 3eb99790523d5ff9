//! Per-update metrics with their fixed names (CSV columns, JSON keys).

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Updates done, 1-based.
    pub update: u32,
    /// Env steps so far, all envs together.
    pub env_steps: u64,
    /// Env steps per second of this update's wall time.
    pub sps: f64,
    /// Episodes that ended in this update (shortened first episodes not counted).
    pub episodes: u32,
    /// Mean return of those episodes; the last value again when none ended (null before any).
    pub mean_return: Option<f64>,
    /// Targets reached per episode, as `mean_return`.
    pub targets_per_episode: Option<f64>,
    /// Collisions per episode, as `mean_return`.
    pub collisions_per_episode: Option<f64>,
    /// Policy loss, mean over the update's minibatches.
    pub actor_loss: f64,
    /// Value loss, mean over the update's minibatches.
    pub critic_loss: f64,
    /// Policy entropy, mean over the update's minibatches.
    pub entropy: f64,
    /// Approximate KL of new to old policy ((r - 1) - log r), mean over minibatches.
    pub approx_kl: f64,
    /// Fraction of samples whose ratio left the clip range, mean over minibatches.
    pub clip_frac: f64,
    /// 1 - Var(R - V) / Var(R) over the batch (null when Var(R) = 0).
    pub explained_variance: Option<f64>,
    /// Global gradient norm before clipping, mean over minibatches.
    pub grad_norm: f64,
    /// Learning rate of this update.
    pub lr: f64,
}

impl Metrics {
    /// The metric names in column order.
    pub const NAMES: [&'static str; 15] = [
        "update",
        "env_steps",
        "sps",
        "episodes",
        "mean_return",
        "targets_per_episode",
        "collisions_per_episode",
        "actor_loss",
        "critic_loss",
        "entropy",
        "approx_kl",
        "clip_frac",
        "explained_variance",
        "grad_norm",
        "lr",
    ];

    /// The mean of several agents' metrics of one update (an `Option` field
    /// over the agents that have a value, null when none has); the counters
    /// (env steps, SPS, episodes) are summed.
    pub fn mean<'a>(all: impl Iterator<Item = &'a Metrics> + Clone) -> Metrics {
        let n = all.clone().count().max(1) as f64;
        let mean = |f: fn(&Metrics) -> f64| all.clone().map(f).sum::<f64>() / n;
        let mean_opt = |f: fn(&Metrics) -> Option<f64>| {
            let v: Vec<f64> = all.clone().filter_map(f).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        Metrics {
            update: all.clone().map(|m| m.update).max().unwrap_or(0),
            env_steps: all.clone().map(|m| m.env_steps).sum(),
            sps: all.clone().map(|m| m.sps).sum(),
            episodes: all.clone().map(|m| m.episodes).sum(),
            mean_return: mean_opt(|m| m.mean_return),
            targets_per_episode: mean_opt(|m| m.targets_per_episode),
            collisions_per_episode: mean_opt(|m| m.collisions_per_episode),
            actor_loss: mean(|m| m.actor_loss),
            critic_loss: mean(|m| m.critic_loss),
            entropy: mean(|m| m.entropy),
            approx_kl: mean(|m| m.approx_kl),
            clip_frac: mean(|m| m.clip_frac),
            explained_variance: mean_opt(|m| m.explained_variance),
            grad_norm: mean(|m| m.grad_norm),
            lr: mean(|m| m.lr),
        }
    }

    /// One human-readable line.
    pub fn line(&self) -> String {
        let opt =
            |v: Option<f64>, prec: usize| v.map_or("-".to_string(), |v| format!("{v:.prec$}"));
        format!(
            "update {:>4}  steps {:>11}  sps {:>9.0}  episodes {:>5}  return {:>8}  targets/ep {:>6}  collisions/ep {:>6}  actor {:>7.4}  critic {:>8.4}  entropy {:.3}  kl {:.4}  ev {}",
            self.update,
            self.env_steps,
            self.sps,
            self.episodes,
            opt(self.mean_return, 2),
            opt(self.targets_per_episode, 2),
            opt(self.collisions_per_episode, 1),
            self.actor_loss,
            self.critic_loss,
            self.entropy,
            self.approx_kl,
            opt(self.explained_variance, 3),
        )
    }
}
