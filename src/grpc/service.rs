//! The gRPC layer: conversion in, one call into `daemon::Core`, conversion out. Only
//! this module and `pb` know prost types; `From<CoreError> for Status` decides codes.

use super::pb;
use crate::daemon::{CalibrationStep, Core, CoreError, TableReport, invalid};
use crate::das::{AdcPhase, DasErrorKind};
use crate::engine::{Estimate, MotionState};
use crate::table::protocol::Status as TableStatusWord;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use tokio_stream::Stream;
use tonic::{Request, Response, Status};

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

/// Who is an operator (motion, calibration, faults), in this order:
/// - a client whose certificate the TLS handshake verified against `[tls] client_ca`,
///   unless `auth.certificate_operators = false`;
/// - with tokens configured, a request carrying one (`authorization: Bearer …`), from
///   anywhere, loopback included;
/// - with none, a loopback peer (127.0.0.0/8, ::1, `::ffff:127.0.0.1`) — unless
///   `auth.local_operators = false`, when a token or a certificate is needed even
///   there.
///
/// Everyone else reads (position, status, health) only.
fn authorize<T>(core: &Core, req: &Request<T>) -> Result<(), Status> {
    if core.cfg.auth.certificate_operators && req.peer_certs().is_some_and(|c| !c.is_empty()) {
        return Ok(());
    }
    if core.cfg.server.tokens.is_empty() {
        if !core.cfg.auth.local_operators {
            return Err(Status::permission_denied(
                "auth.local_operators = false: operator RPCs need an operator token (tokens) or a client certificate ([tls] client_ca), even from loopback",
            ));
        }
        return match req.remote_addr() {
            Some(a) if a.ip().to_canonical().is_loopback() => Ok(()),
            Some(a) => Err(Status::permission_denied(format!(
                "{a}: operator RPCs are served to loopback peers only"
            ))),
            None => Err(Status::permission_denied(
                "operator RPCs need a known loopback peer",
            )),
        };
    }
    let given = req
        .metadata()
        .get("authorization")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    match given {
        Some(t) if core.cfg.server.tokens.iter().any(|k| k == t) => Ok(()),
        Some(_) => Err(Status::unauthenticated("operator token not recognised")),
        None => Err(Status::unauthenticated(
            "operator RPC: send 'authorization: Bearer <token>'",
        )),
    }
}

/// The reference `CalibrateAdc`'s REFERENCE_APPLIED phase may apply (V): the
/// AD1170's ECAL accepts 4.5–5.5 V.
pub const ECAL_REFERENCE_V: (f64, f64) = (4.5, 5.5);

/// The longest `iar-lease` a request may name: the daemon's ids (`L<n>-<16 hex>`)
/// are under 40 characters.
pub const LEASE_ID_MAX_CHARS: usize = 64;

/// The request headers' total the server accepts (HTTP/2's 16 KiB default refused a
/// 16 KB `iar-lease` before any handler saw it: the client read UNKNOWN).
pub const MAX_HEADER_LIST_BYTES: u32 = 64 * 1024;

/// The motion lease a request names (`iar-lease` metadata): none, or an id of at
/// most `LEASE_ID_MAX_CHARS` visible ASCII characters (INVALID_ARGUMENT otherwise).
fn lease_of<T>(req: &Request<T>) -> Result<Option<String>, Status> {
    let Some(v) = req.metadata().get("iar-lease") else {
        return Ok(None);
    };
    match v.to_str() {
        Ok(s) if s.len() <= LEASE_ID_MAX_CHARS => Ok(Some(s.to_string())),
        _ => Err(Status::invalid_argument(format!(
            "iar-lease: {} bytes; a lease id (LeaseResponse.lease_id) is at most {LEASE_ID_MAX_CHARS} visible ASCII characters",
            v.as_bytes().len()
        ))),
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

fn motion_state(s: MotionState) -> i32 {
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
fn gap_record(g: &crate::pipeline::GapRecord) -> pb::GapRecord {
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

fn table_status(r: TableReport) -> pb::TableStatus {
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

fn calibration(p: &crate::daemon::state::PersistedState) -> pb::Calibration {
    pb::Calibration {
        scale_factor: p.compensation.scale_factor,
        bias_g: p.compensation.bias_g,
        bias_rate_g_per_s: p.compensation.bias_rate_g_per_s,
        integration_method: p.method.clone(),
        rate_hz: p.rate_hz,
    }
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

/// The API over the core, and the server's connections (for GetStatus).
#[derive(Clone)]
pub struct Api(pub Arc<Core>, Arc<super::connections::Connections>);

/// Which position stream a request's options are for: their lag policy means
/// different things on the two.
#[derive(Clone, Copy, PartialEq)]
enum StreamKind {
    /// `StreamPosition`: the server pushes while the client's HTTP/2 window has room,
    /// so what sits in that window is as old as the client is slow. It cannot keep
    /// "latest only" (a reader of one batch a second read samples 1–4 s old), so it
    /// refuses it; unspecified means lossless there.
    Push,
    /// `SubscribePosition`: each batch built when the client asks for it.
    Pull,
}

/// A stream request's options, checked.
fn policy(
    r: &pb::StreamPositionRequest,
    kind: StreamKind,
) -> Result<super::subscriber::Policy, Status> {
    if !(r.max_rate_hz.is_finite() && r.max_rate_hz >= 0.0) {
        return Err(invalid(
            "max_rate_hz",
            r.max_rate_hz,
            "must be 0 (every sample) or positive",
        )
        .into());
    }
    if r.batch_size > 10_000 {
        return Err(invalid("batch_size", r.batch_size, "at most 10000").into());
    }
    let lossless = match (pb::LagPolicy::try_from(r.lag_policy), kind) {
        (Ok(pb::LagPolicy::Lossless), _) => true,
        (Ok(pb::LagPolicy::Unspecified), StreamKind::Push) => true,
        (Ok(pb::LagPolicy::LatestOnly), StreamKind::Push) => {
            return Err(invalid(
                "lag_policy",
                "LAG_POLICY_LATEST_ONLY",
                "a pushed stream (StreamPosition) cannot keep it: what the client's HTTP/2 window holds is as old as the client is slow; for the newest samples use SubscribePosition",
            )
            .into());
        }
        (Ok(_), StreamKind::Pull) => false,
        (Err(_), _) => return Err(invalid("lag_policy", r.lag_policy, "unknown policy").into()),
    };
    Ok(super::subscriber::Policy {
        batch: r.batch_size.max(1) as usize,
        min_dt_s: if r.max_rate_hz > 0.0 {
            1.0 / r.max_rate_hz
        } else {
            0.0
        },
        lossless,
    })
}

impl Api {
    /// A new subscriber, counted for as long as it lives.
    fn subscription(
        &self,
        policy: super::subscriber::Policy,
    ) -> super::subscriber::Subscription<Subscriber> {
        let core = self.0.clone();
        core.subscribers.fetch_add(1, Ordering::Relaxed);
        super::subscriber::Subscription {
            rx: core.subscribe(),
            batcher: super::subscriber::Batcher::new(policy),
            guard: Subscriber(core),
        }
    }
}

/// Counts a subscriber for as long as its stream lives.
struct Subscriber(Arc<Core>);
impl Drop for Subscriber {
    fn drop(&mut self) {
        self.0.subscribers.fetch_sub(1, Ordering::Relaxed);
    }
}

#[tonic::async_trait]
impl pb::position_service_server::PositionService for Api {
    type StreamPositionStream = BoxStream<pb::PositionBatch>;

    async fn stream_position(
        &self,
        req: Request<pb::StreamPositionRequest>,
    ) -> Result<Response<Self::StreamPositionStream>, Status> {
        let policy = policy(&req.into_inner(), StreamKind::Push)?;
        let sub = self.subscription(policy);
        // The response stream reads the broadcast directly (no extra task or queue):
        // hyper polls it whenever the client's HTTP/2 window has room; a subscriber
        // that falls behind the ring gets `Lagged(n)`, reported as its gap count. What
        // sits in the client's window is as old as the client is slow (see
        // `subscriber`), which is why latest-only is refused here.
        let stream = Box::pin(futures_util::stream::unfold(sub, |mut sub| async move {
            let b = sub.next_batch().await?;
            Some((Ok(b), sub))
        }));
        // A client that holds the stream up for stall_s is told so and dropped.
        let stall = std::time::Duration::from_secs_f64(self.0.cfg.stream.stall_s);
        let stream = super::subscriber::StallLimit::new(stream, stall);
        // One shutdown registration per stream (not one per sample): the stream ends
        // when the daemon shuts down.
        Ok(Response::new(Box::pin(
            futures_util::StreamExt::take_until(stream, self.0.shutdown.clone().cancelled_owned()),
        )))
    }

    type SubscribePositionStream = BoxStream<pb::PositionBatch>;

    async fn subscribe_position(
        &self,
        req: Request<tonic::Streaming<pb::PositionDemand>>,
    ) -> Result<Response<Self::SubscribePositionStream>, Status> {
        let mut inbound = req.into_inner();
        let first = inbound.message().await?.ok_or_else(|| {
            Status::invalid_argument(
                "options: the first PositionDemand carries the stream's options",
            )
        })?;
        let policy = policy(&first.options.unwrap_or_default(), StreamKind::Pull)?;
        let mut demand = super::subscriber::Demand::new(policy.batch);
        demand
            .ask(first.batches)
            .map_err(Status::invalid_argument)?;
        let sub = self.subscription(policy);
        let stall = std::time::Duration::from_secs_f64(self.0.cfg.stream.stall_s);
        let stream = super::subscriber::pull(sub, inbound, demand, stall);
        Ok(Response::new(Box::pin(
            futures_util::StreamExt::take_until(stream, self.0.shutdown.clone().cancelled_owned()),
        )))
    }

    async fn get_position(
        &self,
        _: Request<pb::GetPositionRequest>,
    ) -> Result<Response<pb::PositionSample>, Status> {
        Ok(Response::new(sample(&self.0.current_position()?)))
    }

    async fn zupt(
        &self,
        req: Request<pb::ZuptRequest>,
    ) -> Result<Response<pb::ZuptResponse>, Status> {
        authorize(&self.0, &req)?;
        let (bias_g, position_correction_in, samples) =
            self.0.zupt(req.into_inner().samples).await?;
        Ok(Response::new(pb::ZuptResponse {
            bias_g,
            position_correction_in,
            samples,
        }))
    }

    async fn set_position(
        &self,
        req: Request<pb::SetPositionRequest>,
    ) -> Result<Response<pb::SetPositionResponse>, Status> {
        authorize(&self.0, &req)?;
        let position_in = req.into_inner().position_in;
        // Where the table can be: within its travel (±1e308 was accepted).
        let l = &self.0.cfg.table.limits;
        if !(position_in.is_finite() && (l.travel_min_in..=l.travel_max_in).contains(&position_in))
        {
            return Err(invalid(
                "position_in",
                position_in,
                format!(
                    "must be within the travel, {} to {} in (table.travel_min_in, table.travel_max_in)",
                    l.travel_min_in, l.travel_max_in
                ),
            )
            .into());
        }
        self.0.set_position(position_in).await?;
        Ok(Response::new(pb::SetPositionResponse {}))
    }
}

#[tonic::async_trait]
impl pb::calibration_service_server::CalibrationService for Api {
    type CalibrateAccelerometerStream = BoxStream<pb::CalibrationProgress>;

    async fn calibrate_accelerometer(
        &self,
        req: Request<pb::CalibrateAccelerometerRequest>,
    ) -> Result<Response<Self::CalibrateAccelerometerStream>, Status> {
        authorize(&self.0, &req)?;
        self.0.motion_permitted(lease_of(&req)?.as_deref(), false)?;
        let n = req.into_inner().zupt_samples;
        let core = self.0.clone();
        let (ptx, mut prx) = tokio::sync::mpsc::channel::<CalibrationStep>(16);
        let (tx, out) = tokio::sync::mpsc::channel(16);
        tokio::spawn(async move {
            let run = core.calibrate_accelerometer(n, &ptx);
            tokio::pin!(run);
            let result = loop {
                tokio::select! {
                    r = &mut run => break r,
                    Some(p) = prx.recv() => {
                        let _ = tx.send(Ok(progress(p))).await;
                    }
                    // The client went away: dropping the calibration stops the table.
                    _ = tx.closed() => return,
                }
            };
            while let Ok(p) = prx.try_recv() {
                let _ = tx.send(Ok(progress(p))).await;
            }
            if let Err(e) = result {
                let _ = tx.send(Err(Status::from(e))).await;
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(out),
        )))
    }

    async fn calibrate_adc(
        &self,
        req: Request<pb::CalibrateAdcRequest>,
    ) -> Result<Response<pb::CalibrateAdcResponse>, Status> {
        authorize(&self.0, &req)?;
        let r = req.into_inner();
        let phase = match pb::AdcPhase::try_from(r.phase) {
            Ok(pb::AdcPhase::ReferenceApplied) => AdcPhase::ReferenceApplied,
            Ok(pb::AdcPhase::Readback) => AdcPhase::Readback,
            _ => return Err(invalid("phase", r.phase, "REFERENCE_APPLIED or READBACK").into()),
        };
        let input = (r.input_v != 0.0).then_some(r.input_v);
        // ECAL takes a full-scale reference: the AD1170 refuses (CMD ERR, which named
        // nothing) an input outside 4.5–5.5 V.
        if let (AdcPhase::ReferenceApplied, Some(v)) = (phase, input) {
            if !(v.is_finite() && (ECAL_REFERENCE_V.0..=ECAL_REFERENCE_V.1).contains(&v)) {
                return Err(invalid(
                    "input_v",
                    v,
                    format!(
                        "the ECAL reference must be {} to {} V",
                        ECAL_REFERENCE_V.0, ECAL_REFERENCE_V.1
                    ),
                )
                .into());
            }
        }
        let rb = self.0.calibrate_adc(phase, input, r.save).await?;
        Ok(Response::new(pb::CalibrateAdcResponse {
            reading_a_v: rb.reading_a_v,
            reading_b_v: rb.reading_b_v,
            nv_writes: rb.nv_writes,
        }))
    }

    async fn get_calibration(
        &self,
        _: Request<pb::GetCalibrationRequest>,
    ) -> Result<Response<pb::Calibration>, Status> {
        Ok(Response::new(calibration(&self.0.calibration())))
    }

    async fn set_integration_method(
        &self,
        req: Request<pb::SetIntegrationMethodRequest>,
    ) -> Result<Response<pb::Calibration>, Status> {
        authorize(&self.0, &req)?;
        let p = self.0.set_method(&req.into_inner().method).await?;
        Ok(Response::new(calibration(&p)))
    }

    async fn set_sampling_rate(
        &self,
        req: Request<pb::SetSamplingRateRequest>,
    ) -> Result<Response<pb::SetSamplingRateResponse>, Status> {
        authorize(&self.0, &req)?;
        let actual_rate_hz = self.0.set_rate(req.into_inner().rate_hz).await?;
        Ok(Response::new(pb::SetSamplingRateResponse {
            actual_rate_hz,
        }))
    }

    async fn get_config(
        &self,
        _: Request<pb::GetConfigRequest>,
    ) -> Result<Response<pb::Config>, Status> {
        let c = &self.0.cfg;
        let info = self.0.das_info();
        Ok(Response::new(pb::Config {
            das_profile: info.profile,
            rate_hz: info.rate_hz,
            filter_hz: info.filter_hz,
            range_g: info.range_g,
            listen: c.server.listen.to_string(),
            simulated: self.0.simulated(),
            table_port: self.0.table_path(),
            zupt_samples: c.engine.zupt_samples,
            travel_min_in: c.table.limits.travel_min_in,
            travel_max_in: c.table.limits.travel_max_in,
            max_speed_in_s: c.table.limits.max_speed_in_s,
            max_accel_in_s2: c.table.limits.max_accel_in_s2,
            lease_ttl_s: c.safety.lease_ttl_s,
            watchdog_s: c.safety.watchdog_s,
            stall_s: c.stream.stall_s,
            engine_profile: c.engine.profile.name().into(),
            estimator: c.engine.estimator.name().into(),
            auto_zupt: c.engine.auto_zupt,
        }))
    }
}

fn progress(p: CalibrationStep) -> pb::CalibrationProgress {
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

#[tonic::async_trait]
impl pb::table_service_server::TableService for Api {
    async fn home(
        &self,
        req: Request<pb::HomeRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        authorize(&self.0, &req)?;
        let lease = lease_of(&req)?;
        Ok(Response::new(table_status(
            self.0
                .home(!req.into_inner().no_wait, lease.as_deref())
                .await?,
        )))
    }

    async fn move_absolute(
        &self,
        req: Request<pb::MoveAbsoluteRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        authorize(&self.0, &req)?;
        let lease = lease_of(&req)?;
        let r = req.into_inner();
        Ok(Response::new(table_status(
            self.0
                .move_absolute(r.position_in, !r.no_wait, lease.as_deref())
                .await?,
        )))
    }

    async fn move_incremental(
        &self,
        req: Request<pb::MoveIncrementalRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        authorize(&self.0, &req)?;
        let lease = lease_of(&req)?;
        let r = req.into_inner();
        Ok(Response::new(table_status(
            self.0
                .move_incremental(r.distance_in, !r.no_wait, lease.as_deref())
                .await?,
        )))
    }

    async fn contour(
        &self,
        req: Request<pb::ContourRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        authorize(&self.0, &req)?;
        let lease = lease_of(&req)?;
        let r = req.into_inner();
        Ok(Response::new(table_status(
            self.0
                .contour(&r.frames, !r.no_wait, lease.as_deref())
                .await?,
        )))
    }

    async fn abort(
        &self,
        req: Request<pb::AbortRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        authorize(&self.0, &req)?;
        Ok(Response::new(table_status(self.0.abort().await?)))
    }

    async fn get_table_status(
        &self,
        _: Request<pb::GetTableStatusRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        Ok(Response::new(table_status(self.0.table_report().await?)))
    }

    type LeaseStream = BoxStream<pb::LeaseResponse>;

    async fn lease(
        &self,
        req: Request<tonic::Streaming<pb::LeaseRequest>>,
    ) -> Result<Response<Self::LeaseStream>, Status> {
        authorize(&self.0, &req)?;
        let mut inbound = req.into_inner();
        let first = inbound
            .message()
            .await?
            .ok_or_else(|| Status::invalid_argument("send a first LeaseRequest (ttl_s)"))?;
        let (id, ttl) = self.0.lease_grant(first.ttl_s).await?;
        let (tx, out) = tokio::sync::mpsc::channel(4);
        let _ = tx
            .send(Ok(pb::LeaseResponse {
                lease_id: id.clone(),
                ttl_s: ttl.as_secs_f64(),
            }))
            .await;
        let core = self.0.clone();
        tokio::spawn(async move {
            loop {
                let Some(deadline) = core.lease_deadline(&id) else {
                    break;
                };
                tokio::select! {
                    m = inbound.message() => match m {
                        Ok(Some(r)) if r.release => {
                            core.lease_end(&id, None);
                            break;
                        }
                        Ok(Some(_)) => {
                            core.lease_beat(&id);
                        }
                        Ok(None) => {
                            core.lease_end(&id, Some("the lease's stream ended without a release: the table was stopped"));
                            break;
                        }
                        // A message that did not decode (INVALID_ARGUMENT) or the
                        // stream broken: the holder is told why, the table stopped.
                        Err(e) => {
                            core.lease_end(&id, Some("the lease's stream failed: the table was stopped"));
                            let _ = tx.send(Err(e)).await;
                            break;
                        }
                    },
                    _ = tokio::time::sleep_until(deadline.into()) => {
                        if core.lease_deadline(&id).is_some_and(|d| d <= tokio::time::Instant::now()) {
                            core.lease_end(&id, Some("no lease heartbeat within its TTL: the table was stopped"));
                            let _ = tx.send(Err(Status::deadline_exceeded(
                                "lease expired: no heartbeat within its TTL; the table was stopped",
                            ))).await;
                            break;
                        }
                    }
                    _ = tx.closed() => {
                        core.lease_end(&id, Some("the lease holder went away: the table was stopped"));
                        break;
                    }
                    _ = core.shutdown.cancelled() => break,
                }
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(out),
        )))
    }
}

#[tonic::async_trait]
impl pb::system_service_server::SystemService for Api {
    async fn get_status(
        &self,
        _: Request<pb::GetStatusRequest>,
    ) -> Result<Response<pb::SystemStatus>, Status> {
        let c = &self.0;
        let sh = &c.pipeline.shared;
        let info = c.das_info();
        let mut faults = Vec::new();
        if !sh.running.load(Ordering::Relaxed) {
            faults.push(if sh.failed.load(Ordering::Relaxed) != 0 {
                match c.pipeline.failure() {
                    Some(e) if e.kind == DasErrorKind::EndOfRecording => {
                        format!(
                            "sampling loop stopped at the recording's end: {}",
                            e.message
                        )
                    }
                    Some(e) => format!(
                        "sampling loop stopped on a DAS error ({:?}): {}",
                        e.kind, e.message
                    ),
                    None => "sampling loop stopped on a DAS error".to_string(),
                }
            } else {
                "sampling loop stopped".to_string()
            });
        }
        let underruns = c.trajectory_underruns();
        if underruns > 0 {
            faults.push(format!(
                "simulated table trajectory not yet published {underruns} times (waited)"
            ));
        }
        if !c.link_up() {
            faults.push("the table does not answer".into());
        }
        let zv = sh.zv.snapshot();
        let stops = c.stop_stats();
        let health = c.health();
        let records = c.fault_records();
        for r in records.iter().filter(|r| r.latched) {
            faults.push(format!("{} (latched): {}", r.kind.name(), r.cause));
        }
        let cs = &self.1.stats;
        let stores = c.store_health();
        Ok(Response::new(pb::SystemStatus {
            store_writable: stores.writable,
            store_reason: stores.reason,
            experiment_store_read_only: stores.experiments_read_only,
            experiment_sets_interrupted_at_start: stores.sets_interrupted_at_start,
            connections_open: cs.open.load(Ordering::Relaxed),
            connections_max: self.1.max,
            connections_handshake_timeouts: cs.handshake_timeouts.load(Ordering::Relaxed),
            connections_evicted: cs.evicted.load(Ordering::Relaxed),
            connections_refused: cs.refused.load(Ordering::Relaxed),
            connections_accept_errors: cs.accept_errors.load(Ordering::Relaxed),
            das_profile: info.profile,
            rate_hz: info.rate_hz,
            uptime_s: c.uptime_s(),
            samples: sh.samples.load(Ordering::Relaxed),
            overruns: sh.overruns.load(Ordering::Relaxed),
            lost_samples: sh.lost_samples.load(Ordering::Relaxed),
            period_error_p50_us: sh.percentile_us(0.5),
            period_error_p99_us: sh.percentile_us(0.99),
            period_error_p999_us: sh.percentile_us(0.999),
            period_error_max_us: sh.max_error_ns.load(Ordering::Relaxed) as f64 / 1e3,
            das_read_p99_us: sh.read_percentile_us(0.99),
            das_read_p999_us: sh.read_percentile_us(0.999),
            das_read_max_us: sh.max_read_ns.load(Ordering::Relaxed) as f64 / 1e3,
            das_clock_locked: sh.card_clock_ppm().is_some(),
            das_clock_ppm: sh.card_clock_ppm().unwrap_or(0.0),
            das_latches_refused: sh.latches_refused.load(Ordering::Relaxed),
            publish_age_p50_us: sh.publish_age_percentile_us(0.5),
            publish_age_p99_us: sh.publish_age_percentile_us(0.99),
            publish_age_max_us: sh.max_publish_age_ns.load(Ordering::Relaxed) as f64 / 1e3,
            subscribers: c.subscribers.load(Ordering::Relaxed),
            faults,
            realtime_priority: sh.realtime_priority.load(Ordering::Relaxed),
            simulated: c.simulated(),
            fault_records: records
                .iter()
                .map(|r| pb::FaultRecord {
                    kind: r.kind.name().into(),
                    cause: r.cause.clone(),
                    count: r.count,
                    first_unix_s: r.first_unix_s,
                    last_unix_s: r.last_unix_s,
                    latched: r.latched,
                })
                .collect(),
            table_link_up: c.link_up(),
            table_link_resyncs: c.link_resyncs(),
            table_status_queries: c.status_queries(),
            gaps_total: c.pipeline.counters.gaps.load(Ordering::Relaxed),
            gap_samples_total: c.pipeline.counters.gap_samples.load(Ordering::Relaxed),
            bridged_samples: c.pipeline.counters.bridged_samples.load(Ordering::Relaxed),
            gaps: c.pipeline.gaps().iter().map(gap_record).collect(),
            das_failure: c
                .pipeline
                .failure()
                .filter(|e| e.kind != DasErrorKind::EndOfRecording)
                .map(|e| format!("{:?}: {}", e.kind, e.message))
                .unwrap_or_default(),
            recording_ended: c
                .pipeline
                .failure()
                .is_some_and(|e| e.kind == DasErrorKind::EndOfRecording),
            not_serving: health.position.err().unwrap_or_default(),
            motion_not_serving: health.motion.err().unwrap_or_default(),
            trajectory_underruns: underruns,
            zv_agree: zv.0,
            zv_false_rest: zv.1,
            zv_missed_rest: zv.2,
            stops_confirmed: stops.0,
            stops_unconfirmed: stops.1,
            last_stop_cause: stops
                .2
                .as_ref()
                .map(|r| r.cause.clone())
                .unwrap_or_default(),
            last_stop_confirmed_s: stops.2.as_ref().map_or(0.0, |r| r.confirmed_s),
            last_stop_escalation: stops
                .2
                .as_ref()
                .map(|r| r.escalation.name().into())
                .unwrap_or_default(),
        }))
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

#[tonic::async_trait]
impl pb::lab_service_server::LabService for Api {
    async fn inject_fault(
        &self,
        req: Request<pb::InjectFaultRequest>,
    ) -> Result<Response<pb::InjectFaultResponse>, Status> {
        use crate::lab::faults::{FaultInjection, check};
        authorize(&self.0, &req)?;
        let r = req.into_inner();
        let kind = FaultInjection::from_name(&r.kind).ok_or_else(|| {
            Status::from(invalid(
                "kind",
                &r.kind,
                "serial-silence, garbage-bytes, controller-reset, limit-hit, das-stall, converter-saturation or sampler-freeze",
            ))
        })?;
        let duration_s = if r.duration_s == 0.0 {
            1.0
        } else {
            r.duration_s
        };
        check(duration_s, &r.bytes).map_err(Status::invalid_argument)?;
        tracing::warn!(kind = r.kind, duration_s, "injecting a fault");
        self.0.inject(kind, duration_s, &r.bytes)?;
        Ok(Response::new(pb::InjectFaultResponse {}))
    }
}

/// The send buffer each accepted socket gets (Linux doubles it for its bookkeeping:
/// `SO_SNDBUF` reads back 131 072). Left alone, Linux grows a socket's send buffer up
/// to `net.ipv4.tcp_wmem`'s maximum (4 MiB by default): ten frozen clients held
/// 24 MB of the server's memory in their send queues. Samples are small: 128 KiB is
/// ≈ 0.2 s of the modern profile's 5 kHz stream, far beyond a LAN's
/// bandwidth-delay product, so a subscriber that keeps up is not slowed.
pub const SEND_BUFFER_BYTES: usize = 64 * 1024;

/// Each accepted socket's options: TCP_NODELAY (the builder's option only applies to
/// listeners tonic binds itself, and Nagle's algorithm held samples ≈ 2 ms) and
/// `SEND_BUFFER_BYTES`.
fn socket_setup(s: &tokio::net::TcpStream) {
    if let Err(e) = s.set_nodelay(true) {
        tracing::warn!("TCP_NODELAY on an accepted socket: {e}");
    }
    if let Err(e) = socket2::SockRef::from(s).set_send_buffer_size(SEND_BUFFER_BYTES) {
        tracing::warn!("SO_SNDBUF on an accepted socket: {e}");
    }
}

/// Serves the API, health and reflection on `listener` until `shutdown`.
pub async fn serve(core: Arc<Core>, listener: tokio::net::TcpListener) -> anyhow::Result<()> {
    let (health, health_svc) = tonic_health::server::health_reporter();
    // The position path's services (and the server as a whole, ""), and the services
    // whose RPCs move the table, which also need no fault latched.
    const POSITION: [&str; 3] = ["iar.v1.PositionService", "iar.v1.SystemService", ""];
    const MOTION: [&str; 3] = [
        "iar.v1.TableService",
        "iar.v1.CalibrationService",
        "iar.v1.ExperimentService",
    ];
    // Serving is only called once the core is up, aligned and sampling; from then on
    // health follows `Core::health` (GetStatus gives the same answer's reasons): the
    // sampling loop stopped (a rate change, an ADC calibration, a DAS failure, a
    // replay's end) or the table silent turns everything NOT_SERVING; a latched fault
    // turns the motion services NOT_SERVING.
    let status = |ok: bool| {
        if ok {
            tonic_health::ServingStatus::Serving
        } else {
            tonic_health::ServingStatus::NotServing
        }
    };
    let set = {
        let health = health.clone();
        move |names: &'static [&'static str], ok: bool| {
            let health = health.clone();
            async move {
                for name in names {
                    health.set_service_status(*name, status(ok)).await;
                }
            }
        }
    };
    let h = core.health();
    let mut last = (h.position.is_ok(), h.motion.is_ok());
    set(&POSITION, last.0).await;
    set(&MOTION, last.1).await;
    {
        let core = core.clone();
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    _ = core.shutdown.cancelled() => break,
                    _ = tokio::time::sleep(std::time::Duration::from_millis(50)) => {}
                }
                let h = core.health();
                let now = (h.position.is_ok(), h.motion.is_ok());
                if now.0 != last.0 {
                    set(&POSITION, now.0).await;
                }
                if now.1 != last.1 {
                    set(&MOTION, now.1).await;
                }
                last = now;
            }
        });
    }
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;
    // Connections bounded (`connections`): counted, a handshake deadline, a cap that
    // fits the descriptor limit (raised to its hard limit first).
    let (conns, warning) = super::connections::Connections::new(
        core.cfg.connections.max,
        core.cfg.connections.handshake_s,
        super::connections::raise_nofile(),
    );
    if let Some(w) = warning {
        tracing::warn!("{w}");
    }
    let api = Api(core.clone(), conns.clone());
    let shutdown = core.shutdown.clone();
    let mut builder = tonic::transport::Server::builder();
    if let Some(tls) = &core.cfg.server.tls {
        builder = builder.tls_config(tls.server_config())?;
    }
    // A client that reads nothing at all (a frozen process) answers no PING: after
    // stall_s without a frame from it, a PING, and stall_s (at least 1 s) later without
    // its answer the connection is closed and its streams freed.
    let stall = std::time::Duration::from_secs_f64(core.cfg.stream.stall_s);
    builder
        .http2_keepalive_interval(Some(stall))
        .http2_keepalive_timeout(Some(stall.max(std::time::Duration::from_secs(1))))
        // Samples are small and latency matters: no Nagle coalescing.
        .tcp_nodelay(true)
        .http2_max_header_list_size(MAX_HEADER_LIST_BYTES)
        // Each request's gRPC framing checked as it arrives (INVALID_ARGUMENT).
        .layer(tower::util::MapRequestLayer::new(
            super::codec::checked_request,
        ))
        .add_service(health_svc)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(pb::position_service_server::PositionServiceServer::new(
            api.clone(),
        ))
        .add_service(pb::calibration_service_server::CalibrationServiceServer::new(api.clone()))
        .add_service(pb::table_service_server::TableServiceServer::new(
            api.clone(),
        ))
        .add_service(pb::experiment_service_server::ExperimentServiceServer::new(
            api.clone(),
        ))
        .add_service(pb::system_service_server::SystemServiceServer::new(
            api.clone(),
        ))
        .add_optional_service(
            (core.cfg.lab.fault_injection && core.simulated())
                .then(|| pb::lab_service_server::LabServiceServer::new(api)),
        )
        .serve_with_incoming_shutdown(
            conns.incoming(listener, socket_setup),
            shutdown.cancelled_owned(),
        )
        .await?;
    Ok(())
}

#[tonic::async_trait]
impl pb::experiment_service_server::ExperimentService for Api {
    type StartExperimentStream = BoxStream<pb::ExperimentEvent>;

    async fn start_experiment(
        &self,
        req: Request<pb::StartExperimentRequest>,
    ) -> Result<Response<Self::StartExperimentStream>, Status> {
        use super::experiment::{run_to_pb, summary_to_pb};
        use crate::daemon::experiments::{ExperimentRequest, SetEvent};
        use crate::experiment::record::Mode;
        authorize(&self.0, &req)?;
        let lease = lease_of(&req)?;
        let detach = req.get_ref().detach;
        self.0.motion_permitted(lease.as_deref(), detach)?;
        let r = req.into_inner();
        let mode = match pb::ExperimentMode::try_from(r.mode) {
            Ok(pb::ExperimentMode::Unspecified | pb::ExperimentMode::Correct) => Mode::Correct,
            Ok(pb::ExperimentMode::Compat1989) => Mode::Compat1989,
            Err(_) => {
                return Err(invalid("mode", r.mode, "CORRECT or COMPAT_1989").into());
            }
        };
        let estimator = match r.estimator.as_deref() {
            None | Some("") => None,
            Some(e) => Some(
                crate::experiment::record::SetEstimator::from_name(e).ok_or_else(|| {
                    invalid("estimator", format!("{e:?}"), "formula, kalman or smoother")
                })?,
            ),
        };
        let (etx, mut erx) = tokio::sync::mpsc::channel::<SetEvent>(64);
        self.0.start_experiment(
            ExperimentRequest {
                scheme: r.scheme,
                runs: r.runs,
                mode,
                trace: r.trace,
                recalibrate: r.recalibrate,
                detach,
                lease,
                estimator,
            },
            etx,
        )?;
        let (tx, out) = tokio::sync::mpsc::channel(64);
        let core = self.0.clone();
        tokio::spawn(async move {
            loop {
                let ev = tokio::select! {
                    ev = erx.recv() => match ev {
                        Some(ev) => ev,
                        None => break,
                    },
                    // The client went away (or cancelled the call).
                    _ = tx.closed() => break,
                };
                let msg = match ev {
                    SetEvent::Started { set_id } => match core.get_experiment(set_id) {
                        Ok((set, _)) => Ok(pb::ExperimentEvent {
                            set_id,
                            event: Some(pb::experiment_event::Event::Started(
                                super::experiment::set_to_pb(&set),
                            )),
                        }),
                        Err(e) => Err(Status::from(e)),
                    },
                    SetEvent::Run { set_id, run } => Ok(pb::ExperimentEvent {
                        set_id,
                        event: Some(pb::experiment_event::Event::Run(run_to_pb(&run))),
                    }),
                    SetEvent::Done {
                        set_id,
                        status,
                        summary,
                        error,
                    } => match error {
                        Some(e) if status != crate::experiment::record::SetStatus::Completed => {
                            Err(Status::aborted(format!(
                                "experiment set {set_id} {}: {e} ({} runs kept)",
                                status.name(),
                                summary.runs
                            )))
                        }
                        _ => Ok(pb::ExperimentEvent {
                            set_id,
                            event: Some(pb::experiment_event::Event::Summary(summary_to_pb(
                                &summary,
                            ))),
                        }),
                    },
                    SetEvent::Failed(e) => Err(Status::from(e)),
                };
                let end = msg.is_err()
                    || matches!(&msg, Ok(m) if matches!(m.event, Some(pb::experiment_event::Event::Summary(_))));
                if tx.send(msg).await.is_err() || end {
                    break;
                }
            }
            // Dropping `erx` here (the client went away) closes the set's channel,
            // which cancels it.
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(out),
        )))
    }

    async fn list_experiments(
        &self,
        _: Request<pb::ListExperimentsRequest>,
    ) -> Result<Response<pb::ListExperimentsResponse>, Status> {
        let sets = self.0.list_experiments()?;
        Ok(Response::new(pb::ListExperimentsResponse {
            sets: sets.iter().map(super::experiment::set_to_pb).collect(),
        }))
    }

    async fn get_experiment(
        &self,
        req: Request<pb::GetExperimentRequest>,
    ) -> Result<Response<pb::Experiment>, Status> {
        use super::experiment::{run_to_pb, set_to_pb, summary_to_pb};
        let (set, runs) = self.0.get_experiment(req.into_inner().id)?;
        let summary = crate::experiment::record::Summary::of(
            set.scheme,
            set.mode,
            set.conditions.rate_hz,
            &runs,
        );
        Ok(Response::new(pb::Experiment {
            set: Some(set_to_pb(&set)),
            runs: runs.iter().map(run_to_pb).collect(),
            summary: Some(summary_to_pb(&summary)),
        }))
    }

    async fn cancel_experiment(
        &self,
        req: Request<pb::CancelExperimentRequest>,
    ) -> Result<Response<pb::ExperimentSet>, Status> {
        authorize(&self.0, &req)?;
        let set = self.0.cancel_experiment(req.into_inner().id).await?;
        Ok(Response::new(super::experiment::set_to_pb(&set)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
