//! `iarctl bench safety`: how long each way of stopping the table takes, on an
//! in-process daemon with the simulated lab, beside the explicit Abort RPC in the same
//! run (the floor: one X on the line). Figures printed, nothing asserted.
//!
//! Each trial starts a 0.5 → 11 in move (10 in/s cruise after 0.104 s), triggers the
//! stop 0.4 s in, and polls GetTableStatus every 2 ms until the table is still. The
//! time to standstill includes the deceleration from 10 in/s at MA7 (96.6 in/s²:
//! 0.1035 s), which is subtracted to give the command latency: trigger → X applied.
//! Beside it, the daemon's own figure (GetStatus `last_stop_confirmed_s`): from the
//! stop's request to the standstill its stop path confirmed from the controller's
//! status, and how it took (`last_stop_escalation`).
//!
//! The drills, through `LabService/InjectFault` (the lab's fault switches): a
//! takeover race (a lease with a 50 ms TTL and no heartbeat after the move, three
//! clients asking for the lease every 2 ms from 30 ms after the last beat; timed
//! from the lapse), a garbage burst (64 bytes from a seeded generator on the line,
//! both ways), and a sampler freeze (1 s: the watchdog, `safety.watchdog_s`, stops the
//! table). After each drill the faults are cleared and the table homed again (noise
//! may have moved its reference). "ran on" counts trials whose daemon recorded a stop
//! and whose table reached the move's end (past 10.95 in) anyway. (A freeze stops
//! the table 0.5 s late — the watchdog — near 10.5 in: that is not running on.)
//! The race's latency subtracts the 50 ms its ramp needs to come down
//! (`Trigger::decel_s`), the others' the 103.5 ms from cruise.

use super::Failure;
use super::bench_rt::{in_process_daemon, other, percentiles, wait_ready};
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
    TakeoverRace,
    GarbageBurst,
    Freeze,
}

impl Trigger {
    fn name(self) -> &'static str {
        match self {
            Trigger::Abort => "Abort RPC (baseline)",
            Trigger::EmergencyStop => "EmergencyStop",
            Trigger::Deadline => "call deadline",
            Trigger::Disconnect => "client gone (call dropped)",
            Trigger::LeaseLapse => "lease lapse (TTL after the last beat)",
            Trigger::TakeoverRace => "lease takeover race (3 clients)",
            Trigger::GarbageBurst => "garbage burst (64 bytes)",
            Trigger::Freeze => "sampler freeze (1 s; watchdog)",
        }
    }

    /// The deceleration inside the time to standstill: from 10 in/s, but for the
    /// takeover race, whose lapse comes 50 ms into the move's ramp (a·0.05 s of
    /// speed at MA7, which takes 0.05 s to lose again; the move starts a little
    /// after the last beat, so this subtracts slightly too much).
    fn decel_s(self) -> f64 {
        match self {
            Trigger::TakeoverRace => 0.05,
            _ => DECEL_S,
        }
    }

    /// A drill leaves faults latched, and maybe the reference moved.
    fn drill(self) -> bool {
        matches!(
            self,
            Trigger::EmergencyStop | Trigger::GarbageBurst | Trigger::Freeze
        )
    }
}

/// What one trial measured.
struct Trial {
    /// Trigger → standstill as the client saw it, seconds.
    still_s: f64,
    /// The daemon's request → confirmed standstill, seconds (None: no new stop).
    confirmed_s: Option<f64>,
    escalation: String,
    /// The encoder where the table stood.
    end_in: f64,
}

async fn status(ch: &Channel) -> Result<pb::SystemStatus, Failure> {
    Ok(SystemServiceClient::new(ch.clone())
        .get_status(pb::GetStatusRequest {})
        .await
        .map_err(other)?
        .into_inner())
}

/// The daemon's last stop once its confirmed count passed `before` (bounded).
async fn confirmed_after(ch: &Channel, before: u64) -> Result<Option<(f64, String)>, Failure> {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let s = status(ch).await?;
        // Settled: a new stop, and none being confirmed.
        if s.stops_confirmed + s.stops_unconfirmed > before {
            tokio::time::sleep(Duration::from_millis(100)).await;
            let s = status(ch).await?;
            return Ok(Some((s.last_stop_confirmed_s, s.last_stop_escalation)));
        }
        if Instant::now() > deadline {
            return Ok(None);
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

async fn inject(ch: &Channel, kind: &str, duration_s: f64, bytes: Vec<u8>) -> Result<(), Failure> {
    pb::lab_service_client::LabServiceClient::new(ch.clone())
        .inject_fault(pb::InjectFaultRequest {
            kind: kind.into(),
            duration_s,
            bytes,
        })
        .await
        .map_err(other)?;
    Ok(())
}

/// A lease stream: its id and the heartbeat sender (dropping it ends the stream).
async fn lease(
    t: &mut TableServiceClient<Channel>,
    ttl_s: f64,
) -> Result<
    (
        String,
        tokio::sync::mpsc::Sender<pb::LeaseRequest>,
        tonic::Streaming<pb::LeaseResponse>,
    ),
    Failure,
> {
    let (beat, beats) = tokio::sync::mpsc::channel::<pb::LeaseRequest>(4);
    let _ = beat
        .send(pb::LeaseRequest {
            ttl_s,
            release: false,
        })
        .await;
    let mut stream = t
        .lease(tokio_stream::wrappers::ReceiverStream::new(beats))
        .await
        .map_err(other)?
        .into_inner();
    let grant = stream
        .message()
        .await
        .map_err(other)?
        .ok_or_else(|| other("no lease"))?;
    Ok((grant.lease_id, beat, stream))
}

/// Seconds from `from` (which may be just ahead) until the table reports still —
/// with `seen_moving`, once it has been seen moving (for a no_wait move polled from
/// before the lapse: a poll before the move began is not a stop; a trigger 0.4 s
/// into a move knows it was moving).
async fn still_after(
    t: &mut TableServiceClient<Channel>,
    from: Instant,
    mut seen_moving: bool,
) -> Result<f64, Failure> {
    loop {
        let s = t
            .get_table_status(pb::GetTableStatusRequest {})
            .await
            .map_err(other)?
            .into_inner();
        seen_moving |= s.moving;
        if !s.moving && seen_moving {
            let now = Instant::now();
            return Ok(if now >= from {
                (now - from).as_secs_f64()
            } else {
                -(from - now).as_secs_f64()
            });
        }
        if from.elapsed() > Duration::from_secs(5) {
            return Err(other(format!("the table did not stop: {s:?}")));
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

async fn trial(ch: &Channel, how: Trigger, k: u32) -> Result<Trial, Failure> {
    let mut t = TableServiceClient::new(ch.clone());
    back(&mut t).await?;
    let before = {
        let s = status(ch).await?;
        s.stops_confirmed + s.stops_unconfirmed
    };
    // The takeover race's winner, held to the end of the trial.
    let mut held = Vec::new();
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
            // Abort and EmergencyStop answer once the daemon confirmed the stop: the
            // standstill is polled meanwhile, as for the other triggers.
            let rpc = match how {
                Trigger::Abort => {
                    let mut t = t.clone();
                    Some(tokio::spawn(async move {
                        t.abort(pb::AbortRequest {}).await.map(|_| ())
                    }))
                }
                Trigger::EmergencyStop => {
                    let mut sys = SystemServiceClient::new(ch.clone());
                    Some(tokio::spawn(async move {
                        sys.emergency_stop(pb::EmergencyStopRequest {})
                            .await
                            .map(|_| ())
                    }))
                }
                _ => {
                    call.abort();
                    None
                }
            };
            let s = still_after(&mut t, t0, true).await?;
            if let Some(rpc) = rpc {
                rpc.await.map_err(other)?.map_err(other)?;
            }
            let _ = call.await;
            s
        }
        Trigger::Deadline => {
            let mut r = tonic::Request::new(far);
            r.set_timeout(INTO_MOVE);
            let t0 = Instant::now() + INTO_MOVE;
            let _ = t.move_absolute(r).await;
            still_after(&mut t, t0, true).await?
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
            let s = still_after(&mut t, t0, false).await?;
            drop(beat);
            s
        }
        Trigger::TakeoverRace => {
            let ttl_s = 0.05;
            let (id, beat, _stream) = lease(&mut t, ttl_s).await?;
            let mut r = tonic::Request::new(pb::MoveAbsoluteRequest {
                no_wait: true,
                ..far
            });
            r.metadata_mut()
                .insert("iar-lease", id.parse().map_err(other)?);
            let _ = beat.send(pb::LeaseRequest::default()).await;
            let last_beat = Instant::now();
            t.move_absolute(r).await.map_err(other)?;
            let t0 = last_beat + Duration::from_secs_f64(ttl_s);
            // Three clients race for the lease from 30 ms after the last beat; the
            // winner holds it until the trial's figures are read.
            let racers: Vec<_> = (0..3)
                .map(|_| {
                    let mut t = t.clone();
                    tokio::spawn(async move {
                        tokio::time::sleep_until((last_beat + Duration::from_millis(30)).into())
                            .await;
                        while last_beat.elapsed() < Duration::from_secs(3) {
                            if let Ok(got) = lease(&mut t, 10.0).await {
                                return Some(got);
                            }
                            tokio::time::sleep(Duration::from_millis(2)).await;
                        }
                        None
                    })
                })
                .collect();
            tokio::time::sleep_until((t0 - Duration::from_millis(20)).into()).await;
            let s = still_after(&mut t, t0, false).await?;
            for r in racers {
                if let Ok(Some(got)) = r.await {
                    held.push(got);
                }
            }
            drop(beat);
            s
        }
        Trigger::GarbageBurst | Trigger::Freeze => {
            let call = {
                let mut t = t.clone();
                tokio::spawn(async move { t.move_absolute(far).await })
            };
            tokio::time::sleep(INTO_MOVE).await;
            let t0 = Instant::now();
            if matches!(how, Trigger::GarbageBurst) {
                inject(
                    ch,
                    "garbage-bytes",
                    1.0,
                    iar::lab::faults::line_noise(u64::from(k) + 1, 64),
                )
                .await?;
            } else {
                inject(ch, "sampler-freeze", 1.0, Vec::new()).await?;
            }
            let s = still_after(&mut t, t0, true).await?;
            let _ = call.await;
            s
        }
    };
    let end_in = t
        .get_table_status(pb::GetTableStatusRequest {})
        .await
        .map_err(other)?
        .into_inner()
        .encoder_in;
    let (confirmed_s, escalation) = match confirmed_after(ch, before).await? {
        Some((c, e)) => (Some(c), e),
        None => (None, String::new()),
    };
    // The winner releases (the table is still: that stop is not this trial's).
    for (_, beat, mut stream) in held {
        let _ = beat
            .send(pb::LeaseRequest {
                ttl_s: 0.0,
                release: true,
            })
            .await;
        // Released once the daemon ends the stream.
        while let Ok(Some(_)) = stream.message().await {}
    }
    if how.drill() {
        // A freeze's watchdog clears once samples flow again.
        tokio::time::sleep(Duration::from_millis(1200)).await;
        SystemServiceClient::new(ch.clone())
            .clear_faults(pb::ClearFaultsRequest {})
            .await
            .map_err(other)?;
        t.home(pb::HomeRequest { no_wait: false })
            .await
            .map_err(other)?;
    }
    Ok(Trial {
        still_s: stop_s,
        confirmed_s,
        escalation,
        end_in,
    })
}

pub fn run(trials: u32) -> Result<(), Failure> {
    let state = std::env::temp_dir().join(format!("iar-bench-safety-{}", std::process::id()));
    let text = format!(
        "listen = \"127.0.0.1:0\"\nstate_dir = {state:?}\n[rt]\npriority = 50\n[lab]\nfault_injection = true\n"
    );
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
            "{trials} trials each; stop 0.4 s into a move at 10 in/s; command latency = time to standstill − {:.1} ms of deceleration; confirmed = the daemon's stop request → standstill confirmed from the controller's status",
            DECEL_S * 1e3
        );
        println!(
            "{:<36} {:>8} {:>8} {:>8} {:>14} {:>14} {:>7}  escalation",
            "trigger", "p50 ms", "max ms", "÷ base", "confirmed p50", "confirmed max", "ran on"
        );
        let mut baseline = None;
        for how in [
            Trigger::Abort,
            Trigger::EmergencyStop,
            Trigger::Deadline,
            Trigger::Disconnect,
            Trigger::LeaseLapse,
            Trigger::TakeoverRace,
            Trigger::GarbageBurst,
            Trigger::Freeze,
        ] {
            let (mut v, mut c, mut ran_on, mut esc) = (Vec::new(), Vec::new(), 0, Vec::new());
            for k in 0..trials {
                let r = trial(&ch, how, k).await?;
                v.push((r.still_s - how.decel_s()) * 1e3);
                if let Some(s) = r.confirmed_s {
                    c.push(s * 1e3);
                }
                // The defect: a stop recorded, and the table at the move's end anyway.
                ran_on += (r.end_in > 10.95 && r.confirmed_s.is_some()) as u32;
                if !esc.contains(&r.escalation) {
                    esc.push(r.escalation);
                }
            }
            let unconfirmed = trials as usize - c.len();
            let (p50, _, _, max) = percentiles(v);
            let (c50, _, _, cmax) = percentiles(c);
            let b = *baseline.get_or_insert(p50);
            println!(
                "{:<36} {:>8.1} {:>8.1} {:>8.2} {:>14.1} {:>14.1} {:>7}  {}{}",
                how.name(),
                p50,
                max,
                p50 / b,
                c50,
                cmax,
                ran_on,
                esc.join(","),
                if unconfirmed > 0 {
                    format!(" ({unconfirmed} with no stop recorded)")
                } else {
                    String::new()
                }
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
