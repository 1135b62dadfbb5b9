//! `iar.v1.PoseService` and `iar.v1.ArmService`: the arm lab's pose streams, its
//! latest pose and its moves (`daemon::arm`), over `ArmApi`; under `[lab] kind =
//! "table"` (`Api`) every RPC of both is UNAVAILABLE naming lab.kind. And, over
//! `ArmApi`, the table's `PositionService` UNAVAILABLE the other way round.

use crate::daemon::arm::{ArmCore, PoseEstimate, PoseMotion};
use crate::grpc::auth::{authorize_by, lease_of};
use crate::grpc::pb;
use crate::grpc::service::position::{StreamKind, policy};
use crate::grpc::service::{Api, BoxStream};
use crate::grpc::subscriber::{Batch, Demand, MAX_OWED_POSE_SAMPLES, Stamped, Subscription};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use tonic::{Request, Response, Status};

/// The API over the arm lab, and the server's connections (for GetStatus).
#[derive(Clone)]
pub struct ArmApi(
    pub Arc<ArmCore>,
    pub(crate) Arc<crate::grpc::connections::Connections>,
);

impl Stamped for PoseEstimate {
    fn time_s(&self) -> f64 {
        self.sample_time_s
    }
}

fn pose_of(p: &Vector3<f64>, q: &UnitQuaternion<f64>) -> pb::Pose {
    pb::Pose {
        x_m: p.x,
        y_m: p.y,
        z_m: p.z,
        qw: q.w,
        qx: q.i,
        qy: q.j,
        qz: q.k,
    }
}

fn iso(i: &Isometry3<f64>) -> pb::Pose {
    pose_of(&i.translation.vector, &i.rotation)
}

fn vec3(v: &Vector3<f64>) -> pb::Vector3 {
    pb::Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

/// A pose as the message: conversion only.
pub(crate) fn pose_sample(e: &PoseEstimate) -> pb::PoseSample {
    pb::PoseSample {
        sequence: e.sequence,
        sample_time_s: e.sample_time_s,
        wall_time_unix_ns: e.wall_time_unix_ns,
        pose: Some(pose_of(&e.p_m, &e.q_nb)),
        velocity_m_s: Some(vec3(&e.v_m_s)),
        angular_rate_rad_s: Some(vec3(&e.omega_b_rad_s)),
        covariance: e.covariance.to_vec(),
        state: match e.state {
            PoseMotion::AtRest => pb::MotionState::AtRest,
            PoseMotion::Moving => pb::MotionState::Moving,
            PoseMotion::Fault => pb::MotionState::Fault,
        } as i32,
        time_since_zupt_s: e.since_zupt_s,
        time_since_fix_s: e.since_fix_s,
        joints_pose: Some(iso(&e.joints_pose)),
        joints_rad: e.q_joint_rad.to_vec(),
        // The simulated lab's truth (the arm is simulated only).
        true_pose: Some(iso(&e.true_pose)),
    }
}

impl Batch<PoseEstimate> for pb::PoseBatch {
    fn of(samples: &[PoseEstimate], gap_count: u64) -> Self {
        pb::PoseBatch {
            samples: samples.iter().map(pose_sample).collect(),
            gap_count,
        }
    }
}

fn arm_status(core: &ArmCore, e: &PoseEstimate) -> pb::ArmStatus {
    let a = &core.cfg.arm;
    pb::ArmStatus {
        model: a.model.clone(),
        payload_kg: a.payload_kg,
        joints_rad: e.q_joint_rad.to_vec(),
        joints_pose: Some(iso(&e.joints_pose)),
        moving: !e.settled,
        faults: core.latched_faults(),
        workspace_min_m: Some(vec3(&a.workspace_min_m.into())),
        workspace_max_m: Some(vec3(&a.workspace_max_m.into())),
        station_m: Some(vec3(&a.station_m.into())),
        station_fixes: e.fixes,
        max_speed_m_s: a.max_speed_m_s,
        max_joint_speed_rad_s: a.max_joint_speed_rad_s,
    }
}

/// Counts a subscriber for as long as its stream lives.
struct Subscriber(Arc<ArmCore>);
impl Drop for Subscriber {
    fn drop(&mut self) {
        self.0.subscribers.fetch_sub(1, Ordering::Relaxed);
    }
}

impl ArmApi {
    fn subscription(
        &self,
        policy: crate::grpc::subscriber::Policy,
    ) -> Subscription<Subscriber, PoseEstimate> {
        let core = self.0.clone();
        core.subscribers.fetch_add(1, Ordering::Relaxed);
        Subscription {
            rx: core.subscribe(),
            batcher: crate::grpc::subscriber::Batcher::new(policy),
            guard: Subscriber(core),
        }
    }

    fn stall(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(self.0.cfg.stream.stall_s)
    }
}

#[tonic::async_trait]
impl pb::pose_service_server::PoseService for ArmApi {
    type StreamPoseStream = BoxStream<pb::PoseBatch>;

    async fn stream_pose(
        &self,
        req: Request<pb::StreamPositionRequest>,
    ) -> Result<Response<Self::StreamPoseStream>, Status> {
        let policy = policy(&req.into_inner(), StreamKind::Push)?;
        self.0.latest_fresh()?;
        let sub = self.subscription(policy);
        let stream = Box::pin(futures_util::stream::unfold(sub, |mut sub| async move {
            let b = sub.next_message::<pb::PoseBatch>().await?;
            Some((Ok(b), sub))
        }));
        let stream = crate::grpc::subscriber::StallLimit::new(stream, self.stall());
        Ok(Response::new(Box::pin(
            futures_util::StreamExt::take_until(stream, self.0.shutdown.clone().cancelled_owned()),
        )))
    }

    type SubscribePoseStream = BoxStream<pb::PoseBatch>;

    async fn subscribe_pose(
        &self,
        req: Request<tonic::Streaming<pb::PositionDemand>>,
    ) -> Result<Response<Self::SubscribePoseStream>, Status> {
        let mut inbound = req.into_inner();
        let first = inbound.message().await?.ok_or_else(|| {
            Status::invalid_argument(
                "options: the first PositionDemand carries the stream's options",
            )
        })?;
        let policy = policy(&first.options.unwrap_or_default(), StreamKind::Pull)?;
        let mut demand = Demand::with_max_samples(policy.batch, MAX_OWED_POSE_SAMPLES);
        demand
            .ask(first.batches)
            .map_err(Status::invalid_argument)?;
        self.0.latest_fresh()?;
        let sub = self.subscription(policy);
        let stream = crate::grpc::subscriber::pull::<_, _, pb::PoseBatch>(
            sub,
            inbound,
            demand,
            self.stall(),
        );
        Ok(Response::new(Box::pin(
            futures_util::StreamExt::take_until(stream, self.0.shutdown.clone().cancelled_owned()),
        )))
    }

    async fn get_pose(
        &self,
        _: Request<pb::GetPoseRequest>,
    ) -> Result<Response<pb::PoseSample>, Status> {
        Ok(Response::new(pose_sample(&self.0.latest_fresh()?)))
    }
}

#[tonic::async_trait]
impl pb::arm_service_server::ArmService for ArmApi {
    async fn move_joints(
        &self,
        req: Request<pb::MoveJointsRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        authorize_by(&self.0.cfg, &req)?;
        let lease = lease_of(&req)?;
        let r = req.into_inner();
        let e = self
            .0
            .move_joints(r.joints_rad, !r.no_wait, lease.as_deref())
            .await?;
        Ok(Response::new(arm_status(&self.0, &e)))
    }

    async fn move_linear(
        &self,
        req: Request<pb::MoveLinearRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        authorize_by(&self.0.cfg, &req)?;
        let lease = lease_of(&req)?;
        let r = req.into_inner();
        let e = self
            .0
            .move_linear(
                Vector3::new(r.x_m, r.y_m, r.z_m),
                !r.no_wait,
                lease.as_deref(),
            )
            .await?;
        Ok(Response::new(arm_status(&self.0, &e)))
    }

    async fn move_to_station(
        &self,
        req: Request<pb::MoveToStationRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        authorize_by(&self.0.cfg, &req)?;
        let lease = lease_of(&req)?;
        let e = self.0.move_to_station(lease.as_deref()).await?;
        Ok(Response::new(arm_status(&self.0, &e)))
    }

    async fn station_fix(
        &self,
        req: Request<pb::StationFixRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        authorize_by(&self.0.cfg, &req)?;
        let e = self.0.station_fix().await?;
        Ok(Response::new(arm_status(&self.0, &e)))
    }

    async fn stop(
        &self,
        _: Request<pb::ArmStopRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        // As EmergencyStop: never refused, no token needed.
        let e = self.0.stop_arm("ArmService/Stop").await?;
        Ok(Response::new(arm_status(&self.0, &e)))
    }

    async fn get_arm_status(
        &self,
        _: Request<pb::GetArmStatusRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        let e = self.0.latest_fresh()?;
        Ok(Response::new(arm_status(&self.0, &e)))
    }

    type LeaseStream = BoxStream<pb::LeaseResponse>;

    async fn lease(
        &self,
        req: Request<tonic::Streaming<pb::LeaseRequest>>,
    ) -> Result<Response<Self::LeaseStream>, Status> {
        authorize_by(&self.0.cfg, &req)?;
        let mut inbound = req.into_inner();
        let first = inbound
            .message()
            .await?
            .ok_or_else(|| Status::invalid_argument("send a first LeaseRequest (ttl_s)"))?;
        let (id, ttl) = self.0.lease_grant(first.ttl_s)?;
        Ok(Response::new(
            crate::grpc::service::table::lease_stream(self.0.clone(), id, ttl, inbound).await,
        ))
    }
}

impl crate::grpc::service::table::LeaseHost for ArmCore {
    fn noun(&self) -> &'static str {
        "arm"
    }
    fn lease_deadline(&self, id: &str) -> Option<tokio::time::Instant> {
        ArmCore::lease_deadline(self, id)
    }
    fn lease_beat(&self, id: &str) -> bool {
        ArmCore::lease_beat(self, id)
    }
    fn lease_end(self: &Arc<Self>, id: &str, lost: Option<&str>) {
        ArmCore::lease_end(self, id, lost)
    }
    fn shutdown(&self) -> &tokio_util::sync::CancellationToken {
        &self.shutdown
    }
}

#[tonic::async_trait]
impl pb::system_service_server::SystemService for ArmApi {
    async fn get_status(
        &self,
        _: Request<pb::GetStatusRequest>,
    ) -> Result<Response<pb::SystemStatus>, Status> {
        let s = self.0.status();
        let status = pb::SystemStatus {
            lab_kind: "arm".into(),
            das_profile: s.profile,
            rate_hz: s.rate_hz,
            uptime_s: s.uptime_s,
            samples: s.samples,
            overruns: s.overruns,
            lost_samples: s.lost_samples,
            period_error_p50_us: s.period_error_us[0],
            period_error_p99_us: s.period_error_us[1],
            period_error_p999_us: s.period_error_us[2],
            period_error_max_us: s.period_error_us[3],
            subscribers: s.subscribers,
            faults: s
                .faults
                .iter()
                .filter(|r| r.latched)
                .map(|r| r.kind.name().to_string())
                .collect(),
            realtime_priority: s.realtime_priority,
            simulated: true,
            fault_records: s
                .faults
                .iter()
                .map(crate::grpc::convert::fault_record)
                .collect(),
            not_serving: s.health.position.err().unwrap_or_default(),
            motion_not_serving: s.health.motion.err().unwrap_or_default(),
            stops_confirmed: s.stops.confirmed,
            stops_unconfirmed: s.stops.unconfirmed,
            last_stop_cause: s.stops.last_cause,
            last_stop_confirmed_s: s.stops.last_confirmed_s,
            last_stop_escalation: if s.stops.confirmed + s.stops.unconfirmed > 0 {
                "hold".into()
            } else {
                String::new()
            },
            store_writable: true,
            ..Default::default()
        };
        Ok(Response::new(
            crate::grpc::service::system::with_connections(status, &self.1),
        ))
    }

    async fn clear_faults(
        &self,
        req: Request<pb::ClearFaultsRequest>,
    ) -> Result<Response<pb::ClearFaultsResponse>, Status> {
        authorize_by(&self.0.cfg, &req)?;
        Ok(Response::new(pb::ClearFaultsResponse {
            cleared: self.0.clear_faults() as u32,
        }))
    }

    /// The arm's emergency stop: latched, and answered once the arm's standstill is
    /// confirmed. The TableStatus describes the arm: mode "arm", moving, faults.
    async fn emergency_stop(
        &self,
        _: Request<pb::EmergencyStopRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        let e = self.0.emergency_stop().await?;
        Ok(Response::new(pb::TableStatus {
            encoder_in: 0.0,
            mode: "arm".into(),
            ready: false,
            moving: !e.settled,
            homed: true,
            faults: self.0.latched_faults(),
            status_word: 0,
        }))
    }
}

fn table_lab() -> Status {
    Status::unavailable(
        "lab.kind = \"table\": the pose and the arm are served with [lab] kind = \"arm\" (this daemon's estimate is PositionService's)",
    )
}

fn arm_lab() -> Status {
    Status::unavailable(
        "lab.kind = \"arm\": the single-axis position is served with [lab] kind = \"table\" (this daemon's estimate is PoseService's)",
    )
}

#[tonic::async_trait]
impl pb::pose_service_server::PoseService for Api {
    type StreamPoseStream = BoxStream<pb::PoseBatch>;
    async fn stream_pose(
        &self,
        _: Request<pb::StreamPositionRequest>,
    ) -> Result<Response<Self::StreamPoseStream>, Status> {
        Err(table_lab())
    }
    type SubscribePoseStream = BoxStream<pb::PoseBatch>;
    async fn subscribe_pose(
        &self,
        _: Request<tonic::Streaming<pb::PositionDemand>>,
    ) -> Result<Response<Self::SubscribePoseStream>, Status> {
        Err(table_lab())
    }
    async fn get_pose(
        &self,
        _: Request<pb::GetPoseRequest>,
    ) -> Result<Response<pb::PoseSample>, Status> {
        Err(table_lab())
    }
}

#[tonic::async_trait]
impl pb::arm_service_server::ArmService for Api {
    async fn move_joints(
        &self,
        _: Request<pb::MoveJointsRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        Err(table_lab())
    }
    async fn move_linear(
        &self,
        _: Request<pb::MoveLinearRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        Err(table_lab())
    }
    async fn move_to_station(
        &self,
        _: Request<pb::MoveToStationRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        Err(table_lab())
    }
    async fn station_fix(
        &self,
        _: Request<pb::StationFixRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        Err(table_lab())
    }
    async fn stop(
        &self,
        _: Request<pb::ArmStopRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        Err(table_lab())
    }
    async fn get_arm_status(
        &self,
        _: Request<pb::GetArmStatusRequest>,
    ) -> Result<Response<pb::ArmStatus>, Status> {
        Err(table_lab())
    }
    type LeaseStream = BoxStream<pb::LeaseResponse>;
    async fn lease(
        &self,
        _: Request<tonic::Streaming<pb::LeaseRequest>>,
    ) -> Result<Response<Self::LeaseStream>, Status> {
        Err(table_lab())
    }
}

#[tonic::async_trait]
impl pb::position_service_server::PositionService for ArmApi {
    type StreamPositionStream = BoxStream<pb::PositionBatch>;
    async fn stream_position(
        &self,
        _: Request<pb::StreamPositionRequest>,
    ) -> Result<Response<Self::StreamPositionStream>, Status> {
        Err(arm_lab())
    }
    type SubscribePositionStream = BoxStream<pb::PositionBatch>;
    async fn subscribe_position(
        &self,
        _: Request<tonic::Streaming<pb::PositionDemand>>,
    ) -> Result<Response<Self::SubscribePositionStream>, Status> {
        Err(arm_lab())
    }
    type StreamDasSamplesStream = BoxStream<pb::DasSampleBatch>;
    async fn stream_das_samples(
        &self,
        _: Request<pb::StreamPositionRequest>,
    ) -> Result<Response<Self::StreamDasSamplesStream>, Status> {
        Err(arm_lab())
    }
    async fn get_position(
        &self,
        _: Request<pb::GetPositionRequest>,
    ) -> Result<Response<pb::PositionSample>, Status> {
        Err(arm_lab())
    }
    async fn zupt(
        &self,
        _: Request<pb::ZuptRequest>,
    ) -> Result<Response<pb::ZuptResponse>, Status> {
        Err(arm_lab())
    }
    async fn set_position(
        &self,
        _: Request<pb::SetPositionRequest>,
    ) -> Result<Response<pb::SetPositionResponse>, Status> {
        Err(arm_lab())
    }
}
