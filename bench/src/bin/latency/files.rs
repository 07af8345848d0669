//! The report's companion files: one HdrHistogram `.hgrm` percentile file
//! per configuration and the PNG of the latency distributions.

use std::path::Path;

use bench::floor::Floor;
use hdrhistogram::Histogram;

use crate::run::RunResult;

/// HdrHistogram's classic `.hgrm` percentile distribution, in µs.
pub fn write_hgrm(h: &Histogram<u64>, path: &Path) {
    use std::fmt::Write;
    let mut s = String::from("       Value     Percentile TotalCount 1/(1-Percentile)\n\n");
    for v in h.iter_quantiles(5) {
        let p = v.quantile_iterated_to();
        let inv = if p < 1.0 {
            1.0 / (1.0 - p)
        } else {
            f64::INFINITY
        };
        let _ = writeln!(
            s,
            "{:12.3} {:2.12} {:10} {:14.2}",
            v.value_iterated_to() as f64 / 1e3,
            p,
            v.count_since_last_iteration(),
            inv
        );
    }
    let _ = writeln!(
        s,
        "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]\n#[Max     = {:12.3}, Total count    = {:12}]\n#[Buckets = {:12}, SubBuckets     = {:12}]",
        h.mean() / 1e3,
        h.stdev() / 1e3,
        h.max() as f64 / 1e3,
        h.len(),
        h.buckets(),
        h.distinct_values()
    );
    let _ = std::fs::write(path, s);
}

pub fn plot(results: &[RunResult], floor: &Floor, path: &Path) -> Result<(), String> {
    use plotters::prelude::*;
    flight_report::plots::register_fonts();
    let root = BitMapBackend::new(path, (1200, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let max_us = results
        .iter()
        .map(|r| r.e2e.max() as f64 / 1e3)
        .chain(std::iter::once(floor.latency.max() as f64 / 1e3))
        .fold(10.0, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "IMU received → motor command sent: latency by percentile",
            ("sans-serif", 22),
        )
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (1.0f64..1e5).log_scale(),
            (0.5f64..max_us * 2.0).log_scale(),
        )
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("1/(1 − percentile)  (10 = p90, 100 = p99, 1000 = p99.9)")
        .y_desc("latency (µs)")
        .draw()
        .map_err(|e| e.to_string())?;
    let mut series: Vec<(String, &hdrhistogram::Histogram<u64>)> =
        results.iter().map(|r| (r.variant.key(), &r.e2e)).collect();
    series.push(("machine floor (timer wake-up)".into(), &floor.latency));
    for (i, (name, h)) in series.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let pts: Vec<(f64, f64)> = h
            .iter_quantiles(4)
            .filter(|v| v.quantile_iterated_to() < 0.99999)
            .map(|v| {
                (
                    1.0 / (1.0 - v.quantile_iterated_to()),
                    (v.value_iterated_to() as f64 / 1e3).max(0.5),
                )
            })
            .collect();
        chart
            .draw_series(LineSeries::new(pts, color.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label(name.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}
