//! `cell check [FILE...]`: validate config files and print the stream table.

use anyhow::Result;
use shared_types::config::CellConfig;
use shared_types::streams;
use std::path::PathBuf;

/// Arguments of `cell check`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell check deploy/config/cell.toml\n  cell check   # prints the stream table only"
)]
pub struct CheckArgs {
    /// Files to validate (cell configs). Each problem names the file, the key and the value.
    pub files: Vec<PathBuf>,
    /// Do not print the stream table.
    #[arg(long)]
    pub quiet: bool,
}

/// Checks every file; exit code 1 if any is wrong.
pub fn run(args: CheckArgs) -> Result<i32> {
    let mut failures = 0;
    for file in &args.files {
        match cell_runtime::config::load::<CellConfig>(file) {
            Ok(config) => println!("ok: {} (cell {:?})", file.display(), config.cell.name),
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
