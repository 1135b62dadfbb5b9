//! `iarctl arm status|pose|move-joints|move-linear|station|fix|stop`: the daemon's
//! live arm lab (`[lab] kind = "arm"`) through PoseService and ArmService.

use crate::Failure;
use crate::client::{Conn, connect, req, runtime};
use iar::grpc::pb;
use iar::grpc::pb::arm_service_client::ArmServiceClient;
use iar::grpc::pb::pose_service_client::PoseServiceClient;

/// A list of `n` finite numbers, comma-separated, for `flag`.
pub fn numbers(flag: &str, s: &str, n: usize) -> Result<Vec<f64>, Failure> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| Failure::Usage(format!("invalid value {s:?} for '{flag}': {e}")))?;
    if v.len() != n || !v.iter().all(|x| x.is_finite()) {
        return Err(Failure::Usage(format!(
            "invalid value {s:?} for '{flag}': {n} finite numbers, comma-separated"
        )));
    }
    Ok(v)
}

fn show_status(s: &pb::ArmStatus) {
    let p = s.joints_pose.unwrap_or_default();
    let v = |v: &Option<pb::Vector3>| {
        let v = v.unwrap_or_default();
        format!("({:.4}, {:.4}, {:.4})", v.x, v.y, v.z)
    };
    println!("arm: {} with {} kg", s.model, s.payload_kg);
    println!(
        "joints_rad: [{}]",
        s.joints_rad
            .iter()
            .map(|q| format!("{q:.5}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "joints' flange: ({:.5}, {:.5}, {:.5}) m",
        p.x_m, p.y_m, p.z_m
    );
    println!("moving: {}", s.moving);
    println!(
        "faults: {}",
        if s.faults.is_empty() {
            "none".to_string()
        } else {
            s.faults.join(", ")
        }
    );
    println!(
        "workspace: {} to {} m; station {} m; station fixes {}",
        v(&s.workspace_min_m),
        v(&s.workspace_max_m),
        v(&s.station_m),
        s.station_fixes
    );
}

/// The arm's RPCs that answer an ArmStatus.
pub enum ArmCall {
    Status,
    MoveJoints(Vec<f64>),
    MoveLinear([f64; 3]),
    Station,
    Fix,
    Stop,
}

pub fn call(c: Conn, what: ArmCall) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let mut a = ArmServiceClient::new(connect(&c).await?);
        let s = match what {
            ArmCall::Status => a.get_arm_status(pb::GetArmStatusRequest {}).await?,
            ArmCall::MoveJoints(q) => {
                a.move_joints(req(
                    &c,
                    pb::MoveJointsRequest {
                        joints_rad: q,
                        no_wait: false,
                    },
                )?)
                .await?
            }
            ArmCall::MoveLinear([x, y, z]) => {
                a.move_linear(req(
                    &c,
                    pb::MoveLinearRequest {
                        x_m: x,
                        y_m: y,
                        z_m: z,
                        no_wait: false,
                    },
                )?)
                .await?
            }
            ArmCall::Station => {
                a.move_to_station(req(&c, pb::MoveToStationRequest {})?)
                    .await?
            }
            ArmCall::Fix => a.station_fix(req(&c, pb::StationFixRequest {})?).await?,
            ArmCall::Stop => a.stop(req(&c, pb::ArmStopRequest {})?).await?,
        }
        .into_inner();
        show_status(&s);
        Ok(())
    })
}

fn sigma_mm(s: &pb::PoseSample) -> f64 {
    let c = &s.covariance;
    if c.len() == 36 {
        (c[0] + c[7] + c[14]).sqrt() * 1e3
    } else {
        f64::NAN
    }
}

fn err_mm(a: &Option<pb::Pose>, b: &Option<pb::Pose>) -> f64 {
    match (a, b) {
        (Some(a), Some(b)) => {
            ((a.x_m - b.x_m).powi(2) + (a.y_m - b.y_m).powi(2) + (a.z_m - b.z_m).powi(2)).sqrt()
                * 1e3
        }
        _ => f64::NAN,
    }
}

fn state(s: i32) -> &'static str {
    match pb::MotionState::try_from(s) {
        Ok(pb::MotionState::AtRest) => "at rest",
        Ok(pb::MotionState::Moving) => "moving",
        Ok(pb::MotionState::Fault) => "FAULT",
        Ok(pb::MotionState::Degraded) => "DEGRADED",
        _ => "?",
    }
}

/// `iarctl arm pose`: the pose, pulled (the newest each time), one line a sample:
/// the estimate, its σ, and its error and the joint sensors' against the truth.
pub fn pose(c: Conn, rate_hz: f64, count: Option<u64>) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let ch = connect(&c).await?;
        let (ask, demand) = tokio::sync::mpsc::channel(4);
        let options = pb::StreamPositionRequest {
            max_rate_hz: rate_hz,
            batch_size: 1,
            lag_policy: pb::LagPolicy::LatestOnly as i32,
        };
        let _ = ask
            .send(pb::PositionDemand {
                options: Some(options),
                batches: 1,
            })
            .await;
        let mut s = PoseServiceClient::new(ch)
            .subscribe_pose(tokio_stream::wrappers::ReceiverStream::new(demand))
            .await?
            .into_inner();
        println!(
            "   t_s        x_mm       y_mm       z_mm   σ_mm  inertial_err_mm  joints_err_mm  state"
        );
        let mut n = 0;
        while let Some(b) = s.message().await? {
            let _ = ask
                .send(pb::PositionDemand {
                    options: None,
                    batches: 1,
                })
                .await;
            for p in &b.samples {
                let e = p.pose.unwrap_or_default();
                println!(
                    "{:8.3} {:10.3} {:10.3} {:10.3} {:6.3} {:16.3} {:14.3}  {}",
                    p.sample_time_s,
                    e.x_m * 1e3,
                    e.y_m * 1e3,
                    e.z_m * 1e3,
                    sigma_mm(p),
                    err_mm(&p.pose, &p.true_pose),
                    err_mm(&p.joints_pose, &p.true_pose),
                    state(p.state)
                );
                n += 1;
            }
            if count.is_some_and(|c| n >= c) {
                break;
            }
        }
        Ok(())
    })
}
