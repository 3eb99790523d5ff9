//! Every kernel parses and validates with naga (no adapter needed), for
//! several network and map sizes; every host struct matches naga's layout of
//! its WGSL twin.

mod common;

use gridnav::engine::bindings::{self, Binding};
use gridnav::engine::layout::*;
use gridnav::engine::shaders::{Kernel, ShaderDims};
use naga::valid::{Capabilities, ValidationFlags, Validator};

fn parse(kernel: Kernel, d: &ShaderDims) -> naga::Module {
    let src = kernel.source(d);
    naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| {
        panic!(
            "{} ({d:?}) does not parse:\n{}",
            kernel.name(),
            e.emit_to_string(&src)
        )
    })
}

#[test]
fn every_kernel_validates() {
    for d in common::dims::odd_sizes() {
        for kernel in Kernel::ALL {
            let module = parse(kernel, &d);
            let info = Validator::new(ValidationFlags::all(), Capabilities::default())
                .validate(&module)
                .unwrap_or_else(|e| panic!("{} ({d:?}) does not validate: {e:?}", kernel.name()));
            drop(info);
            let ep = module
                .entry_points
                .iter()
                .find(|e| e.name == "main")
                .expect("entry point main");
            assert_eq!(
                ep.workgroup_size[0],
                kernel.workgroup_size(),
                "{} workgroup size",
                kernel.name()
            );
            let n_bindings = module
                .global_variables
                .iter()
                .filter(|(_, g)| g.binding.is_some())
                .count();
            assert_eq!(
                n_bindings,
                bindings::table(kernel).len(),
                "{} binding count",
                kernel.name()
            );
            // Each binding is declared as the engines bind it.
            for (_, g) in module.global_variables.iter() {
                let Some(rb) = &g.binding else { continue };
                let want = match bindings::table(kernel)[rb.binding as usize].binding {
                    Binding::Params if d.params_in_uniform() => Binding::Uniform,
                    Binding::Params => Binding::ReadOnly,
                    b => b,
                };
                let got = match g.space {
                    naga::AddressSpace::Uniform => Binding::Uniform,
                    naga::AddressSpace::Storage { access } => {
                        if access.contains(naga::StorageAccess::STORE) {
                            Binding::ReadWrite
                        } else {
                            Binding::ReadOnly
                        }
                    }
                    other => panic!("{}: binding in {other:?}", kernel.name()),
                };
                assert_eq!(
                    got,
                    want,
                    "{} binding {} ({d:?})",
                    kernel.name(),
                    rb.binding
                );
            }
        }
    }
}

#[test]
fn grad_workgroup_memory_fits_the_webgpu_minimum() {
    for d in common::dims::odd_sizes() {
        let module = parse(Kernel::Grad, &d);
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap();
        let bytes: u32 = module
            .global_variables
            .iter()
            .filter(|(_, g)| g.space == naga::AddressSpace::WorkGroup)
            .map(|(_, g)| layouter[g.ty].size)
            .sum();
        assert!(
            bytes <= gridnav::engine::shaders::GRAD_WORKGROUP_BYTES,
            "{d:?}: {bytes} bytes of workgroup memory"
        );
        assert!(d.grad_block() >= 1);
    }
}

/// (name, size, [(field, offset)]) of a WGSL struct as naga lays it out.
fn wgsl_struct(module: &naga::Module, name: &str) -> (u32, Vec<(String, u32)>) {
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    for (handle, ty) in module.types.iter() {
        if ty.name.as_deref() == Some(name) {
            if let naga::TypeInner::Struct { members, span } = &ty.inner {
                assert_eq!(*span, layouter[handle].size);
                return (
                    *span,
                    members
                        .iter()
                        .map(|m| (m.name.clone().unwrap(), m.offset))
                        .collect(),
                );
            }
        }
    }
    panic!("no struct {name} in the WGSL")
}

macro_rules! check_struct {
    ($module:expr, $ty:ty, [$($field:ident),* $(,)?]) => {{
        let (size, fields) = wgsl_struct($module, stringify!($ty));
        assert_eq!(size as usize, std::mem::size_of::<$ty>(), "size of {}", stringify!($ty));
        let host: Vec<(String, u32)> = vec![$((stringify!($field).to_string(), std::mem::offset_of!($ty, $field) as u32)),*];
        assert_eq!(fields, host, "fields and offsets of {}", stringify!($ty));
    }};
}

#[test]
fn host_structs_match_naga_layout() {
    let d = common::dims::odd_sizes()[0];
    let module = parse(Kernel::Rollout, &d);
    check_struct!(
        &module,
        EnvParams,
        [
            n_envs,
            envs_per_agent,
            rollout_len,
            generator,
            max_steps,
            density,
            inv_w1,
            inv_h1,
            inv_ray,
            ray_steps,
            turn_units,
            speed_q,
            goal_r2,
            inv_wfx,
            inv_hfx,
            file_maps,
            min_reach,
            env_offset,
            _pad2,
            _pad3,
            ray_dir
        ]
    );
    check_struct!(
        &module,
        EnvState,
        [
            x, y, tx, ty, episode, step, counted, targets, collisions, ret, px, py, heading,
            target_age
        ]
    );
    check_struct!(
        &module,
        EpisodeStats,
        [episodes, targets, collisions, ret, steps, _pad0, _pad1, _pad2]
    );
    check_struct!(&module, StepRange, [t_begin, t_end, greedy, obs_after]);
    check_struct!(&module, ActParams, [n_obs, greedy, _pad0, _pad1]);
    check_struct!(
        &parse(Kernel::GruForward, &d),
        GruParams,
        [n_envs, t_begin, t_end, _pad0]
    );
    check_struct!(
        &module,
        Transition,
        [action, logp, value, reward, flags, boot_value]
    );
    check_struct!(
        &module,
        GaeParams,
        [n_envs, rollout_len, envs_per_agent, bootstrap_truncation]
    );
    check_struct!(
        &module,
        GradParams,
        [
            agents,
            mb_start,
            mb_size,
            mb_index,
            n_blocks,
            loss,
            norm_adv,
            clip_vloss,
            inv_mb,
            batch,
            minibatches,
            n_envs,
            envs_per_agent,
            _pad0,
            _pad1
        ]
    );
    check_struct!(
        &module,
        AgentParams,
        [
            seed, gamma, lambda, clip_coef, vf_coef, ent_coef, progress, step_cost, collision,
            goal, _pad0, _pad1
        ]
    );
}

/// The recurrent network's offsets in shared/layout.wgsl, as naga evaluates
/// them, are its twin's (`cpu::gru::GruLayout`), and the prelude's GRU_P is
/// its parameter count.
#[test]
fn gru_offsets_are_the_twins() {
    use gridnav::cpu::gru::GruLayout;
    for d in common::dims::odd_sizes() {
        let consts = u32_consts(&parse(Kernel::GruBackward, &d));
        let l = GruLayout::of_dims(&d);
        assert_eq!(d.gru_params() as usize, l.n_params(), "{d:?}");
        for (name, want) in [
            ("G_ROWS", 3 * l.h2),
            ("G_ENC_W", l.encoder_weight()),
            ("G_ENC_B", l.encoder_bias()),
            ("G_W_IH", l.weight_ih()),
            ("G_W_HH", l.weight_hh()),
            ("G_B_IH", l.bias_ih()),
            ("G_B_HH", l.bias_hh()),
            ("G_HEAD_W", l.head_weight()),
            ("G_HEAD_B", l.head_bias()),
            ("GRU_P", l.n_params()),
        ] {
            let got = consts.iter().find(|(n, _)| n == name);
            assert_eq!(got.map(|c| c.1), Some(want as u64), "{name} at {d:?}");
        }
    }
}

/// The prelude's constants as naga parses them: (name, value), sorted.
fn prelude_consts(d: &ShaderDims) -> Vec<(String, u64)> {
    let src = d.prelude();
    let module = naga::front::wgsl::parse_str(&src)
        .unwrap_or_else(|e| panic!("the prelude does not parse:\n{}", e.emit_to_string(&src)));
    u32_consts(&module)
}

/// A module's constants, each a u32 naga evaluated: (name, value), sorted.
fn u32_consts(module: &naga::Module) -> Vec<(String, u64)> {
    let mut out: Vec<(String, u64)> = module
        .constants
        .iter()
        .map(|(_, c)| {
            let name = c.name.clone().expect("a named constant");
            match module.global_expressions[c.init] {
                naga::Expression::Literal(naga::Literal::U32(v)) => (name, v as u64),
                ref other => panic!("constant {name} is {other:?}, not a u32 literal"),
            }
        })
        .collect();
    out.sort();
    out
}

/// What the prelude must say for `d`: every size and every shared constant,
/// each read from the Rust item it stands for.
fn expected_prelude(d: &ShaderDims) -> Vec<(String, u64)> {
    use gridnav::engine::consts::*;
    let maze_stack = if d.maze {
        d.map_w.div_ceil(2) * d.map_h.div_ceil(2)
    } else {
        1
    };
    let mut v: Vec<(String, u64)> = [
        ("OBS_DIM", d.obs_dim() as u64),
        ("RAYS", d.rays as u64),
        ("H1", d.h1 as u64),
        ("H2", d.h2 as u64),
        ("N_ACT", d.n_actions as u64),
        ("MAP_W", d.map_w as u64),
        ("MAP_H", d.map_h as u64),
        ("GRAD_BLOCK", d.grad_block() as u64),
        ("GRAD_STAGE", d.grad_stage() as u64),
        ("N_AGENTS", d.agents as u64),
        (
            "PARAM_VEC4S",
            (d.agents * d.agent_params()).div_ceil(4) as u64,
        ),
        ("TURTLEBOT", d.turtlebot as u64),
        ("TARGET_SHOWN", d.target_shown as u64),
        ("MAZE_STACK", maze_stack as u64),
        ("ROW_WORDS", d.row_words() as u64),
        ("MAP_WORDS", d.map_words() as u64),
        ("ACTOR_P", d.actor_params() as u64),
        ("CRITIC_P", d.critic_params() as u64),
        ("AGENT_P", d.agent_params() as u64),
        ("GRAD_ROW", d.grad_row() as u64),
        ("GRU_P", d.gru_params() as u64),
        ("FLAG_TERMINATED", FLAG_TERMINATED as u64),
        ("FLAG_TRUNCATED", FLAG_TRUNCATED as u64),
        ("LOSS_A2C", LOSS_A2C as u64),
        ("LOSS_PPO", LOSS_PPO as u64),
        ("STAT_ACTOR_LOSS", STAT_ACTOR_LOSS as u64),
        ("STAT_CRITIC_LOSS", STAT_CRITIC_LOSS as u64),
        ("STAT_ENTROPY", STAT_ENTROPY as u64),
        ("STAT_APPROX_KL", STAT_APPROX_KL as u64),
        ("STAT_CLIP_FRAC", STAT_CLIP_FRAC as u64),
        ("N_STATS", N_STATS as u64),
        ("GEN_OPEN", GEN_OPEN as u64),
        ("GEN_RANDOM", GEN_RANDOM as u64),
        ("GEN_ROOMS", GEN_ROOMS as u64),
        ("GEN_MAZE", GEN_MAZE as u64),
        ("GEN_FILE", GEN_FILE as u64),
        ("MAX_MAP_ATTEMPTS", MAX_MAP_ATTEMPTS as u64),
        ("REACH_ATTEMPTS", REACH_ATTEMPTS as u64),
        ("DRAW_MAP", DRAW_MAP as u64),
        ("DRAW_TARGET", DRAW_TARGET as u64),
        ("DRAW_ACTION", DRAW_ACTION as u64),
        ("DRAW_OFFSET", DRAW_OFFSET as u64),
        ("DRAW_TURN", DRAW_TURN as u64),
        ("HEADINGS", HEADINGS as u64),
        ("ENV_THREADS", ENV_THREADS as u64),
        ("GRAD_THREADS", GRAD_THREADS as u64),
        ("REDUCE_THREADS", REDUCE_THREADS as u64),
        ("SCAN_THREADS", SCAN_THREADS as u64),
        ("ADV_STATS_THREADS", ADV_STATS_THREADS as u64),
        ("EV_THREADS", EV_THREADS as u64),
        ("EV_GROUPS", EV_GROUPS as u64),
    ]
    .into_iter()
    .map(|(n, v)| (n.to_string(), v))
    .collect();
    v.sort();
    v
}

#[test]
fn the_prelude_carries_the_rust_values() {
    for d in common::dims::odd_sizes() {
        assert_eq!(prelude_consts(&d), expected_prelude(&d), "{d:?}");
        let prelude = d.prelude();
        for kernel in Kernel::ALL {
            assert!(
                kernel.source(&d).starts_with(&prelude),
                "{} does not start with the prelude",
                kernel.name()
            );
        }
    }
}

/// `file:line: NAME` for each `const NAME` in `src` that the prelude defines.
fn redefinitions(file: &str, src: &str, prelude: &[(String, u64)]) -> Vec<String> {
    let mut found = Vec::new();
    for (i, line) in src.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        for decl in code.split(';') {
            let Some(rest) = decl.trim_start().strip_prefix("const ") else {
                continue;
            };
            let name: String = rest
                .trim_start()
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            if prelude.iter().any(|(n, _)| *n == name) {
                found.push(format!("{file}:{}: {name}", i + 1));
            }
        }
    }
    found
}

#[test]
fn the_redefinition_check_finds_a_copy() {
    let prelude = prelude_consts(&common::dims::odd_sizes()[0]);
    let src = "// const LOSS_PPO: u32 = 1u; is only a comment\nconst LOSS_PPO: u32 = 1u;\nfn f() {\n    const N_STATS = 5u;\n}\nconst OWN: u32 = 2u;\n";
    assert_eq!(
        redefinitions("x.wgsl", src, &prelude),
        ["x.wgsl:2: LOSS_PPO", "x.wgsl:4: N_STATS"]
    );
}

#[test]
fn no_shader_defines_a_constant_the_prelude_emits() {
    let prelude = prelude_consts(&common::dims::odd_sizes()[0]);
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut dirs = vec![root.clone()];
    let (mut files, mut found) = (0, Vec::new());
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                dirs.push(path);
            } else if path.extension().is_some_and(|e| e == "wgsl") {
                let name = path.strip_prefix(&root).unwrap().display().to_string();
                found.extend(redefinitions(
                    &name,
                    &std::fs::read_to_string(&path).unwrap(),
                    &prelude,
                ));
                files += 1;
            }
        }
    }
    assert!(
        files > Kernel::ALL.len(),
        "found only {files} WGSL files under {root:?}"
    );
    assert!(
        found.is_empty(),
        "defined in src/consts.rs or src/shaders.rs and emitted by the prelude:\n{}",
        found.join("\n")
    );
}
