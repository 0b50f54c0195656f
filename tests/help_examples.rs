//! Every example in every binary's `--help` parses, so that none a reader copies is stale.
//! Each example line is run with `--help` appended: clap reads every argument before it, so a
//! value it cannot take (the old `cell render --q` list, say) fails, and nothing else runs.
//! `cell`'s subcommands are checked in-process by `tools/cell`'s `every_help_example_parses`.

use cell_integration::{bin, refused_with_help};
use cell_runtime::man::BINARIES;
use std::process::Command;

/// The example lines of `name --help` that call `name`, as arguments.
fn examples(name: &str) -> Vec<Vec<String>> {
    let out = Command::new(bin(name)).arg("--help").output().unwrap();
    assert!(out.status.success(), "{name} --help failed");
    cell_runtime::cli::help_examples(&String::from_utf8_lossy(&out.stdout), name)
}

#[test]
fn every_binarys_help_examples_parse() {
    let mut checked = 0;
    let mut failures = Vec::new();
    for name in BINARIES {
        let found = examples(name);
        assert!(!found.is_empty(), "{name} --help has no example");
        for args in found {
            checked += 1;
            if let Some(err) = refused_with_help(name, &args) {
                failures.push(format!("{name} {}: {err}", args.join(" ")));
            }
        }
    }
    println!("{checked} examples parse");
    assert!(
        failures.is_empty(),
        "examples that do not parse:\n{}",
        failures.join("\n")
    );
}
