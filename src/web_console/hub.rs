//! One feed for every page: the samples reduced to bins (`display::Envelope`), a
//! history of the newest bins for a page that opens, and the latest status and table
//! as JSON; each page subscribes to what comes next.

use crate::daemon::Core;
use crate::display::{Bin, Envelope, Point};
use crate::feed::{Channel, Feed, FeedConfig};
use crate::grpc::connections::Connections;
use crate::grpc::pb;
use prost::Message as _;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, watch};

/// The shortest time between two position batches the hub reduces: what queued in
/// between is one batch (50 a second, whatever the sampling rate).
const BATCH_PERIOD: Duration = Duration::from_millis(20);
/// At most this many samples a batch (≥ 20 ms at the highest DAS rate).
const BATCH_SAMPLES: usize = 1000;

pub struct Hub {
    history: Mutex<VecDeque<Bin>>,
    capacity: usize,
    bins: broadcast::Sender<Arc<Vec<Bin>>>,
    status: watch::Sender<Option<Arc<serde_json::Value>>>,
    table: watch::Sender<Option<Arc<serde_json::Value>>>,
    experiments: broadcast::Sender<Arc<serde_json::Value>>,
    /// The rate the bins are cut at (the DAS rate when the hub last saw it).
    pub rate_hz: Mutex<f64>,
}

/// What a page gets when it subscribes: the history and everything after it, with
/// nothing lost or repeated between the two.
pub struct Subscription {
    pub history: Vec<Bin>,
    pub bins: broadcast::Receiver<Arc<Vec<Bin>>>,
    pub status: watch::Receiver<Option<Arc<serde_json::Value>>>,
    pub table: watch::Receiver<Option<Arc<serde_json::Value>>>,
    pub experiments: broadcast::Receiver<Arc<serde_json::Value>>,
}

impl Hub {
    /// Starts the hub's task (until shutdown).
    pub fn start(core: &Arc<Core>, conns: &Arc<Connections>) -> Arc<Hub> {
        let capacity = core.cfg.web.history_bins();
        let hub = Arc::new(Hub {
            history: Mutex::new(VecDeque::with_capacity(capacity)),
            capacity,
            // ~4 s of frames at 50 batches a second before a page that stalls lags.
            bins: broadcast::channel(256).0,
            status: watch::channel(None).0,
            table: watch::channel(None).0,
            experiments: broadcast::channel(1024).0,
            rate_hz: Mutex::new(core.das_info().rate_hz),
        });
        let (core, conns, h) = (core.clone(), conns.clone(), hub.clone());
        tokio::spawn(async move { h.run(core, conns).await });
        hub
    }

    pub fn subscribe(&self) -> Subscription {
        // Under the history's lock: the hub appends and sends under it too.
        let history = self.history.lock().unwrap_or_else(|e| e.into_inner());
        Subscription {
            history: history.iter().copied().collect(),
            bins: self.bins.subscribe(),
            status: self.status.subscribe(),
            table: self.table.subscribe(),
            experiments: self.experiments.subscribe(),
        }
    }

    fn publish(&self, closed: Vec<Bin>) {
        if closed.is_empty() {
            return;
        }
        let mut history = self.history.lock().unwrap_or_else(|e| e.into_inner());
        for b in &closed {
            if history.len() == self.capacity {
                history.pop_front();
            }
            history.push_back(*b);
        }
        let _ = self.bins.send(Arc::new(closed));
    }

    async fn run(self: Arc<Self>, core: Arc<Core>, conns: Arc<Connections>) {
        let mut feed = Feed::new(
            core.clone(),
            conns,
            FeedConfig {
                batch_samples: BATCH_SAMPLES,
                channels: vec![
                    Channel::Position,
                    Channel::Status,
                    Channel::Table,
                    Channel::Experiment,
                ],
                ..FeedConfig::default()
            },
        );
        let bin_s = core.cfg.web.bin_s;
        // A degraded or faulted sample marks its bin: it must not vanish among good
        // ones.
        let alert = [
            pb::MotionState::Degraded as i32,
            pb::MotionState::Fault as i32,
        ];
        let mut rate_hz = *self.rate_hz.lock().unwrap_or_else(|e| e.into_inner());
        let mut envelope = Envelope::new(bin_s, rate_hz, &alert);
        let mut next_batch = tokio::time::Instant::now();
        loop {
            let item = tokio::select! {
                _ = core.shutdown.cancelled() => return,
                i = feed.next() => match i {
                    Some(i) => i,
                    None => return,
                },
            };
            match item.channel {
                Channel::Position => {
                    let Ok(batch) = pb::PositionBatch::decode(item.payload.as_ref()) else {
                        continue;
                    };
                    let mut closed = Vec::new();
                    for s in &batch.samples {
                        closed.extend(envelope.push(Point {
                            sequence: s.sequence,
                            t_s: s.sample_time_s,
                            position_in: s.position_in,
                            encoder_in: s.encoder_in.filter(|e| e.is_finite()),
                            sigma_in: s.position_sigma_in,
                            state: s.state,
                        }));
                    }
                    self.publish(closed);
                    next_batch += BATCH_PERIOD;
                    let now = tokio::time::Instant::now();
                    if next_batch < now {
                        next_batch = now;
                    }
                    tokio::select! {
                        _ = tokio::time::sleep_until(next_batch) => {}
                        _ = core.shutdown.cancelled() => return,
                    }
                }
                Channel::Status => {
                    let Ok(s) = pb::SystemStatus::decode(item.payload.as_ref()) else {
                        continue;
                    };
                    // A new sampling rate (SetSamplingRate): bins are cut at it from
                    // the next sample on.
                    if s.rate_hz > 0.0 && s.rate_hz != rate_hz {
                        rate_hz = s.rate_hz;
                        *self.rate_hz.lock().unwrap_or_else(|e| e.into_inner()) = rate_hz;
                        let last = envelope.flush();
                        self.publish(last.into_iter().collect());
                        envelope = Envelope::new(bin_s, rate_hz, &alert);
                    }
                    if let Ok(v) = serde_json::to_value(&s) {
                        self.status.send_replace(Some(Arc::new(v)));
                    }
                }
                Channel::Table => {
                    if let Ok(t) = pb::TableStatus::decode(item.payload.as_ref())
                        && let Ok(v) = serde_json::to_value(&t)
                    {
                        self.table.send_replace(Some(Arc::new(v)));
                    }
                }
                Channel::Experiment => {
                    if let Ok(e) = pb::ExperimentEvent::decode(item.payload.as_ref())
                        && let Ok(v) = serde_json::to_value(&e)
                    {
                        let _ = self.experiments.send(Arc::new(v));
                    }
                }
                Channel::Das => {}
            }
        }
    }
}
