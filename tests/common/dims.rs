//! The network and map sizes the shader tests build every kernel at.

use gridnav::engine::shaders::ShaderDims;

/// Odd sizes: a one-unit layer, non-square maps, widths that are not a
/// multiple of 32, 16 rays, the largest network, observation and map, small
/// populations, targets shown for 3 steps and for 1.
pub fn odd_sizes() -> Vec<ShaderDims> {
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
            target_shown: 0,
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
            target_shown: 0,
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
            target_shown: 3,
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
            target_shown: 1,
            agents: 7,
        },
    ]
}

/// The sizes configs produce, through `Config::shader_dims`: both dynamics,
/// every generator, rays 0 and 8, hidden 8-8 and 64-64, the default and the
/// largest map, and populations of 1, 3 and `MAX_AGENTS` agents (the last
/// puts every network's parameters in a storage buffer, 1 and 3 keep the
/// small ones in a uniform); then both dynamics with the target shown for 3 steps. Each comes with the overrides that made it;
/// configs that give the same sizes (the generators other than the maze
/// build the same kernels) are listed once, their overrides joined by " | ".
pub fn config_sizes() -> Vec<(String, ShaderDims)> {
    let map_file = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/two-maps.txt");
    let mut out: Vec<(String, ShaderDims)> = Vec::new();
    for dynamics in ["grid", "turtlebot"] {
        for map in ["open", "random", "rooms", "maze", "file"] {
            for rays in [0, 8] {
                for hidden in ["[8, 8]", "[64, 64]"] {
                    for side in [16, 64] {
                        for agents in [1, 3, gridnav::engine::shaders::MAX_AGENTS] {
                            let mut sets = vec![
                                format!("env.dynamics=\"{dynamics}\""),
                                format!("env.map=\"{map}\""),
                                format!("env.rays={rays}"),
                                format!("agent.hidden={hidden}"),
                                format!("env.width={side}"),
                                format!("env.height={side}"),
                                format!("population.agents={agents}"),
                                format!("train.num_envs={}", 4 * agents),
                            ];
                            if map == "file" {
                                // The file's maps are 8x8.
                                sets[4] = "env.width=8".into();
                                sets[5] = "env.height=8".into();
                                sets.push(format!("env.map_file=\"{map_file}\""));
                            }
                            let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
                            let d = super::config_with(&sets, &[]).shader_dims();
                            let name = sets.join(" ");
                            match out.iter_mut().find(|(_, seen)| *seen == d) {
                                Some((names, _)) => {
                                    names.push_str(" | ");
                                    names.push_str(&name);
                                }
                                None => out.push((name, d)),
                            }
                        }
                    }
                }
            }
        }
    }
    for dynamics in ["grid", "turtlebot"] {
        let sets = [
            format!("env.dynamics=\"{dynamics}\""),
            "env.target_shown=3".to_string(),
        ];
        let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
        out.push((sets.join(" "), super::config_with(&sets, &[]).shader_dims()));
    }
    out
}

/// A network of `rays` rays (obs = 4 + rays) and `h1`-`h2` hidden units
/// with the 4 grid actions as outputs, on an 8x8 map, one agent: the sizes
/// the GRU kernels' tests build.
pub fn network(rays: u32, h1: u32, h2: u32) -> ShaderDims {
    ShaderDims {
        rays,
        h1,
        h2,
        n_actions: 4,
        map_w: 8,
        map_h: 8,
        maze: false,
        turtlebot: false,
        target_shown: 0,
        agents: 1,
    }
}
