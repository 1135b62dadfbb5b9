//! The Allan deviation on log-log axes: the measured points with their ±1σ bars,
//! the fitted model, and its white, Gauss–Markov and random-walk terms.

use super::Characterisation;
use super::fit::{gauss_markov_basis, model_avar};
use crate::plot::{DrawResult, PlotError, render_with};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

pub fn allan(c: &Characterisation, path: &Path) -> Result<(), PlotError> {
    let pts: Vec<(f64, f64, f64)> = c
        .points
        .iter()
        .filter(|p| p.adev > 0.0)
        .map(|p| (p.tau_s, p.adev * 1e6, p.err_rel))
        .collect();
    if pts.is_empty() {
        return Err(PlotError::Empty);
    }
    let (t0, t1) = (pts[0].0, pts[pts.len() - 1].0);
    let ymin = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let ymax = pts.iter().map(|p| p.1).fold(0.0, f64::max);
    let xr = (t0 / 1.5)..(t1 * 1.5);
    let yr = (ymin / 3.0)..(ymax * 3.0);
    let taus: Vec<f64> = (0..=200)
        .map(|i| t0 * (t1 / t0).powf(i as f64 / 200.0))
        .collect();
    struct D<'a> {
        c: &'a Characterisation,
        pts: Vec<(f64, f64, f64)>,
        taus: Vec<f64>,
        xr: std::ops::Range<f64>,
        yr: std::ops::Range<f64>,
    }
    impl D<'_> {
        fn go<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> DrawResult
        where
            DB::ErrorType: 'static,
        {
            root.fill(&WHITE)?;
            let mut ch = ChartBuilder::on(&root)
                .caption(
                    format!(
                        "Allan deviation ({}, {:.0} s)",
                        self.c.das, self.c.duration_s
                    ),
                    ("sans-serif", 22),
                )
                .margin(15)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d(self.xr.clone().log_scale(), self.yr.clone().log_scale())?;
            ch.configure_mesh()
                .x_desc("cluster time τ (s)")
                .y_desc("Allan deviation (µG)")
                .x_label_formatter(&|v| format!("{v:.0e}"))
                .y_label_formatter(&|v| format!("{v:.0e}"))
                .draw()?;
            ch.draw_series(self.pts.iter().map(|&(t, a, e)| {
                PathElement::new(
                    vec![(t, a * (1.0 - e).max(0.05)), (t, a * (1.0 + e))],
                    BLACK,
                )
            }))?;
            ch.draw_series(
                self.pts
                    .iter()
                    .map(|&(t, a, _)| Circle::new((t, a), 2, BLACK.filled())),
            )?
            .label("measured (±1σ)")
            .legend(|(x, y)| Circle::new((x + 10, y), 3, BLACK.filled()));
            if let Some(f) = &self.c.fit {
                let line = |g: &dyn Fn(f64) -> f64| -> Vec<(f64, f64)> {
                    self.taus
                        .iter()
                        .map(|&t| (t, g(t).sqrt() * 1e6))
                        .filter(|p| p.1 > self.yr.start && p.1.is_finite())
                        .collect()
                };
                let terms: [(&str, RGBColor, Vec<(f64, f64)>); 4] = [
                    ("fit", RED, line(&|t| model_avar(f, t))),
                    ("white N/√τ", BLUE, line(&|t| f.white * f.white / t)),
                    (
                        "Gauss–Markov bias",
                        GREEN,
                        line(&|t| {
                            if f.gm_sigma > 0.0 {
                                f.gm_sigma * f.gm_sigma * gauss_markov_basis(t / f.gm_correlation_s)
                            } else {
                                0.0
                            }
                        }),
                    ),
                    (
                        "random walk K√(τ/3)",
                        MAGENTA,
                        line(&|t| f.random_walk * f.random_walk * t / 3.0),
                    ),
                ];
                for (name, colour, pts) in terms {
                    if pts.is_empty() {
                        continue;
                    }
                    let w = if name == "fit" { 2 } else { 1 };
                    ch.draw_series(LineSeries::new(pts, colour.stroke_width(w)))?
                        .label(name)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
                }
            }
            ch.configure_series_labels()
                .border_style(BLACK)
                .background_style(WHITE.mix(0.8))
                .draw()?;
            root.present()?;
            Ok(())
        }
    }
    let d = D {
        c,
        pts,
        taus,
        xr,
        yr,
    };
    render_with(path, (900, 700), |r| d.go(r), |r| d.go(r))
}
