//! Each kernel's bindings struct against the WGSL: field names and order are
//! the module's `@binding` variables as naga parses them, so a struct cannot
//! drift from its shader. Downloads come back by id on both engines.

mod common;
use common::*;
use gridnav::engine::bindings;
use gridnav::engine::recording::{BufferKind, Engine, Recording};
use gridnav::engine::shaders::{Kernel, ShaderDims};

fn dims(agents: u32, maze: bool, turtlebot: bool, h1: u32) -> ShaderDims {
    ShaderDims {
        rays: 3,
        h1,
        h2: 8,
        n_actions: if turtlebot { 2 } else { 4 },
        map_w: 16,
        map_h: 9,
        maze,
        turtlebot,
        target_shown: 0,
        agents,
    }
}

#[test]
fn every_bindings_struct_matches_its_wgsl() {
    // Small and large parameter sets: the parameters sit in a uniform or in storage.
    let cases = [dims(1, false, false, 8), dims(1000, true, true, 64)];
    assert!(cases[0].params_in_uniform() && !cases[1].params_in_uniform());
    for d in cases {
        for kernel in Kernel::ALL {
            let src = kernel.source(&d);
            let module = naga::front::wgsl::parse_str(&src)
                .unwrap_or_else(|e| panic!("{}: {}", kernel.name(), e.emit_to_string(&src)));
            let mut declared: Vec<(u32, u32, String)> = module
                .global_variables
                .iter()
                .filter_map(|(_, g)| {
                    let rb = g.binding.as_ref()?;
                    Some((rb.group, rb.binding, g.name.clone().unwrap_or_default()))
                })
                .collect();
            declared.sort();
            let names: Vec<&str> = bindings::table(kernel).iter().map(|s| s.name).collect();
            assert_eq!(
                declared.len(),
                names.len(),
                "{}: bindings declared vs struct fields",
                kernel.name()
            );
            for (i, ((group, binding, name), field)) in declared.iter().zip(&names).enumerate() {
                assert_eq!(*group, 0, "{}: {name} in group {group}", kernel.name());
                assert_eq!(
                    *binding as usize,
                    i,
                    "{}: bindings are numbered 0.. without gaps",
                    kernel.name()
                );
                assert_eq!(
                    name,
                    field,
                    "{} @binding({binding}): the WGSL declares `{name}`, the struct has `{field}`",
                    kernel.name()
                );
            }
        }
    }
}

#[test]
fn downloads_come_back_by_id_with_their_length_checked() {
    for (mut e, name) in [(cpu(), "cpu"), (gpu(), "gpu")] {
        let e: &mut dyn Engine = &mut *e;
        let a = e.create_buffer("a", 12, BufferKind::Storage).unwrap();
        let b = e.create_buffer("b", 8, BufferKind::Storage).unwrap();
        let mut rec = Recording::default();
        rec.upload(a, &[1u32, 2, 3]);
        rec.upload(b, &[7.5f32, -1.0]);
        // Read back in the other order than made, and one buffer twice.
        let ib = rec.download(b);
        let ia = rec.download(a);
        let ia2 = rec.download(a);
        let mut out = e.run(&rec).unwrap();
        assert_eq!(out.len(), 3, "{name}");
        assert_eq!(out.get::<u32>(ia, 3).unwrap(), [1, 2, 3], "{name}");
        assert_eq!(out.get::<f32>(ib, 2).unwrap(), [7.5, -1.0], "{name}");
        // Buffers round up to 16 bytes: 4 words fit, 5 do not.
        assert_eq!(out.get::<u32>(ia2, 4).unwrap(), [1, 2, 3, 0], "{name}");
        let e5 = out.get::<u32>(ia2, 5).unwrap_err();
        assert!(format!("{e5}").contains("fewer than 5"), "{name}: {e5}");
        assert_eq!(out.take::<u32>(ia, 3).unwrap(), [1, 2, 3], "{name}");
        let again = out.take::<u32>(ia, 3).unwrap_err();
        assert!(
            format!("{again}").contains("already taken"),
            "{name}: {again}"
        );
        // An id of another recording's download is not this run's.
        let mut other = Recording::default();
        other.download(a);
        let foreign = other.download(b);
        let mut out2 = e
            .run(&Recording {
                steps: rec.steps[..3].to_vec(),
            })
            .unwrap();
        let wrong = out2.take::<f32>(foreign, 1).unwrap_err();
        assert!(
            format!("{wrong}").contains("not in this run"),
            "{name}: {wrong}"
        );
    }
}
