//! Runs the labelled dataset and the speed benchmark and prints both, as `cell eval vision`
//! and `cell bench vision` will:
//!
//! ```sh
//! cargo run --release -p cell_vision_eval --example vision_report -- 90 300 deploy/scenarios/*.toml
//! ```
//! Arguments: frames per scene (default 90), benchmark frames (default 300), scenario files.

use cell_vision_eval::{bench_vision, eval_vision, EvalOptions};
use shared_types::config::CellConfig;
use shared_types::scenario::Scenario;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let frames = args.first().map(|s| s.parse()).transpose()?.unwrap_or(90);
    let bench_frames = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(300);
    let config: CellConfig = cell_runtime::config::load("deploy/config/cell.toml".as_ref())?;
    let mut scenarios = Vec::new();
    for path in args.iter().skip(2) {
        let s: Scenario = cell_runtime::config::load(path.as_ref())?;
        scenarios.push((path.clone(), s));
    }
    let options = EvalOptions {
        frames_per_scene: frames,
        scenarios,
    };
    let eval = eval_vision(&config, &options, &mut |p| {
        if p.frames_done % 50 == 0 || p.frames_done == p.frames_total {
            eprintln!("eval: {} {}/{}", p.scene, p.frames_done, p.frames_total);
        }
    })?;
    println!("{eval:#?}");
    println!("{:#?}", bench_vision(&config, bench_frames)?);
    Ok(())
}
