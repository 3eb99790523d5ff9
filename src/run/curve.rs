//! `curve.png` of a run directory, from its `metrics.jsonl`.

use crate::config::{value_name, Config, Dynamics};
use crate::out::plot::{curve_png, CurvePoint, Series};
use crate::run::dir::RunDir;

/// The curve points of a run directory's `metrics.jsonl`.
pub fn curve_points(dir: &RunDir) -> crate::Result<Vec<CurvePoint>> {
    let mut episodes = 0.0;
    let mut points = Vec::new();
    for row in dir.read_metrics()? {
        episodes += row["episodes"].as_f64().unwrap_or(0.0);
        if let (Some(r), Some(s)) = (row["mean_return"].as_f64(), row["env_steps"].as_f64()) {
            points.push(CurvePoint {
                episodes,
                env_steps: s,
                mean_return: r,
            });
        }
    }
    Ok(points)
}

/// `curve.png` from every row of `metrics.jsonl`.
pub fn write_curve(dir: &RunDir, cfg: &Config) -> crate::Result<()> {
    let series = [Series {
        label: "mean episode return".into(),
        points: curve_points(dir)?,
    }];
    curve_png(&dir.path.join("curve.png"), &curve_title(cfg), &series)
}

/// A curve's title: loss, dynamics, envs, map and seed.
pub fn curve_title(cfg: &Config) -> String {
    let e = &cfg.env;
    let dynamics = match cfg.env.dynamics {
        Dynamics::Grid => String::new(),
        d => format!("{}, ", value_name(&d)),
    };
    format!(
        "{}, {dynamics}{} env{}, {}x{} {} map (density {}), seed {}",
        value_name(&cfg.train.algo),
        cfg.train.num_envs,
        if cfg.train.num_envs == 1 { "" } else { "s" },
        e.width,
        e.height,
        value_name(&e.map),
        e.density,
        cfg.train.seed
    )
}
