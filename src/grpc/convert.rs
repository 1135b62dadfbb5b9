//! Domain values to messages: the one place a core type becomes a prost type
//! (and `CoreError` a gRPC status code). The experiment records' conversions, used
//! both ways by `iarctl`, are in `grpc::experiment`.

use crate::daemon::{CalibrationStep, CoreError, TableReport};
use crate::engine::{Estimate, MotionState};
use crate::grpc::pb;
use crate::table::protocol::Status as TableStatusWord;
use tonic::Status;

impl From<CoreError> for Status {
    fn from(e: CoreError) -> Self {
        match e {
            CoreError::InvalidArgument { .. } => Status::invalid_argument(e.to_string()),
            CoreError::FailedPrecondition(m) => Status::failed_precondition(m),
            CoreError::Unavailable(m) => Status::unavailable(m),
            CoreError::DeadlineExceeded(m) => Status::deadline_exceeded(m),
            CoreError::NotFound(m) => Status::not_found(m),
            CoreError::OutOfRange { .. } => Status::out_of_range(e.to_string()),
            CoreError::Aborted(m) => Status::aborted(m),
        }
    }
}

pub(crate) fn sample(e: &Estimate) -> pb::PositionSample {
    pb::PositionSample {
        sequence: e.sequence,
        sample_time_s: e.sample_time_s,
        wall_time_unix_ns: e.wall_time_unix_ns,
        position_in: e.position_in,
        velocity_in_s: e.velocity_in_s,
        accel_in_s2: e.accel_in_s2,
        bias_g: e.compensation.bias_g,
        bias_rate_g_per_s: e.compensation.bias_rate_g_per_s,
        scale_factor: e.compensation.scale_factor,
        time_since_zupt_s: e.time_since_zupt_s,
        state: motion_state(e.state),
        encoder_in: e.encoder_in.is_finite().then_some(e.encoder_in),
        position_sigma_in: e.position_sigma_in,
    }
}

pub(crate) fn motion_state(s: MotionState) -> i32 {
    (match s {
        MotionState::AtRest => pb::MotionState::AtRest,
        MotionState::Moving => pb::MotionState::Moving,
        MotionState::ZuptInProgress => pb::MotionState::ZuptInProgress,
        MotionState::Fault => pb::MotionState::Fault,
        MotionState::Degraded => pb::MotionState::Degraded,
    }) as i32
}

/// A gap as the proto lists it: DEGRADED when the estimate was degraded by it,
/// MOVING when bridged while moving, else AT_REST (bridged at rest; a ZUPT in
/// progress or a saturated sample's FAULT is the stream's to tell).
pub(crate) fn fault_record(r: &crate::daemon::safety::FaultRecord) -> pb::FaultRecord {
    pb::FaultRecord {
        kind: r.kind.name().into(),
        cause: r.cause.clone(),
        count: r.count,
        first_unix_s: r.first_unix_s,
        last_unix_s: r.last_unix_s,
        latched: r.latched,
    }
}

pub(crate) fn gap_record(g: &crate::pipeline::GapRecord) -> pb::GapRecord {
    pb::GapRecord {
        sample_time_s: g.sample_time_s,
        wall_time_unix_ns: g.wall_time_unix_ns,
        samples: g.samples,
        // What the gap did: degraded the estimate, or was bridged — while moving
        // (σ widened by the bridge's bound), or at rest (inside a ZUPT, or a
        // saturated sample's FAULT, the estimate's own state, is the stream's).
        state: match g.state {
            MotionState::Degraded => pb::MotionState::Degraded,
            MotionState::Moving => pb::MotionState::Moving,
            _ => pb::MotionState::AtRest,
        } as i32,
    }
}

pub(crate) fn table_status(r: TableReport) -> pb::TableStatus {
    let s = r.status;
    let mut faults = Vec::new();
    for (bit, name) in [
        (TableStatusWord::POS_LIMIT, "+limit"),
        (TableStatusWord::NEG_LIMIT, "-limit"),
        (TableStatusWord::COMMAND_ERROR, "command error"),
    ] {
        if s.has(bit) {
            faults.push(name.to_string());
        }
    }
    pb::TableStatus {
        encoder_in: r.encoder_in,
        mode: if s.has(TableStatusWord::CONTOUR_MODE) {
            "contour"
        } else {
            "point-to-point"
        }
        .into(),
        ready: s.ready(),
        moving: s.moving(),
        homed: s.has(TableStatusWord::HOMED),
        faults,
        status_word: s.0 as u32,
    }
}

pub(crate) fn calibration(p: &crate::daemon::state::PersistedState) -> pb::Calibration {
    pb::Calibration {
        scale_factor: p.compensation.scale_factor,
        bias_g: p.compensation.bias_g,
        bias_rate_g_per_s: p.compensation.bias_rate_g_per_s,
        integration_method: p.method.clone(),
        rate_hz: p.rate_hz,
    }
}

pub(crate) fn progress(p: CalibrationStep) -> pb::CalibrationProgress {
    pb::CalibrationProgress {
        step: p.step.into(),
        fraction: p.fraction,
        encoder_distance_in: p.encoder_distance_in,
        computed_distance_in: p.computed_distance_in,
        result: p.result.as_ref().map(calibration),
        window_first_sequence: p.window_sequences.map(|w| w.0),
        window_last_sequence: p.window_sequences.map(|w| w.1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grpc::pb;

    /// A GapRecord carries only the states the proto lists for it (it carried
    /// MOVING and ZUPT_IN_PROGRESS, the estimate's state after a bridged gap).
    #[test]
    fn a_gap_record_is_bridged_at_rest_or_moving_or_degraded() {
        for (state, want) in [
            (MotionState::AtRest, pb::MotionState::AtRest),
            (MotionState::Moving, pb::MotionState::Moving),
            (MotionState::ZuptInProgress, pb::MotionState::AtRest),
            (MotionState::Fault, pb::MotionState::AtRest),
            (MotionState::Degraded, pb::MotionState::Degraded),
        ] {
            let g = crate::pipeline::GapRecord {
                sample_time_s: 1.5,
                wall_time_unix_ns: 7,
                samples: 3,
                bridged: 0,
                duration_s: 0.01,
                table_moving: false,
                state,
            };
            let r = gap_record(&g);
            assert_eq!(r.state, want as i32, "{state:?}");
            assert_eq!(
                (r.sample_time_s, r.wall_time_unix_ns, r.samples),
                (1.5, 7, 3)
            );
        }
    }
}

/// The raw DAS sample inside an estimate, as the wire message.
pub fn das_sample(e: &crate::engine::Estimate) -> pb::DasSample {
    pb::DasSample {
        index: e.raw.index,
        time_s: e.raw.time_s,
        volts: e.raw.volts,
        accel_g: e.raw.accel_g,
        saturated: e.raw.saturated,
    }
}

/// The DAS's set-up as the wire message.
pub fn das_setup(info: &crate::das::DasInfo) -> pb::DasSetup {
    pb::DasSetup {
        profile: info.profile.clone(),
        rate_hz: info.rate_hz,
        requested_rate_hz: info.requested_rate_hz,
        range_g: info.range_g,
        filter_hz: info.filter_hz,
        gain_v_per_a: info.gain_v_per_a,
        seed: info.seed,
    }
}

/// The wire message back to the DAS's set-up (the inverse of [`das_setup`]).
pub fn das_info(s: &pb::DasSetup) -> crate::das::DasInfo {
    crate::das::DasInfo {
        profile: s.profile.clone(),
        rate_hz: s.rate_hz,
        requested_rate_hz: s.requested_rate_hz,
        range_g: s.range_g,
        filter_hz: s.filter_hz,
        gain_v_per_a: s.gain_v_per_a,
        seed: s.seed,
    }
}
