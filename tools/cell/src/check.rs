//! `cell check [FILE...]`: validate config files and print the stream table.

use anyhow::Result;
use shared_types::config::CellConfig;
use shared_types::scenario::Scenario;
use shared_types::streams;
use std::path::PathBuf;

/// Arguments of `cell check`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell check deploy/config/cell.toml deploy/scenarios/*.toml\n  cell check   # prints the stream table only"
)]
pub struct CheckArgs {
    /// Files to validate: cell configs, or scenarios (files with a `[scenario]` table). Each
    /// problem names the file, the key and the value.
    pub files: Vec<PathBuf>,
    /// Do not print the stream table.
    #[arg(long)]
    pub quiet: bool,
}

/// A file with a top-level `[scenario]` table is a scenario; anything else is a cell config.
fn is_scenario(text: &str) -> bool {
    text.lines().any(|l| l.trim() == "[scenario]")
}

fn check_file(file: &std::path::Path) -> Result<String, cell_runtime::config::ConfigLoadError> {
    let text = std::fs::read_to_string(file).unwrap_or_default();
    if is_scenario(&text) {
        let s: Scenario = cell_runtime::config::load(file)?;
        Ok(format!(
            "scenario {:?}, {} screws ({} in place at the start)",
            s.scenario.name,
            s.operator.screw_count(),
            s.operator.in_place.len()
        ))
    } else {
        let c: CellConfig = cell_runtime::config::load(file)?;
        Ok(format!("cell {:?}", c.cell.name))
    }
}

/// Checks every file; exit code 1 if any is wrong.
pub fn run(args: CheckArgs) -> Result<i32> {
    let mut failures = 0;
    for file in &args.files {
        match check_file(file) {
            Ok(what) => println!("ok: {} ({what})", file.display()),
            Err(e) => {
                eprintln!("error: {e}");
                failures += 1;
            }
        }
    }
    if !args.quiet {
        println!("\n{}", streams::markdown_table());
    }
    Ok(if failures == 0 { 0 } else { 1 })
}
