//! The README and the book say what the code does: the tables the code owns (streams, the
//! fault matrix, halt reasons, config keys, the command-line reference) are compared with it,
//! every `cell` command line they show parses, every relative link resolves, and every crate's
//! README names its dependencies.

use cell_integration::{bin, refused_with_help, workspace};
use cell_runtime::man::BINARIES;
use pulldown_cmark::{CodeBlockKind, Event, Parser, Tag, TagEnd};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

fn book() -> PathBuf {
    workspace().join("docs/src")
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The README and every page of the book.
fn documents() -> Vec<PathBuf> {
    fn walk(dir: &Path, found: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(&path, found);
            } else if path.extension().is_some_and(|e| e == "md") {
                found.push(path);
            }
        }
    }
    let mut found = vec![workspace().join("README.md")];
    walk(&book(), &mut found);
    found.sort();
    found
}

fn relative(path: &Path) -> String {
    path.strip_prefix(workspace())
        .unwrap_or(path)
        .display()
        .to_string()
}

/// The text between `<!-- NAME:begin -->` and `<!-- NAME:end -->` of a page.
fn section(page: &str, name: &str) -> String {
    let text = read(&book().join(page));
    let begin_marker = format!("<!-- {name}:begin -->\n");
    let begin = text.find(&begin_marker).expect("begin marker") + begin_marker.len();
    let end = text
        .find(&format!("<!-- {name}:end -->"))
        .expect("end marker");
    text[begin..end].to_string()
}

#[test]
fn the_book_table_equals_the_stream_table() {
    assert_eq!(
        section("reference/streams.md", "streams"),
        shared_types::streams::markdown_table(),
        "paste the table `cell check` prints into docs/src/reference/streams.md"
    );
}

#[test]
fn the_book_lists_the_fault_matrix_the_campaign_injects() {
    let out = Command::new(bin("cell"))
        .args(["chaos", "--print-matrix"])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert_eq!(
        section("safety/fault-campaign.md", "chaos-matrix"),
        String::from_utf8(out.stdout).unwrap(),
        "paste what `cell chaos --print-matrix` prints into docs/src/safety/fault-campaign.md"
    );
}

#[test]
fn every_halt_reason_has_a_row_in_the_safety_contract() {
    let page = read(&book().join("concepts/safety-contract.md"));
    let rows: BTreeSet<String> = table_rows(&page)
        .into_iter()
        .filter_map(|row| row.first().cloned())
        .collect();
    let missing: Vec<String> = shared_types::samples::HaltReason::ALL
        .iter()
        .filter(|r| **r != shared_types::samples::HaltReason::None)
        .map(|r| format!("`{r:?}`"))
        .filter(|name| !rows.contains(name))
        .collect();
    assert!(
        missing.is_empty(),
        "halt reasons without a row in docs/src/concepts/safety-contract.md: {missing:?}"
    );
}

#[test]
fn the_command_line_reference_is_what_each_binary_writes() {
    let mut stale = Vec::new();
    for name in BINARIES {
        let out = Command::new(bin(name))
            .arg(cell_runtime::man::MARKDOWN_FLAG)
            .output()
            .unwrap();
        assert!(out.status.success(), "{name} --help-markdown failed");
        let page = book().join(format!("reference/cli/{name}.md"));
        let written = std::fs::read_to_string(&page).unwrap_or_default();
        if written != String::from_utf8_lossy(&out.stdout) {
            stale.push(relative(&page));
        }
    }
    assert!(
        stale.is_empty(),
        "the command-line reference differs from the binaries' --help: run `make docs` \
         (it rewrites {stale:?})"
    );
}

/// The rows of every Markdown table of a page, cells trimmed, header and rule rows left out.
fn table_rows(page: &str) -> Vec<Vec<String>> {
    let lines: Vec<&str> = page.lines().map(str::trim).collect();
    let mut rows = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let is_rule = |l: &str| l.starts_with("|---") || l.starts_with("| ---");
        if !line.starts_with('|') || is_rule(line) {
            continue;
        }
        if lines.get(i + 1).is_some_and(|next| is_rule(next)) {
            continue;
        }
        let cells = line.trim_matches('|').split(" | ");
        rows.push(cells.map(|c| c.trim().to_string()).collect());
    }
    rows
}

/// Every leaf key of a config, dotted, with its value. Arrays of tables become `name[]`
/// (their values vary by entry) and `[streams."name"]` becomes `streams.<stream>`.
fn config_keys(value: &toml::Value, prefix: &str, keys: &mut BTreeMap<String, Option<String>>) {
    match value {
        toml::Value::Table(table) => {
            for (key, value) in table {
                let key = match prefix {
                    "streams" => "<stream>".to_string(),
                    _ => key.clone(),
                };
                let path = match prefix {
                    "" => key,
                    _ => format!("{prefix}.{key}"),
                };
                config_keys(value, &path, keys);
            }
        }
        toml::Value::Array(items)
            if items.iter().all(toml::Value::is_table) && !items.is_empty() =>
        {
            for item in items {
                config_keys(item, &format!("{prefix}[]"), keys);
            }
        }
        leaf => {
            let shown =
                (!prefix.contains("[]") && !prefix.contains("<stream>")).then(|| leaf.to_string());
            keys.insert(prefix.to_string(), shown);
        }
    }
}

/// Sets `key` (dotted, as [`config_keys`] writes it) to `value` in a config document.
fn set_key(doc: &mut toml::Value, key: &str, value: toml::Value) {
    let mut parts = key.split('.').peekable();
    let mut at = doc;
    while let Some(part) = parts.next() {
        let (name, first_entry) = match part.strip_suffix("[]") {
            Some(name) => (name, true),
            None => (part, false),
        };
        let name = if name == "<stream>" {
            "robot/state"
        } else {
            name
        };
        let table = at.as_table_mut().expect("a table on the key's path");
        if parts.peek().is_none() {
            table.insert(name.to_string(), value);
            return;
        }
        let next = table.entry(name).or_insert_with(|| match first_entry {
            true => toml::Value::Array(vec![toml::Value::Table(Default::default())]),
            false => toml::Value::Table(Default::default()),
        });
        at = match next {
            toml::Value::Array(items) => &mut items[0],
            table => table,
        };
    }
}

#[test]
fn the_config_reference_names_every_key_with_its_shipped_value() {
    let shipped_path = workspace().join("deploy/config/cell.toml");
    let shipped_text = read(&shipped_path);
    let shipped: shared_types::config::CellConfig =
        cell_runtime::config::parse(&shipped_text, &shipped_path).unwrap();
    let mut keys = BTreeMap::new();
    config_keys(&toml::Value::try_from(&shipped).unwrap(), "", &mut keys);

    let page_path = book().join("reference/config.md");
    let page = read(&page_path);
    let mut documented = BTreeMap::new();
    for row in table_rows(&page) {
        let [key, _unit, value, _meaning] = row.as_slice() else {
            continue;
        };
        let Some(key) = key.strip_prefix('`').and_then(|k| k.strip_suffix('`')) else {
            continue;
        };
        // `v` as shipped, `-` where it differs per entry, or `none; e.g. `v`` for a key the
        // shipped file leaves out.
        let value = value.strip_prefix("none; e.g. ").unwrap_or(value);
        let value = value
            .strip_prefix('`')
            .and_then(|v| v.strip_suffix('`'))
            .unwrap_or(value);
        documented.insert(key.to_string(), value.to_string());
    }

    let mut problems = Vec::new();
    for (key, shipped_value) in &keys {
        match (documented.get(key), shipped_value) {
            (None, shipped) => problems.push(format!(
                "missing: | `{key}` | | `{}` | |",
                shipped.as_deref().unwrap_or("-")
            )),
            (Some(doc), Some(shipped)) if shipped != doc => problems.push(format!(
                "`{key}` is `{doc}` in the reference, `{shipped}` shipped"
            )),
            _ => {}
        }
    }
    // The keys the reference names beyond the shipped file, with the values it gives, all in
    // one copy of it: the parser refuses a key the config types do not take (unknown fields
    // are errors) and names it.
    let mut extended: toml::Value = toml::from_str(&shipped_text).unwrap();
    let mut extra = 0;
    for (key, value) in documented.iter().filter(|(k, _)| !keys.contains_key(*k)) {
        match toml::from_str::<toml::Table>(&format!("v = {value}")) {
            Ok(mut parsed) => set_key(&mut extended, key, parsed.remove("v").unwrap()),
            Err(_) => problems.push(format!("`{key}`: `{value}` is not a TOML value")),
        }
        extra += 1;
    }
    let text = toml::to_string(&extended).unwrap();
    let parsed = cell_runtime::config::parse::<shared_types::config::CellConfig>(
        &text,
        Path::new("the reference's values"),
    );
    if let Err(e) = parsed {
        problems.push(format!("the {extra} keys beyond the shipped file: {e}"));
    }
    assert!(
        problems.is_empty(),
        "{} does not match the config types and deploy/config/cell.toml:\n{}",
        relative(&page_path),
        problems.join("\n")
    );
}

/// The `cell ...` (and `cell-*`) command lines of a page: every line of its shell code blocks,
/// and every inline code span that is a command. A synopsis's `[optional]` parts and a
/// word's `a|b` alternatives after the first are left out.
fn command_lines(page: &str) -> Vec<String> {
    let mut lines = Vec::new();
    let mut shell_block = None::<String>;
    for event in Parser::new(page) {
        match event {
            Event::Start(Tag::CodeBlock(CodeBlockKind::Fenced(lang))) => {
                let shell = matches!(&*lang, "sh" | "bash" | "shell" | "console");
                shell_block = shell.then(String::new);
            }
            Event::Text(text) => {
                if let Some(block) = &mut shell_block {
                    block.push_str(&text);
                }
            }
            Event::End(TagEnd::CodeBlock) => {
                if let Some(block) = shell_block.take() {
                    lines.extend(block.replace("\\\n", " ").lines().map(str::to_string));
                }
            }
            Event::Code(span) => lines.push(span.to_string()),
            _ => {}
        }
    }
    lines.into_iter().filter_map(|l| command(&l)).collect()
}

/// The command a line runs, from its program on (`cell ...`), or `None` when it runs none of
/// ours.
fn command(line: &str) -> Option<String> {
    let mut line = line.trim().trim_start_matches("$ ").to_string();
    // A shell substitution stands for a value: `--seed $(date +%j)`.
    while let Some(start) = line.find("$(") {
        let end = line[start..]
            .find(')')
            .map_or(line.len(), |e| start + e + 1);
        line.replace_range(start..end, "1");
    }
    // A synopsis's `N` stands for a number, as FILE and DIR stand for paths.
    let line = line
        .split(' ')
        .map(|w| if w == "N" { "1" } else { w })
        .collect::<Vec<_>>()
        .join(" ");
    let line = line.split(" #").next()?;
    let line = line
        .split(" | ")
        .next()?
        .split(" && ")
        .next()?
        .split(" > ")
        .next()?;
    let words: Vec<&str> = line.split_whitespace().collect();
    let start = words.iter().position(|w| {
        let program = w.rsplit('/').next().unwrap_or(w);
        BINARIES.contains(&program)
    })?;
    // `runuser -u robotcell -- cell ...`, `target/checked/cell ...`, `/usr/bin/cell ...`.
    if start > 0 && !matches!(words[start - 1], "--" | "sudo") {
        return None;
    }
    let mut kept = Vec::new();
    let mut depth = 0usize;
    for word in &words[start..] {
        let opens = word.matches('[').count();
        let closes = word.matches(']').count();
        if depth == 0 && opens == 0 && *word != "..." {
            let word = word
                .rsplit('/')
                .next()
                .filter(|_| kept.is_empty())
                .unwrap_or(word);
            kept.push(word.split('|').next().unwrap_or(word).to_string());
        }
        depth = (depth + opens).saturating_sub(closes);
    }
    Some(kept.join(" "))
}

#[test]
fn every_command_line_in_the_readme_and_the_book_parses() {
    let mut checked = 0;
    let mut failures = Vec::new();
    for doc in documents() {
        if doc.starts_with(book().join("reference/cli")) {
            continue; // the binaries' own --help, checked by help_examples
        }
        for line in command_lines(&read(&doc)) {
            let Some(words) = shlex::split(&line) else {
                failures.push(format!("{}: `{line}` is not a shell line", relative(&doc)));
                continue;
            };
            checked += 1;
            if let Some(err) = refused_with_help(&words[0], &words[1..]) {
                failures.push(format!("{}: `{line}`: {err}", relative(&doc)));
            }
        }
    }
    println!("{checked} command lines parse");
    assert!(checked > 50, "only {checked} command lines found");
    assert!(
        failures.is_empty(),
        "command lines that do not parse:\n{}",
        failures.join("\n")
    );
}

/// A heading's anchor as mdBook and GitHub make it: lower case, spaces to dashes, other
/// punctuation dropped.
fn anchor(heading: &str) -> String {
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

/// The anchors of a page's headings, and its links (destination, as written).
fn anchors_and_links(page: &str) -> (BTreeSet<String>, Vec<String>) {
    let mut anchors = BTreeSet::new();
    let mut links = Vec::new();
    let mut heading = None::<String>;
    for event in Parser::new(page) {
        match event {
            Event::Start(Tag::Heading { .. }) => heading = Some(String::new()),
            Event::Text(t) | Event::Code(t) => {
                if let Some(h) = &mut heading {
                    h.push_str(&t);
                }
            }
            Event::End(TagEnd::Heading(_)) => {
                if let Some(h) = heading.take() {
                    anchors.insert(anchor(&h));
                }
            }
            Event::Start(Tag::Link { dest_url, .. })
            | Event::Start(Tag::Image { dest_url, .. }) => links.push(dest_url.to_string()),
            _ => {}
        }
    }
    (anchors, links)
}

#[test]
fn every_relative_link_and_anchor_of_the_readme_and_the_book_resolves() {
    let mut broken = Vec::new();
    let mut checked = 0;
    for doc in documents() {
        let (own_anchors, links) = anchors_and_links(&read(&doc));
        for link in links {
            if link.contains("://") || link.starts_with("mailto:") {
                continue;
            }
            checked += 1;
            let (file, fragment) = match link.split_once('#') {
                Some((file, fragment)) => (file, Some(fragment)),
                None => (link.as_str(), None),
            };
            let target = match file {
                "" => doc.clone(),
                file => doc.parent().unwrap().join(file),
            };
            if !target.exists() {
                broken.push(format!("{}: {link}: no such file", relative(&doc)));
                continue;
            }
            let Some(fragment) = fragment else { continue };
            let anchors = match file {
                "" => own_anchors.clone(),
                _ => anchors_and_links(&read(&target)).0,
            };
            if !anchors.contains(fragment) {
                broken.push(format!(
                    "{}: {link}: no heading with that anchor",
                    relative(&doc)
                ));
            }
        }
    }
    println!("{checked} relative links resolve");
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

/// The crate names of a README's `Depends on:` line.
fn readme_dependencies(readme: &str) -> Option<BTreeSet<String>> {
    let line = readme.lines().find(|l| l.starts_with("Depends on: "))?;
    Some(
        line.split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_string)
            .collect(),
    )
}

#[test]
fn every_crates_readme_names_the_dependencies_of_its_cargo_toml() {
    let root: toml::Table = toml::from_str(&read(&workspace().join("Cargo.toml"))).unwrap();
    let members = root["workspace"]["members"].as_array().unwrap();
    let mut problems = Vec::new();
    for member in members {
        let dir = workspace().join(member.as_str().unwrap());
        let manifest: toml::Table = toml::from_str(&read(&dir.join("Cargo.toml"))).unwrap();
        let declared: BTreeSet<String> = manifest
            .get("dependencies")
            .and_then(toml::Value::as_table)
            .map(|deps| deps.keys().cloned().collect())
            .unwrap_or_default();
        let readme_path = dir.join("README.md");
        let Ok(readme) = std::fs::read_to_string(&readme_path) else {
            problems.push(format!("{}: missing", relative(&readme_path)));
            continue;
        };
        let Some(named) = readme_dependencies(&readme) else {
            problems.push(format!("{}: no `Depends on:` line", relative(&readme_path)));
            continue;
        };
        let missing: Vec<_> = declared.difference(&named).collect();
        let extra: Vec<_> = named.difference(&declared).collect();
        if !missing.is_empty() || !extra.is_empty() {
            problems.push(format!(
                "{}: not named: {missing:?}; named but not in Cargo.toml: {extra:?}",
                relative(&readme_path)
            ));
        }
        let lines = readme.lines().count();
        if lines > 40 {
            problems.push(format!(
                "{}: {lines} lines, more than a screen",
                relative(&readme_path)
            ));
        }
    }
    assert!(
        problems.is_empty(),
        "crate READMEs:\n{}",
        problems.join("\n")
    );
}

#[test]
fn the_checks_find_what_they_look_for() {
    // The command finder: programs behind paths and `--`, synopses, pipes and comments.
    let page = "Run `cell run [--config FILE] --duration 3` or `cell probe publish|watch` or `cell chaos --only N`.\n\n\
                ```sh\nrunuser -u robotcell -- target/checked/cell top --once | jq .\nmake demo # cell run\n\
                cell chaos \\\n  --faults 3 --seed $(date +%j)\n```\n";
    assert_eq!(
        command_lines(page),
        [
            "cell run --duration 3",
            "cell probe publish",
            "cell chaos --only 1",
            "cell top --once",
            "cell chaos --faults 3 --seed 1"
        ]
    );
    assert_eq!(
        anchor("Running a cell: `cell run`"),
        "running-a-cell-cell-run"
    );
    let (anchors, links) = anchors_and_links("# A b\n\n[x](y.md#z) ![f](p.png)\n");
    assert!(anchors.contains("a-b"));
    assert_eq!(links, ["y.md#z", "p.png"]);
    assert_eq!(
        readme_dependencies("# x\n\nDepends on: `a`, `b-c`.\n"),
        Some(["a".to_string(), "b-c".to_string()].into())
    );
}
