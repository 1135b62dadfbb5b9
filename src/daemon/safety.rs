//! What keeps the table safe, as plain state with time passed in: the fault register
//! (latched faults block motion until cleared), the motion lease (one holder; motion
//! that outlives its call needs it), and the soft limits every motion is checked
//! against before a byte is sent.
//!
//! Invariants: no I/O and no clock reads here (times are arguments), so every rule is
//! unit-tested without a daemon; the daemon (`Core`) calls these and does the I/O
//! (aborting the table) itself.

use super::CoreError;
use crate::table::driver::contour_extent;
use crate::table::protocol::Frame;
use crate::table::units::{COUNTS_PER_INCH, SERVO_INTERRUPT_S};
use std::time::{Duration, Instant};

/// The kinds of fault the daemon records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FaultKind {
    /// The table ran into a limit switch.
    LimitSwitch,
    /// The controller reported FAULT (other than a limit) or COMMAND_ERROR on a move.
    TableFault,
    /// The serial link stopped answering (after the driver's resynchronisation).
    LinkLost,
    /// The driver had to resynchronise the link (drain, re-address) and then got its
    /// answer: noise, a stray byte, a short silence.
    LinkResync,
    /// The DAS failed and the sampling loop stopped.
    DasFailure,
    /// Samples were lost while moving: the estimate was degraded.
    Degraded,
    /// The converters saturated: the acceleration was not measured.
    Saturation,
    /// The sampling loop made no progress for longer than its watchdog allows.
    Watchdog,
    /// SystemService/EmergencyStop.
    EmergencyStop,
    /// A replayed recording was read to its end: the sampling loop stopped there.
    RecordingEnded,
    /// A motion's owner went away (call cancelled, deadline, lease expired): the
    /// table was stopped.
    OwnerLost,
    /// The stop path could not confirm standstill (X, X after a resynchronisation,
    /// servo off): the table may still be moving.
    StopUnconfirmed,
    /// The arm could not follow its move (`[lab] kind = "arm"`: a Cartesian line's IK
    /// failed on the way): it was stopped where it was.
    ArmFault,
}

impl FaultKind {
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::LimitSwitch => "limit-switch",
            FaultKind::TableFault => "table-fault",
            FaultKind::LinkLost => "link-lost",
            FaultKind::LinkResync => "link-resync",
            FaultKind::DasFailure => "das-failure",
            FaultKind::Degraded => "degraded-estimate",
            FaultKind::Saturation => "saturation",
            FaultKind::Watchdog => "watchdog",
            FaultKind::EmergencyStop => "emergency-stop",
            FaultKind::OwnerLost => "owner-lost",
            FaultKind::RecordingEnded => "recording-ended",
            FaultKind::StopUnconfirmed => "stop-unconfirmed",
            FaultKind::ArmFault => "arm-fault",
        }
    }

    /// Whether the fault latches (blocks motion until ClearFaults). Recorded but not
    /// latched: a degraded estimate (the table itself is fine, moving it to a ZUPT or a
    /// reference is how the estimate is repaired, and every sample says DEGRADED
    /// meanwhile), a stopped motion whose owner left (the stop was the remedy), and a
    /// link resynchronisation that got its answer, and a replay's end (nothing failed;
    /// health says NOT_SERVING as no sample comes). Saturation latches: the sensor saw
    /// more than its range (a collision, or a wrong range), which wants a look.
    pub fn latches(self) -> bool {
        !matches!(
            self,
            FaultKind::Degraded
                | FaultKind::OwnerLost
                | FaultKind::LinkResync
                | FaultKind::RecordingEnded
        )
    }
}

/// One kind's record: every episode counted, the first and the last.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultRecord {
    pub kind: FaultKind,
    /// The last episode's cause.
    pub cause: String,
    pub count: u64,
    pub first_unix_s: f64,
    pub last_unix_s: f64,
    /// Blocks motion until cleared.
    pub latched: bool,
}

/// The fault register.
#[derive(Debug, Default)]
pub struct Faults {
    records: Vec<FaultRecord>,
    /// Latching episodes raised so far.
    latches: u64,
}

impl Faults {
    /// Records one episode of `kind` (callers raise on the rising edge of a condition).
    pub fn raise(&mut self, kind: FaultKind, cause: impl Into<String>, now_unix_s: f64) {
        let cause = cause.into();
        let latched = kind.latches();
        self.latches += latched as u64;
        match self.records.iter_mut().find(|r| r.kind == kind) {
            Some(r) => {
                r.count += 1;
                r.last_unix_s = now_unix_s;
                r.cause = cause;
                r.latched |= latched;
            }
            None => self.records.push(FaultRecord {
                kind,
                cause,
                count: 1,
                first_unix_s: now_unix_s,
                last_unix_s: now_unix_s,
                latched,
            }),
        }
    }

    /// Latching episodes so far: a change while a move ran means a fault stopped it.
    pub fn latch_count(&self) -> u64 {
        self.latches
    }

    pub fn records(&self) -> &[FaultRecord] {
        &self.records
    }

    pub fn latched(&self) -> impl Iterator<Item = &FaultRecord> {
        self.records.iter().filter(|r| r.latched)
    }

    /// Motion is refused while a fault is latched.
    pub fn check_motion(&self) -> Result<(), CoreError> {
        let latched: Vec<String> = self
            .latched()
            .map(|r| format!("{} ({})", r.kind.name(), r.cause))
            .collect();
        if latched.is_empty() {
            Ok(())
        } else {
            Err(CoreError::FailedPrecondition(format!(
                "motion refused while faults are latched: {}; clear them with SystemService/ClearFaults",
                latched.join(", ")
            )))
        }
    }

    /// Unlatches every fault (the records and their counts stay); returns how many
    /// were latched.
    pub fn clear(&mut self) -> usize {
        let mut n = 0;
        for r in &mut self.records {
            n += r.latched as usize;
            r.latched = false;
        }
        n
    }
}

/// The motion lease: one holder at a time, kept alive by heartbeats.
#[derive(Debug, Default)]
pub struct Lease {
    held: Option<Held>,
    next: u64,
}

#[derive(Debug, Clone)]
struct Held {
    id: String,
    ttl: Duration,
    last_beat: Instant,
}

impl Lease {
    /// Grants a lease, or FAILED_PRECONDITION while another is held — alive, or
    /// lapsed but not yet ended: a lapsed holder's motion must be stopped (and
    /// confirmed) and its lease released first ([`Lease::lapsed`]), never replaced
    /// under it.
    pub fn grant(&mut self, ttl: Duration, now: Instant, salt: u64) -> Result<String, CoreError> {
        if let Some(h) = &self.held {
            return Err(CoreError::FailedPrecondition(
                if now.duration_since(h.last_beat) <= h.ttl {
                    "the table is leased by another client".into()
                } else {
                    "the table's lease lapsed and its motion is being stopped; try again".into()
                },
            ));
        }
        self.next += 1;
        let id = format!("L{}-{:016x}", self.next, salt);
        self.held = Some(Held {
            id: id.clone(),
            ttl,
            last_beat: now,
        });
        Ok(id)
    }

    /// The holder whose TTL passed without a heartbeat, if any (still holding until
    /// released).
    pub fn lapsed(&self, now: Instant) -> Option<String> {
        self.held
            .as_ref()
            .filter(|h| now.duration_since(h.last_beat) > h.ttl)
            .map(|h| h.id.clone())
    }

    /// A heartbeat; false if `id` no longer holds the lease.
    pub fn beat(&mut self, id: &str, now: Instant) -> bool {
        match &mut self.held {
            // A lapsed lease stays lapsed: a late heartbeat while its holder's stop
            // is being confirmed must not revive it (its holder could queue motion
            // that outlives the handover).
            Some(h) if h.id == id && now.saturating_duration_since(h.last_beat) <= h.ttl => {
                h.last_beat = now;
                true
            }
            _ => false,
        }
    }

    /// When `id`'s lease expires without another heartbeat (None: not held).
    pub fn deadline(&self, id: &str) -> Option<Instant> {
        self.held
            .as_ref()
            .filter(|h| h.id == id)
            .map(|h| h.last_beat + h.ttl)
    }

    /// Ends `id`'s lease; true if it was held.
    pub fn release(&mut self, id: &str) -> bool {
        if self.held.as_ref().is_some_and(|h| h.id == id) {
            self.held = None;
            true
        } else {
            false
        }
    }

    pub fn holder(&self) -> Option<&str> {
        self.held.as_ref().map(|h| h.id.as_str())
    }

    /// Whether a motion request naming `given` (the `iar-lease` metadata) may move the
    /// table. `outlives_call`: the motion continues after the RPC returns (no_wait),
    /// which needs the lease.
    pub fn check(&self, given: Option<&str>, outlives_call: bool) -> Result<(), CoreError> {
        match (self.holder(), given) {
            (Some(h), Some(g)) if h == g => Ok(()),
            (Some(_), _) => Err(CoreError::FailedPrecondition(
                "the table is leased by another client (send its id in `iar-lease`)".into(),
            )),
            (None, Some(g)) => Err(CoreError::FailedPrecondition(format!(
                "lease {:?} is not held (expired or released)",
                super::clip(g)
            ))),
            (None, None) if outlives_call => Err(CoreError::FailedPrecondition(
                "motion that outlives its call (no_wait) needs a lease: open TableService/Lease and send its id in the `iar-lease` metadata".into(),
            )),
            (None, None) => Ok(()),
        }
    }
}

/// The configured envelope of motion, in reported inches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftLimits {
    pub travel_min_in: f64,
    pub travel_max_in: f64,
    pub max_speed_in_s: f64,
    pub max_accel_in_s2: f64,
}

fn out_of_range(field: &'static str, value: f64, reason: String) -> CoreError {
    CoreError::OutOfRange {
        field,
        value: format!("{value}"),
        reason,
    }
}

impl SoftLimits {
    /// A point-to-point target.
    pub fn check_target(&self, field: &'static str, target_in: f64) -> Result<(), CoreError> {
        self.check_target_of(field, target_in, None)
    }

    /// A relative move of `distance_in` from `from_in`: the error names the distance
    /// given (the field's value) and the target it leads to.
    pub fn check_distance(
        &self,
        field: &'static str,
        distance_in: f64,
        from_in: f64,
    ) -> Result<(), CoreError> {
        self.check_target_of(field, distance_in, Some(from_in))
    }

    fn check_target_of(
        &self,
        field: &'static str,
        value: f64,
        from_in: Option<f64>,
    ) -> Result<(), CoreError> {
        let target_in = from_in.map_or(value, |f| f + value);
        if (self.travel_min_in..=self.travel_max_in).contains(&target_in) {
            Ok(())
        } else {
            let from = from_in.map_or(String::new(), |f| format!("from {f} in, the "));
            Err(out_of_range(
                field,
                value,
                format!(
                    "{from}target {target_in} in is outside the soft travel limits {}..={} in",
                    self.travel_min_in, self.travel_max_in
                ),
            ))
        }
    }

    /// A contour from `start_in`: every interrupt's position, speed and acceleration
    /// (exact for the servo's constant acceleration per interrupt: the extreme of
    /// each frame's parabola is at an end or where the velocity crosses zero).
    pub fn check_contour(&self, start_in: f64, frames: &[Frame]) -> Result<(), CoreError> {
        let per_in = 1.0 / COUNTS_PER_INCH;
        let dt = SERVO_INTERRUPT_S;
        let (mut x, mut v) = (0.0f64, 0.0f64); // counts, counts per interrupt
        let (mut lo, mut hi, mut vmax, mut amax) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for f in frames {
            let a = f.accel_counts_per_int2();
            let k = f.interrupts as f64;
            amax = amax.max(a.abs());
            let v_end = v + a * k;
            vmax = vmax.max(v.abs()).max(v_end.abs());
            let x_end = x + v * k + a * k * k / 2.0;
            lo = lo.min(x_end);
            hi = hi.max(x_end);
            // A turning point inside the frame.
            if a != 0.0 {
                let s = -v / a;
                if s > 0.0 && s < k {
                    let xs = x + v * s + a * s * s / 2.0;
                    lo = lo.min(xs);
                    hi = hi.max(xs);
                }
            }
            x = x_end;
            v = v_end;
        }
        debug_assert!((x - contour_extent(frames).0).abs() < 1e-6 * x.abs().max(1.0));
        let (lo_in, hi_in) = (start_in + lo * per_in, start_in + hi * per_in);
        if lo_in < self.travel_min_in || hi_in > self.travel_max_in {
            return Err(out_of_range(
                "frames",
                if hi_in > self.travel_max_in {
                    hi_in
                } else {
                    lo_in
                },
                format!(
                    "the contour from {start_in:.4} in spans {lo_in:.4}..={hi_in:.4} in, outside the soft travel limits {}..={} in",
                    self.travel_min_in, self.travel_max_in
                ),
            ));
        }
        let speed = vmax * per_in / dt;
        if speed > self.max_speed_in_s {
            return Err(out_of_range(
                "frames",
                speed,
                format!(
                    "the contour's peak speed {speed:.3} in/s exceeds the limit {} in/s",
                    self.max_speed_in_s
                ),
            ));
        }
        let accel = amax * per_in / (dt * dt);
        if accel > self.max_accel_in_s2 {
            return Err(out_of_range(
                "frames",
                accel,
                format!(
                    "the contour's peak acceleration {accel:.1} in/s² exceeds the limit {} in/s²",
                    self.max_accel_in_s2
                ),
            ));
        }
        if v.abs() * per_in / dt > 1e-3 {
            return Err(out_of_range(
                "frames",
                v * per_in / dt,
                "the contour does not end at rest".into(),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::driver::{STANDARD_MOVE, parse_contour};

    #[test]
    fn latching_faults_block_motion_until_cleared_and_keep_their_counts() {
        let mut f = Faults::default();
        assert!(f.check_motion().is_ok());
        f.raise(FaultKind::Degraded, "gap", 1.0);
        assert!(
            f.check_motion().is_ok(),
            "a degraded estimate does not latch"
        );
        f.raise(FaultKind::LimitSwitch, "+limit", 2.0);
        f.raise(FaultKind::LimitSwitch, "+limit again", 5.0);
        let e = f.check_motion().unwrap_err();
        assert!(
            matches!(&e, CoreError::FailedPrecondition(m) if m.contains("limit-switch")),
            "{e:?}"
        );
        let r = &f.records()[1];
        assert_eq!(
            (r.count, r.first_unix_s, r.last_unix_s),
            (2, 2.0, 5.0),
            "{r:?}"
        );
        assert_eq!(f.clear(), 1);
        assert!(f.check_motion().is_ok());
        assert_eq!(f.records().len(), 2, "records outlive the clear");
    }

    #[test]
    fn one_lease_holder_whose_lease_ends_without_heartbeats() {
        let t0 = Instant::now();
        let ttl = Duration::from_secs(1);
        let mut l = Lease::default();
        let a = l.grant(ttl, t0, 7).unwrap();
        assert!(l.grant(ttl, t0 + Duration::from_millis(500), 8).is_err());
        assert!(l.check(Some(&a), true).is_ok());
        assert!(l.check(None, false).is_err(), "others may not move");
        assert!(l.check(Some("L9-x"), false).is_err());
        assert!(l.beat(&a, t0 + Duration::from_millis(900)));
        assert_eq!(l.deadline(&a), Some(t0 + Duration::from_millis(1900)));
        // Past its TTL without a heartbeat the lease is not replaced under its holder
        // (whose motion would run on unowned): it is lapsed, to be ended first.
        let late = t0 + Duration::from_millis(2000);
        assert_eq!(l.lapsed(t0 + Duration::from_millis(1900)), None);
        assert_eq!(l.lapsed(late), Some(a.clone()));
        // A heartbeat arriving after the lapse (while the holder's stop is being
        // confirmed) does not revive it: still lapsed, its deadline unchanged.
        assert!(!l.beat(&a, late));
        assert_eq!(l.lapsed(late), Some(a.clone()));
        assert_eq!(l.deadline(&a), Some(t0 + Duration::from_millis(1900)));
        let e = l.grant(ttl, late, 9).unwrap_err();
        assert!(
            matches!(&e, CoreError::FailedPrecondition(m) if m.contains("lapsed")),
            "{e:?}"
        );
        assert_eq!(l.holder(), Some(a.as_str()));
        assert!(l.release(&a));
        let b = l.grant(ttl, late, 9).unwrap();
        assert_ne!(a, b);
        assert!(!l.beat(&a, t0 + Duration::from_millis(2001)));
        assert!(l.release(&b));
        assert!(l.check(None, true).is_err(), "no_wait needs a lease");
        assert!(l.check(None, false).is_ok());
    }

    #[test]
    fn the_standard_move_fits_the_default_envelope_and_its_extent_is_checked() {
        let lim = SoftLimits {
            travel_min_in: 0.0,
            travel_max_in: 11.5,
            max_speed_in_s: 12.0,
            max_accel_in_s2: 200.0,
        };
        let f = parse_contour(STANDARD_MOVE).unwrap();
        // By hand: 229 067.68 counts at 64 000 counts/in = 3.579 in; peak speed
        // 208·100381/65536 counts per 0.498 ms interrupt = 318.6 counts / 0.498 ms
        // = 9.996 in/s; acceleration 1.5317 counts/int² = 96.5 in/s².
        assert!(lim.check_contour(0.0, &f).is_ok());
        assert!(lim.check_contour(7.9, &f).is_ok()); // ends at 11.479
        let e = lim.check_contour(8.0, &f).unwrap_err();
        assert!(
            matches!(
                e,
                CoreError::OutOfRange {
                    field: "frames",
                    ..
                }
            ),
            "{e:?}"
        );
        let slow = SoftLimits {
            max_speed_in_s: 9.9,
            ..lim
        };
        assert!(slow.check_contour(0.0, &f).is_err());
        let gentle = SoftLimits {
            max_accel_in_s2: 90.0,
            ..lim
        };
        assert!(gentle.check_contour(0.0, &f).is_err());
        assert!(lim.check_target("position_in", 11.5).is_ok());
        assert!(lim.check_target("position_in", 11.9).is_err());
        assert!(lim.check_target("position_in", -0.1).is_err());
        // A relative move names the distance it was given, not the target (issue 19
        // item 8: `distance_in = 11.9` for a 2 in move from 9.9).
        let e = lim.check_distance("distance_in", 2.0, 9.9).unwrap_err();
        let CoreError::OutOfRange {
            field,
            value,
            reason,
        } = e
        else {
            panic!("{e:?}")
        };
        assert_eq!((field, value.as_str()), ("distance_in", "2"));
        assert!(
            reason.contains("from 9.9 in") && reason.contains("target 11.9"),
            "{reason}"
        );
        assert!(lim.check_distance("distance_in", -2.0, 9.9).is_ok());
    }
}
