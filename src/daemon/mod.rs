//! iard's domain core and life cycle: the simulated lab (or the hardware), the
//! sampling thread, the bridge from it to subscribers, the table, calibration, and
//! shutdown. The gRPC layer (`grpc::service`) converts messages and calls in here.
//!
//! Threads: the sampling thread (real-time, `sampler`), the bridge task on the
//! runtime (rtrb → tokio broadcast/watch, woken by the sampler's eventfd; completes
//! pending ZUPT/SetPosition requests), the table
//! driver's worker thread (`AsyncTable`), the table simulator's thread (simulated lab),
//! and the tokio runtime.

pub mod arm;
mod calibration;
pub mod config;
mod experiment_host;
pub mod experiments;
mod lab_handle;
pub mod monitor;
mod persistence;
pub mod rig;
pub mod safety;
pub mod source;
pub mod state;
pub mod status;
pub mod stop;
mod table_control;
mod table_ops;
pub mod tls;

use experiment_host::ExperimentHost;
use lab_handle::LabHandle;
use persistence::Persistence;
pub use source::{QA2000_A_PER_G, engine_config};
use table_control::TableControl;

use crate::das::{AdcPhase, AdcReadback, Das, DasErrorKind, DasInfo};
use crate::dsp::Method;
use crate::engine::{Compensation, Engine, EngineCommand, Estimate, Event};
use crate::lab;
use crate::pipeline::{Clock as PipelineClock, Pipeline, PipelineError};
use crate::sampler::SamplerParts;
use crate::table::driver::{DriverConfig, TableError, parse_contour};
use crate::table::protocol::{AXIS_ADDRESS, Command, Status};
use config::Config;
use safety::{FaultKind, FaultRecord};
use state::{PersistedState, StateStore};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::broadcast;
use tokio::time::Instant;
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

/// A lease's TTL as asked (`LeaseRequest.ttl_s`; 0: the configured one), checked.
pub(crate) fn lease_ttl(cfg: &Config, ttl_s: f64) -> Result<Duration, CoreError> {
    let ttl_s = if ttl_s == 0.0 {
        cfg.safety.lease_ttl_s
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
    Ok(Duration::from_secs_f64(ttl_s))
}

/// Mixed into a lease id: the time and a counter.
pub(crate) fn lease_salt() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
        ^ LEASE_SALT.fetch_add(1, Ordering::Relaxed).rotate_left(32)
}

/// How long a ZUPT waits for the signal rest detector to read at rest.
pub const ZUPT_REST_WAIT_S: f64 = 3.0;

/// Mixed into lease ids.
static LEASE_SALT: AtomicU64 = AtomicU64::new(1);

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

/// A reason without the "invalid rate_hz = 30.5: " its source already put in front:
/// `invalid` names the field and value itself ("invalid rate_hz = 30.5: invalid
/// rate_hz = 30.5: …" said it twice).
fn without_value_prefix(reason: &str, field: &str, value: f64) -> String {
    let r = reason.strip_prefix("invalid ").unwrap_or(reason);
    match r.strip_prefix(&format!("{field} = {value}: ")) {
        Some(rest) => rest.to_string(),
        None => reason.to_string(),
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

impl From<PipelineError> for CoreError {
    fn from(e: PipelineError) -> Self {
        match e {
            PipelineError::NoAnswer => CoreError::DeadlineExceeded(e.to_string()),
            _ => CoreError::Unavailable(e.to_string()),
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
    /// The calibration window's first and last sample sequence numbers (on the
    /// last step).
    pub window_sequences: Option<(u64, u64)>,
}

/// Health in two parts. `position`: the position services work (sampling, the table
/// answering). `motion`: the services that move the table work too (no latched
/// fault). Each is the reason when it does not.
#[derive(Debug, Clone, PartialEq)]
pub struct Health {
    pub position: Result<(), String>,
    pub motion: Result<(), String>,
}

/// iard's core, composed of parts with one job each: the table under control
/// (`table_control`), what is kept on disk (`persistence`), the experiment host
/// (`experiment_host`), the simulated lab (`lab_handle`), and the pipeline (DAS →
/// sampling → engine → bridge → subscribers; its counters are `pipeline.shared`).
pub struct Core {
    pub cfg: Config,
    table: TableControl,
    persistence: Persistence,
    experiments: ExperimentHost,
    lab: LabHandle,
    /// DAS → sampling → engine → bridge → subscribers.
    pub pipeline: Pipeline,
    das_info: Mutex<DasInfo>,
    pub subscribers: AtomicU32,
    started: Instant,
    pub shutdown: CancellationToken,
    /// Foxglove's WebSocket server as bound ("ws://host:port"), once it serves
    /// (`foxglove_view`); GetStatus reports it.
    pub foxglove_url: std::sync::OnceLock<String>,
    /// The web console's URL as bound (`web_console`), once it listens.
    pub web_url: std::sync::OnceLock<String>,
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

    /// Records a fault episode (logged once per episode); a latching one stops the
    /// table through the one stop path (but the stop path's own failure, which only
    /// records that it could not).
    pub fn raise(&self, kind: FaultKind, cause: impl Into<String>) {
        let cause = cause.into();
        tracing::warn!(fault = kind.name(), latched = kind.latches(), "{cause}");
        let stop = (kind.latches() && kind != FaultKind::StopUnconfirmed)
            .then(|| format!("{}: {cause}", kind.name()));
        lock(&self.table.faults).raise(kind, cause, Self::now_unix_s());
        if let Some(why) = stop {
            self.request_stop(&why);
        }
    }

    pub fn fault_records(&self) -> Vec<FaultRecord> {
        lock(&self.table.faults).records().to_vec()
    }

    /// SystemService/ClearFaults: unlatches every fault; returns how many were. Only
    /// once the controller can move again: a servo that is off (line noise, or the
    /// stop path's last step) is turned on (P) and the set-up's parameters (but
    /// homing) are sent again, as noise may have changed them; a servo that stays
    /// off is FAILED_PRECONDITION, naming why, and nothing is cleared.
    pub async fn clear_faults(&self) -> Result<usize, CoreError> {
        self.await_stops().await?;
        let s = self.read_status().await.map_err(|e| {
            CoreError::Unavailable(format!(
                "faults not cleared: the table does not answer ({e})"
            ))
        })?;
        if s.moving() {
            return Err(CoreError::FailedPrecondition(format!(
                "faults not cleared: the table is moving ({s:?}); stop it first"
            )));
        }
        let mut cmds = vec![Command::Address(AXIS_ADDRESS)];
        if !s.has(Status::SERVO_ON) {
            cmds.push(Command::PointToPoint);
        }
        if self.cfg.table.setup {
            cmds.extend(
                DriverConfig::default()
                    .setup
                    .into_iter()
                    .filter(|c| !matches!(c, Command::Home | Command::Address(_))),
            );
        }
        self.table.driver.send(cmds).await?;
        if !s.has(Status::SERVO_ON) {
            // P is buffered: it takes effect at the next servo interrupt.
            let deadline = Instant::now() + Duration::from_millis(200);
            loop {
                tokio::time::sleep(Duration::from_millis(10)).await;
                let now = self.read_status().await?;
                if now.has(Status::SERVO_ON) {
                    tracing::info!("the controller's servo was off ({s:?}); turned on again (P)");
                    break;
                }
                if Instant::now() >= deadline {
                    return Err(CoreError::FailedPrecondition(format!(
                        "faults not cleared: the controller's servo is off ({now:?}) and P did not turn it on; the controller needs attention (power-cycle it, then restart iard)"
                    )));
                }
            }
        }
        let n = lock(&self.table.faults).clear();
        tracing::info!("{n} latched faults cleared");
        Ok(n)
    }

    /// Stops the table without waiting (from a drop guard or a monitor), and records
    /// why; the stopper task confirms the stop.
    pub fn abort_detached(&self, kind: FaultKind, cause: &str) {
        if !kind.latches() {
            // A latching fault's `raise` requests the stop itself.
            self.request_stop(&format!("{}: {cause}", kind.name()));
        }
        self.raise(kind, cause);
    }

    /// SystemService/EmergencyStop: abort now, latch, wait for the stop's
    /// confirmation, then report the table.
    pub async fn emergency_stop(&self) -> Result<TableReport, CoreError> {
        let unconfirmed = self.stop_stats().1;
        self.abort_detached(FaultKind::EmergencyStop, "emergency stop requested");
        // A stop the controller did not confirm is no stop to report as done: it is
        // latched as `stop-unconfirmed`, and the caller is told to use the table's own
        // emergency input.
        let waited = self.await_stops().await;
        if waited.is_err() || self.stop_stats().1 != unconfirmed {
            return Err(CoreError::Unavailable(format!(
                "emergency stop not confirmed by the controller{}: use the table's own emergency stop",
                waited.err().map_or(String::new(), |e| format!(" ({e})"))
            )));
        }
        self.table_report().await
    }

    /// Whether health may say SERVING: sampling and the table answering.
    pub fn serving(&self) -> bool {
        self.health().position.is_ok()
    }

    /// Every cause that refuses any move now, whoever asks — each the very check the
    /// motion path makes (`run_move`): latched faults (`Faults::check_motion`), a stop
    /// not yet confirmed (`Core::stop_unconfirmed`, which `await_stops` waits out), the
    /// encoder without its reference (`Core::reference_missing`, which
    /// `require_homed` refuses; here from the monitor's last status word). Motion
    /// health says each one (it used to say only the faults). A lease refuses a move
    /// only to the other clients, so it is no cause here.
    pub fn motion_refusals(&self) -> Vec<String> {
        let mut causes = Vec::new();
        if let Err(e) = lock(&self.table.faults).check_motion() {
            causes.push(e.to_string());
        }
        if let Some(why) = self.stop_unconfirmed() {
            causes.push(format!(
                "a stop is not yet confirmed ({}): motion waits for it",
                clip(&why)
            ));
        }
        let last = *lock(&self.table.last_status);
        if let Some(why) = last.and_then(|s| self.reference_missing(s)) {
            causes.push(format!(
                "the table's encoder has no reference ({why}): home it (TableService/Home)"
            ));
        }
        causes
    }

    /// Why the encoder has no reference by status word `s`: the controller not homed
    /// (after a controller reset, or never homed); None when it is.
    fn reference_missing(&self, s: Status) -> Option<String> {
        // The controller's own word first (a reset also moves the encoder to 0 with
        // nothing sent, which the shift check sees too): the more specific cause.
        if !s.has(Status::HOMED) {
            return Some(
                lock(&self.table.reference.lost)
                    .clone()
                    .unwrap_or_else(|| "the controller reports it is not homed".into()),
            );
        }
        lock(&self.table.reference.shifted).clone()
    }

    pub fn link_up(&self) -> bool {
        self.table.link_up.load(Ordering::Relaxed)
    }

    /// Commands the driver wrote that can move the table or change its reference.
    pub(crate) fn commands_sent(&self) -> u64 {
        self.table.link_stats.commands_sent.load(Ordering::Relaxed)
    }

    pub fn link_resyncs(&self) -> u64 {
        self.table.link_stats.resyncs.load(Ordering::Relaxed)
    }

    /// Status queries (`W`) the driver wrote to the line, every attempt counted.
    pub fn status_queries(&self) -> u64 {
        self.table.link_stats.status_queries.load(Ordering::Relaxed)
    }

    /// Injects one lab fault now (LabService/InjectFault, `[[lab.inject]]`). The
    /// sampler freeze is the sampling loop's own, so both clocks take it; the rest
    /// are the real-time lab's serial line and card.
    pub fn inject(
        &self,
        kind: crate::lab::faults::FaultInjection,
        duration_s: f64,
        bytes: &[u8],
    ) -> Result<(), CoreError> {
        use crate::lab::faults::FaultInjection;
        if kind == FaultInjection::SamplerFreeze {
            self.pipeline
                .shared
                .freeze_ns
                .store((duration_s * 1e9) as u64, Ordering::Relaxed);
            return Ok(());
        }
        // The virtual lab's line takes the line's faults at the current instant.
        if let Some(w) = self.lab.virtual_world() {
            match kind {
                FaultInjection::GarbageBytes => {
                    w.garbage(if bytes.is_empty() { &[0x05] } else { bytes });
                    return Ok(());
                }
                FaultInjection::ControllerReset => {
                    w.reset_controller();
                    return Ok(());
                }
                FaultInjection::LimitHit => {
                    w.trip_limit(true);
                    return Ok(());
                }
                _ => {}
            }
        }
        let faults = self.lab_faults().ok_or_else(|| {
            CoreError::FailedPrecondition(format!(
                "{kind:?} is injected into the real-time simulated lab (its serial line and card); this daemon's (virtual) lab takes sampler-freeze, garbage-bytes, controller-reset and limit-hit"
            ))
        })?;
        faults.inject(kind, duration_s, bytes);
        Ok(())
    }

    /// The lab's fault switches (simulated lab only).
    pub fn lab_faults(&self) -> Option<Arc<crate::lab::faults::LabFaults>> {
        self.lab.faults()
    }

    /// May a request naming `lease` move the table? Latched faults and another
    /// client's lease refuse it; `outlives_call` (no_wait) needs the lease itself.
    pub fn motion_permitted(
        &self,
        lease: Option<&str>,
        outlives_call: bool,
    ) -> Result<(), CoreError> {
        lock(&self.table.faults).check_motion()?;
        let l = lock(&self.table.lease);
        if let Some(g) = lease {
            if l.lapsed(Instant::now().into_std()).as_deref() == Some(g) {
                return Err(CoreError::FailedPrecondition(format!(
                    "lease {:?} lapsed (no heartbeat within its TTL): its motion is being stopped",
                    clip(g)
                )));
            }
        }
        l.check(lease, outlives_call)
    }

    /// Motion other than homing needs the encoder's reference: refused while the
    /// controller reports itself not homed (after a controller reset, or never homed).
    pub(crate) async fn require_homed(&self) -> Result<(), CoreError> {
        let s = self.read_status().await?;
        let Some(why) = self.reference_missing(s) else {
            return Ok(());
        };
        Err(CoreError::FailedPrecondition(format!(
            "motion refused: the table's encoder has no reference ({why}); home it first (TableService/Home)"
        )))
    }

    /// TableService/Lease: grants the lease (`ttl_s` 0: the configured TTL). A holder
    /// whose TTL passed loses the lease only once its motion is confirmed stopped
    /// (before, `Lease::grant` replaced it and its motion ran on unowned).
    pub async fn lease_grant(&self, ttl_s: f64) -> Result<(String, Duration), CoreError> {
        let ttl = lease_ttl(&self.cfg, ttl_s)?;
        let salt = lease_salt();
        // A stop in progress (a lease just ended by its watch) is confirmed first.
        self.await_stops().await?;
        let lapsed = lock(&self.table.lease).lapsed(Instant::now().into_std());
        if let Some(old) = lapsed {
            let cause = format!(
                "lease {} lapsed (no heartbeat within its TTL) and another client asked for the lease",
                clip(&old)
            );
            self.stop_confirmed(&cause).await?;
            if lock(&self.table.lease).release(&old) {
                self.raise(
                    FaultKind::OwnerLost,
                    format!("{cause}: the table was stopped"),
                );
            }
        }
        let id = lock(&self.table.lease).grant(ttl, Instant::now().into_std(), salt)?;
        Ok((id, ttl))
    }

    pub fn lease_beat(&self, id: &str) -> bool {
        lock(&self.table.lease).beat(id, Instant::now().into_std())
    }

    pub fn lease_deadline(&self, id: &str) -> Option<Instant> {
        lock(&self.table.lease).deadline(id).map(Instant::from_std)
    }

    /// Ends `id`'s lease and stops the table: motion that outlived its call has no
    /// owner any more. `lost`: why, when the holder did not release it.
    pub fn lease_end(&self, id: &str, lost: Option<&str>) {
        if lock(&self.table.lease).holder() == Some(id) {
            // The stop is requested before the lease is free, so a grant that finds
            // no holder finds the stop to wait for.
            match lost {
                Some(cause) => self.abort_detached(FaultKind::OwnerLost, cause),
                None => self.request_stop("the lease was released"),
            }
            lock(&self.table.lease).release(id);
        }
    }

    pub fn simulated(&self) -> bool {
        self.cfg.hardware.is_none()
    }

    pub fn uptime_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    pub fn latest(&self) -> Option<Estimate> {
        self.pipeline.latest()
    }

    /// PositionService/GetPosition: the newest sample, only while the sampling loop
    /// runs — stopped (a rate change, an ECAL, a DAS failure, a replay's end), the
    /// newest sample is a stale one, and a robot controller must not take it for
    /// where the end-effector is. UNAVAILABLE then, with the reason health gives.
    pub fn current_position(&self) -> Result<Estimate, CoreError> {
        if !self.pipeline.shared.running.load(Ordering::Relaxed) {
            let why = self.health().position.err().unwrap_or_default();
            return Err(CoreError::Unavailable(format!(
                "no current position: {why}"
            )));
        }
        let e = self
            .latest()
            .ok_or_else(|| CoreError::Unavailable("no sample yet".into()))?;
        // Running but stalled (the watchdog's case): as stale.
        let age_s = (self.pipeline.unix_ns() - e.wall_time_unix_ns) as f64 / 1e9;
        if age_s > self.cfg.safety.watchdog_s {
            return Err(CoreError::Unavailable(format!(
                "no current position: no sample for {:.0} ms (safety.watchdog_s {} s)",
                age_s * 1e3,
                self.cfg.safety.watchdog_s
            )));
        }
        Ok(e)
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Estimate> {
        self.pipeline.subscribe()
    }

    pub fn das_info(&self) -> DasInfo {
        lock(&self.das_info).clone()
    }

    pub fn calibration(&self) -> PersistedState {
        self.persistence.persisted()
    }

    /// The virtual lab's simulated controller (under the virtual clock only): the
    /// table's true motion, for tests that compare the estimate with the truth.
    pub fn virtual_world(&self) -> Option<&lab::virtual_lab::VirtualWorld> {
        self.lab.virtual_world()
    }

    pub fn table_path(&self) -> String {
        match (&self.cfg.hardware, self.lab.table_path()) {
            (_, Some(simulated)) => simulated,
            (Some(h), None) => h.table_port.clone(),
            (None, None) => String::new(),
        }
    }

    /// Changes the persisted state and writes it (`Persistence::persist`).
    async fn persist(
        &self,
        f: impl FnOnce(&mut PersistedState),
    ) -> Result<PersistedState, CoreError> {
        self.persistence.persist(f).await
    }

    /// The stores' writability for GetStatus.
    pub fn store_health(&self) -> StoreHealth {
        self.persistence.store_health()
    }

    /// Sends a command to the sampling thread and waits for its event.
    async fn engine_call(
        &self,
        make: impl FnOnce(u64) -> EngineCommand,
        timeout: Duration,
    ) -> Result<Event, CoreError> {
        Ok(self.pipeline.call(make, timeout).await?)
    }

    fn engine_send(&self, c: EngineCommand) -> Result<(), CoreError> {
        Ok(self.pipeline.send(c)?)
    }

    /// ZUPT: `samples` = 0 takes the configured count. Returns (bias, correction, n).
    pub async fn zupt(&self, samples: u32) -> Result<(f64, f64, u32), CoreError> {
        let r = self.zupt_unsaved(samples).await?;
        self.persist(|p| p.compensation.bias_g = r.0).await?;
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
            self.cfg.engine.zupt_samples
        } else {
            samples
        };
        self.wait_for_rest().await?;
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

    /// A ZUPT takes whatever the accelerometer reads for bias, so it waits (up to
    /// [`ZUPT_REST_WAIT_S`]) until the table reports it is not moving and the signal
    /// is quiet (the rest window's spread: no deceleration tail, no filter ringing,
    /// whatever the bias), and is refused if that does not happen. The controller's
    /// word covers the one motion the signal cannot show, a cruise at constant speed.
    async fn wait_for_rest(&self) -> Result<(), CoreError> {
        let deadline = Instant::now() + Duration::from_secs_f64(ZUPT_REST_WAIT_S);
        let _waiting = self.status_waiter();
        let mut after = self.status_ticket_now();
        loop {
            let moving = match self.status_after(after).await {
                Ok((s, ticket)) => {
                    after = ticket + 1;
                    s.moving()
                }
                Err(_) => {
                    // Not answering counts as moving; the next read is a new query.
                    tokio::time::sleep(Duration::from_millis(20)).await;
                    after = self.status_ticket_now();
                    true
                }
            };
            let quiet = self.latest().is_some_and(|e| e.signal_quiet);
            if !moving && quiet {
                return Ok(());
            }
            if Instant::now() >= deadline {
                let why = if moving {
                    "the table reports it is moving (or does not answer)"
                } else {
                    "the accelerometer's signal is not quiet"
                };
                return Err(CoreError::FailedPrecondition(format!(
                    "not at rest after {ZUPT_REST_WAIT_S} s: {why}; a ZUPT now would take the motion for bias (stop the table first)"
                )));
            }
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

    pub async fn set_method(&self, name: &str) -> Result<PersistedState, CoreError> {
        let m = Method::from_name(name).ok_or_else(|| {
            invalid("method", format!("{name:?}"), "use trapezoidal, adams-moulton-3 (simpson), simpson-1-3 or adams-bashforth-listing")
        })?;
        self.engine_send(EngineCommand::SetMethod(m))?;
        self.persist(|p| p.method = m.name().to_string()).await
    }

    /// Stops the sampling thread, runs `f` on what it owned, and restarts it: for an
    /// operator's request (a rate change, an ADC calibration), so it owns the table
    /// meanwhile (no motion starts; refused during a move, a calibration or an
    /// experiment) and waits for rest as a ZUPT does, refused if it does not come —
    /// a motion the loop did not sample would be lost without a gap to show for it.
    async fn with_sampler_stopped<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut SamplerParts) -> Result<R, CoreError> + Send + 'static,
    ) -> Result<R, CoreError> {
        let _g = self.table_guard()?;
        // As for a ZUPT: the table still *and* the signal quiet — stopped on the
        // deceleration's tail (the table still, the estimate not yet), the rest of
        // the tail would never be integrated (measured: 0.85 in/s left for good).
        self.wait_for_rest().await?;
        self.sampler_stopped_at_rest(f).await
    }

    /// The stop itself, for a caller that owns the still table (the live experiment
    /// rig's SCAL): the estimate is told how long the sample clock stood
    /// ([`EngineCommand::SampleClockPaused`]: nothing integrated, the bias processes
    /// ran on).
    pub(crate) async fn sampler_stopped_at_rest<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut SamplerParts) -> Result<R, CoreError> + Send + 'static,
    ) -> Result<R, CoreError> {
        let t0 = Instant::now();
        let r = self.pipeline.with_stopped(f).await?;
        let elapsed_s = t0.elapsed().as_secs_f64();
        if self.pipeline.running() {
            self.engine_send(EngineCommand::SampleClockPaused { elapsed_s })?;
        }
        r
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
                    Err(invalid(
                        "rate_hz",
                        rate_hz,
                        without_value_prefix(&e.message, "rate_hz", rate_hz),
                    ))
                }
            })
            .await?;
        *lock(&self.das_info) = info;
        self.persist(|p| p.rate_hz = actual).await?;
        Ok(actual)
    }

    fn rate_problem(&self, rate_hz: f64) -> Option<String> {
        let r = match self.cfg.das.profile {
            crate::das::DasProfile::Modern => crate::das::modern::check_rate(rate_hz),
            crate::das::DasProfile::Ad1170 => crate::das::ad1170::driver::check_rate(rate_hz),
        };
        r.err()
            .map(|e| without_value_prefix(&e.message, "rate_hz", rate_hz))
    }

    /// Times the simulated accelerometer held a stale table acceleration (0 on hardware).
    pub fn trajectory_underruns(&self) -> u64 {
        self.lab.underruns()
    }

    /// Stops the table (confirmed, at most 2 s) and the sampling thread, ends the
    /// bridge.
    pub async fn stop(&self) {
        let _ = tokio::time::timeout(
            Duration::from_secs(2),
            self.stop_confirmed("the daemon is stopping"),
        )
        .await;
        if let Some(e) = self.pipeline.stop().await {
            tracing::warn!(kind = ?e.kind, error = %e.message, "the sampling loop had stopped on a DAS error");
        }
        self.lab.stop().await;
    }
}

/// What GetStatus says of the stores.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StoreHealth {
    /// Both the experiment store and the state file can be written (as of their
    /// last write).
    pub writable: bool,
    /// Each one that cannot, with its path and why.
    pub reason: String,
    /// The experiment store was opened read-only at start (or could not be opened).
    pub experiments_read_only: bool,
    /// Sets found `running` at start: a dead daemon's, marked (or read) interrupted.
    pub sets_interrupted_at_start: u32,
}

/// The set-up and a running core.
pub async fn start(cfg: Config) -> anyhow::Result<Arc<Core>> {
    start_until(cfg, CancellationToken::new()).await
}

/// `start` cut short by `stop` (SIGTERM during start-up): [`StartCancelled`].
#[derive(Debug, thiserror::Error)]
#[error("shut down during start-up")]
pub struct StartCancelled;

/// The set-up and a running core, unless `stop` is cancelled first: then the table is
/// stopped (its set-up homing aborted), the sampling loop ended, and the answer is
/// [`StartCancelled`]. Only the waits that are not bounded by a timeout of their own
/// (the set-up's homing) watch `stop`; the set-up's other steps are checked between.
pub async fn start_until(cfg: Config, stop: CancellationToken) -> anyhow::Result<Arc<Core>> {
    // The state directory is this daemon's first (a `StateError` is exit 2 in iard).
    let store = StateStore::open(&cfg.state_dir, cfg.das.profile)?;
    let runs = persistence::open_runs(&cfg.state_dir.join("experiments.sqlite"))?;
    let mut persisted = store.load()?.unwrap_or(PersistedState {
        compensation: Compensation::default(),
        method: cfg.engine.method.name().to_string(),
        rate_hz: cfg.das.rate_hz,
    });
    let method = Method::from_name(&persisted.method).unwrap_or(cfg.engine.method);

    let source = source::open(&cfg)?;
    let table = TableControl::new(source.table, source.link_stats);
    if cfg.table.setup {
        table.driver.send(DriverConfig::default().setup).await?;
    }
    // A recording runs at its own rate, else the DAS at the persisted one.
    let rate_hz = source.replay_rate_hz.unwrap_or(persisted.rate_hz);
    let virtual_clock = cfg.lab.clock == config::LabClock::Virtual;
    let (das, actual) = source::configure(source.das, rate_hz, virtual_clock).await?;
    persisted.rate_hz = actual;
    let info = das.info();

    let engine = Engine::new(engine_config(&cfg, &info, method, persisted.compensation));
    let clock = if virtual_clock {
        PipelineClock::Virtual
    } else {
        PipelineClock::RealTime(cfg.rt.clone())
    };
    let pipeline = Pipeline::start(das, engine, clock, cfg.stream.buffer_samples)?;
    let store = save_first(store, persisted.clone()).await?;

    let core = Arc::new(Core {
        table,
        persistence: Persistence::new(store, persisted, runs),
        experiments: ExperimentHost::default(),
        lab: source.lab,
        pipeline,
        das_info: Mutex::new(info),
        subscribers: AtomicU32::new(0),
        started: Instant::now(),
        shutdown: CancellationToken::new(),
        foxglove_url: Default::default(),
        web_url: Default::default(),
        cfg,
    });
    // The stopper: confirms the stops of callers that cannot await.
    {
        let c = core.clone();
        tokio::spawn(async move { c.stopper().await });
    }

    // Wait for the set-up's homing before taking requests.
    if core.cfg.table.setup {
        tokio::select! {
            r = core.wait_table() => {
                r.map_err(|e| anyhow::anyhow!("table set-up: {e}"))?;
            }
            _ = stop.cancelled() => {}
        }
    }
    if stop.is_cancelled() {
        core.stop().await;
        return Err(StartCancelled.into());
    }
    // The monitor: encoder and status polling (every sample carries the truth beside
    // the estimate, absent while the link is down), and the watchdogs.
    {
        let c = core.clone();
        tokio::spawn(async move { c.monitor().await });
    }
    Ok(core)
}

/// The state file's first save, on a blocking thread. A state file that cannot be
/// written (disk full) does not keep position from being served: said once here, in
/// GetStatus, and by each RPC that would save.
async fn save_first(store: StateStore, persisted: PersistedState) -> anyhow::Result<StateStore> {
    Ok(tokio::task::spawn_blocking(move || {
        if let Err(e) = store.save(&persisted) {
            tracing::warn!(
                "state file cannot be written ({e}): iard serves position, and calibration \
                 changes are used but not saved until it can"
            );
        }
        store
    })
    .await?)
}

/// A core on the virtual lab under the runtime's (paused) clock, for the parts'
/// unit tests: started, homed and aligned as `service::run` would, without gRPC.
#[cfg(test)]
pub(crate) async fn virtual_core(extra_toml: &str) -> (Arc<Core>, tempfile::TempDir) {
    let state = tempfile::tempdir().expect("a temporary directory");
    let text = format!(
        "state_dir = {:?}\n[lab]\nclock = \"virtual\"\n{extra_toml}\n",
        state.path()
    );
    let cfg = config::RawConfig::from_toml(&text)
        .and_then(|r| r.validate())
        .expect("a valid configuration");
    let core = start(cfg).await.expect("the virtual core starts");
    core.align().await.expect("aligned");
    (core, state)
}
