//! Figures (plotters): the training loss history as PNG and SVG.

use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;
use scr_core::train::{EpochRecord, LossValues};

use crate::fsio;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the embedded font (PNGs need one in the binary; a fresh machine may have none).
pub fn register_font() {
    // PNGs need a font in the binary (a fresh machine may have none); SVG text needs none.
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    history: &[EpochRecord],
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    let mut series: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for (i, name) in LossValues::NAMES.iter().enumerate() {
        let pts: Vec<(f64, f64)> = history
            .iter()
            .map(|r| (r.epoch as f64 + 1.0, r.train.to_array()[i]))
            .filter(|(_, v)| *v > 0.0 && v.is_finite())
            .collect();
        if !pts.is_empty() {
            series.push((format!("train {name}"), pts));
        }
    }
    let val: Vec<(f64, f64)> = history
        .iter()
        .filter_map(|r| r.val.map(|v| (r.epoch as f64 + 1.0, v.total)))
        .filter(|(_, v)| *v > 0.0 && v.is_finite())
        .collect();
    if !val.is_empty() {
        series.push(("validation total".into(), val));
    }
    let (lo, hi) = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|(_, v)| *v))
        .fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = if lo.is_finite() && hi > 0.0 {
        (lo * 0.8, hi * 1.25)
    } else {
        (1e-6, 1.0)
    };
    let epochs = history.len().max(1) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.5..epochs + 0.5, (lo..hi).log_scale())
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    chart
        .configure_mesh()
        .x_desc("epoch")
        .y_desc("loss (log)")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .draw()
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    for (i, (name, pts)) in series.into_iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let style = if name.starts_with("validation") || name == "train total" {
            color.stroke_width(3)
        } else {
            color.stroke_width(1)
        };
        chart
            .draw_series(LineSeries::new(pts, style))
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    root.present().map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    Ok(())
}

/// Writes the loss history of a run as `png` and `svg` (each atomically).
pub fn loss_history(history: &[EpochRecord], title: &str, png: &Path, svg: &Path) -> anyhow::Result<()> {
    register_font();
    let size = (1000u32, 640u32);
    // plotters writes the PNG to a path when presenting: draw into a temporary file next to
    // the destination, then rename it over the destination.
    let dir = png
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut builder = tempfile::Builder::new();
    builder.prefix(".scr-").suffix(".png");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o644));
    }
    let tmp = builder
        .tempfile_in(dir)
        .with_context(|| format!("cannot write {}", png.display()))?;
    draw(BitMapBackend::new(tmp.path(), size).into_drawing_area(), title, history)?;
    tmp.persist(png)
        .map_err(|e| e.error)
        .with_context(|| format!("cannot write {}", png.display()))?;
    let mut text = String::new();
    draw(
        SVGBackend::with_string(&mut text, size).into_drawing_area(),
        title,
        history,
    )?;
    fsio::write_atomic(svg, text.as_bytes())
}
