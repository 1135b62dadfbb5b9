//! `iar.v1.ExperimentService`: sets of runs on the live lab, and the run store.

use crate::daemon::invalid;
use crate::grpc::auth::{authorize, lease_of};
use crate::grpc::pb;
use crate::grpc::service::{Api, BoxStream};
use tonic::{Request, Response, Status};

#[tonic::async_trait]
impl pb::experiment_service_server::ExperimentService for Api {
    type StartExperimentStream = BoxStream<pb::ExperimentEvent>;

    async fn start_experiment(
        &self,
        req: Request<pb::StartExperimentRequest>,
    ) -> Result<Response<Self::StartExperimentStream>, Status> {
        use crate::daemon::experiments::{ExperimentRequest, SetEvent};
        use crate::experiment::record::Mode;
        use crate::grpc::experiment::{run_to_pb, summary_to_pb};
        authorize(&self.0, &req)?;
        let lease = lease_of(&req)?;
        let detach = req.get_ref().detach;
        self.0.motion_permitted(lease.as_deref(), detach)?;
        let r = req.into_inner();
        let mode = match pb::ExperimentMode::try_from(r.mode) {
            Ok(pb::ExperimentMode::Unspecified | pb::ExperimentMode::Correct) => Mode::Correct,
            Ok(pb::ExperimentMode::Compat1989) => Mode::Compat1989,
            Err(_) => {
                return Err(invalid("mode", r.mode, "CORRECT or COMPAT_1989").into());
            }
        };
        let estimator = match r.estimator.as_deref() {
            None | Some("") => None,
            Some(e) => Some(
                crate::experiment::record::SetEstimator::from_name(e).ok_or_else(|| {
                    invalid("estimator", format!("{e:?}"), "formula, kalman or smoother")
                })?,
            ),
        };
        let (etx, mut erx) = tokio::sync::mpsc::channel::<SetEvent>(64);
        self.0.start_experiment(
            ExperimentRequest {
                scheme: r.scheme,
                runs: r.runs,
                mode,
                trace: r.trace,
                recalibrate: r.recalibrate,
                detach,
                lease,
                estimator,
            },
            etx,
        )?;
        let (tx, out) = tokio::sync::mpsc::channel(64);
        let core = self.0.clone();
        tokio::spawn(async move {
            loop {
                let ev = tokio::select! {
                    ev = erx.recv() => match ev {
                        Some(ev) => ev,
                        None => break,
                    },
                    // The client went away (or cancelled the call).
                    _ = tx.closed() => break,
                };
                let msg = match ev {
                    SetEvent::Started { set_id } => match core.get_experiment(set_id) {
                        Ok((set, _)) => Ok(pb::ExperimentEvent {
                            set_id,
                            event: Some(pb::experiment_event::Event::Started(
                                crate::grpc::experiment::set_to_pb(&set),
                            )),
                        }),
                        Err(e) => Err(Status::from(e)),
                    },
                    SetEvent::Run { set_id, run } => Ok(pb::ExperimentEvent {
                        set_id,
                        event: Some(pb::experiment_event::Event::Run(run_to_pb(&run))),
                    }),
                    SetEvent::Done {
                        set_id,
                        status,
                        summary,
                        error,
                    } => match error {
                        Some(e) if status != crate::experiment::record::SetStatus::Completed => {
                            Err(Status::aborted(format!(
                                "experiment set {set_id} {}: {e} ({} runs kept)",
                                status.name(),
                                summary.runs
                            )))
                        }
                        _ => Ok(pb::ExperimentEvent {
                            set_id,
                            event: Some(pb::experiment_event::Event::Summary(summary_to_pb(
                                &summary,
                            ))),
                        }),
                    },
                    SetEvent::Failed(e) => Err(Status::from(e)),
                };
                let end = msg.is_err()
                    || matches!(&msg, Ok(m) if matches!(m.event, Some(pb::experiment_event::Event::Summary(_))));
                if tx.send(msg).await.is_err() || end {
                    break;
                }
            }
            // Dropping `erx` here (the client went away) closes the set's channel,
            // which cancels it.
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(out),
        )))
    }

    async fn list_experiments(
        &self,
        _: Request<pb::ListExperimentsRequest>,
    ) -> Result<Response<pb::ListExperimentsResponse>, Status> {
        let sets = self.0.list_experiments()?;
        Ok(Response::new(pb::ListExperimentsResponse {
            sets: sets
                .iter()
                .map(crate::grpc::experiment::set_to_pb)
                .collect(),
        }))
    }

    async fn get_experiment(
        &self,
        req: Request<pb::GetExperimentRequest>,
    ) -> Result<Response<pb::Experiment>, Status> {
        use crate::grpc::experiment::{run_to_pb, set_to_pb, summary_to_pb};
        let (set, runs) = self.0.get_experiment(req.into_inner().id)?;
        let summary = crate::experiment::record::Summary::of(
            set.scheme,
            set.mode,
            set.conditions.rate_hz,
            &runs,
        );
        Ok(Response::new(pb::Experiment {
            set: Some(set_to_pb(&set)),
            runs: runs.iter().map(run_to_pb).collect(),
            summary: Some(summary_to_pb(&summary)),
        }))
    }

    async fn cancel_experiment(
        &self,
        req: Request<pb::CancelExperimentRequest>,
    ) -> Result<Response<pb::ExperimentSet>, Status> {
        authorize(&self.0, &req)?;
        let set = self.0.cancel_experiment(req.into_inner().id).await?;
        Ok(Response::new(crate::grpc::experiment::set_to_pb(&set)))
    }
}
