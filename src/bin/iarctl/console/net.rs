//! The console's gRPC tasks: the position subscription, the status poll, one task per
//! action. Each reports through the channel the draw loop drains; none blocks it.

use super::app::{Action, NetEvent, RpcError};
use crate::client::{Conn, req};
use iar::grpc::pb;
use pb::calibration_service_client::CalibrationServiceClient;
use pb::experiment_service_client::ExperimentServiceClient;
use pb::position_service_client::PositionServiceClient;
use pb::system_service_client::SystemServiceClient;
use pb::table_service_client::TableServiceClient;
use std::time::Duration;
use tokio::sync::mpsc::UnboundedSender;
use tonic::transport::Channel;

pub type Tx = UnboundedSender<NetEvent>;

/// Samples per batch the display asks for, and batches owed at once.
const BATCH: u32 = 5;
const OWED: u32 = 2;

/// SubscribePosition (pulled, latest-only: what is shown is fresh however slow the
/// terminal), re-opened a second after it fails.
pub async fn position(ch: Channel, rate_hz: f64, tx: Tx) {
    loop {
        let r = subscribe(ch.clone(), rate_hz, &tx).await;
        if let Err(e) = r {
            if tx.send(NetEvent::StreamError(e)).is_err() {
                return;
            }
        }
        if tx.is_closed() {
            return;
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
}

async fn subscribe(ch: Channel, rate_hz: f64, tx: &Tx) -> Result<(), RpcError> {
    let (ask, demand) = tokio::sync::mpsc::channel(8);
    let options = pb::StreamPositionRequest {
        max_rate_hz: rate_hz,
        batch_size: BATCH,
        lag_policy: pb::LagPolicy::LatestOnly as i32,
    };
    let _ = ask
        .send(pb::PositionDemand {
            options: Some(options),
            batches: OWED,
        })
        .await;
    let mut s = PositionServiceClient::new(ch)
        .subscribe_position(tokio_stream::wrappers::ReceiverStream::new(demand))
        .await?
        .into_inner();
    while let Some(b) = s.message().await? {
        let _ = ask
            .send(pb::PositionDemand {
                options: None,
                batches: 1,
            })
            .await;
        if tx.send(NetEvent::Batch(b)).is_err() {
            return Ok(());
        }
    }
    Err(RpcError {
        code: tonic::Code::Unavailable,
        message: "the position stream ended".into(),
    })
}

/// GetStatus and GetTableStatus every `period`.
pub async fn status(ch: Channel, period: Duration, tx: Tx) {
    let mut sys = SystemServiceClient::new(ch.clone());
    let mut table = TableServiceClient::new(ch);
    let mut tick = tokio::time::interval(period);
    loop {
        tick.tick().await;
        let ev = match sys.get_status(pb::GetStatusRequest {}).await {
            Ok(s) => NetEvent::Status(Box::new(s.into_inner())),
            Err(e) => NetEvent::StatusError(e.into()),
        };
        if tx.send(ev).is_err() {
            return;
        }
        if let Ok(t) = table.get_table_status(pb::GetTableStatusRequest {}).await {
            if tx.send(NetEvent::Table(t.into_inner())).is_err() {
                return;
            }
        }
    }
}

fn table_text(s: &pb::TableStatus) -> String {
    format!(
        "done, encoder {:.4} in{}",
        s.encoder_in,
        if s.faults.is_empty() {
            String::new()
        } else {
            format!(", faults {}", s.faults.join(", "))
        }
    )
}

/// A request with the operator token, or the console's own refusal (a bad token).
fn request<T>(c: &Conn, msg: T) -> Result<tonic::Request<T>, RpcError> {
    req(c, msg).map_err(|_| RpcError {
        code: tonic::Code::InvalidArgument,
        message: "--token is not a header value".into(),
    })
}

/// What an action is called on the message line.
pub fn describe(a: &Action) -> String {
    match a {
        Action::Zupt => "ZUPT".into(),
        Action::Jog { distance_in } => format!("jog {distance_in:+} in"),
        Action::StandardMove => "standard move".into(),
        Action::Home => "home".into(),
        Action::Abort => "abort".into(),
        Action::EmergencyStop => "emergency stop".into(),
        Action::ClearFaults => "clear faults".into(),
        Action::SetPosition { position_in } => format!("set position {position_in} in"),
        Action::StartExperiment { scheme, runs, .. } => {
            format!("experiment scheme {scheme}, {runs} runs")
        }
        Action::CancelExperiment { id } => format!("cancel set {id}"),
        Action::Calibrate => "calibration".into(),
        Action::Quit => "quit".into(),
    }
}

/// Carries out one action; its answer (or refusal) goes to the message line.
pub async fn act(ch: Channel, c: Conn, a: Action, tx: Tx) {
    let what = describe(&a);
    let result: Result<String, RpcError> = match a {
        Action::Quit => return,
        Action::StartExperiment { scheme, runs, mode } => {
            experiment(ch, &c, scheme, runs, mode, &tx).await;
            return;
        }
        Action::Calibrate => {
            calibrate(ch, &c, &tx).await;
            return;
        }
        other => one(ch, &c, other).await,
    };
    let _ = tx.send(NetEvent::Reply { what, result });
}

async fn one(ch: Channel, c: &Conn, a: Action) -> Result<String, RpcError> {
    let mut pos = PositionServiceClient::new(ch.clone());
    let mut table = TableServiceClient::new(ch.clone());
    let mut sys = SystemServiceClient::new(ch.clone());
    Ok(match a {
        Action::Zupt => {
            let r = pos
                .zupt(request(c, pb::ZuptRequest { samples: 0 })?)
                .await?
                .into_inner();
            format!(
                "bias {:+.6} G, position correction {:+.6} in, {} samples",
                r.bias_g, r.position_correction_in, r.samples
            )
        }
        Action::Jog { distance_in } => table_text(
            &table
                .move_incremental(request(
                    c,
                    pb::MoveIncrementalRequest {
                        distance_in,
                        no_wait: false,
                    },
                )?)
                .await?
                .into_inner(),
        ),
        Action::StandardMove => table_text(
            &table
                .contour(request(
                    c,
                    pb::ContourRequest {
                        frames: iar::table::driver::STANDARD_MOVE.into(),
                        no_wait: false,
                    },
                )?)
                .await?
                .into_inner(),
        ),
        Action::Home => table_text(
            &table
                .home(request(c, pb::HomeRequest { no_wait: false })?)
                .await?
                .into_inner(),
        ),
        Action::Abort => table_text(
            &table
                .abort(request(c, pb::AbortRequest {})?)
                .await?
                .into_inner(),
        ),
        Action::EmergencyStop => {
            let s = sys
                .emergency_stop(request(c, pb::EmergencyStopRequest {})?)
                .await?
                .into_inner();
            format!("{}; motion refused until clear faults (C)", table_text(&s))
        }
        Action::ClearFaults => {
            let r = sys
                .clear_faults(request(c, pb::ClearFaultsRequest {})?)
                .await?
                .into_inner();
            format!("{} fault(s) cleared", r.cleared)
        }
        Action::SetPosition { position_in } => {
            pos.set_position(request(c, pb::SetPositionRequest { position_in })?)
                .await?;
            format!("position set to {position_in} in")
        }
        Action::CancelExperiment { id } => {
            let s = ExperimentServiceClient::new(ch)
                .cancel_experiment(request(c, pb::CancelExperimentRequest { id })?)
                .await?
                .into_inner();
            format!(
                "set {} {}, {} of {} runs",
                s.id, s.status, s.runs_done, s.runs_asked
            )
        }
        Action::StartExperiment { .. } | Action::Calibrate | Action::Quit => {
            unreachable!("handled by act")
        }
    })
}

async fn experiment(
    ch: Channel,
    c: &Conn,
    scheme: u32,
    runs: u32,
    mode: pb::ExperimentMode,
    tx: &Tx,
) {
    let r: Result<(), RpcError> = async {
        let mut s = ExperimentServiceClient::new(ch)
            .start_experiment(request(
                c,
                pb::StartExperimentRequest {
                    scheme,
                    runs,
                    mode: mode as i32,
                    ..Default::default()
                },
            )?)
            .await?
            .into_inner();
        while let Some(ev) = s.message().await? {
            if tx.send(NetEvent::Experiment(ev)).is_err() {
                return Ok(());
            }
        }
        Ok(())
    }
    .await;
    let _ = tx.send(NetEvent::ExperimentEnded(r));
}

async fn calibrate(ch: Channel, c: &Conn, tx: &Tx) {
    let r: Result<(), RpcError> = async {
        let mut s = CalibrationServiceClient::new(ch)
            .calibrate_accelerometer(request(
                c,
                pb::CalibrateAccelerometerRequest { zupt_samples: 0 },
            )?)
            .await?
            .into_inner();
        while let Some(p) = s.message().await? {
            if tx.send(NetEvent::Calibration(p)).is_err() {
                return Ok(());
            }
        }
        Ok(())
    }
    .await;
    let _ = tx.send(NetEvent::CalibrationEnded(r));
}

/// SIGTERM and SIGHUP end the console as `q` does (the terminal restored).
pub async fn signals(tx: Tx) {
    use tokio::signal::unix::{SignalKind, signal};
    let (Ok(mut term), Ok(mut hup)) = (
        signal(SignalKind::terminate()),
        signal(SignalKind::hangup()),
    ) else {
        return;
    };
    let name = tokio::select! {
        _ = term.recv() => "SIGTERM",
        _ = hup.recv() => "SIGHUP",
    };
    let _ = tx.send(NetEvent::Signal(name));
}
