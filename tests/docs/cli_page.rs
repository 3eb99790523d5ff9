//! docs/cli.md against the binary's `--help`: every subcommand that
//! `gridnav --help` lists has a `## gridnav <cmd>` section with a table row
//! for each of the subcommand's own long flags and a mention of each global
//! one, the global flags have their rows in `## Global flags`, every
//! flag row of a section is a flag the command has, and the exit codes and
//! environment variables the help mentions have their sections.

use std::process::Command;

const PAGE: &str = "docs/cli.md";

/// Flags every command has that the page need not repeat in each section.
const HELP_FLAGS: [&str; 2] = ["--help", "--version"];

fn help(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_gridnav"))
        .args(args)
        .output()
        .expect("run gridnav");
    assert!(
        o.status.success(),
        "gridnav {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).expect("help is UTF-8")
}

/// The subcommands of `gridnav --help`'s "Commands:" list, `help` left out.
fn subcommands(top: &str) -> Vec<String> {
    let mut lines = top.lines().skip_while(|l| l.trim() != "Commands:").skip(1);
    let mut out = Vec::new();
    for l in lines.by_ref() {
        if l.trim().is_empty() {
            break;
        }
        // A command's line is indented by two; a wrapped description by more.
        if l.starts_with("  ") && !l.starts_with("   ") {
            let name = l.split_whitespace().next().unwrap().to_string();
            if name != "help" {
                out.push(name);
            }
        }
    }
    assert!(!out.is_empty(), "no commands in `gridnav --help`:\n{top}");
    out
}

/// The long flags that a help text defines: its option lines, `--name`
/// first after `-x, ` or the indentation ("      --backend <BACKEND>").
fn long_flags(help: &str) -> Vec<String> {
    let mut out = Vec::new();
    for l in help.lines() {
        let t = l.trim_start();
        let t = match t.strip_prefix('-') {
            Some(rest) if !rest.starts_with('-') && !rest.starts_with(' ') => {
                // "-h, --help"
                match rest.split_once(", ") {
                    Some((_, long)) => long,
                    None => continue,
                }
            }
            Some(_) if t.starts_with("--") => t,
            _ => continue,
        };
        let name: String = t
            .chars()
            .take_while(|c| *c == '-' || c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        if name.len() > 2 && !out.contains(&name) {
            out.push(name);
        }
    }
    out
}

/// The page's `## ` sections: heading (backticks removed) and body, up to
/// the next `## ` heading (`### ` subsections included).
fn sections(page: &str) -> Vec<(String, String)> {
    let mut out: Vec<(String, String)> = Vec::new();
    let mut fence = false;
    for l in page.lines() {
        if l.starts_with("```") {
            fence = !fence;
        }
        if !fence && l.starts_with("## ") {
            out.push((l[3..].replace('`', "").trim().to_string(), String::new()));
        } else if let Some((_, body)) = out.last_mut() {
            body.push_str(l);
            body.push('\n');
        }
    }
    out
}

/// Whether `text` names `flag` as a word: `--agent` is not `--agents`.
fn mentions(text: &str, flag: &str) -> bool {
    text.match_indices(flag).any(|(i, _)| {
        let next = text[i + flag.len()..].chars().next();
        let prev = text[..i].chars().next_back();
        !matches!(next, Some(c) if c.is_ascii_alphanumeric() || c == '-' || c == '_')
            && !matches!(prev, Some(c) if c.is_ascii_alphanumeric() || c == '-')
    })
}

/// The flags of a section's flag table: rows whose first cell starts with
/// `` `--name``.
fn table_flags(body: &str) -> Vec<String> {
    body.lines()
        .filter_map(|l| l.strip_prefix("| `"))
        .flat_map(|cell| cell.split('|').next())
        .flat_map(|cell| cell.split('`').step_by(2).map(str::to_string))
        .filter_map(|f| {
            let name: String = f
                .split([' ', '='])
                .next()
                .unwrap_or("")
                .trim_matches(',')
                .to_string();
            name.starts_with("--").then_some(name)
        })
        .collect()
}

fn page() -> String {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(PAGE);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

fn section<'a>(sections: &'a [(String, String)], heading: &str) -> &'a str {
    sections
        .iter()
        .find(|(h, _)| h == heading)
        .map(|(_, b)| b.as_str())
        .unwrap_or_else(|| {
            panic!(
                "{PAGE} has no section `## {heading}`; its sections are: {}",
                sections
                    .iter()
                    .map(|s| s.0.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
}

#[test]
fn every_subcommand_and_flag_is_documented() {
    let top = help(&["--help"]);
    let commands = subcommands(&top);
    let globals = long_flags(&top);
    for expected in ["train", "eval", "render", "bench", "adapters", "config"] {
        assert!(
            commands.iter().any(|c| c == expected),
            "`gridnav --help` does not list {expected}: {commands:?}"
        );
    }
    let page = page();
    let secs = sections(&page);
    let mut missing = Vec::new();
    let mut stale = Vec::new();
    for cmd in &commands {
        let heading = format!("gridnav {cmd}");
        let Some((_, body)) = secs.iter().find(|(h, _)| *h == heading) else {
            missing.push(format!(
                "no section `## {heading}` for the subcommand {cmd}"
            ));
            continue;
        };
        let flags = long_flags(&help(&[cmd, "--help"]));
        assert!(
            flags.iter().any(|f| f == "--backend"),
            "the parse of `gridnav {cmd} --help` found no --backend: {flags:?}"
        );
        let rows = table_flags(body);
        for f in flags.iter().filter(|f| !HELP_FLAGS.contains(&f.as_str())) {
            if globals.contains(f) {
                // A global flag: its row is in `## Global flags`; a mention will do.
                if !mentions(body, f) {
                    missing.push(format!(
                        "`## {heading}` does not mention the global flag {f}, which `gridnav {cmd} --help` lists"
                    ));
                }
            } else if !rows.contains(f) {
                missing.push(format!(
                    "`## {heading}` has no row `| `{f} ...` | meaning |` for {f}, a flag of `gridnav {cmd} --help`"
                ));
            }
        }
        for f in table_flags(body) {
            if !flags.contains(&f) {
                stale.push(format!(
                    "`## {heading}` has a row for {f}, which `gridnav {cmd} --help` does not list"
                ));
            }
        }
    }
    for (h, _) in &secs {
        if let Some(cmd) = h.strip_prefix("gridnav ") {
            if !commands.iter().any(|c| c == cmd) {
                stale.push(format!("`## {h}`: `gridnav --help` lists no command {cmd}"));
            }
        }
    }
    let problems: Vec<String> = missing.into_iter().chain(stale).collect();
    assert!(
        problems.is_empty(),
        "{PAGE} is out of step with the binary's --help:\n  {}\nEvery subcommand of `gridnav --help` needs a `## gridnav <cmd>` section in {PAGE} with a table row `| `--flag VALUE` | one-line meaning |` for each of its own flags (`gridnav <cmd> --help`) and a mention of each global one.",
        problems.join("\n  ")
    );
}

#[test]
fn global_flags_exit_codes_and_variables_have_their_sections() {
    let top = help(&["--help"]);
    let page = page();
    let secs = sections(&page);
    let global = section(&secs, "Global flags");
    let rows = table_flags(global);
    for f in long_flags(&top) {
        assert!(
            rows.contains(&f),
            "`## Global flags` of {PAGE} has no row `| `{f} ...` | meaning |` for {f}, a flag of `gridnav --help`"
        );
    }
    let codes = section(&secs, "Exit codes");
    for code in ["0", "1", "2", "130"] {
        assert!(
            codes.contains(&format!("| {code} |")),
            "`## Exit codes` of {PAGE} has no row for exit code {code}"
        );
    }
    // The variables the help names ("[also WGPU_BACKEND]").
    let vars = section(&secs, "Environment variables");
    let mut named = Vec::new();
    for part in top.split("also ").skip(1) {
        let v: String = part
            .chars()
            .take_while(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || *c == '_')
            .collect();
        if v.len() > 2 && !named.contains(&v) {
            named.push(v);
        }
    }
    for v in ["WGPU_BACKEND", "WGPU_ADAPTER_NAME", "GRIDNAV_ADAPTER_INDEX"] {
        assert!(
            named.iter().any(|n| n == v),
            "`gridnav --help` no longer names {v}: {named:?}"
        );
    }
    for v in &named {
        assert!(
            vars.contains(&format!("`{v}`")),
            "`## Environment variables` of {PAGE} does not list {v}, which `gridnav --help` names"
        );
    }
}

#[test]
fn the_flag_parser_reads_helps_option_lines_only() {
    let text = "Options:\n      --backend <BACKEND>\n          Backend [also WGPU_BACKEND]\n\n          Possible values:\n          - auto:   The best GPU\n      --agents <K>\n          Train K agents, see --sweep\n  -h, --help\n          Print help\n";
    assert_eq!(long_flags(text), ["--backend", "--agents", "--help"]);
    assert!(mentions("`--agent K` and more", "--agent"));
    assert!(!mentions("`--agents K`", "--agent"));
    assert!(!mentions("--adapter-index", "--adapter"));
    assert_eq!(
        table_flags("| `--set SECTION.KEY=VALUE` | x |\n| `-h`, `--help` | y |\n| 0 | z |\n"),
        ["--set", "--help"]
    );
}
