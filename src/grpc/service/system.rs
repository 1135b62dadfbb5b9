//! `iar.v1.SystemService`: status, clearing faults, the emergency stop.

use crate::das::DasErrorKind;
use crate::grpc::auth::authorize;
use crate::grpc::convert::*;
use crate::grpc::pb;
use crate::grpc::service::Api;
use std::sync::atomic::Ordering;
use tonic::{Request, Response, Status};

#[tonic::async_trait]
impl pb::system_service_server::SystemService for Api {
    async fn get_status(
        &self,
        _: Request<pb::GetStatusRequest>,
    ) -> Result<Response<pb::SystemStatus>, Status> {
        Ok(Response::new(system_status(self.0.status(), &self.1)))
    }

    async fn clear_faults(
        &self,
        req: Request<pb::ClearFaultsRequest>,
    ) -> Result<Response<pb::ClearFaultsResponse>, Status> {
        authorize(&self.0, &req)?;
        Ok(Response::new(pb::ClearFaultsResponse {
            cleared: self.0.clear_faults().await? as u32,
        }))
    }

    async fn emergency_stop(
        &self,
        _: Request<pb::EmergencyStopRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        Ok(Response::new(table_status(self.0.emergency_stop().await?)))
    }
}

/// The daemon's status (`daemon::status`) and the server's connections as the
/// message: conversion only.
pub(crate) fn system_status(
    s: crate::daemon::status::Status,
    conns: &crate::grpc::connections::Connections,
) -> pb::SystemStatus {
    let p = &s.sampler;
    let ended = |e: &&crate::das::DasError| e.kind == DasErrorKind::EndOfRecording;
    let last_stop = s.stops.last.as_ref();
    let status = pb::SystemStatus {
        lab_kind: "table".into(),
        foxglove_url: s.foxglove_url,
        web_url: s.web_url,
        store_writable: s.store.writable,
        store_reason: s.store.reason,
        experiment_store_read_only: s.store.experiments_read_only,
        experiment_sets_interrupted_at_start: s.store.sets_interrupted_at_start,
        das_profile: s.das.profile,
        rate_hz: s.das.rate_hz,
        uptime_s: s.uptime_s,
        samples: p.samples,
        overruns: p.overruns,
        lost_samples: p.lost_samples,
        period_error_p50_us: p.period_error_us[0],
        period_error_p99_us: p.period_error_us[1],
        period_error_p999_us: p.period_error_us[2],
        period_error_max_us: p.period_error_us[3],
        das_read_p99_us: p.das_read_us[0],
        das_read_p999_us: p.das_read_us[1],
        das_read_max_us: p.das_read_us[2],
        das_clock_locked: p.das_clock_ppm.is_some(),
        das_clock_ppm: p.das_clock_ppm.unwrap_or(0.0),
        das_latches_refused: p.das_latches_refused,
        publish_age_p50_us: p.publish_age_us[0],
        publish_age_p99_us: p.publish_age_us[1],
        publish_age_max_us: p.publish_age_us[2],
        subscribers: s.subscribers,
        faults: s.faults,
        realtime_priority: p.realtime_priority,
        simulated: s.simulated,
        fault_records: s
            .fault_records
            .iter()
            .map(crate::grpc::convert::fault_record)
            .collect(),
        table_link_up: s.link.up,
        table_link_resyncs: s.link.resyncs,
        table_status_queries: s.link.status_queries,
        gaps_total: s.gaps.gaps,
        gap_samples_total: s.gaps.gap_samples,
        bridged_samples: s.gaps.bridged_samples,
        gaps: s.gaps.recent.iter().map(gap_record).collect(),
        das_failure: s
            .das_failure
            .as_ref()
            .filter(|e| !ended(e))
            .map(|e| format!("{:?}: {}", e.kind, e.message))
            .unwrap_or_default(),
        recording_ended: s.das_failure.as_ref().is_some_and(|e| ended(&e)),
        not_serving: s.health.position.err().unwrap_or_default(),
        motion_not_serving: s.health.motion.err().unwrap_or_default(),
        trajectory_underruns: s.trajectory_underruns,
        zv_agree: s.zv.0,
        zv_false_rest: s.zv.1,
        zv_missed_rest: s.zv.2,
        stops_confirmed: s.stops.confirmed,
        stops_unconfirmed: s.stops.unconfirmed,
        last_stop_cause: last_stop.map(|r| r.cause.clone()).unwrap_or_default(),
        last_stop_confirmed_s: last_stop.map_or(0.0, |r| r.confirmed_s),
        last_stop_escalation: last_stop
            .map(|r| r.escalation.name().into())
            .unwrap_or_default(),
        // with_connections fills them.
        ..Default::default()
    };
    with_connections(status, conns)
}

/// The server's connection counts into a status (both daemons' GetStatus).
pub(crate) fn with_connections(
    mut s: pb::SystemStatus,
    conns: &crate::grpc::connections::Connections,
) -> pb::SystemStatus {
    let cs = &conns.stats;
    s.connections_open = cs.open.load(Ordering::Relaxed);
    s.connections_max = conns.max;
    s.connections_handshake_timeouts = cs.handshake_timeouts.load(Ordering::Relaxed);
    s.connections_evicted = cs.evicted.load(Ordering::Relaxed);
    s.connections_refused = cs.refused.load(Ordering::Relaxed);
    s.connections_accept_errors = cs.accept_errors.load(Ordering::Relaxed);
    s
}
