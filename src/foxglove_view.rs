//! The daemon's channels (`feed`) on Foxglove's WebSocket server: issue 21, item 3.
//!
//! `[foxglove] listen` starts the SDK's server (`foxglove::WebSocketServer`, protocol
//! `foxglove.websocket.v1`) on its own `foxglove::Context`, with one channel per
//! `feed::Channel` (`/iar/position`, `/iar/das`, `/iar/table`, `/iar/status`,
//! `/iar/experiment`: the feed's schema names, encoding `protobuf`, schema data the
//! iar.v1 `FileDescriptorSet`) and `/iar/plot`: one `PositionPlot` per n-th sample
//! (position, encoder, error, ±2σ), for the Plot panel, which cannot do arithmetic.
//!
//! **Invariants:**
//! - Read-only: the server advertises no capability (no client publish, services,
//!   parameters, assets), so nothing a client sends reaches the daemon; a
//!   non-loopback `listen` needs `[foxglove] insecure` (no TLS here).
//! - The same truth as gRPC: every message is the feed's payload, unchanged; a
//!   `PositionPlot` is one `PositionSample`'s fields, `error_in = position_in −
//!   encoder_in`, absent (never 0 or NaN) when the encoder is not known.
//! - The feed exists only while some client is subscribed to some channel: with no
//!   subscriber the daemon encodes nothing for Foxglove. A client subscribing to
//!   `/iar/table` or `/iar/status` is sent the latest one at once (they are published
//!   on change).
//! - Batches are built at most every [`PUBLISH_PERIOD`] (50 a second): what queued in
//!   between is one batch, so a 5 kHz stream is ~50 messages/s a channel, not 5000,
//!   and the SDK's per-client backlog (1024 messages) holds ~7 s of every channel
//!   (~150 messages/s). A client further behind loses the oldest messages in the SDK:
//!   those are not counted in `gap_count` (the feed's gaps are).
//! - `/iar/plot` keeps the samples whose sequence is a multiple of n = ⌈rate_hz /
//!   plot_hz⌉ (the same ones whatever the batching).

use crate::daemon::Core;
use crate::daemon::config::ConfigError;
use crate::feed::{self, Channel, Feed, FeedConfig, Item};
use crate::grpc::connections::Connections;
use crate::grpc::pb;
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use prost::Message as _;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Every topic's prefix.
pub const TOPIC_PREFIX: &str = "/iar/";
/// The plot channel's topic and schema (Foxglove's server only).
pub const PLOT_TOPIC: &str = "/iar/plot";
pub const PLOT_SCHEMA: &str = "iar.v1.PositionPlot";
/// The shortest time between two position batches sent.
pub const PUBLISH_PERIOD: Duration = Duration::from_millis(20);
/// At most this many samples a batch (≥ a 20 ms period at the highest DAS rate).
const BATCH_SAMPLES: usize = 1000;

/// The channel's Foxglove topic: `/iar/position`, …
pub fn topic(c: Channel) -> String {
    format!("{TOPIC_PREFIX}{}", c.topic())
}

/// The plot message of one sample.
pub fn plot_of(s: &pb::PositionSample) -> pb::PositionPlot {
    let encoder_in = s.encoder_in.filter(|e| e.is_finite());
    let error_in = encoder_in
        .map(|e| s.position_in - e)
        .filter(|e| e.is_finite());
    let sigma_in = s.position_sigma_in;
    pb::PositionPlot {
        sequence: s.sequence,
        sample_time_s: s.sample_time_s,
        position_in: s.position_in,
        encoder_in,
        error_in,
        sigma_in,
        plus_2sigma_in: 2.0 * sigma_in,
        minus_2sigma_in: -2.0 * sigma_in,
        state: s.state,
    }
}

/// Every n-th sample for a plot at `plot_hz` of a stream at `rate_hz`: n =
/// ⌈rate_hz / plot_hz⌉, at least 1.
pub fn plot_every(rate_hz: f64, plot_hz: f64) -> u64 {
    let n = (rate_hz / plot_hz).ceil();
    if n.is_finite() && n >= 1.0 {
        n as u64
    } else {
        1
    }
}

/// What the subscription callbacks share with the publishing task.
struct Shared {
    channels: Vec<(Channel, Arc<RawChannel>)>,
    plot: Arc<RawChannel>,
    /// The latest table and status sent (payload, log time), for a new subscriber.
    latched: Mutex<HashMap<Channel, (bytes::Bytes, u64)>>,
    /// A client subscribed: the publishing task wakes from idle.
    subscribed: tokio::sync::Notify,
}

impl Shared {
    fn any_subscriber(&self) -> bool {
        self.plot.has_sinks() || self.channels.iter().any(|(_, c)| c.has_sinks())
    }
}

struct Listener(Arc<Shared>);

impl ServerListener for Listener {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        self.0.subscribed.notify_one();
        let Some((c, raw)) = self.0.channels.iter().find(|(_, r)| r.id() == channel.id()) else {
            return;
        };
        let latest = self
            .0
            .latched
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(c)
            .cloned();
        if let (Some((payload, log_time)), Some(sink)) = (latest, client.sink_id()) {
            raw.log_with_meta_to_sink(
                &payload,
                PartialMetadata {
                    log_time: Some(log_time),
                },
                Some(sink),
            );
        }
    }
}

fn schema(name: &str) -> Schema {
    Schema::new(name, feed::SCHEMA_ENCODING, feed::descriptor_set())
}

/// Starts the server when `[foxglove] listen` is set (else does nothing), records its
/// URL in `core.foxglove_url`, and publishes until the daemon shuts down. A port that
/// cannot be bound is a `ConfigError` naming `foxglove.listen`.
pub async fn start(core: &Arc<Core>, conns: &Arc<Connections>) -> anyhow::Result<()> {
    let Some(addr) = core.cfg.foxglove.listen else {
        return Ok(());
    };
    let ctx = Context::new();
    let mut channels = Vec::new();
    for c in Channel::ALL {
        let raw = ctx
            .channel_builder(topic(c))
            .message_encoding(feed::MESSAGE_ENCODING)
            .schema(schema(c.schema_name()))
            .build_raw()?;
        channels.push((c, raw));
    }
    let plot = ctx
        .channel_builder(PLOT_TOPIC)
        .message_encoding(feed::MESSAGE_ENCODING)
        .schema(schema(PLOT_SCHEMA))
        .build_raw()?;
    let shared = Arc::new(Shared {
        channels,
        plot,
        latched: Default::default(),
        subscribed: Default::default(),
    });
    let host = match addr {
        SocketAddr::V4(a) => a.ip().to_string(),
        SocketAddr::V6(a) => format!("[{}]", a.ip()),
    };
    let server = WebSocketServer::new()
        .name("iard")
        .bind(host, addr.port())
        .context(&ctx)
        .tokio_runtime(&tokio::runtime::Handle::current())
        .capabilities([])
        .listener(Arc::new(Listener(shared.clone())))
        .start()
        .await
        .map_err(|e| match e {
            foxglove::FoxgloveError::Bind(e) => anyhow::Error::from(ConfigError {
                key: "foxglove.listen".into(),
                message: format!("{addr}: {e}"),
            }),
            e => anyhow::anyhow!("starting Foxglove's server on {addr}: {e}"),
        })?;
    let url = format!("ws://{}", SocketAddr::new(addr.ip(), server.port()));
    tracing::info!(%url, "Foxglove's WebSocket server listening");
    let _ = core.foxglove_url.set(url);
    let (core, conns) = (core.clone(), conns.clone());
    tokio::spawn(async move {
        publish(&core, &conns, &shared).await;
        // Closes every client's connection; what has not closed in 300 ms is aborted.
        let stopped = server.stop();
        let _ = tokio::time::timeout(Duration::from_millis(300), stopped.wait()).await;
        drop(ctx);
    });
    Ok(())
}

/// Publishes while anyone is subscribed, idles while nobody is; returns at shutdown.
async fn publish(core: &Arc<Core>, conns: &Arc<Connections>, shared: &Shared) {
    loop {
        shared
            .latched
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clear();
        while !shared.any_subscriber() {
            tokio::select! {
                _ = shared.subscribed.notified() => {}
                _ = core.shutdown.cancelled() => return,
            }
        }
        let mut feed = Feed::new(
            core.clone(),
            conns.clone(),
            FeedConfig {
                batch_samples: BATCH_SAMPLES,
                ..FeedConfig::default()
            },
        );
        let mut next_batch = tokio::time::Instant::now();
        loop {
            let Some(item) = feed.next().await else {
                return;
            };
            if item.channel == Channel::Position {
                send_plot(core, shared, &item);
                next_batch += PUBLISH_PERIOD;
                let now = tokio::time::Instant::now();
                if next_batch < now {
                    next_batch = now;
                }
            }
            send(shared, &item);
            if !shared.any_subscriber() {
                break;
            }
            // A DAS batch follows its position batch (built at once): the wait is
            // after it, so that what queues meanwhile is the next batch.
            if item.channel == Channel::Das {
                tokio::select! {
                    _ = tokio::time::sleep_until(next_batch) => {}
                    _ = core.shutdown.cancelled() => return,
                }
            }
        }
    }
}

fn send(shared: &Shared, item: &Item) {
    let Some((_, raw)) = shared.channels.iter().find(|(c, _)| *c == item.channel) else {
        return;
    };
    if matches!(item.channel, Channel::Table | Channel::Status) {
        shared
            .latched
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(item.channel, (item.payload.clone(), item.log_time_unix_ns));
    }
    if raw.has_sinks() {
        raw.log_with_meta(
            &item.payload,
            PartialMetadata {
                log_time: Some(item.log_time_unix_ns),
            },
        );
    }
}

fn send_plot(core: &Core, shared: &Shared, item: &Item) {
    if !shared.plot.has_sinks() {
        return;
    }
    let Ok(batch) = pb::PositionBatch::decode(item.payload.as_ref()) else {
        return;
    };
    let every = plot_every(core.das_info().rate_hz, core.cfg.foxglove.plot_hz);
    for s in batch.samples.iter().filter(|s| s.sequence % every == 0) {
        shared.plot.log_with_meta(
            &plot_of(s).encode_to_vec(),
            PartialMetadata {
                log_time: Some(s.wall_time_unix_ns.max(0) as u64),
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(position_in: f64, encoder_in: Option<f64>, sigma_in: f64) -> pb::PositionSample {
        pb::PositionSample {
            sequence: 7,
            sample_time_s: 0.5,
            position_in,
            encoder_in,
            position_sigma_in: sigma_in,
            state: pb::MotionState::Moving as i32,
            ..Default::default()
        }
    }

    /// error = position − encoder, the band ±2σ, the rest copied.
    #[test]
    fn the_plot_error_is_position_minus_encoder() {
        let p = plot_of(&sample(10.25, Some(10.0), 0.125));
        assert_eq!(p.error_in, Some(0.25));
        assert_eq!(p.encoder_in, Some(10.0));
        assert_eq!((p.plus_2sigma_in, p.minus_2sigma_in), (0.25, -0.25));
        assert_eq!((p.sequence, p.sample_time_s), (7, 0.5));
        assert_eq!(p.state, pb::MotionState::Moving as i32);
    }

    /// No encoder (or a non-finite one): no error field at all, so that it neither
    /// decodes as 0 nor plots as NaN.
    #[test]
    fn an_unknown_encoder_leaves_the_error_absent() {
        for e in [None, Some(f64::NAN), Some(f64::INFINITY)] {
            let p = plot_of(&sample(1.0, e, 0.1));
            assert_eq!((p.encoder_in, p.error_in), (None, None), "{e:?}");
            let wire = pb::PositionPlot::decode(p.encode_to_vec().as_slice()).unwrap();
            assert_eq!(wire.error_in, None);
        }
    }

    /// The shipped layout (deploy/foxglove-layout.json, Foxglove's layout format:
    /// `configById` and a mosaic `layout` tree of panel ids): every panel in the tree
    /// is configured, every plotted path is a `double` field of the plot message as the
    /// descriptor set defines it, and the raw-message panel reads a published topic.
    #[test]
    fn the_shipped_layout_plots_fields_the_plot_message_has() {
        let layout: serde_json::Value =
            serde_json::from_str(include_str!("../deploy/foxglove-layout.json")).unwrap();
        fn ids(v: &serde_json::Value, out: &mut Vec<String>) {
            match v {
                serde_json::Value::String(s) => out.push(s.clone()),
                serde_json::Value::Object(o) => {
                    ids(&o["first"], out);
                    ids(&o["second"], out);
                }
                other => panic!("not a mosaic node: {other}"),
            }
        }
        let mut panels = Vec::new();
        ids(&layout["layout"], &mut panels);
        let config = layout["configById"].as_object().unwrap();
        assert_eq!(panels.len(), config.len());
        let fds = prost_types::FileDescriptorSet::decode(feed::descriptor_set()).unwrap();
        let plot = fds
            .file
            .iter()
            .filter(|f| f.package() == "iar.v1")
            .flat_map(|f| f.message_type.iter())
            .find(|m| format!("iar.v1.{}", m.name()) == PLOT_SCHEMA)
            .expect("PositionPlot in the descriptor set");
        let topics: Vec<String> = Channel::ALL.iter().map(|&c| topic(c)).collect();
        let mut plotted = Vec::new();
        for id in &panels {
            let c = &config[id.as_str()];
            if id.starts_with("Plot!") {
                for p in c["paths"].as_array().unwrap() {
                    let path = p["value"].as_str().unwrap();
                    let field = path
                        .strip_prefix(&format!("{PLOT_TOPIC}."))
                        .unwrap_or_else(|| panic!("{path} is not on {PLOT_TOPIC}"));
                    let f = plot
                        .field
                        .iter()
                        .find(|f| f.name() == field)
                        .unwrap_or_else(|| panic!("{field} is not a PositionPlot field"));
                    assert_eq!(
                        f.r#type(),
                        prost_types::field_descriptor_proto::Type::Double
                    );
                    plotted.push(field.to_string());
                }
            } else if id.starts_with("RawMessages!") {
                assert!(topics.contains(&c["topicPath"].as_str().unwrap().to_string()));
            } else {
                panic!("unexpected panel {id}");
            }
        }
        for want in [
            "position_in",
            "encoder_in",
            "error_in",
            "plus_2sigma_in",
            "minus_2sigma_in",
        ] {
            assert!(plotted.contains(&want.to_string()), "{want} not plotted");
        }
    }

    /// n = ⌈rate / plot⌉: 5000 Hz at 50 Hz is every 100th; 300 Hz at 50 Hz every 6th;
    /// a plot faster than the stream is every sample.
    #[test]
    fn the_plot_decimation_is_the_rate_ratio_rounded_up() {
        assert_eq!(plot_every(5000.0, 50.0), 100);
        assert_eq!(plot_every(300.0, 50.0), 6);
        assert_eq!(plot_every(310.0, 50.0), 7);
        assert_eq!(plot_every(20.0, 50.0), 1);
        assert_eq!(plot_every(0.0, 50.0), 1);
    }
}
