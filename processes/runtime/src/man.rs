//! Man pages and the book's command-line reference, from the clap definitions that `--help`
//! prints, so the three never disagree. Every binary of the cell writes its own man pages with
//! `--man-pages DIR` (the Debian package ships them) and its reference page with
//! `--help-markdown` (`make docs` puts it in `docs/src/reference/cli/`).

use std::ffi::OsStr;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Every binary of the cell: the ones the package installs, each with its man pages and its
/// reference page.
pub const BINARIES: [&str; 8] = [
    "cell",
    "cell-controller",
    "cell-supervisor",
    "cell-screw-vision",
    "cell-camera",
    "cell-kinect",
    "cell-world-sim",
    "cell-bridge",
];

/// The first argument that asks a binary for its man pages instead of running it.
pub const MAN_PAGES_FLAG: &str = "--man-pages";

/// The first argument that asks a binary for its command-line reference, in Markdown, on
/// stdout.
pub const MARKDOWN_FLAG: &str = "--help-markdown";

/// The width the reference's help text is wrapped at, whatever the terminal.
const REFERENCE_WIDTH: usize = 100;

/// Parses the command line as `A`; or, when the first argument is [`MAN_PAGES_FLAG`] `DIR`,
/// writes `A`'s man pages to DIR (one per command and subcommand: `cell.1`, `cell-run.1`, ...),
/// prints their paths and exits; or, when it is [`MARKDOWN_FLAG`], prints `A`'s reference page
/// and exits. Also returns the matches, for what every command shares (`--log-format`).
pub fn parse_or_write_man_pages<A: clap::Parser>() -> (A, clap::ArgMatches) {
    let mut args = std::env::args_os().skip(1);
    let first = args.next();
    let asks = |flag: &str| first.as_deref() == Some(OsStr::new(flag));
    if !asks(MAN_PAGES_FLAG) && !asks(MARKDOWN_FLAG) {
        let matches = A::command().get_matches();
        let parsed = A::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
        return (parsed, matches);
    }
    // Pages are named for the binary (`cell-controller.1`), not the crate clap names it by.
    let binary = std::env::args_os()
        .next()
        .map(PathBuf::from)
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()));
    let mut command = A::command();
    if let Some(binary) = binary {
        // clap names commands by &'static str; this process exits once the pages are written.
        command = command.name(&*Box::leak(binary.into_boxed_str()));
    }
    if asks(MARKDOWN_FLAG) {
        print!("{}", markdown_reference(command));
        std::process::exit(0)
    }
    let Some(dir) = args.next().map(PathBuf::from) else {
        eprintln!("{MAN_PAGES_FLAG} needs the folder to write the pages to");
        std::process::exit(2);
    };
    match write_man_pages(command, &dir) {
        Ok(pages) => {
            for page in pages {
                println!("{}", page.display());
            }
            std::process::exit(0)
        }
        Err(e) => {
            eprintln!("cannot write man pages to {}: {e}", dir.display());
            std::process::exit(1)
        }
    }
}

/// The reference page of `command`: a heading per command and subcommand (`cell run`, ...),
/// each with its long `--help` text as `--help` prints it, wrapped at a fixed width.
pub fn markdown_reference(command: clap::Command) -> String {
    let mut command = command
        .term_width(REFERENCE_WIDTH)
        .max_term_width(REFERENCE_WIDTH);
    command.build();
    let name = command.get_name().to_string();
    let mut page = format!(
        "# {name}\n\n<!-- Written by `{name} {MARKDOWN_FLAG}` from its clap definitions: edit \
         those, then run `make docs`. -->\n"
    );
    write_command(&mut page, &mut command, &[]);
    page
}

fn write_command(page: &mut String, command: &mut clap::Command, parents: &[String]) {
    let mut path = parents.to_vec();
    path.push(command.get_name().to_string());
    if !parents.is_empty() {
        let hashes = "#".repeat(path.len().min(6));
        let _ = write!(page, "\n{hashes} `{}`\n", path.join(" "));
    }
    let help = command.render_long_help().to_string();
    let help: Vec<&str> = help.lines().map(str::trim_end).collect();
    let _ = write!(page, "\n```text\n{}\n```\n", help.join("\n").trim_end());
    let subcommands: Vec<clap::Command> = command
        .get_subcommands()
        .filter(|s| s.get_name() != "help" && !s.is_hide_set())
        .cloned()
        .collect();
    for mut sub in subcommands {
        write_command(page, &mut sub, &path);
    }
}

/// Writes the pages of `command` and its subcommands (section 1) to `dir`, created if
/// missing; returns their paths, sorted.
pub fn write_man_pages(command: clap::Command, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    clap_mangen::generate_to(command, dir)?;
    let mut pages: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension() == Some(OsStr::new("1")))
        .collect();
    pages.sort();
    Ok(pages)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A command with a subcommand, as the cell's binaries are built.
    #[derive(clap::Parser)]
    #[command(
        name = "demo",
        about = "A demo",
        after_help = "Example:\n  demo go --fast"
    )]
    struct Demo {
        #[command(subcommand)]
        command: Sub,
    }

    #[derive(clap::Subcommand)]
    enum Sub {
        /// Go somewhere.
        Go {
            /// Quickly.
            #[arg(long)]
            fast: bool,
        },
    }

    #[test]
    fn every_command_and_subcommand_gets_a_page_with_its_options() {
        let dir = tempfile::tempdir().unwrap();
        let pages = write_man_pages(<Demo as clap::CommandFactory>::command(), dir.path()).unwrap();
        let names: Vec<String> = pages
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert!(names.contains(&"demo.1".into()), "{names:?}");
        assert!(names.contains(&"demo-go.1".into()), "{names:?}");
        let go = std::fs::read_to_string(dir.path().join("demo-go.1")).unwrap();
        assert!(go.contains(".TH demo-go 1"), "{go}");
        assert!(go.contains("fast") && go.contains("Quickly"), "{go}");
        let top = std::fs::read_to_string(dir.path().join("demo.1")).unwrap();
        assert!(top.contains("demo go \\-\\-fast"), "{top}");
    }

    #[test]
    fn the_reference_has_a_section_per_command_with_its_help() {
        let page = markdown_reference(<Demo as clap::CommandFactory>::command());
        assert!(page.starts_with("# demo\n"), "{page}");
        assert!(page.contains("\n## `demo go`\n"), "{page}");
        assert!(
            page.contains("--fast") && page.contains("Quickly"),
            "{page}"
        );
        assert!(page.contains("Example:\n  demo go --fast"), "{page}");
        assert!(!page.contains("`demo help`"), "{page}");
    }
}
