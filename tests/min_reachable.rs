//! `env.min_reachable`: random maps that shut the start into a small region are
//! redrawn, connected generators never are, 0 draws the maps of the generator
//! before the setting, map files are checked at load, every reset fits
//! llvmpipe's loop budget, and the GPU kernels stay bit-exact with the twins.

mod common;
use common::bin::*;
use common::*;
use gridnav::config::{Checked, Config};
use gridnav::engine::kernels::{self, Envs};
use gridnav::engine::layout::EnvParams;
use gridnav::engine::recording::Engine;
use gridnav::engine::shaders::{ShaderDims, LOOP_LIMIT};

const MAP_FILE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/two-maps.txt");

fn config(map: &str, w: u32, h: u32, sets: &[&str]) -> Checked {
    let mut all = vec![
        format!("env.map=\"{map}\""),
        format!("env.map_file=\"{MAP_FILE}\""),
        format!("env.width={w}"),
        format!("env.height={h}"),
        "train.num_envs=1".into(),
        "train.minibatches=1".into(),
    ];
    all.extend(sets.iter().map(|s| s.to_string()));
    Config::default().with_overrides(&all).unwrap()
}

/// The uniform for `n` envs, with the map file's maps counted when there are any.
fn params(cfg: &Checked, n: u32, bank: &[u32]) -> EnvParams {
    let mut p = cfg.env_params(n, n);
    p.file_maps = bank.len() as u32 / cfg.shader_dims().map_words();
    p
}

fn reset(cfg: &Checked, n: u32) -> (ShaderDims, Envs) {
    let d = cfg.shader_dims();
    let bank = gridnav::env::map_file::load(cfg).unwrap();
    let p = params(cfg, n, &bank);
    let envs = kernels::env_reset(&mut *cpu(), &d, &p, &[cfg.agent_params()], &bank).unwrap();
    (d, envs)
}

/// Env e's free cells, then its reachable ones.
fn masks<'a>(d: &ShaderDims, envs: &'a Envs, e: usize) -> (&'a [u32], &'a [u32]) {
    let mw = d.map_words() as usize;
    let map = &envs.maps[e * 2 * mw..(e + 1) * 2 * mw];
    map.split_at(mw)
}

/// (cells reachable from (0,0), free cells) by breadth-first search, apart from the kernel's sweeps.
fn region(d: &ShaderDims, free: &[u32]) -> (u32, u32) {
    let (w, h, rw) = (d.map_w as i32, d.map_h as i32, d.row_words() as usize);
    let is_free = |x: i32, y: i32| {
        x >= 0
            && y >= 0
            && x < w
            && y < h
            && free[y as usize * rw + x as usize / 32] >> (x % 32) & 1 == 1
    };
    let mut seen = vec![false; (w * h) as usize];
    let mut queue = std::collections::VecDeque::from([(0, 0)]);
    seen[0] = true;
    let mut reach = 0;
    while let Some((x, y)) = queue.pop_front() {
        reach += 1;
        for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let (nx, ny) = (x + dx, y + dy);
            if is_free(nx, ny) && !seen[(ny * w + nx) as usize] {
                seen[(ny * w + nx) as usize] = true;
                queue.push_back((nx, ny));
            }
        }
    }
    (reach, free.iter().map(|w| w.count_ones()).sum())
}

/// Asserts equal slices, naming the first difference instead of printing them whole.
fn same<T: PartialEq + std::fmt::Debug>(what: &str, gpu: &[T], cpu: &[T]) {
    assert_eq!(gpu.len(), cpu.len(), "{what}: lengths");
    if let Some(i) = (0..gpu.len()).find(|&i| gpu[i] != cpu[i]) {
        let n = (0..gpu.len()).filter(|&i| gpu[i] != cpu[i]).count();
        panic!(
            "{what}: {n} differ, first at {i}: GPU {:?}, CPU {:?}",
            gpu[i], cpu[i]
        );
    }
}

/// GPU against CPU: env states, maps, and for steps observations, transitions and episode statistics.
fn same_envs(what: &str, g: &Envs, c: &Envs) {
    same(&format!("{what}: states"), &g.states, &c.states);
    same(&format!("{what}: maps"), &g.maps, &c.maps);
}

fn same_steps(what: &str, g: &kernels::Rollout, c: &kernels::Rollout) {
    let steps = |r: &kernels::Rollout| r.ep_stats.iter().map(|s| s.steps).collect::<Vec<_>>();
    same(
        &format!("{what}: steps run (llvmpipe cuts a shader short past its loop budget)"),
        &steps(g),
        &steps(c),
    );
    same_envs(what, &g.envs, &c.envs);
    same(&format!("{what}: observations"), &g.obs, &c.obs);
    let actions = |r: &kernels::Rollout| {
        r.transitions
            .iter()
            .map(|t| (t.action, t.reward.to_bits(), t.flags))
            .collect::<Vec<_>>()
    };
    same(
        &format!("{what}: actions, rewards, flags"),
        &actions(g),
        &actions(c),
    );
    same(
        &format!("{what}: episode statistics"),
        &g.ep_stats,
        &c.ep_stats,
    );
}

fn fnv(h: &mut u64, words: &[u32]) {
    for b in words.iter().flat_map(|w| w.to_le_bytes()) {
        *h ^= b as u64;
        *h = h.wrapping_mul(0x100_0000_01b3);
    }
}

#[test]
fn min_reachable_zero_draws_the_maps_of_the_generator_before_it() {
    // FNV-1a hashes of the CPU twin's env_reset (maps and states), then of 40
    // steps of random actions with 3-step episodes (maps, states and
    // transitions), computed with the generator as it was before
    // env.min_reachable existed (commit 7577847).
    let cases = [
        (
            "random",
            16,
            16,
            0.1,
            64,
            "grid",
            0x9a80baa8bed61453,
            0x030a2d49388c1418,
        ),
        (
            "random",
            7,
            7,
            0.35,
            63,
            "grid",
            0xee4903834777c6e9,
            0x6c85c79e102eeabf,
        ),
        (
            "random",
            64,
            64,
            0.35,
            9,
            "grid",
            0xdc73cedf723ca702,
            0x500c777e23aaafac,
        ),
        (
            "random",
            33,
            5,
            0.9,
            31,
            "grid",
            0x33b56220bc497681,
            0xf0490b88f0212889,
        ),
        (
            "random",
            16,
            16,
            0.3,
            33,
            "turtlebot",
            0x1827b7d5bfc03a63,
            0xa57068d38509522c,
        ),
        (
            "rooms",
            9,
            13,
            0.1,
            33,
            "grid",
            0x578e4c8f585aa706,
            0x7c50c37cbb611514,
        ),
        (
            "maze",
            9,
            13,
            0.1,
            33,
            "grid",
            0xd1025b89d2df1bb6,
            0x85151068f515d06c,
        ),
        (
            "open",
            7,
            7,
            0.1,
            7,
            "grid",
            0x6f3dbd2502f98e74,
            0x4f36aefa5ca6214e,
        ),
        (
            "file",
            8,
            8,
            0.1,
            21,
            "grid",
            0x295f5eed82ac6422,
            0x23da5ff65c2e01a3,
        ),
    ];
    for (map, w, h, density, n, dynamics, reset_hash, steps_hash) in cases {
        let density = format!("env.density={density}");
        let dynamics = format!("env.dynamics=\"{dynamics}\"");
        let cfg = config(
            map,
            w,
            h,
            &[
                &density,
                &dynamics,
                "env.max_steps=3",
                "env.rays=2",
                "train.rollout_len=40",
                "env.min_reachable=0",
            ],
        );
        let d = cfg.shader_dims();
        let bank = gridnav::env::map_file::load(&cfg).unwrap();
        let p = params(&cfg, n, &bank);
        let mut c = cpu();
        let start = kernels::env_reset(&mut *c, &d, &p, &[cfg.agent_params()], &bank).unwrap();
        let mut rng = TestRng::new(11);
        let actions: Vec<u32> = (0..40 * n).map(|_| rng.below(d.n_actions)).collect();
        let out =
            kernels::env_step(&mut *c, &d, &p, &[cfg.agent_params()], &start, &actions).unwrap();
        let (mut h1, mut h2) = (0xcbf2_9ce4_8422_2325u64, 0xcbf2_9ce4_8422_2325u64);
        fnv(&mut h1, &start.maps);
        fnv(&mut h1, bytemuck::cast_slice(&start.states));
        fnv(&mut h2, &out.envs.maps);
        fnv(&mut h2, bytemuck::cast_slice(&out.envs.states));
        fnv(&mut h2, bytemuck::cast_slice(&out.transitions));
        assert_eq!(
            (h1, h2),
            (reset_hash, steps_hash),
            "{map} {w}x{h} {dynamics}"
        );
    }
}

#[test]
fn random_maps_keep_a_start_region_of_min_reachable() {
    // At density 0.35 about half the square maps shut the start into a region
    // under half the free cells, so redraws are many; the fallback to the open
    // map (8 failures in a row) is rare. A map 5 cells high is cut across far
    // more often: at 0.35, 81% of 33x5 maps are redrawn and 24% end open.
    for (w, h, density) in [(16, 16, 0.35), (7, 7, 0.35), (33, 5, 0.2)] {
        let n = 1500;
        for min in [0.5f32, 0.8] {
            let (mut redrawn, mut open, mut below_before) = (0, 0, 0);
            for seed in 1..=3 {
                let set = |m: f32| {
                    config(
                        "random",
                        w,
                        h,
                        &[
                            &format!("env.density={density}"),
                            &format!("env.min_reachable={m}"),
                            &format!("train.seed={seed}"),
                        ],
                    )
                };
                let units = set(min).env.min_reach_units();
                let kept = |(r, f): (u32, u32)| r * 65536 >= units * f;
                let (d, envs) = reset(&set(min), n);
                let (_, before) = reset(&set(0.0), n);
                for e in 0..n as usize {
                    let (free, reach) = masks(&d, &envs, e);
                    let (r, f) = region(&d, free);
                    assert!(
                        kept((r, f)) && r as f64 >= min as f64 * f as f64,
                        "{w}x{h} seed {seed} env {e}: start region {r} of {f} free cells"
                    );
                    assert_eq!(reach.iter().map(|w| w.count_ones()).sum::<u32>(), r);
                    let s = envs.states[e];
                    let (tx, ty) = (s.tx as usize, s.ty as usize);
                    let rw = d.row_words() as usize;
                    assert!(reach[ty * rw + tx / 32] >> (tx % 32) & 1 == 1 && (tx, ty) != (0, 0));
                    let old = masks(&d, &before, e).0;
                    redrawn += (free != old) as u32;
                    open += (f == w * h) as u32;
                    below_before += !kept(region(&d, old)) as u32;
                }
            }
            let maps = 3 * n;
            eprintln!("{w}x{h} min {min}: {redrawn} of {maps} maps redrawn, {open} open");
            // The same maps are redrawn that fall short without the setting.
            assert_eq!(redrawn, below_before, "{w}x{h} min {min}");
            assert!(
                redrawn > maps / 10,
                "{w}x{h} min {min}: {redrawn} of {maps} redrawn"
            );
            assert!(
                open < maps / 20,
                "{w}x{h} min {min}: {open} of {maps} fell back to the open map"
            );
        }
    }
}

#[test]
fn connected_generators_never_redraw() {
    // The strictest setting keeps every map of open, rooms, maze and the map
    // file (both of its maps are connected): episode after episode, the maps,
    // targets and trajectories equal those drawn with min_reachable = 0.
    // Random maps, as a check that the comparison can fail, do change.
    let run = |map: &str, w: u32, h: u32, min: &str| {
        let cfg = config(map, w, h, &["env.max_steps=3", "train.rollout_len=30", min]);
        let d = cfg.shader_dims();
        let bank = gridnav::env::map_file::load(&cfg).unwrap();
        let n = if w * h > 1000 { 9 } else { 41 };
        let p = params(&cfg, n, &bank);
        let mut c = cpu();
        let start = kernels::env_reset(&mut *c, &d, &p, &[cfg.agent_params()], &bank).unwrap();
        let mut rng = TestRng::new(5);
        let actions: Vec<u32> = (0..30 * n).map(|_| rng.below(d.n_actions)).collect();
        let out =
            kernels::env_step(&mut *c, &d, &p, &[cfg.agent_params()], &start, &actions).unwrap();
        (start, out)
    };
    for map in ["open", "rooms", "maze", "file", "random"] {
        let sizes: &[(u32, u32)] = if map == "file" {
            &[(8, 8)]
        } else {
            &[(7, 7), (16, 16), (9, 13), (64, 64)]
        };
        for &(w, h) in sizes {
            let strict = run(map, w, h, "env.min_reachable=1");
            let before = run(map, w, h, "env.min_reachable=0");
            if map == "random" {
                assert_ne!(strict.0.maps, before.0.maps, "random {w}x{h}");
            } else {
                assert_eq!(strict.0, before.0, "{map} {w}x{h}: env_reset");
                assert_eq!(strict.1, before.1, "{map} {w}x{h}: 30 steps");
            }
        }
    }
}

#[test]
fn every_reset_fits_the_loop_budget() {
    // The largest valid networks, rays and maps: the chunk rollout_chunk
    // picks holds its steps and every reset they may need under LOOP_LIMIT.
    let mut worst = 0;
    for map in ["open", "random", "rooms", "maze", "file"] {
        for dynamics in ["grid", "turtlebot"] {
            for min in ["0", "0.5", "1"] {
                for max_steps in [1, 3, 16, 1000] {
                    for (w, h, hidden) in [
                        (64, 64, "[64, 64]"),
                        (64, 64, "[8, 8]"),
                        (8, 8, "[64, 64]"),
                        (4, 4, "[1, 1]"),
                    ] {
                        let cfg = config(
                            map,
                            w,
                            h,
                            &[
                                &format!("env.dynamics=\"{dynamics}\""),
                                &format!("env.min_reachable={min}"),
                                &format!("env.max_steps={max_steps}"),
                                &format!("agent.hidden={hidden}"),
                                "env.rays=16",
                                "env.ray_range=64",
                            ],
                        );
                        let d = cfg.shader_dims();
                        let p = cfg.env_params(1, 1);
                        let c = d.rollout_chunk(&p);
                        let total =
                            c * d.step_iterations(&p) + d.resets_in(c, &p) * d.reset_iterations(&p);
                        assert!(
                            total <= LOOP_LIMIT,
                            "{map} {dynamics} min {min} max_steps {max_steps} {w}x{h} {hidden}: chunk {c} needs {total}"
                        );
                        worst = worst.max(d.reset_iterations(&p));
                    }
                }
            }
        }
    }
    // A 64x64 random map with min_reachable > 0: 8 maps and the open one.
    assert!(worst > 20_000, "{worst}");
}

#[test]
fn configs_saved_before_min_reachable_keep_their_maps() {
    let mut cfg = Config::default();
    assert_eq!(cfg.env.min_reachable, 0.5);
    cfg.env.min_reachable = 0.7;
    let saved = cfg.to_toml();
    assert_eq!(Config::from_saved_toml(&saved).unwrap(), cfg);
    // The same config as written before the key: the generator it trained with.
    let old: String = saved
        .lines()
        .filter(|l| !l.starts_with("min_reachable"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(old, saved);
    let read = Config::from_saved_toml(&old).unwrap();
    assert_eq!(read.env.min_reachable, 0.0);
    assert_eq!(Config::from_toml(&old).unwrap().env.min_reachable, 0.5);
}

#[test]
fn bad_min_reachable_and_pocketed_map_files_get_one_line() {
    input_error(
        &["train", "--set", "env.min_reachable=1.5"],
        "env.min_reachable = 1.5 is out of range: use 0..=1",
    );
    let dir = tmp("min-reachable-maps");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("maps.txt");
    // The start's region: (0,0), (1,0) and (0,1), 3 of 13 free cells.
    std::fs::write(&path, "....\n#...\n.#..\n..#.\n").unwrap();
    let set = format!("env.map_file=\"{}\"", path.display());
    let base = [
        "--set",
        "env.map=\"file\"",
        "--set",
        &set,
        "--set",
        "env.width=4",
        "--set",
        "env.height=4",
    ];
    input_error(
        &smoke_args(&dir.join("run"), &base),
        "maps.txt: line 1: in map 1 the start (0,0) reaches 3 of its 13 free cells, under env.min_reachable = 0.5",
    );
    assert!(!dir.join("run").exists());
    let mut lower = base.to_vec();
    lower.extend(["--set", "env.min_reachable=0.2"]);
    ok(&smoke_args(&dir.join("run"), &lower));
}

/// Both dynamics, every generator, odd sizes and env counts, episodes of 4
/// steps: GPU env_reset and env_step against the twins, bit for bit.
fn gpu_every_generator_is_bit_exact_with_min_reachable(g: &mut dyn Engine) {
    for dynamics in ["grid", "turtlebot"] {
        for (map, w, h, n) in [
            ("random", 7, 7, 7),
            ("random", 33, 5, 13),
            ("random", 64, 64, 5),
            ("rooms", 7, 9, 11),
            ("maze", 9, 7, 11),
            ("open", 5, 7, 3),
            ("file", 8, 8, 9),
        ] {
            let cfg = config(
                map,
                w,
                h,
                &[
                    &format!("env.dynamics=\"{dynamics}\""),
                    "env.density=0.35",
                    "env.min_reachable=0.6",
                    "env.max_steps=4",
                    "env.rays=3",
                    "train.rollout_len=41",
                ],
            );
            let d = cfg.shader_dims();
            let bank = gridnav::env::map_file::load(&cfg).unwrap();
            let p = params(&cfg, n, &bank);
            let mut c = cpu();
            let a = [cfg.agent_params()];
            let start = kernels::env_reset(&mut *c, &d, &p, &a, &bank).unwrap();
            let what = format!("{map} {dynamics} {w}x{h}");
            same_envs(
                &what,
                &kernels::env_reset(g, &d, &p, &a, &bank).unwrap(),
                &start,
            );
            let mut rng = TestRng::new(w as u64 * 7 + h as u64);
            let actions: Vec<u32> = (0..41 * n).map(|_| rng.below(d.n_actions)).collect();
            let oc = kernels::env_step(&mut *c, &d, &p, &a, &start, &actions).unwrap();
            let og = kernels::env_step(g, &d, &p, &a, &start, &actions).unwrap();
            same_steps(&what, &og, &oc);
            assert!(oc.ep_stats.iter().all(|s| s.episodes >= 9));
        }
    }
}

/// The most resets can cost: 64x64 maps at density 0.4 that no map passes
/// (min_reachable = 1 with scattered free cells), so every reset floods 8
/// maps and falls back to the open one, and a reset at every step: with the
/// default network a dispatch holds as many resets as steps (16 of them would
/// spend llvmpipe's budget several times over, which the chunk must prevent),
/// with the largest network and rays one step and its reset cost the most. A
/// shader that llvmpipe cut short would leave steps undone and the states off
/// the twin's.
fn gpu_worst_case_resets_fit_llvmpipe_s_loop_budget(g: &mut dyn Engine) {
    for (dynamics, network) in [
        ("grid", &["agent.hidden=[8, 8]"][..]),
        ("turtlebot", &["agent.hidden=[8, 8]"][..]),
        (
            "grid",
            &["agent.hidden=[64, 64]", "env.rays=16", "env.ray_range=64"][..],
        ),
        (
            "turtlebot",
            &["agent.hidden=[64, 64]", "env.rays=16", "env.ray_range=64"][..],
        ),
    ] {
        let dynamics_set = format!("env.dynamics=\"{dynamics}\"");
        let mut sets = vec![
            dynamics_set.as_str(),
            "env.density=0.4",
            "env.min_reachable=1",
            "env.max_steps=1",
            "train.rollout_len=16",
        ];
        sets.extend(network);
        let cfg = config("random", 64, 64, &sets);
        let d = cfg.shader_dims();
        let n = 64;
        let p = params(&cfg, n, &[]);
        let a = [cfg.agent_params()];
        let weights = gridnav::learn::model::init_params(&d, cfg.agent.init, 9);
        let mut c = cpu();
        let what = format!("{dynamics} {network:?}");
        let start = kernels::env_reset(&mut *c, &d, &p, &a, &[]).unwrap();
        same_envs(
            &what,
            &kernels::env_reset(g, &d, &p, &a, &[]).unwrap(),
            &start,
        );
        let rc = kernels::rollout(&mut *c, &d, &p, &a, &weights, &start).unwrap();
        let rg = kernels::rollout(g, &d, &p, &a, &weights, &start).unwrap();
        // Log-probs and values are floats within tolerance (tests/rollout.rs);
        // the rest of the trajectory is exact.
        same_steps(&format!("{what}: rollout"), &rg, &rc);
        assert!(rc.ep_stats.iter().all(|s| s.steps == 16));
        // Every episode fell back to the open map.
        let full = 64 * 64;
        for e in 0..n as usize {
            assert_eq!(region(&d, masks(&d, &rg.envs, e).0), (full, full));
        }
        // The same on the env kernel, which takes actions, with its own chunks.
        let actions: Vec<u32> = (0..16 * n).map(|i| i % d.n_actions).collect();
        let oc = kernels::env_step(&mut *c, &d, &p, &a, &start, &actions).unwrap();
        let og = kernels::env_step(g, &d, &p, &a, &start, &actions).unwrap();
        same_steps(&format!("{what}: env_step"), &og, &oc);
        // The first episode, cut by the start's offset, is not counted.
        assert!(og
            .ep_stats
            .iter()
            .all(|s| s.steps == 16 && s.episodes == 15));
    }
}

/// One GPU test per binary: lavapipe devices opened by parallel tests slow
/// each other down. One engine for both parts and every size: it keeps each
/// size's pipelines apart, and a fresh device per size costs more than most
/// of these runs.
#[test]
fn gpu_min_reachable_is_bit_exact_with_the_twins() {
    let mut g = gpu();
    gpu_every_generator_is_bit_exact_with_min_reachable(&mut *g);
    gpu_worst_case_resets_fit_llvmpipe_s_loop_budget(&mut *g);
}
