//! The documentation points only at what a user has: every relative link of README.md and
//! docs/*.md resolves to a file of the repository (and its `#anchor` to a heading of that page),
//! every repository path those pages quote exists, every docs/ page that they and the code's
//! comments cite exists, none cites the project's private design notes, and docs/cli.md
//! documents every option of every subcommand.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// README.md and every docs/*.md page, as (path relative to the repository, text).
fn pages() -> Vec<(PathBuf, String)> {
    let mut paths = vec![PathBuf::from("README.md")];
    for entry in std::fs::read_dir(repo().join("docs")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "md") {
            paths.push(path.strip_prefix(repo()).unwrap().to_path_buf());
        }
    }
    paths.sort();
    paths
        .into_iter()
        .map(|p| {
            let text = std::fs::read_to_string(repo().join(&p)).unwrap();
            (p, text)
        })
        .collect()
}

/// `text` without its fenced code blocks, whose brackets are code, not links.
fn prose(text: &str) -> String {
    let mut out = String::new();
    let mut fenced = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if !fenced {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

/// The targets of the Markdown links `[text](target)` and of the HTML `src="target"` and
/// `href="target"` attributes of `text`.
fn link_targets(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (start, _) in text.match_indices("](") {
        let rest = &text[start + 2..];
        if let Some(end) = rest.find(')') {
            out.push(rest[..end].to_string());
        }
    }
    for attr in ["src=\"", "href=\""] {
        for (start, _) in text.match_indices(attr) {
            let rest = &text[start + attr.len()..];
            if let Some(end) = rest.find('"') {
                out.push(rest[..end].to_string());
            }
        }
    }
    out
}

/// The anchors a code host gives the headings of `text`: lower case, letters, digits, `-` and
/// `_` kept, spaces turned into `-`, everything else dropped; repeated headings get `-1`, `-2`.
fn anchors(text: &str) -> Vec<String> {
    let (mut out, mut bases) = (Vec::new(), Vec::<String>::new());
    for line in prose(text).lines() {
        let Some(heading) = line.strip_prefix('#') else {
            continue;
        };
        let heading = heading.trim_start_matches('#').trim();
        let slug: String = heading
            .to_lowercase()
            .chars()
            .filter_map(|c| match c {
                ' ' => Some('-'),
                c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
                _ => None,
            })
            .collect();
        let repeats = bases.iter().filter(|b| **b == slug).count();
        bases.push(slug.clone());
        out.push(if repeats == 0 {
            slug
        } else {
            format!("{slug}-{repeats}")
        });
    }
    out
}

#[test]
fn anchors_follow_the_code_hosts_rule() {
    let text = "# Results: the paper's comparison\n## `sbppo report`\n### 1.8 Larger swarms\n\
                ```sh\n# a comment\n```\n## Speed\n## Speed\n";
    assert_eq!(
        anchors(text),
        [
            "results-the-papers-comparison",
            "sbppo-report",
            "18-larger-swarms",
            "speed",
            "speed-1"
        ]
    );
}

#[test]
fn every_relative_link_of_the_docs_resolves() {
    let mut broken = Vec::new();
    let mut checked = 0;
    for (page, text) in pages() {
        let dir = page.parent().unwrap_or(Path::new(""));
        for target in link_targets(&prose(&text)) {
            if target.starts_with("http://") || target.starts_with("https://") {
                continue;
            }
            checked += 1;
            let (path, anchor) = match target.split_once('#') {
                Some((p, a)) => (p, Some(a)),
                None => (target.as_str(), None),
            };
            let file = if path.is_empty() {
                repo().join(&page)
            } else {
                repo().join(dir).join(path)
            };
            if !file.exists() {
                broken.push(format!("{}: {target} (no such file)", page.display()));
                continue;
            }
            if let Some(anchor) = anchor {
                let text = std::fs::read_to_string(&file).unwrap_or_default();
                if !anchors(&text).iter().any(|a| a == anchor) {
                    broken.push(format!("{}: {target} (no such heading)", page.display()));
                }
            }
        }
    }
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
    assert!(checked > 50, "only {checked} links found");
}

/// Every file under `dir` whose name ends in one of `exts`, skipping build output.
fn files_under(dir: &Path, exts: &[&str], out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if path.is_dir() {
            if name != "target" && !name.starts_with('.') {
                files_under(&path, exts, out);
            }
        } else if exts.iter().any(|e| name.ends_with(e)) {
            out.push(path);
        }
    }
}

/// The `docs/<page>.md` pages that `text` names.
fn cited_pages(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (start, _) in text.match_indices("docs/") {
        let name: String = text[start..]
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || matches!(c, '/' | '-' | '_' | '.'))
            .collect();
        if let Some(end) = name.find(".md") {
            out.push(name[..end + 3].to_string());
        }
    }
    out
}

/// The repository paths that `text` quotes as code (`` `src/render.rs` ``,
/// `` `tests/ppo.rs::name` ``), outside fenced blocks.
fn quoted_paths(text: &str) -> Vec<String> {
    const TOP: [&str; 10] = [
        "docs/",
        "src/",
        "tests/",
        "python/",
        "actor/",
        "benches/",
        "examples/",
        "fixtures/",
        "fuzz/",
        ".ci/",
    ];
    prose(text)
        .split('`')
        .skip(1)
        .step_by(2)
        .map(|span| span.split("::").next().unwrap_or(span))
        .filter(|span| TOP.iter().any(|t| span.starts_with(t)))
        .filter(|span| {
            span.chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '/' | '-' | '_' | '.'))
        })
        .map(str::to_string)
        .collect()
}

#[test]
fn the_docs_quote_only_paths_that_exist() {
    let mut missing = Vec::new();
    let mut quoted = 0;
    for (page, text) in pages() {
        for path in quoted_paths(&text) {
            quoted += 1;
            if !repo().join(&path).exists() {
                missing.push(format!("{}: {path}", page.display()));
            }
        }
    }
    assert!(missing.is_empty(), "no such files:\n{}", missing.join("\n"));
    assert!(quoted > 20, "only {quoted} quoted paths found");
}

#[test]
fn the_docs_and_the_code_cite_only_pages_users_have() {
    let mut files: Vec<PathBuf> = pages().into_iter().map(|(p, _)| repo().join(p)).collect();
    for dir in ["src", "tests", "python", "actor", "benches", "examples"] {
        files_under(&repo().join(dir), &[".rs", ".py", ".md"], &mut files);
    }
    let mut missing = Vec::new();
    let mut cited = 0;
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        let shown = file.strip_prefix(repo()).unwrap().display();
        for page in cited_pages(&text) {
            cited += 1;
            if !repo().join(&page).exists() {
                missing.push(format!("{shown}: {page}"));
            }
        }
        // The design notes the project was built from are not part of it. (Split so that
        // this file does not match itself.)
        let private = ["SPEC", ".md"].concat();
        for (k, line) in text.lines().enumerate() {
            let spec_section = line
                .match_indices("SPEC")
                .any(|(i, _)| line[i + 4..].starts_with([' ', '\'']));
            if line.contains(&private) || spec_section {
                missing.push(format!("{shown}:{}: {}", k + 1, line.trim()));
            }
        }
    }
    assert!(
        missing.is_empty(),
        "citations of files users lack:\n{}",
        missing.join("\n")
    );
    assert!(cited > 20, "only {cited} citations of docs/ pages found");
}

fn sbppo(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_sbppo"))
        .args(args)
        .output()
        .unwrap();
    assert!(out.status.success(), "sbppo {args:?}");
    String::from_utf8(out.stdout).unwrap()
}

/// The subcommands `sbppo --help` lists, without `help`.
fn subcommands() -> Vec<String> {
    let help = sbppo(&["--help"]);
    let list = help.split("Commands:").nth(1).expect("a command list");
    list.lines()
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        // A command's line starts two spaces in; wrapped descriptions further.
        .filter(|l| l.starts_with("  ") && !l.starts_with("   "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .map(str::to_string)
        .collect()
}

/// The long options (`--name`) that `help` lists, without `--help`.
fn long_options(help: &str) -> Vec<String> {
    help.lines()
        .filter_map(|l| {
            let l = l.trim_start();
            let l = l.strip_prefix("-h, ").unwrap_or(l);
            let name: String = l
                .strip_prefix("--")?
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '-')
                .collect();
            (name != "help").then(|| format!("--{name}"))
        })
        .collect()
}

#[test]
fn the_cli_page_documents_every_option_of_every_subcommand() {
    let page = std::fs::read_to_string(repo().join("docs/cli.md")).unwrap();
    let commands = subcommands();
    assert!(commands.len() >= 10, "{commands:?}");
    let mut undocumented = Vec::new();
    for command in &commands {
        let heading = format!("\n## `sbppo {command}`\n");
        let Some(start) = page.find(&heading) else {
            undocumented.push(format!("sbppo {command}: no section"));
            continue;
        };
        let body = &page[start + heading.len()..];
        let section = &body[..body.find("\n## ").unwrap_or(body.len())];
        let options = long_options(&sbppo(&[command, "--help"]));
        for option in options {
            if !section.contains(&format!("`{option}")) {
                undocumented.push(format!("sbppo {command} {option}"));
            }
        }
    }
    assert!(
        undocumented.is_empty(),
        "not in docs/cli.md:\n{}",
        undocumented.join("\n")
    );
}
