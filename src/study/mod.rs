//! The report's numerical studies, offline: Table 9, Fig. 40 and the §5.1 DAS
//! parameter sweeps, with table, JSON, CSV and plot output.
//!
//! Architecture invariant: the computations (`integrators`, `response`, `das`,
//! `profile`) are pure functions of their parameters; only `output` and `plot`
//! touch formats, and neither does I/O beyond the writer or path it is handed.

pub mod budget;
pub mod das;
pub mod integrators;
pub mod output;
pub mod plot;
pub mod profile;
pub mod response;
pub mod table10;
