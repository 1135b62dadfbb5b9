//! The arm's real-time thread: owns the arm lab ([`ArmLab`]: the simulated arm, its
//! IMU, the error-state filter and the stand-still detector) and steps it on the wall
//! clock, one IMU sample per `sample_dt_s`, as `sampler` steps the DAS.
//!
//! **Invariant** (the sampling thread's): after start it never allocates, locks, logs
//! or blocks except for the deadline sleep. Commands come in on an `rtrb` ring; poses
//! go out on another (a full ring is an overrun, counted, and a gap in the sequence);
//! a trajectory that ends (done or stopped) goes back on a third, so that a Cartesian
//! line's heap box is freed on the runtime, never here; counters are atomics
//! (`SamplerShared`, the table's sampler's); the bridge is woken through an eventfd.
//!
//! Pacing: sample k is due at `w₀ + k·dt`. A late wake-up computes every sample due
//! since (the simulated IMU has no buffer to overflow: nothing is lost, the samples
//! are late, and their lateness is the period error); on hardware an IMU's FIFO
//! would bound the catch-up.

use super::PoseEstimate;
use crate::arm::Trajectory;
use crate::lab::arm_lab::{ArmLab, ArmLabError};
use crate::sampler::{SamplerShared, Wakeup};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What the runtime asks of the loop; `id`s are the runtime's, increasing.
pub enum ArmCmd {
    /// Start this trajectory (it must start where the arm's command rests), unless a
    /// stop later than `after_stop` (the last the runtime had issued when it checked
    /// the move) has been applied: then it is refused.
    Move {
        id: u64,
        traj: Trajectory,
        after_stop: u64,
    },
    /// Stop the arm at once ([`ArmLab::stop`]).
    Stop { id: u64 },
    /// A station fix, if the arm is settled ([`ArmLab::station_fix`]).
    Fix { id: u64 },
}

/// The arm counts as settled once it has stayed below the settle rate this long: a
/// link still ringing passes below it at each turn of its oscillation, and the
/// instant test then reads settled for a moment (seen: a move answered settled and
/// the next move, 1 ms later, was refused as not settled).
pub const SETTLE_HOLD_S: f64 = 0.25;

/// Ring sizes: commands, poses (≈ 4 s at 1 kHz), retired trajectories.
pub const COMMAND_RING: usize = 64;
pub const POSE_RING: usize = 4096;
pub const RETIRED_RING: usize = 64;

/// What the loop owns.
pub struct ArmRtParts {
    pub lab: ArmLab,
    pub commands: rtrb::Consumer<ArmCmd>,
    pub poses: rtrb::Producer<PoseEstimate>,
    pub retired: rtrb::Producer<Trajectory>,
    pub wake: Arc<Wakeup>,
}

/// The loop's running record, copied into every pose.
#[derive(Debug, Clone, Copy, Default)]
struct Marks {
    last_cmd: u64,
    last_stop: u64,
    last_fix: u64,
    fix_refused: u64,
    move_refused: u64,
    fixes: u64,
    faults: u64,
    last_update_t_s: Option<f64>,
    /// Since when the arm has been below the settle rate with no command.
    still_since_t_s: Option<f64>,
}

fn unix_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

/// Runs until `stop` (or a filter error, returned). `shared.running` is true while
/// it runs.
pub fn run(
    mut parts: ArmRtParts,
    shared: Arc<SamplerShared>,
    stop: Arc<AtomicBool>,
) -> (ArmRtParts, Option<String>) {
    let dt_s = parts.lab.imu().sample_dt_s();
    let w0 = Instant::now();
    let mut k: u64 = 0;
    let mut seq: u64 = 0;
    let mut marks = Marks::default();
    shared.running.store(true, Ordering::Relaxed);
    let err = loop {
        if stop.load(Ordering::Relaxed) {
            break None;
        }
        let due = w0 + Duration::from_secs_f64((k + 1) as f64 * dt_s);
        let now = Instant::now();
        if now < due {
            std::thread::sleep(due - now);
        }
        let woke = Instant::now();
        let late = woke.saturating_duration_since(due);
        shared.record(late);
        if late > Duration::from_secs_f64(dt_s) {
            shared.late_wakeups.fetch_add(1, Ordering::Relaxed);
        }
        // Every sample due by now.
        let mut failed = None;
        loop {
            while let Ok(c) = parts.commands.pop() {
                apply(&mut parts, c, &mut marks);
            }
            match step(&mut parts, &mut marks, &mut seq) {
                Ok(Some(pose)) => {
                    if parts.poses.push(pose).is_err() {
                        shared.overruns.fetch_add(1, Ordering::Relaxed);
                    } else {
                        shared.samples.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Ok(None) => {
                    shared.lost_samples.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    failed = Some(e);
                    break;
                }
            };
            for t in parts.lab.take_retired().into_iter().flatten() {
                // The ring is drained every wake-up; full, the box is freed here
                // rather than kept (it cannot be, without allocating).
                let _ = parts.retired.push(t);
            }
            k += 1;
            if w0 + Duration::from_secs_f64((k + 1) as f64 * dt_s) > Instant::now() {
                break;
            }
        }
        parts.wake.wake();
        if let Some(e) = failed {
            break Some(e);
        }
    };
    shared.running.store(false, Ordering::Relaxed);
    parts.wake.wake();
    (parts, err)
}

fn apply(parts: &mut ArmRtParts, c: ArmCmd, marks: &mut Marks) {
    match c {
        ArmCmd::Move {
            id,
            traj,
            after_stop,
        } => {
            marks.last_cmd = marks.last_cmd.max(id);
            let end = parts.lab.planned_end_rad();
            let start = traj.start_joints();
            let continuous = (0..6).all(|i| (start[i] - end[i]).abs() <= 1e-6);
            if continuous && marks.last_stop <= after_stop {
                // The runtime checked the duration (the only other refusal): the
                // trajectory is queued and comes back through `take_retired`.
                if parts.lab.command(traj).is_err() {
                    marks.move_refused = id;
                }
            } else {
                marks.move_refused = id;
                let _ = parts.retired.push(traj);
            }
        }
        ArmCmd::Stop { id } => {
            parts.lab.stop();
            marks.last_cmd = marks.last_cmd.max(id);
            marks.last_stop = marks.last_stop.max(id);
        }
        ArmCmd::Fix { id } => {
            marks.last_cmd = marks.last_cmd.max(id);
            if parts.lab.is_settled() && parts.lab.station_fix().is_ok() {
                marks.last_fix = id;
                marks.fixes += 1;
            } else {
                marks.fix_refused = id;
            }
        }
    }
}

/// One IMU sample through the lab, as a pose; `None` when the sample was lost to a
/// trajectory fault (the arm then stopped); `Err` when the filter refused a sample.
fn step(
    parts: &mut ArmRtParts,
    marks: &mut Marks,
    seq: &mut u64,
) -> Result<Option<PoseEstimate>, String> {
    let s = match parts.lab.step() {
        Ok(s) => s,
        Err(ArmLabError::Trajectory { .. }) => {
            parts.lab.stop();
            parts.lab.clear_fault();
            marks.faults += 1;
            *seq += 1;
            return Ok(None);
        }
        Err(_) => return Err("the pose filter refused an IMU sample".into()),
    };
    *seq += 1;
    let t = s.arm.t_s;
    if s.updated {
        marks.last_update_t_s = Some(t);
    }
    let since = |x: Option<f64>| x.map_or(-1.0, |x| t - x);
    if parts.lab.is_settled() {
        marks.still_since_t_s.get_or_insert(t);
    } else {
        marks.still_since_t_s = None;
    }
    let settled = marks
        .still_since_t_s
        .is_some_and(|t0| t - t0 >= SETTLE_HOLD_S);
    let mut cov = [0.0; 36];
    for r in 0..6 {
        for c in 0..6 {
            cov[r * 6 + c] = s.pose_cov[(r, c)];
        }
    }
    Ok(Some(PoseEstimate {
        sequence: *seq,
        sample_time_s: t,
        wall_time_unix_ns: unix_ns(),
        p_m: s.p_now_m,
        q_nb: s.q_now,
        v_m_s: s.nav.v_n_mps,
        omega_b_rad_s: s.imu.gyro_rad_s - parts.lab.filter().gyro_bias_rad_s(),
        covariance: cov,
        joints_pose: s.arm.pose_joints,
        true_pose: s.arm.pose_true,
        q_joint_rad: s.arm.q_joint_sensor_rad,
        q_command_rad: s.arm.q_command_rad,
        moving: s.arm.moving || !settled,
        settled,
        since_zupt_s: since(marks.last_update_t_s),
        since_fix_s: since(parts.lab.last_fix_t_s()),
        last_cmd: marks.last_cmd,
        last_stop: marks.last_stop,
        last_fix: marks.last_fix,
        fix_refused: marks.fix_refused,
        move_refused: marks.move_refused,
        fixes: marks.fixes,
        faults: marks.faults,
        state: super::PoseMotion::AtRest,
    }))
}
