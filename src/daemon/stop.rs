//! The one stop path. Every way motion ends — Abort, EmergencyStop, a lease's lapse
//! or takeover, an owner gone, a move's deadline, a latched fault, the link lost —
//! comes here: the stop is commanded (the axis address, then X) and then *confirmed*
//! from the controller's own status (the moving bit clear and the encoder not
//! advancing between two polls) before anything reports stopped. Where it does not
//! take, it escalates:
//!
//! 1. address + X, then wait for standstill;
//! 2. a resynchronisation (drain, re-address), address + X + the set-up's MA (line
//!    noise may have slowed the deceleration), X again at that rate;
//! 3. the servo off (address + J: the axis coasts to rest; ClearFaults turns it on
//!    again with P).
//!
//! The real hardware's emergency-stop input would be the fourth step; no I/O for it
//! is wired (`[hardware]` has no such output), so a stop still unconfirmed after
//! step 3 latches `stop-unconfirmed`, says the emergency input must be used by hand,
//! and motion stays refused.
//!
//! Callers that can await use [`Core::stop_confirmed`]; those that cannot (drop
//! guards, the monitor, a latching fault) call [`Core::request_stop`], which sends
//! the abort at once (`AsyncTable::abort_now`) and hands the confirmation to the
//! stopper task ([`Core::stopper`]). While a stop is unconfirmed no motion starts
//! (`Core::await_stops`), and the lease is taken from a holder only after its motion
//! is confirmed stopped (`Core::lease_grant`).

use super::*;
use crate::table::driver::ABORT;
use crate::table::protocol::Param;
use crate::table::units::{COUNTS_PER_INCH, ma_to_decel_in_s2};

/// Encoder change between two polls (10 ms apart) below which the table counts as
/// not advancing: 4 counts, 0.006 in/s.
pub const STILL_TOLERANCE_IN: f64 = 4.0 / COUNTS_PER_INCH;

/// Polling period while a stop is confirmed.
const CONFIRM_POLL: Duration = Duration::from_millis(10);

/// The longest a motion request waits for a stop in progress to be confirmed.
const AWAIT_STOPS_S: f64 = 5.0;

/// How a stop was made to take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Escalation {
    /// The first X.
    Abort,
    /// X again after a resynchronisation.
    AbortAfterResync,
    /// The servo turned off.
    ServoOff,
    /// Nothing confirmed standstill.
    Unconfirmed,
}

impl Escalation {
    pub fn name(self) -> &'static str {
        match self {
            Escalation::Abort => "abort",
            Escalation::AbortAfterResync => "abort-after-resync",
            Escalation::ServoOff => "servo-off",
            Escalation::Unconfirmed => "unconfirmed",
        }
    }
}

/// One stop, as confirmed (or not).
#[derive(Debug, Clone, PartialEq)]
pub struct StopRecord {
    pub cause: String,
    /// From the stop's request to its confirmed standstill (or to giving up).
    pub confirmed_s: f64,
    pub escalation: Escalation,
    /// The encoder where the table stood (NaN when unconfirmed).
    pub standstill_in: f64,
}

/// The stop path's state on `Core`.
#[derive(Debug, Default)]
pub struct StopState {
    /// A stop requested by a caller that cannot await, not yet confirmed: its cause
    /// and when it was requested.
    pending: Option<(String, Instant)>,
    /// Confirmations running now.
    active: u32,
    /// Stops requested so far (a change while a move waited: it was stopped), and
    /// the newest one's cause.
    pub requested: u64,
    requested_cause: String,
    pub confirmed: u64,
    pub unconfirmed: u64,
    pub last: Option<StopRecord>,
}

impl StopState {
    fn busy(&self) -> Option<String> {
        match &self.pending {
            Some((cause, _)) => Some(cause.clone()),
            None if self.active > 0 => Some("a stop in progress".into()),
            None => None,
        }
    }
}

/// One stop being confirmed, already counted in `StopState::active`: uncounted when
/// it ends — also when its future is dropped mid-way (a cancelled Abort, a client's
/// deadline), which before left `active` up for good and every later motion refused
/// as "a stop in progress". A stop dropped unconfirmed is handed to the stopper task
/// (`request_stop`), so it is still confirmed.
struct Active<'a> {
    core: &'a Core,
    cause: &'a str,
    done: bool,
}

impl<'a> Active<'a> {
    fn counted(core: &'a Core, cause: &'a str) -> Self {
        Self {
            core,
            cause,
            done: false,
        }
    }

    fn done(mut self) {
        self.done = true;
    }
}

impl Drop for Active<'_> {
    fn drop(&mut self) {
        lock(&self.core.table.stops).active -= 1;
        if !self.done && !self.core.shutdown.is_cancelled() {
            self.core.request_stop(self.cause);
        }
    }
}

impl Core {
    /// The stop path's counters and its last record.
    pub fn stop_stats(&self) -> (u64, u64, Option<StopRecord>) {
        let s = lock(&self.table.stops);
        (s.confirmed, s.unconfirmed, s.last.clone())
    }

    /// Stops requested so far.
    pub(crate) fn stops_requested(&self) -> u64 {
        lock(&self.table.stops).requested
    }

    /// The newest stop request's cause, for a move that was stopped.
    pub(crate) fn last_stop_cause(&self) -> String {
        lock(&self.table.stops).requested_cause.clone()
    }

    /// For a caller that cannot await: sends the abort now and has the stopper task
    /// confirm it.
    pub fn request_stop(&self, cause: &str) {
        self.table.driver.abort_now();
        {
            let mut s = lock(&self.table.stops);
            s.requested += 1;
            s.requested_cause = cause.to_string();
            match &mut s.pending {
                // One confirmation covers both; the first request's time counts.
                Some((c, _)) => {
                    if !c.contains(cause) {
                        c.push_str("; ");
                        c.push_str(cause);
                    }
                }
                None => s.pending = Some((cause.to_string(), Instant::now())),
            }
        }
        self.table.stop_wake.notify_one();
    }

    /// The stopper task: confirms every requested stop, until shutdown.
    pub(crate) async fn stopper(&self) {
        loop {
            tokio::select! {
                _ = self.shutdown.cancelled() => break,
                _ = self.table.stop_wake.notified() => {}
            }
            let Some((cause, since)) = lock(&self.table.stops).pending.clone() else {
                continue;
            };
            // Counted active before the pending request is taken, so `await_stops`
            // never sees neither.
            lock(&self.table.stops).active += 1;
            let active = Active::counted(self, &cause);
            lock(&self.table.stops).pending = None;
            let _ = self.confirm(&cause, since).await;
            active.done();
        }
    }

    /// Commands the stop and confirms it: Ok with the record once the controller
    /// reports standstill, Unavailable (and `stop-unconfirmed` latched) if nothing did.
    pub async fn stop_confirmed(&self, cause: &str) -> Result<StopRecord, CoreError> {
        let since = Instant::now();
        {
            let mut s = lock(&self.table.stops);
            s.requested += 1;
            s.requested_cause = cause.to_string();
            s.active += 1;
        }
        let active = Active::counted(self, cause);
        let r = self.confirm(cause, since).await;
        active.done();
        r
    }

    /// A stop pending or being confirmed: its cause ("a stop in progress" while
    /// confirmed). What `await_stops` waits out, and motion health reports.
    pub(crate) fn stop_unconfirmed(&self) -> Option<String> {
        lock(&self.table.stops).busy()
    }

    /// Waits (bounded) until no stop is pending or being confirmed; a motion request
    /// calls it before anything is sent.
    pub(crate) async fn await_stops(&self) -> Result<(), CoreError> {
        let deadline = Instant::now() + Duration::from_secs_f64(AWAIT_STOPS_S);
        loop {
            let Some(why) = self.stop_unconfirmed() else {
                return Ok(());
            };
            if Instant::now() >= deadline {
                return Err(CoreError::FailedPrecondition(format!(
                    "motion refused: the table's stop ({}) is not confirmed after {AWAIT_STOPS_S} s",
                    clip(&why)
                )));
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    /// The deceleration the set-up gives the controller (MA), in/s².
    fn setup_ma() -> i32 {
        DriverConfig::default()
            .setup
            .iter()
            .find_map(|c| match c {
                Command::Param(Param::Ma, n) => Some(*n),
                _ => None,
            })
            .unwrap_or(7)
    }

    /// How long one step of the escalation waits for standstill: twice the
    /// deceleration from the speed limit at the set-up's MA, and 50 ms of polling
    /// (MA7, 10 in/s: 2 × 0.1035 + 0.05 = 0.257 s).
    pub fn stop_step_budget_s(&self) -> f64 {
        let decel = ma_to_decel_in_s2(Self::setup_ma().clamp(0, 11) as u32);
        2.0 * self.cfg.table.limits.max_speed_in_s / decel + 0.05
    }

    async fn confirm(&self, cause: &str, since: Instant) -> Result<StopRecord, CoreError> {
        let budget = Duration::from_secs_f64(self.stop_step_budget_s());
        let ma = Self::setup_ma();
        let mut escalation = Escalation::Abort;
        let mut standstill = None;
        for step in [
            Escalation::Abort,
            Escalation::AbortAfterResync,
            Escalation::ServoOff,
        ] {
            escalation = step;
            match step {
                Escalation::Abort => {
                    let _ = self.table.driver.send(ABORT.to_vec()).await;
                }
                Escalation::AbortAfterResync => {
                    tracing::warn!(
                        "{cause}: the table did not confirm standstill after X; resynchronising and aborting again"
                    );
                    let _ = self.table.driver.resync_now().await;
                    let mut cmds = ABORT.to_vec();
                    cmds.push(Command::Param(Param::Ma, ma));
                    let _ = self.table.driver.send(cmds).await;
                    tokio::time::sleep(CONFIRM_POLL).await;
                    let _ = self.table.driver.send(ABORT.to_vec()).await;
                }
                Escalation::ServoOff | Escalation::Unconfirmed => {
                    tracing::warn!(
                        "{cause}: the table did not confirm standstill after X twice; turning the servo off"
                    );
                    let _ = self.table.driver.resync_now().await;
                    let mut cmds = ABORT.to_vec();
                    cmds.push(Command::ServoOffJ);
                    let _ = self.table.driver.send(cmds).await;
                }
            }
            if let Some(p) = self.standstill_within(budget).await {
                standstill = Some(p);
                break;
            }
        }
        let confirmed_s = since.elapsed().as_secs_f64();
        let record = StopRecord {
            cause: cause.to_string(),
            confirmed_s,
            escalation: if standstill.is_some() {
                escalation
            } else {
                Escalation::Unconfirmed
            },
            standstill_in: standstill.unwrap_or(f64::NAN),
        };
        {
            let mut s = lock(&self.table.stops);
            if standstill.is_some() {
                s.confirmed += 1;
            } else {
                s.unconfirmed += 1;
            }
            s.last = Some(record.clone());
        }
        match standstill {
            Some(p) => {
                tracing::info!(
                    escalation = record.escalation.name(),
                    confirmed_ms = confirmed_s * 1e3,
                    standstill_in = p,
                    "{cause}: standstill confirmed"
                );
                Ok(record)
            }
            None => {
                let why = format!(
                    "{cause}: the table did not confirm standstill within {confirmed_s:.2} s (X, X after a resynchronisation, servo off); no emergency-stop input is wired: use the table's own emergency stop"
                );
                self.raise(FaultKind::StopUnconfirmed, why.clone());
                Err(CoreError::Unavailable(why))
            }
        }
    }

    /// Polls until the controller reports standstill — the moving bit clear and the
    /// encoder unchanged (within [`STILL_TOLERANCE_IN`]) between two polls — and
    /// returns the encoder; None after `budget`.
    async fn standstill_within(&self, budget: Duration) -> Option<f64> {
        let deadline = Instant::now() + budget;
        let mut last: Option<f64> = None;
        loop {
            // Issued here, after the stop command (program order): never a read
            // from before it (the status source's newest is not consulted).
            let still = match self.read_status().await {
                Ok(s) => !s.moving(),
                Err(_) => false,
            };
            let here = if still {
                self.table.driver.position_in().await.ok()
            } else {
                None
            };
            match (here, last) {
                (Some(p), Some(q)) if (p - q).abs() <= STILL_TOLERANCE_IN => {
                    self.pipeline
                        .encoder_bits
                        .store(p.to_bits(), Ordering::Relaxed);
                    return Some(p);
                }
                _ => last = here,
            }
            if Instant::now() >= deadline {
                return None;
            }
            tokio::time::sleep(CONFIRM_POLL).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(start_paused = true)]
    async fn a_stop_is_confirmed_from_the_controller_and_recorded() {
        let (core, _state) = virtual_core("").await;
        core.move_absolute(0.5, true, None).await.unwrap();
        let world = core.virtual_world().unwrap().clone();
        let t = tokio::spawn({
            let core = core.clone();
            async move { core.move_absolute(11.0, true, None).await }
        });
        tokio::time::sleep(Duration::from_millis(400)).await;
        let r = core.stop_confirmed("test").await.unwrap();
        // Confirmed only once the controller's own motion has ended: the true
        // velocity is zero at the confirmation, and the decel from 10 in/s at MA7
        // (0.1035 s) lies inside the time it took.
        assert_eq!(world.true_state().velocity_in_s, 0.0);
        assert!(r.confirmed_s >= 10.0 / 96.6, "{r:?}");
        assert_eq!(r.escalation, Escalation::Abort);
        assert!((r.standstill_in - world.encoder_in()).abs() <= STILL_TOLERANCE_IN);
        // The waiting move does not report success: it was stopped.
        let e = t.await.unwrap().unwrap_err();
        assert!(
            matches!(&e, CoreError::Aborted(m) if m.contains("test")),
            "{e:?}"
        );
        assert_eq!(core.stop_stats().0, 1);
        core.stop().await;
    }

    #[tokio::test(start_paused = true)]
    async fn a_lapsed_lease_changes_hands_only_after_its_motion_is_confirmed_stopped() {
        // Issue 19, defect 1, without the gRPC layer's lease watch (nothing else ends
        // the lease here): A's 50 ms lease lapses under its no_wait move to 11 in,
        // and B asks for the lease. `Lease::grant` used to replace A: the table ran
        // on to 11 in with nobody owning it.
        let (core, _state) = virtual_core("").await;
        core.move_absolute(0.0, true, None).await.unwrap();
        let world = core.virtual_world().unwrap().clone();
        let (a, _) = core.lease_grant(0.05).await.unwrap();
        core.move_absolute(11.0, false, Some(&a)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(60)).await;
        // Lapsed, it moves nothing more.
        let e = core.move_absolute(5.0, false, Some(&a)).await.unwrap_err();
        assert!(
            matches!(&e, CoreError::FailedPrecondition(m) if m.contains("lapsed")),
            "{e:?}"
        );
        let (b, _) = core.lease_grant(1.0).await.unwrap();
        assert_ne!(a, b);
        // Granted only once still: from at most 0.06 s of MA7's ramp (5.8 in/s,
        // 0.174 in) the abort's ramp down adds as much: well short of 1 in.
        let st = world.true_state();
        assert_eq!(st.velocity_in_s, 0.0, "{st:?}");
        tokio::time::sleep(Duration::from_secs(2)).await;
        let here = core.table_report().await.unwrap().encoder_in;
        assert!(here < 1.0, "the table ran on to {here} in");
        let r = core.fault_records();
        assert!(r.iter().any(|r| r.kind == FaultKind::OwnerLost), "{r:?}");
        assert!(core.motion_permitted(Some(&a), true).is_err());
        core.stop().await;
    }

    #[tokio::test(start_paused = true)]
    async fn random_line_noise_mid_move_ends_in_a_confirmed_standstill() {
        // Issue 19, defect 2 with the probe's random bytes: whatever 64 bytes do to
        // the controller (deselect it, queue commands, change MA or F, turn the
        // servo off), once the daemon notices the stop is confirmed from the
        // controller and the table stays still. Measured by the truth (machine
        // position), since noise may also move the reported zero (Z, O).
        let (core, _state) = virtual_core("").await;
        let world = core.virtual_world().unwrap().clone();
        for seed in 1..=6u64 {
            let _ = core.clear_faults().await;
            core.home(true, None).await.unwrap();
            core.move_absolute(0.0, true, None).await.unwrap();
            let stops = core.stop_stats();
            let mover = tokio::spawn({
                let core = core.clone();
                async move { core.move_absolute(11.0, true, None).await }
            });
            tokio::time::sleep(Duration::from_millis(300)).await;
            core.inject(
                crate::lab::faults::FaultInjection::GarbageBytes,
                1.0,
                &crate::lab::faults::line_noise(seed, 64),
            )
            .unwrap();
            let r = mover.await.unwrap();
            tokio::time::sleep(Duration::from_secs(3)).await;
            let a = world.true_state();
            tokio::time::sleep(Duration::from_secs(2)).await;
            let b = world.true_state();
            assert_eq!(b.velocity_in_s, 0.0, "seed {seed}: {b:?} after {r:?}");
            assert_eq!(a.position_in, b.position_in, "seed {seed}: still moving");
            let after = core.stop_stats();
            if r.is_err() {
                // The daemon reported a stop: it confirmed one, short of 11 in (machine
                // 11.25): 0.3 s in, at most the two X steps of the escalation
                // (2 × 0.257 s) and 50 ms to notice, from 10 in/s.
                assert!(after.0 > stops.0, "seed {seed}: {r:?}, {after:?}");
                assert_eq!(after.1, stops.1, "seed {seed}: unconfirmed {after:?}");
                let bound =
                    0.25 + crate::table::units::MAX_VELOCITY_IN_S * (0.3 + 2.0 * 0.257 + 0.05);
                assert!(b.position_in < bound, "seed {seed}: ran on to {b:?}");
            }
        }
        core.stop().await;
    }
}
