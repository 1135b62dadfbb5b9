//! `iarctl bench safety`: how long each way of stopping the table takes, on an
//! in-process daemon with the simulated lab, beside the explicit Abort RPC in the same
//! run (the floor: one X on the line). Figures printed, nothing asserted.
//!
//! Each trial starts a 0.5 → 11 in move (10 in/s cruise after 0.104 s), triggers the
//! stop 0.4 s in, and polls GetTableStatus every 2 ms until the table is still. The
//! time to standstill includes the deceleration from 10 in/s at MA7 (96.6 in/s²:
//! 0.1035 s), which is subtracted to give the command latency: trigger → X applied.

use super::Failure;
use super::bench_cmd::{in_process_daemon, other, percentiles, wait_ready};
use iar::grpc::pb;
use pb::system_service_client::SystemServiceClient;
use pb::table_service_client::TableServiceClient;
use std::time::{Duration, Instant};
use tonic::transport::Channel;

/// The deceleration from 10 in/s at MA7 (386.4/512·2⁷ in/s²).
const DECEL_S: f64 = 10.0 / (386.4 / 512.0 * 128.0);
const INTO_MOVE: Duration = Duration::from_millis(400);

#[derive(Clone, Copy, Debug)]
enum Trigger {
    Abort,
    EmergencyStop,
    Deadline,
    Disconnect,
    LeaseLapse,
}

impl Trigger {
    fn name(self) -> &'static str {
        match self {
            Trigger::Abort => "Abort RPC (baseline)",
            Trigger::EmergencyStop => "EmergencyStop",
            Trigger::Deadline => "call deadline",
            Trigger::Disconnect => "client gone (call dropped)",
            Trigger::LeaseLapse => "lease lapse (TTL after the last beat)",
        }
    }
}

/// Seconds from `from` (which may be just ahead) until the table reports still.
async fn still_after(t: &mut TableServiceClient<Channel>, from: Instant) -> Result<f64, Failure> {
    loop {
        let s = t
            .get_table_status(pb::GetTableStatusRequest {})
            .await
            .map_err(other)?
            .into_inner();
        if !s.moving {
            let now = Instant::now();
            return Ok(if now >= from {
                (now - from).as_secs_f64()
            } else {
                -(from - now).as_secs_f64()
            });
        }
        if from.elapsed() > Duration::from_secs(5) {
            return Err(other("the table did not stop"));
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

async fn back(t: &mut TableServiceClient<Channel>) -> Result<(), Failure> {
    t.move_absolute(pb::MoveAbsoluteRequest {
        position_in: 0.5,
        no_wait: false,
    })
    .await
    .map_err(other)?;
    Ok(())
}

async fn trial(ch: &Channel, how: Trigger) -> Result<f64, Failure> {
    let mut t = TableServiceClient::new(ch.clone());
    back(&mut t).await?;
    let far = pb::MoveAbsoluteRequest {
        position_in: 11.0,
        no_wait: false,
    };
    let stop_s = match how {
        Trigger::Abort | Trigger::EmergencyStop | Trigger::Disconnect => {
            let call = {
                let mut t = t.clone();
                let far = far.clone();
                tokio::spawn(async move { t.move_absolute(far).await })
            };
            tokio::time::sleep(INTO_MOVE).await;
            let t0 = Instant::now();
            match how {
                Trigger::Abort => {
                    t.abort(pb::AbortRequest {}).await.map_err(other)?;
                }
                Trigger::EmergencyStop => {
                    SystemServiceClient::new(ch.clone())
                        .emergency_stop(pb::EmergencyStopRequest {})
                        .await
                        .map_err(other)?;
                }
                _ => call.abort(),
            }
            let s = still_after(&mut t, t0).await?;
            let _ = call.await;
            s
        }
        Trigger::Deadline => {
            let mut r = tonic::Request::new(far);
            r.set_timeout(INTO_MOVE);
            let t0 = Instant::now() + INTO_MOVE;
            let _ = t.move_absolute(r).await;
            still_after(&mut t, t0).await?
        }
        Trigger::LeaseLapse => {
            let ttl_s = 0.3;
            let (beat, beats) = tokio::sync::mpsc::channel::<pb::LeaseRequest>(4);
            let _ = beat
                .send(pb::LeaseRequest {
                    ttl_s,
                    release: false,
                })
                .await;
            let mut lease = t
                .lease(tokio_stream::wrappers::ReceiverStream::new(beats))
                .await
                .map_err(other)?
                .into_inner();
            let grant = lease
                .message()
                .await
                .map_err(other)?
                .ok_or_else(|| other("no lease"))?;
            let mut r = tonic::Request::new(pb::MoveAbsoluteRequest {
                no_wait: true,
                ..far
            });
            r.metadata_mut()
                .insert("iar-lease", grant.lease_id.parse().map_err(other)?);
            let _ = beat.send(pb::LeaseRequest::default()).await;
            let last_beat = Instant::now();
            t.move_absolute(r).await.map_err(other)?;
            let t0 = last_beat + Duration::from_secs_f64(ttl_s);
            // Poll from just before the lapse (the table moves until then).
            tokio::time::sleep_until((t0 - Duration::from_millis(50)).into()).await;
            let s = still_after(&mut t, t0).await?;
            drop(beat);
            s
        }
    };
    if matches!(how, Trigger::EmergencyStop) {
        SystemServiceClient::new(ch.clone())
            .clear_faults(pb::ClearFaultsRequest {})
            .await
            .map_err(other)?;
    }
    Ok(stop_s)
}

pub fn run(trials: u32) -> Result<(), Failure> {
    let state = std::env::temp_dir().join(format!("iar-bench-safety-{}", std::process::id()));
    let text = format!("listen = \"127.0.0.1:0\"\nstate_dir = {state:?}\n[rt]\npriority = 50\n");
    let (addr, shutdown, daemon) = in_process_daemon(&text)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(other)?;
    let result = rt.block_on(async {
        let url = format!("http://{addr}");
        wait_ready(&url, &daemon).await?;
        let ch = Channel::from_shared(url).map_err(other)?.connect().await.map_err(other)?;
        println!(
            "{trials} trials each; stop 0.4 s into a move at 10 in/s; command latency = time to standstill − {:.1} ms of deceleration",
            DECEL_S * 1e3
        );
        println!("{:<40} {:>12} {:>12} {:>12}", "trigger", "p50 ms", "max ms", "÷ baseline");
        let mut baseline = None;
        for how in [
            Trigger::Abort,
            Trigger::EmergencyStop,
            Trigger::Deadline,
            Trigger::Disconnect,
            Trigger::LeaseLapse,
        ] {
            let mut v = Vec::new();
            for _ in 0..trials {
                v.push((trial(&ch, how).await? - DECEL_S) * 1e3);
            }
            let (p50, _, _, max) = percentiles(v);
            let b = *baseline.get_or_insert(p50);
            println!(
                "{:<40} {:>12.1} {:>12.1} {:>12.2}",
                how.name(),
                p50,
                max,
                p50 / b
            );
        }
        let mut t = TableServiceClient::new(ch.clone());
        back(&mut t).await?;
        Ok::<(), Failure>(())
    });
    shutdown.cancel();
    let _ = daemon.join();
    let _ = std::fs::remove_dir_all(&state);
    result
}
