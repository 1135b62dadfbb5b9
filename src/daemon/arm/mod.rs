//! The daemon's arm lab (`[lab] kind = "arm"`, issue 23): the simulated six-joint arm
//! with its six-axis IMU, run live on the wall clock, its inertial pose served to
//! subscribers (`PoseService`) and its moves commanded under the table's safety rules
//! (`ArmService`, `SystemService/EmergencyStop`).
//!
//! Threads: the arm's real-time thread (`rt`: the lab itself, stepped one IMU sample
//! per period), the bridge task on the runtime (rtrb → broadcast and the latest pose,
//! woken by the thread's eventfd), and the RPCs' tasks.
//!
//! **Invariants:**
//! - The arm moves only by a trajectory `plan` checked against the workspace box,
//!   while no fault is latched, one move at a time, the arm settled before it.
//! - A move is owned by its call: when the call ends before the arm has settled
//!   (cancelled, deadline, client gone) the arm is stopped (`StopOnDrop`), and
//!   `owner-lost` is recorded. A `no_wait` move is owned by the lease it names
//!   (`safety::Lease`, the table's): the lease's end stops the arm. While a lease is
//!   held, every move names it.
//! - Every stop (Stop, EmergencyStop, an owner gone, shutdown) is one path,
//!   `stop_arm`, which answers only once a pose from after the stop shows the arm
//!   settled (every joint below the settle rate), or gives up after `STOP_CONFIRM_S`
//!   and latches `stop-unconfirmed`.
//! - A pose is served only while the loop runs and its newest sample is younger than
//!   `safety.watchdog_s` ([`ArmCore::latest_fresh`]).

mod plan;
pub mod rt;

pub use plan::{JOINT_PATH_CHECKS, Planner};
use rt::{ArmCmd, ArmRtParts};

use super::config::Config;
use super::safety::{FaultKind, FaultRecord, Faults, Lease};
use super::{CoreError, Health};
use crate::arm::{CartesianLimits, JointLimits, Joints, Trajectory, Workspace};
use crate::experiment::iso9283::run::{IsoParams, calibrated_lab};
use crate::sampler::{SamplerShared, Wakeup, WakeupListener};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, watch};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// How long a stop waits for the arm's standstill before it is declared unconfirmed.
pub const STOP_CONFIRM_S: f64 = 2.0;

/// A station fix needs the joint sensors within this of the station's reading, rad.
pub const AT_STATION_RAD: f64 = 1e-3;

/// What the arm is doing, as a pose reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PoseMotion {
    #[default]
    AtRest,
    Moving,
    /// A move the arm could not follow latched `arm-fault`; the arm holds.
    Fault,
}

/// One IMU sample's pose, as the real-time thread made it (the bridge sets `state`).
#[derive(Debug, Clone, Copy)]
pub struct PoseEstimate {
    pub sequence: u64,
    pub sample_time_s: f64,
    pub wall_time_unix_ns: i64,
    pub p_m: Vector3<f64>,
    pub q_nb: UnitQuaternion<f64>,
    pub v_m_s: Vector3<f64>,
    pub omega_b_rad_s: Vector3<f64>,
    /// Row-major 6×6 over (position, attitude), m² … rad².
    pub covariance: [f64; 36],
    pub joints_pose: Isometry3<f64>,
    pub true_pose: Isometry3<f64>,
    pub q_joint_rad: Joints,
    pub q_command_rad: Joints,
    /// The arm's controller: a trajectory runs or queued, or a joint still moves.
    pub moving: bool,
    /// No trajectory and every joint below the settle rate.
    pub settled: bool,
    /// Negative: none yet.
    pub since_zupt_s: f64,
    pub since_fix_s: f64,
    /// The loop's record of commands, by id: the last taken, stop, fix, refused fix,
    /// refused move; station fixes made; trajectory faults (each stopped the arm).
    pub last_cmd: u64,
    pub last_stop: u64,
    pub last_fix: u64,
    pub fix_refused: u64,
    pub move_refused: u64,
    pub fixes: u64,
    pub faults: u64,
    pub state: PoseMotion,
}

/// The stop path's record.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StopRecord {
    pub confirmed: u64,
    pub unconfirmed: u64,
    pub last_cause: String,
    pub last_confirmed_s: f64,
}

/// The daemon's status in arm mode (SystemService/GetStatus).
#[derive(Debug, Clone)]
pub struct ArmDaemonStatus {
    pub profile: String,
    pub rate_hz: f64,
    pub uptime_s: f64,
    pub samples: u64,
    pub overruns: u64,
    pub lost_samples: u64,
    /// p50, p99, p99.9, max; bounds (`SamplerShared::percentile_us`).
    pub period_error_us: [f64; 4],
    pub realtime_priority: bool,
    pub subscribers: u32,
    pub faults: Vec<FaultRecord>,
    pub health: Health,
    pub stops: StopRecord,
}

/// The real-time thread, handing back what it owned and the error that ended it.
type RtThread = std::thread::JoinHandle<(ArmRtParts, Option<String>)>;

/// The arm lab, live.
pub struct ArmCore {
    pub cfg: Config,
    pub planner: Planner,
    /// The joint sensors' reading at the station, and the droop calibrated there, m.
    pub station_q_rad: Joints,
    pub droop_m: f64,
    pub shared: Arc<SamplerShared>,
    pub sample_dt_s: f64,
    pub profile: String,
    tx: broadcast::Sender<PoseEstimate>,
    latest: watch::Sender<Option<PoseEstimate>>,
    commands: Mutex<rtrb::Producer<ArmCmd>>,
    /// The last command id pushed, and the last stop's (both under `commands`).
    ids: AtomicU64,
    last_stop_issued: AtomicU64,
    /// Set at shutdown before the final stop: no move is taken after it.
    closing: AtomicBool,
    faults: Mutex<Faults>,
    motion: tokio::sync::Mutex<()>,
    lease: Mutex<Lease>,
    stops: Mutex<StopRecord>,
    rt_stop: Arc<AtomicBool>,
    rt_thread: Mutex<Option<RtThread>>,
    pub subscribers: AtomicU32,
    started: Instant,
    pub shutdown: CancellationToken,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn unix_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

/// The ISO run's parameters for the daemon's arm (its lab is the ISO lab's).
pub fn lab_params(cfg: &Config) -> IsoParams {
    IsoParams {
        arm: cfg.arm.model.clone(),
        payload_kg: cfg.arm.payload_kg,
        seed: cfg.lab.seed,
        gyro: cfg.arm.gyro.clone(),
        chain: cfg.arm.chain.clone(),
        speed_mps: cfg.arm.max_speed_m_s,
        ..IsoParams::default()
    }
}

impl ArmCore {
    /// Builds the arm lab at the station (calibrated there: the detector's noise, the
    /// droop, a first station fix), starts its real-time thread and the bridge.
    pub async fn start(cfg: Config) -> anyhow::Result<Arc<Self>> {
        let p = lab_params(&cfg);
        let station = Vector3::from(cfg.arm.station_m);
        let (lab, droop_m) = tokio::task::spawn_blocking(move || calibrated_lab(&p, &station))
            .await?
            .map_err(|e| anyhow::anyhow!("arm.station_m = {:?}: {e}", cfg.arm.station_m))?;
        let station_q_rad = lab
            .station_joints_rad()
            .ok_or_else(|| anyhow::anyhow!("the arm lab calibrated no station"))?;
        let a = &cfg.arm;
        let planner = Planner {
            model: lab.sim().model().clone(),
            workspace: Workspace::new(a.workspace_min_m.into(), a.workspace_max_m.into())?,
            joint: JointLimits {
                max_speed_rad_s: [a.max_joint_speed_rad_s; 6],
                max_accel_rad_s2: [a.max_joint_accel_rad_s2; 6],
            },
            cartesian: CartesianLimits {
                max_speed_mps: a.max_speed_m_s,
                max_accel_mps2: a.max_accel_m_s2,
                ..CartesianLimits::default()
            },
        };
        let sample_dt_s = lab.imu().sample_dt_s();
        let profile = format!("imu-{}", cfg.arm.chain);
        let (cmd_tx, cmd_rx) = rtrb::RingBuffer::new(rt::COMMAND_RING);
        let (pose_tx, mut pose_rx) = rtrb::RingBuffer::new(rt::POSE_RING);
        let (ret_tx, mut ret_rx) = rtrb::RingBuffer::new(rt::RETIRED_RING);
        let wake = Arc::new(Wakeup::new()?);
        let listener = WakeupListener::new(wake.clone())?;
        let shared = Arc::new(SamplerShared::default());
        let rt_stop = Arc::new(AtomicBool::new(false));
        let parts = ArmRtParts {
            lab,
            commands: cmd_rx,
            poses: pose_tx,
            retired: ret_tx,
            wake,
        };
        let thread = {
            let (shared, stop, rtc) = (shared.clone(), rt_stop.clone(), cfg.rt.clone());
            std::thread::Builder::new()
                .name("iar-arm".into())
                .spawn(move || {
                    for w in crate::sampler::make_realtime(&rtc, &shared) {
                        tracing::warn!("{w}");
                    }
                    rt::run(parts, shared, stop)
                })?
        };
        let (tx, _) = broadcast::channel(cfg.stream.buffer_samples);
        let core = Arc::new(Self {
            planner,
            station_q_rad,
            droop_m,
            shared,
            sample_dt_s,
            profile,
            tx,
            latest: watch::Sender::new(None),
            commands: Mutex::new(cmd_tx),
            ids: AtomicU64::new(0),
            last_stop_issued: AtomicU64::new(0),
            closing: AtomicBool::new(false),
            faults: Mutex::new(Faults::default()),
            motion: tokio::sync::Mutex::new(()),
            lease: Mutex::new(Lease::default()),
            stops: Mutex::new(StopRecord::default()),
            rt_stop,
            rt_thread: Mutex::new(Some(thread)),
            subscribers: AtomicU32::new(0),
            started: Instant::now(),
            shutdown: CancellationToken::new(),
            cfg,
        });
        // The bridge: poses to subscribers and the latest, retired trajectories
        // freed, the loop's trajectory faults latched.
        {
            let core = core.clone();
            tokio::spawn(async move {
                let mut faults_seen = 0;
                loop {
                    tokio::select! {
                        _ = core.shutdown.cancelled() => break,
                        r = listener.rung() => if r.is_err() { break },
                    }
                    let mut last = None;
                    while let Ok(mut p) = pose_rx.pop() {
                        if p.faults > faults_seen {
                            faults_seen = p.faults;
                            lock(&core.faults).raise(
                                FaultKind::ArmFault,
                                "the arm could not follow its straight line (IK failed on the way): stopped where it was",
                                unix_s(),
                            );
                        }
                        let arm_fault = lock(&core.faults)
                            .latched()
                            .any(|r| r.kind == FaultKind::ArmFault);
                        p.state = if arm_fault {
                            PoseMotion::Fault
                        } else if p.moving {
                            PoseMotion::Moving
                        } else {
                            PoseMotion::AtRest
                        };
                        let _ = core.tx.send(p);
                        last = Some(p);
                    }
                    while ret_rx.pop().is_ok() {}
                    if last.is_some() {
                        core.latest.send_replace(last);
                    }
                }
            });
        }
        // A settled pose, so that the services start serving and a first move is
        // taken.
        let mut rx = core.latest.subscribe();
        tokio::time::timeout(
            Duration::from_secs(5),
            rx.wait_for(|p| p.is_some_and(|p| p.settled)),
        )
        .await
        .map_err(|_| anyhow::anyhow!("the arm's real-time loop gave no settled pose within 5 s"))?
        .map_err(|_| anyhow::anyhow!("the arm's bridge ended"))?;
        Ok(core)
    }

    pub fn subscribe(&self) -> broadcast::Receiver<PoseEstimate> {
        self.tx.subscribe()
    }

    /// The latest pose, if the loop runs and it is fresh.
    pub fn latest_fresh(&self) -> Result<PoseEstimate, CoreError> {
        if let Err(why) = self.health().position {
            return Err(CoreError::Unavailable(why));
        }
        (*self.latest.borrow()).ok_or_else(|| CoreError::Unavailable("no pose yet".into()))
    }

    pub fn health(&self) -> Health {
        let position = if !self.shared.running.load(Ordering::Relaxed) {
            Err("the arm's sampling loop is stopped".to_string())
        } else {
            match *self.latest.borrow() {
                None => Err("no pose yet".to_string()),
                Some(p) => {
                    let age_s = (unix_ns() - p.wall_time_unix_ns) as f64 * 1e-9;
                    if age_s > self.cfg.safety.watchdog_s {
                        Err(format!(
                            "the newest pose is {age_s:.3} s old (safety.watchdog_s = {} s)",
                            self.cfg.safety.watchdog_s
                        ))
                    } else {
                        Ok(())
                    }
                }
            }
        };
        let motion = match (&position, lock(&self.faults).check_motion()) {
            (Err(e), _) => Err(e.clone()),
            (Ok(()), Err(e)) => Err(e.to_string()),
            (Ok(()), Ok(())) => Ok(()),
        };
        Health { position, motion }
    }

    /// Pushes the command `make` builds with the next id, under the command lock, so
    /// ids reach the loop in order (a stop allocated after a move is applied after
    /// it).
    fn send(&self, make: impl FnOnce(u64) -> ArmCmd) -> Result<u64, CoreError> {
        let mut ring = lock(&self.commands);
        self.push_locked(&mut ring, make)
    }

    fn push_locked(
        &self,
        ring: &mut rtrb::Producer<ArmCmd>,
        make: impl FnOnce(u64) -> ArmCmd,
    ) -> Result<u64, CoreError> {
        let id = self.ids.load(Ordering::Relaxed) + 1;
        let c = make(id);
        let is_stop = matches!(c, ArmCmd::Stop { .. });
        ring.push(c).map_err(|_| {
            CoreError::Unavailable(
                "the arm's command ring is full: the real-time loop is not taking commands".into(),
            )
        })?;
        self.ids.store(id, Ordering::Relaxed);
        if is_stop {
            self.last_stop_issued.store(id, Ordering::Relaxed);
        }
        Ok(id)
    }

    /// A quintic joint move to `to` (6 angles, rad): waited for, or (`wait` false)
    /// under the lease `lease` names, answered once the arm has taken it.
    pub async fn move_joints(
        self: &Arc<Self>,
        to: Vec<f64>,
        wait: bool,
        lease: Option<&str>,
    ) -> Result<PoseEstimate, CoreError> {
        self.run_move(move |p, from| p.joints(from, &to), wait, lease)
            .await
    }

    /// A straight line of the flange to `to_m`, as [`ArmCore::move_joints`].
    pub async fn move_linear(
        self: &Arc<Self>,
        to_m: Vector3<f64>,
        wait: bool,
        lease: Option<&str>,
    ) -> Result<PoseEstimate, CoreError> {
        self.run_move(move |p, from| p.line(from, &to_m), wait, lease)
            .await
    }

    /// A joint move to the station, then a station fix there.
    pub async fn move_to_station(
        self: &Arc<Self>,
        lease: Option<&str>,
    ) -> Result<PoseEstimate, CoreError> {
        let q = self.station_q_rad.to_vec();
        self.move_joints(q, true, lease).await?;
        self.station_fix().await
    }

    /// Grants the arm's lease (`ttl_s` 0: `safety.lease_ttl_s`).
    pub fn lease_grant(self: &Arc<Self>, ttl_s: f64) -> Result<(String, Duration), CoreError> {
        let ttl = super::lease_ttl(&self.cfg, ttl_s)?;
        let now = std::time::Instant::now();
        let lapsed = lock(&self.lease).lapsed(now);
        if let Some(old) = lapsed {
            // Its watch ends it (and stops the arm) at its deadline; a grant that
            // finds it first ends it here, the stop commanded before the handover.
            self.lease_end(&old, Some("the lease lapsed (no heartbeat within its TTL)"));
        }
        let id = lock(&self.lease)
            .grant(ttl, now, super::lease_salt())
            .map_err(arm_lease_message)?;
        Ok((id, ttl))
    }

    pub fn lease_beat(&self, id: &str) -> bool {
        lock(&self.lease).beat(id, std::time::Instant::now())
    }

    pub fn lease_deadline(&self, id: &str) -> Option<Instant> {
        lock(&self.lease).deadline(id).map(Instant::from_std)
    }

    /// Ends `id`'s lease and stops the arm (a move that outlived its call has no owner
    /// any more); `lost`: why, when the holder did not release it.
    pub fn lease_end(self: &Arc<Self>, id: &str, lost: Option<&str>) {
        if lock(&self.lease).holder() != Some(id) {
            return;
        }
        let cause = match lost {
            Some(why) => {
                lock(&self.faults).raise(FaultKind::OwnerLost, why, unix_s());
                "owner-lost"
            }
            None => "the lease was released",
        };
        // The stop pushed and the lease released under the command lock, so no move
        // checked against this lease can be pushed after the stop (`run_move` checks
        // the lease and pushes under the same lock).
        let begun = {
            let mut ring = lock(&self.commands);
            lock(&self.stops).last_cause = cause.to_string();
            let r = self.push_locked(&mut ring, |id| ArmCmd::Stop { id });
            lock(&self.lease).release(id);
            let id = self.ids.load(Ordering::Relaxed);
            (id, Instant::now(), r.map(|_| ()))
        };
        let core = self.clone();
        tokio::spawn(async move {
            let _ = core.confirm_stop(begun, cause).await;
        });
    }

    async fn run_move(
        self: &Arc<Self>,
        plan: impl FnOnce(&Planner, &Joints) -> Result<Trajectory, CoreError>,
        wait: bool,
        lease: Option<&str>,
    ) -> Result<PoseEstimate, CoreError> {
        lock(&self.lease)
            .check(lease, !wait)
            .map_err(arm_lease_message)?;
        lock(&self.faults).check_motion()?;
        let _motion = self.motion.try_lock().map_err(|_| {
            CoreError::FailedPrecondition(
                "the arm is busy: another move runs (ArmService/Stop ends it)".into(),
            )
        })?;
        let now = self.latest_fresh()?;
        if !now.settled {
            return Err(CoreError::FailedPrecondition(
                "the arm has not settled since its last motion: wait for it, or Stop".into(),
            ));
        }
        let traj = plan(&self.planner, &now.q_command_rad)?;
        let limit = Duration::from_secs_f64(traj.duration_s() + 10.0);
        let mut rx = self.latest.subscribe();
        // Planning took time: the faults, the lease and shutdown are checked again
        // under the command lock, where every stop is pushed, and the move is pushed
        // there with the last stop issued; the loop refuses a move a later stop
        // overtook.
        let (id, stops0) = {
            let mut ring = lock(&self.commands);
            if self.closing.load(Ordering::Relaxed) {
                return Err(CoreError::Unavailable(
                    "the daemon is shutting down: the arm takes no more moves".into(),
                ));
            }
            lock(&self.faults).check_motion()?;
            lock(&self.lease)
                .check(lease, !wait)
                .map_err(arm_lease_message)?;
            let after_stop = self.last_stop_issued.load(Ordering::Relaxed);
            let id = self.push_locked(&mut ring, |id| ArmCmd::Move {
                id,
                traj,
                after_stop,
            })?;
            (id, after_stop)
        };
        let mut guard = StopOnDrop {
            core: Some(self.clone()),
        };
        let faults0 = now.faults;
        if !wait {
            // Taken (or refused) by the loop, then the lease owns it.
            let p = tokio::time::timeout(
                Duration::from_secs(2),
                rx.wait_for(|p| p.is_some_and(|p| p.last_cmd >= id)),
            )
            .await
            .map_err(|_| CoreError::Unavailable("the arm's loop took no move within 2 s".into()))?
            .map_err(|_| CoreError::Unavailable("the arm's bridge ended".into()))?;
            let p = (*p).expect("a pose");
            guard.core = None;
            if p.move_refused == id {
                return Err(CoreError::FailedPrecondition(
                    "the arm refused the move: its command had moved on since it was planned"
                        .into(),
                ));
            }
            return Ok(p);
        }
        let done = tokio::time::timeout(
            limit,
            rx.wait_for(|p| {
                p.is_some_and(|p| {
                    p.last_cmd >= id
                        && (p.move_refused == id
                            || p.last_stop > stops0
                            || p.faults > faults0
                            || p.settled)
                })
            }),
        )
        .await;
        let p = match done {
            Ok(Ok(p)) => (*p).expect("the predicate saw a pose"),
            Ok(Err(_)) => return Err(CoreError::Unavailable("the arm's bridge ended".into())),
            // Stopped here, as the move's own failure (the guard would call it a lost
            // owner).
            Err(_) => {
                guard.core = None;
                let begun = self.begin_stop("move-timeout");
                let core = self.clone();
                tokio::spawn(async move {
                    let _ = core.confirm_stop(begun, "move-timeout").await;
                });
                return Err(CoreError::DeadlineExceeded(format!(
                    "the arm had not settled {:.1} s after its move began: stopped",
                    limit.as_secs_f64()
                )));
            }
        };
        guard.core = None;
        if p.move_refused == id {
            return Err(CoreError::FailedPrecondition(
                "the arm refused the move: a stop came first, or its command had moved on since it was planned".into(),
            ));
        }
        if p.last_stop > stops0 {
            let cause = lock(&self.stops).last_cause.clone();
            return Err(CoreError::Aborted(format!(
                "the move was stopped ({cause})"
            )));
        }
        if p.faults > faults0 {
            return Err(CoreError::Aborted(
                "the arm could not follow the move and was stopped (arm-fault)".into(),
            ));
        }
        Ok(p)
    }

    /// A station fix: the arm settled at the station.
    pub async fn station_fix(&self) -> Result<PoseEstimate, CoreError> {
        let now = self.latest_fresh()?;
        let off = (0..6)
            .map(|i| (now.q_joint_rad[i] - self.station_q_rad[i]).abs())
            .fold(0.0, f64::max);
        if !now.settled || off > AT_STATION_RAD {
            return Err(CoreError::FailedPrecondition(format!(
                "a station fix needs the arm settled at the station (its joints within {AT_STATION_RAD} rad of it): {} and {off:.2e} rad away; MoveToStation first",
                if now.settled { "settled" } else { "moving" }
            )));
        }
        let mut rx = self.latest.subscribe();
        let id = self.send(|id| ArmCmd::Fix { id })?;
        let p = tokio::time::timeout(
            Duration::from_secs(2),
            rx.wait_for(|p| p.is_some_and(|p| p.last_cmd >= id)),
        )
        .await
        .map_err(|_| CoreError::Unavailable("the arm's loop took no fix within 2 s".into()))?
        .map_err(|_| CoreError::Unavailable("the arm's bridge ended".into()))?;
        let p = (*p).expect("a pose");
        if p.fix_refused == id {
            return Err(CoreError::FailedPrecondition(
                "the station fix was refused: the arm moved before it was taken".into(),
            ));
        }
        Ok(p)
    }

    /// The one stop path: commands the stop and answers once a later pose shows the
    /// arm settled (or after `STOP_CONFIRM_S`, unconfirmed, latching
    /// `stop-unconfirmed`).
    pub async fn stop_arm(&self, cause: &str) -> Result<PoseEstimate, CoreError> {
        let begun = self.begin_stop(cause);
        self.confirm_stop(begun, cause).await
    }

    /// The stop commanded (synchronous: a ring push), for `confirm_stop`.
    fn begin_stop(&self, cause: &str) -> (u64, Instant, Result<(), CoreError>) {
        let mut ring = lock(&self.commands);
        lock(&self.stops).last_cause = cause.to_string();
        let r = self.push_locked(&mut ring, |id| ArmCmd::Stop { id });
        // A push that failed leaves the id where it was: wait for a stop after it.
        let id = match &r {
            Ok(id) => *id,
            Err(_) => self.ids.load(Ordering::Relaxed) + 1,
        };
        (id, Instant::now(), r.map(|_| ()))
    }

    async fn confirm_stop(
        &self,
        (id, t0, sent): (u64, Instant, Result<(), CoreError>),
        cause: &str,
    ) -> Result<PoseEstimate, CoreError> {
        let mut rx = self.latest.subscribe();
        let confirmed = match sent {
            Err(_) => None,
            Ok(()) => tokio::time::timeout(
                Duration::from_secs_f64(STOP_CONFIRM_S),
                rx.wait_for(|p| p.is_some_and(|p| p.last_stop >= id && p.settled)),
            )
            .await
            .ok()
            .and_then(|r| r.ok().map(|p| (*p).expect("a pose"))),
        };
        let mut s = lock(&self.stops);
        match confirmed {
            Some(p) => {
                s.confirmed += 1;
                s.last_confirmed_s = t0.elapsed().as_secs_f64();
                Ok(p)
            }
            None => {
                s.unconfirmed += 1;
                drop(s);
                lock(&self.faults).raise(
                    FaultKind::StopUnconfirmed,
                    format!("{cause}: the arm's standstill was not seen within {STOP_CONFIRM_S} s"),
                    unix_s(),
                );
                Err(CoreError::DeadlineExceeded(format!(
                    "the arm's standstill was not confirmed within {STOP_CONFIRM_S} s"
                )))
            }
        }
    }

    /// Latches `emergency-stop` and stops the arm.
    pub async fn emergency_stop(&self) -> Result<PoseEstimate, CoreError> {
        lock(&self.faults).raise(
            FaultKind::EmergencyStop,
            "SystemService/EmergencyStop",
            unix_s(),
        );
        self.stop_arm("emergency-stop").await
    }

    pub fn clear_faults(&self) -> usize {
        lock(&self.faults).clear()
    }

    pub fn fault_records(&self) -> Vec<FaultRecord> {
        lock(&self.faults).records().to_vec()
    }

    pub fn latched_faults(&self) -> Vec<String> {
        lock(&self.faults)
            .latched()
            .map(|r| r.kind.name().to_string())
            .collect()
    }

    pub fn status(&self) -> ArmDaemonStatus {
        let s = &self.shared;
        ArmDaemonStatus {
            profile: self.profile.clone(),
            rate_hz: 1.0 / self.sample_dt_s,
            uptime_s: self.started.elapsed().as_secs_f64(),
            samples: s.samples.load(Ordering::Relaxed),
            overruns: s.overruns.load(Ordering::Relaxed),
            lost_samples: s.lost_samples.load(Ordering::Relaxed),
            period_error_us: [
                s.percentile_us(0.5),
                s.percentile_us(0.99),
                s.percentile_us(0.999),
                s.max_error_ns.load(Ordering::Relaxed) as f64 / 1e3,
            ],
            realtime_priority: s.realtime_priority.load(Ordering::Relaxed),
            subscribers: self.subscribers.load(Ordering::Relaxed),
            faults: self.fault_records(),
            health: self.health(),
            stops: lock(&self.stops).clone(),
        }
    }

    /// Shutdown: the arm stopped (and confirmed), then the real-time thread ended.
    pub async fn stop(&self) {
        // No move is taken from here on (checked where moves are pushed), so the stop
        // below is the last command the arm gets.
        {
            let _ring = lock(&self.commands);
            self.closing.store(true, Ordering::Relaxed);
        }
        match self.stop_arm("shutdown").await {
            Ok(_) => tracing::info!(
                confirmed_s = lock(&self.stops).last_confirmed_s,
                "the arm's standstill confirmed"
            ),
            Err(e) => tracing::error!("shutdown: {e}"),
        }
        self.shutdown.cancel();
        self.rt_stop.store(true, Ordering::Relaxed);
        let t = lock(&self.rt_thread).take();
        if let Some(t) = t {
            let _ = tokio::task::spawn_blocking(move || t.join()).await;
        }
    }
}

/// The table's lease messages, for the arm.
fn arm_lease_message(e: CoreError) -> CoreError {
    match e {
        CoreError::FailedPrecondition(m) => CoreError::FailedPrecondition(
            m.replace("the table", "the arm")
                .replace("TableService/Lease", "ArmService/Lease"),
        ),
        e => e,
    }
}

/// Stops the arm if dropped armed: a waiting move's future is dropped when its call
/// is cancelled, its deadline passes or its client goes away.
struct StopOnDrop {
    core: Option<Arc<ArmCore>>,
}

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        let Some(core) = self.core.take() else {
            return;
        };
        lock(&core.faults).raise(
            FaultKind::OwnerLost,
            "a move's call ended before the arm settled (cancelled, past its deadline, or its client gone): the arm was stopped",
            unix_s(),
        );
        // Commanded now; confirmed (and recorded) on the runtime.
        let begun = core.begin_stop("owner-lost");
        if let Ok(h) = tokio::runtime::Handle::try_current() {
            h.spawn(async move {
                let _ = core.confirm_stop(begun, "owner-lost").await;
            });
        }
    }
}
