//! Twin of `shaders/shared/env.wgsl`: the environment (both dynamics), one env at a time.

use super::rng::{pcg_hash4, rng_key, rng_u32, unit_f32};
use crate::engine::consts::{
    DRAW_MAP, DRAW_TARGET, DRAW_TURN, GEN_FILE, GEN_MAZE, GEN_RANDOM, GEN_ROOMS, HEADINGS,
    MAX_MAP_ATTEMPTS, REACH_ATTEMPTS,
};
use crate::engine::layout::{AgentParams, EnvParams, EnvState, EpisodeStats};
use crate::engine::shaders::ShaderDims;

/// One env as a kernel invocation sees it: the uniform, the sizes, its index
/// and its own `[2][MAP_WORDS]` slice of the map buffer (free, then reachable).
pub struct Env<'a> {
    pub p: &'a EnvParams,
    /// `[K]` the agents' own settings; this env's agent is `env / envs_per_agent`.
    pub agents: &'a [AgentParams],
    pub d: &'a ShaderDims,
    pub env: u32,
    pub map: &'a mut [u32],
    /// `[file_maps][MAP_WORDS]` the map file's maps (empty unless map = "file").
    pub bank: &'a [u32],
}

pub struct StepResult {
    pub reward: f32,
    pub truncated: bool,
}

impl Env<'_> {
    pub fn env_rand(&self, episode: u32, step: u32, draw: u32) -> u32 {
        let agent = self.env / self.p.envs_per_agent;
        let local = self.env - agent * self.p.envs_per_agent + self.p.env_offset;
        rng_u32(self.agents[agent as usize].seed, local, episode, step, draw)
    }

    /// WGSL: `env_key`.
    fn env_key(&self, episode: u32, step: u32) -> u32 {
        let agent = self.env / self.p.envs_per_agent;
        let local = self.env - agent * self.p.envs_per_agent + self.p.env_offset;
        rng_key(self.agents[agent as usize].seed, local, episode, step)
    }

    fn free_base(&self) -> usize {
        0
    }

    fn reach_base(&self) -> usize {
        self.d.map_words() as usize
    }

    pub fn cell_free(&self, x: i32, y: i32) -> bool {
        let mut free = false;
        if x >= 0 && y >= 0 && x < self.d.map_w as i32 && y < self.d.map_h as i32 {
            let rw = self.d.row_words() as usize;
            let word = self.map[self.free_base() + y as usize * rw + (x as usize >> 5)];
            free = (word >> (x as u32 & 31)) & 1 == 1;
        }
        free
    }

    fn load_row(&self, base: usize, y: u32) -> [u32; 2] {
        let rw = self.d.row_words() as usize;
        let mut row = [self.map[base + y as usize * rw], 0];
        if rw == 2 {
            row[1] = self.map[base + y as usize * rw + 1];
        }
        row
    }

    fn store_row(&mut self, base: usize, y: u32, row: [u32; 2]) {
        let rw = self.d.row_words() as usize;
        self.map[base + y as usize * rw] = row[0];
        if rw == 2 {
            self.map[base + y as usize * rw + 1] = row[1];
        }
    }

    /// WGSL: `generate_rooms`.
    fn generate_rooms(&mut self, episode: u32, attempt: u32) {
        let base = self.free_base();
        let (map_w, map_h, rw) = (self.d.map_w, self.d.map_h, self.d.row_words());
        let (wx, wy) = (map_w / 2, map_h / 2);
        let key = DRAW_MAP | (attempt << 12);
        let door_lo = self.env_rand(episode, 0, key) % wy;
        let door_hi = wy + 1 + self.env_rand(episode, 0, key | 1) % (map_h - wy - 1);
        let door_l = self.env_rand(episode, 0, key | 2) % wx;
        let door_r = wx + 1 + self.env_rand(episode, 0, key | 3) % (map_w - wx - 1);
        for y in 0..map_h {
            for w in 0..rw {
                let mut bits = row_mask(map_w, w) & !cell_bit(w, wx);
                if y == wy {
                    bits = cell_bit(w, door_l) | cell_bit(w, door_r);
                } else if y == door_lo || y == door_hi {
                    bits = row_mask(map_w, w);
                }
                self.map[base + (y * rw + w) as usize] = bits;
            }
        }
    }

    fn set_free(&mut self, x: u32, y: u32) {
        let i = self.free_base() + (y * self.d.row_words() + (x >> 5)) as usize;
        self.map[i] |= 1 << (x & 31);
    }

    /// WGSL: `generate_maze`.
    fn generate_maze(&mut self, episode: u32, attempt: u32) {
        let words = self.d.map_words() as usize;
        let base = self.free_base();
        self.map[base..base + words].fill(0);
        let (mw, mh) = (self.d.map_w.div_ceil(2), self.d.map_h.div_ceil(2));
        let mut stack = vec![0u32; (mw * mh) as usize];
        let mut top = 1usize;
        self.set_free(0, 0);
        let mut draw = 0u32;
        let step = |d: u32| -> (i32, i32) {
            match d {
                0 => (1, 0),
                1 => (-1, 0),
                2 => (0, 1),
                _ => (0, -1),
            }
        };
        let mut pass = 0;
        while pass < 2 * mw * mh && top > 0 {
            let c = stack[top - 1];
            let (cx, cy) = ((c % mw) as i32, (c / mw) as i32);
            let mut options = [0u32; 4];
            let mut n = 0;
            for d in 0..4 {
                let (dx, dy) = step(d);
                let (nx, ny) = (cx + dx, cy + dy);
                if nx >= 0
                    && ny >= 0
                    && nx < mw as i32
                    && ny < mh as i32
                    && !self.cell_free(2 * nx, 2 * ny)
                {
                    options[n] = d;
                    n += 1;
                }
            }
            if n == 0 {
                top -= 1;
            } else {
                let pick = self.env_rand(episode, 0, DRAW_MAP | (attempt << 12) | draw) % n as u32;
                let d = options[pick as usize];
                draw += 1;
                let (dx, dy) = step(d);
                self.set_free((2 * cx + dx) as u32, (2 * cy + dy) as u32);
                self.set_free((2 * (cx + dx)) as u32, (2 * (cy + dy)) as u32);
                stack[top] = (cx + dx) as u32 + (cy + dy) as u32 * mw;
                top += 1;
            }
            pass += 1;
        }
    }

    /// WGSL: `reach_all_free`; returns (reachable, free) cell counts.
    fn reach_all_free(&mut self) -> (u32, u32) {
        let (fb, rb, words) = (
            self.free_base(),
            self.reach_base(),
            self.d.map_words() as usize,
        );
        self.map.copy_within(fb..fb + words, rb);
        let count = self.reach_count();
        (count, count)
    }

    /// WGSL: `generate_file`.
    fn generate_file(&mut self, episode: u32, attempt: u32) {
        let words = self.d.map_words() as usize;
        let m = (self.env_rand(episode, 0, DRAW_MAP | (attempt << 12)) % self.p.file_maps) as usize;
        let base = self.free_base();
        self.map[base..base + words].copy_from_slice(&self.bank[m * words..(m + 1) * words]);
    }

    /// WGSL: `random_word`.
    fn random_word(&self, key: u32, attempt: u32, y: u32, w: u32) -> u32 {
        let draw = DRAW_MAP | (attempt << 12);
        let mut bits = 0u32;
        for q in (0..32).step_by(8) {
            let first = y * self.d.map_w + w * 32 + q;
            let lo = pcg_hash4([0, 1, 2, 3].map(|i| key ^ (draw | (first + i))));
            let hi = pcg_hash4([4, 5, 6, 7].map(|i| key ^ (draw | (first + i))));
            for (i, h) in lo.iter().chain(&hi).enumerate() {
                if unit_f32(*h) >= self.p.density {
                    bits |= 1 << (q + i as u32);
                }
            }
        }
        bits
    }

    /// WGSL: `generate_free`.
    pub fn generate_free(&mut self, episode: u32, attempt: u32, fallback: bool) {
        if self.p.generator == GEN_FILE && self.p.file_maps > 0 && !fallback {
            return self.generate_file(episode, attempt);
        }
        if self.p.generator == GEN_ROOMS && !fallback {
            return self.generate_rooms(episode, attempt);
        }
        if self.d.maze && self.p.generator == GEN_MAZE && !fallback {
            return self.generate_maze(episode, attempt);
        }
        let base = self.free_base();
        let random = self.p.generator == GEN_RANDOM && !fallback;
        let key = self.env_key(episode, 0);
        let (map_w, rw) = (self.d.map_w, self.d.row_words());
        for y in 0..self.d.map_h {
            for w in 0..rw {
                let mut bits = row_mask(map_w, w);
                if random {
                    bits &= self.random_word(key, attempt, y, w);
                    if y == 0 && w == 0 {
                        bits |= 1;
                    }
                }
                self.map[base + (y * rw + w) as usize] = bits;
            }
        }
    }

    /// WGSL: `flood_reach`: flood fill from (0,0); returns (reachable, free) cell counts.
    pub fn flood_reach(&mut self) -> (u32, u32) {
        let (fb, rb) = (self.free_base(), self.reach_base());
        let (map_w, map_h) = (self.d.map_w, self.d.map_h);
        let words = self.d.map_words() as usize;
        for y in 0..map_h {
            self.store_row(rb, y, [0, 0]);
        }
        let f0 = self.load_row(fb, 0);
        self.store_row(rb, 0, [1 & f0[0], 0]);
        let mut changed = true;
        let mut sweep = 0;
        while sweep < map_w * map_h && changed {
            changed = false;
            for i in 0..2 * map_h {
                let y = if i < map_h { i } else { 2 * map_h - 1 - i };
                let free = self.load_row(fb, y);
                let old = self.load_row(rb, y);
                let mut seeds = old;
                if y > 0 {
                    seeds = or(seeds, self.load_row(rb, y - 1));
                }
                if y + 1 < map_h {
                    seeds = or(seeds, self.load_row(rb, y + 1));
                }
                let row = close_row(free, and(seeds, free));
                if row != old {
                    self.store_row(rb, y, row);
                    changed = true;
                }
            }
            sweep += 1;
        }
        let free = self.map[fb..fb + words]
            .iter()
            .map(|w| w.count_ones())
            .sum();
        (self.reach_count(), free)
    }

    fn reach_count(&self) -> u32 {
        let rb = self.reach_base();
        self.map[rb..rb + self.d.map_words() as usize]
            .iter()
            .map(|w| w.count_ones())
            .sum()
    }

    pub fn draw_target(&self, s: &mut EnvState, key_step: u32) {
        let rb = self.reach_base();
        let rw = self.d.row_words();
        let count = self.reach_count() - 1;
        let u = unit_f32(self.env_rand(s.episode, key_step, DRAW_TARGET));
        let mut k = ((u * count as f32) as u32).min(count - 1);
        let robot_word = s.y as u32 * rw + (s.x as u32 >> 5);
        let mut found = false;
        let mut i = 0;
        while i < self.d.map_words() && !found {
            let mut bits = self.map[rb + i as usize];
            if i == robot_word {
                bits &= !(1 << (s.x as u32 & 31));
            }
            let c = bits.count_ones();
            if k < c {
                for _ in 0..k {
                    bits &= bits - 1;
                }
                s.tx = ((i % rw) * 32 + bits.trailing_zeros()) as i32;
                s.ty = (i / rw) as i32;
                found = true;
            } else {
                k -= c;
            }
            i += 1;
        }
        s.target_age = 0;
    }

    pub fn env_reset(&mut self, s: &mut EnvState, episode: u32) {
        s.x = 0;
        s.y = 0;
        s.px = 32768;
        s.py = 32768;
        s.heading = 0;
        s.episode = episode;
        s.step = 0;
        s.targets = 0;
        s.collisions = 0;
        s.ret = 0.0;
        let attempts = if self.p.min_reach > 0 {
            REACH_ATTEMPTS
        } else {
            MAX_MAP_ATTEMPTS
        };
        let mut accepted = false;
        let mut attempt = 0;
        while attempt <= attempts && !accepted {
            let fallback = attempt == attempts;
            self.generate_free(episode, attempt, fallback);
            let cells = if self.d.maze && self.p.generator == GEN_MAZE && !fallback {
                self.reach_all_free()
            } else {
                self.flood_reach()
            };
            accepted = map_accepted(cells, self.p.min_reach);
            attempt += 1;
        }
        self.draw_target(s, 0);
    }

    /// WGSL: `observe_turtlebot`.
    fn observe_turtlebot(&self, s: &EnvState, obs: &mut [f32]) {
        obs[0] = (s.tx * 65536 + 32768 - s.px) as f32 * self.p.inv_wfx;
        obs[1] = (s.ty * 65536 + 32768 - s.py) as f32 * self.p.inv_hfx;
        let d = direction(s.heading);
        obs[2] = d.0 as f32 * (1.0 / 65536.0);
        obs[3] = d.1 as f32 * (1.0 / 65536.0);
        for r in 0..self.d.rays {
            let dir = direction(s.heading + r * HEADINGS / self.d.rays);
            let half = (dir.0 / 2, dir.1 / 2);
            let mut hit = self.p.ray_steps;
            let mut blocked = false;
            let mut k = 1;
            while k <= self.p.ray_steps && !blocked {
                let px = s.px + k as i32 * half.0;
                let py = s.py + k as i32 * half.1;
                blocked = !self.cell_free(px >> 16, py >> 16);
                if blocked {
                    hit = k;
                }
                k += 1;
            }
            obs[4 + r as usize] = hit as f32 * self.p.inv_ray;
        }
    }

    /// WGSL: `observe`.
    pub fn observe(&self, s: &EnvState, obs: &mut [f32]) {
        if self.d.turtlebot {
            self.observe_turtlebot(s, obs);
        } else {
            self.observe_grid(s, obs);
        }
        if self.d.target_flag() {
            hide_target(self.d, s, obs);
        }
    }

    /// WGSL: `observe_grid`.
    fn observe_grid(&self, s: &EnvState, obs: &mut [f32]) {
        obs[0] = s.x as f32 * self.p.inv_w1;
        obs[1] = s.y as f32 * self.p.inv_h1;
        obs[2] = s.tx as f32 * self.p.inv_w1;
        obs[3] = s.ty as f32 * self.p.inv_h1;
        let cx = s.x * 65536 + 32768;
        let cy = s.y * 65536 + 32768;
        for r in 0..self.d.rays as usize {
            let d = self.p.ray_dir[r];
            let mut hit = self.p.ray_steps;
            let mut blocked = false;
            let mut k = 1;
            while k <= self.p.ray_steps && !blocked {
                let px = cx + k as i32 * d[0];
                let py = cy + k as i32 * d[1];
                blocked = !self.cell_free(px >> 16, py >> 16);
                if blocked {
                    hit = k;
                }
                k += 1;
            }
            obs[4 + r] = hit as f32 * self.p.inv_ray;
        }
    }

    /// One step of `turtlebot` dynamics: 0 turns left, 1 turns right, then
    /// the robot moves `speed` forward. WGSL: `env_step_turtlebot`.
    fn env_step_turtlebot(&self, s: &mut EnvState, action: u32) -> StepResult {
        let h = if action == 0 {
            s.heading + self.p.turn_units
        } else {
            s.heading + HEADINGS - self.p.turn_units % HEADINGS
        } % HEADINGS;
        let d = direction(h);
        let p0 = (s.px, s.py);
        let p1 = (
            p0.0 + ((d.0 * self.p.speed_q) >> 12),
            p0.1 + ((d.1 * self.p.speed_q) >> 12),
        );
        let c0 = (p0.0 >> 16, p0.1 >> 16);
        let c1 = (p1.0 >> 16, p1.1 >> 16);
        let moved =
            self.cell_free(c1.0, c1.1) && self.cell_free(c1.0, c0.1) && self.cell_free(c0.0, c1.1);
        let u = self.env_rand(s.episode, s.step, DRAW_TURN);
        let d_before = (distance2_fx(p0.0, p0.1, s.tx, s.ty) as f32).sqrt() * (1.0 / 256.0);
        if moved {
            s.px = p1.0;
            s.py = p1.1;
            s.heading = h;
        } else {
            s.heading = u % HEADINGS;
        }
        s.x = s.px >> 16;
        s.y = s.py >> 16;
        let r2 = distance2_fx(s.px, s.py, s.tx, s.ty);
        let d_after = (r2 as f32).sqrt() * (1.0 / 256.0);
        self.finish_step(s, moved, r2 <= self.p.goal_r2, d_before, d_after)
    }

    /// WGSL: `finish_step`.
    fn finish_step(
        &self,
        s: &mut EnvState,
        moved: bool,
        reached: bool,
        d_before: f32,
        d_after: f32,
    ) -> StepResult {
        let a = &self.agents[(self.env / self.p.envs_per_agent) as usize];
        let mut reward = a.progress * (d_before - d_after) - a.step_cost;
        reward -= if moved { 0.0 } else { a.collision };
        reward += if reached { a.goal } else { 0.0 };
        s.ret += reward;
        s.targets += reached as u32;
        s.collisions += !moved as u32;
        s.step += 1;
        if self.d.target_flag() {
            s.target_age += 1;
        }
        if reached {
            self.draw_target(s, s.step);
        }
        StepResult {
            reward,
            truncated: s.step >= self.p.max_steps,
        }
    }

    pub fn env_step(&self, s: &mut EnvState, action: u32) -> StepResult {
        if self.d.turtlebot {
            return self.env_step_turtlebot(s, action);
        }
        let (x0, y0) = (s.x, s.y);
        let dx = if action >= 2 {
            if action == 3 {
                1
            } else {
                -1
            }
        } else {
            0
        };
        let dy = if action < 2 {
            if action == 0 {
                1
            } else {
                -1
            }
        } else {
            0
        };
        let moved = self.cell_free(x0 + dx, y0 + dy);
        if moved {
            s.x = x0 + dx;
            s.y = y0 + dy;
        }
        let reached = s.x == s.tx && s.y == s.ty;
        let d_before = distance(x0, y0, s.tx, s.ty);
        let d_after = distance(s.x, s.y, s.tx, s.ty);
        self.finish_step(s, moved, reached, d_before, d_after)
    }

    pub fn env_finish_episode(&mut self, s: &mut EnvState, stats: &mut EpisodeStats) {
        if s.counted == 1 {
            stats.episodes += 1;
            stats.targets += s.targets;
            stats.collisions += s.collisions;
            stats.ret += s.ret;
        }
        self.env_reset(s, s.episode + 1);
        s.counted = 1;
    }
}

/// WGSL: `hide_target`: with `env.target_shown` = k, the target's two
/// coordinates read -1 once k steps were taken since it was drawn, and the
/// last feature is 1 while it is shown, 0 after.
pub(crate) fn hide_target(d: &ShaderDims, s: &EnvState, obs: &mut [f32]) {
    let shown = s.target_age < d.target_shown;
    let at = if d.turtlebot { 0 } else { 2 };
    if !shown {
        obs[at] = -1.0;
        obs[at + 1] = -1.0;
    }
    obs[d.obs_dim() as usize - 1] = if shown { 1.0 } else { 0.0 };
}

fn or(a: [u32; 2], b: [u32; 2]) -> [u32; 2] {
    [a[0] | b[0], a[1] | b[1]]
}

fn and(a: [u32; 2], b: [u32; 2]) -> [u32; 2] {
    [a[0] & b[0], a[1] & b[1]]
}

/// WGSL: `map_accepted`: a target can be drawn, and the start's region of
/// `reachable` cells holds at least `min_reach` / 65536 of the `free` ones.
pub fn map_accepted((reachable, free): (u32, u32), min_reach: u32) -> bool {
    // Wrapping, as u32 arithmetic in WGSL (no overflow below 4096 cells and min_reach <= 65536).
    reachable > 1 && reachable.wrapping_mul(65536) >= min_reach.wrapping_mul(free)
}

/// WGSL: `fill_up`.
fn fill_up(free: u32, seeds: u32) -> u32 {
    ((free.wrapping_add(seeds) ^ free) | seeds) & free
}

/// WGSL: `fill_down`.
fn fill_down(free: u32, seeds: u32) -> u32 {
    fill_up(free.reverse_bits(), seeds.reverse_bits()).reverse_bits()
}

/// WGSL: `close_row`.
fn close_row(free: [u32; 2], seeds: [u32; 2]) -> [u32; 2] {
    let up_lo = fill_up(free[0], seeds[0]);
    let up_hi = fill_up(free[1], seeds[1] | (free[1] & (up_lo >> 31)));
    let down_hi = fill_down(free[1], seeds[1]);
    let down_lo = fill_down(free[0], seeds[0] | (free[0] & (down_hi << 31)));
    [up_lo | down_lo, up_hi | down_hi]
}

/// WGSL: `row_mask`: the cells x < `map_w` of row word `w`.
fn row_mask(map_w: u32, w: u32) -> u32 {
    let n = (map_w - w * 32).min(32);
    if n == 32 {
        u32::MAX
    } else {
        (1 << n) - 1
    }
}

/// WGSL: `cell_bit`.
fn cell_bit(w: u32, x: u32) -> u32 {
    if x >> 5 == w {
        1 << (x & 31)
    } else {
        0
    }
}

/// WGSL: `direction`. cos and sin of heading `h` (1/3600 turns) in 16.16
/// fixed point by 16 CORDIC rotations in integers.
#[inline(always)]
pub fn direction(h: u32) -> (i32, i32) {
    const ATANS: [i32; 16] = [
        131072, 77376, 40884, 20753, 10417, 5213, 2607, 1304, 652, 326, 163, 81, 41, 20, 10, 5,
    ];
    let mut z = ((h % HEADINGS) * 1_048_576 / HEADINGS) as i32;
    if z >= 524_288 {
        z -= 1_048_576;
    }
    let mut flip = false;
    if z > 262_144 {
        z -= 524_288;
        flip = true;
    } else if z < -262_144 {
        z += 524_288;
        flip = true;
    }
    let (mut x, mut y) = (39797i32, 0i32);
    for (i, a) in ATANS.iter().enumerate() {
        let (xs, ys) = (x >> i, y >> i);
        if z >= 0 {
            x -= ys;
            y += xs;
            z -= a;
        } else {
            x += ys;
            y -= xs;
            z += a;
        }
    }
    if flip {
        (-x, -y)
    } else {
        (x, y)
    }
}

/// WGSL: `distance2_fx`.
#[inline(always)]
pub(crate) fn distance2_fx(px: i32, py: i32, tx: i32, ty: i32) -> i32 {
    let dx = (px - (tx * 65536 + 32768)) >> 8;
    let dy = (py - (ty * 65536 + 32768)) >> 8;
    dx * dx + dy * dy
}

#[inline(always)]
pub(crate) fn distance(x: i32, y: i32, tx: i32, ty: i32) -> f32 {
    let (dx, dy) = (x - tx, y - ty);
    ((dx * dx + dy * dy) as f32).sqrt()
}
