// The environment, both dynamics (`grid` and `turtlebot`). Kernels that
// import this declare `envp: EnvParams`, `agents: array<AgentParams, N_AGENTS>`
// and `maps: array<u32>` (per env:
// MAP_WORDS words of free cells, then MAP_WORDS words of cells reachable from
// the start). CPU twin: src/cpu/env.rs.

// The draw numbers (DRAW_*), generator ids (GEN_*), MAX_MAP_ATTEMPTS,
// REACH_ATTEMPTS and HEADINGS come from the prelude (src/engine/consts.rs).

// The maze lattice: cells at even coordinates, walls between them.
const MAZE_W: u32 = (MAP_W + 1u) / 2u;
const MAZE_H: u32 = (MAP_H + 1u) / 2u;

// Agent k's envs are a contiguous block, keyed by their index inside it and by
// the agent's own seed, so agent k of a population draws exactly what a
// single-agent run with that seed draws. A sharded run's engine holds a slice
// of one agent's envs: env_offset makes the key the run-wide env index.
fn env_rand(env: u32, episode: u32, step: u32, draw: u32) -> u32 {
    let agent = env / envp.envs_per_agent;
    let local = env - agent * envp.envs_per_agent + envp.env_offset;
    return rng_u32(agents[agent].seed, local, episode, step, draw);
}

// env_rand's key for (episode, step): map draws share one, hashed once per map.
fn env_key(env: u32, episode: u32, step: u32) -> u32 {
    let agent = env / envp.envs_per_agent;
    let local = env - agent * envp.envs_per_agent + envp.env_offset;
    return rng_key(agents[agent].seed, local, episode, step);
}

fn free_base(env: u32) -> u32 {
    return env * 2u * MAP_WORDS;
}

fn reach_base(env: u32) -> u32 {
    return env * 2u * MAP_WORDS + MAP_WORDS;
}

fn cell_free(env: u32, x: i32, y: i32) -> bool {
    var free = false;
    if x >= 0 && y >= 0 && x < i32(MAP_W) && y < i32(MAP_H) {
        let word = maps[free_base(env) + u32(y) * ROW_WORDS + (u32(x) >> 5u)];
        free = ((word >> (u32(x) & 31u)) & 1u) == 1u;
    }
    return free;
}

// A row as (low 32 cells, high 32 cells); the high word is 0 when MAP_W <= 32.
fn load_row(base: u32, y: u32) -> vec2<u32> {
    var row = vec2<u32>(maps[base + y * ROW_WORDS], 0u);
    if ROW_WORDS == 2u {
        row.y = maps[base + y * ROW_WORDS + 1u];
    }
    return row;
}

fn store_row(base: u32, y: u32, row: vec2<u32>) {
    maps[base + y * ROW_WORDS] = row.x;
    if ROW_WORDS == 2u {
        maps[base + y * ROW_WORDS + 1u] = row.y;
    }
}

// The cells of `free` joined to `seeds` (a subset) along runs towards higher
// bits: adding the seeds carries up each run of free cells from its lowest
// seed and stops at the first blocked cell.
fn fill_up(free: u32, seeds: u32) -> u32 {
    return (((free + seeds) ^ free) | seeds) & free;
}

fn fill_down(free: u32, seeds: u32) -> u32 {
    return reverseBits(fill_up(reverseBits(free), reverseBits(seeds)));
}

// Every free cell of a row joined to a seed by free cells of the row, in a
// fixed number of operations (the high word is 0 when MAP_W <= 32): one pass up
// carrying into the high word, one down carrying into the low one.
fn close_row(free: vec2<u32>, seeds: vec2<u32>) -> vec2<u32> {
    let up_lo = fill_up(free.x, seeds.x);
    let up_hi = fill_up(free.y, seeds.y | (free.y & (up_lo >> 31u)));
    let down_hi = fill_down(free.y, seeds.y);
    let down_lo = fill_down(free.x, seeds.x | (free.x & (down_hi << 31u)));
    return vec2<u32>(up_lo | down_lo, up_hi | down_hi);
}

// The cells x < MAP_W of row word w.
fn row_mask(w: u32) -> u32 {
    let n = min(MAP_W - w * 32u, 32u);
    return select((1u << (n & 31u)) - 1u, 0xFFFFFFFFu, n == 32u);
}

// Bit x & 31 when cell x lies in row word w.
fn cell_bit(w: u32, x: u32) -> u32 {
    return select(0u, 1u << (x & 31u), (x >> 5u) == w);
}

// Four rooms: a wall down column W/2 and one along row H/2, one doorway at a
// random spot in each of the four wall segments between two rooms.
fn generate_rooms(env: u32, episode: u32, attempt: u32) {
    let base = free_base(env);
    let wx = MAP_W / 2u;
    let wy = MAP_H / 2u;
    let key = DRAW_MAP | (attempt << 12u);
    let door_lo = env_rand(env, episode, 0u, key | 0u) % wy;
    let door_hi = wy + 1u + env_rand(env, episode, 0u, key | 1u) % (MAP_H - wy - 1u);
    let door_l = env_rand(env, episode, 0u, key | 2u) % wx;
    let door_r = wx + 1u + env_rand(env, episode, 0u, key | 3u) % (MAP_W - wx - 1u);
    for (var y = 0u; y < MAP_H; y++) {
        for (var w = 0u; w < ROW_WORDS; w++) {
            // Row wy is wall but for its two doorways; column wx is wall but
            // for its two (and is blocked where the walls cross).
            var bits = row_mask(w) & ~cell_bit(w, wx);
            if y == wy {
                bits = cell_bit(w, door_l) | cell_bit(w, door_r);
            } else if y == door_lo || y == door_hi {
                bits = row_mask(w);
            }
            maps[base + y * ROW_WORDS + w] = bits;
        }
    }
}

fn set_free(env: u32, x: u32, y: u32) {
    let i = free_base(env) + y * ROW_WORDS + (x >> 5u);
    maps[i] = maps[i] | (1u << (x & 31u));
}

// A random depth-first maze: lattice cells at even coordinates, carved from
// (0,0) with an explicit stack; every free cell is reachable by construction.
fn generate_maze(env: u32, episode: u32, attempt: u32) {
    for (var i = 0u; i < MAP_WORDS; i++) {
        maps[free_base(env) + i] = 0u;
    }
    // MAZE_STACK (the prelude) is MAZE_W * MAZE_H when the maze is built in, else 1.
    var stack: array<u32, MAZE_STACK>;
    var top = 1u;
    stack[0] = 0u;
    set_free(env, 0u, 0u);
    var draw = 0u;
    // Each pass carves one new lattice cell or steps back one.
    for (var round = 0u; round < 2u * MAZE_W * MAZE_H && top > 0u; round++) {
        let c = stack[top - 1u];
        let cx = i32(c % MAZE_W);
        let cy = i32(c / MAZE_W);
        var options: array<u32, 4>;
        var n = 0u;
        for (var d = 0u; d < 4u; d++) {
            let nx = cx + select(0, select(-1, 1, d == 0u), d < 2u);
            let ny = cy + select(0, select(-1, 1, d == 2u), d >= 2u);
            if nx >= 0 && ny >= 0 && nx < i32(MAZE_W) && ny < i32(MAZE_H) && !cell_free(env, 2 * nx, 2 * ny) {
                options[n] = d;
                n++;
            }
        }
        if n == 0u {
            top -= 1u;
        } else {
            let d = options[env_rand(env, episode, 0u, DRAW_MAP | (attempt << 12u) | draw) % n];
            draw++;
            let dx = select(0, select(-1, 1, d == 0u), d < 2u);
            let dy = select(0, select(-1, 1, d == 2u), d >= 2u);
            set_free(env, u32(2 * cx + dx), u32(2 * cy + dy));
            set_free(env, u32(2 * (cx + dx)), u32(2 * (cy + dy)));
            stack[top] = u32(cx + dx) + u32(cy + dy) * MAZE_W;
            top++;
        }
    }
}

// One of the map file's maps (the kernel binds them as map_bank), drawn at random.
fn generate_file(env: u32, episode: u32, attempt: u32) {
    let m = env_rand(env, episode, 0u, DRAW_MAP | (attempt << 12u)) % envp.file_maps;
    for (var i = 0u; i < MAP_WORDS; i++) {
        maps[free_base(env) + i] = map_bank[m * MAP_WORDS + i];
    }
}

// The free cells among the 32 of row word w of a random map: cell c is blocked
// when its draw DRAW_MAP | attempt << 12 | c falls below the density, eight
// draws a pass (cells past the row are drawn too, and masked off).
fn random_word(key: u32, attempt: u32, y: u32, w: u32) -> u32 {
    let draw = vec4<u32>(DRAW_MAP | (attempt << 12u));
    let density = vec4<f32>(envp.density);
    var bits = 0u;
    for (var q = 0u; q < 32u; q += 8u) {
        let cells = vec4<u32>(y * MAP_W + w * 32u + q) + vec4<u32>(0u, 1u, 2u, 3u);
        let lo = unit_f32x4(pcg_hash4(vec4<u32>(key) ^ (draw | cells)));
        let hi = unit_f32x4(pcg_hash4(vec4<u32>(key) ^ (draw | (cells + 4u))));
        let b = select(vec4<u32>(0u), vec4<u32>(1u, 2u, 4u, 8u), lo >= density)
            | select(vec4<u32>(0u), vec4<u32>(16u, 32u, 64u, 128u), hi >= density);
        bits |= (b.x | b.y | b.z | b.w) << q;
    }
    return bits;
}

// The generator's map for this attempt, or the open map as the fallback.
fn generate_free(env: u32, episode: u32, attempt: u32, fallback: bool) {
    if envp.generator == GEN_FILE && envp.file_maps > 0u && !fallback {
        generate_file(env, episode, attempt);
        return;
    }
    if envp.generator == GEN_ROOMS && !fallback {
        generate_rooms(env, episode, attempt);
        return;
    }
    if MAZE_STACK > 1u && envp.generator == GEN_MAZE && !fallback {
        generate_maze(env, episode, attempt);
        return;
    }
    let base = free_base(env);
    let random = envp.generator == GEN_RANDOM && !fallback;
    let key = env_key(env, episode, 0u);
    for (var y = 0u; y < MAP_H; y++) {
        for (var w = 0u; w < ROW_WORDS; w++) {
            var bits = row_mask(w);
            if random {
                bits &= random_word(key, attempt, y, w);
                // The start is always free.
                bits |= select(0u, 1u, y == 0u && w == 0u);
            }
            maps[base + y * ROW_WORDS + w] = bits;
        }
    }
}

// Every free cell reachable; returns (reachable, free) cell counts.
fn reach_all_free(env: u32) -> vec2<u32> {
    var count = 0u;
    for (var i = 0u; i < MAP_WORDS; i++) {
        let bits = maps[free_base(env) + i];
        maps[reach_base(env) + i] = bits;
        count += countOneBits(bits);
    }
    return vec2<u32>(count);
}

// Flood fill from (0,0) over free cells, row by row until nothing changes;
// returns (reachable, free) cell counts, the start among the reachable.
fn flood_reach(env: u32) -> vec2<u32> {
    let fb = free_base(env);
    let rb = reach_base(env);
    for (var y = 0u; y < MAP_H; y++) {
        store_row(rb, y, vec2<u32>(0u));
    }
    store_row(rb, 0u, vec2<u32>(1u, 0u) & load_row(fb, 0u));
    var changed = true;
    // A sweep moves the front at least one cell, so MAP_W * MAP_H sweeps always suffice.
    for (var sweep = 0u; sweep < MAP_W * MAP_H && changed; sweep++) {
        changed = false;
        for (var i = 0u; i < 2u * MAP_H; i++) {
            // Down the rows, then back up.
            let y = select(2u * MAP_H - 1u - i, i, i < MAP_H);
            let free = load_row(fb, y);
            let old = load_row(rb, y);
            var seeds = old;
            if y > 0u {
                seeds |= load_row(rb, y - 1u);
            }
            if y + 1u < MAP_H {
                seeds |= load_row(rb, y + 1u);
            }
            let row = close_row(free, seeds & free);
            if any(row != old) {
                store_row(rb, y, row);
                changed = true;
            }
        }
    }
    var count = vec2<u32>(0u);
    for (var i = 0u; i < MAP_WORDS; i++) {
        count += vec2<u32>(countOneBits(maps[rb + i]), countOneBits(maps[fb + i]));
    }
    return count;
}

// A map is kept when a target can be drawn (another cell is reachable) and the
// start's region holds at least min_reachable of the free cells (envp.min_reach
// is that fraction in 1/65536: the test is exact integer arithmetic).
fn map_accepted(cells: vec2<u32>) -> bool {
    return cells.x > 1u && cells.x * 65536u >= envp.min_reach * cells.y;
}

// A uniformly random reachable cell other than the robot's.
fn draw_target(s: ptr<function, EnvState>, env: u32, key_step: u32) {
    let rb = reach_base(env);
    var count = 0u;
    for (var i = 0u; i < MAP_WORDS; i++) {
        count += countOneBits(maps[rb + i]);
    }
    count -= 1u;
    let u = unit_f32(env_rand(env, (*s).episode, key_step, DRAW_TARGET));
    var k = min(u32(u * f32(count)), count - 1u);
    let robot_word = u32((*s).y) * ROW_WORDS + (u32((*s).x) >> 5u);
    var found = false;
    for (var i = 0u; i < MAP_WORDS && !found; i++) {
        var bits = maps[rb + i];
        if i == robot_word {
            bits &= ~(1u << (u32((*s).x) & 31u));
        }
        let c = countOneBits(bits);
        if k < c {
            for (var j = 0u; j < k; j++) {
                bits &= bits - 1u;
            }
            let x = (i % ROW_WORDS) * 32u + firstTrailingBit(bits);
            (*s).tx = i32(x);
            (*s).ty = i32(i / ROW_WORDS);
            found = true;
        } else {
            k -= c;
        }
    }
    (*s).target_age = 0u;
}

// A new episode: new map, robot at the start, new target, accumulators cleared.
fn env_reset(s: ptr<function, EnvState>, env: u32, episode: u32) {
    (*s).x = 0;
    (*s).y = 0;
    // turtlebot: the centre of cell (0,0), facing +x.
    (*s).px = 32768;
    (*s).py = 32768;
    (*s).heading = 0u;
    (*s).episode = episode;
    (*s).step = 0u;
    (*s).targets = 0u;
    (*s).collisions = 0u;
    (*s).ret = 0.0;
    // min_reachable = 0 keeps the generator as it was before the setting:
    // 16 maps drawn for a reachable target at most.
    let attempts = select(MAX_MAP_ATTEMPTS, REACH_ATTEMPTS, envp.min_reach > 0u);
    var accepted = false;
    for (var attempt = 0u; attempt <= attempts && !accepted; attempt++) {
        // After `attempts` maps, the open map: fully connected, always accepted.
        let fallback = attempt == attempts;
        generate_free(env, episode, attempt, fallback);
        // A maze is connected by construction; a flood fill through its
        // corridors would take a sweep per turn.
        if MAZE_STACK > 1u && envp.generator == GEN_MAZE && !fallback {
            accepted = map_accepted(reach_all_free(env));
        } else {
            accepted = map_accepted(flood_reach(env));
        }
    }
    draw_target(s, env, 0u);
}

// cos and sin of heading h (1/3600 turns) in 16.16 fixed point, by 16 CORDIC
// rotations in integers: the same bits on every backend.
fn direction(h: u32) -> vec2<i32> {
    var atans = array<i32, 16>(131072, 77376, 40884, 20753, 10417, 5213, 2607, 1304, 652, 326, 163, 81, 41, 20, 10, 5);
    // The angle in 1/2^20 turns, folded into [-1/4, 1/4] turn.
    var z = i32((h % HEADINGS) * 1048576u / HEADINGS);
    if z >= 524288 {
        z -= 1048576;
    }
    var flip = false;
    if z > 262144 {
        z -= 524288;
        flip = true;
    } else if z < -262144 {
        z += 524288;
        flip = true;
    }
    // 1/K of the 16 rotations, 0.60725, in 16.16.
    var x = 39797;
    var y = 0;
    for (var i = 0u; i < 16u; i++) {
        let xs = x >> i;
        let ys = y >> i;
        if z >= 0 {
            x -= ys;
            y += xs;
            z -= atans[i];
        } else {
            x += ys;
            y -= xs;
            z += atans[i];
        }
    }
    if flip {
        x = -x;
        y = -y;
    }
    return vec2<i32>(x, y);
}

// turtlebot: target offset (dx / W, dy / H), cos and sin of the heading, then
// rays relative to the heading, marched in half-cell steps from the position.
fn observe_turtlebot(s: EnvState, env: u32, obs: ptr<function, array<f32, OBS_DIM>>) {
    (*obs)[0] = f32(s.tx * 65536 + 32768 - s.px) * envp.inv_wfx;
    (*obs)[1] = f32(s.ty * 65536 + 32768 - s.py) * envp.inv_hfx;
    let d = direction(s.heading);
    (*obs)[2] = f32(d.x) * (1.0 / 65536.0);
    (*obs)[3] = f32(d.y) * (1.0 / 65536.0);
    for (var r = 0u; r < RAYS; r++) {
        let half = direction(s.heading + r * HEADINGS / max(RAYS, 1u)) / vec2<i32>(2, 2);
        var hit = envp.ray_steps;
        var blocked = false;
        for (var k = 1u; k <= envp.ray_steps && !blocked; k++) {
            let px = s.px + i32(k) * half.x;
            let py = s.py + i32(k) * half.y;
            blocked = !cell_free(env, px >> 16u, py >> 16u);
            hit = select(hit, k, blocked);
        }
        (*obs)[4u + r] = f32(hit) * envp.inv_ray;
    }
}

// grid: position and target, each (x / (W - 1), y / (H - 1)), then the rays.
fn observe_grid(s: EnvState, env: u32, obs: ptr<function, array<f32, OBS_DIM>>) {
    (*obs)[0] = f32(s.x) * envp.inv_w1;
    (*obs)[1] = f32(s.y) * envp.inv_h1;
    (*obs)[2] = f32(s.tx) * envp.inv_w1;
    (*obs)[3] = f32(s.ty) * envp.inv_h1;
    // Rays march in half-cell steps in 16.16 fixed point from the cell centre,
    // so readings are exact on every backend.
    let cx = s.x * 65536 + 32768;
    let cy = s.y * 65536 + 32768;
    for (var r = 0u; r < RAYS; r++) {
        let d = envp.ray_dir[r];
        var hit = envp.ray_steps;
        var blocked = false;
        for (var k = 1u; k <= envp.ray_steps && !blocked; k++) {
            let px = cx + i32(k) * d.x;
            let py = cy + i32(k) * d.y;
            blocked = !cell_free(env, px >> 16u, py >> 16u);
            hit = select(hit, k, blocked);
        }
        (*obs)[4u + r] = f32(hit) * envp.inv_ray;
    }
}

// env.target_shown = k: past the first k observations after a target is
// drawn its two coordinates (the grid's position, the turtlebot's offset)
// read -1, and the last feature says which: 1 shown, 0 hidden. Zero is a
// coordinate, so the flag is what tells a hidden target from one at 0.
fn hide_target(s: EnvState, obs: ptr<function, array<f32, OBS_DIM>>) {
    let shown = s.target_age < TARGET_SHOWN;
    let at = select(2u, 0u, TURTLEBOT == 1u);
    if !shown {
        (*obs)[at] = -1.0;
        (*obs)[at + 1u] = -1.0;
    }
    (*obs)[OBS_DIM - 1u] = select(0.0, 1.0, shown);
}

fn observe(s: EnvState, env: u32, obs: ptr<function, array<f32, OBS_DIM>>) {
    if TURTLEBOT == 1u {
        observe_turtlebot(s, env, obs);
    } else {
        observe_grid(s, env, obs);
    }
    if TARGET_SHOWN > 0u {
        hide_target(s, obs);
    }
}

fn distance(x: i32, y: i32, tx: i32, ty: i32) -> f32 {
    let dx = x - tx;
    let dy = y - ty;
    return sqrt(f32(dx * dx + dy * dy));
}

struct StepResult {
    reward: f32,
    truncated: bool,
}

// The reward and the counters of a step, either dynamics; a reached target is redrawn.
fn finish_step(s: ptr<function, EnvState>, env: u32, moved: bool, reached: bool, d_before: f32, d_after: f32) -> StepResult {
    let a = agents[env / envp.envs_per_agent];
    var reward = a.progress * (d_before - d_after) - a.step_cost;
    reward -= select(a.collision, 0.0, moved);
    reward += select(0.0, a.goal, reached);
    (*s).ret += reward;
    (*s).targets += u32(reached);
    (*s).collisions += u32(!moved);
    (*s).step += 1u;
    // Counted only where it is read, so that the state of an env that
    // always shows its target stays as it was without the setting.
    if TARGET_SHOWN > 0u {
        (*s).target_age += 1u;
    }
    if reached {
        draw_target(s, env, (*s).step);
    }
    return StepResult(reward, (*s).step >= envp.max_steps);
}

// Squared distance from a 16.16 position to the centre of cell (tx, ty), in (1/256 cell)^2.
fn distance2_fx(px: i32, py: i32, tx: i32, ty: i32) -> i32 {
    let dx = (px - (tx * 65536 + 32768)) >> 8u;
    let dy = (py - (ty * 65536 + 32768)) >> 8u;
    return dx * dx + dy * dy;
}

// One step of `turtlebot` dynamics: 0 turns left, 1 right, then the robot
// moves `speed` forward. A move that would leave the world or touch a blocked
// cell does not happen: the robot takes a uniformly random heading and counts
// a collision. A move is at most one cell, so the cells its segment can cross
// are its start, its end and the two beside both; all four must be free, and
// no move slips through a corner between two blocked cells.
fn env_step_turtlebot(s: ptr<function, EnvState>, env: u32, action: u32) -> StepResult {
    let h = select((*s).heading + HEADINGS - envp.turn_units % HEADINGS, (*s).heading + envp.turn_units, action == 0u) % HEADINGS;
    let d = direction(h);
    let p0 = vec2<i32>((*s).px, (*s).py);
    let p1 = p0 + vec2<i32>((d.x * envp.speed_q) >> 12u, (d.y * envp.speed_q) >> 12u);
    let c0 = vec2<i32>(p0.x >> 16u, p0.y >> 16u);
    let c1 = vec2<i32>(p1.x >> 16u, p1.y >> 16u);
    let moved = cell_free(env, c1.x, c1.y) && cell_free(env, c1.x, c0.y) && cell_free(env, c0.x, c1.y);
    let u = env_rand(env, (*s).episode, (*s).step, DRAW_TURN);
    let d_before = sqrt(f32(distance2_fx(p0.x, p0.y, (*s).tx, (*s).ty))) * (1.0 / 256.0);
    if moved {
        (*s).px = p1.x;
        (*s).py = p1.y;
        (*s).heading = h;
    } else {
        (*s).heading = u % HEADINGS;
    }
    (*s).x = (*s).px >> 16u;
    (*s).y = (*s).py >> 16u;
    let r2 = distance2_fx((*s).px, (*s).py, (*s).tx, (*s).ty);
    return finish_step(s, env, moved, r2 <= envp.goal_r2, d_before, sqrt(f32(r2)) * (1.0 / 256.0));
}

// One step of `grid` dynamics: 0 up, 1 down, 2 left, 3 right.
fn env_step(s: ptr<function, EnvState>, env: u32, action: u32) -> StepResult {
    if TURTLEBOT == 1u {
        return env_step_turtlebot(s, env, action);
    }
    let x0 = (*s).x;
    let y0 = (*s).y;
    let dx = select(0, select(-1, 1, action == 3u), action >= 2u);
    let dy = select(0, select(-1, 1, action == 0u), action < 2u);
    let moved = cell_free(env, x0 + dx, y0 + dy);
    (*s).x = select(x0, x0 + dx, moved);
    (*s).y = select(y0, y0 + dy, moved);
    let reached = (*s).x == (*s).tx && (*s).y == (*s).ty;
    let d_before = distance(x0, y0, (*s).tx, (*s).ty);
    let d_after = distance((*s).x, (*s).y, (*s).tx, (*s).ty);
    return finish_step(s, env, moved, reached, d_before, d_after);
}

// At a truncation: count the episode (unless it is the shortened first one) and start the next.
fn env_finish_episode(s: ptr<function, EnvState>, env: u32, stats: ptr<function, EpisodeStats>) {
    if (*s).counted == 1u {
        (*stats).episodes += 1u;
        (*stats).targets += (*s).targets;
        (*stats).collisions += (*s).collisions;
        (*stats).ret += (*s).ret;
    }
    env_reset(s, env, (*s).episode + 1u);
    (*s).counted = 1u;
}
