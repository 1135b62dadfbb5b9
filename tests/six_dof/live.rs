//! Issue 23 item 6: the daemon's live arm lab (`[lab] kind = "arm"`), driven as a
//! user drives it: `iard` started as a process with a config file, then its gRPC API
//! (PoseService, ArmService, SystemService) with generated clients.

use iar::grpc::pb;
use pb::arm_service_client::ArmServiceClient;
use pb::pose_service_client::PoseServiceClient;
use pb::position_service_client::PositionServiceClient;
use pb::system_service_client::SystemServiceClient;
use std::time::{Duration, Instant};
use tonic::Code;
use tonic::transport::Channel;

/// The arm's default station (the UR5e's ISO cube's P1) and box (the cube grown by
/// 0.15 m): the documented defaults of `[arm]`.
const STATION_M: [f64; 3] = [-0.55, -0.15, 0.25];

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// iard with `[lab] kind = "arm"` (and `extra`) as a process, killed on drop.
struct ArmDaemon {
    child: std::process::Child,
    url: String,
    state: tempfile::TempDir,
}

impl Drop for ArmDaemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl ArmDaemon {
    fn start(extra: &str) -> Self {
        let state = tempfile::tempdir().unwrap();
        let cfg = state.path().join("iard.toml");
        // SCHED_FIFO where permitted (CI runs as root); refused, a warning.
        std::fs::write(
            &cfg,
            format!("[lab]\nkind = \"arm\"\n[rt]\npriority = 50\n{extra}"),
        )
        .unwrap();
        let port = free_port();
        let log = std::fs::File::create(state.path().join("stderr.log")).unwrap();
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
            .args(["--web-listen", ""])
            .args(["--config", cfg.to_str().unwrap()])
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .args(["--state-dir", state.path().to_str().unwrap()])
            .stderr(log)
            .spawn()
            .unwrap();
        let d = Self {
            child,
            url: format!("http://127.0.0.1:{port}"),
            state,
        };
        rt().block_on(async {
            let deadline = Instant::now() + Duration::from_secs(60);
            loop {
                if let Ok(mut c) = PoseServiceClient::connect(d.url.clone()).await
                    && c.get_pose(pb::GetPoseRequest {}).await.is_ok()
                {
                    break;
                }
                assert!(
                    Instant::now() < deadline,
                    "iard (arm) did not come up: {}",
                    d.log()
                );
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        });
        d
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.state.path().join("stderr.log")).unwrap_or_default()
    }

    async fn channel(&self) -> Channel {
        Channel::from_shared(self.url.clone())
            .unwrap()
            .connect()
            .await
            .unwrap()
    }
}

fn pos(p: &Option<pb::Pose>) -> [f64; 3] {
    let p = p.as_ref().expect("a pose");
    [p.x_m, p.y_m, p.z_m]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// √(trace) of the position block: the 1-σ of the position error's length.
fn sigma_m(s: &pb::PoseSample) -> f64 {
    let c = &s.covariance;
    (c[0] + c[7] + c[14]).sqrt()
}

async fn pose(ch: &Channel) -> pb::PoseSample {
    PoseServiceClient::new(ch.clone())
        .get_pose(pb::GetPoseRequest {})
        .await
        .unwrap()
        .into_inner()
}

async fn status(ch: &Channel) -> pb::SystemStatus {
    SystemServiceClient::new(ch.clone())
        .get_status(pb::GetStatusRequest {})
        .await
        .unwrap()
        .into_inner()
}

/// A pushed pose stream, every sample, collected on a task until `stop` fires.
fn collect(
    ch: &Channel,
) -> (
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<(Vec<pb::PoseSample>, u64)>,
) {
    let (tx, mut rx) = tokio::sync::oneshot::channel::<()>();
    let ch = ch.clone();
    let h = tokio::spawn(async move {
        let mut s = PoseServiceClient::new(ch)
            .stream_pose(pb::StreamPositionRequest {
                max_rate_hz: 0.0,
                batch_size: 16,
                lag_policy: pb::LagPolicy::Lossless as i32,
            })
            .await
            .unwrap()
            .into_inner();
        let (mut out, mut gaps) = (Vec::new(), 0);
        loop {
            tokio::select! {
                _ = &mut rx => break,
                m = s.message() => match m.unwrap() {
                    Some(b) => { gaps += b.gap_count; out.extend(b.samples); }
                    None => break,
                },
            }
        }
        (out, gaps)
    });
    (tx, h)
}

/// At rest at the station after start: the pose is the flange's (the estimate within
/// 3σ of the truth, σ from the served covariance), the joint sensors' pose is off by
/// the droop the estimate sees and they do not (more than 3σ), the covariance is a
/// covariance (symmetric, positive diagonal) and the quaternion a unit one; samples
/// come at the IMU's rate on the wall clock (economy: 1 kHz), consecutive, none lost.
#[test]
fn live_arm_pose_at_the_station_is_the_flanges_with_an_honest_sigma() {
    let d = ArmDaemon::start("");
    rt().block_on(async {
        let ch = d.channel().await;
        let p = pose(&ch).await;
        let truth = pos(&p.true_pose);
        assert!(dist(truth, STATION_M) < 2e-3, "at the station: {truth:?}");
        let (e_inertial, e_joints, s) = (
            dist(pos(&p.pose), truth),
            dist(pos(&p.joints_pose), truth),
            sigma_m(&p),
        );
        assert!(e_inertial < 3.0 * s, "inertial error {e_inertial} vs σ {s}");
        assert!(
            e_joints > 3.0 * s,
            "the droop {e_joints} m is not seen by the joints"
        );
        assert_eq!(p.covariance.len(), 36);
        for r in 0..6 {
            assert!(p.covariance[r * 6 + r] > 0.0);
            for c in 0..6 {
                let (a, b) = (p.covariance[r * 6 + c], p.covariance[c * 6 + r]);
                assert!((a - b).abs() <= 1e-12 * (a.abs() + b.abs()) + 1e-30);
            }
        }
        let q = p.pose.as_ref().unwrap();
        let n = (q.qw * q.qw + q.qx * q.qx + q.qy * q.qy + q.qz * q.qz).sqrt();
        assert!((n - 1.0).abs() < 1e-9);
        assert_eq!(p.state, pb::MotionState::AtRest as i32);
        assert!(p.time_since_fix_s >= 0.0, "the start-up station fix");
        // The stream: two wall seconds of consecutive samples at 1 kHz.
        let (stop, h) = collect(&ch);
        let t = Instant::now();
        tokio::time::sleep(Duration::from_secs(2)).await;
        let wall = t.elapsed().as_secs_f64();
        let _ = stop.send(());
        let (samples, gaps) = h.await.unwrap();
        assert_eq!(gaps, 0);
        for w in samples.windows(2) {
            assert_eq!(w[1].sequence, w[0].sequence + 1);
        }
        let span = samples.last().unwrap().sample_time_s - samples[0].sample_time_s;
        assert!(
            (span - wall).abs() < 0.2,
            "{span} s of samples in {wall} s of wall time"
        );
        let rate = (samples.len() - 1) as f64 / span;
        assert!((rate - 1000.0).abs() < 1.0, "{rate} Hz");
        // The single-axis services say what this daemon is.
        let e = PositionServiceClient::new(ch.clone())
            .get_position(pb::GetPositionRequest {})
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::Unavailable);
        assert!(e.message().contains("lab.kind"), "{}", e.message());
        assert_eq!(status(&ch).await.lab_kind, "arm");
    });
}

/// A straight line 0.1 m along x from the station: the call answers once the arm
/// has settled; the joint sensors' FK ends on the target (within the IK's 1e-6 m
/// tolerance, the controller's own view); the stream shows the arm MOVING and then AT_REST,
/// lossless; and the inertial estimate at the end is within 3σ of the truth, the
/// joints further off than that (the droop, changed by the move). A target outside the
/// box, and a joint move whose path leaves it, are refused OUT_OF_RANGE naming the
/// field, and the arm has not moved.
#[test]
fn live_arm_line_move_ends_on_target_and_moves_outside_the_box_are_refused() {
    let d = ArmDaemon::start("");
    rt().block_on(async {
        let ch = d.channel().await;
        let mut arm = ArmServiceClient::new(ch.clone());
        let before = pose(&ch).await;
        // Outside the box (z below −0.1 m): refused before any motion.
        let e = arm
            .move_linear(pb::MoveLinearRequest {
                x_m: STATION_M[0],
                y_m: STATION_M[1],
                z_m: -0.3,
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::OutOfRange, "{}", e.message());
        assert!(e.message().contains("z_m"), "{}", e.message());
        let e = arm
            .move_joints(pb::MoveJointsRequest {
                joints_rad: vec![0.0; 5],
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument);
        assert!(e.message().contains("joints_rad"), "{}", e.message());
        // The base swung by −1.2 rad carries the flange (≈ 0.57 m from the base's
        // axis) through y > 0.2 m, the box's edge.
        let mut q = before.joints_rad.clone();
        q[0] -= 1.2;
        let e = arm
            .move_joints(pb::MoveJointsRequest {
                joints_rad: q,
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::OutOfRange, "{}", e.message());
        assert!(e.message().contains("workspace"), "{}", e.message());
        let now = pose(&ch).await;
        assert_eq!(
            now.joints_rad, before.joints_rad,
            "a refused move moved the arm"
        );

        let (stop, h) = collect(&ch);
        tokio::time::sleep(Duration::from_millis(100)).await;
        let target = [STATION_M[0] + 0.1, STATION_M[1], STATION_M[2]];
        let st = arm
            .move_linear(pb::MoveLinearRequest {
                x_m: target[0],
                y_m: target[1],
                z_m: target[2],
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        assert!(!st.moving);
        assert!(
            dist(pos(&st.joints_pose), target) < 1e-5,
            "{:?}",
            st.joints_pose
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
        let _ = stop.send(());
        let (samples, gaps) = h.await.unwrap();
        assert_eq!(gaps, 0);
        let moving = samples
            .iter()
            .position(|s| s.state == pb::MotionState::Moving as i32)
            .expect("MOVING during the line");
        assert!(
            samples[moving..]
                .iter()
                .any(|s| s.state == pb::MotionState::AtRest as i32)
        );
        let end = samples.last().unwrap();
        assert_eq!(end.state, pb::MotionState::AtRest as i32);
        let truth = pos(&end.true_pose);
        assert!(dist(truth, target) < 2e-3);
        let s = sigma_m(end);
        assert!(
            dist(pos(&end.pose), truth) < 3.0 * s,
            "{} vs σ {s}",
            dist(pos(&end.pose), truth)
        );
        assert!(dist(pos(&end.joints_pose), truth) > 3.0 * s);
    });
}

/// EmergencyStop in the middle of a joint move: the move's call ends ABORTED; the
/// E-stop answers only once the arm is at rest (the truth moves < 10 µm in the next
/// half second, where the move would have gone on at ≈ 0.5 m/s); the arm stopped well
/// short of the target; the fault is latched, later moves are FAILED_PRECONDITION
/// naming it, ArmService's health is NOT_SERVING; ClearFaults lets the arm move
/// again. The braking itself is `arm_stop_brakes_each_motor_as_the_servos_closed_form`.
#[test]
fn live_arm_emergency_stop_halts_a_move_and_latches_until_cleared() {
    let d = ArmDaemon::start("");
    rt().block_on(async {
        let ch = d.channel().await;
        let start = pose(&ch).await;
        let mut target = start.joints_rad.clone();
        target[0] += 0.6;
        let mover = {
            let ch = ch.clone();
            let target = target.clone();
            tokio::spawn(async move {
                ArmServiceClient::new(ch)
                    .move_joints(pb::MoveJointsRequest {
                        joints_rad: target,
                        ..Default::default()
                    })
                    .await
            })
        };
        tokio::time::sleep(Duration::from_millis(700)).await;
        let r = SystemServiceClient::new(ch.clone())
            .emergency_stop(pb::EmergencyStopRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.mode, "arm");
        assert!(!r.moving);
        let at_stop = pose(&ch).await;
        let e = mover.await.unwrap().unwrap_err();
        assert_eq!(e.code(), Code::Aborted, "{}", e.message());
        tokio::time::sleep(Duration::from_millis(500)).await;
        let later = pose(&ch).await;
        let drift = dist(pos(&at_stop.true_pose), pos(&later.true_pose));
        assert!(
            drift < 1e-5,
            "the arm moved {drift} m after its stop was confirmed"
        );
        assert!(
            (later.joints_rad[0] - target[0]).abs() > 0.15,
            "stopped at {} of a move to {}",
            later.joints_rad[0],
            target[0]
        );
        let e = ArmServiceClient::new(ch.clone())
            .move_joints(pb::MoveJointsRequest {
                joints_rad: start.joints_rad.clone(),
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::FailedPrecondition);
        assert!(e.message().contains("emergency-stop"), "{}", e.message());
        let s = status(&ch).await;
        assert!(s.motion_not_serving.contains("emergency-stop"));
        assert_eq!(s.last_stop_cause, "emergency-stop");
        assert!(s.stops_confirmed >= 1);
        SystemServiceClient::new(ch.clone())
            .clear_faults(pb::ClearFaultsRequest {})
            .await
            .unwrap();
        let st = ArmServiceClient::new(ch.clone())
            .move_to_station(pb::MoveToStationRequest {})
            .await
            .unwrap()
            .into_inner();
        assert!(dist(pos(&st.joints_pose), STATION_M) < 1e-5);
        assert!(st.station_fixes >= 1);
    });
}

/// A move whose call goes away (its deadline passes in the client) stops the arm:
/// `owner-lost` is recorded (not latched), the stop confirmed, the arm at rest short
/// of the target. Then SIGTERM in the middle of another move: iard stops the arm,
/// confirms it and exits 0.
#[test]
fn live_arm_move_whose_caller_leaves_is_stopped_and_sigterm_stops_the_arm() {
    let mut d = ArmDaemon::start("");
    rt().block_on(async {
        let ch = d.channel().await;
        let start = pose(&ch).await;
        let mut target = start.joints_rad.clone();
        target[0] += 0.6;
        let mut req = tonic::Request::new(pb::MoveJointsRequest {
            joints_rad: target.clone(),
            ..Default::default()
        });
        req.set_timeout(Duration::from_millis(500));
        let e = ArmServiceClient::new(ch.clone())
            .move_joints(req)
            .await
            .unwrap_err();
        // tonic's client ends the call itself at its deadline (CANCELLED, or the
        // server's DEADLINE_EXCEEDED if that comes first).
        assert!(
            matches!(e.code(), Code::Cancelled | Code::DeadlineExceeded),
            "{e:?}"
        );
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let s = status(&ch).await;
        let r = s
            .fault_records
            .iter()
            .find(|r| r.kind == "owner-lost")
            .expect("owner-lost recorded");
        assert!(!r.latched);
        assert_eq!(s.last_stop_cause, "owner-lost");
        assert!(s.stops_confirmed >= 1 && s.stops_unconfirmed == 0);
        let p = pose(&ch).await;
        assert_eq!(p.state, pb::MotionState::AtRest as i32);
        assert!((p.joints_rad[0] - target[0]).abs() > 0.15);
        assert!(p.joints_rad[0] > start.joints_rad[0] + 0.01, "it had moved");
        // SIGTERM during a move.
        let back = start.joints_rad.clone();
        let mover = {
            let ch = ch.clone();
            tokio::spawn(async move {
                ArmServiceClient::new(ch)
                    .move_joints(pb::MoveJointsRequest {
                        joints_rad: back,
                        ..Default::default()
                    })
                    .await
            })
        };
        tokio::time::sleep(Duration::from_millis(400)).await;
        // SAFETY: a signal to our own child.
        unsafe { libc::kill(d.child.id() as i32, libc::SIGTERM) };
        let _ = mover.await;
    });
    let t = Instant::now();
    let code = loop {
        if let Some(c) = d.child.try_wait().unwrap() {
            break c;
        }
        assert!(t.elapsed() < Duration::from_secs(5), "iard did not exit");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(code.code(), Some(0), "{}", d.log());
    assert!(d.log().contains("standstill confirmed"), "{}", d.log());
}

/// `[lab] kind` and `[arm]` errors name the key and the value; iard exits 2.
#[test]
fn live_arm_config_errors_name_the_key() {
    for (toml, key) in [
        ("[lab]\nkind = \"arms\"\n", "lab.kind"),
        (
            "[lab]\nkind = \"arm\"\n[arm]\npayload_kg = -1\n",
            "arm.payload_kg",
        ),
        (
            "[lab]\nkind = \"arm\"\n[arm]\nmodel = \"kuka\"\n",
            "arm.model",
        ),
        (
            "[lab]\nkind = \"arm\"\n[arm]\nstation_m = [5.0, 0.0, 0.0]\n",
            "arm.station_m",
        ),
        ("[lab]\nkind = \"arm\"\nclock = \"virtual\"\n", "lab.kind"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let cfg = dir.path().join("iard.toml");
        std::fs::write(&cfg, toml).unwrap();
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
            .args(["--config", cfg.to_str().unwrap()])
            .args(["--state-dir", dir.path().to_str().unwrap()])
            .args(["--listen", &format!("127.0.0.1:{}", free_port())])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{toml}: {err}");
        assert!(err.contains(key), "{toml}: {err}");
    }
}

/// The arm's lease, as the table's: a move that outlives its call (no_wait) needs
/// it; while it is held, a move that does not name it and a second lease are
/// FAILED_PRECONDITION; a no_wait move under it answers while the arm moves and goes
/// on; heartbeats that stop for longer than the TTL end the lease (its stream says
/// DEADLINE_EXCEEDED), stop the arm short of its target and record owner-lost.
#[test]
fn live_arm_no_wait_moves_need_the_lease_and_a_lapsed_lease_stops_the_arm() {
    let d = ArmDaemon::start("");
    rt().block_on(async {
        let ch = d.channel().await;
        let mut arm = ArmServiceClient::new(ch.clone());
        let start = pose(&ch).await;
        let mut target = start.joints_rad.clone();
        target[0] += 0.6;
        let e = arm
            .move_joints(pb::MoveJointsRequest {
                joints_rad: target.clone(),
                no_wait: true,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::FailedPrecondition);
        assert!(e.message().contains("ArmService/Lease"), "{}", e.message());
        // The lease, heartbeats held back after the grant.
        let (beat, beats) = tokio::sync::mpsc::channel::<pb::LeaseRequest>(4);
        beat.send(pb::LeaseRequest {
            ttl_s: 0.4,
            release: false,
        })
        .await
        .unwrap();
        let mut lease = arm
            .lease(tokio_stream::wrappers::ReceiverStream::new(beats))
            .await
            .unwrap()
            .into_inner();
        let granted = lease.message().await.unwrap().unwrap();
        assert!((granted.ttl_s - 0.4).abs() < 1e-12);
        // Another lease and an anonymous move are refused while it is held.
        let (b2, beats2) = tokio::sync::mpsc::channel::<pb::LeaseRequest>(1);
        b2.send(pb::LeaseRequest::default()).await.unwrap();
        let refused = match arm
            .lease(tokio_stream::wrappers::ReceiverStream::new(beats2))
            .await
        {
            Err(e) => e,
            Ok(r) => r.into_inner().message().await.unwrap_err(),
        };
        assert_eq!(refused.code(), Code::FailedPrecondition, "{refused:?}");
        let e = arm
            .move_joints(pb::MoveJointsRequest {
                joints_rad: target.clone(),
                no_wait: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::FailedPrecondition);
        assert!(
            e.message().contains("leased by another client"),
            "{}",
            e.message()
        );
        // Under the lease: answered while moving.
        let mut req = tonic::Request::new(pb::MoveJointsRequest {
            joints_rad: target.clone(),
            no_wait: true,
        });
        req.metadata_mut()
            .insert("iar-lease", granted.lease_id.parse().unwrap());
        let t = Instant::now();
        let st = arm.move_joints(req).await.unwrap().into_inner();
        assert!(st.moving);
        assert!(t.elapsed() < Duration::from_millis(400), "answered at once");
        // No heartbeat: the lease lapses 0.4 s after the grant and the arm stops.
        let end = lease.message().await.unwrap_err();
        assert_eq!(end.code(), Code::DeadlineExceeded, "{end:?}");
        drop(beat);
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let p = pose(&ch).await;
        assert_eq!(p.state, pb::MotionState::AtRest as i32);
        assert!(
            (p.joints_rad[0] - target[0]).abs() > 0.15,
            "stopped short: {}",
            p.joints_rad[0]
        );
        let s = status(&ch).await;
        let r = s
            .fault_records
            .iter()
            .find(|r| r.kind == "owner-lost")
            .unwrap();
        assert!(r.cause.contains("heartbeat"), "{}", r.cause);
        assert!(s.stops_confirmed >= 1);
    });
}

/// SubscribePose, pulled as SubscribePosition is: a reader that takes one sample a
/// batch and asks again only every 300 ms gets, each time, a sample a few
/// milliseconds old (latest-only skips to the newest, 1 kHz × 0.3 s ≈ 300 skipped and
/// counted as gaps), never one from when it last asked; demand past the pose cap
/// (96 samples owed) is INVALID_ARGUMENT.
#[test]
fn live_arm_subscribe_pose_hands_a_slow_reader_fresh_poses_and_counts_the_rest() {
    let d = ArmDaemon::start("");
    rt().block_on(async {
        let ch = d.channel().await;
        let (ask, demand) = tokio::sync::mpsc::channel(4);
        ask.send(latest_only_demand(1)).await.unwrap();
        let mut s = PoseServiceClient::new(ch.clone())
            .subscribe_pose(tokio_stream::wrappers::ReceiverStream::new(demand))
            .await
            .unwrap()
            .into_inner();
        let _ = s.message().await.unwrap().unwrap();
        let now_ns = || {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos() as i64
        };
        for _ in 0..4 {
            tokio::time::sleep(Duration::from_millis(300)).await;
            ask.send(pb::PositionDemand {
                options: None,
                batches: 1,
            })
            .await
            .unwrap();
            let b = s.message().await.unwrap().unwrap();
            let age_ms = (now_ns() - b.samples[0].wall_time_unix_ns) as f64 / 1e6;
            assert!(age_ms < 100.0, "a pose {age_ms:.0} ms old");
            assert!(
                b.gap_count > 150,
                "{} skipped in 300 ms at 1 kHz",
                b.gap_count
            );
        }
        // Past the cap: 96 pose samples owed at batch_size 1.
        let (ask2, demand2) = tokio::sync::mpsc::channel(1);
        ask2.send(latest_only_demand(97)).await.unwrap();
        let e = match PoseServiceClient::new(ch)
            .subscribe_pose(tokio_stream::wrappers::ReceiverStream::new(demand2))
            .await
        {
            Err(e) => e,
            Ok(r) => r.into_inner().message().await.unwrap_err(),
        };
        assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
        assert!(e.message().contains("96"), "{}", e.message());
    });
}

/// A SubscribePose demand's first message: one sample a batch, latest only, and
/// `batches` of them owed.
fn latest_only_demand(batches: u32) -> pb::PositionDemand {
    pb::PositionDemand {
        options: Some(pb::StreamPositionRequest {
            max_rate_hz: 0.0,
            batch_size: 1,
            lag_policy: pb::LagPolicy::LatestOnly as i32,
        }),
        batches,
    }
}
