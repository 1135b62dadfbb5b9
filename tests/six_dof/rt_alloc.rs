//! Issue 23 item 6: the arm's real-time loop (`daemon::arm::rt`) keeps the sampling
//! thread's invariant: after start it never allocates or frees, whatever it is asked
//! (a joint move, a straight line whose heap box it hands back, a station fix, a
//! stop), counted by the binary's allocator on that thread alone.

use crate::{HEAP_OPS, WATCH};
use iar::daemon::arm::rt::{self, ArmCmd, ArmRtParts};
use iar::daemon::arm::{Planner, lab_params};
use iar::daemon::config::RawConfig;
use iar::experiment::iso9283::run::calibrated_lab;
use iar::sampler::{SamplerShared, Wakeup};
use nalgebra::Vector3;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[test]
fn the_arm_real_time_loop_never_touches_the_heap_after_start() {
    let cfg = RawConfig::default().validate().unwrap();
    let station = Vector3::from(cfg.arm.station_m);
    let (lab, _) = calibrated_lab(&lab_params(&cfg), &station).unwrap();
    let planner = Planner {
        model: lab.sim().model().clone(),
        workspace: iar::arm::Workspace::new(
            cfg.arm.workspace_min_m.into(),
            cfg.arm.workspace_max_m.into(),
        )
        .unwrap(),
        joint: iar::arm::JointLimits::default(),
        cartesian: iar::arm::CartesianLimits::default(),
    };
    let q0 = lab.planned_end_rad();
    let (mut cmd, cmd_rx) = rtrb::RingBuffer::new(rt::COMMAND_RING);
    let (pose_tx, mut poses) = rtrb::RingBuffer::new(rt::POSE_RING);
    let (ret_tx, mut retired) = rtrb::RingBuffer::new(rt::RETIRED_RING);
    let parts = ArmRtParts {
        lab,
        commands: cmd_rx,
        poses: pose_tx,
        retired: ret_tx,
        wake: Arc::new(Wakeup::new().unwrap()),
    };
    let shared = Arc::new(SamplerShared::default());
    let stop = Arc::new(AtomicBool::new(false));
    let before = HEAP_OPS.load(Ordering::Relaxed);
    let thread = {
        let (shared, stop) = (shared.clone(), stop.clone());
        std::thread::spawn(move || {
            WATCH.with(|w| w.set(true));
            let r = rt::run(parts, shared, stop);
            WATCH.with(|w| w.set(false));
            r
        })
    };
    let mut last = None;
    let mut drain = |until: Instant, last: &mut Option<iar::daemon::arm::PoseEstimate>| {
        while Instant::now() < until {
            while let Ok(p) = poses.pop() {
                *last = Some(p);
            }
            while retired.pop().is_ok() {}
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    let soon = |s: f64| Instant::now() + Duration::from_secs_f64(s);
    drain(soon(0.4), &mut last);
    // A joint move, then a straight line from its end, then a stop mid-line, then a
    // station-side fix refused (not at rest) or taken: every path of `apply`.
    let mut q1 = q0;
    q1[0] += 0.1;
    let m = planner.joints(&q0, &q1).unwrap();
    let dur = m.duration_s();
    push_move(&mut cmd, 1, m, 0);
    drain(soon(dur + 0.6), &mut last);
    let p = last.expect("poses");
    assert!(p.settled, "the joint move settled");
    let to = p.joints_pose.translation.vector + Vector3::new(0.05, 0.0, 0.0);
    let line = planner.line(&p.q_command_rad, &to).unwrap();
    push_move(&mut cmd, 2, line, 0);
    drain(soon(0.3), &mut last);
    assert!(cmd.push(ArmCmd::Stop { id: 3 }).is_ok());
    assert!(cmd.push(ArmCmd::Fix { id: 4 }).is_ok());
    drain(soon(0.8), &mut last);
    // A move that does not start where the arm rests: refused, handed back; and one
    // that a stop overtook (issued after stop 0, the loop has applied stop 3).
    push_move(&mut cmd, 5, planner.joints(&q1, &q0).unwrap(), 3);
    drain(soon(0.2), &mut last);
    let back = planner.joints(&last.unwrap().q_command_rad, &q0).unwrap();
    push_move(&mut cmd, 6, back, 0);
    drain(soon(0.2), &mut last);
    stop.store(true, Ordering::Relaxed);
    let (_parts, err) = thread.join().unwrap();
    assert!(err.is_none(), "{err:?}");
    let p = last.unwrap();
    assert_eq!(p.last_cmd, 6);
    assert_eq!(p.last_stop, 3);
    assert_eq!(
        p.move_refused, 6,
        "a move issued before stop 3 is refused after it"
    );
    assert!(p.settled, "and the arm did not move for it");
    assert!(p.last_fix == 4 || p.fix_refused == 4);
    assert!(shared.samples.load(Ordering::Relaxed) > 1000);
    let ops = HEAP_OPS.load(Ordering::Relaxed) - before;
    assert_eq!(ops, 0, "the real-time loop touched the heap {ops} times");
}

/// Queues a move for the loop (the ring has room: the test pushes a few at a time).
fn push_move(
    cmd: &mut rtrb::Producer<ArmCmd>,
    id: u64,
    traj: iar::arm::Trajectory,
    after_stop: u64,
) {
    assert!(
        cmd.push(ArmCmd::Move {
            id,
            traj,
            after_stop
        })
        .is_ok(),
        "the command ring took move {id}"
    );
}
