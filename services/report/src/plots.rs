//! PNG plots in the style of the thesis figures: estimated vs reference
//! roll, pitch and yaw (Figs. 6.2/6.3, with the true attitude the thesis
//! could not measure), the motor PWM, the estimation plot of Fig. 4.2, and
//! a latency histogram.

use std::path::Path;

use plotters::prelude::*;

use super::summary::Row;

type PlotResult = Result<(), String>;

/// DejaVu Sans (a subset; licence in services/report/assets/fonts/LICENSE.md).
static SANS_TTF: &[u8] = include_bytes!("../assets/fonts/DejaVuSans-subset.ttf");

/// Registers the bundled font as plotters' "sans-serif" (its `ab_glyph`
/// backend knows no system fonts). Every figure calls it; once is enough.
pub fn register_fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // the bytes are compiled in and parsed by a test: cannot fail at run time
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, SANS_TTF);
    });
}

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// Roll/pitch/yaw (estimate, reference, truth) and PWM against time.
pub fn attitude_figure(rows: &[Row], title: &str, path: &Path) -> PlotResult {
    if rows.is_empty() {
        return Err("no samples to plot".into());
    }
    register_fonts();
    let root = BitMapBackend::new(path, (1400, 1300)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, rest) = root.split_vertically(40);
    top.titled(title, ("sans-serif", 26)).map_err(err)?;
    let panels = rest.split_evenly((4, 1));
    let t0 = rows.first().map_or(0.0, |r| r.t_s);
    let t1 = rows.last().map_or(1.0, |r| r.t_s).max(t0 + 1e-3);
    // Decimate to ~4000 points per series: plenty for a 1400 px wide plot.
    let step = (rows.len() / 4000).max(1);
    let names = ["roll (deg)", "pitch (deg)", "yaw (deg)"];
    for (i, area) in panels.iter().take(3).enumerate() {
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for r in rows.iter().step_by(step) {
            for v in [r.reference_deg[i], r.estimate_deg[i], r.truth_deg[i]] {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
        let pad = ((hi - lo) * 0.1).max(1.0);
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, (lo - pad)..(hi + pad))
            .map_err(err)?;
        chart
            .configure_mesh()
            .y_desc(names[i])
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(err)?;
        for (label, which) in [("reference", 0usize), ("estimated", 1), ("true", 2)] {
            let c = match which {
                0 => RED,
                1 => BLUE,
                _ => RGBColor(90, 90, 90),
            };
            let value = |r: &Row| match which {
                0 => r.reference_deg[i],
                1 => r.estimate_deg[i],
                _ => r.truth_deg[i],
            };
            // The log of a real flight has no true attitude (NaN).
            if !rows.iter().any(|r| value(r).is_finite()) {
                continue;
            }
            chart
                .draw_series(LineSeries::new(
                    rows.iter()
                        .step_by(step)
                        .filter(|r| value(r).is_finite())
                        .map(|r| (r.t_s, value(r))),
                    c.stroke_width(if which == 2 { 1 } else { 2 }),
                ))
                .map_err(err)?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(err)?;
    }
    let area = &panels[3];
    let (lo, hi) = rows
        .iter()
        .flat_map(|r| r.pwm_us.iter().copied())
        .filter(|&p| p > 0)
        .fold((u16::MAX, 0u16), |(a, b), p| (a.min(p), b.max(p)));
    let (lo, hi) = if lo > hi {
        (900.0, 2100.0)
    } else {
        (lo as f64 - 20.0, hi as f64 + 20.0)
    };
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(t0..t1, lo..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .y_desc("motor PWM (µs)")
        .x_desc("time (s)")
        .draw()
        .map_err(err)?;
    for (m, c) in [RED, BLUE, GREEN, MAGENTA].into_iter().enumerate() {
        chart
            .draw_series(LineSeries::new(
                rows.iter()
                    .step_by(step)
                    .map(|r| (r.t_s, r.pwm_us[m] as f64)),
                c.stroke_width(1),
            ))
            .map_err(err)?
            .label(format!("motor {}", m + 1))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Fig. 4.2: estimated (and, from a simulator, true) roll, pitch and yaw,
/// and the angle between estimate and truth, against time.
pub fn estimation_figure(rows: &[Row], title: &str, path: &Path) -> PlotResult {
    if rows.is_empty() {
        return Err("no samples to plot".into());
    }
    let pts = |f: &dyn Fn(&Row) -> f64| decimated(rows, |r| r.t_s, f);
    let mut panels = Vec::with_capacity(4);
    for (i, name) in AXES.iter().enumerate() {
        panels.push(Panel {
            y_desc: name,
            series: vec![
                ("estimated", BLUE, pts(&|r| r.estimate_deg[i])),
                ("true", GREY, pts(&|r| r.truth_deg[i])),
            ],
        });
    }
    panels.push(Panel {
        y_desc: "|estimate − true| (deg)",
        series: vec![("error", RED, pts(&|r| r.estimator_angle_deg))],
    });
    let t = (rows[0].t_s, rows[rows.len() - 1].t_s);
    stacked_figure(&panels, t, title, path)
}

/// One recorded attitude of a replay (`quadctl replay`), in degrees.
#[derive(Debug, Clone, Copy)]
pub struct ReplayPoint {
    pub t_s: f64,
    pub recorded_deg: [f64; 3],
    pub replayed_deg: [f64; 3],
    /// NaN without a simulator.
    pub truth_deg: [f64; 3],
    /// Angle between the recorded and the replayed estimate.
    pub difference_deg: f64,
    /// Angle of each estimate to the truth (NaN without a simulator).
    pub recorded_error_deg: f64,
    pub replayed_error_deg: f64,
}

/// The recorded against the replayed estimate (and the truth), roll,
/// pitch, yaw, and the angles between the estimates and to the truth.
pub fn replay_figure(points: &[ReplayPoint], title: &str, path: &Path) -> PlotResult {
    if points.is_empty() {
        return Err("no samples to plot".into());
    }
    let pts = |f: &dyn Fn(&ReplayPoint) -> f64| decimated(points, |p| p.t_s, f);
    let mut panels = Vec::with_capacity(4);
    for (i, name) in AXES.iter().enumerate() {
        panels.push(Panel {
            y_desc: name,
            series: vec![
                ("recorded", BLUE, pts(&|p| p.recorded_deg[i])),
                ("replayed", RED, pts(&|p| p.replayed_deg[i])),
                ("true", GREY, pts(&|p| p.truth_deg[i])),
            ],
        });
    }
    panels.push(Panel {
        y_desc: "angle (deg)",
        series: vec![
            ("recorded − true", BLUE, pts(&|p| p.recorded_error_deg)),
            ("replayed − true", RED, pts(&|p| p.replayed_error_deg)),
            ("replayed − recorded", BLACK, pts(&|p| p.difference_deg)),
        ],
    });
    let t = (points[0].t_s, points[points.len() - 1].t_s);
    stacked_figure(&panels, t, title, path)
}

const AXES: [&str; 3] = ["roll (deg)", "pitch (deg)", "yaw (deg)"];
const GREY: RGBColor = RGBColor(90, 90, 90);

/// (t, value) of every n-th item, about 4000 points at most; non-finite
/// values are left out.
fn decimated<T>(items: &[T], t: fn(&T) -> f64, v: &dyn Fn(&T) -> f64) -> Vec<(f64, f64)> {
    let step = (items.len() / 4000).max(1);
    items
        .iter()
        .step_by(step)
        .map(|x| (t(x), v(x)))
        .filter(|p| p.1.is_finite())
        .collect()
}

/// A labelled line of (t, value) points.
type Series<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

/// One panel of a [`stacked_figure`].
struct Panel<'a> {
    y_desc: &'a str,
    series: Vec<Series<'a>>,
}

/// Panels one above the other over the time span `t`, s.
fn stacked_figure(panels: &[Panel], t: (f64, f64), title: &str, path: &Path) -> PlotResult {
    register_fonts();
    let root = BitMapBackend::new(path, (1400, 1300)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, rest) = root.split_vertically(40);
    top.titled(title, ("sans-serif", 26)).map_err(err)?;
    let areas = rest.split_evenly((panels.len(), 1));
    let (t0, t1) = (t.0, t.1.max(t.0 + 1e-3));
    for (k, (area, panel)) in areas.iter().zip(panels).enumerate() {
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for (_, v) in panel.series.iter().flat_map(|s| s.2.iter()) {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        if lo > hi {
            (lo, hi) = (0.0, 1.0);
        }
        let pad = ((hi - lo) * 0.1).max(0.5);
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, (lo - pad)..(hi + pad))
            .map_err(err)?;
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(panel.y_desc);
        if k + 1 == panels.len() {
            mesh.x_desc("time (s)");
        }
        mesh.draw().map_err(err)?;
        for (label, c, points) in &panel.series {
            if points.is_empty() {
                continue;
            }
            let c = *c;
            chart
                .draw_series(LineSeries::new(points.iter().copied(), c.stroke_width(2)))
                .map_err(err)?
                .label(*label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Histogram of end-to-end latencies (µs), log-spaced bins.
pub fn latency_figure(latencies_us: &[f64], title: &str, path: &Path) -> PlotResult {
    let finite: Vec<f64> = latencies_us
        .iter()
        .copied()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    if finite.is_empty() {
        return Err("no latencies to plot".into());
    }
    let lo = finite
        .iter()
        .copied()
        .fold(f64::MAX, f64::min)
        .max(0.1)
        .log10()
        .floor();
    let hi = finite
        .iter()
        .copied()
        .fold(f64::MIN, f64::max)
        .log10()
        .ceil()
        .max(lo + 1.0);
    let bins = 60usize;
    let mut counts = vec![0u64; bins];
    for v in &finite {
        let b = (((v.log10() - lo) / (hi - lo)) * bins as f64) as usize;
        counts[b.min(bins - 1)] += 1;
    }
    let max = *counts.iter().max().unwrap_or(&1) as f64;
    register_fonts();
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (10f64.powf(lo)..10f64.powf(hi)).log_scale(),
            (0.5..max * 2.0).log_scale(),
        )
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("latency (µs)")
        .y_desc("samples")
        .draw()
        .map_err(err)?;
    chart
        .draw_series(
            counts
                .iter()
                .enumerate()
                .filter(|(_, c)| **c > 0)
                .map(|(i, c)| {
                    let x0 = 10f64.powf(lo + (hi - lo) * i as f64 / bins as f64);
                    let x1 = 10f64.powf(lo + (hi - lo) * (i + 1) as f64 / bins as f64);
                    Rectangle::new([(x0, 0.5), (x1, *c as f64)], BLUE.mix(0.6).filled())
                }),
        )
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bundled_font_draws_text() {
        assert!(plotters::style::register_font("test-sans", FontStyle::Normal, SANS_TTF).is_ok());
        register_fonts();
        let (w, h) = (400u32, 60u32);
        let mut buf = vec![255u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            root.draw_text(
                "latency (µs) → −20°",
                &("sans-serif", 26).into_font().color(&BLACK),
                (5, 15),
            )
            .unwrap();
            root.present().unwrap();
        }
        let dark = buf.chunks(3).filter(|p| p[0] < 128).count();
        // measured ~1500 of 24 000 pixels; no text at all would be 0
        assert!(dark > 300, "{dark} dark pixels");
    }
}
