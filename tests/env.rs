//! The `grid` environment: hand-written trajectories on the CPU twin, map
//! generator statistics, and GPU kernels bit-exact against the twins.

mod common;
use common::*;
use gridnav::config::{Checked, Config, MapKind};
use gridnav::engine::consts::FLAG_TRUNCATED;
use gridnav::engine::kernels::{self, Envs};
use gridnav::engine::layout::*;
use gridnav::engine::recording::Engine;
use gridnav::engine::shaders::ShaderDims;

fn config(w: u32, h: u32, rays: u32, ray_range: u32, max_steps: u32, t: u32) -> Checked {
    let s = [
        format!("env.width={w}"),
        format!("env.height={h}"),
        format!("env.rays={rays}"),
        format!("env.ray_range={ray_range}"),
        format!("env.max_steps={max_steps}"),
        format!("train.rollout_len={t}"),
        "train.num_envs=1".into(),
        "train.minibatches=1".into(),
    ];
    Config::default().with_overrides(&s).unwrap()
}

/// Free cells from a picture whose first line is the top row (y = H - 1).
fn free_mask(d: &ShaderDims, picture: &[&str]) -> Vec<u32> {
    let rw = d.row_words() as usize;
    let mut words = vec![0u32; d.map_words() as usize];
    for (r, line) in picture.iter().enumerate() {
        let y = picture.len() - 1 - r;
        for (x, ch) in line.chars().filter(|c| !c.is_whitespace()).enumerate() {
            if ch == '.' {
                words[y * rw + x / 32] |= 1 << (x % 32);
            }
        }
    }
    words
}

fn is_set(d: &ShaderDims, mask: &[u32], x: usize, y: usize) -> bool {
    mask[y * d.row_words() as usize + x / 32] >> (x % 32) & 1 == 1
}

/// Breadth-first search from (0,0), independent of the kernel's row sweeps.
fn bfs(d: &ShaderDims, free: &[u32]) -> Vec<u32> {
    let (w, h) = (d.map_w as usize, d.map_h as usize);
    let mut seen = vec![false; w * h];
    let mut out = vec![0u32; free.len()];
    let mut queue = std::collections::VecDeque::new();
    if is_set(d, free, 0, 0) {
        seen[0] = true;
        queue.push_back((0usize, 0usize));
    }
    while let Some((x, y)) = queue.pop_front() {
        out[y * d.row_words() as usize + x / 32] |= 1 << (x % 32);
        for (dx, dy) in [(1i32, 0i32), (-1, 0), (0, 1), (0, -1)] {
            let (nx, ny) = (x as i32 + dx, y as i32 + dy);
            if nx >= 0
                && ny >= 0
                && (nx as usize) < w
                && (ny as usize) < h
                && is_set(d, free, nx as usize, ny as usize)
                && !seen[ny as usize * w + nx as usize]
            {
                seen[ny as usize * w + nx as usize] = true;
                queue.push_back((nx as usize, ny as usize));
            }
        }
    }
    out
}

fn one_env(d: &ShaderDims, free: Vec<u32>, s: EnvState) -> Envs {
    let reach = bfs(d, &free);
    let mut maps = free;
    maps.extend(reach);
    Envs {
        states: vec![s],
        maps,
        bank: Vec::new(),
    }
}

/// The RNG spec written out again: PCG hash chained over the key.
fn pcg(v: u32) -> u32 {
    let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
    (word >> 22) ^ word
}

fn expected_target(
    d: &ShaderDims,
    reach: &[u32],
    seed: u32,
    episode: u32,
    step: u32,
    robot: (usize, usize),
) -> (i32, i32) {
    let env_index = 0u32;
    let key = pcg(pcg(pcg(pcg(pcg(seed) ^ env_index) ^ episode) ^ step) ^ 0x0200_0000);
    let u = (key >> 8) as f32 / 16777216.0;
    let mut cells = Vec::new();
    for y in 0..d.map_h as usize {
        for x in 0..d.map_w as usize {
            if is_set(d, reach, x, y) && (x, y) != robot {
                cells.push((x as i32, y as i32));
            }
        }
    }
    cells[((u * cells.len() as f32) as usize).min(cells.len() - 1)]
}

fn pos(d: &ShaderDims, obs: &[f32], t: usize) -> (i32, i32, i32, i32) {
    let od = d.obs_dim() as usize;
    let o = &obs[t * od..t * od + 4];
    let (w1, h1) = ((d.map_w - 1) as f32, (d.map_h - 1) as f32);
    (
        (o[0] * w1).round() as i32,
        (o[1] * h1).round() as i32,
        (o[2] * w1).round() as i32,
        (o[3] * h1).round() as i32,
    )
}

const PICTURE: [&str; 4] = ["....", ".#..", ".#..", "...."];

#[test]
fn walls_obstacles_and_target_redraw() {
    let cfg = config(4, 4, 0, 4, 1000, 10);
    let d = cfg.shader_dims();
    let p = cfg.env_params(1, 1);
    let s = EnvState {
        tx: 3,
        ty: 3,
        counted: 1,
        ..Default::default()
    };
    let envs = one_env(&d, free_mask(&d, &PICTURE), s);
    // left (border), down (border), right, up (obstacle), right, up, up, up, right (target), up (border).
    let actions = [2, 1, 3, 0, 3, 0, 0, 0, 3, 0];
    let out =
        kernels::env_step(&mut *cpu(), &d, &p, &[cfg.agent_params()], &envs, &actions).unwrap();
    let path: Vec<(i32, i32)> = (0..10)
        .map(|t| {
            let (x, y, _, _) = pos(&d, &out.obs, t);
            (x, y)
        })
        .collect();
    assert_eq!(
        path,
        vec![
            (0, 0),
            (0, 0),
            (0, 0),
            (1, 0),
            (1, 0),
            (2, 0),
            (2, 1),
            (2, 2),
            (2, 3),
            (3, 3)
        ]
    );
    let dist = |x: f32, y: f32| ((3.0 - x).powi(2) + (3.0 - y).powi(2)).sqrt();
    let r: Vec<f32> = out.transitions.iter().map(|t| t.reward).collect();
    assert!(
        (r[0] - (-0.01 - 0.1)).abs() < 1e-6,
        "border collision reward {}",
        r[0]
    );
    assert!((r[1] - (-0.11)).abs() < 1e-6);
    assert!(
        (r[2] - (dist(0.0, 0.0) - dist(1.0, 0.0) - 0.01)).abs() < 1e-6,
        "progress reward {}",
        r[2]
    );
    assert!(
        (r[3] - (-0.11)).abs() < 1e-6,
        "obstacle collision reward {}",
        r[3]
    );
    assert!(
        (r[8] - (dist(2.0, 3.0) - 0.01 + 10.0)).abs() < 1e-5,
        "goal reward {}",
        r[8]
    );
    // The new target: drawn with key step 9 (steps taken) among reachable cells but the robot's.
    let want = expected_target(
        &d,
        &envs.maps[d.map_words() as usize..],
        cfg.train.seed,
        0,
        9,
        (3, 3),
    );
    let (_, _, tx, ty) = pos(&d, &out.obs, 9);
    assert_eq!((tx, ty), want);
    let fin = out.envs.states[0];
    assert_eq!(
        (fin.x, fin.y, fin.step, fin.targets, fin.collisions),
        (3, 3, 10, 1, 4)
    );
    assert!(out.transitions.iter().all(|t| t.flags == 0));
    assert_eq!(
        out.ep_stats[0],
        EpisodeStats {
            steps: 10,
            ..Default::default()
        }
    );
}

#[test]
fn truncation_counts_the_episode_and_resets() {
    for counted in [1, 0] {
        let mut cfg = config(4, 4, 0, 4, 3, 4).into_config();
        cfg.env.map = MapKind::Open;
        let cfg = cfg.check().unwrap();
        let d = cfg.shader_dims();
        let p = cfg.env_params(1, 1);
        let s = EnvState {
            tx: 3,
            ty: 0,
            counted,
            ..Default::default()
        };
        let envs = one_env(&d, free_mask(&d, &["....", "....", "....", "...."]), s);
        let out = kernels::env_step(
            &mut *cpu(),
            &d,
            &p,
            &[cfg.agent_params()],
            &envs,
            &[3, 3, 1, 0],
        )
        .unwrap();
        let flags: Vec<u32> = out.transitions.iter().map(|t| t.flags).collect();
        assert_eq!(flags, vec![0, 0, FLAG_TRUNCATED, 0]);
        let fin = out.envs.states[0];
        assert_eq!((fin.episode, fin.step, fin.counted), (1, 1, 1));
        assert_eq!(
            (fin.x, fin.y),
            (0, 1),
            "reset to the start, then one step up"
        );
        assert_eq!(pos(&d, &out.obs, 3).0, 0);
        let new_target = expected_target(
            &d,
            &out.envs.maps[d.map_words() as usize..],
            cfg.train.seed,
            1,
            0,
            (0, 0),
        );
        assert_eq!(
            pos(&d, &out.obs, 3).2..pos(&d, &out.obs, 3).2 + 1,
            new_target.0..new_target.0 + 1
        );
        let ret: f32 = out.transitions[..3].iter().map(|t| t.reward).sum();
        let want = if counted == 1 {
            EpisodeStats {
                episodes: 1,
                targets: 0,
                collisions: 1,
                ret,
                ..Default::default()
            }
        } else {
            EpisodeStats::default()
        };
        assert_eq!(out.ep_stats[0].episodes, want.episodes);
        assert_eq!(out.ep_stats[0].collisions, want.collisions);
        assert!((out.ep_stats[0].ret - want.ret).abs() < 1e-6);
    }
}

#[test]
fn rays_measure_distance_to_obstacles_and_borders() {
    let cfg = config(4, 4, 4, 2, 1000, 1);
    let d = cfg.shader_dims();
    let p = cfg.env_params(1, 1);
    // Robot at (0,1), next to the obstacle at (1,1): the first half step along +x lands at x = 1.0, in cell 1.
    let s = EnvState {
        x: 0,
        y: 1,
        tx: 3,
        ty: 3,
        counted: 1,
        ..Default::default()
    };
    let envs = one_env(&d, free_mask(&d, &PICTURE), s);
    let out = kernels::env_step(&mut *cpu(), &d, &p, &[cfg.agent_params()], &envs, &[0]).unwrap();
    let rays = &out.obs[4..8];
    // +x: blocked at the first half step; +y: free for the whole range; -x: border at the second; -y: free.
    assert_eq!(rays, &[0.25, 1.0, 0.5, 1.0]);
}

#[test]
fn random_maps_have_the_density_a_free_start_and_reachable_targets() {
    let mut cfg = config(16, 16, 0, 4, 1000, 1).into_config();
    cfg.env.density = 0.3;
    // Redraws for a small start region would bias the density down.
    cfg.env.min_reachable = 0.0;
    cfg.train.num_envs = 512;
    let cfg = cfg.check().unwrap();
    let d = cfg.shader_dims();
    let p = cfg.env_params(512, 512);
    let envs = kernels::env_reset(&mut *cpu(), &d, &p, &[cfg.agent_params()], &[]).unwrap();
    let mw = d.map_words() as usize;
    let (mut blocked, mut cells) = (0usize, 0usize);
    for e in 0..512 {
        let free = &envs.maps[e * 2 * mw..e * 2 * mw + mw];
        let reach = &envs.maps[e * 2 * mw + mw..(e + 1) * 2 * mw];
        assert!(is_set(&d, free, 0, 0), "env {e}: start blocked");
        assert_eq!(
            reach,
            &bfs(&d, free)[..],
            "env {e}: reachable cells differ from BFS"
        );
        let s = envs.states[e];
        assert!(
            is_set(&d, reach, s.tx as usize, s.ty as usize) && (s.tx, s.ty) != (0, 0),
            "env {e}: bad target"
        );
        assert!(s.step < 1000 && s.counted == 0);
        for y in 0..16 {
            for x in 0..16 {
                if (x, y) != (0, 0) {
                    cells += 1;
                    blocked += !is_set(&d, free, x, y) as usize;
                }
            }
        }
    }
    let density = blocked as f64 / cells as f64;
    // 130k Bernoulli(0.3) cells, less the few maps redrawn for lack of a target: within 0.01.
    assert!((density - 0.3).abs() < 0.01, "density {density}");
    // Step offsets spread over the episode.
    let mean_offset = envs.states.iter().map(|s| s.step as f64).sum::<f64>() / 512.0;
    assert!(
        (mean_offset - 500.0).abs() < 50.0,
        "mean offset {mean_offset}"
    );
}

fn random_actions(n: usize, seed: u64) -> Vec<u32> {
    let mut rng = TestRng::new(seed);
    (0..n).map(|_| rng.below(4)).collect()
}

#[test]
fn gpu_env_kernels_are_bit_exact_with_cpu_twins() {
    // One GPU engine for every size below (and the parts after the loop):
    // it keeps each size's pipelines apart, and a fresh lavapipe device per
    // size costs more than most of these runs.
    let mut g = gpu();
    for (w, h, rays, n, density) in [
        (16, 16, 8, 67, 0.25),
        (64, 64, 16, 5, 0.35),
        (33, 5, 3, 130, 0.2),
        (4, 4, 0, 1, 0.0),
    ] {
        let mut cfg = config(w, h, rays, 3, 37, 101).into_config();
        cfg.env.density = density;
        let cfg = cfg.check().unwrap();
        let d = cfg.shader_dims();
        let p = cfg.env_params(n, n);
        let mut c = cpu();
        let start_c = kernels::env_reset(&mut *c, &d, &p, &[cfg.agent_params()], &[]).unwrap();
        let start_g = kernels::env_reset(&mut *g, &d, &p, &[cfg.agent_params()], &[]).unwrap();
        assert_eq!(start_g, start_c, "env_reset {w}x{h}");
        let actions = random_actions(101 * n as usize, w as u64);
        let oc =
            kernels::env_step(&mut *c, &d, &p, &[cfg.agent_params()], &start_c, &actions).unwrap();
        let og =
            kernels::env_step(&mut *g, &d, &p, &[cfg.agent_params()], &start_c, &actions).unwrap();
        assert_eq!(og.envs, oc.envs, "states and maps {w}x{h}");
        assert_eq!(og.obs, oc.obs, "observations {w}x{h}");
        assert_eq!(og.transitions, oc.transitions, "rewards and flags {w}x{h}");
        assert_eq!(og.ep_stats, oc.ep_stats, "episode statistics {w}x{h}");
        assert!(
            oc.ep_stats.iter().map(|s| s.episodes).sum::<u32>() > 0,
            "episodes ended"
        );
    }
    gpu_rooms_and_mazes_are_bit_exact_with_cpu_twins(&mut *g);
    gpu_turtlebot_is_bit_exact_with_cpu_twin(&mut *g);
    gpu_file_maps_are_bit_exact_with_cpu_twin(&mut *g);
    gpu_target_shown_is_bit_exact_with_cpu_twin(&mut *g);
}

/// Part of the bit-exact test above: the target shown for k = 1 and 3 steps,
/// both dynamics, 7 envs over 123 steps of short episodes (so targets are
/// reached, redrawn and hidden again, and episodes reset).
fn gpu_target_shown_is_bit_exact_with_cpu_twin(g: &mut dyn Engine) {
    let n = 7;
    for dynamics in ["grid", "turtlebot"] {
        for k in [1, 3] {
            let cfg = config(7, 6, 5, 3, 41, 123)
                .with_overrides(&[
                    format!("env.dynamics=\"{dynamics}\""),
                    format!("env.target_shown={k}"),
                    "env.density=0.2".into(),
                    "env.goal_radius=1.5".into(),
                ])
                .unwrap();
            let d = cfg.shader_dims();
            let p = cfg.env_params(n, n);
            let what = format!("{dynamics}, target shown for {k}");
            let mut c = cpu();
            let start = kernels::env_reset(&mut *c, &d, &p, &[cfg.agent_params()], &[]).unwrap();
            assert_eq!(
                kernels::env_reset(g, &d, &p, &[cfg.agent_params()], &[]).unwrap(),
                start,
                "env_reset, {what}"
            );
            let actions: Vec<u32> = random_actions(123 * n as usize, 13 + k as u64)
                .iter()
                .map(|a| a % d.n_actions)
                .collect();
            let oc = kernels::env_step(&mut *c, &d, &p, &[cfg.agent_params()], &start, &actions)
                .unwrap();
            let og = kernels::env_step(g, &d, &p, &[cfg.agent_params()], &start, &actions).unwrap();
            assert_eq!(og.envs, oc.envs, "states and maps, {what}");
            assert_eq!(og.obs, oc.obs, "observations, {what}");
            assert_eq!(og.transitions, oc.transitions, "rewards and flags, {what}");
            assert_eq!(og.ep_stats, oc.ep_stats, "episode statistics, {what}");
            let od = d.obs_dim() as usize;
            let flags: Vec<f32> = oc.obs.chunks(od).map(|o| o[od - 1]).collect();
            assert!(
                flags.contains(&0.0) && flags.contains(&1.0),
                "{what}: {flags:?}"
            );
            assert!(
                oc.transitions.iter().any(|t| t.reward > 5.0),
                "{what}: a target was reached"
            );
        }
    }
}

/// The free cells of env `e` as a grid, free[y][x].
fn free_grid(d: &ShaderDims, envs: &kernels::Envs, e: usize) -> Vec<Vec<bool>> {
    let mw = d.map_words() as usize;
    let free = &envs.maps[e * 2 * mw..e * 2 * mw + mw];
    (0..d.map_h as usize)
        .map(|y| {
            (0..d.map_w as usize)
                .map(|x| is_set(d, free, x, y))
                .collect()
        })
        .collect()
}

fn generated(map: &str, w: u32, h: u32, n: u32) -> (ShaderDims, kernels::Envs) {
    let mut cfg = config(w, h, 0, 4, 1000, 1);
    cfg = cfg.with_overrides(&[format!("env.map=\"{map}\"")]).unwrap();
    let d = cfg.shader_dims();
    let p = cfg.env_params(n, n);
    (
        d,
        kernels::env_reset(&mut *cpu(), &d, &p, &[cfg.agent_params()], &[]).unwrap(),
    )
}

#[test]
fn rooms_are_four_rooms_with_one_doorway_per_wall() {
    for (w, h) in [(16, 16), (4, 4), (9, 13), (64, 64)] {
        let (d, envs) = generated("rooms", w, h, 200);
        let (wx, wy) = ((w / 2) as usize, (h / 2) as usize);
        let mut doors_seen = std::collections::HashSet::new();
        for e in 0..200 {
            let g = free_grid(&d, &envs, e);
            // Each wall segment between two rooms has exactly one free cell.
            let segments = [
                (0..wy).map(|y| g[y][wx]).filter(|f| *f).count(),
                (wy + 1..h as usize)
                    .map(|y| g[y][wx])
                    .filter(|f| *f)
                    .count(),
                (0..wx).map(|x| g[wy][x]).filter(|f| *f).count(),
                (wx + 1..w as usize)
                    .map(|x| g[wy][x])
                    .filter(|f| *f)
                    .count(),
            ];
            assert_eq!(segments, [1, 1, 1, 1], "{w}x{h} env {e}");
            assert!(!g[wy][wx], "the walls cross at a blocked cell");
            doors_seen.insert((0..wy).find(|&y| g[y][wx]).unwrap());
            // Everything off the walls is free, and all of it is reachable.
            let blocked = g.iter().flatten().filter(|f| !**f).count();
            assert_eq!(blocked, (w + h - 1) as usize - 4, "{w}x{h} env {e}");
            let mw = d.map_words() as usize;
            let free = &envs.maps[e * 2 * mw..e * 2 * mw + mw];
            assert_eq!(
                &envs.maps[e * 2 * mw + mw..(e + 1) * 2 * mw],
                &bfs(&d, free)[..]
            );
            let reach_count: u32 = bfs(&d, free).iter().map(|w| w.count_ones()).sum();
            assert_eq!(reach_count as usize, (w * h) as usize - blocked);
        }
        // Doorways are drawn at random: the lower one takes every position.
        assert_eq!(doors_seen.len(), wy, "{w}x{h}");
    }
}

#[test]
fn mazes_are_perfect_on_their_lattice() {
    for (w, h) in [(16, 16), (4, 4), (9, 13), (64, 64), (5, 33)] {
        let (d, envs) = generated("maze", w, h, 64);
        let (lw, lh) = (w.div_ceil(2) as usize, h.div_ceil(2) as usize);
        let mut distinct = std::collections::HashSet::new();
        for e in 0..64 {
            let g = free_grid(&d, &envs, e);
            // Every lattice cell is carved; no cell with both coordinates odd is.
            for (y, row) in g.iter().enumerate() {
                for (x, &f) in row.iter().enumerate() {
                    if x % 2 == 0 && y % 2 == 0 {
                        assert!(f, "{w}x{h} env {e}: lattice cell ({x},{y}) blocked");
                    }
                    if x % 2 == 1 && y % 2 == 1 {
                        assert!(!f, "{w}x{h} env {e}: ({x},{y}) free");
                    }
                }
            }
            // A spanning tree: lattice cells - 1 passages, all connected.
            let free_cells = g.iter().flatten().filter(|f| **f).count();
            assert_eq!(free_cells, 2 * lw * lh - 1, "{w}x{h} env {e}");
            let mw = d.map_words() as usize;
            let free = &envs.maps[e * 2 * mw..e * 2 * mw + mw];
            let reach: u32 = bfs(&d, free).iter().map(|w| w.count_ones()).sum();
            assert_eq!(reach as usize, free_cells, "{w}x{h} env {e}: not connected");
            assert_eq!(
                &envs.maps[e * 2 * mw + mw..(e + 1) * 2 * mw],
                &bfs(&d, free)[..]
            );
            let s = envs.states[e];
            assert!(g[s.ty as usize][s.tx as usize] && (s.tx, s.ty) != (0, 0));
            distinct.insert(g);
        }
        if lw * lh > 4 {
            assert!(distinct.len() > 32, "{w}x{h}: mazes repeat");
        }
    }
}

/// Part of the bit-exact test below: turtlebot dynamics on every generator.
fn gpu_turtlebot_is_bit_exact_with_cpu_twin(g: &mut dyn Engine) {
    for map in ["open", "random", "rooms", "maze"] {
        for (w, h, n) in [(16, 16, 67), (9, 13, 33), (64, 64, 5)] {
            let cfg = config(w, h, 8, 3, 23, 101)
                .with_overrides(&[
                    format!("env.map=\"{map}\""),
                    "env.dynamics=\"turtlebot\"".into(),
                    "env.density=0.3".into(),
                ])
                .unwrap();
            let d = cfg.shader_dims();
            let p = cfg.env_params(n, n);
            let mut c = cpu();
            let start = kernels::env_reset(&mut *c, &d, &p, &[cfg.agent_params()], &[]).unwrap();
            assert_eq!(
                kernels::env_reset(g, &d, &p, &[cfg.agent_params()], &[]).unwrap(),
                start
            );
            let actions: Vec<u32> = random_actions(101 * n as usize, w as u64 + 3)
                .iter()
                .map(|a| a % 2)
                .collect();
            let oc = kernels::env_step(&mut *c, &d, &p, &[cfg.agent_params()], &start, &actions)
                .unwrap();
            let og = kernels::env_step(g, &d, &p, &[cfg.agent_params()], &start, &actions).unwrap();
            assert_eq!(og.envs, oc.envs, "turtlebot {map} states {w}x{h}");
            assert_eq!(og.obs, oc.obs, "turtlebot {map} observations {w}x{h}");
            assert_eq!(
                og.transitions, oc.transitions,
                "turtlebot {map} rewards {w}x{h}"
            );
            assert_eq!(og.ep_stats, oc.ep_stats, "turtlebot {map} episodes {w}x{h}");
            assert!(oc.envs.states.iter().any(|s| s.collisions > 0));
        }
    }
}

/// Part of the bit-exact test below (one GPU test per binary: lavapipe devices
/// opened side by side by parallel tests slow each other down many times over).
fn gpu_rooms_and_mazes_are_bit_exact_with_cpu_twins(g: &mut dyn Engine) {
    for map in ["rooms", "maze"] {
        for (w, h, n) in [(16, 16, 67), (64, 64, 5), (9, 13, 33), (4, 4, 3)] {
            // Short episodes: several map redraws inside the 101 steps.
            let cfg = config(w, h, 8, 3, 23, 101)
                .with_overrides(&[format!("env.map=\"{map}\"")])
                .unwrap();
            let d = cfg.shader_dims();
            let p = cfg.env_params(n, n);
            let mut c = cpu();
            let start_c = kernels::env_reset(&mut *c, &d, &p, &[cfg.agent_params()], &[]).unwrap();
            let start_g = kernels::env_reset(g, &d, &p, &[cfg.agent_params()], &[]).unwrap();
            assert_eq!(start_g, start_c, "{map} env_reset {w}x{h}");
            let actions = random_actions(101 * n as usize, w as u64 + 7);
            let oc = kernels::env_step(&mut *c, &d, &p, &[cfg.agent_params()], &start_c, &actions)
                .unwrap();
            let og =
                kernels::env_step(g, &d, &p, &[cfg.agent_params()], &start_c, &actions).unwrap();
            assert_eq!(og.envs, oc.envs, "{map} states and maps {w}x{h}");
            assert_eq!(og.obs, oc.obs, "{map} observations {w}x{h}");
            assert_eq!(og.transitions, oc.transitions, "{map} rewards {w}x{h}");
            assert_eq!(og.ep_stats, oc.ep_stats, "{map} episode statistics {w}x{h}");
        }
    }
}

fn turtlebot(w: u32, h: u32, sets: &[&str]) -> Checked {
    let mut all = vec![
        "env.dynamics=\"turtlebot\"".to_string(),
        "env.map=\"open\"".into(),
    ];
    all.extend(sets.iter().map(|s| s.to_string()));
    config(w, h, 0, 4, 1000, 1).with_overrides(&all).unwrap()
}

/// A turtlebot state at (x, y) cells facing `heading` (1/3600 turns).
fn robot(x: f64, y: f64, heading: u32, target: (i32, i32)) -> EnvState {
    let (px, py) = ((x * 65536.0) as i32, (y * 65536.0) as i32);
    EnvState {
        x: px >> 16,
        y: py >> 16,
        px,
        py,
        heading,
        tx: target.0,
        ty: target.1,
        counted: 1,
        ..Default::default()
    }
}

fn one_step(cfg: &Checked, picture: &[&str], s: EnvState, actions: &[u32]) -> kernels::Rollout {
    let d = cfg.shader_dims();
    let mut p = cfg.env_params(1, 1);
    p.rollout_len = actions.len() as u32;
    let envs = one_env(&d, free_mask(&d, picture), s);
    kernels::env_step(&mut *cpu(), &d, &p, &[cfg.agent_params()], &envs, actions).unwrap()
}

#[test]
fn turtlebot_headings_are_cos_and_sin_to_2e4() {
    use gridnav::cpu::env::direction;
    use gridnav::engine::consts::HEADINGS;
    for h in 0..HEADINGS {
        let a = std::f64::consts::TAU * h as f64 / HEADINGS as f64;
        let (c, s) = direction(h);
        assert!((c as f64 / 65536.0 - a.cos()).abs() < 2e-4, "cos at {h}");
        assert!((s as f64 / 65536.0 - a.sin()).abs() < 2e-4, "sin at {h}");
    }
    assert_eq!(direction(0), direction(HEADINGS));
}

#[test]
fn turtlebot_turns_moves_bumps_and_reaches() {
    let open = ["........", "........", "........", "........"];
    let cfg = turtlebot(8, 4, &[]);
    // Left by 30 degrees, then half a cell forward.
    let out = one_step(&cfg, &open, robot(0.5, 0.5, 0, (7, 3)), &[0]);
    let s = out.envs.states[0];
    assert_eq!(s.heading, 300);
    let (x, y) = (s.px as f64 / 65536.0, s.py as f64 / 65536.0);
    let a = std::f64::consts::PI / 6.0;
    assert!((x - (0.5 + 0.5 * a.cos())).abs() < 1e-4 && (y - (0.5 + 0.5 * a.sin())).abs() < 1e-4);
    assert_eq!((s.x, s.y, s.collisions), (0, 0, 0));
    // Observation before the step: target offset over the world size, cos and
    // sin of heading 0 (CORDIC's, to 2e-4).
    assert_eq!(&out.obs[..2], &[7.0 / 8.0, 3.0 / 4.0]);
    assert!((out.obs[2] - 1.0).abs() < 2e-4 && out.obs[3].abs() < 2e-4);
    // Right twice from (0.5, 0.5): -30 degrees moves, -60 degrees would leave the world.
    let out = one_step(&cfg, &open, robot(0.5, 0.5, 0, (7, 3)), &[1, 1]);
    let (s, t) = (out.envs.states[0], &out.transitions);
    assert_eq!(s.collisions, 1);
    let before = robot(0.5 + 0.5 * (a.cos()), 0.5 - 0.5 * a.sin(), 0, (7, 3));
    // (to CORDIC's 2e-4 of a cell)
    assert!(
        (s.px - before.px).abs() <= 16 && (s.py - before.py).abs() <= 16,
        "it moved on the bump: {s:?} against {before:?}"
    );
    assert!(s.heading < 3600);
    // A bump pays the step cost and the collision and no progress.
    assert!(
        (t[1].reward - (-0.01 - 0.1)).abs() < 1e-6,
        "{}",
        t[1].reward
    );
    // Reaching: within goal_radius of the target's centre pays the goal and redraws the target.
    let cfg = turtlebot(8, 4, &["env.goal_radius=0.6", "env.turn=0.01"]);
    let out = one_step(&cfg, &open, robot(0.5, 0.5, 0, (1, 0)), &[0]);
    let s = out.envs.states[0];
    assert_eq!(s.targets, 1);
    assert_ne!((s.tx, s.ty), (1, 0));
    assert!(out.transitions[0].reward > 10.0);
}

#[test]
fn turtlebot_never_slips_through_a_corner() {
    // (1,0) and (0,1) blocked, (1,1) free: a diagonal step from (0.5,0.5) to
    // about (1.2,1.2) would pass the corner between the two blocked cells.
    let picture = ["....", "....", "#...", ".#.."];
    let cfg = turtlebot(4, 4, &["env.turn=0.7853982", "env.speed=1.0"]);
    let out = one_step(&cfg, &picture, robot(0.5, 0.5, 0, (3, 3)), &[0]);
    let s = out.envs.states[0];
    assert_eq!((s.collisions, s.px, s.py), (1, 32768, 32768));
    // With the corner open the same step goes through.
    let open = ["....", "....", "....", "...."];
    let out = one_step(&cfg, &open, robot(0.5, 0.5, 0, (3, 3)), &[0]);
    let s = out.envs.states[0];
    assert_eq!((s.collisions, s.x, s.y), (0, 1, 1));
}

#[test]
fn turtlebot_bumps_draw_uniform_headings() {
    // Facing a wall from the left border and turning by a full half turn each
    // step keeps bumping: every new heading is a fresh uniform draw.
    let picture = ["#...", "#...", "#...", "#..."];
    let cfg = turtlebot(4, 4, &["env.turn=3.1415927", "env.speed=1.0"]);
    let d = cfg.shader_dims();
    let mut p = cfg.env_params(1, 1);
    p.rollout_len = 1;
    let mut s = robot(1.5, 1.5, 1800, (3, 3));
    let mut headings = Vec::new();
    let mut engine = cpu();
    for draw in 0..2000u32 {
        // Fresh (episode, step) keys, and never the episode's last step.
        s.episode = draw / 900;
        s.step = draw % 900;
        s.px = 98304;
        s.py = 98304;
        s.heading = 0;
        let envs = one_env(&d, free_mask(&d, &picture), s);
        // Turning by a half turn from 0 faces -x: into the wall at x = 0.
        let out =
            kernels::env_step(&mut *engine, &d, &p, &[cfg.agent_params()], &envs, &[0]).unwrap();
        let after = out.envs.states[0];
        if after.collisions > s.collisions {
            headings.push(after.heading);
        }
    }
    assert!(headings.len() > 1900, "{}", headings.len());
    let mean = headings.iter().map(|&h| h as f64).sum::<f64>() / headings.len() as f64;
    assert!((mean - 1800.0).abs() < 60.0, "mean heading {mean}");
    let quarter = headings.iter().filter(|&&h| h < 900).count() as f64 / headings.len() as f64;
    assert!((quarter - 0.25).abs() < 0.04, "{quarter}");
    assert!(headings.iter().all(|&h| h < 3600));
}

fn file_config(w: u32, h: u32, extra: &[&str]) -> Checked {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/two-maps.txt");
    let mut sets = vec![
        "env.map=\"file\"".to_string(),
        format!("env.map_file=\"{path}\""),
    ];
    sets.extend(extra.iter().map(|s| s.to_string()));
    config(w, h, 8, 3, 23, 101).with_overrides(&sets).unwrap()
}

#[test]
fn file_maps_are_drawn_per_episode_from_the_file() {
    let cfg = file_config(8, 8, &[]);
    let d = cfg.shader_dims();
    let bank = gridnav::env::map_file::load(&cfg).unwrap();
    assert_eq!(bank.len(), 2 * d.map_words() as usize);
    let mut p = cfg.env_params(300, 300);
    p.file_maps = 2;
    let envs = kernels::env_reset(&mut *cpu(), &d, &p, &[cfg.agent_params()], &bank).unwrap();
    let mw = d.map_words() as usize;
    let mut counts = [0; 2];
    for e in 0..300 {
        let free = &envs.maps[e * 2 * mw..e * 2 * mw + mw];
        let m = (0..2)
            .find(|&m| free == &bank[m * mw..(m + 1) * mw])
            .expect("a map from the file");
        counts[m] += 1;
        assert_eq!(
            &envs.maps[e * 2 * mw + mw..(e + 1) * 2 * mw],
            &bfs(&d, free)[..]
        );
    }
    // Each map about half the time: 300 fair draws stay within 150 +- 40.
    assert!(
        counts.iter().all(|&c| (110..=190).contains(&c)),
        "{counts:?}"
    );
}

/// Part of the bit-exact test below: map files, both dynamics.
fn gpu_file_maps_are_bit_exact_with_cpu_twin(g: &mut dyn Engine) {
    for dynamics in ["grid", "turtlebot"] {
        let cfg = file_config(8, 8, &[&format!("env.dynamics=\"{dynamics}\"")]);
        let d = cfg.shader_dims();
        let bank = gridnav::env::map_file::load(&cfg).unwrap();
        let n = 45;
        let mut p = cfg.env_params(n, n);
        p.file_maps = 2;
        let mut c = cpu();
        let start = kernels::env_reset(&mut *c, &d, &p, &[cfg.agent_params()], &bank).unwrap();
        assert_eq!(
            kernels::env_reset(g, &d, &p, &[cfg.agent_params()], &bank).unwrap(),
            start
        );
        let actions: Vec<u32> = random_actions(101 * n as usize, 5)
            .iter()
            .map(|a| a % d.n_actions)
            .collect();
        let oc =
            kernels::env_step(&mut *c, &d, &p, &[cfg.agent_params()], &start, &actions).unwrap();
        let og = kernels::env_step(g, &d, &p, &[cfg.agent_params()], &start, &actions).unwrap();
        assert_eq!(og.envs, oc.envs, "file {dynamics} states");
        assert_eq!(og.obs, oc.obs, "file {dynamics} observations");
        assert_eq!(og.transitions, oc.transitions, "file {dynamics} rewards");
        assert!(oc.ep_stats.iter().map(|s| s.episodes).sum::<u32>() > 0);
    }
}
