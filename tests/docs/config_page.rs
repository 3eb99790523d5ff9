//! docs/configuration.md's key tables and preset table are generated from
//! the schema: the section structs' `pub name: Type` fields and their `///`
//! doc lines (read from the source), the enums' serde names, and the
//! resolved default and presets (the library's). The page's blocks between
//! the marker comments must equal what this test generates;
//! `GRIDNAV_BLESS=1 cargo test --release --test docs` rewrites them.

use gridnav::config::{Config, PRESETS, SWEEPABLE};
use std::collections::BTreeSet;
use std::path::PathBuf;

/// The schema's source files, searched in this order for structs and enums.
const SOURCES: [(&str, &str); 2] = [
    ("src/config/mod.rs", include_str!("../../src/config/mod.rs")),
    (
        "src/config/sweep.rs",
        include_str!("../../src/config/sweep.rs"),
    ),
];

const PAGE: &str = "docs/configuration.md";
const BLESS: &str = "GRIDNAV_BLESS=1 cargo test --release --test docs";

/// One `pub name: Type` field and the `///` lines above it.
#[derive(Debug)]
struct Field {
    name: String,
    ty: String,
    doc: String,
}

/// One unit variant of a `rename_all = "lowercase"` enum: its TOML name and doc.
#[derive(Debug)]
struct Variant {
    value: String,
    doc: String,
}

/// A section of the config: `[name]`, its struct's doc line on `Config`, its fields.
struct Section {
    name: String,
    doc: String,
    fields: Vec<Field>,
}

/// The lines of `pub struct name { ... }` or `pub enum name { ... }` in one
/// of [`SOURCES`], with the lines just above it (its attributes), and the file.
fn item(kind: &str, name: &str) -> (&'static str, Vec<&'static str>, Vec<&'static str>) {
    item_in(&SOURCES, kind, name)
}

/// [`item`] in `sources`.
fn item_in(
    sources: &[(&'static str, &'static str)],
    kind: &str,
    name: &str,
) -> (&'static str, Vec<&'static str>, Vec<&'static str>) {
    let head = format!("pub {kind} {name} {{");
    for &(file, src) in sources {
        let lines: Vec<&str> = src.lines().collect();
        if let Some(start) = lines.iter().position(|l| l.trim() == head) {
            let end = start
                + lines[start..]
                    .iter()
                    .position(|l| l.trim_end() == "}")
                    .unwrap_or_else(|| panic!("{file}: `{head}` has no closing `}}`"));
            let mut above = start;
            while above > 0 && lines[above - 1].trim_start().starts_with("#[") {
                above -= 1;
            }
            return (
                file,
                lines[above..start].to_vec(),
                lines[start + 1..end].to_vec(),
            );
        }
    }
    panic!(
        "no `{head}` in {}: the config tables are read from these files",
        sources.iter().map(|s| s.0).collect::<Vec<_>>().join(", ")
    );
}

/// The fields of struct `name`, each with its doc lines joined; a field
/// without a doc line is an error naming it.
fn fields(name: &str) -> Vec<Field> {
    fields_in(&SOURCES, name)
}

/// [`fields`] in `sources`.
fn fields_in(sources: &[(&'static str, &'static str)], name: &str) -> Vec<Field> {
    let (file, _, body) = item_in(sources, "struct", name);
    let mut out = Vec::new();
    let mut doc: Vec<String> = Vec::new();
    for line in body {
        let t = line.trim();
        if let Some(d) = t.strip_prefix("///") {
            doc.push(d.trim().to_string());
        } else if t.is_empty() || t.starts_with("#[") || t.starts_with("//") {
            continue;
        } else if let Some(rest) = t.strip_prefix("pub ") {
            let (field, ty) = rest
                .split_once(':')
                .unwrap_or_else(|| panic!("{file}: cannot read field line `{t}` of {name}"));
            let field = field.trim().to_string();
            assert!(
                !doc.is_empty(),
                "{file}: field `{field}` of {name} has no `///` doc line: every config key \
                 needs one, it is the key's meaning in {PAGE}"
            );
            out.push(Field {
                name: field,
                ty: ty.trim().trim_end_matches(',').trim().to_string(),
                doc: doc.join(" "),
            });
            doc.clear();
        } else {
            panic!(
                "{file}: unexpected line in struct {name}: `{t}` (config fields are `pub name: Type,` \
                 lines, each after its `///` doc lines)"
            );
        }
    }
    out
}

/// Config value types with a (de)serializer of their own, and the TOML
/// values each takes (their doc lines say what the values mean).
const CUSTOM_TYPES: [(&str, &str); 1] = [("TargetShown", "`\"always\"` \\| integer")];

/// The variants of enum `name` as TOML spells them, if `name` is an enum of
/// the schema's files.
fn variants(name: &str) -> Option<Vec<Variant>> {
    if CUSTOM_TYPES.iter().any(|(t, _)| *t == name) {
        return None;
    }
    let head = format!("pub enum {name} {{");
    if !SOURCES
        .iter()
        .any(|(_, s)| s.lines().any(|l| l.trim() == head))
    {
        return None;
    }
    let (file, attrs, body) = item("enum", name);
    assert!(
        attrs
            .iter()
            .any(|a| a.replace(' ', "") == r#"#[serde(rename_all="lowercase")]"#),
        "{file}: enum {name} is a config value but not `#[serde(rename_all = \"lowercase\")]`: \
         teach tests/docs/config_page.rs its TOML names"
    );
    let mut out = Vec::new();
    let mut doc: Vec<String> = Vec::new();
    for line in body {
        let t = line.trim();
        if let Some(d) = t.strip_prefix("///") {
            doc.push(d.trim().to_string());
        } else if t.is_empty() || t.starts_with("//") {
            continue;
        } else {
            let v = t.trim_end_matches(',');
            assert!(
                !v.is_empty() && v.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'),
                "{file}: enum {name}: `{t}` is not a unit variant (with its own serde attribute or \
                 data): teach tests/docs/config_page.rs its TOML name"
            );
            out.push(Variant {
                value: v.to_lowercase(),
                doc: doc.join(" "),
            });
            doc.clear();
        }
    }
    Some(out)
}

/// Every key of the schema, `section.name`, in the schema's order.
fn schema_keys() -> Vec<String> {
    sections()
        .iter()
        .flat_map(|s| {
            s.fields
                .iter()
                .map(move |f| format!("{}.{}", s.name, f.name))
        })
        .collect()
}

/// The sections, in `Config`'s field order.
fn sections() -> Vec<Section> {
    fields("Config")
        .into_iter()
        .map(|s| Section {
            fields: fields(&s.ty),
            name: s.name,
            doc: s.doc,
        })
        .collect()
}

/// A config as `gridnav config` prints it, `section.key` -> value.
fn flatten(cfg: &Config) -> Vec<(String, toml::Value)> {
    let table: toml::Table = cfg.to_toml().parse().expect("a config prints as TOML");
    let mut out = Vec::new();
    for (section, v) in table {
        for (key, value) in v.as_table().expect("sections are tables") {
            out.push((format!("{section}.{key}"), value.clone()));
        }
    }
    out
}

/// The resolved default, as `gridnav config` prints it.
fn default_config() -> Config {
    Config::preset("default")
        .expect("the default preset resolves")
        .config()
        .clone()
}

/// The keys `gridnav config` leaves out at their default
/// (`skip_serializing_if`), each with its default as the page shows it.
fn optional_defaults(d: &Config) -> Vec<(&'static str, String)> {
    vec![
        (
            "env.map_file",
            format!("`{}`", toml::Value::from(d.env.map_file.clone())),
        ),
        (
            "train.minibatch_size",
            d.train
                .minibatch_size
                .map_or("unset".into(), |v| format!("`{v}`")),
        ),
        ("train.shards", format!("`{}`", d.train.shards)),
    ]
}

/// `d` with every key of [`optional_defaults`] set to a value that is printed.
fn with_optional_keys_set(mut d: Config) -> Config {
    d.env.map_file = "maps.txt".into();
    d.train.minibatch_size = Some(1);
    d.train.shards = 2;
    d
}

/// A Rust type as the TOML value it takes.
fn toml_type(ty: &str) -> String {
    if let Some(inner) = ty.strip_prefix("Option<").and_then(|t| t.strip_suffix('>')) {
        return format!("{} (optional)", toml_type(inner));
    }
    if let Some(inner) = ty.strip_prefix("Vec<").and_then(|t| t.strip_suffix('>')) {
        return format!("array of {}s", toml_type(inner));
    }
    match ty {
        "u8" | "u16" | "u32" | "u64" | "usize" | "i32" | "i64" => "integer".into(),
        "f32" | "f64" => "float".into(),
        "bool" => "boolean".into(),
        "String" => "string".into(),
        other if CUSTOM_TYPES.iter().any(|(t, _)| *t == other) => CUSTOM_TYPES
            .iter()
            .find(|(t, _)| *t == other)
            .unwrap()
            .1
            .into(),
        other => match variants(other) {
            Some(vs) => vs
                .iter()
                .map(|v| format!("`\"{}\"`", v.value))
                .collect::<Vec<_>>()
                .join(" \\| "),
            None => panic!(
                "config field type `{other}` is neither a scalar, Vec, Option nor an enum of {}: \
                 teach tests/docs/config_page.rs its TOML type",
                SOURCES.map(|s| s.0).join(", ")
            ),
        },
    }
}

/// Text for a Markdown table cell.
fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('<', "&lt;")
}

/// The values serde takes for `key` (an enum field), from its error on a
/// value it does not take: "unknown variant `x`, expected one of `a`, `b`".
fn serde_values(key: &str) -> Vec<String> {
    let (section, field) = key.split_once('.').unwrap();
    let mut table = toml::Table::try_from(default_config()).unwrap();
    table[section].as_table_mut().unwrap().insert(
        field.to_string(),
        toml::Value::String("no-such-value".into()),
    );
    let err = toml::Value::Table(table)
        .try_into::<Config>()
        .expect_err("an enum field rejects an unknown name")
        .to_string();
    let rest = err
        .split_once("unknown variant `no-such-value`, expected")
        .unwrap_or_else(|| panic!("{key}: serde's error does not list the values: {err}"))
        .1
        .lines()
        .next()
        .unwrap_or("");
    rest.split('`')
        .skip(1)
        .step_by(2)
        .map(String::from)
        .collect()
}

/// The generated key tables, one per section, and each enum key's values.
fn config_block() -> String {
    let d = default_config();
    let printed = flatten(&d);
    let optional = optional_defaults(&d);
    let mut out = String::new();
    out.push_str(&format!(
        "<!-- Generated by tests/docs/config_page.rs from the `///` doc lines in src/config/mod.rs and \
         src/config/sweep.rs and the resolved default config; do not edit by hand: change the \
         source, then run `{BLESS}`. -->\n"
    ));
    let skipped: Vec<String> = optional.iter().map(|(k, _)| format!("`{k}`")).collect();
    if let Some((last, init)) = skipped.split_last() {
        let keys = match init {
            [] => last.clone(),
            _ => format!("{} and {last}", init.join(", ")),
        };
        out.push_str(&format!(
            "\n`gridnav config` prints every key but {keys}, which it leaves out while they \
             hold their default.\n"
        ));
    }
    for s in sections() {
        out.push_str(&format!("\n### `[{}]`\n\n{}\n\n", s.name, s.doc));
        out.push_str("| key | type | default | meaning |\n| --- | --- | --- | --- |\n");
        let mut values = String::new();
        for f in &s.fields {
            let key = format!("{}.{}", s.name, f.name);
            let default = match printed.iter().find(|(k, _)| *k == key) {
                Some((_, v)) => format!("`{v}`"),
                None => optional
                    .iter()
                    .find(|(k, _)| *k == key)
                    .map(|(_, v)| v.clone())
                    .unwrap_or_else(|| {
                        panic!(
                            "`gridnav config` does not print {key} and tests/docs/config_page.rs's \
                             optional_defaults has no default for it: add it there"
                        )
                    }),
            };
            out.push_str(&format!(
                "| `{key}` | {} | {} | {} |\n",
                toml_type(&f.ty),
                cell(&default),
                cell(&f.doc)
            ));
            if let Some(vs) = variants(&f.ty) {
                values.push_str(&format!("\n`{key}`:\n\n"));
                for v in vs {
                    values.push_str(&format!("- `\"{}\"`: {}\n", v.value, v.doc));
                }
            }
        }
        out.push_str(&values);
        if s.name == "population" {
            let keys: Vec<String> = SWEEPABLE.iter().map(|k| format!("`{k}`")).collect();
            out.push_str(&format!(
                "\nThe keys a sweep may give each agent its own value of (SWEEPABLE; the others \
                 fix buffer or kernel shapes, or are shared by every agent): {}.\n",
                keys.join(", ")
            ));
        }
    }
    out
}

/// The presets' descriptions and every key a preset sets to another value
/// than the default.
fn preset_block() -> String {
    let d = flatten(&default_config());
    let resolved: Vec<(&str, Vec<(String, toml::Value)>)> = PRESETS
        .iter()
        .map(|(name, _, _)| {
            let c = Config::preset(name)
                .unwrap_or_else(|e| panic!("preset {name}: {e}"))
                .config()
                .clone();
            (*name, flatten(&c))
        })
        .collect();
    let mut keys: Vec<String> = Vec::new();
    for (_, p) in &resolved {
        for (k, v) in p {
            if d.iter().find(|(dk, _)| dk == k).map(|(_, dv)| dv) != Some(v) && !keys.contains(k) {
                keys.push(k.clone());
            }
        }
        // A default key the preset leaves out.
        for (k, _) in &d {
            if !p.iter().any(|(pk, _)| pk == k) && !keys.contains(k) {
                keys.push(k.clone());
            }
        }
    }
    let order = schema_keys();
    keys.sort_by_key(|k| order.iter().position(|o| o == k));
    let mut out = format!(
        "<!-- Generated by tests/docs/config_page.rs from the presets (src/config/mod.rs PRESETS, \
         configs/*.toml); do not edit by hand: run `{BLESS}`. -->\n\n"
    );
    for (name, _, about) in PRESETS {
        out.push_str(&format!("- `{name}`: {about}.\n"));
    }
    out.push_str(
        "\nThe keys a preset sets to another value than the default (a blank cell: the \
         default's value; `unset`: the key is left out):\n\n| key |",
    );
    for (name, _) in &resolved {
        out.push_str(&format!(" `{name}` |"));
    }
    out.push_str(&format!("\n| --- |{}\n", " --- |".repeat(resolved.len())));
    for k in &keys {
        out.push_str(&format!("| `{k}` |"));
        let dv = d.iter().find(|(dk, _)| dk == k).map(|(_, v)| v);
        for (name, p) in &resolved {
            let v = p.iter().find(|(pk, _)| pk == k).map(|(_, v)| v);
            let shown = match v {
                Some(v) if *name == "default" || Some(v) != dv => format!("`{v}`"),
                Some(_) => String::new(),
                None if *name == "default" || dv.is_some() => "unset".into(),
                None => String::new(),
            };
            out.push_str(&format!(" {} |", cell(&shown)));
        }
        out.push('\n');
    }
    out
}

fn page_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(PAGE)
}

/// The text between `<!-- {marker}:start -->` and `<!-- {marker}:end -->`
/// (each on a line of its own), and its byte range and first line number.
fn block(page: &str, marker: &str) -> (std::ops::Range<usize>, usize) {
    let start = format!("<!-- {marker}:start -->\n");
    let end = format!("<!-- {marker}:end -->");
    let s = page.find(&start).unwrap_or_else(|| {
        panic!("{PAGE} has no line `<!-- {marker}:start -->`: put the marker pair where the generated block goes, then run `{BLESS}`")
    }) + start.len();
    let e = s + page[s..].find(&end).unwrap_or_else(|| {
        panic!("{PAGE} has no line `<!-- {marker}:end -->` after its start marker")
    });
    (s..e, page[..s].lines().count() + 1)
}

/// A line diff of `old` (the page) to `new` (generated), `-`/`+` lines with
/// the page's line numbers; at most 40 lines.
fn diff(old: &str, new: &str, first_line: usize) -> String {
    let (a, b): (Vec<&str>, Vec<&str>) = (old.lines().collect(), new.lines().collect());
    // Longest common subsequence table, from the end.
    let mut lcs = vec![vec![0usize; b.len() + 1]; a.len() + 1];
    for i in (0..a.len()).rev() {
        for j in (0..b.len()).rev() {
            lcs[i][j] = if a[i] == b[j] {
                lcs[i + 1][j + 1] + 1
            } else {
                lcs[i + 1][j].max(lcs[i][j + 1])
            };
        }
    }
    let (mut i, mut j, mut out) = (0, 0, Vec::new());
    while i < a.len() || j < b.len() {
        if i < a.len() && j < b.len() && a[i] == b[j] {
            i += 1;
            j += 1;
        } else if j < b.len() && (i == a.len() || lcs[i][j + 1] >= lcs[i + 1][j]) {
            out.push(format!("+ (generated)     {}", b[j]));
            j += 1;
        } else {
            out.push(format!("- (page line {:>3}) {}", first_line + i, a[i]));
            i += 1;
        }
    }
    let n = out.len();
    out.truncate(40);
    if n > 40 {
        out.push(format!("... and {} more lines", n - 40));
    }
    out.join("\n")
}

/// Compares the page's blocks with the generated ones, or rewrites them
/// under GRIDNAV_BLESS=1.
fn check_or_bless(blocks: &[(&str, String)]) {
    let path = page_path();
    let mut page = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let bless = std::env::var("GRIDNAV_BLESS").is_ok_and(|v| v == "1");
    let mut failures = Vec::new();
    for (marker, want) in blocks {
        let (range, line) = block(&page, marker);
        if page[range.clone()] == *want {
            continue;
        }
        if bless {
            page.replace_range(range, want);
            eprintln!("{PAGE}: rewrote the {marker} block");
        } else {
            failures.push(format!(
                "{PAGE}: the {marker} block (from line {line}) differs from what the schema \
                 generates:\n{}",
                diff(&page[range], want, line)
            ));
        }
    }
    if bless {
        std::fs::write(&path, &page).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
    }
    assert!(
        failures.is_empty(),
        "{}\n\nThe tables are generated from src/config/ (doc lines, types, defaults) and the \
         presets: change those, not the page, then regenerate the page with\n    {BLESS}\n",
        failures.join("\n\n")
    );
}

#[test]
fn configuration_page_tables_match_the_schema() {
    check_or_bless(&[
        ("config-table", config_block()),
        ("preset-table", preset_block()),
    ]);
}

#[test]
fn every_key_has_a_row_and_every_row_is_a_key() {
    let d = default_config();
    let rows: BTreeSet<String> = schema_keys().into_iter().collect();
    let printed: BTreeSet<String> = flatten(&d).into_iter().map(|(k, _)| k).collect();
    let all: BTreeSet<String> = flatten(&with_optional_keys_set(d.clone()))
        .into_iter()
        .map(|(k, _)| k)
        .collect();
    for k in &printed {
        assert!(
            rows.contains(k),
            "`gridnav config` prints {k}, but the table has no row for it: its section struct \
             needs a `pub name: Type,` field line (with `///` doc lines) that tests/docs/config_page.rs can read"
        );
    }
    for k in &rows {
        assert!(
            all.contains(k),
            "the table has a row for {k}, which the serialized Config does not have (a serde \
             rename? a key skipped at its default: add it to with_optional_keys_set)"
        );
    }
    assert_eq!(rows, all, "table rows against the schema's keys");
    let optional: BTreeSet<String> = optional_defaults(&d)
        .into_iter()
        .map(|(k, _)| k.to_string())
        .collect();
    let skipped: BTreeSet<String> = all.difference(&printed).cloned().collect();
    assert_eq!(
        skipped, optional,
        "the keys `gridnav config` leaves out at their default against optional_defaults"
    );
    // The page holds a row for every key.
    let page = std::fs::read_to_string(page_path()).unwrap();
    for k in &all {
        assert!(
            page.contains(&format!("| `{k}` |")),
            "{PAGE} has no row for {k}: run `{BLESS}`"
        );
    }
}

#[test]
fn the_binary_prints_the_librarys_default() {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_gridnav"))
        .arg("config")
        .output()
        .expect("run gridnav config");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8(o.stdout).unwrap();
    let printed: Config = toml::from_str(&text).expect("gridnav config prints a config");
    assert_eq!(printed, default_config());
    assert_eq!(text, default_config().to_toml());
}

#[test]
fn enum_values_are_the_ones_serde_takes() {
    let d = default_config();
    let printed = flatten(&d);
    let mut enums = 0;
    for s in sections() {
        for f in &s.fields {
            let Some(vs) = variants(&f.ty) else { continue };
            enums += 1;
            let key = format!("{}.{}", s.name, f.name);
            let ours: Vec<String> = vs.iter().map(|v| v.value.clone()).collect();
            assert_eq!(
                ours,
                serde_values(&key),
                "{key}: the values read from enum {} against the ones serde takes",
                f.ty
            );
            for v in &vs {
                assert!(
                    !v.doc.is_empty(),
                    "{key}: value \"{}\" has no `///` doc line",
                    v.value
                );
            }
            let (_, default) = printed
                .iter()
                .find(|(k, _)| *k == key)
                .unwrap_or_else(|| panic!("{key} is printed"));
            assert!(
                ours.contains(&default.as_str().unwrap().to_string()),
                "{key}: default {default} is not one of {ours:?}"
            );
        }
    }
    assert!(
        enums >= 5,
        "found {enums} enum keys: the source parse missed some"
    );
}

/// A made-up section struct, for the parser's own checks.
const FAKE: [(&str, &str); 1] = [(
    "fake.rs",
    "#[derive(Deserialize)]\n#[serde(deny_unknown_fields)]\npub struct FakeConfig {\n    /// First line\n    /// and second.\n    #[serde(default)]\n    pub a: Option<u32>,\n    pub b: bool,\n}\n",
)];

#[test]
#[should_panic(expected = "field `b` of FakeConfig has no `///` doc line")]
fn a_field_without_a_doc_line_fails() {
    fields_in(&FAKE, "FakeConfig");
}

#[test]
fn the_parser_joins_doc_lines_and_reads_types() {
    const ONE: [(&str, &str); 1] = [(
        "one.rs",
        "pub struct OneConfig {\n    /// First line\n    /// and second.\n    #[serde(default)]\n    pub a: Option<u32>,\n}\n",
    )];
    let f = fields_in(&ONE, "OneConfig");
    assert_eq!(f.len(), 1);
    assert_eq!((f[0].name.as_str(), f[0].ty.as_str()), ("a", "Option<u32>"));
    assert_eq!(f[0].doc, "First line and second.");
    assert_eq!(toml_type(&f[0].ty), "integer (optional)");
    assert_eq!(cell("a | b <c>"), "a \\| b &lt;c>");
}
