//! `iar.v1.PositionService`: the position streams (pushed and pulled), the latest
//! sample, ZUPT and set-position.

use crate::daemon::{Core, invalid};
use crate::grpc::auth::authorize;
use crate::grpc::convert::*;
use crate::grpc::pb;
use crate::grpc::service::{Api, BoxStream};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use tonic::{Request, Response, Status};

/// Which position stream a request's options are for: their lag policy means
/// different things on the two.
#[derive(Clone, Copy, PartialEq)]
pub(crate) enum StreamKind {
    /// `StreamPosition`: the server pushes while the client's HTTP/2 window has room,
    /// so what sits in that window is as old as the client is slow. It cannot keep
    /// "latest only" (a reader of one batch a second read samples 1–4 s old), so it
    /// refuses it; unspecified means lossless there.
    Push,
    /// `SubscribePosition`: each batch built when the client asks for it.
    Pull,
}

/// A stream request's options, checked.
pub(crate) fn policy(
    r: &pb::StreamPositionRequest,
    kind: StreamKind,
) -> Result<crate::grpc::subscriber::Policy, Status> {
    if !(r.max_rate_hz.is_finite() && r.max_rate_hz >= 0.0) {
        return Err(invalid(
            "max_rate_hz",
            r.max_rate_hz,
            "must be 0 (every sample) or positive",
        )
        .into());
    }
    if r.batch_size > 10_000 {
        return Err(invalid("batch_size", r.batch_size, "at most 10000").into());
    }
    let lossless = match (pb::LagPolicy::try_from(r.lag_policy), kind) {
        (Ok(pb::LagPolicy::Lossless), _) => true,
        (Ok(pb::LagPolicy::Unspecified), StreamKind::Push) => true,
        (Ok(pb::LagPolicy::LatestOnly), StreamKind::Push) => {
            return Err(invalid(
                "lag_policy",
                "LAG_POLICY_LATEST_ONLY",
                "a pushed stream (StreamPosition) cannot keep it: what the client's HTTP/2 window holds is as old as the client is slow; for the newest samples use SubscribePosition",
            )
            .into());
        }
        (Ok(_), StreamKind::Pull) => false,
        (Err(_), _) => return Err(invalid("lag_policy", r.lag_policy, "unknown policy").into()),
    };
    Ok(crate::grpc::subscriber::Policy {
        batch: r.batch_size.max(1) as usize,
        min_dt_s: if r.max_rate_hz > 0.0 {
            1.0 / r.max_rate_hz
        } else {
            0.0
        },
        lossless,
    })
}

impl Api {
    /// A new subscriber, counted for as long as it lives.
    fn subscription(
        &self,
        policy: crate::grpc::subscriber::Policy,
    ) -> crate::grpc::subscriber::Subscription<Subscriber> {
        let core = self.0.clone();
        core.subscribers.fetch_add(1, Ordering::Relaxed);
        crate::grpc::subscriber::Subscription {
            rx: core.subscribe(),
            batcher: crate::grpc::subscriber::Batcher::new(policy),
            guard: Subscriber(core),
        }
    }
}

/// Counts a subscriber for as long as its stream lives.
struct Subscriber(Arc<Core>);
impl Drop for Subscriber {
    fn drop(&mut self) {
        self.0.subscribers.fetch_sub(1, Ordering::Relaxed);
    }
}

#[tonic::async_trait]
impl pb::position_service_server::PositionService for Api {
    type StreamPositionStream = BoxStream<pb::PositionBatch>;

    async fn stream_position(
        &self,
        req: Request<pb::StreamPositionRequest>,
    ) -> Result<Response<Self::StreamPositionStream>, Status> {
        let policy = policy(&req.into_inner(), StreamKind::Push)?;
        let sub = self.subscription(policy);
        // The response stream reads the broadcast directly (no extra task or queue):
        // hyper polls it whenever the client's HTTP/2 window has room; a subscriber
        // that falls behind the ring gets `Lagged(n)`, reported as its gap count. What
        // sits in the client's window is as old as the client is slow (see
        // `subscriber`), which is why latest-only is refused here.
        let stream = Box::pin(futures_util::stream::unfold(sub, |mut sub| async move {
            let b = sub.next_batch().await?;
            Some((Ok(b), sub))
        }));
        // A client that holds the stream up for stall_s is told so and dropped.
        let stall = std::time::Duration::from_secs_f64(self.0.cfg.stream.stall_s);
        let stream = crate::grpc::subscriber::StallLimit::new(stream, stall);
        // One shutdown registration per stream (not one per sample): the stream ends
        // when the daemon shuts down.
        Ok(Response::new(Box::pin(
            futures_util::StreamExt::take_until(stream, self.0.shutdown.clone().cancelled_owned()),
        )))
    }

    type StreamDasSamplesStream = BoxStream<pb::DasSampleBatch>;

    /// As `stream_position`, each batch's raw samples with the DAS's set-up.
    async fn stream_das_samples(
        &self,
        req: Request<pb::StreamPositionRequest>,
    ) -> Result<Response<Self::StreamDasSamplesStream>, Status> {
        let policy = policy(&req.into_inner(), StreamKind::Push)?;
        let sub = self.subscription(policy);
        let core = self.0.clone();
        let stream = Box::pin(futures_util::stream::unfold(
            (sub, core),
            |(mut sub, core)| async move {
                let (out, gap_count) = sub.next_estimates().await?;
                let b = pb::DasSampleBatch {
                    setup: Some(crate::grpc::convert::das_setup(&core.das_info())),
                    samples: out.iter().map(crate::grpc::convert::das_sample).collect(),
                    gap_count,
                };
                Some((Ok(b), (sub, core)))
            },
        ));
        let stall = std::time::Duration::from_secs_f64(self.0.cfg.stream.stall_s);
        let stream = crate::grpc::subscriber::StallLimit::new(stream, stall);
        Ok(Response::new(Box::pin(
            futures_util::StreamExt::take_until(stream, self.0.shutdown.clone().cancelled_owned()),
        )))
    }

    type SubscribePositionStream = BoxStream<pb::PositionBatch>;

    async fn subscribe_position(
        &self,
        req: Request<tonic::Streaming<pb::PositionDemand>>,
    ) -> Result<Response<Self::SubscribePositionStream>, Status> {
        let mut inbound = req.into_inner();
        let first = inbound.message().await?.ok_or_else(|| {
            Status::invalid_argument(
                "options: the first PositionDemand carries the stream's options",
            )
        })?;
        let policy = policy(&first.options.unwrap_or_default(), StreamKind::Pull)?;
        let mut demand = crate::grpc::subscriber::Demand::new(policy.batch);
        demand
            .ask(first.batches)
            .map_err(Status::invalid_argument)?;
        let sub = self.subscription(policy);
        let stall = std::time::Duration::from_secs_f64(self.0.cfg.stream.stall_s);
        let stream = crate::grpc::subscriber::pull(sub, inbound, demand, stall);
        Ok(Response::new(Box::pin(
            futures_util::StreamExt::take_until(stream, self.0.shutdown.clone().cancelled_owned()),
        )))
    }

    async fn get_position(
        &self,
        _: Request<pb::GetPositionRequest>,
    ) -> Result<Response<pb::PositionSample>, Status> {
        Ok(Response::new(sample(&self.0.current_position()?)))
    }

    async fn zupt(
        &self,
        req: Request<pb::ZuptRequest>,
    ) -> Result<Response<pb::ZuptResponse>, Status> {
        authorize(&self.0, &req)?;
        let (bias_g, position_correction_in, samples) =
            self.0.zupt(req.into_inner().samples).await?;
        Ok(Response::new(pb::ZuptResponse {
            bias_g,
            position_correction_in,
            samples,
        }))
    }

    async fn set_position(
        &self,
        req: Request<pb::SetPositionRequest>,
    ) -> Result<Response<pb::SetPositionResponse>, Status> {
        authorize(&self.0, &req)?;
        let position_in = req.into_inner().position_in;
        // Where the table can be: within its travel (±1e308 was accepted).
        let l = &self.0.cfg.table.limits;
        if !(position_in.is_finite() && (l.travel_min_in..=l.travel_max_in).contains(&position_in))
        {
            return Err(invalid(
                "position_in",
                position_in,
                format!(
                    "must be within the travel, {} to {} in (table.travel_min_in, table.travel_max_in)",
                    l.travel_min_in, l.travel_max_in
                ),
            )
            .into());
        }
        self.0.set_position(position_in).await?;
        Ok(Response::new(pb::SetPositionResponse {}))
    }
}
