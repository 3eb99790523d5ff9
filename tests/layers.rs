//! The crate's layers, held by its imports: every `crate::` (and, in the
//! binary, `gridnav::`) path in `src/` is read, and the test fails on an
//! import from a layer to one at its own level or above (the table in
//! [`LAYERS`], which `src/lib.rs` documents), and on any circle among the
//! modules of one folder. A parent and its own children may use each other
//! (`super::`, `self::`); doc comments are not imports.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Each layer and its level: a layer may import only layers of lower level,
/// so layers of one level are independent of each other.
const LAYERS: &[(&str, u32)] = &[
    ("error", 0),
    ("engine", 1),
    ("config", 2),
    ("cpu", 3),
    ("gpu", 3),
    ("device", 4),
    ("env", 4),
    ("out", 4),
    ("dist", 5),
    ("learn", 6),
    ("run", 7),
    ("bench", 8),
    // The binary: `src/main.rs` and `src/cli/`.
    ("bin", 9),
];

/// A module path, `engine::recording` or `bin::cli::train`; "" is the library root.
type Module = String;

/// One source file: its module and its text.
struct Source {
    module: Module,
    text: String,
}

/// `src/` read as modules: `src/a/mod.rs` is `a`, `src/a/b.rs` is `a::b`,
/// `src/main.rs` and `src/cli/..` are under `bin`.
fn read_tree(src: &Path) -> Vec<Source> {
    let mut out = Vec::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).expect("read src/") {
            let p = e.expect("dir entry").path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let rel = p.strip_prefix(src).unwrap().with_extension("");
                let mut parts: Vec<String> = rel
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .collect();
                if parts.last().is_some_and(|l| l == "mod" || l == "lib") {
                    parts.pop();
                }
                if parts.first().is_some_and(|f| f == "main" || f == "cli") {
                    if parts[0] == "main" {
                        parts.remove(0);
                    }
                    parts.insert(0, "bin".into());
                }
                let text = std::fs::read_to_string(&p).expect("read a source file");
                out.push(Source {
                    module: parts.join("::"),
                    text,
                });
            }
        }
    }
    out
}

/// The code of a file with comments and string literals blanked out.
fn code_only(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let b = text.as_bytes();
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'/' && b.get(i + 1) == Some(&b'/') {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if b[i] == b'/' && b.get(i + 1) == Some(&b'*') {
            while i + 1 < b.len() && !(b[i] == b'*' && b[i + 1] == b'/') {
                i += 1;
            }
            i += 2;
        } else if b[i] == b'"' {
            i += 1;
            while i < b.len() && b[i] != b'"' {
                i += if b[i] == b'\\' { 2 } else { 1 };
            }
            i += 1;
            out.push_str("\"\"");
        } else if b[i] == b'\'' && b.get(i + 2) == Some(&b'\'') {
            // A char literal such as '"'; lifetimes have no closing quote.
            i += 3;
        } else {
            out.push(b[i] as char);
            i += 1;
        }
    }
    out
}

/// Every path a `use` tree names, braces expanded: `a::{b, c::d}` gives
/// `a::b` and `a::c::d`.
fn expand_use(tree: &str) -> Vec<String> {
    let tree: String = tree.chars().filter(|c| !c.is_whitespace()).collect();
    let Some(open) = tree.find('{') else {
        return vec![tree.split(" as ").next().unwrap_or(&tree).to_string()];
    };
    let prefix = &tree[..open];
    let inner = &tree[open + 1..tree.rfind('}').expect("a closing brace")];
    let mut parts = Vec::new();
    let (mut depth, mut start) = (0, 0);
    for (i, c) in inner.char_indices() {
        match c {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                parts.push(&inner[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    parts.push(&inner[start..]);
    parts
        .into_iter()
        .filter(|p| !p.is_empty())
        .flat_map(|p| expand_use(p).into_iter().map(|s| format!("{prefix}{s}")))
        .collect()
}

/// The paths a file's code names that start at a crate root or `super`.
fn paths_named(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    // `use` statements, with their braces.
    let mut rest = code;
    while let Some(at) = rest.find("use ") {
        let before = rest[..at].chars().last();
        let tail = &rest[at + 4..];
        rest = tail;
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue;
        }
        if let Some(end) = tail.find(';') {
            out.extend(expand_use(&tail[..end]));
        }
    }
    // Paths in code: `crate::a::b`, `gridnav::a`, `super::a`.
    for root in ["crate::", "gridnav::", "super::"] {
        for (at, _) in code.match_indices(root) {
            let before = code[..at].chars().last();
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let path: String = code[at..]
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
                .collect();
            out.push(path.trim_end_matches(':').to_string());
        }
    }
    out
}

/// The module a path names from module `from` (the longest known prefix),
/// or `None` for paths outside the crate.
fn resolve(from: &str, path: &str, modules: &BTreeSet<Module>) -> Option<Module> {
    let in_bin = from == "bin" || from.starts_with("bin::");
    let mut segs: Vec<&str> = path.split("::").collect();
    let mut base: Vec<String> = match segs[0] {
        "crate" if in_bin => vec!["bin".into()],
        "crate" | "gridnav" => vec![],
        "super" => {
            let mut m: Vec<String> = from.split("::").map(String::from).collect();
            while segs.first() == Some(&"super") {
                m.pop();
                segs.remove(0);
            }
            segs.insert(0, "super");
            m
        }
        _ => return None,
    };
    for s in &segs[1..] {
        if *s == "*" || *s == "self" {
            break;
        }
        base.push(s.to_string());
        if !modules.contains(&base.join("::")) {
            base.pop();
            break;
        }
    }
    Some(base.join("::"))
}

fn layer_of(module: &str) -> &str {
    module.split("::").next().unwrap_or("")
}

fn level(layer: &str) -> Option<u32> {
    LAYERS.iter().find(|(n, _)| *n == layer).map(|(_, l)| *l)
}

/// Every rule the tree breaks, one line each.
fn violations(sources: &[Source]) -> Vec<String> {
    let modules: BTreeSet<Module> = sources.iter().map(|s| s.module.clone()).collect();
    let mut bad = BTreeSet::new();
    // Sibling edges: parent -> (child a -> child b).
    let mut siblings: BTreeMap<Module, BTreeMap<String, BTreeSet<String>>> = BTreeMap::new();
    for s in sources {
        for path in paths_named(&code_only(&s.text)) {
            let Some(to) = resolve(&s.module, &path, &modules) else {
                continue;
            };
            let (lf, lt) = (layer_of(&s.module), layer_of(&to));
            if !s.module.is_empty() && !to.is_empty() && lf != lt {
                let _ = match (level(lf), level(lt)) {
                    (Some(a), Some(b)) if b < a => true,
                    (Some(_), Some(_)) => bad.insert(format!(
                        "{} imports {} ({path}): layer {lf} may not use layer {lt}",
                        s.module, to
                    )),
                    _ => bad.insert(format!(
                        "{}: a layer tests/layers.rs does not list ({lf} or {lt})",
                        s.module
                    )),
                };
            }
            // The nearest common ancestor's two children, when neither
            // contains the other.
            let a: Vec<&str> = s.module.split("::").filter(|x| !x.is_empty()).collect();
            let b: Vec<&str> = to.split("::").filter(|x| !x.is_empty()).collect();
            let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
            if common < a.len() && common < b.len() {
                siblings
                    .entry(a[..common].join("::"))
                    .or_default()
                    .entry(a[common].to_string())
                    .or_default()
                    .insert(b[common].to_string());
            }
        }
    }
    for (parent, graph) in &siblings {
        for cycle in circles(graph) {
            bad.insert(format!("circle in `{parent}`: {}", cycle.join(" -> ")));
        }
    }
    bad.into_iter().collect()
}

/// One circle through each strongly connected group of more than one node.
fn circles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    let mut found = Vec::new();
    let mut seen_in_circle: BTreeSet<String> = BTreeSet::new();
    for start in graph.keys() {
        if seen_in_circle.contains(start) {
            continue;
        }
        // Depth-first search for a path back to `start`.
        let mut stack = vec![(start.clone(), vec![start.clone()])];
        let mut visited = BTreeSet::new();
        while let Some((node, path)) = stack.pop() {
            for next in graph.get(&node).into_iter().flatten() {
                if next == start {
                    let mut c = path.clone();
                    c.push(start.clone());
                    seen_in_circle.extend(path.iter().cloned());
                    found.push(c);
                    stack.clear();
                    break;
                }
                if visited.insert(next.clone()) {
                    let mut p = path.clone();
                    p.push(next.clone());
                    stack.push((next.clone(), p));
                }
            }
        }
    }
    found
}

#[test]
fn layers_import_only_downward_and_no_module_circles() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let tree = read_tree(&src);
    // `src/` holds lib.rs, main.rs and one folder per layer.
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if p.is_dir() {
            assert!(
                level(&name).is_some() || name == "cli",
                "src/{name}/ is not a layer of tests/layers.rs"
            );
        } else {
            assert!(
                name == "lib.rs" || name == "main.rs",
                "src/{name}: only lib.rs and main.rs sit beside the layer folders"
            );
        }
    }
    let bad = violations(&tree);
    assert!(
        bad.is_empty(),
        "{} broken layer rules:\n{}",
        bad.len(),
        bad.join("\n")
    );
}

fn fake(files: &[(&str, &str)]) -> Vec<Source> {
    files
        .iter()
        .map(|(m, t)| Source {
            module: m.to_string(),
            text: t.to_string(),
        })
        .collect()
}

/// The checker can fail: a hand-made circle, an upward import, a same-level
/// import and an unlisted layer are each caught; comments, strings, parents
/// and children are not imports.
#[test]
fn the_checker_sees_circles_and_upward_imports() {
    let circle = fake(&[
        ("engine", "pub mod a; pub mod b;"),
        ("engine::a", "use super::b::Thing;"),
        ("engine::b", "use crate::engine::{a::Other, self};"),
    ]);
    let v = violations(&circle);
    assert_eq!(v.len(), 1, "{v:?}");
    assert!(v[0].contains("circle in `engine`: a -> b -> a"), "{v:?}");

    let up = fake(&[
        (
            "engine",
            "fn f() { let x = crate::learn::trainer::Trainer::new(); }",
        ),
        ("learn", "pub mod trainer;"),
        ("learn::trainer", "use crate::engine::Engine;"),
    ]);
    let v = violations(&up);
    assert!(
        v.iter()
            .any(|l| l.contains("layer engine may not use layer learn")),
        "{v:?}"
    );
    assert!(v.iter().any(|l| l.contains("circle in ``")), "{v:?}");

    let level_mates = fake(&[("cpu", "use crate::gpu::GpuEngine;"), ("gpu", "")]);
    let v = violations(&level_mates);
    assert_eq!(v.len(), 1, "{v:?}");
    assert!(v[0].contains("layer cpu may not use layer gpu"), "{v:?}");

    let unlisted = fake(&[("util", "use crate::engine::X;"), ("engine", "")]);
    assert!(violations(&unlisted)[0].contains("does not list"));

    let fine = fake(&[
        ("learn", "pub mod a; pub mod b; use self::a::X;"),
        (
            "learn::a",
            "//! [`crate::run::Run`] drives it\nuse super::b::Y; use crate::engine::Z;",
        ),
        ("learn::b", "const S: &str = \"crate::run\"; use super::*;"),
        ("engine", ""),
        ("run", ""),
        (
            "bin::cli::train",
            "use gridnav::learn::a::X; use super::ranks;",
        ),
        ("bin::cli::ranks", "use gridnav::run;"),
        ("bin::cli", "mod train; mod ranks;"),
        ("bin", "mod cli;"),
    ]);
    assert_eq!(violations(&fine), Vec::<String>::new());
}
