//! Every kernel parses and validates with naga (no adapter needed), for
//! several network and map sizes; every host struct matches naga's layout of
//! its WGSL twin.

use gridnav::layout::*;
use gridnav::shaders::{Binding, Kernel, ShaderDims};
use naga::valid::{Capabilities, ValidationFlags, Validator};

fn dims_cases() -> Vec<ShaderDims> {
    vec![
        ShaderDims {
            rays: 8,
            h1: 8,
            h2: 8,
            n_actions: 4,
            map_w: 16,
            map_h: 16,
            maze: false,
            turtlebot: false,
            agents: 1,
        },
        ShaderDims {
            rays: 0,
            h1: 1,
            h2: 3,
            n_actions: 4,
            map_w: 4,
            map_h: 7,
            maze: false,
            turtlebot: false,
            agents: 1,
        },
        ShaderDims {
            rays: 16,
            h1: 64,
            h2: 64,
            n_actions: 4,
            map_w: 64,
            map_h: 64,
            maze: true,
            turtlebot: false,
            agents: 3,
        },
        ShaderDims {
            rays: 5,
            h1: 33,
            h2: 17,
            n_actions: 4,
            map_w: 33,
            map_h: 5,
            maze: false,
            turtlebot: false,
            agents: 7,
        },
    ]
}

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
    for d in dims_cases() {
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
                kernel.bindings().len(),
                "{} binding count",
                kernel.name()
            );
            // Each binding is declared as the engines bind it.
            for (_, g) in module.global_variables.iter() {
                let Some(rb) = &g.binding else { continue };
                let want = match kernel.bindings()[rb.binding as usize] {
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
    for d in dims_cases() {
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
            bytes <= gridnav::shaders::GRAD_WORKGROUP_BYTES,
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
    let d = dims_cases()[0];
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
            dynamics,
            turn_units,
            speed_q,
            goal_r2,
            inv_wfx,
            inv_hfx,
            file_maps,
            _pad0,
            _pad1,
            _pad2,
            ray_dir
        ]
    );
    check_struct!(
        &module,
        EnvState,
        [x, y, tx, ty, episode, step, counted, targets, collisions, ret, px, py, heading, _pad0]
    );
    check_struct!(
        &module,
        EpisodeStats,
        [episodes, targets, collisions, ret, steps, _pad0, _pad1, _pad2]
    );
    check_struct!(&module, StepRange, [t_begin, t_end, greedy, _pad1]);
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
            _pad0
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
