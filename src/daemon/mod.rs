//! iard's domain core and life cycle: the simulated lab (or the hardware), the
//! sampling thread, the bridge from it to subscribers, the table, calibration, and
//! shutdown. The gRPC layer (`grpc::service`) converts messages and calls in here.
//!
//! Threads: the sampling thread (real-time, `sampler`), a bridge thread (rtrb →
//! tokio broadcast/watch; completes pending ZUPT/SetPosition requests), the table
//! driver's worker thread (`AsyncTable`), the table simulator's thread (simulated lab),
//! and the tokio runtime.

pub mod config;
pub mod experiments;
pub mod rig;
pub mod safety;
pub mod state;
pub mod tls;

use crate::das::{AdcPhase, AdcReadback, Das, DasErrorKind, DasInfo};
use crate::dsp::Method;
use crate::engine::{Compensation, Engine, EngineCommand, EngineConfig, Estimate, Event};
use crate::lab::{self, LabConfig, SimLab};
use crate::sampler::{Sampler, SamplerParts, SamplerShared};
use crate::table::driver::{
    AsyncTable, DriverConfig, STANDARD_MOVE, Table, TableError, parse_contour,
};
use crate::table::protocol::{AXIS_ADDRESS, Command, Frame, Status};
use crate::table::transport::{SerialSettings, open_serial};
use config::Config;
use safety::{FaultKind, FaultRecord, Faults, Lease};
use state::{PersistedState, StateStore};
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, oneshot, watch};
use tokio_util::sync::CancellationToken;

/// What can go wrong in a request, mapped to one gRPC status each.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CoreError {
    #[error("invalid {field} = {value}: {reason}")]
    InvalidArgument {
        field: &'static str,
        value: String,
        reason: String,
    },
    #[error("{0}")]
    FailedPrecondition(String),
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    DeadlineExceeded(String),
    #[error("{0}")]
    NotFound(String),
    /// The motion was stopped by a fault while the call waited for it.
    #[error("{0}")]
    Aborted(String),
    #[error("{field} = {value} is out of range: {reason}")]
    OutOfRange {
        field: &'static str,
        value: String,
        reason: String,
    },
}

/// The longest contour string a request may carry (≈ 6500 frames).
pub const MAX_CONTOUR_CHARS: usize = 65_536;

/// At most this much of a caller's value is quoted back in an error.
pub const QUOTE_MAX_CHARS: usize = 64;

/// A value as quoted in an error: its first [`QUOTE_MAX_CHARS`] characters, with the
/// total length when cut.
pub fn clip(value: &str) -> String {
    clip_to(value, QUOTE_MAX_CHARS)
}

fn clip_to(value: &str, max_chars: usize) -> String {
    match value.char_indices().nth(max_chars) {
        None => value.to_string(),
        Some((i, _)) => format!("{}… ({} bytes)", &value[..i], value.len()),
    }
}

pub fn invalid(field: &'static str, value: impl ToString, reason: impl Into<String>) -> CoreError {
    CoreError::InvalidArgument {
        field,
        value: clip(&value.to_string()),
        // A reason may quote the value too (a parser's message).
        reason: clip_to(&reason.into(), 4 * QUOTE_MAX_CHARS),
    }
}

impl From<TableError> for CoreError {
    fn from(e: TableError) -> Self {
        match e {
            TableError::Command(c) => invalid("command", "", c.to_string()),
            other => CoreError::Unavailable(format!("table: {other}")),
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Table status as the API reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableReport {
    pub encoder_in: f64,
    pub status: Status,
}

/// A progress report from accelerometer calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationStep {
    pub step: &'static str,
    pub fraction: f64,
    pub encoder_distance_in: f64,
    pub computed_distance_in: f64,
    pub result: Option<PersistedState>,
}

pub struct Core {
    pub cfg: Config,
    table: AsyncTable,
    /// Held while a calibration drives the table; motion RPCs then fail fast.
    table_busy: Arc<tokio::sync::Mutex<()>>,
    /// The experiment run store (state_dir/experiments.sqlite).
    experiments: Arc<crate::experiment::store::Store>,
    running_set: Mutex<Option<experiments::RunningSet>>,
    commands: Mutex<rtrb::Producer<EngineCommand>>,
    next_id: AtomicU64,
    pending: Arc<Mutex<HashMap<u64, oneshot::Sender<Event>>>>,
    latest: watch::Receiver<Option<Estimate>>,
    stream: broadcast::Sender<Estimate>,
    pub shared: Arc<SamplerShared>,
    encoder_bits: Arc<AtomicU64>,
    sampler: tokio::sync::Mutex<Option<Sampler>>,
    store: StateStore,
    persisted: Mutex<PersistedState>,
    das_info: Mutex<DasInfo>,
    pub subscribers: AtomicU32,
    started: Instant,
    pub shutdown: CancellationToken,
    bridge_stop: Arc<AtomicBool>,
    bridge: Mutex<Option<std::thread::JoinHandle<()>>>,
    lab: Mutex<Option<SimLab>>,
    faults: Mutex<Faults>,
    lease: Mutex<Lease>,
    /// The table answered the last poll (cleared while the driver cannot reach it).
    link_up: AtomicBool,
    link_stats: Arc<crate::table::driver::LinkStats>,
    /// The last status word seen, for fault edges.
    last_status: Mutex<Option<Status>>,
    /// Counted by the bridge: samples that saturated, and degraded episodes.
    saturated_samples: Arc<AtomicU64>,
    degraded_episodes: Arc<AtomicU64>,
}

/// Aborts the table if dropped armed: a waiting motion RPC's future is dropped when
/// its call is cancelled, its deadline passes or its client disconnects.
struct OwnerGuard<'a> {
    core: &'a Core,
    armed: bool,
}

impl Drop for OwnerGuard<'_> {
    fn drop(&mut self) {
        if self.armed {
            self.core.abort_detached(
                FaultKind::OwnerLost,
                "the motion's call ended before the move did (cancelled, deadline or disconnect)",
            );
        }
    }
}

impl Core {
    /// Seconds since the Unix epoch, for fault records.
    fn now_unix_s() -> f64 {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64())
    }

    /// Records a fault episode (logged once per episode).
    pub fn raise(&self, kind: FaultKind, cause: impl Into<String>) {
        let cause = cause.into();
        tracing::warn!(fault = kind.name(), latched = kind.latches(), "{cause}");
        lock(&self.faults).raise(kind, cause, Self::now_unix_s());
    }

    pub fn fault_records(&self) -> Vec<FaultRecord> {
        lock(&self.faults).records().to_vec()
    }

    /// SystemService/ClearFaults: unlatches every fault; returns how many were.
    pub fn clear_faults(&self) -> usize {
        let n = lock(&self.faults).clear();
        tracing::info!("{n} latched faults cleared");
        n
    }

    /// Stops the table without waiting (from a drop guard or a monitor), and records why.
    pub fn abort_detached(&self, kind: FaultKind, cause: &str) {
        self.table.abort_now();
        self.raise(kind, cause);
    }

    /// SystemService/EmergencyStop: abort now, latch, then report the table.
    pub async fn emergency_stop(&self) -> Result<TableReport, CoreError> {
        self.abort_detached(FaultKind::EmergencyStop, "emergency stop requested");
        self.table_report().await
    }

    /// Whether health may say SERVING: sampling and the table answering.
    pub fn serving(&self) -> bool {
        self.shared.running.load(Ordering::Relaxed) && self.link_up.load(Ordering::Relaxed)
    }

    pub fn link_up(&self) -> bool {
        self.link_up.load(Ordering::Relaxed)
    }

    pub fn link_resyncs(&self) -> u64 {
        self.link_stats.resyncs.load(Ordering::Relaxed)
    }

    /// The lab's fault switches (simulated lab only).
    pub fn lab_faults(&self) -> Option<Arc<crate::lab::faults::LabFaults>> {
        lock(&self.lab).as_ref().map(|l| l.faults.clone())
    }

    /// May a request naming `lease` move the table? Latched faults and another
    /// client's lease refuse it; `outlives_call` (no_wait) needs the lease itself.
    pub fn motion_permitted(
        &self,
        lease: Option<&str>,
        outlives_call: bool,
    ) -> Result<(), CoreError> {
        lock(&self.faults).check_motion()?;
        lock(&self.lease).check(lease, outlives_call)
    }

    /// TableService/Lease: grants the lease (`ttl_s` 0: the configured TTL).
    pub fn lease_grant(&self, ttl_s: f64) -> Result<(String, Duration), CoreError> {
        let ttl_s = if ttl_s == 0.0 {
            self.cfg.lease_ttl_s
        } else {
            ttl_s
        };
        if !(ttl_s.is_finite() && (0.05..=60.0).contains(&ttl_s)) {
            return Err(invalid(
                "ttl_s",
                ttl_s,
                "must be 0 (the configured TTL) or in [0.05, 60] s",
            ));
        }
        let ttl = Duration::from_secs_f64(ttl_s);
        let salt = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64)
            ^ self.next_id.fetch_add(1, Ordering::Relaxed).rotate_left(32);
        let id = lock(&self.lease).grant(ttl, Instant::now(), salt)?;
        Ok((id, ttl))
    }

    pub fn lease_beat(&self, id: &str) -> bool {
        lock(&self.lease).beat(id, Instant::now())
    }

    pub fn lease_deadline(&self, id: &str) -> Option<Instant> {
        lock(&self.lease).deadline(id)
    }

    /// Ends `id`'s lease and stops the table: motion that outlived its call has no
    /// owner any more. `lost`: why, when the holder did not release it.
    pub fn lease_end(&self, id: &str, lost: Option<&str>) {
        if lock(&self.lease).release(id) {
            match lost {
                Some(cause) => self.abort_detached(FaultKind::OwnerLost, cause),
                None => self.table.abort_now(),
            }
        }
    }

    /// Rising edges of the table's fault bits become fault records.
    fn observe_status(&self, s: Status) {
        self.shared.zv.set_table_moving(s.moving());
        let prev = lock(&self.last_status).replace(s);
        let was = |bit: u16| prev.is_some_and(|p| p.has(bit));
        let limit = Status::POS_LIMIT | Status::NEG_LIMIT;
        if s.0 & limit != 0 && !(was(Status::POS_LIMIT) || was(Status::NEG_LIMIT)) {
            let side = if s.has(Status::POS_LIMIT) { "+" } else { "-" };
            self.raise(
                FaultKind::LimitSwitch,
                format!("the table hit its {side}limit switch"),
            );
        }
        if s.has(Status::COMMAND_ERROR) && !was(Status::COMMAND_ERROR) {
            self.raise(
                FaultKind::TableFault,
                "the controller reported a command error",
            );
        }
        if prev.is_some_and(|p| p.has(Status::HOMED)) && !s.has(Status::HOMED) {
            self.abort_detached(
                FaultKind::TableFault,
                "the controller lost its homing (a controller reset?): home the table again",
            );
        }
    }

    pub fn simulated(&self) -> bool {
        self.cfg.hardware.is_none()
    }

    pub fn uptime_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    pub fn latest(&self) -> Option<Estimate> {
        *self.latest.borrow()
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Estimate> {
        self.stream.subscribe()
    }

    pub fn das_info(&self) -> DasInfo {
        lock(&self.das_info).clone()
    }

    pub fn calibration(&self) -> PersistedState {
        lock(&self.persisted).clone()
    }

    pub fn table_path(&self) -> String {
        match &self.cfg.hardware {
            Some(h) => h.table_port.clone(),
            None => lock(&self.lab)
                .as_ref()
                .map(|l| l.table_path.clone())
                .unwrap_or_default(),
        }
    }

    fn persist(&self, f: impl FnOnce(&mut PersistedState)) -> Result<PersistedState, CoreError> {
        let mut p = lock(&self.persisted);
        f(&mut p);
        self.store.save(&p).map_err(CoreError::Unavailable)?;
        Ok(p.clone())
    }

    /// Sends a command to the sampling thread and waits for its event.
    async fn engine_call(
        &self,
        make: impl FnOnce(u64) -> EngineCommand,
        timeout: Duration,
    ) -> Result<Event, CoreError> {
        if !self.shared.running.load(Ordering::Relaxed) {
            return Err(CoreError::Unavailable(
                "the sampling loop is not running".into(),
            ));
        }
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = oneshot::channel();
        lock(&self.pending).insert(id, tx);
        if lock(&self.commands).push(make(id)).is_err() {
            lock(&self.pending).remove(&id);
            return Err(CoreError::Unavailable(
                "the sampling thread's command queue is full".into(),
            ));
        }
        match tokio::time::timeout(timeout, rx).await {
            Ok(Ok(ev)) => Ok(ev),
            _ => {
                lock(&self.pending).remove(&id);
                Err(CoreError::DeadlineExceeded(
                    "the sampling thread did not answer in time".into(),
                ))
            }
        }
    }

    fn engine_send(&self, c: EngineCommand) -> Result<(), CoreError> {
        lock(&self.commands).push(c).map_err(|_| {
            CoreError::Unavailable("the sampling thread's command queue is full".into())
        })
    }

    /// ZUPT: `samples` = 0 takes the configured count. Returns (bias, correction, n).
    pub async fn zupt(&self, samples: u32) -> Result<(f64, f64, u32), CoreError> {
        let r = self.zupt_unsaved(samples).await?;
        self.persist(|p| p.compensation.bias_g = r.0)?;
        Ok(r)
    }

    /// A ZUPT in the engine only (start-up alignment, experiments): the bias is used
    /// but not persisted. `samples` = 0 takes the configured count. Returns (bias,
    /// correction, n).
    pub async fn zupt_unsaved(&self, samples: u32) -> Result<(f64, f64, u32), CoreError> {
        if samples > 1_000_000 {
            return Err(invalid("samples", samples, "at most 1000000"));
        }
        let n = if samples == 0 {
            self.cfg.zupt_samples
        } else {
            samples
        };
        let rate = self.das_info().rate_hz.max(1.0);
        let t = Duration::from_secs_f64(n as f64 / rate + 5.0);
        match self
            .engine_call(|id| EngineCommand::Zupt { id, samples: n }, t)
            .await?
        {
            Event::ZuptDone {
                bias_g,
                correction_in,
                samples,
                ..
            } => Ok((bias_g, correction_in, samples)),
            other => Err(CoreError::Unavailable(format!(
                "unexpected reply {other:?}"
            ))),
        }
    }

    pub async fn set_position(&self, position_in: f64) -> Result<(), CoreError> {
        if !position_in.is_finite() {
            return Err(invalid("position_in", position_in, "must be finite"));
        }
        self.engine_call(
            |id| EngineCommand::SetPosition { id, position_in },
            Duration::from_secs(5),
        )
        .await
        .map(|_| ())
    }

    pub fn set_method(&self, name: &str) -> Result<PersistedState, CoreError> {
        let m = Method::from_name(name).ok_or_else(|| {
            invalid("method", format!("{name:?}"), "use trapezoidal, adams-moulton-3 (simpson), simpson-1-3 or adams-bashforth-listing")
        })?;
        self.engine_send(EngineCommand::SetMethod(m))?;
        self.persist(|p| p.method = m.name().to_string())
    }

    /// Stops the sampling thread, runs `f` on what it owned, and restarts it.
    async fn with_sampler_stopped<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut SamplerParts) -> Result<R, CoreError> + Send + 'static,
    ) -> Result<R, CoreError> {
        let mut guard = self.sampler.lock().await;
        let Some(s) = guard.take() else {
            return Err(CoreError::Unavailable(
                "the sampling loop is not running".into(),
            ));
        };
        let shared = self.shared.clone();
        let rt = self.cfg.rt.clone();
        let (result, restarted) = tokio::task::spawn_blocking(move || {
            let (mut parts, _) = s.stop();
            let r = f(&mut parts);
            let s = Sampler::spawn(parts, shared, rt);
            (r, s)
        })
        .await
        .map_err(|e| CoreError::Unavailable(format!("sampler task: {e}")))?;
        let restarted = restarted
            .map_err(|e| CoreError::Unavailable(format!("restarting the sampling thread: {e}")))?;
        // Answer once sampling has resumed (the converters' start-up takes a while).
        let deadline = Instant::now() + Duration::from_secs(10);
        while !self.shared.running.load(Ordering::Relaxed)
            && !restarted.finished()
            && Instant::now() < deadline
        {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        *guard = Some(restarted);
        result
    }

    pub async fn set_rate(&self, rate_hz: f64) -> Result<f64, CoreError> {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(invalid("rate_hz", rate_hz, "must be a positive number"));
        }
        // Refuse what the DAS cannot do before stopping anything.
        if let Some(reason) = self.rate_problem(rate_hz) {
            return Err(invalid("rate_hz", rate_hz, reason));
        }
        let old = self.das_info().rate_hz;
        let (actual, info) = self
            .with_sampler_stopped(move |p| match p.das.configure(rate_hz) {
                Ok(actual) => {
                    p.engine.set_rate(actual);
                    Ok((actual, p.das.info()))
                }
                Err(e) => {
                    // Back to the rate that worked.
                    let _ = p.das.configure(old);
                    Err(invalid("rate_hz", rate_hz, e.message))
                }
            })
            .await?;
        *lock(&self.das_info) = info;
        self.persist(|p| p.rate_hz = actual)?;
        Ok(actual)
    }

    fn rate_problem(&self, rate_hz: f64) -> Option<String> {
        let r = match self.cfg.das {
            crate::lab::DasProfile::Modern => crate::das::modern::check_rate(rate_hz),
            crate::lab::DasProfile::Ad1170 => crate::das::ad1170::driver::check_rate(rate_hz),
        };
        r.err().map(|e| e.message)
    }

    pub async fn calibrate_adc(
        &self,
        phase: AdcPhase,
        input_v: Option<f64>,
        save: bool,
    ) -> Result<AdcReadback, CoreError> {
        if let Some(v) = input_v {
            if !(v.is_finite() && v.abs() <= 6.0) {
                return Err(invalid("input_v", v, "must be within the converter's ±6 V"));
            }
        }
        self.with_sampler_stopped(move |p| {
            p.das
                .calibrate_adc(phase, input_v, save)
                .map_err(|e| match e.kind {
                    DasErrorKind::InvalidConfiguration => CoreError::FailedPrecondition(e.message),
                    _ => CoreError::Unavailable(e.message),
                })
        })
        .await
    }

    /// Times the simulated accelerometer held a stale table acceleration (0 on hardware).
    pub fn trajectory_underruns(&self) -> u64 {
        lock(&self.lab)
            .as_ref()
            .map_or(0, |l| l.underruns.load(Ordering::Relaxed))
    }

    fn table_guard(&self) -> Result<tokio::sync::MutexGuard<'_, ()>, CoreError> {
        self.table_busy.try_lock().map_err(|_| {
            CoreError::FailedPrecondition(
                "the table is busy (a calibration or an experiment)".into(),
            )
        })
    }

    /// Polls the table until the move ends; aborts it on a timeout.
    async fn wait_table(&self) -> Result<Status, CoreError> {
        let deadline = Instant::now() + Duration::from_secs_f64(self.cfg.move_timeout_s);
        loop {
            let s = self.table.status().await?;
            self.observe_status(s);
            if s.fault() {
                return Err(CoreError::Unavailable(format!("table fault: {s:?}")));
            }
            if s.ready() && !s.moving() {
                return Ok(s);
            }
            if Instant::now() > deadline || self.shutdown.is_cancelled() {
                let _ = self.table.send(vec![Command::AbortX]).await;
                return Err(CoreError::DeadlineExceeded(
                    "the move did not finish; the table was stopped".into(),
                ));
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    pub async fn table_report(&self) -> Result<TableReport, CoreError> {
        let status = self.table.status().await?;
        self.observe_status(status);
        let encoder_in = self.table.position_in().await?;
        self.encoder_bits
            .store(encoder_in.to_bits(), Ordering::Relaxed);
        Ok(TableReport { encoder_in, status })
    }

    /// A motion RPC: refused while the table is busy, a fault is latched or another
    /// client holds the lease; a waiting call owns its motion (the table is stopped if
    /// the call goes away first).
    async fn table_move(
        &self,
        cmds: Vec<Command>,
        wait: bool,
        lease: Option<&str>,
    ) -> Result<TableReport, CoreError> {
        let _g = self.table_guard()?;
        self.motion_permitted(lease, !wait)?;
        let mut owner = OwnerGuard {
            core: self,
            armed: wait,
        };
        let before = lock(&self.faults).latch_count();
        let r = self.run_move(cmds, wait).await;
        owner.armed = false;
        // A fault that latched meanwhile stopped the table: the move did not complete.
        let faults = lock(&self.faults);
        if wait && faults.latch_count() != before {
            let why: Vec<String> = faults
                .latched()
                .map(|f| format!("{} ({})", f.kind.name(), f.cause))
                .collect();
            return Err(CoreError::Aborted(format!(
                "the move was stopped by a fault: {}",
                why.join(", ")
            )));
        }
        r
    }

    /// The encoder now, for limits relative to it.
    async fn here_in(&self) -> Result<f64, CoreError> {
        Ok(self.table.position_in().await?)
    }

    async fn run_move(&self, cmds: Vec<Command>, wait: bool) -> Result<TableReport, CoreError> {
        self.table.send(cmds).await?;
        if wait {
            self.wait_table().await?;
        }
        self.table_report().await
    }

    fn counts(field: &'static str, inches: f64) -> Result<i32, CoreError> {
        crate::table::units::command_counts(inches).ok_or_else(|| {
            invalid(
                field,
                inches,
                "must be finite and within ±156 in (seven digits of counts)",
            )
        })
    }

    pub async fn home(&self, wait: bool, lease: Option<&str>) -> Result<TableReport, CoreError> {
        self.table_move(vec![Command::Home], wait, lease).await
    }

    pub async fn move_absolute(
        &self,
        position_in: f64,
        wait: bool,
        lease: Option<&str>,
    ) -> Result<TableReport, CoreError> {
        let c = Self::counts("position_in", position_in)?;
        self.cfg.limits.check_target("position_in", position_in)?;
        self.table_move(vec![Command::Absolute(c)], wait, lease)
            .await
    }

    pub async fn move_incremental(
        &self,
        distance_in: f64,
        wait: bool,
        lease: Option<&str>,
    ) -> Result<TableReport, CoreError> {
        let c = Self::counts("distance_in", distance_in)?;
        let here = self.here_in().await?;
        self.cfg
            .limits
            .check_target("distance_in", here + distance_in)?;
        self.table_move(vec![Command::Incremental(c)], wait, lease)
            .await
    }

    pub async fn contour(
        &self,
        frames: &str,
        wait: bool,
        lease: Option<&str>,
    ) -> Result<TableReport, CoreError> {
        if frames.len() > MAX_CONTOUR_CHARS {
            return Err(invalid(
                "frames",
                frames,
                format!("{} characters; at most {MAX_CONTOUR_CHARS}", frames.len()),
            ));
        }
        let f = parse_contour(frames)
            .map_err(|e| invalid("frames", format!("{frames:?}"), e.to_string()))?;
        if f.is_empty() {
            return Err(invalid("frames", format!("{frames:?}"), "no frames"));
        }
        let here = self.here_in().await?;
        self.cfg.limits.check_contour(here, &f)?;
        self.table_move(vec![Command::Contour(f), Command::Interpolate], wait, lease)
            .await
    }

    /// Abort is never refused: it stops the table whoever is driving it.
    pub async fn abort(&self) -> Result<TableReport, CoreError> {
        self.table.send(vec![Command::AbortX]).await?;
        self.table_report().await
    }

    /// The listing's calibrate_QA2000, reporting each step.
    pub async fn calibrate_accelerometer(
        &self,
        zupt_samples: u32,
        progress: &tokio::sync::mpsc::Sender<CalibrationStep>,
    ) -> Result<PersistedState, CoreError> {
        let _g = self.table_guard()?;
        // The calibration owns its motion: dropped mid-way (its client gone), it stops
        // the table.
        let mut owner = OwnerGuard {
            core: self,
            armed: true,
        };
        let r = self.calibration_procedure(zupt_samples, progress).await;
        owner.armed = false;
        r
    }

    async fn calibration_procedure(
        &self,
        zupt_samples: u32,
        progress: &tokio::sync::mpsc::Sender<CalibrationStep>,
    ) -> Result<PersistedState, CoreError> {
        let say = |step, fraction, e, c, result| {
            let _ = progress.try_send(CalibrationStep {
                step,
                fraction,
                encoder_distance_in: e,
                computed_distance_in: c,
                result,
            });
        };
        say("back to the start (A5.)", 0.0, 0.0, 0.0, None);
        self.run_move(vec![Command::Absolute(5)], true).await?;
        say("settling", 0.2, 0.0, 0.0, None);
        tokio::time::sleep(Duration::from_secs(1)).await;
        say("zero-velocity update", 0.35, 0.0, 0.0, None);
        let (bias_g, _, _) = self.zupt(zupt_samples).await?;
        let p0 = self.table_report().await?.encoder_in;
        let e0 = self.latest().map_or(0.0, |e| e.position_in);
        let lost0 = self.shared.lost_samples.load(Ordering::Relaxed);
        say("standard move", 0.5, 0.0, 0.0, None);
        let frames: Vec<Frame> =
            parse_contour(STANDARD_MOVE).map_err(|e| CoreError::Unavailable(e.to_string()))?;
        self.table
            .send(vec![Command::Contour(frames), Command::Interpolate])
            .await?;
        self.wait_table().await?;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let p1 = self.table_report().await?.encoder_in;
        let e1 = self.latest().map_or(0.0, |e| e.position_in);
        let (encoder, computed) = (p1 - p0, e1 - e0);
        // A sample lost during the move leaves the estimate wrong by the acceleration
        // it missed: nothing is saved from a move the daemon did not fully see.
        let lost = self.shared.lost_samples.load(Ordering::Relaxed) - lost0;
        if lost > 0 {
            return Err(CoreError::Unavailable(format!(
                "calibration not saved: {lost} samples were lost during the calibration move (the sampling loop was late); run it again"
            )));
        }
        if computed.abs() < 0.1 * encoder.abs().max(0.1) {
            return Err(CoreError::Unavailable(format!(
                "calibration failed: computed {computed:.4} in for an encoder distance of {encoder:.4} in"
            )));
        }
        let old = self.calibration().compensation;
        let comp = Compensation {
            scale_factor: old.scale_factor * encoder / computed,
            bias_g,
            ..old
        };
        self.engine_send(EngineCommand::SetCompensation(comp))?;
        let result = self.persist(|p| p.compensation = comp)?;
        say("done", 1.0, encoder, computed, Some(result.clone()));
        Ok(result)
    }

    /// Start-up alignment: once the sampling loop runs and the table reports ready
    /// and still, a ZUPT takes the bias (kept in the engine, not persisted) and the
    /// position is set to the encoder. The daemon serves only after it.
    pub async fn align(&self) -> Result<(), CoreError> {
        let deadline = Instant::now() + Duration::from_secs(30);
        while !(self.shared.running.load(Ordering::Relaxed) && self.latest().is_some()) {
            if Instant::now() > deadline {
                return Err(CoreError::Unavailable(
                    "the sampling loop produced no sample within 30 s".into(),
                ));
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let s = self.table.status().await?;
        if !s.ready() || s.moving() {
            return Err(CoreError::FailedPrecondition(format!(
                "the table is not at rest ({s:?}): no alignment"
            )));
        }
        let (_, _, n) = self.zupt_unsaved(0).await?;
        let encoder_in = self.table_report().await?.encoder_in;
        self.set_position(encoder_in).await?;
        tracing::info!(
            encoder_in,
            "aligned: bias from {n} samples at rest, position at the encoder"
        );
        Ok(())
    }

    /// Polls the table and watches the sampling loop until shutdown: each fault
    /// becomes a record on its rising edge, and every latching one stops the table.
    async fn monitor(&self) {
        let period = Duration::from_secs_f64(1.0 / self.cfg.poll_hz);
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let (mut n, mut resyncs) = (0u64, self.link_resyncs());
        let (mut saturated, mut degraded) = (0u64, 0u64);
        let mut progress = (self.shared.samples.load(Ordering::Relaxed), Instant::now());
        let (mut stalled, mut das_failed, mut saturating) = (false, false, false);
        loop {
            tokio::select! {
                _ = self.shutdown.cancelled() => break,
                _ = tick.tick() => {}
            }
            n += 1;
            match self.table.position_in().await {
                Ok(p) => {
                    self.encoder_bits.store(p.to_bits(), Ordering::Relaxed);
                    if !self.link_up.swap(true, Ordering::Relaxed) {
                        // What the table did meanwhile is unknown: stop it.
                        self.table.abort_now();
                        tracing::info!("table link recovered; the table was stopped");
                    }
                }
                Err(e) => {
                    self.encoder_bits
                        .store(f64::NAN.to_bits(), Ordering::Relaxed);
                    if self.link_up.swap(false, Ordering::Relaxed) {
                        self.abort_detached(
                            FaultKind::LinkLost,
                            format!("the table does not answer: {e}").as_str(),
                        );
                    }
                }
            }
            let r = self.link_resyncs();
            if r > resyncs {
                self.raise(
                    FaultKind::LinkResync,
                    format!(
                        "the driver resynchronised the link {} times (drain, re-address)",
                        r - resyncs
                    ),
                );
                resyncs = r;
            }
            if n % 2 == 0 && self.link_up() {
                if let Ok(s) = self.table.status().await {
                    self.observe_status(s);
                }
            }
            // The sampling loop: a stall (no sample for watchdog_s while it runs) and
            // a DAS failure stop the table.
            let samples = self.shared.samples.load(Ordering::Relaxed);
            let running = self.shared.running.load(Ordering::Relaxed);
            if samples != progress.0 || !running {
                progress = (samples, Instant::now());
                stalled = false;
            } else if !stalled && progress.1.elapsed().as_secs_f64() > self.cfg.watchdog_s {
                stalled = true;
                self.abort_detached(
                    FaultKind::Watchdog,
                    &format!(
                        "no sample for {:.0} ms: the sampling loop stalled",
                        self.cfg.watchdog_s * 1e3
                    ),
                );
            }
            let failed = !running && self.shared.failed.load(Ordering::Relaxed) != 0;
            if failed && !das_failed {
                self.abort_detached(
                    FaultKind::DasFailure,
                    "the DAS failed: the sampling loop stopped",
                );
            }
            das_failed = failed;
            let s = self.saturated_samples.load(Ordering::Relaxed);
            if s > saturated && !saturating {
                self.abort_detached(
                    FaultKind::Saturation,
                    "the converters saturated: the acceleration was not measured",
                );
            }
            saturating = s > saturated;
            saturated = s;
            let d = self.degraded_episodes.load(Ordering::Relaxed);
            if d > degraded {
                self.raise(FaultKind::Degraded, "samples were lost while moving: the estimate is degraded until the next ZUPT or SetPosition");
                degraded = d;
            }
        }
    }

    /// Stops the table and the sampling thread, ends the bridge.
    pub async fn stop(&self) {
        let _ = tokio::time::timeout(
            Duration::from_millis(300),
            self.table.send(vec![Command::AbortX]),
        )
        .await;
        if let Some(s) = self.sampler.lock().await.take() {
            let _ = tokio::task::spawn_blocking(move || s.stop()).await;
        }
        self.bridge_stop.store(true, Ordering::Relaxed);
        if let Some(b) = lock(&self.bridge).take() {
            b.thread().unpark();
            let _ = b.join();
        }
        if let Some(lab) = lock(&self.lab).take() {
            let _ = lab.table.stop();
        }
    }
}

/// The set-up and a running core.
pub async fn start(cfg: Config) -> anyhow::Result<Arc<Core>> {
    // The state directory is this daemon's first (a `StateError` is exit 2 in iard).
    let store = StateStore::open(&cfg.state_dir, cfg.das)?;
    let experiments = {
        let path = cfg.state_dir.join("experiments.sqlite");
        let s = crate::experiment::store::Store::open(&path)
            .map_err(|e| anyhow::anyhow!("experiment store: {e}"))?;
        if s.interrupted_on_open() > 0 {
            tracing::warn!(
                sets = s.interrupted_on_open(),
                "experiment sets left running by an earlier daemon are marked interrupted"
            );
        }
        Arc::new(s)
    };
    let saved = store.load()?;
    let mut persisted = saved.unwrap_or(PersistedState {
        compensation: Compensation::default(),
        method: cfg.method.name().to_string(),
        rate_hz: cfg.rate_hz,
    });
    let method = Method::from_name(&persisted.method).unwrap_or(cfg.method);

    // The lab or the hardware.
    let (table_path, mut das, lab): (String, Box<dyn Das>, Option<SimLab>) = match &cfg.hardware {
        None => {
            let mut l = lab::build(&LabConfig {
                das: cfg.das,
                seed: cfg.seed,
                char_timing: cfg.char_timing,
                filter_hz: cfg.filter_hz,
                gain_v_per_a: cfg.gain_v_per_a,
                sensor: cfg.sensor.clone(),
                ..LabConfig::default()
            })
            .map_err(|e| anyhow::anyhow!("simulated lab: {e}"))?;
            let das = l.das.take().expect("the lab has its DAS");
            (l.table_path.clone(), das, Some(l))
        }
        Some(h) => {
            let port = crate::das::port::DevPort::open(h.card_base)?;
            let dcfg = crate::das::ad1170::driver::Ad1170Config {
                volts_per_g: cfg.gain_v_per_a * 1.25e-3,
                filter_hz: cfg.filter_hz,
                gain_v_per_a: cfg.gain_v_per_a,
                ..Default::default()
            };
            (
                h.table_port.clone(),
                Box::new(crate::das::ad1170::driver::Ad1170Das::new(port, dcfg)),
                None,
            )
        }
    };
    let serial = open_serial(&table_path, &SerialSettings::default())
        .map_err(|e| anyhow::anyhow!("table: {e}"))?;
    let mut driver = Table::new(serial, DriverConfig::default());
    let link_stats = driver.stats();
    driver.send(&[Command::Address(AXIS_ADDRESS)])?;
    let table = AsyncTable::spawn(driver);
    if cfg.table_setup {
        table.send(DriverConfig::default().setup).await?;
    }

    // The DAS at the persisted rate (configure waits out the converters' own timing).
    let rate = persisted.rate_hz;
    let (das, actual) = tokio::task::spawn_blocking(move || {
        let r = das.configure(rate);
        (das, r)
    })
    .await?;
    let actual = actual.map_err(|e| anyhow::anyhow!("das.rate_hz: {}", e.message))?;
    persisted.rate_hz = actual;
    let info = das.info();

    let engine = Engine::new(
        EngineConfig {
            method,
            rate_hz: actual,
            compensation: persisted.compensation,
            zupt_samples: cfg.zupt_samples,
            estimator: cfg.estimator,
            ..EngineConfig::default()
        }
        .with_rest_noise(crate::engine::reported_accel_noise_in_s2(info.filter_hz)),
    );
    let (cmd_tx, cmd_rx) = rtrb::RingBuffer::new(256);
    let (est_tx, mut est_rx) = rtrb::RingBuffer::<Estimate>::new(65_536);
    let (stream, _) = broadcast::channel(cfg.stream_buffer_samples);
    let (latest_tx, latest) = watch::channel(None);
    let pending: Arc<Mutex<HashMap<u64, oneshot::Sender<Event>>>> = Arc::default();
    let encoder_bits = Arc::new(AtomicU64::new(f64::NAN.to_bits()));
    let bridge_stop = Arc::new(AtomicBool::new(false));
    let saturated_samples = Arc::new(AtomicU64::new(0));
    let degraded_episodes = Arc::new(AtomicU64::new(0));

    // The bridge: sampling thread → subscribers.
    let bridge = {
        let (stream, pending, encoder_bits, stop) = (
            stream.clone(),
            pending.clone(),
            encoder_bits.clone(),
            bridge_stop.clone(),
        );
        let (saturated, degraded) = (saturated_samples.clone(), degraded_episodes.clone());
        let mut was_degraded = false;
        std::thread::Builder::new()
            .name("iar-bridge".into())
            .spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    let mut last = None;
                    while let Ok(mut e) = est_rx.pop() {
                        e.encoder_in = f64::from_bits(encoder_bits.load(Ordering::Relaxed));
                        if e.saturated {
                            saturated.fetch_add(1, Ordering::Relaxed);
                        }
                        let now_degraded = e.state == crate::engine::MotionState::Degraded;
                        if now_degraded && !was_degraded {
                            degraded.fetch_add(1, Ordering::Relaxed);
                        }
                        was_degraded = now_degraded;
                        if let Some(ev) = e.event {
                            // Whoever is answered reads the state after the event.
                            latest_tx.send_replace(Some(e));
                            let id = match ev {
                                Event::ZuptDone { id, .. }
                                | Event::PositionSet { id }
                                | Event::Reset { id } => id,
                            };
                            if let Some(tx) = lock(&pending).remove(&id) {
                                let _ = tx.send(ev);
                            }
                        }
                        let _ = stream.send(e);
                        last = Some(e);
                    }
                    if last.is_some() {
                        latest_tx.send_replace(last);
                    }
                    std::thread::park_timeout(Duration::from_millis(20));
                }
            })?
    };
    let shared = Arc::new(SamplerShared::default());
    let sampler = Sampler::spawn(
        SamplerParts {
            das,
            engine,
            commands: cmd_rx,
            estimates: est_tx,
            notify: bridge.thread().clone(),
        },
        shared.clone(),
        cfg.rt.clone(),
    )?;
    store
        .save(&persisted)
        .map_err(|e| anyhow::anyhow!("state: {e}"))?;

    let core = Arc::new(Core {
        table,
        table_busy: Arc::new(tokio::sync::Mutex::new(())),
        experiments,
        running_set: Mutex::new(None),
        commands: Mutex::new(cmd_tx),
        next_id: AtomicU64::new(1),
        pending,
        latest,
        stream,
        shared,
        encoder_bits,
        sampler: tokio::sync::Mutex::new(Some(sampler)),
        store,
        persisted: Mutex::new(persisted),
        das_info: Mutex::new(info),
        subscribers: AtomicU32::new(0),
        started: Instant::now(),
        shutdown: CancellationToken::new(),
        bridge_stop,
        bridge: Mutex::new(Some(bridge)),
        lab: Mutex::new(lab),
        faults: Mutex::new(Faults::default()),
        lease: Mutex::new(Lease::default()),
        link_up: AtomicBool::new(true),
        link_stats,
        last_status: Mutex::new(None),
        saturated_samples,
        degraded_episodes,
        cfg,
    });

    // Wait for the set-up's homing before taking requests.
    if core.cfg.table_setup {
        core.wait_table()
            .await
            .map_err(|e| anyhow::anyhow!("table set-up: {e}"))?;
    }
    // The monitor: encoder and status polling (every sample carries the truth beside
    // the estimate, absent while the link is down), and the watchdogs.
    {
        let c = core.clone();
        tokio::spawn(async move { c.monitor().await });
    }
    Ok(core)
}

/// Runs the daemon on `listener` until `shutdown`: starts the core, serves, tells
/// systemd when ready, pings the watchdog only while the sampling loop advances,
/// and on shutdown stops the table, ends every stream and the sampling thread.
pub async fn run(
    cfg: Config,
    listener: tokio::net::TcpListener,
    shutdown: CancellationToken,
) -> anyhow::Result<()> {
    let core = start(cfg).await?;
    if core.cfg.align_at_start {
        match core.align().await {
            Ok(()) => {}
            // A table that is not at rest (hardware left moving): serve unaligned, say so.
            Err(CoreError::FailedPrecondition(m)) => {
                tracing::warn!("start-up alignment skipped: {m}")
            }
            Err(e) => {
                core.stop().await;
                return Err(anyhow::anyhow!("start-up alignment: {e}"));
            }
        }
    }
    {
        let (outer, inner) = (shutdown.clone(), core.shutdown.clone());
        tokio::spawn(async move {
            outer.cancelled().await;
            inner.cancel();
        });
    }
    tracing::info!(addr = %listener.local_addr()?, table = %core.table_path(), das = %core.das_info().profile, "serving");
    let server = tokio::spawn(crate::grpc::service::serve(core.clone(), listener));
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
    // Faults scheduled in the configuration, timed from now.
    if let Some(faults) = core.lab_faults() {
        for f in core.cfg.inject.clone() {
            let (faults, stop) = (faults.clone(), core.shutdown.clone());
            tokio::spawn(async move {
                tokio::select! {
                    _ = stop.cancelled() => {}
                    _ = tokio::time::sleep(Duration::from_secs_f64(f.at_s)) => {
                        tracing::warn!(kind = ?f.kind, at_s = f.at_s, "injecting a scheduled fault");
                        faults.inject(f.kind, f.duration_s, &f.bytes);
                    }
                }
            });
        }
    }
    if let Some(timeout) = sd_notify::watchdog_enabled() {
        let c = core.clone();
        tokio::spawn(async move {
            let period = timeout / 2;
            let mut last = 0;
            loop {
                tokio::select! {
                    _ = c.shutdown.cancelled() => break,
                    _ = tokio::time::sleep(period) => {}
                }
                let n = c.shared.samples.load(Ordering::Relaxed);
                if n > last && c.shared.running.load(Ordering::Relaxed) {
                    let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
                }
                last = n;
            }
        });
    }
    core.shutdown.cancelled().await;
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    tracing::info!("shutting down: stopping the table and the sampling thread");
    core.stop().await;
    match tokio::time::timeout(Duration::from_millis(700), server).await {
        Ok(Ok(r)) => r,
        Ok(Err(e)) => Err(e.into()),
        Err(_) => Ok(()),
    }
}
