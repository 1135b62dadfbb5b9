//! A set's error histogram and one run's trace, SVG or PNG by the file's extension,
//! drawn as the studies' figures are ([`crate::study::plot`]: DejaVu compiled in).

use super::record::{RunRecord, SetRecord, Summary, TracePoint, scheme_title};
use super::report::fmt_g;
use crate::plot::{DrawResult, PlotError, render_with};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::ops::Range;
use std::path::Path;

/// Histogram bins for `xs` (finite, at least one): Freedman–Diaconis, width
/// `h = 2·IQR·n^(−1/3)` with the quartiles interpolated linearly between order
/// statistics (NumPy's default), `k = ⌈(max − min)/h⌉`; when the IQR is 0 (fewer than
/// four distinct-enough values) `k = ⌈√n⌉`; `k` is kept within 1..=60. All values
/// equal: one bin of width max(|x|/10, 0.001) centred on them. Returns the bin edges'
/// range and `k`.
pub fn bins(xs: &[f64]) -> (Range<f64>, usize) {
    let mut v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return (0.0..1.0, 1);
    }
    let (lo, hi) = (v[0], v[n - 1]);
    if hi == lo {
        let w = (lo.abs() / 10.0).max(1e-3);
        return ((lo - w / 2.0)..(lo + w / 2.0), 1);
    }
    let q = |p: f64| {
        let h = (n - 1) as f64 * p;
        let i = h.floor() as usize;
        let f = h - i as f64;
        if i + 1 < n {
            v[i] + f * (v[i + 1] - v[i])
        } else {
            v[i]
        }
    };
    let iqr = q(0.75) - q(0.25);
    let k = if iqr > 0.0 {
        let h = 2.0 * iqr / (n as f64).cbrt();
        ((hi - lo) / h).ceil()
    } else {
        (n as f64).sqrt().ceil()
    };
    (lo..hi, (k as usize).clamp(1, 60))
}

/// Counts of `xs` in `k` equal bins over `range` (the last bin closed).
fn counts(xs: &[f64], range: &Range<f64>, k: usize) -> Vec<u32> {
    let mut c = vec![0u32; k];
    let w = (range.end - range.start) / k as f64;
    for &x in xs.iter().filter(|x| x.is_finite()) {
        let i = (((x - range.start) / w).floor().max(0.0) as usize).min(k - 1);
        c[i] += 1;
    }
    c
}

/// A set's errors (`err_in`) as a histogram, binned by [`bins`]' rule, with the mean
/// and mean ± σ ([`Summary::of`]) drawn as vertical lines.
pub fn error_histogram(set: &SetRecord, runs: &[RunRecord], path: &Path) -> Result<(), PlotError> {
    let errs: Vec<f64> = runs
        .iter()
        .map(|r| r.err_in)
        .filter(|e| e.is_finite())
        .collect();
    if errs.is_empty() {
        return Err(PlotError::Empty);
    }
    let s = Summary::of(set.scheme, set.mode, set.conditions.rate_hz, runs);
    let (range, k) = bins(&errs);
    let c = counts(&errs, &range, k);
    let w = (range.end - range.start) / k as f64;
    let bars: Vec<(f64, f64, u32)> = c
        .iter()
        .enumerate()
        .map(|(i, &n)| {
            let a = range.start + w * i as f64;
            (a, a + w, n)
        })
        .collect();
    let x_lo = range.start.min(s.mean_in - s.std_in);
    let x_hi = range.end.max(s.mean_in + s.std_in);
    let pad = (x_hi - x_lo) * 0.05;
    let ymax = f64::from(c.iter().copied().max().unwrap_or(1)) * 1.2 + 0.5;
    struct Draw {
        title: String,
        bars: Vec<(f64, f64, u32)>,
        k: usize,
        xr: Range<f64>,
        ymax: f64,
        mean: f64,
        std: f64,
    }
    impl Draw {
        fn go<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> DrawResult
        where
            DB::ErrorType: 'static,
        {
            root.fill(&WHITE)?;
            let mut chart = ChartBuilder::on(&root)
                .caption(&self.title, ("sans-serif", 20))
                .margin(15)
                .x_label_area_size(40)
                .y_label_area_size(50)
                .build_cartesian_2d(self.xr.clone(), 0.0..self.ymax)?;
            chart
                .configure_mesh()
                .axis_desc_style(("sans-serif", 15))
                .x_desc("error, calc − actual (inches)")
                .y_desc("runs")
                .x_label_formatter(&|v| fmt_g(*v, 0, 3))
                .y_label_formatter(&|v| format!("{v:.0}"))
                .draw()?;
            let fill = RGBColor(90, 120, 200);
            chart
                .draw_series(self.bars.iter().map(|&(a, b, n)| {
                    Rectangle::new([(a, 0.0), (b, f64::from(n))], fill.mix(0.7).filled())
                }))?
                .label(format!("runs per bin ({} bins, Freedman–Diaconis)", self.k))
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], fill.filled()));
            chart.draw_series(self.bars.iter().map(|&(a, b, n)| {
                Rectangle::new([(a, 0.0), (b, f64::from(n))], BLACK.stroke_width(1))
            }))?;
            let top = self.ymax;
            chart
                .draw_series(LineSeries::new(
                    [(self.mean, 0.0), (self.mean, top)],
                    RED.stroke_width(2),
                ))?
                .label(format!("mean = {} in", fmt_g(self.mean, 0, 4)))
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
            for (i, x) in [self.mean - self.std, self.mean + self.std]
                .into_iter()
                .enumerate()
            {
                let series = chart.draw_series(DashedLineSeries::new(
                    [(x, 0.0), (x, top)],
                    6,
                    4,
                    SIGMA.stroke_width(2),
                ))?;
                if i == 0 {
                    series
                        .label(format!("mean ± σ, σ = {} in", fmt_g(self.std, 0, 4)))
                        .legend(|(x, y)| {
                            PathElement::new(vec![(x, y), (x + 20, y)], SIGMA.stroke_width(2))
                        });
                }
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font(("sans-serif", 15))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()?;
            root.present()?;
            Ok(())
        }
    }
    let d = Draw {
        title: format!(
            "Set {}: {} ({}), {} runs at {} Hz, max {} in",
            set.id,
            scheme_title(set.scheme),
            set.mode.name(),
            s.runs,
            fmt_g(set.conditions.rate_hz, 0, 6),
            fmt_g(s.max_err_in, 0, 4)
        ),
        bars,
        k,
        xr: (x_lo - pad)..(x_hi + pad),
        ymax,
        mean: s.mean_in,
        std: s.std_in,
    };
    render_with(path, (900, 600), |r| d.go(r), |r| d.go(r))
}

/// Mean ± σ lines: a green dark enough to read on white.
const SIGMA: RGBColor = RGBColor(0, 140, 0);

fn span(values: impl Iterator<Item = f64>) -> Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return -1.0..1.0;
    }
    let pad = if hi > lo {
        (hi - lo) * 0.05
    } else {
        lo.abs().max(1e-3) * 0.1
    };
    (lo - pad)..(hi + pad)
}

/// One run: the inertial position and the encoder against time (top), and
/// inertial − encoder (bottom). Samples where the encoder is NaN (not read) are left
/// out of the encoder's line and of the difference; the lines join the samples that
/// are known.
pub fn trace(points: &[TracePoint], title: &str, path: &Path) -> Result<(), PlotError> {
    let pos: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.t_s.is_finite() && p.position_in.is_finite())
        .map(|p| (p.t_s, p.position_in))
        .collect();
    let enc: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.t_s.is_finite() && p.encoder_in.is_finite())
        .map(|p| (p.t_s, p.encoder_in))
        .collect();
    let diff: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.t_s.is_finite() && p.position_in.is_finite() && p.encoder_in.is_finite())
        .map(|p| (p.t_s, p.position_in - p.encoder_in))
        .collect();
    if pos.is_empty() && enc.is_empty() {
        return Err(PlotError::Empty);
    }
    struct Draw {
        title: String,
        pos: Vec<(f64, f64)>,
        enc: Vec<(f64, f64)>,
        diff: Vec<(f64, f64)>,
        tr: Range<f64>,
        yr: Range<f64>,
        dr: Range<f64>,
    }
    impl Draw {
        fn go<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> DrawResult
        where
            DB::ErrorType: 'static,
        {
            root.fill(&WHITE)?;
            let (top, bottom) = root.split_vertically(420);
            let mut a = ChartBuilder::on(&top)
                .caption(&self.title, ("sans-serif", 20))
                .margin(15)
                .x_label_area_size(35)
                .y_label_area_size(70)
                .build_cartesian_2d(self.tr.clone(), self.yr.clone())?;
            a.configure_mesh()
                .axis_desc_style(("sans-serif", 15))
                .x_desc("time (s)")
                .y_desc("position (inches)")
                .y_label_formatter(&|v| fmt_g(*v, 0, 4))
                .draw()?;
            a.draw_series(LineSeries::new(self.pos.clone(), BLUE.stroke_width(2)))?
                .label("inertial")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
            a.draw_series(LineSeries::new(self.enc.clone(), BLACK.stroke_width(1)))?
                .label("encoder")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
            a.configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .label_font(("sans-serif", 15))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()?;
            let mut b = ChartBuilder::on(&bottom)
                .margin(15)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(self.tr.clone(), self.dr.clone())?;
            b.configure_mesh()
                .axis_desc_style(("sans-serif", 15))
                .x_desc("time (s)")
                .y_desc("inertial − encoder (inches)")
                .y_label_formatter(&|v| fmt_g(*v, 0, 3))
                .draw()?;
            b.draw_series(LineSeries::new(self.diff.clone(), RED.stroke_width(2)))?
                .label("inertial − encoder")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
            b.configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .label_font(("sans-serif", 15))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()?;
            root.present()?;
            Ok(())
        }
    }
    let tr = span(pos.iter().chain(&enc).map(|p| p.0));
    let yr = span(pos.iter().chain(&enc).map(|p| p.1));
    let dr = span(diff.iter().map(|p| p.1));
    let d = Draw {
        title: title.to_string(),
        pos,
        enc,
        diff,
        tr,
        yr,
        dr,
    };
    render_with(path, (900, 720), |r| d.go(r), |r| d.go(r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::record::{Conditions, Mode, SetStatus, Source};

    #[test]
    fn bins_follow_freedman_diaconis() {
        // 1..=8: quartiles at positions 1.75 and 5.25 → 2.75 and 6.25, IQR 3.5;
        // h = 2·3.5·8^(−1/3) = 3.5; (8 − 1)/3.5 = 2 bins.
        assert_eq!(
            bins(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]),
            (1.0..8.0, 2)
        );
        // 1, 1, 1, 1, 5: both quartiles (positions 1 and 3) are 1, IQR 0: ⌈√5⌉ = 3.
        assert_eq!(bins(&[1.0, 1.0, 1.0, 1.0, 5.0]), (1.0..5.0, 3));
        // All equal: one bin of width |x|/10 around it.
        let (r, k) = bins(&[2.0, 2.0]);
        assert_eq!(k, 1);
        assert!((r.start - 1.9).abs() < 1e-12 && (r.end - 2.1).abs() < 1e-12);
        // Width 3.5: 4.4 is in the first bin, 4.6 in the second; the last bin is
        // closed, so 8 (the top edge) counts in it.
        assert_eq!(counts(&[1.0, 4.4, 4.6, 8.0], &(1.0..8.0), 2), [2, 2]);
    }

    fn set() -> SetRecord {
        SetRecord {
            id: 3,
            scheme: 2,
            mode: Mode::Correct,
            runs_asked: 50,
            conditions: Conditions {
                rate_hz: 300.03,
                filter_hz: 40.0,
                range_g: 1.0,
                method: "trapezoidal".into(),
                das_profile: "ad1170".into(),
                seed: Some(1),
                source: Source::Virtual,
            },
            software_version: "0.1.0".into(),
            started_unix_s: 0.0,
            ended_unix_s: Some(1.0),
            status: SetStatus::Completed,
            runs_done: 50,
            error: None,
            estimator: None,
        }
    }

    fn runs() -> Vec<RunRecord> {
        (1..=50u32)
            .map(|i| {
                // A spread of errors around −0.27 in (Appendix E's ZUPT ONLY set).
                let e = -0.27 + 0.05 * ((f64::from(i) * 2.399).sin());
                RunRecord {
                    run: i,
                    calc_in: 10.7375 + e,
                    actual_in: 10.7375,
                    err_in: e,
                    velocity_error_in_s: 0.0,
                    position_error_in: 0.0,
                    elapsed_s: 3.0,
                    b0_g: 0.0,
                    b1_g_per_s: 0.0,
                    scale_factor: 1.0,
                    sigma_in: f64::NAN,
                    smoothed_calc_in: f64::NAN,
                    smoothed_err_in: f64::NAN,
                    smoothed_sigma_in: f64::NAN,
                    zv: Default::default(),
                    lost_samples: 0,
                    bridged_samples: 0,
                }
            })
            .collect()
    }

    fn points() -> Vec<TracePoint> {
        (0..=900)
            .map(|j| {
                let t = f64::from(j) / 300.0;
                // A 3 s move of 10 in (smooth), the inertial estimate drifting 0.02 t².
                let truth = 10.0
                    * (t / 3.0
                        - (2.0 * std::f64::consts::PI * t / 3.0).sin()
                            / (2.0 * std::f64::consts::PI));
                TracePoint {
                    t_s: t,
                    position_in: truth + 0.02 * t * t,
                    encoder_in: if j % 3 == 0 { truth } else { f64::NAN },
                }
            })
            .collect()
    }

    /// Elements open and close in order; attributes' quotes are balanced.
    fn assert_well_formed(svg: &str) {
        let mut stack: Vec<String> = Vec::new();
        let mut rest = svg;
        while let Some(i) = rest.find('<') {
            rest = &rest[i + 1..];
            // The tag runs to the first '>' outside quotes.
            let (mut end, mut quote) = (None, None);
            for (j, ch) in rest.char_indices() {
                match (quote, ch) {
                    (None, '"' | '\'') => quote = Some(ch),
                    (Some(q), c) if c == q => quote = None,
                    (None, '>') => {
                        end = Some(j);
                        break;
                    }
                    _ => {}
                }
            }
            let end = end.expect("an unclosed tag");
            let tag = &rest[..end];
            rest = &rest[end + 1..];
            if tag.starts_with('?') || tag.starts_with('!') {
                continue;
            }
            let name = |t: &str| {
                t.split(|c: char| c.is_whitespace() || c == '/')
                    .next()
                    .unwrap()
                    .to_string()
            };
            if let Some(closing) = tag.strip_prefix('/') {
                assert_eq!(
                    stack.pop().as_deref(),
                    Some(closing.trim()),
                    "mismatched </{closing}>"
                );
            } else if !tag.ends_with('/') {
                stack.push(name(tag));
            }
        }
        assert!(stack.is_empty(), "unclosed: {stack:?}");
    }

    /// The text of every `<text>` element, trimmed.
    fn svg_texts(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| {
                let body = &t[t.find('>')? + 1..];
                Some(body[..body.find("</text>")?].trim().to_string())
            })
            .collect()
    }

    fn png_size(path: &Path) -> (u32, u32) {
        let b = std::fs::read(path).unwrap();
        assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
        assert_eq!(&b[12..16], b"IHDR");
        let be = |o: usize| u32::from_be_bytes(b[o..o + 4].try_into().unwrap());
        // The image crate decodes it in full.
        let img = image::load_from_memory_with_format(&b, image::ImageFormat::Png)
            .expect("a PNG that decodes");
        assert_eq!((img.width(), img.height()), (be(16), be(20)));
        (be(16), be(20))
    }

    #[test]
    fn the_histogram_draws_as_svg_and_png() {
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("h.svg");
        error_histogram(&set(), &runs(), &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert_well_formed(&text);
        let s = Summary::of(2, Mode::Correct, 300.03, &runs());
        let texts = svg_texts(&text);
        let (_, k) = bins(&runs().iter().map(|r| r.err_in).collect::<Vec<_>>());
        for want in [
            format!(
                "Set 3: ZUPT ONLY (correct), 50 runs at 300.03 Hz, max {} in",
                fmt_g(s.max_err_in, 0, 4)
            ),
            format!("runs per bin ({k} bins, Freedman–Diaconis)"),
            format!("mean = {} in", fmt_g(s.mean_in, 0, 4)),
            format!("mean ± σ, σ = {} in", fmt_g(s.std_in, 0, 4)),
            "error, calc − actual (inches)".into(),
            "runs".into(),
        ] {
            assert!(texts.contains(&want), "{want:?} not in {texts:?}");
        }
        // One filled bar per bin plus its outline.
        assert!(text.matches("<rect").count() >= 2 * k, "{k} bins");
        let png = dir.path().join("h.png");
        error_histogram(&set(), &runs(), &png).unwrap();
        assert_eq!(png_size(&png), (900, 600));
    }

    #[test]
    fn the_trace_draws_both_panels() {
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("t.svg");
        trace(&points(), "Set 3 run 7", &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert_well_formed(&text);
        let texts = svg_texts(&text);
        for want in [
            "Set 3 run 7",
            "inertial",
            "encoder",
            "inertial − encoder",
            "position (inches)",
            "inertial − encoder (inches)",
            "time (s)",
        ] {
            assert!(texts.iter().any(|t| t == want), "{want:?} not in {texts:?}");
        }
        // Three lines: position, encoder and difference, each a polyline.
        assert!(text.matches("<polyline").count() >= 3);
        let png = dir.path().join("t.png");
        trace(&points(), "Set 3 run 7", &png).unwrap();
        assert_eq!(png_size(&png), (900, 720));
    }

    #[test]
    fn nothing_to_draw_and_bad_extensions_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.svg");
        assert!(matches!(
            error_histogram(&set(), &[], &p),
            Err(PlotError::Empty)
        ));
        assert!(matches!(trace(&[], "t", &p), Err(PlotError::Empty)));
        let e = trace(&points(), "t", &dir.path().join("x.gif")).unwrap_err();
        assert!(e.to_string().contains("x.gif"), "{e}");
        assert!(!p.exists());
    }
}
