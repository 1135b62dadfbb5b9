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
        let (tx, out) = tokio::sync::mpsc::channel(4);
        let _ = tx
            .send(Ok(pb::LeaseResponse {
                lease_id: id.clone(),
                ttl_s: ttl.as_secs_f64(),
            }))
            .await;
        let core = self.0.clone();
        tokio::spawn(async move {
            loop {
                let Some(deadline) = core.lease_deadline(&id) else {
                    break;
                };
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
                            core.lease_end(&id, Some("the lease's stream ended without a release: the table was stopped"));
                            break;
                        }
                        // A message that did not decode (INVALID_ARGUMENT) or the
                        // stream broken: the holder is told why, the table stopped.
                        Err(e) => {
                            core.lease_end(&id, Some("the lease's stream failed: the table was stopped"));
                            let _ = tx.send(Err(e)).await;
                            break;
                        }
                    },
                    _ = tokio::time::sleep_until(deadline.into()) => {
                        if core.lease_deadline(&id).is_some_and(|d| d <= tokio::time::Instant::now()) {
                            core.lease_end(&id, Some("no lease heartbeat within its TTL: the table was stopped"));
                            let _ = tx.send(Err(Status::deadline_exceeded(
                                "lease expired: no heartbeat within its TTL; the table was stopped",
                            ))).await;
                            break;
                        }
                    }
                    _ = tx.closed() => {
                        core.lease_end(&id, Some("the lease holder went away: the table was stopped"));
                        break;
                    }
                    _ = core.shutdown.cancelled() => break,
                }
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(out),
        )))
    }
}
