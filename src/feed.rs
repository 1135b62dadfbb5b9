//! The daemon's channels for the world outside gRPC — Zenoh (`zenoh_bus`), MCAP
//! (`mcap_log`), Foxglove (`foxglove_view`): what is published, under which schema, and
//! one [`Feed`] per sink that turns the core's streams into encoded messages.
//!
//! **Invariants:**
//! - The same truth as gRPC: the position batches are `PositionBatch`es built by the
//!   gRPC stream's conversion (`grpc::convert::sample`), DEGRADED samples stay
//!   DEGRADED, and samples a slow sink did not receive are counted in the next batch's
//!   `gap_count` (never dropped silently); the status is `GetStatus`'s message.
//! - Every sink owns its own `Feed` (its own receivers), so one slow sink costs only its
//!   own gaps; the sampling thread is untouched (a feed reads the broadcast the bridge
//!   publishes, as a gRPC subscriber does).
//! - A position batch and its raw DAS batch hold the same samples (one estimate each).
//! - A feed is started only once the service serves (after the start-up alignment), so
//!   nothing is published before it.

use crate::daemon::Core;
use crate::daemon::experiments::SetEvent;
use crate::engine::Estimate;
use crate::grpc::connections::Connections;
use crate::grpc::pb;
use prost::Message as _;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast::{self, error::RecvError};

/// One of the channels the daemon publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Channel {
    /// `PositionBatch`: the estimates, as the gRPC stream sends them.
    Position,
    /// `DasSampleBatch`: the raw samples those estimates were made from.
    Das,
    /// `TableStatus`, on every change the daemon's status reads see.
    Table,
    /// `SystemStatus` (GetStatus), on change and every heartbeat.
    Status,
    /// `ExperimentEvent`s of every set, as its caller gets them.
    Experiment,
}

impl Channel {
    pub const ALL: [Channel; 5] = [
        Channel::Position,
        Channel::Das,
        Channel::Table,
        Channel::Status,
        Channel::Experiment,
    ];

    /// The channel's name below a prefix (a Zenoh key, an MCAP or Foxglove topic).
    pub fn topic(self) -> &'static str {
        match self {
            Channel::Position => "position",
            Channel::Das => "das",
            Channel::Table => "table",
            Channel::Status => "status",
            Channel::Experiment => "experiment",
        }
    }

    /// The full name of the message in [`descriptor_set`].
    pub fn schema_name(self) -> &'static str {
        match self {
            Channel::Position => "iar.v1.PositionBatch",
            Channel::Das => "iar.v1.DasSampleBatch",
            Channel::Table => "iar.v1.TableStatus",
            Channel::Status => "iar.v1.SystemStatus",
            Channel::Experiment => "iar.v1.ExperimentEvent",
        }
    }
}

/// The schema encoding of every channel (MCAP's and Foxglove's name for it).
pub const SCHEMA_ENCODING: &str = "protobuf";
/// The message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "protobuf";

/// The serialized `FileDescriptorSet` of `iar.v1` (the one reflection serves): every
/// channel's schema data.
pub fn descriptor_set() -> &'static [u8] {
    pb::FILE_DESCRIPTOR_SET
}

/// One encoded message on a channel.
#[derive(Debug, Clone, PartialEq)]
pub struct Item {
    pub channel: Channel,
    /// When the daemon published it (wall clock). For the position and DAS channels:
    /// the last sample's `wall_time_unix_ns` (when it was processed).
    pub log_time_unix_ns: u64,
    /// Experiment events: the set's id (its key suffix).
    pub set_id: Option<i64>,
    /// Status items: health is SERVING (`not_serving` empty).
    pub serving: bool,
    pub payload: bytes::Bytes,
}

#[derive(Debug, Clone)]
pub struct FeedConfig {
    /// At most this many samples a batch: a batch holds what is queued when it is
    /// built (one sample when the sink keeps up), so batching costs no latency.
    pub batch_samples: usize,
    /// How often the status is read for changes.
    pub status_poll: Duration,
    /// A status is published at least this often even when nothing changed.
    pub status_heartbeat: Duration,
    /// Which channels this sink wants (the others are not read at all).
    pub channels: Vec<Channel>,
}

impl Default for FeedConfig {
    fn default() -> Self {
        Self {
            batch_samples: 50,
            status_poll: Duration::from_millis(100),
            status_heartbeat: Duration::from_secs(1),
            channels: Channel::ALL.to_vec(),
        }
    }
}

fn now_unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The status fields that change with every read (clocks, counts, latency
/// percentiles) cleared, so that what is left changes only when something happened.
fn status_key(s: &pb::SystemStatus) -> pb::SystemStatus {
    let mut k = s.clone();
    k.uptime_s = 0.0;
    k.samples = 0;
    k.period_error_p50_us = 0.0;
    k.period_error_p99_us = 0.0;
    k.period_error_p999_us = 0.0;
    k.period_error_max_us = 0.0;
    k.das_read_p99_us = 0.0;
    k.das_read_p999_us = 0.0;
    k.das_read_max_us = 0.0;
    k.publish_age_p50_us = 0.0;
    k.publish_age_p99_us = 0.0;
    k.publish_age_max_us = 0.0;
    k.das_clock_ppm = 0.0;
    k.zv_agree = 0;
    k.zv_false_rest = 0;
    k.zv_missed_rest = 0;
    k.table_status_queries = 0;
    k.table_link_resyncs = 0;
    k.connections_open = 0;
    k.connections_handshake_timeouts = 0;
    k.connections_evicted = 0;
    k.connections_refused = 0;
    k.connections_accept_errors = 0;
    k.subscribers = 0;
    k
}

/// One sink's view of the daemon: every wanted channel's messages, in the order they
/// happen, from [`Feed::next`].
pub struct Feed {
    core: Arc<Core>,
    conns: Arc<Connections>,
    cfg: FeedConfig,
    estimates: Option<broadcast::Receiver<Estimate>>,
    table: Option<crate::daemon::monitor::TableUpdates>,
    experiments: Option<broadcast::Receiver<SetEvent>>,
    status_tick: Option<tokio::time::Interval>,
    last_status: Option<(pb::SystemStatus, tokio::time::Instant)>,
    last_table: Option<pb::TableStatus>,
    /// Samples this feed's receiver lagged by, owed to the next batch.
    gap: u64,
    /// Built but not yet returned (a DAS batch after its position batch, an
    /// experiment's end after its summary).
    pending: std::collections::VecDeque<Item>,
    /// Samples lost to this feed's lag, in all.
    pub lagged_samples: u64,
}

impl Feed {
    /// A feed of `cfg.channels`, from now on.
    pub fn new(core: Arc<Core>, conns: Arc<Connections>, cfg: FeedConfig) -> Self {
        let wants = |c: Channel| cfg.channels.contains(&c);
        let estimates = (wants(Channel::Position) || wants(Channel::Das)).then(|| core.subscribe());
        let table = wants(Channel::Table).then(|| core.table_updates());
        let experiments = wants(Channel::Experiment).then(|| core.experiment_events());
        let status_tick = wants(Channel::Status).then(|| {
            let mut t = tokio::time::interval(cfg.status_poll.max(Duration::from_millis(1)));
            t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            t
        });
        Self {
            core,
            conns,
            cfg: FeedConfig {
                batch_samples: cfg.batch_samples.max(1),
                ..cfg
            },
            estimates,
            table,
            experiments,
            status_tick,
            last_status: None,
            last_table: None,
            gap: 0,
            pending: Default::default(),
            lagged_samples: 0,
        }
    }

    /// The next message; `None` once the daemon has shut down.
    pub async fn next(&mut self) -> Option<Item> {
        loop {
            if let Some(i) = self.pending.pop_front() {
                return Some(i);
            }
            tokio::select! {
                e = recv_opt(&mut self.estimates) => {
                    match e {
                        Ok(first) => self.batch(first),
                        Err(RecvError::Lagged(n)) => {
                            self.gap += n;
                            self.lagged_samples += n;
                        }
                        Err(RecvError::Closed) => return None,
                    }
                }
                t = table_opt(&mut self.table) => match t {
                    Some(Ok(r)) => {
                        let msg = crate::grpc::convert::table_status(r);
                        if self.last_table.as_ref() != Some(&msg) {
                            self.last_table = Some(msg.clone());
                            self.push(Channel::Table, None, true, msg.encode_to_vec());
                        }
                    }
                    // A failed read: the link's state shows in the status channel.
                    Some(Err(_)) => {}
                    None => return None,
                },
                ev = recv_opt(&mut self.experiments) => match ev {
                    Ok(ev) => self.experiment(ev),
                    // Events missed: the set's stored record has them.
                    Err(RecvError::Lagged(n)) => {
                        tracing::warn!("feed: {n} experiment events missed");
                    }
                    Err(RecvError::Closed) => return None,
                },
                _ = tick_opt(&mut self.status_tick) => self.status(),
                _ = self.core.shutdown.cancelled() => return None,
            }
        }
    }

    fn push(&mut self, channel: Channel, set_id: Option<i64>, serving: bool, bytes: Vec<u8>) {
        self.pending.push_back(Item {
            channel,
            log_time_unix_ns: now_unix_ns(),
            set_id,
            serving,
            payload: bytes.into(),
        });
    }

    /// A position batch (and its DAS batch) from `first` and what is queued behind it.
    fn batch(&mut self, first: Estimate) {
        let Some(rx) = self.estimates.as_mut() else {
            return;
        };
        let mut out = Vec::with_capacity(self.cfg.batch_samples);
        out.push(first);
        while out.len() < self.cfg.batch_samples {
            match rx.try_recv() {
                Ok(e) => out.push(e),
                Err(broadcast::error::TryRecvError::Lagged(n)) => {
                    // Lost before the ones still queued: owed to this batch if it is
                    // empty of them, else to the next.
                    self.gap += n;
                    self.lagged_samples += n;
                }
                Err(_) => break,
            }
        }
        let log_time_unix_ns = out
            .last()
            .map(|e| e.wall_time_unix_ns.max(0) as u64)
            .unwrap_or(0);
        let gap_count = std::mem::take(&mut self.gap);
        if self.cfg.channels.contains(&Channel::Position) {
            let b = pb::PositionBatch {
                samples: out.iter().map(crate::grpc::convert::sample).collect(),
                gap_count,
            };
            self.pending.push_back(Item {
                channel: Channel::Position,
                log_time_unix_ns,
                set_id: None,
                serving: true,
                payload: b.encode_to_vec().into(),
            });
        }
        if self.cfg.channels.contains(&Channel::Das) {
            let b = pb::DasSampleBatch {
                setup: Some(crate::grpc::convert::das_setup(&self.core.das_info())),
                samples: out.iter().map(crate::grpc::convert::das_sample).collect(),
                gap_count,
            };
            self.pending.push_back(Item {
                channel: Channel::Das,
                log_time_unix_ns,
                set_id: None,
                serving: true,
                payload: b.encode_to_vec().into(),
            });
        }
    }

    /// The status, published when it changed or the heartbeat is due.
    fn status(&mut self) {
        let s = crate::grpc::service::system_status(self.core.status(), &self.conns);
        let key = status_key(&s);
        let now = tokio::time::Instant::now();
        let due = match &self.last_status {
            None => true,
            Some((k, at)) => *k != key || now.duration_since(*at) >= self.cfg.status_heartbeat,
        };
        if due {
            self.last_status = Some((key, now));
            let serving = s.not_serving.is_empty();
            self.push(Channel::Status, None, serving, s.encode_to_vec());
        }
    }

    /// An experiment set's event as its caller got it; a set's end (completed,
    /// cancelled or failed) also as the set stored then (`ended`).
    fn experiment(&mut self, ev: SetEvent) {
        use pb::experiment_event::Event;
        let stored = |core: &Core, id: i64| {
            core.get_experiment(id)
                .ok()
                .map(|(s, _)| crate::grpc::experiment::set_to_pb(&s))
        };
        let (set_id, events) = match ev {
            SetEvent::Started { set_id } => {
                (set_id, vec![stored(&self.core, set_id).map(Event::Started)])
            }
            SetEvent::Run { set_id, run } => (
                set_id,
                vec![Some(Event::Run(crate::grpc::experiment::run_to_pb(&run)))],
            ),
            SetEvent::Done {
                set_id, summary, ..
            } => (
                set_id,
                vec![
                    Some(Event::Summary(crate::grpc::experiment::summary_to_pb(
                        &summary,
                    ))),
                    stored(&self.core, set_id).map(Event::Ended),
                ],
            ),
            SetEvent::Failed(e) => {
                tracing::warn!("feed: an experiment set failed to start or store: {e}");
                return;
            }
        };
        for event in events.into_iter().flatten() {
            let m = pb::ExperimentEvent {
                set_id,
                event: Some(event),
            };
            self.push(Channel::Experiment, Some(set_id), true, m.encode_to_vec());
        }
    }
}

async fn recv_opt<T: Clone>(rx: &mut Option<broadcast::Receiver<T>>) -> Result<T, RecvError> {
    match rx {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

async fn table_opt(
    t: &mut Option<crate::daemon::monitor::TableUpdates>,
) -> Option<Result<crate::daemon::TableReport, String>> {
    match t {
        Some(t) => t.next().await,
        None => std::future::pending().await,
    }
}

async fn tick_opt(t: &mut Option<tokio::time::Interval>) {
    match t {
        Some(t) => {
            t.tick().await;
        }
        None => std::future::pending().await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    /// Every channel's schema is a message of the descriptor set the channel names,
    /// so a reader decoding against the schema finds it.
    #[test]
    fn every_channel_names_a_message_of_the_descriptor_set() {
        let fds = prost_types::FileDescriptorSet::decode(descriptor_set()).unwrap();
        let names: Vec<String> = fds
            .file
            .iter()
            .flat_map(|f| {
                let pkg = f.package().to_string();
                f.message_type
                    .iter()
                    .map(move |m| format!("{pkg}.{}", m.name()))
            })
            .collect();
        for c in Channel::ALL {
            assert!(
                names.contains(&c.schema_name().to_string()),
                "{c:?}: {}",
                c.schema_name()
            );
        }
    }

    /// The status key ignores what moves every read and keeps what matters.
    #[test]
    fn the_status_key_changes_with_health_not_with_the_clock() {
        let a = pb::SystemStatus {
            uptime_s: 1.0,
            samples: 10,
            ..Default::default()
        };
        let b = pb::SystemStatus {
            uptime_s: 2.0,
            samples: 20,
            ..Default::default()
        };
        assert_eq!(status_key(&a), status_key(&b));
        let c = pb::SystemStatus {
            not_serving: "the table link is down".into(),
            ..a.clone()
        };
        assert_ne!(status_key(&a), status_key(&c));
    }
}
