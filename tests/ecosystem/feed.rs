//! The feed every sink reads (`iar::feed`), in virtual time: the daemon's core started
//! in-process on a paused clock, one `Feed` over it, every item decoded as the message
//! its channel's schema names.

use iar::daemon::config::{LabClock, RawConfig};
use iar::feed::{Channel, Feed, FeedConfig};
use iar::grpc::pb;
use prost::Message;
use std::time::Duration;

/// Runs `test` on the core of a virtual-time daemon, aligned as `service::run` aligns
/// it before it serves.
fn with_core<F, Fut>(test: F)
where
    F: FnOnce(std::sync::Arc<iar::daemon::Core>) -> Fut,
    Fut: std::future::Future<Output = ()>,
{
    let state = tempfile::tempdir().unwrap();
    let text = format!("listen = \"127.0.0.1:0\"\nstate_dir = {:?}\n", state.path());
    let mut raw = RawConfig::from_toml(&text).unwrap();
    raw.lab.clock = LabClock::Virtual;
    if !text.contains("[web]") {
        raw.web.listen = String::new();
    }
    let cfg = raw.validate().unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .unwrap();
    rt.block_on(async move {
        let core = iar::daemon::start(cfg).await.unwrap();
        core.align().await.unwrap();
        test(core.clone()).await;
        core.stop().await;
    });
}

fn conns() -> std::sync::Arc<iar::grpc::connections::Connections> {
    iar::grpc::connections::Connections::new(8, 5.0, None).0
}

/// Position and raw DAS batches come in pairs holding the same samples, in sequence
/// with no gap (virtual time loses none), and each raw sample is the estimate's own
/// input: consecutive samples one period (1 / the set-up's rate) apart on the sample
/// clock (das::Sample's definition), the acceleration the volts at one nominal gain.
#[test]
fn position_and_raw_batches_pair_up_in_sequence_with_no_gap() {
    with_core(|core| async move {
        let mut feed = Feed::new(
            core.clone(),
            conns(),
            FeedConfig {
                channels: vec![Channel::Position, Channel::Das],
                ..Default::default()
            },
        );
        let mut next_seq = None;
        let mut samples = 0usize;
        let mut g_per_v = None;
        let mut last_time_s: Option<f64> = None;
        while samples < 5_000 {
            let p = feed.next().await.unwrap();
            assert_eq!(p.channel, Channel::Position);
            let d = feed.next().await.unwrap();
            assert_eq!(
                d.channel,
                Channel::Das,
                "a position batch is followed by its raw batch"
            );
            let pos = pb::PositionBatch::decode(p.payload).unwrap();
            let das = pb::DasSampleBatch::decode(d.payload).unwrap();
            assert_eq!(pos.gap_count, 0);
            assert_eq!(das.gap_count, 0);
            assert_eq!(pos.samples.len(), das.samples.len());
            assert!(!pos.samples.is_empty() && pos.samples.len() <= 50);
            let setup = das
                .setup
                .clone()
                .expect("every raw batch carries its set-up");
            assert_eq!(setup.rate_hz, core.das_info().rate_hz);
            for (e, r) in pos.samples.iter().zip(&das.samples) {
                if let Some(n) = next_seq {
                    assert_eq!(e.sequence, n, "consecutive sequences");
                }
                next_seq = Some(e.sequence + 1);
                assert_eq!(r.index, e.sequence);
                if let Some(t) = last_time_s {
                    let dt = r.time_s - t;
                    assert!(
                        (dt * setup.rate_hz - 1.0).abs() < 1e-6,
                        "period {dt} s at {}",
                        setup.rate_hz
                    );
                }
                last_time_s = Some(r.time_s);
                if r.volts.abs() > 1e-3 {
                    let k = r.accel_g / r.volts;
                    let k0 = *g_per_v.get_or_insert(k);
                    assert!(
                        (k - k0).abs() < 1e-9 * k0.abs(),
                        "one nominal gain: {k} vs {k0}"
                    );
                }
            }
            samples += pos.samples.len();
        }
    });
}

/// A feed that is not read falls behind the broadcast; what it lost is owed to its next
/// batch's `gap_count`, so received + gaps accounts for every sequence (the gRPC
/// stream's rule).
#[test]
fn a_sink_that_falls_behind_counts_what_it_lost() {
    with_core(|core| async move {
        let mut feed = Feed::new(
            core.clone(),
            conns(),
            FeedConfig {
                channels: vec![Channel::Position],
                ..Default::default()
            },
        );
        let first = pb::PositionBatch::decode(feed.next().await.unwrap().payload).unwrap();
        let start = first.samples[0].sequence;
        let mut seen = first.samples.len() as u64;
        let mut gaps = first.gap_count;
        // Longer than the broadcast holds: stream.buffer_samples (8192 by default) at the
        // DAS's rate.
        let holds_s = 8192.0 / core.das_info().rate_hz;
        tokio::time::sleep(Duration::from_secs_f64(holds_s * 1.5)).await;
        let mut last = first.samples.last().unwrap().sequence;
        for _ in 0..20 {
            let b = pb::PositionBatch::decode(feed.next().await.unwrap().payload).unwrap();
            seen += b.samples.len() as u64;
            gaps += b.gap_count;
            last = b.samples.last().unwrap().sequence;
        }
        assert!(gaps > 0, "20 s unread must overflow the broadcast");
        assert_eq!(
            seen + gaps,
            last - start + 1,
            "every sequence received or counted"
        );
        assert_eq!(feed.lagged_samples, gaps);
    });
}

/// The status channel publishes at once, then on the heartbeat when nothing changes;
/// a move shows on the table channel as the status reads see it: moving, then at the
/// target, still.
#[test]
fn status_on_heartbeat_and_the_table_on_change() {
    with_core(|core| async move {
        let mut feed = Feed::new(
            core.clone(),
            conns(),
            FeedConfig {
                channels: vec![Channel::Status, Channel::Table],
                status_heartbeat: Duration::from_secs(1),
                ..Default::default()
            },
        );
        let t0 = tokio::time::Instant::now();
        let mut status_at = Vec::new();
        while status_at.len() < 3 {
            let i = feed.next().await.unwrap();
            if i.channel == Channel::Status {
                let s = pb::SystemStatus::decode(i.payload).unwrap();
                assert!(s.not_serving.is_empty(), "{}", s.not_serving);
                assert!(i.serving);
                status_at.push(t0.elapsed().as_secs_f64());
            }
        }
        assert!(
            status_at[0] < 0.2,
            "the first status at once: {status_at:?}"
        );
        for w in status_at.windows(2) {
            let dt = w[1] - w[0];
            // The heartbeat, on the 100 ms poll's grid.
            assert!(
                (1.0..=1.15).contains(&dt),
                "heartbeat {dt} s: {status_at:?}"
            );
        }
        let target_in = 2.0;
        let c = core.clone();
        let mover = tokio::spawn(async move { c.move_absolute(target_in, true, None).await });
        let (mut moving, mut arrived) = (false, false);
        let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
        while !arrived {
            assert!(tokio::time::Instant::now() < deadline, "no arrival seen");
            let i = feed.next().await.unwrap();
            if i.channel == Channel::Table {
                let t = pb::TableStatus::decode(i.payload).unwrap();
                moving |= t.moving;
                // One encoder count is 1/64000 in.
                arrived = moving && !t.moving && (t.encoder_in - target_in).abs() <= 1.0 / 64000.0;
            }
        }
        mover.await.unwrap().unwrap();
    });
}
