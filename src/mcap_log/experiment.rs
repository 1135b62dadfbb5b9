//! A stored experiment set as one MCAP file: on `/iar/experiment` the events its
//! caller and the published channel got (`started` with the set as stored, one `run`
//! per run, the `summary`, `ended`), and each run's trace (a set run with `trace`) on
//! `/iar/experiment/trace/run_N` as `PositionBatch`es (`sample_time_s` the time since
//! the run started, `position_in` the inertial estimate, `encoder_in` the encoder,
//! both relative to the run's start; absent where the encoder was not known).
//!
//! Log times: the store keeps a set's start and end and each run's duration, not
//! each run's clock time, so a run is placed at the set's start plus the durations
//! of the runs before it (its trace from there); `summary` and `ended` at the set's
//! end (else after the last run). A metadata record `iar.experiment` holds the set's
//! id, scheme, mode and status.

use super::{McapSink, SinkOptions};
use crate::experiment::record::{RunRecord, SetRecord, Summary, TracePoint};
use crate::feed::Channel;
use crate::grpc::{experiment as conv, pb};
use prost::Message as _;
use std::io::{Seek, Write};

/// Trace points a `PositionBatch` holds.
const TRACE_BATCH: usize = 1000;

fn ns(unix_s: f64) -> u64 {
    if unix_s.is_finite() && unix_s > 0.0 {
        (unix_s * 1e9) as u64
    } else {
        0
    }
}

/// Writes the set, its runs and `traces` (run number, points) and finishes the file.
pub fn write_set<W: Write + Seek>(
    out: W,
    set: &SetRecord,
    runs: &[RunRecord],
    traces: &[(u32, Vec<TracePoint>)],
) -> mcap::McapResult<W> {
    let mut sink = McapSink::new(out, SinkOptions::default())?;
    let meta = [
        ("set_id", set.id.to_string()),
        ("scheme", set.scheme.to_string()),
        ("mode", set.mode.name().to_string()),
        ("status", format!("{:?}", set.status)),
        ("software_version", set.software_version.clone()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    sink.metadata("iar.experiment", meta)?;
    let event = |e: pb::experiment_event::Event| {
        pb::ExperimentEvent {
            set_id: set.id,
            event: Some(e),
        }
        .encode_to_vec()
    };
    use pb::experiment_event::Event;
    let set_pb = conv::set_to_pb(set);
    let t0 = set.started_unix_s;
    sink.write_raw(
        Channel::Experiment,
        ns(t0),
        &event(Event::Started(set_pb.clone())),
    )?;
    let mut run_start = t0;
    for r in runs {
        // Its trace, from where the run is placed.
        if let Some((_, points)) = traces.iter().find(|(n, _)| *n == r.run) {
            let id = sink.add_channel(
                &format!("/iar/experiment/trace/run_{}", r.run),
                Channel::Position.schema_name(),
            )?;
            for (k, chunk) in points.chunks(TRACE_BATCH).enumerate() {
                let b = pb::PositionBatch {
                    samples: chunk
                        .iter()
                        .map(|p| pb::PositionSample {
                            sample_time_s: p.t_s,
                            position_in: p.position_in,
                            encoder_in: p.encoder_in.is_finite().then_some(p.encoder_in),
                            ..Default::default()
                        })
                        .collect(),
                    gap_count: 0,
                };
                let last_t = chunk.last().map_or(0.0, |p| p.t_s);
                sink.write_on(id, k as u32, ns(run_start + last_t), &b.encode_to_vec())?;
            }
        }
        let elapsed = if r.elapsed_s.is_finite() && r.elapsed_s > 0.0 {
            r.elapsed_s
        } else {
            0.0
        };
        run_start += elapsed;
        sink.write_raw(
            Channel::Experiment,
            ns(run_start),
            &event(Event::Run(conv::run_to_pb(r))),
        )?;
    }
    let end = set
        .ended_unix_s
        .filter(|e| *e >= run_start)
        .unwrap_or(run_start);
    let summary = Summary::of(set.scheme, set.mode, set.conditions.rate_hz, runs);
    sink.write_raw(
        Channel::Experiment,
        ns(end),
        &event(Event::Summary(conv::summary_to_pb(&summary))),
    )?;
    sink.write_raw(Channel::Experiment, ns(end), &event(Event::Ended(set_pb)))?;
    sink.finish()
}
