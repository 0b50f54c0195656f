//! The PNG of `cell chaos`: the fault matrix as a heatmap beside histograms of detection and
//! standstill times.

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

/// One cell of the heatmap: a row (target and kind), a column (mode), and what it showed.
#[derive(Debug, Clone)]
pub struct HeatCell {
    /// The row's label.
    pub row: String,
    /// The column's label.
    pub column: &'static str,
    /// Faults injected; `None` where the cell is unreachable.
    pub count: Option<usize>,
    /// Of those, how many failed.
    pub failed: usize,
    /// Whether the cell must halt (else it must not).
    pub must_halt: bool,
}

fn heatmap(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    cells: &[HeatCell],
) -> Result<()> {
    let err = |e| anyhow!("{e:?}");
    let mut rows: Vec<&str> = Vec::new();
    let mut columns: Vec<&str> = Vec::new();
    for c in cells {
        if !rows.contains(&c.row.as_str()) {
            rows.push(&c.row);
        }
        if !columns.contains(&c.column) {
            columns.push(c.column);
        }
    }
    let (w, h) = area.dim_in_pixel();
    let (left, top, bottom) = (190i32, 56i32, 30i32);
    let cw = (w as i32 - left - 10) / columns.len().max(1) as i32;
    let rh = (h as i32 - top - bottom) / rows.len().max(1) as i32;
    let font = ("sans-serif", 14).into_font();
    area.draw(&Text::new(
        "faults per cell (green: as expected, red: failed; H must halt, - must not)",
        (10, 10),
        ("sans-serif", 16).into_font(),
    ))
    .map_err(err)?;
    for (i, col) in columns.iter().enumerate() {
        let x = left + i as i32 * cw + cw / 2 - 12;
        area.draw(&Text::new(col.to_string(), (x, top - 18), font.clone()))
            .map_err(err)?;
    }
    for (j, row) in rows.iter().enumerate() {
        let y = top + j as i32 * rh;
        area.draw(&Text::new(
            row.to_string(),
            (8, y + rh / 2 - 7),
            font.clone(),
        ))
        .map_err(err)?;
    }
    for c in cells {
        let i = columns.iter().position(|x| *x == c.column).unwrap_or(0) as i32;
        let j = rows.iter().position(|x| *x == c.row).unwrap_or(0) as i32;
        let (x0, y0) = (left + i * cw, top + j * rh);
        let fill = match c.count {
            None => RGBColor(225, 225, 225),
            Some(0) => RGBColor(255, 255, 255),
            Some(_) if c.failed > 0 => RGBColor(230, 80, 70),
            Some(_) => RGBColor(120, 200, 120),
        };
        area.draw(&Rectangle::new(
            [(x0, y0), (x0 + cw - 2, y0 + rh - 2)],
            fill.filled(),
        ))
        .map_err(err)?;
        let label = match c.count {
            None => "n/a".to_string(),
            Some(n) => format!("{n} {}", if c.must_halt { "H" } else { "-" }),
        };
        area.draw(&Text::new(
            label,
            (x0 + cw / 2 - 14, y0 + rh / 2 - 7),
            font.clone(),
        ))
        .map_err(err)?;
    }
    Ok(())
}

/// Draws the heatmap on the left and both histograms on the right.
pub fn draw(path: &Path, (detect, still): &(Vec<f64>, Vec<f64>), cells: &[HeatCell]) -> Result<()> {
    cell_recorder::plot::register_font();
    let root = BitMapBackend::new(path, (1500, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let (left, right) = root.split_horizontally(600);
    heatmap(&left, cells)?;
    let (upper, lower) = right.split_vertically(450);
    panel(&upper, "fault -> detection (ms)", detect, RED)?;
    panel(&lower, "detection -> standstill (ms)", still, BLUE)?;
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_heatmap_and_histograms_are_a_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("chaos.png");
        let cell = |column, count, failed| super::HeatCell {
            row: "Camera Kill".into(),
            column,
            count,
            failed,
            must_halt: column == "SA",
        };
        let cells = [
            cell("HA", Some(2), 0),
            cell("SA", Some(2), 1),
            cell("CT", None, 0),
        ];
        let times = (vec![12.0, 40.5, 41.0, 90.0], vec![200.0, 310.0]);
        super::draw(&path, &times, &cells).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
    }
}
