//! PNG line charts (plotters, with an embedded font so no system font library is needed), e.g.
//! the training curve of `fuzzylight train`.

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

static FONT: Once = Once::new();

fn ensure_font() {
    FONT.call_once(|| {
        // The embedded font is valid; registration only fails on a malformed font.
        let _ = register_font(
            "sans-serif",
            FontStyle::Normal,
            include_bytes!("../assets/DejaVuSans.ttf"),
        );
    });
}

/// The colours of the lines, in the order of the series.
const PALETTE: [RGBColor; 4] = [RED, BLUE, GREEN, MAGENTA];

/// One line of a chart: its legend label and its (x, y) points in x order. Points whose y is
/// not finite are not drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// The points.
    pub points: Vec<(f64, f64)>,
}

/// A 900 × 540 PNG at `out`: `series` as lines (red, blue, green, magenta), under `title`, with
/// the axes described by `x_desc` and `y_desc`. The x range spans every point (at least 1 wide);
/// the y range the finite values, 5 % beyond them.
pub fn line_chart(
    out: &Path,
    title: &str,
    (x_desc, y_desc): (&str, &str),
    series: &[Series<'_>],
) -> Result<()> {
    ensure_font();
    let root = BitMapBackend::new(out, (900, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let points = || series.iter().flat_map(|s| s.points.iter().copied());
    let (lo, hi) = points()
        .map(|(_, y)| y)
        .filter(|y| y.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    let (lo, hi) = if lo.is_finite() {
        (lo * 0.95, hi * 1.05 + 1e-9)
    } else {
        (0.0, 1.0)
    };
    let first = points().map(|(x, _)| x).reduce(f64::min).unwrap_or(1.0);
    let last = points()
        .map(|(x, _)| x)
        .reduce(f64::max)
        .unwrap_or(1.0)
        .max(first + 1.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(first..last, lo..hi)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (s, color) in series.iter().zip(PALETTE.iter().cycle()) {
        let color = color.to_rgba();
        let finite = s.points.iter().copied().filter(|p| p.1.is_finite());
        chart
            .draw_series(LineSeries::new(finite, color.stroke_width(2)))
            .map_err(|e| anyhow!("{e}"))?
            .label(s.label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_is_a_png_with_gaps_and_without_points() {
        let dir = std::env::temp_dir().join(format!("fuzzylight-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let lines = [
            Series {
                label: "a",
                points: vec![(1.0, 2.0), (2.0, f64::NAN), (3.0, 1.5)],
            },
            Series {
                label: "b",
                points: Vec::new(),
            },
        ];
        for (name, series) in [("lines.png", &lines[..]), ("empty.png", &[])] {
            let out = dir.join(name);
            line_chart(&out, "a chart", ("x", "y"), series).unwrap();
            let bytes = std::fs::read(&out).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{name}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
