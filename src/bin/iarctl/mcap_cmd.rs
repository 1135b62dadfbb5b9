//! `iarctl mcap info FILE`: what the Go CLI's `mcap info` prints — channels, message
//! counts, time range — for users without it, read leniently (a flight recording cut
//! by a kill -9 shows what is before the cut, and says where it was cut).

use super::Failure;
use clap::Subcommand;
use std::io::Write;
use std::path::PathBuf;

#[derive(Subcommand)]
pub(crate) enum McapCommand {
    /// Channels, message counts, samples and time range of an MCAP file.
    Info { file: PathBuf },
}

pub(crate) fn run(c: McapCommand) -> Result<(), Failure> {
    match c {
        McapCommand::Info { file } => info(&file),
    }
}

fn info(file: &std::path::Path) -> Result<(), Failure> {
    let i = iar::mcap_log::read::info(file).map_err(|e| Failure::Other(e.into()))?;
    let mut o = std::io::stdout().lock();
    writeln!(o, "file: {}", file.display())?;
    writeln!(o, "bytes: {}", i.bytes)?;
    writeln!(o, "messages: {}", i.messages)?;
    if let (Some(s), Some(e)) = (i.start_ns, i.end_ns) {
        let t = |ns: u64| {
            humantime::format_rfc3339_nanos(
                std::time::UNIX_EPOCH + std::time::Duration::from_nanos(ns),
            )
        };
        writeln!(o, "start: {}", t(s))?;
        writeln!(o, "end: {}", t(e))?;
        writeln!(o, "duration_s: {:.3}", (e - s) as f64 * 1e-9)?;
    }
    match &i.summary_chunks {
        Some((n, comp)) => writeln!(o, "chunks: {n} ({})", comp.join(", "))?,
        None => writeln!(o, "chunks: no summary (the file was not finished)")?,
    }
    writeln!(o, "channels:")?;
    for (topic, c) in &i.channels {
        write!(o, "  {topic:<18} {:>9} msgs  {}", c.messages, c.schema)?;
        if c.samples > 0 || c.gap_samples > 0 {
            write!(o, "  samples {} gap {}", c.samples, c.gap_samples)?;
        }
        writeln!(o)?;
    }
    if let Some(cut) = &i.cut {
        writeln!(o, "cut: {cut}")?;
    }
    Ok(())
}
