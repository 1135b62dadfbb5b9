//! The report's figures redrawn: Table 9 as a plot, Fig. 40, and Figs. 34–39.
//! SVG or PNG by the file's extension; PNG text uses the DejaVu font compiled in, so
//! no system fonts are needed.

use super::das::DasRow;
use super::integrators::IntegratorRow;
use super::response::ResponseRow;
use crate::dsp::Method;
use crate::plot::{DrawResult, PlotError, render_with};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

const COLOURS: [RGBColor; 5] = [BLACK, RED, BLUE, GREEN, MAGENTA];

fn colour_of(method: &str) -> RGBColor {
    match method {
        "ideal" => COLOURS[0],
        m => Method::ALL
            .iter()
            .position(|x| x.name() == m)
            .map_or(COLOURS[0], |i| COLOURS[i + 1]),
    }
}

fn sci(v: &f64) -> String {
    format!("{v:.0e}")
}

fn log_range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, 0.0_f64);
    for v in values.filter(|v| v.is_finite() && *v > 0.0) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return 1e-6..1.0;
    }
    (lo / 2.0)..(hi * 2.0)
}

/// Table 9 as RSS error against frequency (log error axis), with the report's figures
/// as markers.
pub fn integrators(rows: &[IntegratorRow], path: &Path) -> Result<(), PlotError> {
    if rows.is_empty() {
        return Err(PlotError::Empty);
    }
    let fmax = rows.iter().map(|r| r.freq_hz).fold(0.0, f64::max);
    let yr = log_range(
        rows.iter()
            .flat_map(|r| [Some(r.rss_error), r.report_rss_error])
            .flatten(),
    );
    struct Draw<'a>(&'a [IntegratorRow], f64, std::ops::Range<f64>);
    impl Draw<'_> {
        fn go<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> DrawResult
        where
            DB::ErrorType: 'static,
        {
            root.fill(&WHITE)?;
            let mut chart = ChartBuilder::on(&root)
                .caption(
                    "Table 9: RSS error of integrating a unit sinusoid",
                    ("sans-serif", 22),
                )
                .margin(15)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..self.1 * 1.02, self.2.clone().log_scale())?;
            chart
                .configure_mesh()
                .x_desc("frequency (Hz)")
                .y_desc("RSS error")
                .y_label_formatter(&sci)
                .draw()?;
            for m in Method::ALL {
                let c = colour_of(m.name());
                let pts: Vec<(f64, f64)> = self
                    .0
                    .iter()
                    .filter(|r| r.method == m.name())
                    .map(|r| (r.freq_hz, r.rss_error))
                    .collect();
                chart
                    .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))?
                    .label(m.name())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
                let rep: Vec<(f64, f64)> = self
                    .0
                    .iter()
                    .filter(|r| r.method == m.name() && m != Method::Simpson13)
                    .filter_map(|r| r.report_rss_error.map(|e| (r.freq_hz, e)))
                    .collect();
                chart.draw_series(rep.into_iter().map(|p| Cross::new(p, 5, c.stroke_width(2))))?;
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
            root.present()?;
            Ok(())
        }
    }
    let d = Draw(rows, fmax, yr);
    render_with(path, (900, 600), |r| d.go(r), |r| d.go(r))
}

/// Fig. 40: magnitude (log) and phase of each integrator and of 1/(jω).
pub fn response(rows: &[ResponseRow], path: &Path) -> Result<(), PlotError> {
    if rows.is_empty() {
        return Err(PlotError::Empty);
    }
    let fmax = rows.iter().map(|r| r.freq_hz).fold(0.0, f64::max);
    // Scale to the ideal integrator's decade span; zeros and poles run off the edge.
    let ideal = log_range(
        rows.iter()
            .filter(|r| r.method == "ideal")
            .map(|r| r.magnitude),
    );
    let yr = (ideal.start / 5.0)..(ideal.end * 5.0);
    struct Draw<'a>(&'a [ResponseRow], f64, std::ops::Range<f64>);
    impl Draw<'_> {
        fn names(&self) -> Vec<&'static str> {
            let mut v: Vec<&'static str> = Vec::new();
            for r in self.0 {
                if !v.contains(&r.method) {
                    v.push(r.method);
                }
            }
            v
        }
        fn go<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> DrawResult
        where
            DB::ErrorType: 'static,
        {
            root.fill(&WHITE)?;
            let (top, bottom) = root.split_vertically(360);
            let mut mag = ChartBuilder::on(&top)
                .caption(
                    "Fig. 40: integrator frequency responses",
                    ("sans-serif", 22),
                )
                .margin(15)
                .x_label_area_size(35)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..self.1 * 1.02, self.2.clone().log_scale())?;
            mag.configure_mesh()
                .x_desc("frequency (Hz)")
                .y_desc("|H| (s)")
                .y_label_formatter(&sci)
                .draw()?;
            for n in self.names() {
                let c = colour_of(n);
                let pts: Vec<(f64, f64)> = self
                    .0
                    .iter()
                    .filter(|r| r.method == n && r.magnitude.is_finite() && r.magnitude > 0.0)
                    .map(|r| (r.freq_hz, r.magnitude.clamp(self.2.start, self.2.end)))
                    .collect();
                mag.draw_series(LineSeries::new(pts, c.stroke_width(2)))?
                    .label(n)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
            }
            mag.configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
            let mut ph = ChartBuilder::on(&bottom)
                .margin(15)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..self.1 * 1.02, -200.0..200.0)?;
            ph.configure_mesh()
                .x_desc("frequency (Hz)")
                .y_desc("phase (deg)")
                .draw()?;
            for n in self.names() {
                let pts: Vec<(f64, f64)> = self
                    .0
                    .iter()
                    .filter(|r| r.method == n && r.phase_deg.is_finite())
                    .map(|r| (r.freq_hz, r.phase_deg))
                    .collect();
                ph.draw_series(LineSeries::new(pts, colour_of(n).stroke_width(2)))?;
            }
            root.present()?;
            Ok(())
        }
    }
    let d = Draw(rows, fmax, yr);
    render_with(path, (900, 720), |r| d.go(r), |r| d.go(r))
}

/// Figs. 34–39: |final error| and maximum |error| against the swept parameter.
pub fn das(rows: &[DasRow], path: &Path) -> Result<(), PlotError> {
    let Some(first) = rows.first() else {
        return Err(PlotError::Empty);
    };
    let (xname, xlog): (&str, bool) = match first.sweep {
        "bandwidth" => ("filter bandwidth (Hz)", true),
        "rate" => ("sampling rate (Hz), fc = fs/4", true),
        _ => ("resolution (bits)", false),
    };
    let xs: Vec<f64> = rows
        .iter()
        .map(|r| match first.sweep {
            "bandwidth" => r.fc_hz,
            "rate" => r.fs_hz,
            _ => r.bits as f64,
        })
        .collect();
    // Errors of exactly zero cannot go on a log axis: draw them at the floor.
    let floor = 1e-9;
    let fin: Vec<(f64, f64)> = xs
        .iter()
        .zip(rows)
        .map(|(&x, r)| (x, r.final_error_in.abs().max(floor)))
        .collect();
    let max: Vec<(f64, f64)> = xs
        .iter()
        .zip(rows)
        .map(|(&x, r)| (x, r.max_error_in.max(floor)))
        .collect();
    let xr =
        xs.iter().cloned().fold(f64::INFINITY, f64::min)..xs.iter().cloned().fold(0.0, f64::max);
    let yr = log_range(fin.iter().chain(&max).map(|p| p.1));
    struct Draw<'a> {
        title: String,
        xname: &'a str,
        xlog: bool,
        xr: std::ops::Range<f64>,
        yr: std::ops::Range<f64>,
        series: [(&'a str, &'a [(f64, f64)], RGBColor); 2],
    }
    impl Draw<'_> {
        fn go<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> DrawResult
        where
            DB::ErrorType: 'static,
        {
            root.fill(&WHITE)?;
            let halves = root.split_evenly((2, 1));
            for (area, (name, pts, c)) in halves.iter().zip(self.series.iter()) {
                let mut b = ChartBuilder::on(area);
                b.caption(format!("{} — {}", self.title, name), ("sans-serif", 20))
                    .margin(12)
                    .x_label_area_size(35)
                    .y_label_area_size(70);
                let pad = |r: &std::ops::Range<f64>| {
                    if self.xlog {
                        (r.start / 1.2)..(r.end * 1.2)
                    } else {
                        (r.start - 1.0)..(r.end + 1.0)
                    }
                };
                let xr = pad(&self.xr);
                if self.xlog {
                    let mut ch =
                        b.build_cartesian_2d(xr.log_scale(), self.yr.clone().log_scale())?;
                    ch.configure_mesh()
                        .x_desc(self.xname)
                        .y_desc("inches")
                        .y_label_formatter(&sci)
                        .draw()?;
                    ch.draw_series(LineSeries::new(pts.to_vec(), c.stroke_width(2)))?;
                    ch.draw_series(pts.iter().map(|p| Circle::new(*p, 3, c.filled())))?;
                } else {
                    let mut ch = b.build_cartesian_2d(xr, self.yr.clone().log_scale())?;
                    ch.configure_mesh()
                        .x_desc(self.xname)
                        .y_desc("inches")
                        .y_label_formatter(&sci)
                        .draw()?;
                    ch.draw_series(LineSeries::new(pts.to_vec(), c.stroke_width(2)))?;
                    ch.draw_series(pts.iter().map(|p| Circle::new(*p, 3, c.filled())))?;
                }
            }
            root.present()?;
            Ok(())
        }
    }
    let d = Draw {
        title: format!("§5.1 {} sweep", first.sweep),
        xname,
        xlog,
        xr,
        yr,
        series: [
            ("|final position error|", &fin, BLUE),
            ("maximum |position error|", &max, RED),
        ],
    };
    render_with(path, (900, 800), |r| d.go(r), |r| d.go(r))
}
