//! Runs screw vision on one 1024x768 grey PNG captured at joint positions q and prints the
//! hole table:
//!
//! ```sh
//! cargo run -p cell_screw_vision --example detect -- frame.png -1.57 -0.2 0 1.9 0 -0.6 0
//! ```
//! (`cell render` writes such PNGs.) The config is `deploy/config/cell.toml`.

use anyhow::{bail, Context};
use cell_screw_vision::ScrewVision;
use opencv::prelude::*;
use shared_types::samples::{
    encoding, CameraImage, ScrewTable, IMAGE_BYTES, IMAGE_HEIGHT, IMAGE_WIDTH,
};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [png, q @ ..] = args.as_slice() else {
        bail!("usage: detect FRAME.png q1 .. q7")
    };
    let q: Vec<f64> = q.iter().map(|s| s.parse()).collect::<Result<_, _>>()?;
    let q: [f64; 7] = q
        .try_into()
        .map_err(|_| anyhow::anyhow!("give 7 joint positions [rad]"))?;
    let img = opencv::imgcodecs::imread(png, opencv::imgcodecs::IMREAD_GRAYSCALE)?;
    if img.cols() != IMAGE_WIDTH as i32 || img.rows() != IMAGE_HEIGHT as i32 {
        bail!(
            "{png} is {}x{}; a camera frame is 1024x768",
            img.cols(),
            img.rows()
        );
    }
    let config = cell_runtime::config::load("deploy/config/cell.toml".as_ref())?;
    let mut vision = ScrewVision::new(&config)?;
    let mut frame: Box<CameraImage> = bytemuck::zeroed_box();
    frame
        .pixels
        .copy_from_slice(&img.data_bytes()?[..IMAGE_BYTES]);
    (frame.width, frame.height, frame.stride) =
        (IMAGE_WIDTH as u32, IMAGE_HEIGHT as u32, IMAGE_WIDTH as u32);
    frame.encoding = encoding::MONO8;
    frame.q_at_capture = q;
    // A new hole gets its id on its second sighting: show the frame twice.
    for sequence in 0..2 {
        frame.header.sequence = sequence;
        vision.step(&frame, 0).with_context(|| png.clone())?;
    }
    let mut table: ScrewTable = bytemuck::Zeroable::zeroed();
    vision.write_table(&mut table);
    for h in &table.holes[..table.hole_count as usize] {
        println!(
            "hole {} state {} at B {:.4?} image {:.2?}",
            h.id, h.state, h.base_position, h.image_point
        );
    }
    Ok(())
}
