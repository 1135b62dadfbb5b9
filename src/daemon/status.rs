//! The daemon's status, built once per question: health and its reasons, the faults a
//! person reads, and every figure GetStatus reports. `grpc.health.v1`, GetStatus and
//! any later face (a console, a pub/sub bridge) read this one model, so they never
//! disagree; the gRPC layer only converts it (`grpc::service::system`).
//!
//! Invariant: each reason is worded here and nowhere else. Why the sampling loop is
//! not running is one [`SamplingStopped`] cause, which gives both the health reason
//! (what a robot controller is told) and the fault line (what an operator reads).

use super::safety::FaultRecord;
use super::stop::StopRecord;
use super::{Core, Health, StoreHealth};
use crate::das::{DasError, DasErrorKind, DasInfo};
use crate::pipeline::GapRecord;
use std::sync::atomic::Ordering;

/// Why the sampling loop is not running.
#[derive(Debug, Clone, PartialEq)]
pub enum SamplingStopped {
    /// A replayed recording was read to its end.
    RecordingEnded { message: String },
    /// The DAS failed (its error, when the pipeline kept it).
    DasFailed {
        kind: Option<DasErrorKind>,
        message: String,
    },
    /// Stopped on purpose: a rate change or an ADC calibration, to start again.
    Paused,
}

impl SamplingStopped {
    /// The cause from the loop's failure flag and the pipeline's last DAS error.
    fn of(failed: bool, failure: Option<DasError>) -> Self {
        match failure {
            Some(e) if e.kind == DasErrorKind::EndOfRecording => {
                Self::RecordingEnded { message: e.message }
            }
            Some(e) => Self::DasFailed {
                kind: Some(e.kind),
                message: e.message,
            },
            None if failed => Self::DasFailed {
                kind: None,
                message: String::new(),
            },
            None => Self::Paused,
        }
    }

    /// What health says (position NOT_SERVING) for this cause.
    pub fn health_reason(&self) -> String {
        match self {
            Self::RecordingEnded { message } => {
                format!("the recording was replayed to its end ({message})")
            }
            Self::DasFailed {
                kind: Some(kind),
                message,
            } => format!("the sampling loop stopped: the DAS failed ({kind:?}): {message}"),
            Self::DasFailed { kind: None, .. } => {
                "the sampling loop stopped: the DAS failed".to_string()
            }
            Self::Paused => {
                "the sampling loop is stopped (a rate change or an ADC calibration)".to_string()
            }
        }
    }

    /// The line GetStatus's `faults` lists for this cause.
    pub fn fault(&self) -> String {
        match self {
            Self::RecordingEnded { message } => {
                format!("sampling loop stopped at the recording's end: {message}")
            }
            Self::DasFailed {
                kind: Some(kind),
                message,
            } => format!("sampling loop stopped on a DAS error ({kind:?}): {message}"),
            Self::DasFailed { kind: None, .. } => {
                "sampling loop stopped on a DAS error".to_string()
            }
            Self::Paused => "sampling loop stopped".to_string(),
        }
    }
}

/// The sampling thread's figures (µs where timed).
#[derive(Debug, Clone, PartialEq)]
pub struct SamplerFigures {
    pub samples: u64,
    pub overruns: u64,
    pub lost_samples: u64,
    /// Wake-up error against the schedule: p50, p99, p99.9, max.
    pub period_error_us: [f64; 4],
    /// The DAS read's duration: p99, p99.9, max.
    pub das_read_us: [f64; 3],
    /// From the sample's time to its publication to subscribers: p50, p99, max.
    pub publish_age_us: [f64; 3],
    /// The card's crystal against the host's clock once the loop has locked on.
    pub das_clock_ppm: Option<f64>,
    pub das_latches_refused: u64,
    pub realtime_priority: bool,
}

/// The table's serial link.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkFigures {
    pub up: bool,
    pub resyncs: u64,
    pub status_queries: u64,
}

/// Gaps in the sample stream: totals and the recent ones.
#[derive(Debug, Clone, PartialEq)]
pub struct GapFigures {
    pub gaps: u64,
    pub gap_samples: u64,
    pub bridged_samples: u64,
    pub recent: Vec<GapRecord>,
}

/// Stops: confirmed, given up on, and the last one.
#[derive(Debug, Clone, PartialEq)]
pub struct StopFigures {
    pub confirmed: u64,
    pub unconfirmed: u64,
    pub last: Option<StopRecord>,
}

/// Everything the daemon says about itself at one moment.
#[derive(Debug, Clone)]
pub struct Status {
    pub health: Health,
    /// What is wrong, one line each, for a person.
    pub faults: Vec<String>,
    pub fault_records: Vec<FaultRecord>,
    pub das: DasInfo,
    /// The DAS's last error (a replay's end included).
    pub das_failure: Option<DasError>,
    pub simulated: bool,
    pub uptime_s: f64,
    pub subscribers: u32,
    pub sampler: SamplerFigures,
    pub store: StoreHealth,
    pub link: LinkFigures,
    pub gaps: GapFigures,
    /// The simulated table's trajectory not yet published when read (waited).
    pub trajectory_underruns: u64,
    /// Zero-velocity detector against the table: agree, false rest, missed rest.
    pub zv: (u64, u64, u64),
    pub stops: StopFigures,
    /// Foxglove's WebSocket server as bound; empty when it is off.
    pub foxglove_url: String,
    pub web_url: String,
}

impl Core {
    /// Why the sampling loop is not running, or `None` while it runs.
    pub fn sampling_stopped(&self) -> Option<SamplingStopped> {
        self.stopped_with(self.pipeline.failure())
    }

    /// [`Core::sampling_stopped`] with the pipeline's last DAS error already read.
    fn stopped_with(&self, failure: Option<DasError>) -> Option<SamplingStopped> {
        let sh = &self.pipeline.shared;
        (!sh.running.load(Ordering::Relaxed))
            .then(|| SamplingStopped::of(sh.failed.load(Ordering::Relaxed) != 0, failure))
    }

    /// What health says, and why not: the one answer behind both `grpc.health.v1` and
    /// GetStatus, so they never disagree.
    pub fn health(&self) -> Health {
        self.health_of(self.sampling_stopped().as_ref(), self.link_up())
    }

    /// Health from the sampling loop's state and the link's as already read, so that
    /// a status built from the same reads cannot say otherwise in its faults.
    fn health_of(&self, stopped: Option<&SamplingStopped>, link_up: bool) -> Health {
        let position = match stopped {
            Some(why) => Err(why.health_reason()),
            None if !link_up => {
                Err("the table does not answer: samples carry no encoder".to_string())
            }
            None => Ok(()),
        };
        let motion = match (&position, self.motion_refusals()) {
            (Err(why), _) => Err(why.clone()),
            (Ok(()), causes) if causes.is_empty() => Ok(()),
            (Ok(()), causes) => Err(causes
                .iter()
                .map(|c| format!("refused: {c}"))
                .collect::<Vec<_>>()
                .join("; ")),
        };
        Health { position, motion }
    }

    /// The whole status, built once.
    pub fn status(&self) -> Status {
        let sh = &self.pipeline.shared;
        let counters = &self.pipeline.counters;
        let underruns = self.trajectory_underruns();
        let link_up = self.link_up();
        let records = self.fault_records();
        // Each read once: health, the faults and the DAS's failure say the same.
        let failure = self.pipeline.failure();
        let stopped = self.stopped_with(failure.clone());
        let mut faults = Vec::new();
        if let Some(why) = &stopped {
            faults.push(why.fault());
        }
        if underruns > 0 {
            faults.push(format!(
                "simulated table trajectory not yet published {underruns} times (waited)"
            ));
        }
        if !link_up {
            faults.push("the table does not answer".into());
        }
        for r in records.iter().filter(|r| r.latched) {
            faults.push(format!("{} (latched): {}", r.kind.name(), r.cause));
        }
        let (confirmed, unconfirmed, last) = self.stop_stats();
        Status {
            foxglove_url: self.foxglove_url.get().cloned().unwrap_or_default(),
            web_url: self.web_url.get().cloned().unwrap_or_default(),
            health: self.health_of(stopped.as_ref(), link_up),
            faults,
            fault_records: records,
            das: self.das_info(),
            das_failure: failure,
            simulated: self.simulated(),
            uptime_s: self.uptime_s(),
            subscribers: self.subscribers.load(Ordering::Relaxed),
            sampler: SamplerFigures {
                samples: sh.samples.load(Ordering::Relaxed),
                overruns: sh.overruns.load(Ordering::Relaxed),
                lost_samples: sh.lost_samples.load(Ordering::Relaxed),
                period_error_us: [
                    sh.percentile_us(0.5),
                    sh.percentile_us(0.99),
                    sh.percentile_us(0.999),
                    sh.max_error_ns.load(Ordering::Relaxed) as f64 / 1e3,
                ],
                das_read_us: [
                    sh.read_percentile_us(0.99),
                    sh.read_percentile_us(0.999),
                    sh.max_read_ns.load(Ordering::Relaxed) as f64 / 1e3,
                ],
                publish_age_us: [
                    counters.publish_age_percentile_us(0.5),
                    counters.publish_age_percentile_us(0.99),
                    counters.max_publish_age_ns.load(Ordering::Relaxed) as f64 / 1e3,
                ],
                das_clock_ppm: sh.card_clock_ppm(),
                das_latches_refused: sh.latches_refused.load(Ordering::Relaxed),
                realtime_priority: sh.realtime_priority.load(Ordering::Relaxed),
            },
            store: self.store_health(),
            link: LinkFigures {
                up: link_up,
                resyncs: self.link_resyncs(),
                status_queries: self.status_queries(),
            },
            gaps: GapFigures {
                gaps: counters.gaps.load(Ordering::Relaxed),
                gap_samples: counters.gap_samples.load(Ordering::Relaxed),
                bridged_samples: counters.bridged_samples.load(Ordering::Relaxed),
                recent: self.pipeline.gaps(),
            },
            trajectory_underruns: underruns,
            zv: counters.zv.snapshot(),
            stops: StopFigures {
                confirmed,
                unconfirmed,
                last,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(kind: DasErrorKind, message: &str) -> Option<DasError> {
        Some(DasError {
            kind,
            message: message.into(),
        })
    }

    /// Each cause tells health and the faults list the same thing: a replay's end is
    /// never called a DAS failure, a failure never a pause, and the DAS's own words
    /// reach both.
    #[test]
    fn one_cause_gives_health_and_the_faults_list_the_same_story() {
        let ended = SamplingStopped::of(true, err(DasErrorKind::EndOfRecording, "line 901"));
        let failed = SamplingStopped::of(true, err(DasErrorKind::Disconnected, "EIO"));
        let unknown = SamplingStopped::of(true, None);
        let paused = SamplingStopped::of(false, None);
        for (cause, health_has, fault_has) in [
            (
                &ended,
                "replayed to its end (line 901)",
                "recording's end: line 901",
            ),
            (
                &failed,
                "DAS failed (Disconnected): EIO",
                "DAS error (Disconnected): EIO",
            ),
            (&unknown, "the DAS failed", "on a DAS error"),
            (
                &paused,
                "rate change or an ADC calibration",
                "sampling loop stopped",
            ),
        ] {
            assert!(cause.health_reason().contains(health_has), "{cause:?}");
            assert!(cause.fault().contains(fault_has), "{cause:?}");
        }
        assert!(!ended.health_reason().contains("failed"));
        assert!(!paused.health_reason().contains("failed"));
        assert!(!failed.health_reason().contains("rate change"));
    }
}
