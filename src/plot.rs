//! The one renderer every figure goes through (the studies', the experiments', the
//! characterisation's): SVG or PNG by the file's extension, with the DejaVu font
//! compiled in so no system fonts are needed. A leaf of the layer order: it imports
//! nothing of the crate.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// A plot that could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("--plot {path}: unsupported extension (use .svg or .png)")]
    Extension { path: String },
    #[error("--plot {path}: {message}")]
    Draw { path: String, message: String },
    #[error("nothing to plot")]
    Empty,
}

pub type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Registers the compiled-in DejaVu Sans as `sans-serif` (once).
pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is compiled in and known-good; a failure only loses PNG text.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Draws with `svg` or `png` by `path`'s extension (`.svg`, `.png`), fonts registered.
pub fn render_with(
    path: &Path,
    size: (u32, u32),
    svg: impl Fn(DrawingArea<SVGBackend, Shift>) -> DrawResult,
    png: impl Fn(DrawingArea<BitMapBackend, Shift>) -> DrawResult,
) -> Result<(), PlotError> {
    let shown = path.display().to_string();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let result = match ext.as_deref() {
        Some("svg") => {
            // Text is laid out with the same font in both backends.
            register_font();
            svg(SVGBackend::new(path, size).into_drawing_area())
        }
        Some("png") => {
            register_font();
            png(BitMapBackend::new(path, size).into_drawing_area())
        }
        _ => return Err(PlotError::Extension { path: shown }),
    };
    result.map_err(|e| PlotError::Draw {
        path: shown,
        message: e.to_string(),
    })
}
