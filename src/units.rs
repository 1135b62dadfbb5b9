//! Physical units shared by every layer: the bottom of the layer order
//! (ARCHITECTURE.md), importing nothing of the crate.

/// 1 G in in/s², as the report uses it.
pub const G_IN_S2: f64 = 386.4;
