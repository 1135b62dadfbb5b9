//! iard's logic in virtual time: the daemon in-process with `[lab] clock =
//! "virtual"` on a current-thread tokio runtime whose clock is paused, driven through
//! its gRPC API by clients on the same runtime. The virtual lab (controller, emulated
//! AD1170 card, QA2000 model) is stepped by the runtime's clock, which jumps from
//! one pending timer to the next: a move, a minute at rest or a lease's TTL take
//! milliseconds of wall time, no sample is ever lost to the machine's load, and the
//! bounds below are the physics' alone. The real-time end-to-end tests (pty, the
//! real-time thread, faults, the iard binary) are in `tests/daemon.rs`.

mod common;
use common::{STANDARD_MOVE, latest, lossless_stream, reach_in, record, system, table_still};
use iar::daemon::config::RawConfig;
use iar::grpc::pb;
use pb::calibration_service_client::CalibrationServiceClient;
use pb::position_service_client::PositionServiceClient;
use pb::system_service_client::SystemServiceClient;
use pb::table_service_client::TableServiceClient;
use std::future::Future;
use std::time::Duration;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tonic::transport::Channel;

/// Runs `test` against a fresh virtual-time daemon with `extra_toml`, then stops the
/// daemon and checks that it ended cleanly. Returns what `test` returned.
fn with_daemon<T, F, Fut>(extra_toml: &str, test: F) -> T
where
    F: FnOnce(Channel) -> Fut,
    Fut: Future<Output = T>,
{
    with_daemon_at(extra_toml, |ch, _| test(ch))
}

/// `with_daemon`, `test` also given the daemon's URL (for clients of its own).
fn with_daemon_at<T, F, Fut>(extra_toml: &str, test: F) -> T
where
    F: FnOnce(Channel, String) -> Fut,
    Fut: Future<Output = T>,
{
    let state = tempfile::tempdir().unwrap();
    let text = format!(
        "listen = \"127.0.0.1:0\"\nstate_dir = {:?}\n{extra_toml}\n",
        state.path()
    );
    let mut raw = RawConfig::from_toml(&text).unwrap();
    raw.lab.clock = iar::daemon::config::LabClock::Virtual;
    if !text.contains("[web]") {
        raw.web.listen = String::new();
    }
    let cfg = raw.validate().unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .unwrap();
    let out = rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}", listener.local_addr().unwrap());
        let shutdown = CancellationToken::new();
        let daemon = tokio::spawn(iar::service::run(cfg, listener, shutdown.clone()));
        // Ready once health says SERVING (the lab set up, homed and aligned).
        let deadline = Instant::now() + Duration::from_secs(120);
        let ch = loop {
            if let Ok(ch) = Channel::from_shared(url.clone()).unwrap().connect().await {
                let mut h = tonic_health::pb::health_client::HealthClient::new(ch.clone());
                if let Ok(r) = h
                    .check(tonic_health::pb::HealthCheckRequest::default())
                    .await
                {
                    if r.into_inner().status == 1 {
                        break ch;
                    }
                }
            }
            assert!(
                !daemon.is_finished(),
                "the daemon ended before serving: {:?}",
                daemon.await
            );
            assert!(
                Instant::now() < deadline,
                "the daemon did not come up in 120 s (virtual)"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        let out = test(ch, url).await;
        shutdown.cancel();
        daemon.await.unwrap().expect("the daemon ran cleanly");
        out
    });
    drop(state);
    out
}

async fn move_to(ch: &Channel, position_in: f64) {
    TableServiceClient::new(ch.clone())
        .move_absolute(pb::MoveAbsoluteRequest {
            position_in,
            no_wait: false,
        })
        .await
        .unwrap();
}

/// What `grpc.health.v1` says for `service` once its 50 ms poll has seen the change.
async fn health(ch: &Channel, service: &str) -> i32 {
    tokio::time::sleep(Duration::from_millis(120)).await;
    tonic_health::pb::health_client::HealthClient::new(ch.clone())
        .check(tonic_health::pb::HealthCheckRequest {
            service: service.into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status
}

const SERVING: i32 = tonic_health::pb::health_check_response::ServingStatus::Serving as i32;
const NOT_SERVING: i32 = tonic_health::pb::health_check_response::ServingStatus::NotServing as i32;
/// The services whose RPCs move the table, and those that only read the position.
const MOTION_SERVICES: [&str; 3] = [
    "iar.v1.TableService",
    "iar.v1.CalibrationService",
    "iar.v1.ExperimentService",
];
const POSITION_SERVICES: [&str; 3] = ["", "iar.v1.PositionService", "iar.v1.SystemService"];

#[test]
fn a_minute_at_rest_after_start_up_reads_at_rest_and_the_sigma_covers_the_drift() {
    with_daemon("", |ch| async move {
        // Aligned before serving: the position is the encoder's (the table homed at
        // its reference), and no sample has been taken for motion.
        let first = latest(&ch).await;
        let enc0 = table_still(&ch).await.encoder_in;
        assert!(
            (first.position_in - enc0).abs() < 1e-3,
            "aligned at {} vs encoder {enc0}",
            first.position_in
        );
        let mut stream = lossless_stream(&ch).await;
        // 60 s of sample time at rest (300 Hz: 18 000 samples).
        let (mut n, mut moving, mut first_t, mut last) = (0u64, 0u64, None, None);
        while let Some(b) = stream.message().await.unwrap() {
            assert_eq!(b.gap_count, 0);
            for s in b.samples {
                n += 1;
                moving += u64::from(s.state != pb::MotionState::AtRest as i32);
                let t0 = *first_t.get_or_insert(s.sample_time_s);
                let done = s.sample_time_s - t0 >= 60.0;
                last = Some(s);
                if done {
                    break;
                }
            }
            if last
                .as_ref()
                .is_some_and(|s| s.sample_time_s - first_t.unwrap() >= 60.0)
            {
                break;
            }
        }
        let last = last.unwrap();
        // Every sample at rest reads AT_REST: the detector looks at the signal, not
        // at the drifting velocity (it read MOVING after ≈8 s of drift before).
        assert!(n >= 18_000, "{n} samples");
        assert_eq!(
            moving, 0,
            "{moving} of {n} samples at rest read other than AT_REST"
        );
        // Double integration drifts at rest; the reported σ must cover it. 3σ: a
        // Gaussian error exceeds it with probability 0.27 %.
        let err = last.position_in - enc0;
        // The default engine (Kalman, zero mean velocity over each 27 Hz period at
        // detected rest) holds a tool at rest: the target, 0.003 in after a
        // minute (the formulas drift inches here: −3.6 in).
        assert!(err.abs() < 0.003, "after 60 s at rest: error {err:.4} in");
        assert!(
            last.position_sigma_in > 0.0 && err.abs() < 3.0 * last.position_sigma_in,
            "after 60 s at rest: error {err:.4} in, σ {:.4} in",
            last.position_sigma_in
        );
    });
}

#[test]
fn the_standard_move_ends_at_the_encoder_distance() {
    with_daemon("", |ch| async move {
        let mut pos = PositionServiceClient::new(ch.clone());
        move_to(&ch, 1.0).await;
        // No settling time: a ZUPT waits for the signal rest detector itself.
        let z = pos
            .zupt(pb::ZuptRequest { samples: 200 })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(z.samples, 200);
        let e0 = table_still(&ch).await.encoder_in;
        pos.set_position(pb::SetPositionRequest { position_in: e0 })
            .await
            .unwrap();
        let before = system(&ch).await;
        let t0 = Instant::now();
        let after = TableServiceClient::new(ch.clone())
            .contour(pb::ContourRequest {
                frames: STANDARD_MOVE.into(),
                no_wait: false,
            })
            .await
            .unwrap()
            .into_inner();
        assert!(after.ready && !after.moving);
        tokio::time::sleep(Duration::from_millis(300)).await;
        let e1 = table_still(&ch).await.encoder_in;
        let last = latest(&ch).await;
        let window_s = t0.elapsed().as_secs_f64() + 200.0 / 300.0;
        let (encoder, estimate) = (e1 - e0, last.position_in - e0);
        // 208·719·0x1881D/65536 counts = 3.5792 in.
        assert!((encoder - 3.579182).abs() < 2e-4, "encoder moved {encoder}");
        // Derived from the configured sensor errors (tests/common: standard_move_tolerance_in).
        let tol = common::standard_move_tolerance_in(window_s, 200.0, 300.0, encoder);
        assert!(
            (estimate - encoder).abs() < tol,
            "estimate {estimate:.5} vs encoder {encoder:.5} (tolerance {tol:.5})"
        );
        assert_eq!(last.state, pb::MotionState::AtRest as i32);
        assert!((last.encoder_in.unwrap() - e1).abs() < 1e-3);
        let now = system(&ch).await;
        assert_eq!(now.lost_samples, 0, "virtual time loses nothing");
        // Under the virtual clock the bridge runs in the sampling task: no hop, no age.
        assert_eq!(
            (now.publish_age_p50_us, now.publish_age_max_us),
            (0.0, 0.0),
            "{now:?}"
        );
        // The zero-velocity detector against the table's moving bit, over the move:
        // every sample is counted once (the bit is known from the first poll on), and
        // the standard move's 0.25 s coast at constant speed (75 samples, the
        // detector's window 30 of them, the bit polled at 10 Hz) reads rest on the
        // signal while the table moves: false rests, which is why auto-ZUPT also asks
        // the rest latch.
        let counted = |s: &pb::SystemStatus| s.zv_agree + s.zv_false_rest + s.zv_missed_rest;
        assert_eq!(
            counted(&now) - counted(&before),
            now.samples - before.samples,
            "{now:?}"
        );
        assert!(now.zv_false_rest > before.zv_false_rest, "{now:?}");
        assert!(now.zv_agree - before.zv_agree > (now.samples - before.samples) / 2);
    });
}

#[test]
fn a_zupt_asked_for_during_a_move_waits_for_rest() {
    with_daemon("", |ch| async move {
        move_to(&ch, 0.5).await;
        let mover = {
            let ch = ch.clone();
            tokio::spawn(async move { move_to(&ch, 11.0).await })
        };
        // 300 ms into the 1.15 s move (10.5 in at 10 in/s, ramps at 96.6 in/s²).
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(
            TableServiceClient::new(ch.clone())
                .get_table_status(pb::GetTableStatusRequest {})
                .await
                .unwrap()
                .into_inner()
                .moving
        );
        let t0 = Instant::now();
        let z = PositionServiceClient::new(ch.clone())
            .zupt(pb::ZuptRequest { samples: 200 })
            .await
            .unwrap()
            .into_inner();
        let waited_s = t0.elapsed().as_secs_f64();
        mover.await.unwrap();
        // It began only after the move ended: at least the ≈0.85 s left of it, plus
        // the 200 samples (0.667 s) it averaged.
        assert!(waited_s > 0.85 + 0.667, "answered after {waited_s} s");
        // Its bias is the sensor's at rest, not the deceleration's 96.6 in/s² (0.25 G):
        // the QA2000's bias draw and its 2 mrad gravity leak are a few mG at most.
        assert!(z.bias_g.abs() < 5e-3, "bias {} G", z.bias_g);
    });
}

#[test]
fn motion_is_owned_by_its_call_and_stops_when_the_call_goes_away() {
    with_daemon("", |ch| async move {
        let mut t = TableServiceClient::new(ch.clone());
        let start_in = table_still(&ch).await.encoder_in;
        // The deadline: 300 ms into a 1.2 s move. The call ends with the deadline, the
        // table is stopped within 250 ms of it.
        let mut req = tonic::Request::new(pb::MoveAbsoluteRequest {
            position_in: 11.0,
            no_wait: false,
        });
        req.set_timeout(Duration::from_millis(300));
        let e = t.move_absolute(req).await.unwrap_err();
        assert!(
            matches!(
                e.code(),
                tonic::Code::DeadlineExceeded | tonic::Code::Cancelled
            ),
            "{e:?}"
        );
        let end = table_still(&ch).await.encoder_in;
        assert!(
            end - start_in > reach_in(0.3) - 0.518 - 0.2 && end - start_in < reach_in(0.3 + 0.25),
            "stopped at {end} from {start_in} (bound {})",
            reach_in(0.55)
        );
        let r = record(&system(&ch).await, "owner-lost")
            .cloned()
            .expect("owner-lost recorded");
        assert!(!r.latched, "{r:?}");
        // The client going away: the call's task dropped 300 ms into the move.
        move_to(&ch, 0.5).await;
        let start_in = table_still(&ch).await.encoder_in;
        let call = {
            let mut t = t.clone();
            tokio::spawn(async move {
                t.move_absolute(pb::MoveAbsoluteRequest {
                    position_in: 11.0,
                    no_wait: false,
                })
                .await
            })
        };
        tokio::time::sleep(Duration::from_millis(300)).await;
        call.abort();
        let end = table_still(&ch).await.encoder_in;
        assert!(
            end - start_in > 1.0 && end - start_in < reach_in(0.3 + 0.25),
            "stopped at {end} from {start_in}"
        );
        assert_eq!(record(&system(&ch).await, "owner-lost").unwrap().count, 2);
    });
}

#[test]
fn motion_that_outlives_its_call_needs_a_lease_that_stops_the_table_when_it_lapses() {
    with_daemon("", |ch| async move {
        let mut t = TableServiceClient::new(ch.clone());
        let start_in = table_still(&ch).await.encoder_in;
        let e = t
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: 11.0,
                no_wait: true,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::FailedPrecondition);
        assert!(e.message().contains("lease"), "{e:?}");
        // A lease with a 300 ms TTL; one heartbeat, then silence with the stream open.
        let (beat, beats) = tokio::sync::mpsc::channel::<pb::LeaseRequest>(4);
        beat.send(pb::LeaseRequest {
            ttl_s: 0.3,
            release: false,
        })
        .await
        .unwrap();
        let mut lease = t
            .lease(tokio_stream::wrappers::ReceiverStream::new(beats))
            .await
            .unwrap()
            .into_inner();
        let grant = lease.message().await.unwrap().unwrap();
        assert_eq!(grant.ttl_s, 0.3);
        // One holder at a time.
        let (b2, beats2) = tokio::sync::mpsc::channel::<pb::LeaseRequest>(4);
        b2.send(pb::LeaseRequest::default()).await.unwrap();
        let other = match t
            .lease(tokio_stream::wrappers::ReceiverStream::new(beats2))
            .await
        {
            Err(e) => e,
            Ok(r) => r.into_inner().message().await.unwrap_err(),
        };
        assert_eq!(other.code(), tonic::Code::FailedPrecondition, "{other:?}");
        let mut r = tonic::Request::new(pb::MoveAbsoluteRequest {
            position_in: 11.0,
            no_wait: true,
        });
        r.metadata_mut()
            .insert("iar-lease", grant.lease_id.parse().unwrap());
        let t0 = Instant::now();
        beat.send(pb::LeaseRequest::default()).await.unwrap();
        t.move_absolute(r).await.unwrap();
        // Others may not move the table meanwhile.
        let e = t
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: 2.0,
                no_wait: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");
        // No more heartbeats: the lease lapses 300 ms after the last one and the table
        // is stopped within 250 ms of that; in virtual time the lapse is on time.
        let end = lease.message().await.unwrap_err();
        assert_eq!(end.code(), tonic::Code::DeadlineExceeded, "{end:?}");
        let stopped_by = t0.elapsed().as_secs_f64();
        let end_in = table_still(&ch).await.encoder_in;
        assert!(
            (0.3..0.3 + 0.25).contains(&stopped_by) && end_in - start_in < reach_in(0.3 + 0.25),
            "lease ended after {stopped_by} s; the table stopped at {end_in} from {start_in}"
        );
        assert!(record(&system(&ch).await, "owner-lost").is_some());
        drop((beat, b2));
    });
}

#[test]
fn soft_limits_and_the_emergency_stop() {
    with_daemon("", |ch| async move {
        let cfg = CalibrationServiceClient::new(ch.clone())
            .get_config(pb::GetConfigRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            (cfg.travel_min_in, cfg.travel_max_in, cfg.max_speed_in_s),
            (0.0, 11.5, 10.0)
        );
        let mut t = TableServiceClient::new(ch.clone());
        for p in [11.9, 100.0, -1.0] {
            let e = t
                .move_absolute(pb::MoveAbsoluteRequest {
                    position_in: p,
                    no_wait: false,
                })
                .await
                .unwrap_err();
            assert_eq!(e.code(), tonic::Code::OutOfRange, "{p}: {e:?}");
            assert!(e.message().contains("position_in"), "{e:?}");
        }
        let here = table_still(&ch).await.encoder_in;
        let e = t
            .move_incremental(pb::MoveIncrementalRequest {
                distance_in: 11.6 - here,
                no_wait: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::OutOfRange, "{e:?}");
        // A 1.1 MB contour is refused as an argument, quoting a short prefix only.
        let e = t
            .contour(pb::ContourRequest {
                frames: "D".repeat(1_100_000),
                no_wait: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().len() < 1024 && e.message().contains("frames"));
        // Four standard moves in one contour: 4 × 3.579 in leaves the 11.5 in travel.
        let four = format!("D{}0000000000G", &STANDARD_MOVE[1..31].repeat(4));
        let e = t
            .contour(pb::ContourRequest {
                frames: four,
                no_wait: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::OutOfRange, "{e:?}");
        let s = table_still(&ch).await;
        assert!(
            (s.encoder_in - here).abs() < 1e-3,
            "nothing was sent: {s:?}"
        );
        // The emergency stop latches until ClearFaults; the record stays.
        let mut sys = SystemServiceClient::new(ch.clone());
        sys.emergency_stop(pb::EmergencyStopRequest {})
            .await
            .unwrap();
        let e = t
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: 1.0,
                no_wait: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::FailedPrecondition);
        assert!(e.message().contains("emergency-stop"), "{e:?}");
        assert!(
            record(&system(&ch).await, "emergency-stop")
                .unwrap()
                .latched
        );
        // Health tells a client the same before it tries: the services that move the
        // table are NOT_SERVING while the fault is latched, the position still serves,
        // and GetStatus says why.
        for name in MOTION_SERVICES {
            assert_eq!(health(&ch, name).await, NOT_SERVING, "{name}");
        }
        for name in POSITION_SERVICES {
            assert_eq!(health(&ch, name).await, SERVING, "{name:?}");
        }
        let st = system(&ch).await;
        assert!(st.not_serving.is_empty(), "{st:?}");
        assert!(st.motion_not_serving.contains("emergency-stop"), "{st:?}");
        let c = sys
            .clear_faults(pb::ClearFaultsRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(c.cleared, 1);
        for name in MOTION_SERVICES {
            assert_eq!(health(&ch, name).await, SERVING, "{name}");
        }
        assert!(system(&ch).await.motion_not_serving.is_empty());
        move_to(&ch, 1.0).await;
        let r = record(&system(&ch).await, "emergency-stop")
            .cloned()
            .unwrap();
        assert!(!r.latched && r.count == 1, "{r:?}");
    });
}

#[test]
fn a_recording_replayed_through_the_daemon_gives_the_offline_engine_s_position() {
    // A standard move recorded in the virtual lab by iarctl (1 s at rest first).
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("move.csv");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_iarctl"))
        .args([
            "record",
            "--das",
            "sim",
            "--rate",
            "300",
            "--samples",
            "6000",
            "--move",
        ])
        .arg(STANDARD_MOVE)
        .arg("--out")
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Live: the daemon's pipeline with the recording as its DAS (no homing, no
    // alignment: nothing but the recording reaches the engine).
    let cfg = format!(
        "[das]\nreplay = {:?}\n[engine]\nalign_at_start = false\n[table]\nsetup = false\n",
        file
    );
    // Offline: the same file through `process::run` and the engine the daemon builds
    // for this configuration and DAS (its default estimator, the Kalman filter with
    // zero-velocity fixes, is stateful: the same input must meet the same filter).
    let daemon_cfg = RawConfig::from_toml(&cfg).unwrap().validate().unwrap();
    let mut das = iar::das::replay::ReplayDas::open(
        &file,
        None,
        daemon_cfg.das.gain_v_per_a * iar::daemon::QA2000_A_PER_G,
    )
    .unwrap();
    let mut engine = iar::engine::Engine::new(iar::daemon::engine_config(
        &daemon_cfg,
        &iar::das::Das::info(&das),
        daemon_cfg.engine.method,
        Default::default(),
    ));
    let offline = iar::process::run(&mut das, &mut engine, |_, _| {});
    let offline = offline.summary.last.unwrap();
    assert_eq!(offline.sequence, 5999);
    with_daemon(&cfg, |ch| async move {
        // The recording's end stops the sampling loop, and says so: not as a DAS
        // failure (nothing failed, nothing latches), but health is NOT_SERVING, as no
        // sample comes any more. The last sample is the stream's.
        let mut stream = lossless_stream(&ch).await;
        let reader = tokio::spawn(async move {
            let mut last = None;
            while let Ok(Some(b)) = stream.message().await {
                if let Some(s) = b.samples.last() {
                    last = Some(s.clone());
                    if s.sequence == 5999 {
                        break;
                    }
                }
            }
            last
        });
        let deadline = Instant::now() + Duration::from_secs(60);
        let status = loop {
            let s = system(&ch).await;
            if s.recording_ended {
                break s;
            }
            assert!(Instant::now() < deadline, "the replay did not end: {s:?}");
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        assert!(status.das_failure.is_empty(), "{status:?}");
        assert!(
            status.not_serving.contains("end of recording"),
            "{status:?}"
        );
        let r = record(&system(&ch).await, "recording-ended").cloned();
        assert!(r.as_ref().is_some_and(|r| !r.latched), "{r:?}");
        assert!(record(&system(&ch).await, "das-failure").is_none());
        for name in POSITION_SERVICES.iter().chain(&MOTION_SERVICES) {
            assert_eq!(health(&ch, name).await, NOT_SERVING, "{name:?}");
        }
        assert_eq!((status.samples, status.lost_samples), (6000, 0));
        // GetPosition does not pass the last sample off as a current position.
        let e = PositionServiceClient::new(ch.clone())
            .get_position(pb::GetPositionRequest {})
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unavailable, "{e:?}");
        assert!(e.message().contains("end of recording"), "{e:?}");
        let last = reader
            .await
            .unwrap()
            .expect("the stream carried the replay");
        // The same samples through the same engine: the same position, bit for bit.
        assert_eq!(last.sequence, offline.sequence);
        assert_eq!(last.position_in, offline.position_in);
        assert_eq!(last.velocity_in_s, offline.velocity_in_s);
        // The move is in the recording: 3.579 in (less the drift of 20 s unaligned).
        assert!(last.position_in.abs() > 1.0, "{}", last.position_in);
    });
}

#[test]
fn a_virtual_session_from_one_seed_is_bit_identical_every_time() {
    // Start-up (homing, alignment), rest, a standard move at a fixed virtual time,
    // rest, a ZUPT: every sample the daemon streams over those 12 s of sample time,
    // as bits. Two sessions from the same seed must agree on every one, and a third
    // from another seed must not (else the comparison could not fail).
    let session = |seed: u64| {
        with_daemon(&format!("[lab]\nseed = {seed}\n"), |ch| async move {
            let t0 = Instant::now();
            let mut stream = lossless_stream(&ch).await;
            let reader = tokio::spawn(async move {
                let mut seen = Vec::new();
                while let Some(b) = stream.message().await.unwrap() {
                    assert_eq!(b.gap_count, 0);
                    for s in b.samples {
                        let done = s.sample_time_s >= 12.0;
                        seen.push((
                            s.sequence,
                            s.position_in.to_bits(),
                            s.velocity_in_s.to_bits(),
                            s.position_sigma_in.to_bits(),
                            s.state,
                            s.encoder_in.map(f64::to_bits),
                        ));
                        if done {
                            return seen;
                        }
                    }
                }
                seen
            });
            tokio::time::sleep_until(t0 + Duration::from_secs(2)).await;
            TableServiceClient::new(ch.clone())
                .contour(pb::ContourRequest {
                    frames: STANDARD_MOVE.into(),
                    no_wait: false,
                })
                .await
                .unwrap();
            tokio::time::sleep_until(t0 + Duration::from_secs(8)).await;
            PositionServiceClient::new(ch.clone())
                .zupt(pb::ZuptRequest::default())
                .await
                .unwrap();
            reader.await.unwrap()
        })
    };
    let a = session(7);
    let b = session(7);
    let c = session(8);
    // The stream starts where the subscription found it; from there on, all of it.
    assert!(a.len() > 2_000, "{} samples", a.len());
    assert_eq!(a.len(), b.len());
    let first_diff = a.iter().zip(&b).position(|(x, y)| x != y);
    assert_eq!(
        first_diff, None,
        "the sessions part at sample {first_diff:?}"
    );
    assert_ne!(a, c, "another seed gave the same samples");
    // And the same bits as before the restructuring of issue 20.
    let bytes: Vec<u8> = a
        .iter()
        .flat_map(|(seq, p, v, sd, st, enc)| {
            let mut b = Vec::with_capacity(44);
            b.extend_from_slice(&seq.to_le_bytes());
            b.extend_from_slice(&p.to_le_bytes());
            b.extend_from_slice(&v.to_le_bytes());
            b.extend_from_slice(&sd.to_le_bytes());
            b.extend_from_slice(&st.to_le_bytes());
            b.extend_from_slice(&enc.unwrap_or(u64::MAX).to_le_bytes());
            b
        })
        .collect();
    common::check_golden("daemon_virtual_session_seed7", &bytes);
}

#[test]
fn a_sampler_frozen_mid_move_degrades_every_sample_until_the_next_zupt() {
    use pb::lab_service_client::LabServiceClient;
    // The frozen daemon: 2 s without a sample in the middle of the standard
    // move. At the card's 300.03 Hz it triggers 2 s × 300.03 = 600.06 conversions
    // meanwhile, and each is overwritten by its converter's next one long before the
    // reader wakes: all are lost (sampler::lost_after_late, the AD1170 pair:
    // ⌊(late + phase − window)/period⌋ + 1), 600 or 601 by the freeze's phase
    // within a sample period.
    const FREEZE_S: f64 = 2.0;
    with_daemon("[lab]\nfault_injection = true\n", |ch| async move {
        let rate_hz = CalibrationServiceClient::new(ch.clone())
            .get_config(pb::GetConfigRequest {})
            .await
            .unwrap()
            .into_inner()
            .rate_hz;
        let fewest = (FREEZE_S * rate_hz).floor() as u64;
        move_to(&ch, 1.0).await;
        table_still(&ch).await;
        PositionServiceClient::new(ch.clone())
            .zupt(pb::ZuptRequest::default())
            .await
            .unwrap();
        let before = system(&ch).await;
        assert_eq!(before.lost_samples, 0);
        let mut stream = lossless_stream(&ch).await;
        let mover = {
            let ch = ch.clone();
            tokio::spawn(async move {
                TableServiceClient::new(ch)
                    .contour(pb::ContourRequest {
                        frames: STANDARD_MOVE.into(),
                        no_wait: false,
                    })
                    .await
            })
        };
        tokio::time::sleep(Duration::from_millis(150)).await;
        LabServiceClient::new(ch.clone())
            .inject_fault(pb::InjectFaultRequest {
                kind: "sampler-freeze".into(),
                duration_s: FREEZE_S,
                bytes: vec![],
            })
            .await
            .unwrap();
        // Meanwhile no current position is claimed: past the watchdog's 0.5 s
        // without a sample, GetPosition is UNAVAILABLE.
        tokio::time::sleep(Duration::from_millis(700)).await;
        let e = PositionServiceClient::new(ch.clone())
            .get_position(pb::GetPositionRequest {})
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unavailable, "{e:?}");
        assert!(e.message().contains("no sample for"), "{e:?}");
        // No sample for longer than the watchdog's 0.5 s: the monitor stopped the
        // table (the move's call says so) and latched the fault.
        let e = mover.await.unwrap().unwrap_err();
        assert_eq!(e.code(), tonic::Code::Aborted, "{e:?}");
        assert!(e.message().contains("watchdog"), "{e:?}");
        tokio::time::sleep(Duration::from_millis(500)).await;
        let enc = table_still(&ch).await.encoder_in;
        let st = system(&ch).await;
        assert!(record(&st, "watchdog").is_some_and(|r| r.latched), "{st:?}");
        // Every lost sample is in one counted gap, listed with the state it left.
        let lost_expected = st.lost_samples;
        assert!((fewest..=fewest + 1).contains(&lost_expected), "{st:?}");
        assert_eq!(st.gaps_total, 1, "{st:?}");
        assert_eq!(st.gap_samples_total, lost_expected);
        let gap = st.gaps.last().unwrap();
        assert_eq!(gap.samples, lost_expected);
        assert_eq!(gap.state, pb::MotionState::Degraded as i32, "{gap:?}");
        assert!(record(&st, "degraded-estimate").is_some_and(|r| !r.latched));
        // The position is not confident: every sample since the gap says DEGRADED,
        // and its σ covers its error.
        let last = latest(&ch).await;
        assert_eq!(last.state, pb::MotionState::Degraded as i32);
        let err = last.position_in - enc;
        // (Measured: 19.2 in off, held acceleration; σ ≈ 1200 in from the unseen
        // 1 G over 2 s — it was 0.014 in before gaps grew σ: a confident lie.)
        assert!(
            err.abs() < 2.0 * last.position_sigma_in,
            "error {err:.3} in against σ {:.3} in",
            last.position_sigma_in
        );
        let (mut seen_gap, mut n_after) = (false, 0u64);
        let mut prev_seq = None;
        'read: while let Some(b) = stream.message().await.unwrap() {
            assert_eq!(b.gap_count, 0, "the stream itself lost nothing");
            for s in b.samples {
                if let Some(p) = prev_seq {
                    if s.sequence != p + 1 {
                        assert_eq!(s.sequence - p - 1, lost_expected);
                        seen_gap = true;
                    }
                }
                prev_seq = Some(s.sequence);
                if seen_gap {
                    n_after += 1;
                    assert_eq!(s.state, pb::MotionState::Degraded as i32, "{s:?}");
                    if s.sequence >= last.sequence {
                        break 'read;
                    }
                }
            }
        }
        assert!(seen_gap && n_after > 100, "{n_after} samples after the gap");
        // Degraded and at rest, the table reporting still: the fixes at detected rest
        // go on (cross-checked with the controller, the degraded velocity's latch
        // being no guide), so the velocity the gap left is taken out and the
        // position, however wrong, stops running away. Without them the gap's
        // velocity error stays: the position walks by it for good. Over 5 s with
        // the fixes: |v| ≤ a few ×1e-4 in/s (as a still table's), so well under
        // 0.01 in of change.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let a = latest(&ch).await;
        tokio::time::sleep(Duration::from_secs(5)).await;
        let b = latest(&ch).await;
        assert_eq!(b.state, pb::MotionState::Degraded as i32, "{b:?}");
        assert!(
            (b.position_in - a.position_in).abs() < 0.01 && b.velocity_in_s.abs() < 0.01,
            "degraded at rest, the position walked {:.4} in in 5 s (v {:+.4} in/s)",
            b.position_in - a.position_in,
            b.velocity_in_s
        );
        // A ZUPT at rest does not end it (issue 19 item 5: it used to, and reported
        // AT_REST 7 in off): it fixes velocity and bias, not the position the gap
        // lost. The position is still off by about as much, and still DEGRADED.
        PositionServiceClient::new(ch.clone())
            .zupt(pb::ZuptRequest::default())
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
        let z = latest(&ch).await;
        assert_eq!(z.state, pb::MotionState::Degraded as i32, "{z:?}");
        assert!(
            z.velocity_in_s.abs() < 0.05,
            "the ZUPT fixed the velocity: {z:?}"
        );
        // A position fix does: SetPosition to the encoder.
        PositionServiceClient::new(ch.clone())
            .set_position(pb::SetPositionRequest { position_in: enc })
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
        let f = latest(&ch).await;
        assert_eq!(f.state, pb::MotionState::AtRest as i32, "{f:?}");
        assert!((f.position_in - enc).abs() < 0.01, "{f:?}");
    });
}

/// Issue 19 item 5: the whole daemon frozen mid-move (SIGSTOP: the monitor stands
/// still too). In virtual time that is `tokio::time::advance` with nothing else
/// polled meanwhile: 2 s pass at once, and on resume the sampling loop catches up
/// (600 samples lost, the AD1170's one result per converter) before anyone looks.
/// The monitor never saw a stall while it lasted; the gap itself — 2 s of sample
/// time while the table moved, past the watchdog's 0.5 s — must latch the watchdog
/// fault, and the move must not report success.
#[test]
fn a_daemon_frozen_whole_mid_move_latches_the_watchdog_from_the_gap() {
    const FREEZE_S: f64 = 2.0;
    with_daemon("", |ch| async move {
        move_to(&ch, 1.0).await;
        table_still(&ch).await;
        PositionServiceClient::new(ch.clone())
            .zupt(pb::ZuptRequest::default())
            .await
            .unwrap();
        let mover = {
            let ch = ch.clone();
            tokio::spawn(async move {
                TableServiceClient::new(ch)
                    .contour(pb::ContourRequest {
                        frames: STANDARD_MOVE.into(),
                        no_wait: false,
                    })
                    .await
            })
        };
        tokio::time::sleep(Duration::from_millis(150)).await;
        tokio::time::advance(Duration::from_secs_f64(FREEZE_S)).await;
        let r = mover.await.unwrap();
        let e = r.expect_err("a move across a 2 s freeze reported success");
        assert_eq!(e.code(), tonic::Code::Aborted, "{e:?}");
        assert!(e.message().contains("watchdog"), "{e:?}");
        let st = system(&ch).await;
        let w = record(&st, "watchdog").expect("a watchdog record");
        assert!(w.latched, "{w:?}");
        let gap = st
            .gaps
            .iter()
            .find(|g| g.samples as f64 >= 0.9 * FREEZE_S * 300.0)
            .unwrap_or_else(|| panic!("no gap of the freeze: {:?}", st.gaps));
        assert_eq!(gap.state, pb::MotionState::Degraded as i32, "{gap:?}");
        let last = latest(&ch).await;
        assert_eq!(last.state, pb::MotionState::Degraded as i32, "{last:?}");
    });
}

#[test]
fn the_sampling_loop_is_not_stopped_under_a_moving_table() {
    // A rate change stops the sampling loop; a motion it did not sample would be
    // lost with no gap in the sample index to show for it. Mid-move it is refused;
    // at rest it goes through and the samples go on, AT_REST.
    with_daemon("", |ch| async move {
        let mut cal = CalibrationServiceClient::new(ch.clone());
        let mover = {
            let ch = ch.clone();
            tokio::spawn(async move { move_to(&ch, 9.0).await })
        };
        tokio::time::sleep(Duration::from_millis(200)).await;
        let e = cal
            .set_sampling_rate(pb::SetSamplingRateRequest { rate_hz: 250.0 })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");
        // The waiting move owns the table: the table is busy.
        assert!(e.message().contains("busy (a move"), "{e:?}");
        mover.await.unwrap();
        table_still(&ch).await;
        let before = latest(&ch).await;
        let r = cal
            .set_sampling_rate(pb::SetSamplingRateRequest { rate_hz: 250.0 })
            .await
            .unwrap()
            .into_inner();
        // The AD1170 pair's nearest rate: 2 MHz / 8000 counts = 250 Hz exactly.
        assert_eq!(r.actual_rate_hz, 250.0);
        tokio::time::sleep(Duration::from_secs(2)).await;
        let st = system(&ch).await;
        assert_eq!(st.rate_hz, 250.0);
        assert_eq!(st.lost_samples, 0);
        // The stop waited for the deceleration's tail (asked the instant the table
        // reported still, it used to keep the tail's 0.85 in/s for good), and the
        // sample clock goes on: time and sequence continue, the estimate at rest
        // within its σ of the encoder.
        let after = latest(&ch).await;
        assert_eq!(after.state, pb::MotionState::AtRest as i32);
        assert!(after.sample_time_s > before.sample_time_s + 2.0);
        assert!(after.sequence > before.sequence + 500);
        let err = after.position_in - table_still(&ch).await.encoder_in;
        assert!(
            after.velocity_in_s.abs() < 0.01 && err.abs() < 3.0 * after.position_sigma_in,
            "v {} in/s, error {err} in, σ {} in",
            after.velocity_in_s,
            after.position_sigma_in
        );
    });
}

async fn inject(ch: &Channel, kind: &str, bytes: &[u8]) {
    pb::lab_service_client::LabServiceClient::new(ch.clone())
        .inject_fault(pb::InjectFaultRequest {
            kind: kind.into(),
            duration_s: 1.0,
            bytes: bytes.to_vec(),
        })
        .await
        .unwrap();
}

async fn clear_faults(ch: &Channel) -> Result<u32, tonic::Status> {
    SystemServiceClient::new(ch.clone())
        .clear_faults(pb::ClearFaultsRequest {})
        .await
        .map(|r| r.into_inner().cleared)
}

/// A 0 → 11 in move whose call waits, spawned; the table at 0 first.
async fn far_move(ch: &Channel) -> tokio::task::JoinHandle<Result<pb::TableStatus, tonic::Status>> {
    move_to(ch, 0.0).await;
    table_still(ch).await;
    let mut t = TableServiceClient::new(ch.clone());
    tokio::spawn(async move {
        t.move_absolute(pb::MoveAbsoluteRequest {
            position_in: 11.0,
            no_wait: false,
        })
        .await
        .map(|r| r.into_inner())
    })
}

#[test]
fn a_lapsed_lease_raced_for_by_three_clients_is_taken_only_after_the_table_stopped() {
    // Issue 19, defect 1: A holds a 50 ms lease, sends no heartbeat after its
    // no_wait move to 11 in; three clients ask for the lease every millisecond from
    // 40 ms on. `Lease::grant` replaced the lapsed holder and the old holder's watch
    // found no lease and left without stopping: the table ran on to 11 in.
    with_daemon("", |ch| async move {
        let mut t = TableServiceClient::new(ch.clone());
        move_to(&ch, 0.0).await;
        let start_in = table_still(&ch).await.encoder_in;
        let (beat, beats) = tokio::sync::mpsc::channel::<pb::LeaseRequest>(4);
        beat.send(pb::LeaseRequest {
            ttl_s: 0.05,
            release: false,
        })
        .await
        .unwrap();
        let mut a = t
            .lease(tokio_stream::wrappers::ReceiverStream::new(beats))
            .await
            .unwrap()
            .into_inner();
        let grant = a.message().await.unwrap().unwrap();
        let mut r = tonic::Request::new(pb::MoveAbsoluteRequest {
            position_in: 11.0,
            no_wait: true,
        });
        r.metadata_mut()
            .insert("iar-lease", grant.lease_id.parse().unwrap());
        beat.send(pb::LeaseRequest::default()).await.unwrap();
        let t0 = Instant::now();
        t.move_absolute(r).await.unwrap();
        let racers: Vec<_> = (0..3)
            .map(|_| {
                let mut t = t.clone();
                tokio::spawn(async move {
                    tokio::time::sleep_until(t0 + Duration::from_millis(40)).await;
                    loop {
                        let (b, bs) = tokio::sync::mpsc::channel::<pb::LeaseRequest>(4);
                        b.send(pb::LeaseRequest {
                            ttl_s: 5.0,
                            release: false,
                        })
                        .await
                        .unwrap();
                        let got = match t
                            .lease(tokio_stream::wrappers::ReceiverStream::new(bs))
                            .await
                        {
                            Ok(s) => s.into_inner().message().await.ok().flatten(),
                            Err(_) => None,
                        };
                        if got.is_some() {
                            return (Instant::now() - t0, b);
                        }
                        tokio::time::sleep(Duration::from_millis(1)).await;
                    }
                })
            })
            .collect();
        // Exactly one racer gets it (the others are refused while it holds it).
        let (won_after, _keep) = futures_util::future::select_all(racers).await.0.unwrap();
        let s = system(&ch).await;
        // The lease changed hands only after a confirmed standstill: the stop path
        // confirmed one, and by then the table was still.
        assert!(s.stops_confirmed >= 1, "{s:?}");
        let still = table_still(&ch).await;
        // Stopped within the TTL and the confirmation: reach_in of 50 ms plus the
        // stop path's first step (2 × 0.1035 + 0.05 s) at most — never 11 in.
        assert!(
            still.encoder_in - start_in < reach_in(0.05 + 0.257),
            "the table ran on to {} in (lease taken after {won_after:?})",
            still.encoder_in
        );
        tokio::time::sleep(Duration::from_secs(2)).await;
        let end = table_still(&ch).await.encoder_in;
        assert!((end - still.encoder_in).abs() < 1e-3, "moved on to {end}");
        assert!(record(&system(&ch).await, "owner-lost").is_some());
        drop(beat);
    });
}

#[test]
fn line_noise_mid_move_stops_the_table_and_confirms_it() {
    // Issue 19, defect 2: a command error and a stray address byte (the controller
    // deselected) 0.3 s into a 0 → 11 in move. The fault latched and the waiting
    // move returned ABORTED, but nothing stopped the table — the bare X the monitor
    // might send a deselected controller ignores: it ran on to 11 in.
    with_daemon("[lab]\nfault_injection = true\n", |ch| async move {
        let call = far_move(&ch).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        inject(&ch, "garbage-bytes", &[0x01, b'?', 0x05]).await;
        let e = call.await.unwrap().unwrap_err();
        assert_eq!(e.code(), tonic::Code::Aborted, "{e:?}");
        let s = table_still(&ch).await;
        // Stopped from 10 in/s within the stop path's first step of the fault's
        // detection: short of reach_in(0.3 + 0.257 + 0.05).
        assert!(
            s.encoder_in < reach_in(0.3 + 0.307),
            "ran on to {} in",
            s.encoder_in
        );
        tokio::time::sleep(Duration::from_secs(2)).await;
        let later = table_still(&ch).await;
        assert!((later.encoder_in - s.encoder_in).abs() < 1e-3, "{later:?}");
        let st = system(&ch).await;
        assert!(
            st.stops_confirmed >= 1 && st.stops_unconfirmed == 0,
            "{st:?}"
        );
        assert!(!st.last_stop_escalation.is_empty(), "{st:?}");
        assert!(
            record(&st, "table-fault").is_some_and(|r| r.latched),
            "{st:?}"
        );
        // Cleared, the table moves again.
        assert!(clear_faults(&ch).await.unwrap() >= 1);
        move_to(&ch, 2.0).await;
        assert!((table_still(&ch).await.encoder_in - 2.0).abs() < 1e-3);
    });
}

#[test]
fn a_servo_turned_off_by_noise_is_turned_on_by_clear_faults() {
    // Issue 19, defect 2's burst: noise that holds an abort and a servo-off (X, J)
    // leaves the controller servo-off (status 0xA05). ClearFaults said "cleared" but
    // Home and every move were ABORTED until the daemon restarted.
    with_daemon("[lab]\nfault_injection = true\n", |ch| async move {
        move_to(&ch, 1.0).await;
        inject(&ch, "garbage-bytes", &[0x01, b'X', b'J']).await;
        tokio::time::sleep(Duration::from_millis(200)).await;
        let st = system(&ch).await;
        let r = record(&st, "table-fault").cloned();
        assert!(
            r.as_ref()
                .is_some_and(|r| r.latched && r.cause.contains("servo")),
            "{st:?}"
        );
        let mut t = TableServiceClient::new(ch.clone());
        let e = t
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: 2.0,
                no_wait: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");
        assert!(clear_faults(&ch).await.unwrap() >= 1);
        // Cleared means it moves: the servo is on again.
        move_to(&ch, 2.0).await;
        let s = table_still(&ch).await;
        assert!((s.encoder_in - 2.0).abs() < 1e-3, "{s:?}");
        t.home(pb::HomeRequest { no_wait: false }).await.unwrap();
    });
}

#[test]
fn a_zero_shifted_by_line_noise_at_rest_is_a_lost_reference() {
    // Noticed at the last stop (issue 19's "homing that cannot be fooled"): noise
    // holding the controller's `Z` (define the current position as zero) moves its
    // zero by the whole position without clearing the homed bit, and every later
    // target is measured from the wrong zero. The premise is checked first: at 5 in
    // the controller reads ≈0 after the noise. A still table's encoder cannot move
    // with nothing sent, so the daemon must take the reference as lost: a fault
    // latched, and after ClearFaults only a Home moves the table.
    with_daemon("[lab]\nfault_injection = true\n", |ch| async move {
        move_to(&ch, 5.0).await;
        assert!((table_still(&ch).await.encoder_in - 5.0).abs() < 1e-3);
        inject(&ch, "garbage-bytes", &[0x01, b'Z']).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let s = table_still(&ch).await;
        assert!(s.encoder_in.abs() < 1e-3, "the noise re-zeroed it: {s:?}");
        let st = system(&ch).await;
        assert!(
            record(&st, "table-fault")
                .is_some_and(|r| r.latched && r.cause.contains("zero or offset changed")),
            "{st:?}"
        );
        assert!(clear_faults(&ch).await.unwrap() >= 1);
        let mut t = TableServiceClient::new(ch.clone());
        let e = t
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: 2.0,
                no_wait: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");
        assert!(e.message().contains("home it first"), "{e:?}");
        t.home(pb::HomeRequest { no_wait: false }).await.unwrap();
        move_to(&ch, 2.0).await;
        assert!((table_still(&ch).await.encoder_in - 2.0).abs() < 1e-3);
    });
}

#[test]
fn after_a_controller_reset_only_homing_moves_the_table() {
    // Issue 19, defect 3: a controller reset mid-move; the encoder restarts at 0
    // where the table stops, homed = false. After ClearFaults a MoveAbsolute(11.5) —
    // inside the soft limits by the reset encoder — drove into the +limit switch.
    with_daemon("[lab]\nfault_injection = true\n", |ch| async move {
        let call = far_move(&ch).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        inject(&ch, "controller-reset", &[]).await;
        let _ = call.await.unwrap();
        let s = table_still(&ch).await;
        assert!(
            s.encoder_in.abs() < 0.6,
            "the encoder restarted near 0: {s:?}"
        );
        clear_faults(&ch).await.unwrap();
        let mut t = TableServiceClient::new(ch.clone());
        for e in [
            t.move_absolute(pb::MoveAbsoluteRequest {
                position_in: 11.5,
                no_wait: false,
            })
            .await
            .unwrap_err(),
            t.move_incremental(pb::MoveIncrementalRequest {
                distance_in: 1.0,
                no_wait: false,
            })
            .await
            .unwrap_err(),
            t.contour(pb::ContourRequest {
                frames: STANDARD_MOVE.into(),
                no_wait: false,
            })
            .await
            .unwrap_err(),
        ] {
            assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");
            assert!(
                e.message().contains("home") && e.message().contains("reset"),
                "{e:?}"
            );
        }
        let st = system(&ch).await;
        assert!(record(&st, "limit-switch").is_none(), "{st:?}");
        // Homed again, the reference is back: 11.5 in is inside the switches.
        t.home(pb::HomeRequest { no_wait: false }).await.unwrap();
        move_to(&ch, 11.5).await;
        let s = table_still(&ch).await;
        assert!((s.encoder_in - 11.5).abs() < 1e-3, "{s:?}");
        assert!(record(&system(&ch).await, "limit-switch").is_none());
    });
}

#[test]
fn a_stray_byte_mid_move_stops_the_table_in_doubt() {
    // A stray address byte (0x05) deselects the controller mid-move: no fault, only
    // a resynchronisation — but noise that reached the controller may have changed
    // its commands, so the table is stopped and the waiting move says why.
    with_daemon("[lab]\nfault_injection = true\n", |ch| async move {
        let call = far_move(&ch).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        inject(&ch, "garbage-bytes", &[0x05]).await;
        let e = call.await.unwrap().unwrap_err();
        assert_eq!(e.code(), tonic::Code::Aborted, "{e:?}");
        assert!(e.message().contains("line noise"), "{e:?}");
        let s = table_still(&ch).await;
        // Noticed at the monitor's next poll (50 ms), stopped within the first step.
        assert!(
            s.encoder_in < reach_in(0.3 + 0.05 + 0.257),
            "ran on to {}",
            s.encoder_in
        );
        let st = system(&ch).await;
        assert!(
            record(&st, "link-resync").is_some_and(|r| !r.latched),
            "{st:?}"
        );
        // Nothing latched: the next move goes.
        move_to(&ch, 2.0).await;
    });
}

/// `[auth] local_operators = false`: with no tokens, a loopback peer reads but is no
/// longer an operator (before, any local process was, and the key did not exist);
/// with tokens, the token is what counts, from loopback too. (ClearFaults and a
/// move: operator RPCs; EmergencyStop is open to every client.)
#[test]
fn local_operators_false_needs_a_token_even_from_loopback() {
    let clear = |ch: Channel, token: Option<&'static str>| async move {
        let mut req = tonic::Request::new(pb::ClearFaultsRequest {});
        if let Some(t) = token {
            req.metadata_mut()
                .insert("authorization", format!("Bearer {t}").parse().unwrap());
        }
        SystemServiceClient::new(ch).clear_faults(req).await
    };
    with_daemon("[auth]\nlocal_operators = false\n", |ch| async move {
        let e = clear(ch.clone(), None).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::PermissionDenied, "{e:?}");
        assert!(e.message().contains("auth.local_operators"), "{e:?}");
        let e = TableServiceClient::new(ch.clone())
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: 5.0,
                no_wait: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::PermissionDenied, "{e:?}");
        // Reads stay open.
        assert!(system(&ch).await.faults.is_empty());
    });
    with_daemon(
        "tokens = [\"op-token\"]\n[auth]\nlocal_operators = false\n",
        |ch| async move {
            let e = clear(ch.clone(), None).await.unwrap_err();
            assert_eq!(e.code(), tonic::Code::Unauthenticated, "{e:?}");
            clear(ch.clone(), Some("op-token")).await.unwrap();
        },
    );
    // The default: a loopback peer is an operator.
    with_daemon("", |ch| async move {
        clear(ch.clone(), None).await.unwrap();
    });
}

/// Issue 19, item 8's smaller defects, each through its RPC: SetPosition accepted
/// ±1e308; SetSamplingRate said "invalid rate_hz = 30.5: invalid rate_hz = 30.5: …";
/// CalibrateAdc with `input_v = -1` answered the chip's "CMD ERR" naming nothing.
#[test]
fn small_bad_arguments_are_refused_naming_the_field_once() {
    with_daemon("", |ch| async move {
        let mut pos = PositionServiceClient::new(ch.clone());
        for v in [1e308, -1e308, 11.6, -0.1] {
            let e = pos
                .set_position(pb::SetPositionRequest { position_in: v })
                .await
                .unwrap_err();
            assert_eq!(e.code(), tonic::Code::InvalidArgument, "{v}: {e:?}");
            assert!(
                e.message().contains("position_in") && e.message().contains("travel"),
                "{v}: {e:?}"
            );
        }
        // Inside the travel (0 to 11.5 in by default) it is a position.
        pos.set_position(pb::SetPositionRequest { position_in: 5.0 })
            .await
            .unwrap();
        let mut cal = CalibrationServiceClient::new(ch.clone());
        let e = cal
            .set_sampling_rate(pb::SetSamplingRateRequest { rate_hz: 30.5 })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        assert_eq!(e.message().matches("rate_hz = 30.5").count(), 1, "{e:?}");
        assert!(e.message().contains("counter"), "{e:?}");
        let e = cal
            .calibrate_adc(pb::CalibrateAdcRequest {
                phase: pb::AdcPhase::ReferenceApplied as i32,
                input_v: -1.0,
                save: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        assert!(
            e.message().contains("input_v") && e.message().contains("4.5 to 5.5 V"),
            "{e:?}"
        );
    });
}

/// A 16 KB `iar-lease` header was refused by HTTP/2 before any handler (UNKNOWN):
/// now it reaches the check and is INVALID_ARGUMENT naming the header.
#[test]
fn an_oversized_lease_header_is_invalid_argument() {
    with_daemon("", |ch| async move {
        let mut req = tonic::Request::new(pb::MoveAbsoluteRequest {
            position_in: 5.0,
            no_wait: false,
        });
        req.metadata_mut()
            .insert("iar-lease", "x".repeat(16 * 1024).parse().unwrap());
        let e = TableServiceClient::new(ch.clone())
            .move_absolute(req)
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        assert!(e.message().contains("iar-lease: 16384 bytes"), "{e:?}");
    });
}

/// Issue 19 item 8: CalibrateAdc stops the sampling loop; the restarted AD1170 pair
/// counts its samples (index and time) from 0 again, and the stream went back with
/// it — sequence numbers repeated and sample time ran backwards, once per phase.
/// The sample clock stands still while the converters calibrate, so nothing is
/// lost: the stream must go on from its last sample, each sequence the previous one
/// plus one (no gap counted, none lost) and the sample time strictly increasing.
#[test]
fn calibrate_adc_does_not_rewind_the_stream() {
    with_daemon("", |ch| async move {
        let mut stream = lossless_stream(&ch).await;
        let cal = {
            let ch = ch.clone();
            tokio::spawn(async move {
                // Let the stream run a second first.
                tokio::time::sleep(Duration::from_secs(1)).await;
                let mut cal = CalibrationServiceClient::new(ch);
                for phase in [pb::AdcPhase::ReferenceApplied, pb::AdcPhase::Readback] {
                    cal.calibrate_adc(pb::CalibrateAdcRequest {
                        phase: phase as i32,
                        input_v: 0.0,
                        save: false,
                    })
                    .await
                    .unwrap();
                }
            })
        };
        let (mut last, mut n, mut after_cal): (Option<(u64, f64)>, u64, u64) = (None, 0, 0);
        while let Some(b) = stream.message().await.unwrap() {
            assert_eq!(b.gap_count, 0, "the subscriber lost samples");
            for s in b.samples {
                if let Some((seq, t)) = last {
                    assert_eq!(
                        s.sequence,
                        seq + 1,
                        "sequence {} after {seq} (sample {n})",
                        s.sequence
                    );
                    assert!(
                        s.sample_time_s > t,
                        "sample time {} after {t} (sequence {})",
                        s.sample_time_s,
                        s.sequence
                    );
                }
                last = Some((s.sequence, s.sample_time_s));
                n += 1;
                after_cal += u64::from(cal.is_finished());
            }
            // A second of samples (300 Hz) after both phases.
            if after_cal > 300 {
                break;
            }
        }
        cal.await.unwrap();
        let st = system(&ch).await;
        assert_eq!((st.lost_samples, st.gaps_total), (0, 0));
    });
}

/// A request body of raw bytes, sent whole.
struct RawBody(Option<tonic::codegen::Bytes>);

impl http_body::Body for RawBody {
    type Data = tonic::codegen::Bytes;
    type Error = std::convert::Infallible;

    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        _: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<http_body::Frame<Self::Data>, Self::Error>>> {
        std::task::Poll::Ready(self.0.take().map(|b| Ok(http_body::Frame::data(b))))
    }
}

/// One gRPC message's framing: no compression, the length, the bytes.
fn grpc_frame(msg: &[u8]) -> Vec<u8> {
    let mut f = vec![0u8];
    f.extend_from_slice(&(msg.len() as u32).to_be_bytes());
    f.extend_from_slice(msg);
    f
}

/// POSTs `body` as it is to `path` (gRPC headers, no codec), and returns the call's
/// status (from the headers or the trailers) and how many response bytes came first.
async fn raw_grpc(ch: &Channel, path: &str, body: Vec<u8>) -> (tonic::Status, usize) {
    use tonic::codegen::Body as _;
    use tower::ServiceExt;
    let req = tonic::codegen::http::Request::builder()
        .method("POST")
        .uri(path)
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .body(tonic::body::Body::new(RawBody(Some(body.into()))))
        .unwrap();
    let resp = ch.clone().oneshot(req).await.unwrap();
    if let Some(s) = tonic::Status::from_header_map(resp.headers()) {
        return (s, 0);
    }
    let mut body = resp.into_body();
    let mut data = 0;
    loop {
        let frame = std::future::poll_fn(|cx| std::pin::Pin::new(&mut body).poll_frame(cx)).await;
        match frame {
            Some(Ok(f)) => match f.into_data() {
                Ok(d) => data += d.len(),
                Err(f) => {
                    let t = f.into_trailers().unwrap();
                    return (tonic::Status::from_header_map(&t).unwrap(), data);
                }
            },
            Some(Err(e)) => panic!("{path}: the response failed: {e:?}"),
            None => panic!("{path}: the response ended without a status"),
        }
    }
}

/// Issue 19, item 8: a request that is not a valid message answered INTERNAL (prost's
/// decode error as tonic maps it; "Unexpected EOF decoding stream." for a frame cut
/// short; "Missing request message." for none). Each case below is malformed by the
/// protobuf encoding or gRPC's framing, over unary, server-streaming and
/// bidirectional RPCs; each must be INVALID_ARGUMENT naming the message type (the
/// codec) or the RPC (the framing), and the daemon goes on serving — nothing moved.
#[test]
fn malformed_requests_are_invalid_argument_and_the_daemon_serves_on() {
    with_daemon("", |ch| async move {
        move_to(&ch, 1.0).await;
        let before_in = table_still(&ch).await.encoder_in;
        const MOVE: &str = "/iar.v1.TableService/MoveAbsolute";
        const CONTOUR: &str = "/iar.v1.TableService/Contour";
        const SET: &str = "/iar.v1.PositionService/SetPosition";
        const STATUS: &str = "/iar.v1.SystemService/GetStatus";
        const ESTOP: &str = "/iar.v1.SystemService/EmergencyStop";
        const STREAM: &str = "/iar.v1.PositionService/StreamPosition";
        const PULL: &str = "/iar.v1.PositionService/SubscribePosition";
        const LEASE: &str = "/iar.v1.TableService/Lease";
        let mut long_varint = vec![0x38];
        long_varint.extend([0xFF; 10]);
        long_varint.push(0x01);
        // (what is wrong, RPC, message type, the message's bytes)
        let messages: Vec<(&str, &str, &str, Vec<u8>)> = vec![
            (
                "truncated varint",
                MOVE,
                "MoveAbsoluteRequest",
                vec![0x10, 0x80],
            ),
            (
                "varint for a double",
                MOVE,
                "MoveAbsoluteRequest",
                vec![0x08, 0x01],
            ),
            (
                "double cut short",
                MOVE,
                "MoveAbsoluteRequest",
                vec![0x09, 1, 2, 3],
            ),
            (
                "bool as bytes",
                MOVE,
                "MoveAbsoluteRequest",
                vec![0x12, 0x01, 0x01],
            ),
            (
                "length past the end",
                CONTOUR,
                "ContourRequest",
                vec![0x0A, 0x0A, b'D', b'0'],
            ),
            (
                "invalid UTF-8",
                CONTOUR,
                "ContourRequest",
                vec![0x0A, 0x02, 0xC3, 0x28],
            ),
            ("tag 0", CONTOUR, "ContourRequest", vec![0x00]),
            ("varint of 11 bytes", SET, "SetPositionRequest", long_varint),
            ("wire type 6", SET, "SetPositionRequest", vec![0x0E]),
            ("end group unopened", SET, "SetPositionRequest", vec![0x0C]),
            ("group never ended", SET, "SetPositionRequest", vec![0x7B]),
            (
                "unknown field past the end",
                STATUS,
                "GetStatusRequest",
                vec![0x4A, 0x7F],
            ),
            ("truncated tag", ESTOP, "EmergencyStopRequest", vec![0xFF]),
            (
                "truncated varint",
                STREAM,
                "StreamPositionRequest",
                vec![0x10, 0xFF],
            ),
            (
                "fixed32 for an enum",
                STREAM,
                "StreamPositionRequest",
                vec![0x1D, 0, 0, 0, 0],
            ),
            (
                "nested length past the end",
                PULL,
                "PositionDemand",
                vec![0x0A, 0x05, 0x10, 0x01],
            ),
            (
                "nested truncated varint",
                PULL,
                "PositionDemand",
                vec![0x0A, 0x02, 0x10, 0x80],
            ),
            (
                "double cut short",
                LEASE,
                "LeaseRequest",
                vec![0x09, 0x00, 0x00],
            ),
        ];
        for (what, path, ty, msg) in &messages {
            let (s, _) = raw_grpc(&ch, path, grpc_frame(msg)).await;
            assert_eq!(
                s.code(),
                tonic::Code::InvalidArgument,
                "{what} to {path}: {s:?}"
            );
            assert!(
                s.message()
                    .contains(&format!("could not be decoded as iar.v1.{ty}")),
                "{what} to {path}: {s:?}"
            );
        }
        // gRPC framing: a header announcing more than the body holds, a body ending
        // inside a header, a compression flag that is neither 0 nor 1, no message.
        let mut long_frame = grpc_frame(&[0x09, 0, 0, 0, 0, 0, 0, 0, 0]);
        long_frame[4] = 100;
        let mut long_stream = grpc_frame(&[0x10, 0x01]);
        long_stream[3] = 0x03;
        let frames: Vec<(&str, &str, Vec<u8>, &str)> = vec![
            (
                "length past the body",
                MOVE,
                long_frame,
                "announces 100 bytes",
            ),
            (
                "length past the body",
                STREAM,
                long_stream,
                "announces 770 bytes",
            ),
            (
                "header cut short",
                STATUS,
                vec![0, 0, 0],
                "inside a gRPC message header",
            ),
            (
                "compression flag 7",
                STATUS,
                vec![7, 0, 0, 0, 0],
                "compression flag 7",
            ),
            ("no message", ESTOP, vec![], "carries no message"),
        ];
        for (what, path, body, says) in frames {
            let (s, _) = raw_grpc(&ch, path, body).await;
            assert_eq!(
                s.code(),
                tonic::Code::InvalidArgument,
                "{what} to {path}: {s:?}"
            );
            assert!(
                s.message().contains(path) && s.message().contains(says),
                "{what} to {path}: {s:?}"
            );
        }
        // Mid-stream: a lease granted on a good first message, then a bad one; the
        // lease's stream ends INVALID_ARGUMENT after the grant (it ended OK before).
        let mut body = grpc_frame(&[0x09, 0, 0, 0, 0, 0, 0, 0xF0, 0x3F]); // ttl_s = 1.0
        body.extend(grpc_frame(&[0x10, 0x80]));
        let (s, granted) = raw_grpc(&ch, LEASE, body).await;
        assert_eq!(s.code(), tonic::Code::InvalidArgument, "{s:?}");
        assert!(s.message().contains("LeaseRequest") && granted > 0, "{s:?}");
        // Still serving: nothing moved, reads answer, and a move goes.
        assert!(system(&ch).await.faults.is_empty());
        let here = table_still(&ch).await.encoder_in;
        assert!(
            (here - before_in).abs() < 1e-3,
            "moved to {here} from {before_in}"
        );
        move_to(&ch, 2.0).await;
        assert!((table_still(&ch).await.encoder_in - 2.0).abs() < 1e-3);
    });
}

/// Issue 19, the stop path's guard: an Abort whose call is dropped mid-confirmation
/// (its client's deadline) left `active` counted for good — every later motion
/// refused as "a stop in progress" after 5 s. The dropped confirmation uncounts
/// itself and hands the stop to the stopper task, which confirms it; the next move
/// goes.
#[test]
fn an_abort_cancelled_mid_confirmation_leaves_motion_possible() {
    with_daemon("", |ch| async move {
        let before = system(&ch).await.stops_confirmed;
        let call = far_move(&ch).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let mut t = TableServiceClient::new(ch.clone());
        // Stopping from 10 in/s at MA7 takes 0.1035 s before the first still poll:
        // 30 ms in, the confirmation is mid-way when the call goes.
        let cut =
            tokio::time::timeout(Duration::from_millis(30), t.abort(pb::AbortRequest {})).await;
        assert!(cut.is_err(), "the Abort answered within 30 ms: {cut:?}");
        let e = call.await.unwrap().unwrap_err();
        assert_eq!(e.code(), tonic::Code::Aborted, "{e:?}");
        // The next move waits for the handed-over stop and goes.
        move_to(&ch, 2.0).await;
        assert!((table_still(&ch).await.encoder_in - 2.0).abs() < 1e-3);
        let st = system(&ch).await;
        assert!(st.stops_confirmed > before, "{st:?}");
        assert_eq!(st.stops_unconfirmed, 0, "{st:?}");
        assert!(st.last_stop_cause.contains("Abort requested"), "{st:?}");
    });
}

/// Issue 19: motion health (GetStatus, grpc.health.v1 for the motion services) said
/// nothing of a stop not yet confirmed nor of a lost homing, though each refuses a
/// move; it now says "refused: <cause>" for each, from the checks the move makes.
#[test]
fn motion_health_says_a_pending_stop_and_a_lost_homing_refuse_motion() {
    with_daemon("[lab]\nfault_injection = true\n", |ch| async move {
        let call = far_move(&ch).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let abort = {
            let mut t = TableServiceClient::new(ch.clone());
            tokio::spawn(async move { t.abort(pb::AbortRequest {}).await })
        };
        // 20 ms into a stop that takes at least 0.1035 s to confirm.
        tokio::time::sleep(Duration::from_millis(20)).await;
        let st = system(&ch).await;
        assert!(
            st.not_serving.is_empty()
                && st
                    .motion_not_serving
                    .contains("refused: a stop is not yet confirmed"),
            "{st:?}"
        );
        abort.await.unwrap().unwrap();
        let _ = call.await.unwrap();
        assert!(system(&ch).await.motion_not_serving.is_empty());
        // The reference lost: a controller reset at rest, its fault cleared.
        inject(&ch, "controller-reset", &[]).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        clear_faults(&ch).await.unwrap();
        let st = system(&ch).await;
        assert!(
            st.motion_not_serving
                .contains("refused: the table's encoder has no reference")
                && st.motion_not_serving.contains("lost its homing"),
            "{st:?}"
        );
        assert_eq!(health(&ch, "iar.v1.TableService").await, NOT_SERVING);
        // What it says is what a move meets.
        let mut t = TableServiceClient::new(ch.clone());
        let e = t
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: 2.0,
                no_wait: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");
        assert!(e.message().contains("no reference"), "{e:?}");
        t.home(pb::HomeRequest { no_wait: false }).await.unwrap();
        assert!(system(&ch).await.motion_not_serving.is_empty());
        assert_eq!(health(&ch, "iar.v1.TableService").await, SERVING);
    });
}

/// Issue 19, connections: at the cap the accept loop closed the connection silent
/// longest before any new client was waiting (right after admitting the one that
/// reached the cap). Now it evicts only for an accept it would otherwise refuse.
#[test]
fn at_the_connection_cap_nothing_is_evicted_until_a_new_client_comes() {
    with_daemon_at("[connections]\nmax = 2\n", |ch, url| async move {
        let connect = || async {
            Channel::from_shared(url.clone())
                .unwrap()
                .connect()
                .await
                .unwrap()
        };
        let base = system(&ch).await.connections_evicted;
        // Two connections, the cap; the first silent past EVICT_SILENT_S (1 s) when
        // the second arrives, and both for seconds after.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let second = connect().await;
        tokio::time::sleep(Duration::from_secs(3)).await;
        let st = system(&second).await;
        assert_eq!(st.connections_max, 2, "{st:?}");
        assert_eq!(st.connections_open, 2, "{st:?}");
        assert_eq!(
            st.connections_evicted, base,
            "evicted with nobody waiting: {st:?}"
        );
        // A third client is served, the connection silent longest (the first, 7 s)
        // displaced for it.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let third = connect().await;
        let st = system(&third).await;
        assert_eq!(st.connections_evicted, base + 1, "{st:?}");
        assert!(st.connections_open <= 2, "{st:?}");
    });
}

/// Issue 19, item 8: "four errors quote values of up to 366 characters". A value of
/// 1000 characters given to each RPC string argument, the lease header and the CLI
/// arguments that quote theirs (the table commands, `record --move`, a flag clap
/// refuses): each error names its field and quotes at most `QUOTE_MAX_CHARS` (64)
/// of the value, with its length.
#[test]
fn long_values_are_quoted_bounded_naming_their_field() {
    // 1000 characters no message would hold by itself for 65 in a row.
    let long: String = "0123456789".repeat(100);
    let run = "0123456789".repeat(7);
    let bounded = |what: &str, msg: &str, field: &str| {
        assert!(msg.contains(field), "{what}: no {field}: {msg}");
        assert!(
            !msg.contains(&run),
            "{what}: quotes more than 64 characters: {msg}"
        );
        assert!(msg.len() < 600, "{what}: {} bytes: {msg}", msg.len());
    };
    with_daemon("[lab]\nfault_injection = true\n", |ch| {
        let long = long.clone();
        async move {
            let mut t = TableServiceClient::new(ch.clone());
            let e = t
                .contour(pb::ContourRequest {
                    frames: long.clone(),
                    no_wait: false,
                })
                .await
                .unwrap_err();
            assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
            bounded("Contour", e.message(), "frames");
            let e = pb::lab_service_client::LabServiceClient::new(ch.clone())
                .inject_fault(pb::InjectFaultRequest {
                    kind: long.clone(),
                    duration_s: 1.0,
                    bytes: vec![],
                })
                .await
                .unwrap_err();
            assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
            bounded("InjectFault", e.message(), "kind");
            let e = CalibrationServiceClient::new(ch.clone())
                .set_integration_method(pb::SetIntegrationMethodRequest {
                    method: long.clone(),
                })
                .await
                .unwrap_err();
            assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
            bounded("SetIntegrationMethod", e.message(), "method");
            let mut req = tonic::Request::new(pb::MoveAbsoluteRequest {
                position_in: 2.0,
                no_wait: false,
            });
            req.metadata_mut()
                .insert("iar-lease", long.parse().unwrap());
            let e = t.move_absolute(req).await.unwrap_err();
            assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
            bounded("iar-lease", e.message(), "iar-lease");
        }
    });
    // The CLI's own checks (before any connection) and clap's.
    let cli = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_iarctl"))
            .args(args)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {out:?}");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("r.csv");
    let rec = rec.to_str().unwrap();
    for (args, field) in [
        (vec!["table", "--port", "sim", "contour", &long], "contour"),
        (vec!["table", "--port", "sim", "raw", &long], "raw"),
        (
            vec![
                "record",
                "--rate",
                "300",
                "--samples",
                "10",
                "--out",
                rec,
                "--move",
                &long,
            ],
            "--move",
        ),
        (
            vec!["record", "--rate", &long, "--samples", "10", "--out", rec],
            "--rate",
        ),
    ] {
        let msg = cli(&args);
        bounded(&format!("iarctl {}", args[..2].join(" ")), &msg, field);
        assert!(msg.contains("(1000 bytes)"), "{args:?}: {msg}");
    }
}

/// Issue 18, item 6: one table status source. The driver counts every status query
/// it writes (`GetStatus.table_status_queries`). At rest only the monitor reads it,
/// every other tick of `table.poll_hz` = 20 Hz: 10 a second. A waiting move and a
/// ZUPT waiting for rest during it share the monitor's reads, every 10 ms while
/// anyone waits: ≈100 a second plus the idle 10 and the move's own few (permission,
/// final report). Each waiter polling for itself, as before, made 100 (the move's
/// wait, every 10 ms) + 50 (the ZUPT's, every 20 ms) + 10 = 160 a second.
#[test]
fn one_status_source_serves_the_monitor_and_every_wait() {
    with_daemon("", |ch| async move {
        move_to(&ch, 0.5).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        let queries = |s: pb::SystemStatus| s.table_status_queries;
        let q0 = queries(system(&ch).await);
        tokio::time::sleep(Duration::from_secs(2)).await;
        let idle = queries(system(&ch).await) - q0;
        assert!((18..=22).contains(&idle), "{idle} queries in 2 s at rest");

        let q1 = queries(system(&ch).await);
        let t0 = Instant::now();
        let mover = {
            let ch = ch.clone();
            tokio::spawn(async move { move_to(&ch, 11.0).await })
        };
        tokio::time::sleep(Duration::from_millis(100)).await;
        let zupt = {
            let ch = ch.clone();
            tokio::spawn(async move {
                PositionServiceClient::new(ch)
                    .zupt(pb::ZuptRequest { samples: 200 })
                    .await
                    .unwrap()
            })
        };
        mover.await.unwrap();
        let moving_s = t0.elapsed().as_secs_f64();
        let during = queries(system(&ch).await) - q1;
        zupt.await.unwrap();
        let rate = during as f64 / moving_s;
        eprintln!("status queries: {idle} in 2 s idle; {during} in {moving_s:.3} s of waiting");
        assert!(moving_s > 1.0, "the move took {moving_s} s");
        assert!(
            rate > 50.0 && rate < 125.0,
            "{during} queries in {moving_s:.3} s of waiting: {rate:.0}/s"
        );
    });
}
