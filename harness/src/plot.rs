//! PNG plots of training runs (plotters, with an embedded font so no system font library is
//! needed).

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use crate::train::RoundRecord;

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

/// Train and evaluation log-ATT per round.
pub fn training_curve(records: &[RoundRecord], scenario: &str, out: &Path) -> Result<()> {
    ensure_font();
    let root = BitMapBackend::new(out, (900, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let finite = |v: f64| v.is_finite();
    let values: Vec<f64> = records
        .iter()
        .flat_map(|r| [r.train_att, r.eval_att])
        .filter(|v| finite(*v))
        .collect();
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let (lo, hi) = if lo.is_finite() {
        (lo * 0.95, hi * 1.05 + 1e-9)
    } else {
        (0.0, 1.0)
    };
    let first = records.first().map_or(1, |r| r.round);
    let last = records.last().map_or(1, |r| r.round).max(first + 1);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("FuzzyLight training, {scenario}"),
            ("sans-serif", 24),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(first as f64..last as f64, lo..hi)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("round")
        .y_desc("log ATT (s)")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    let series = [
        ("train (exploring)", RED.to_rgba(), 0usize),
        ("evaluation", BLUE.to_rgba(), 1),
    ];
    for (label, color, which) in series {
        let points: Vec<(f64, f64)> = records
            .iter()
            .map(|r| {
                (
                    r.round as f64,
                    if which == 0 { r.train_att } else { r.eval_att },
                )
            })
            .filter(|p| p.1.is_finite())
            .collect();
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))
            .map_err(|e| anyhow!("{e}"))?
            .label(label)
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
