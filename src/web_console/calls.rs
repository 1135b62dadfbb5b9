//! A page's call, made on the gRPC API's own handlers: the request decoded from JSON,
//! wrapped in a `tonic::Request` that carries the page's peer address and token, and
//! the answer (or the `Status`) encoded back.

use super::Peer;
use crate::grpc::pb::calibration_service_server::CalibrationService;
use crate::grpc::pb::experiment_service_server::ExperimentService;
use crate::grpc::pb::position_service_server::PositionService;
use crate::grpc::pb::system_service_server::SystemService;
use crate::grpc::pb::table_service_server::TableService;
use crate::grpc::service::Api;
use futures_util::StreamExt as _;
use serde_json::Value;
use tonic::{Code, Request, Status};

/// Every RPC a page may call, as `Service/Method`; `true` for server-streaming ones.
pub const RPCS: &[(&str, bool)] = &[
    ("PositionService/GetPosition", false),
    ("PositionService/Zupt", false),
    ("PositionService/SetPosition", false),
    ("TableService/Home", false),
    ("TableService/MoveAbsolute", false),
    ("TableService/MoveIncremental", false),
    ("TableService/Contour", false),
    ("TableService/Abort", false),
    ("TableService/GetTableStatus", false),
    ("SystemService/GetStatus", false),
    ("SystemService/ClearFaults", false),
    ("SystemService/EmergencyStop", false),
    ("CalibrationService/CalibrateAccelerometer", true),
    ("CalibrationService/GetCalibration", false),
    ("CalibrationService/GetConfig", false),
    ("ExperimentService/StartExperiment", true),
    ("ExperimentService/ListExperiments", false),
    ("ExperimentService/GetExperiment", false),
    ("ExperimentService/CancelExperiment", false),
];

/// The gRPC request a handler would receive from this page: its peer's address (the
/// loopback rule), its token as `authorization: Bearer`.
pub(crate) fn request<T>(m: T, peer: Peer, token: Option<&str>) -> Result<Request<T>, Status> {
    let mut r = Request::new(m);
    r.extensions_mut()
        .insert(tonic::transport::server::TcpConnectInfo {
            local_addr: Some(peer.local),
            remote_addr: Some(peer.remote),
        });
    if let Some(t) = token {
        let v = format!("Bearer {t}").parse().map_err(|_| {
            Status::invalid_argument("token: not sendable as a header (visible ASCII only)")
        })?;
        r.metadata_mut().insert("authorization", v);
    }
    Ok(r)
}

fn decode<T: serde::de::DeserializeOwned>(rpc: &str, v: Value) -> Result<T, Status> {
    let v = if v.is_null() {
        Value::Object(Default::default())
    } else {
        v
    };
    serde_path_to_error::deserialize(v).map_err(|e| {
        Status::invalid_argument(format!("{rpc}: request.{}: {}", e.path(), e.inner()))
    })
}

fn encode<T: serde::Serialize>(m: &T) -> Result<Value, Status> {
    serde_json::to_value(m).map_err(|e| Status::internal(format!("encoding the reply: {e}")))
}

/// The gRPC code's name as a client library prints it (`FAILED_PRECONDITION`, …).
pub fn code_name(c: Code) -> &'static str {
    match c {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    }
}

/// Makes the call `rpc` with `request`; each message of a streaming RPC goes to
/// `event` before the end. The result is the unary answer (or `null` after a stream
/// that ended cleanly), or the status the handler returned.
pub async fn call(
    api: &Api,
    rpc: &str,
    request_json: Value,
    peer: Peer,
    token: Option<&str>,
    event: &mut (dyn FnMut(Value) + Send),
) -> Result<Value, Status> {
    macro_rules! unary {
        ($method:path) => {{
            let m = decode(rpc, request_json)?;
            let r = $method(api, request(m, peer, token)?).await?;
            encode(r.get_ref())
        }};
    }
    macro_rules! streaming {
        ($method:path) => {{
            let m = decode(rpc, request_json)?;
            let mut s = $method(api, request(m, peer, token)?).await?.into_inner();
            while let Some(m) = s.next().await {
                event(encode(&m?)?);
            }
            Ok(Value::Null)
        }};
    }
    match rpc {
        "PositionService/GetPosition" => unary!(PositionService::get_position),
        "PositionService/Zupt" => unary!(PositionService::zupt),
        "PositionService/SetPosition" => unary!(PositionService::set_position),
        "TableService/Home" => unary!(TableService::home),
        "TableService/MoveAbsolute" => unary!(TableService::move_absolute),
        "TableService/MoveIncremental" => unary!(TableService::move_incremental),
        "TableService/Contour" => unary!(TableService::contour),
        "TableService/Abort" => unary!(TableService::abort),
        "TableService/GetTableStatus" => unary!(TableService::get_table_status),
        "SystemService/GetStatus" => unary!(SystemService::get_status),
        "SystemService/ClearFaults" => unary!(SystemService::clear_faults),
        "SystemService/EmergencyStop" => unary!(SystemService::emergency_stop),
        "CalibrationService/CalibrateAccelerometer" => {
            streaming!(CalibrationService::calibrate_accelerometer)
        }
        "CalibrationService/GetCalibration" => unary!(CalibrationService::get_calibration),
        "CalibrationService/GetConfig" => unary!(CalibrationService::get_config),
        "ExperimentService/StartExperiment" => streaming!(ExperimentService::start_experiment),
        "ExperimentService/ListExperiments" => unary!(ExperimentService::list_experiments),
        "ExperimentService/GetExperiment" => unary!(ExperimentService::get_experiment),
        "ExperimentService/CancelExperiment" => unary!(ExperimentService::cancel_experiment),
        other => Err(Status::unimplemented(format!(
            "{:?}: not an RPC the web console calls (see web/PROTOCOL.md)",
            crate::daemon::clip(other)
        ))),
    }
}

/// Whether a page with this peer and token is an operator now, and why not (the API's
/// own rule, asked with an empty request).
pub fn operator(api: &Api, peer: Peer, token: Option<&str>) -> (bool, String) {
    match request((), peer, token).and_then(|r| crate::grpc::auth::authorize(&api.0, &r)) {
        Ok(()) => (true, String::new()),
        Err(s) => (false, format!("{}: {}", code_name(s.code()), s.message())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grpc::pb;

    #[test]
    fn every_listed_rpc_is_one_of_the_api() {
        // The names against the proto's own services (the descriptor), not this file.
        use prost::Message as _;
        let fds = prost_types::FileDescriptorSet::decode(pb::FILE_DESCRIPTOR_SET).unwrap();
        let mut api = std::collections::HashMap::new();
        for f in &fds.file {
            for s in &f.service {
                for m in &s.method {
                    api.insert(format!("{}/{}", s.name(), m.name()), m.server_streaming());
                }
            }
        }
        for (rpc, streaming) in RPCS {
            assert_eq!(api.get(*rpc), Some(streaming), "{rpc}");
        }
    }

    #[test]
    fn a_request_decodes_from_the_protos_field_names_with_defaults() {
        let m: pb::MoveIncrementalRequest =
            decode("x", serde_json::json!({"distance_in": 1.5})).unwrap();
        assert_eq!(m.distance_in, 1.5);
        assert!(!m.no_wait);
        let m: pb::StartExperimentRequest = decode("x", Value::Null).unwrap();
        assert_eq!((m.scheme, m.runs), (0, 0));
        let e = decode::<pb::MoveIncrementalRequest>(
            "TableService/MoveIncremental",
            serde_json::json!({"distance_in": "far"}),
        )
        .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument);
        assert!(
            e.message().contains("request.distance_in"),
            "{}",
            e.message()
        );
    }
}
