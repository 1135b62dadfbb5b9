//! iarctl's safety commands: `faults`, `clear-faults`, `estop`, and table motion with
//! `--no-wait` under a lease that iarctl takes and keeps while the table moves.

use super::Failure;
use super::client::{Conn, connect, req, runtime};
use iar::grpc::pb;
use pb::system_service_client::SystemServiceClient;
use pb::table_service_client::TableServiceClient;
use std::time::{Duration, Instant};

/// Prints every fault record: kind, count, latched, first/last, cause.
pub fn faults(c: Conn) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let s = SystemServiceClient::new(connect(&c).await?)
            .get_status(pb::GetStatusRequest {})
            .await?
            .into_inner();
        println!(
            "table link: {} ({} resynchronisations)",
            if s.table_link_up { "up" } else { "DOWN" },
            s.table_link_resyncs
        );
        if s.fault_records.is_empty() {
            println!("no faults recorded");
        }
        for r in &s.fault_records {
            println!(
                "{:<18} count {:>4}  {}  last {:.3} (first {:.3})  {}",
                r.kind,
                r.count,
                if r.latched { "LATCHED" } else { "cleared" },
                r.last_unix_s,
                r.first_unix_s,
                r.cause
            );
        }
        Ok(())
    })
}

pub fn clear_faults(c: Conn) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let r = SystemServiceClient::new(connect(&c).await?)
            .clear_faults(req(&c, pb::ClearFaultsRequest {})?)
            .await?
            .into_inner();
        println!("cleared: {}", r.cleared);
        Ok(())
    })
}

pub fn estop(c: Conn) -> Result<(), Failure> {
    runtime()?.block_on(async {
        let s = SystemServiceClient::new(connect(&c).await?)
            .emergency_stop(pb::EmergencyStopRequest {})
            .await?
            .into_inner();
        if s.mode == "arm" {
            println!(
                "emergency stop: the arm was stopped (standstill confirmed); motion is refused until `iarctl clear-faults`"
            );
        } else {
            println!(
                "emergency stop: the table was stopped at {:.6} in; motion is refused until `iarctl clear-faults`",
                s.encoder_in
            );
        }
        Ok(())
    })
}

/// A move sent with `no_wait` under a lease: iarctl takes the lease, heartbeats at a
/// third of its TTL while the table moves, prints the encoder as it goes, and releases
/// the lease once the table is still. If iarctl dies or is stopped, the heartbeats
/// stop and the daemon stops the table.
pub fn table_leased(c: Conn, cmd: &crate::cli::TableCommand) -> Result<(), Failure> {
    use crate::cli::TableCommand as T;
    runtime()?.block_on(async {
        let ch = connect(&c).await?;
        let mut t = TableServiceClient::new(ch);
        let (beat, beats) = tokio::sync::mpsc::channel::<pb::LeaseRequest>(4);
        beat.send(pb::LeaseRequest {
            ttl_s: 0.0,
            release: false,
        })
        .await
        .map_err(|e| Failure::Other(e.into()))?;
        let mut lease = t
            .lease(req(&c, tokio_stream::wrappers::ReceiverStream::new(beats))?)
            .await?
            .into_inner();
        let grant = lease
            .message()
            .await?
            .ok_or_else(|| Failure::Other(anyhow::anyhow!("the daemon granted no lease")))?;
        let period = Duration::from_secs_f64(grant.ttl_s / 3.0);
        let heart = tokio::spawn({
            let beat = beat.clone();
            async move {
                loop {
                    tokio::time::sleep(period).await;
                    if beat.send(pb::LeaseRequest::default()).await.is_err() {
                        break;
                    }
                }
            }
        });
        let lease_value: tonic::metadata::MetadataValue<_> = grant
            .lease_id
            .parse()
            .map_err(|_| Failure::Other(anyhow::anyhow!("a lease id that is not a header")))?;
        fn leased<T>(
            r: &mut tonic::Request<T>,
            v: &tonic::metadata::MetadataValue<tonic::metadata::Ascii>,
        ) -> Result<(), Failure> {
            r.metadata_mut().insert("iar-lease", v.clone());
            Ok(())
        }
        let sent = match cmd {
            T::Home => {
                let mut r = req(&c, pb::HomeRequest { no_wait: true })?;
                leased(&mut r, &lease_value)?;
                t.home(r).await
            }
            T::MoveAbs { position_in } => {
                let mut r = req(
                    &c,
                    pb::MoveAbsoluteRequest {
                        position_in: *position_in,
                        no_wait: true,
                    },
                )?;
                leased(&mut r, &lease_value)?;
                t.move_absolute(r).await
            }
            T::MoveInc { distance_in } => {
                let mut r = req(
                    &c,
                    pb::MoveIncrementalRequest {
                        distance_in: *distance_in,
                        no_wait: true,
                    },
                )?;
                leased(&mut r, &lease_value)?;
                t.move_incremental(r).await
            }
            T::Contour { frames } => {
                let mut r = req(
                    &c,
                    pb::ContourRequest {
                        frames: frames.clone(),
                        no_wait: true,
                    },
                )?;
                leased(&mut r, &lease_value)?;
                t.contour(r).await
            }
            _ => {
                return Err(Failure::Usage(
                    "'--no-wait' applies to home, move-abs, move-inc and contour".into(),
                ));
            }
        };
        sent?;
        println!("lease {} (ttl {} s): moving", grant.lease_id, grant.ttl_s);
        let t0 = Instant::now();
        let end = loop {
            tokio::time::sleep(Duration::from_millis(100)).await;
            let s = t
                .get_table_status(pb::GetTableStatusRequest {})
                .await?
                .into_inner();
            println!(
                "{:7.3} s  encoder_in {:.6}",
                t0.elapsed().as_secs_f64(),
                s.encoder_in
            );
            if s.ready && !s.moving {
                break s;
            }
        };
        let _ = beat
            .send(pb::LeaseRequest {
                ttl_s: 0.0,
                release: true,
            })
            .await;
        heart.abort();
        println!("done at {:.6} in; lease released", end.encoder_in);
        Ok(())
    })
}
