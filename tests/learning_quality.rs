//! Learning quality: the default config must still learn as docs/tuning.md
//! measured it, and `bench --learning` must report the figures of the
//! population run it documents.

mod common;
use common::bin::*;
use gridnav::bench::learning::{return_at, UpdatePoint};
use gridnav::config::Config;
use gridnav::learn::trainer::Trainer;

/// Env steps of the regression run: 16 updates of 1024 envs x 128 steps,
/// stage 1's budget in docs/tuning.md.
const BUDGET: u64 = 2_000_000;

/// The least mean return the default config may reach at [`BUDGET`] on
/// seed 1. The defaults (32-32 networks) reach 577 to 775 at this point on
/// seeds 1..8 (668 on seed 1, median 665; docs/tuning.md, "The regression
/// test"); the same settings with 8-8 networks reach 410 to 494. 500 leaves
/// room for another draw of the seed (77 below the worst of the eight) and
/// fails for 8-8 networks on every seed.
const THRESHOLD: f64 = 500.0;

#[test]
fn the_default_config_reaches_the_studied_return() {
    let cfg = Config::default()
        .with_overrides(
            &[
                "train.num_envs=1024",
                "train.rollout_len=128",
                "train.updates=16",
                "train.seed=1",
            ]
            .map(String::from),
        )
        .unwrap();
    let mut t = Trainer::new(cfg, common::cpu()).unwrap();
    let points: Vec<UpdatePoint> = (0..16)
        .map(|_| UpdatePoint::of(&t.update().unwrap()))
        .collect();
    let r = return_at(&points, BUDGET).expect("episodes ended in the last 10 % of the budget");
    assert!(
        r >= THRESHOLD,
        "the default config reached a mean return of {r:.1} at {BUDGET} env steps on seed 1, under the threshold {THRESHOLD} that docs/tuning.md derives: a change hurt learning"
    );
}

/// The small population both ways take: the smoke preset on 3 seeds of 16
/// envs x 32 steps, to 8192 env steps per seed (16 updates).
const BUDGETS: &str = "0.002,0.004,0.008192";

#[test]
fn bench_learning_reports_the_figures_of_the_documented_train_command() {
    let bench_dir = tmp("learning-bench");
    let b = bench_dir.to_str().unwrap();
    let o = ok(&[
        "--backend",
        "cpu",
        "--json",
        "bench",
        "--learning",
        "--preset",
        "smoke",
        "--seeds",
        "3",
        "--learning-envs",
        "16",
        "--rollout-len",
        "32",
        "--budgets",
        BUDGETS,
        "--out",
        b,
    ]);
    let trained = stdout_json(&o);
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(bench_dir.join("learning.json")).unwrap())
            .unwrap();
    assert_eq!(trained, written);
    assert!(bench_dir.join("learning.png").metadata().unwrap().len() > 1000);

    // The same population as docs/tuning.md trains it, then read back.
    let train_dir = tmp("learning-train");
    let t = train_dir.to_str().unwrap();
    ok(&[
        "--backend",
        "cpu",
        "--quiet",
        "train",
        "--preset",
        "smoke",
        "--updates",
        "16",
        "--set",
        "train.num_envs=48",
        "--set",
        "train.rollout_len=32",
        "--set",
        "run.tensorboard=false",
        "--set",
        "run.checkpoint_every=0",
        "--sweep",
        "train.seed=1,2,3",
        "--out",
        t,
    ]);
    let o = ok(&[
        "--json",
        "bench",
        "--learning",
        "--from",
        t,
        "--budgets",
        BUDGETS,
    ]);
    let read = stdout_json(&o);
    let (a, b) = (&trained["configurations"], &read["configurations"]);
    assert_eq!(a.as_array().unwrap().len(), 1);
    assert_eq!(b.as_array().unwrap().len(), 1);
    let (mut a, mut b) = (a[0].clone(), b[0].clone());
    assert_eq!(a["label"], "smoke");
    let name = train_dir
        .file_name()
        .unwrap()
        .to_string_lossy()
        .into_owned();
    assert_eq!(b["label"], name.as_str());
    a.as_object_mut().unwrap().remove("label");
    b.as_object_mut().unwrap().remove("label");
    assert_eq!(a, b, "bench --learning and the train command disagree");

    // Every budget is reached by every seed and has a value for each.
    let budgets = a["mean_return"].as_array().unwrap();
    assert_eq!(budgets.len(), 3);
    for at in budgets {
        let per_seed = at["per_seed"].as_array().unwrap();
        assert_eq!(per_seed.len(), 3);
        assert!(per_seed.iter().all(|v| v.is_f64()), "{at}");
        let q = &at["spread"];
        assert!(q["q1"].as_f64() <= q["median"].as_f64());
        assert!(q["median"].as_f64() <= q["q3"].as_f64());
    }
    assert_eq!(a["auc"]["env_steps"], 8192);
    assert_eq!(a["seeds"], serde_json::json!([1, 2, 3]));
    let _ = std::fs::remove_dir_all(&bench_dir);
    let _ = std::fs::remove_dir_all(&train_dir);
}

#[test]
fn bench_learning_refuses_bad_input_in_one_line() {
    input_error(
        &["bench", "--learning", "--budgets", "0"],
        "--budgets 0: give millions of env steps",
    );
    input_error(
        &["bench", "--learning", "--seeds", "0"],
        "--seeds, --learning-envs, --rollout-len and every budget must be >= 1",
    );
    input_error(
        &["bench", "--learning", "--set", "population.agents=2"],
        "drop population.* from the config",
    );
    let missing = tmp("learning-missing");
    input_error(
        &["bench", "--learning", "--from", missing.to_str().unwrap()],
        "learning-missing",
    );
}
