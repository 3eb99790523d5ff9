//! The documentation against the repository and the binary: every relative
//! link and image in README.md and docs/ resolves (anchors included) and
//! stays inside the repository, and the README's checked output blocks are
//! what their commands print.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// README.md and every Markdown file under docs/.
fn pages() -> Vec<PathBuf> {
    let mut out = vec![Path::new(ROOT).join("README.md")];
    let mut dirs = vec![Path::new(ROOT).join("docs")];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                dirs.push(path);
            } else if path.extension().is_some_and(|e| e == "md") {
                out.push(path);
            }
        }
    }
    out.sort();
    out
}

/// The page's text outside fenced code blocks, with inline code blanked, as
/// (line number, line): links inside code are examples, not links.
fn prose(text: &str) -> Vec<(usize, String)> {
    let mut fenced = false;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        let mut kept = String::with_capacity(line.len());
        let mut in_code = false;
        for c in line.chars() {
            if c == '`' {
                in_code = !in_code;
            }
            kept.push(if in_code { ' ' } else { c });
        }
        out.push((i + 1, kept));
    }
    out
}

/// The targets of `[text](target)`, `![alt](target)` and `<img src="target">`.
fn link_targets(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(at) = rest.find("](") {
        let after = &rest[at + 2..];
        let end = after.find(')').unwrap_or(after.len());
        let target = after[..end].split_whitespace().next().unwrap_or("");
        out.push(target.to_string());
        rest = &after[end..];
    }
    let mut rest = line;
    while let Some(at) = rest.find("src=\"") {
        let after = &rest[at + 5..];
        let end = after.find('"').unwrap_or(after.len());
        out.push(after[..end].to_string());
        rest = &after[end..];
    }
    out
}

/// GitHub's anchor for a heading: lower case, punctuation other than `-`
/// and `_` dropped, spaces to `-`.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// The anchors a Markdown page's headings give, numbered as GitHub numbers
/// repeats (`name`, `name-1`, ...).
fn anchors(text: &str) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    let mut fenced = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        }
        if fenced || !line.starts_with('#') {
            continue;
        }
        let base = slug(line.trim_start_matches('#').replace('`', "").as_str());
        let mut name = base.clone();
        let mut n = 0;
        while seen.contains(&name) {
            n += 1;
            name = format!("{base}-{n}");
        }
        seen.insert(name);
    }
    seen
}

/// What is wrong with one link of `page`, if anything.
fn broken(page: &Path, target: &str) -> Option<String> {
    if target.is_empty() {
        return Some("an empty link".into());
    }
    if target.contains("://") || target.starts_with("mailto:") {
        return None;
    }
    let (file, anchor) = match target.split_once('#') {
        Some((f, a)) => (f, Some(a)),
        None => (target, None),
    };
    let resolved = match file.is_empty() {
        true => page.to_path_buf(),
        false => page.parent().unwrap().join(file),
    };
    let Ok(real) = resolved.canonicalize() else {
        return Some(format!("{} does not exist", resolved.display()));
    };
    let root = Path::new(ROOT).canonicalize().unwrap();
    if !real.starts_with(&root) {
        return Some(format!("{} is outside the repository", real.display()));
    }
    let anchor = anchor?;
    if real.extension().is_none_or(|e| e != "md") {
        return None;
    }
    let text = std::fs::read_to_string(&real).unwrap();
    match anchors(&text).contains(anchor) {
        true => None,
        false => Some(format!("{} has no heading #{anchor}", real.display())),
    }
}

/// Every broken link of every page, as `page:line: target: why`.
fn broken_links() -> Vec<String> {
    let mut bad = Vec::new();
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        for (n, line) in prose(&text) {
            for target in link_targets(&line) {
                if let Some(why) = broken(&page, &target) {
                    bad.push(format!("{}:{n}: {target}: {why}", page.display()));
                }
            }
        }
    }
    bad
}

#[test]
fn every_relative_link_and_image_resolves_inside_the_repository() {
    let bad = broken_links();
    assert!(bad.is_empty(), "broken links:\n{}", bad.join("\n"));
    // The checker itself finds what it must: a made-up page with a missing
    // file, a missing anchor and a path out of the repository.
    let page = Path::new(ROOT).join("docs").join("probe.md");
    assert!(broken(&page, "no-such-page.md").is_some());
    assert!(broken(&page, "architecture.md#no-such-heading").is_some());
    assert!(broken(&page, "../../outside.md").is_some());
    assert!(broken(&page, "architecture.md#errors").is_none());
    assert!(broken(&page, "images/tensorboard.png").is_none());
    assert_eq!(
        slug("Quick start: the command line"),
        "quick-start-the-command-line"
    );
}

#[test]
fn no_page_points_outside_the_repository() {
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        for needle in ["../shared", "DESIGN.md"] {
            assert!(
                !text.contains(needle),
                "{} mentions {needle}",
                page.display()
            );
        }
    }
}

/// A checked output block: its commands (`$ gridnav ...`) and, for each,
/// the lines the README shows after it.
struct Transcript {
    page: PathBuf,
    line: usize,
    runs: Vec<(String, Vec<String>)>,
}

/// The ```text blocks that follow an `<!-- output-checked` comment.
fn transcripts(page: &Path) -> Vec<Transcript> {
    let text = std::fs::read_to_string(page).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        if !lines[i].starts_with("<!-- output-checked:") {
            i += 1;
            continue;
        }
        assert_eq!(lines[i + 1], "```text", "{}:{}", page.display(), i + 2);
        let mut t = Transcript {
            page: page.to_path_buf(),
            line: i + 1,
            runs: Vec::new(),
        };
        i += 2;
        while lines[i] != "```" {
            match lines[i].strip_prefix("$ ") {
                Some(cmd) => t.runs.push((cmd.to_string(), Vec::new())),
                None => t
                    .runs
                    .last_mut()
                    .expect("a block starts with `$ `")
                    .1
                    .push(lines[i].into()),
            }
            i += 1;
        }
        out.push(t);
    }
    out
}

/// A line with what varies from run to run masked: the rate after `sps`
/// and the thread count.
fn masked(line: &str) -> String {
    let words: Vec<&str> = line.split(' ').collect();
    let mut out = Vec::with_capacity(words.len());
    let mut after_sps = false;
    for w in words {
        // The rate is right-aligned: its padding varies with its digits.
        if after_sps {
            if !w.is_empty() {
                out.push("<sps>");
                after_sps = false;
            }
            continue;
        }
        after_sps = w == "sps";
        out.push(w);
    }
    let mut s = out.join(" ");
    while let Some(at) = s.find(" threads)") {
        let open = s[..at].rfind('(').unwrap();
        s.replace_range(open..at + " threads)".len(), "(<threads>)");
    }
    s
}

/// Runs `cmd` (`gridnav ARGS`, no quoting) in `dir` with stdout and stderr
/// on one pipe, so its lines come in the order a terminal shows them.
fn transcript_of(cmd: &str, dir: &Path) -> Vec<String> {
    let args: Vec<&str> = cmd.split_whitespace().collect();
    assert_eq!(args[0], "gridnav", "a checked block runs gridnav: {cmd}");
    let log = dir.join(".output");
    let file = std::fs::File::create(&log).unwrap();
    let status = Command::new(env!("CARGO_BIN_EXE_gridnav"))
        .args(&args[1..])
        .current_dir(dir)
        .stdout(Stdio::from(file.try_clone().unwrap()))
        .stderr(Stdio::from(file))
        .status()
        .unwrap();
    assert!(status.success(), "{cmd}: {status}");
    std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .filter(|l| !l.contains("XDG_RUNTIME_DIR"))
        .map(String::from)
        .collect()
}

#[test]
fn the_readmes_quick_start_prints_what_the_readme_shows() {
    let blocks = transcripts(&Path::new(ROOT).join("README.md"));
    assert!(!blocks.is_empty(), "README.md has no output-checked block");
    let dir = crate::common::bin::tmp("readme-quick-start");
    std::fs::create_dir_all(&dir).unwrap();
    for block in blocks {
        for (cmd, shown) in &block.runs {
            let printed = transcript_of(cmd, &dir);
            let (shown, printed): (Vec<_>, Vec<_>) = (
                shown.iter().map(|l| masked(l)).collect(),
                printed.iter().map(|l| masked(l)).collect(),
            );
            assert_eq!(
                shown,
                printed,
                "{}:{}: `{cmd}` prints other lines than the page shows",
                block.page.display(),
                block.line
            );
        }
    }
}

/// The ```text blocks that follow an `<!-- output-from: FILE -->` comment,
/// as (page, line, FILE relative to the page, the block's lines).
fn quoted_outputs(page: &Path) -> Vec<(usize, PathBuf, Vec<String>)> {
    let text = std::fs::read_to_string(page).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let Some(rest) = line.strip_prefix("<!-- output-from: ") else {
            continue;
        };
        let file = rest.trim_end_matches("-->").trim();
        assert_eq!(lines[i + 1], "```text", "{}:{}", page.display(), i + 2);
        let block = lines[i + 2..]
            .iter()
            .take_while(|l| **l != "```")
            .map(|l| l.to_string())
            .collect();
        out.push((i + 1, page.parent().unwrap().join(file), block));
    }
    out
}

/// Pages quote saved output (`scripts/screenshots.sh` writes it): every
/// line they show is a line of the file, in the file's order, so an
/// elision may drop lines but never change one.
#[test]
fn quoted_output_is_what_the_saved_run_printed() {
    let mut seen = 0;
    for page in pages() {
        for (line, file, block) in quoted_outputs(&page) {
            seen += 1;
            let saved = std::fs::read_to_string(&file)
                .unwrap_or_else(|e| panic!("{}:{line}: {}: {e}", page.display(), file.display()));
            let mut rest = saved.lines().filter(|l| !l.contains("XDG_RUNTIME_DIR"));
            for shown in &block {
                assert!(
                    rest.any(|l| l == shown),
                    "{}:{line}: `{shown}` is not in {} (in this order)",
                    page.display(),
                    file.display()
                );
            }
        }
    }
    assert!(seen > 0, "no page quotes saved output");
}

#[test]
fn masking_hides_only_the_rate_and_the_threads() {
    assert_eq!(
        masked("update    1  steps        2048  sps    646190  episodes     0"),
        "update    1  steps        2048  sps <sps>  episodes     0"
    );
    assert_eq!(
        masked("steps 2048  sps     46613  episodes"),
        masked("steps 2048  sps    646190  episodes")
    );
    assert_eq!(
        masked("eval: on CPU backend (2 threads), seed 4"),
        "eval: on CPU backend (<threads>), seed 4"
    );
    assert_ne!(masked("return 4.65"), masked("return 4.66"));
}

/// Every page is a doc-test (src/lib.rs includes it), and no page opens a
/// bare fence, which rustdoc would compile as Rust.
#[test]
fn every_page_is_compiled_as_a_doc_test() {
    let lib = std::fs::read_to_string(Path::new(ROOT).join("src/lib.rs")).unwrap();
    for page in pages() {
        let rel = page
            .strip_prefix(ROOT)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        let rel = rel.trim_start_matches('/');
        assert!(
            lib.contains(&format!("include_str!(\"../{rel}\")")),
            "src/lib.rs does not compile {rel} as a doc-test"
        );
        let mut inside = false;
        for (n, line) in std::fs::read_to_string(&page).unwrap().lines().enumerate() {
            let fence = line.trim_start();
            if !fence.starts_with("```") {
                continue;
            }
            assert!(
                inside || fence != "```",
                "{rel}:{}: a bare ``` block is compiled as Rust: name its language (text, sh, toml, ...)",
                n + 1
            );
            inside = !inside;
        }
    }
}
