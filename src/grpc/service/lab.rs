//! `iar.v1.LabService`: fault injection into the simulated lab (served only when
//! `[lab] fault_injection` is on and the lab is simulated).

use crate::daemon::invalid;
use crate::grpc::auth::authorize;
use crate::grpc::pb;
use crate::grpc::service::Api;
use tonic::{Request, Response, Status};

#[tonic::async_trait]
impl pb::lab_service_server::LabService for Api {
    async fn inject_fault(
        &self,
        req: Request<pb::InjectFaultRequest>,
    ) -> Result<Response<pb::InjectFaultResponse>, Status> {
        use crate::lab::faults::{FaultInjection, check};
        authorize(&self.0, &req)?;
        let r = req.into_inner();
        let kind = FaultInjection::from_name(&r.kind).ok_or_else(|| {
            Status::from(invalid(
                "kind",
                &r.kind,
                "serial-silence, garbage-bytes, controller-reset, limit-hit, das-stall, converter-saturation or sampler-freeze",
            ))
        })?;
        let duration_s = if r.duration_s == 0.0 {
            1.0
        } else {
            r.duration_s
        };
        check(duration_s, &r.bytes).map_err(Status::invalid_argument)?;
        tracing::warn!(kind = r.kind, duration_s, "injecting a fault");
        self.0.inject(kind, duration_s, &r.bytes)?;
        Ok(Response::new(pb::InjectFaultResponse {}))
    }
}
