//! The PNG of `cell chaos`: histograms of detection and standstill times.

use anyhow::{anyhow, Result};
use plotters::prelude::*;
use std::path::Path;

fn panel(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    title: &str,
    values: &[f64],
    color: RGBColor,
) -> Result<()> {
    let max = values.iter().copied().fold(1.0, f64::max) * 1.05;
    let bins = 30usize;
    let width = max / bins as f64;
    let mut counts = vec![0u32; bins];
    for v in values {
        counts[((v / width) as usize).min(bins - 1)] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(0.0..max, 0u32..top + 1)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("ms")
        .y_desc("faults")
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .draw_series(counts.iter().enumerate().map(|(i, &c)| {
            let x0 = i as f64 * width;
            Rectangle::new([(x0, 0), (x0 + width * 0.9, c)], color.filled())
        }))
        .map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// Draws both histograms side by side.
pub fn histogram(path: &Path, (detect, still): &(Vec<f64>, Vec<f64>)) -> Result<()> {
    cell_recorder::plot::register_font();
    let root = BitMapBackend::new(path, (1200, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let (left, right) = root.split_horizontally(600);
    panel(&left, "fault -> detection (ms)", detect, RED)?;
    panel(&right, "detection -> standstill (ms)", still, BLUE)?;
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_histogram_is_a_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("chaos.png");
        super::histogram(&path, &(vec![12.0, 40.5, 41.0, 90.0], vec![200.0, 310.0])).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
    }
}
