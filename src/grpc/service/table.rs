//! `iar.v1.TableService`: the table's moves, abort, status and the motion lease.

use crate::grpc::auth::{authorize, lease_of};
use crate::grpc::convert::*;
use crate::grpc::pb;
use crate::grpc::service::{Api, BoxStream};
use tonic::{Request, Response, Status};

#[tonic::async_trait]
impl pb::table_service_server::TableService for Api {
    async fn home(
        &self,
        req: Request<pb::HomeRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        authorize(&self.0, &req)?;
        let lease = lease_of(&req)?;
        Ok(Response::new(table_status(
            self.0
                .home(!req.into_inner().no_wait, lease.as_deref())
                .await?,
        )))
    }

    async fn move_absolute(
        &self,
        req: Request<pb::MoveAbsoluteRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        authorize(&self.0, &req)?;
        let lease = lease_of(&req)?;
        let r = req.into_inner();
        Ok(Response::new(table_status(
            self.0
                .move_absolute(r.position_in, !r.no_wait, lease.as_deref())
                .await?,
        )))
    }

    async fn move_incremental(
        &self,
        req: Request<pb::MoveIncrementalRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        authorize(&self.0, &req)?;
        let lease = lease_of(&req)?;
        let r = req.into_inner();
        Ok(Response::new(table_status(
            self.0
                .move_incremental(r.distance_in, !r.no_wait, lease.as_deref())
                .await?,
        )))
    }

    async fn contour(
        &self,
        req: Request<pb::ContourRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        authorize(&self.0, &req)?;
        let lease = lease_of(&req)?;
        let r = req.into_inner();
        Ok(Response::new(table_status(
            self.0
                .contour(&r.frames, !r.no_wait, lease.as_deref())
                .await?,
        )))
    }

    async fn abort(
        &self,
        req: Request<pb::AbortRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        authorize(&self.0, &req)?;
        Ok(Response::new(table_status(self.0.abort().await?)))
    }

    async fn get_table_status(
        &self,
        _: Request<pb::GetTableStatusRequest>,
    ) -> Result<Response<pb::TableStatus>, Status> {
        Ok(Response::new(table_status(self.0.table_report().await?)))
    }

    type LeaseStream = BoxStream<pb::LeaseResponse>;

    async fn lease(
        &self,
        req: Request<tonic::Streaming<pb::LeaseRequest>>,
    ) -> Result<Response<Self::LeaseStream>, Status> {
        authorize(&self.0, &req)?;
        let mut inbound = req.into_inner();
        let first = inbound
            .message()
            .await?
            .ok_or_else(|| Status::invalid_argument("send a first LeaseRequest (ttl_s)"))?;
        let (id, ttl) = self.0.lease_grant(first.ttl_s).await?;
        Ok(Response::new(
            lease_stream(self.0.clone(), id, ttl, inbound).await,
        ))
    }
}

/// What a motion lease's holder is granted over: the table's core or the arm's.
pub(crate) trait LeaseHost: Send + Sync + 'static {
    /// "table" or "arm", for the messages.
    fn noun(&self) -> &'static str;
    fn lease_deadline(&self, id: &str) -> Option<tokio::time::Instant>;
    fn lease_beat(&self, id: &str) -> bool;
    /// Ends the lease and stops the motion; `lost`: why, when it was not released.
    fn lease_end(self: &std::sync::Arc<Self>, id: &str, lost: Option<&str>);
    fn shutdown(&self) -> &tokio_util::sync::CancellationToken;
}

impl LeaseHost for crate::daemon::Core {
    fn noun(&self) -> &'static str {
        "table"
    }
    fn lease_deadline(&self, id: &str) -> Option<tokio::time::Instant> {
        crate::daemon::Core::lease_deadline(self, id)
    }
    fn lease_beat(&self, id: &str) -> bool {
        crate::daemon::Core::lease_beat(self, id)
    }
    fn lease_end(self: &std::sync::Arc<Self>, id: &str, lost: Option<&str>) {
        crate::daemon::Core::lease_end(self, id, lost)
    }
    fn shutdown(&self) -> &tokio_util::sync::CancellationToken {
        &self.shutdown
    }
}

/// The lease's stream once granted: the grant first, then heartbeats until a release,
/// the TTL passing without one, the stream ending or failing, or the holder going
/// away — each of which but the release stops the motion as lost.
pub(crate) async fn lease_stream<H: LeaseHost>(
    core: std::sync::Arc<H>,
    id: String,
    ttl: std::time::Duration,
    mut inbound: tonic::Streaming<pb::LeaseRequest>,
) -> BoxStream<pb::LeaseResponse> {
    let (tx, out) = tokio::sync::mpsc::channel(4);
    let _ = tx
        .send(Ok(pb::LeaseResponse {
            lease_id: id.clone(),
            ttl_s: ttl.as_secs_f64(),
        }))
        .await;
    tokio::spawn(async move {
        let what = core.noun();
        while let Some(deadline) = core.lease_deadline(&id) {
            tokio::select! {
                m = inbound.message() => match m {
                    Ok(Some(r)) if r.release => {
                        core.lease_end(&id, None);
                        break;
                    }
                    Ok(Some(_)) => {
                        core.lease_beat(&id);
                    }
                    Ok(None) => {
                        core.lease_end(&id, Some(&format!("the lease's stream ended without a release: the {what} was stopped")));
                        break;
                    }
                    // A message that did not decode (INVALID_ARGUMENT) or the
                    // stream broken: the holder is told why, the motion stopped.
                    Err(e) => {
                        core.lease_end(&id, Some(&format!("the lease's stream failed: the {what} was stopped")));
                        let _ = tx.send(Err(e)).await;
                        break;
                    }
                },
                _ = tokio::time::sleep_until(deadline) => {
                    if core.lease_deadline(&id).is_some_and(|d| d <= tokio::time::Instant::now()) {
                        core.lease_end(&id, Some(&format!("no lease heartbeat within its TTL: the {what} was stopped")));
                        let _ = tx.send(Err(Status::deadline_exceeded(format!(
                            "lease expired: no heartbeat within its TTL; the {what} was stopped"
                        )))).await;
                        break;
                    }
                }
                _ = tx.closed() => {
                    core.lease_end(&id, Some(&format!("the lease holder went away: the {what} was stopped")));
                    break;
                }
                _ = core.shutdown().cancelled() => break,
            }
        }
    });
    Box::pin(tokio_stream::wrappers::ReceiverStream::new(out))
}
