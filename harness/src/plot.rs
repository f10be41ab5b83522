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

/// What the x axis counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum XAxis {
    /// Whole numbers (rounds): ticks only at integers, labelled without decimals.
    Integer,
    /// Real values (noise scales).
    Real,
}

/// A 900 × 540 PNG at `out`: `series` as lines (red, blue, green, magenta), under `title`, with
/// the axes described by `x_desc` and `y_desc`. The x range spans every point (at least 1 wide);
/// the y range the finite values, 5 % below them and, above them, room for the legend, which
/// sits in the top band and so covers no line.
pub fn line_chart(
    out: &Path,
    title: &str,
    (x_desc, y_desc): (&str, &str),
    x_axis: XAxis,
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
        let span = (hi - lo).max(hi.abs() * 0.05).max(1e-9);
        let lo = lo - span * 0.05;
        // The legend's band: 32 px per line of a ~440 px plot, plus a margin.
        let band = (0.12 + 0.06 * series.len() as f64).min(0.6);
        (lo, hi + (hi - lo) * band / (1.0 - band))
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
    let integer_label = |x: &f64| format!("{}", x.round() as i64);
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 14));
    if x_axis == XAxis::Integer {
        // At most width + 1 labels: plotters then steps by 1, 2, 5, 10, ... (whole numbers).
        let width = (last - first).round().max(1.0) as usize;
        mesh.x_labels((width + 1).min(10))
            .x_label_formatter(&integer_label);
    }
    mesh.draw().map_err(|e| anyhow!("{e}"))?;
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
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// The colours of the bars, in the order of the series.
const BAR_PALETTE: [RGBColor; 10] = [
    RGBColor(120, 120, 120),
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// One set of bars of a grouped bar chart: its legend label and one value per group (a value
/// that is not finite draws no bar).
#[derive(Debug, Clone, PartialEq)]
pub struct Bars<'a> {
    /// Legend label.
    pub label: &'a str,
    /// One value per group.
    pub values: Vec<f64>,
}

/// A grouped bar chart as a 1200 × 600 PNG at `out`: one group per name in `groups` (the x
/// axis), one bar per entry of `bars` in each group. The y axis starts below the smallest
/// value (differences of a few per cent stay visible) and leaves a band for the legend on top.
pub fn bar_chart(
    out: &Path,
    title: &str,
    y_desc: &str,
    groups: &[String],
    bars: &[Bars<'_>],
) -> Result<()> {
    ensure_font();
    let root = BitMapBackend::new(out, (1200, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let values = || bars.iter().flat_map(|b| b.values.iter().copied());
    let (lo, hi) = values()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    let (lo, hi) = if lo.is_finite() {
        let span = (hi - lo).max(hi.abs() * 0.1).max(1e-9);
        let lo = (lo - span * 0.3).max(0.0_f64.min(lo));
        let band = (0.08 + 0.038 * bars.len() as f64).min(0.5);
        (lo, hi + (hi - lo) * band / (1.0 - band))
    } else {
        (0.0, 1.0)
    };
    let k = bars.len().max(1) as u32;
    let slots = groups.len().max(1) as u32 * (k + 1);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((0..slots).into_segmented(), lo..hi)
        .map_err(|e| anyhow!("{e}"))?;
    let label_of = |v: &SegmentValue<u32>| match v {
        SegmentValue::CenterOf(x) | SegmentValue::Exact(x) if x % (k + 1) == k / 2 => groups
            .get((x / (k + 1)) as usize)
            .cloned()
            .unwrap_or_default(),
        _ => String::new(),
    };
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(slots as usize)
        .x_label_formatter(&label_of)
        .y_desc(y_desc)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    for (j, (b, color)) in bars.iter().zip(BAR_PALETTE.iter().cycle()).enumerate() {
        let color = color.to_rgba();
        let rects = b
            .values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .map(|(g, &v)| {
                let x = g as u32 * (k + 1) + j as u32;
                Rectangle::new(
                    [
                        (SegmentValue::Exact(x), lo),
                        (SegmentValue::Exact(x + 1), v),
                    ],
                    color.filled(),
                )
            })
            .collect::<Vec<_>>();
        chart
            .draw_series(rects)
            .map_err(|e| anyhow!("{e}"))?
            .label(b.label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], color.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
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
            line_chart(&out, "a chart", ("x", "y"), XAxis::Integer, series).unwrap();
            let bytes = std::fs::read(&out).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{name}");
        }
        let out = dir.join("bars.png");
        let groups = vec!["JiNan1".to_owned(), "JiNan2".to_owned()];
        let bars = [
            Bars {
                label: "MaxPressure",
                values: vec![280.0, 260.0],
            },
            Bars {
                label: "FuzzyLight",
                values: vec![250.0, f64::NAN],
            },
        ];
        bar_chart(&out, "bars", "log ATT (s)", &groups, &bars).unwrap();
        assert_eq!(&std::fs::read(&out).unwrap()[1..4], b"PNG");
        bar_chart(&out, "none", "log ATT (s)", &[], &[]).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
    }
}
