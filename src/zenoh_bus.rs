//! The daemon's channels (`feed`) on Zenoh: issue 21, item 1.
//!
//! Under `[zenoh] key_prefix` (default `iar/<hostname>`), every payload a protobuf
//! message of `iar.v1` with Zenoh's encoding `application/protobuf` and the message's
//! full name as the encoding's schema:
//! - `<prefix>/position`: `PositionBatch`es, as the gRPC stream sends them (at most
//!   `batch_samples` samples each; one when the bus keeps up), `gap_count` counting the
//!   samples this bus's feed lagged by;
//! - `<prefix>/das` (with `das = true`): the same samples raw, `DasSampleBatch`;
//! - `<prefix>/table` (`TableStatus`) on change, `<prefix>/status` (`SystemStatus`) on
//!   change and every heartbeat, `<prefix>/experiment/<set id>` (`ExperimentEvent`s);
//! - queryables `<prefix>/position/latest` (`PositionSample`: GetPosition's answer, or
//!   an error reply with its reason, `text/plain`, where GetPosition is UNAVAILABLE)
//!   and `<prefix>/status` (GetStatus's `SystemStatus`, now);
//! - the liveliness token `<prefix>`, declared while the published status says
//!   SERVING, undeclared when it says not (and when the daemon stops).
//!
//! **Invariants:**
//! - The same truth as gRPC: the messages are the feed's (`feed`), built by gRPC's own
//!   conversions; nothing is published before the start-up alignment (the bus starts in
//!   `service::start_sinks`, after it).
//! - The sampling thread is untouched: this bus reads its own feed on the runtime, and
//!   a slow Zenoh link costs only this bus's gaps (counted in `gap_count`), never the
//!   gRPC subscribers' samples.
//! - Position and DAS batches are sent with congestion control *drop* (a slow
//!   subscriber loses its own samples, seen as sequence jumps, and does not hold up
//!   the others); table, status and experiment messages are *blocking* (rare, and each
//!   one matters).

use crate::daemon::Core;
use crate::daemon::config::{ConfigError, ZenohMode, ZenohSection};
use crate::feed::{Channel, Feed, FeedConfig, Item};
use crate::grpc::connections::Connections;
use prost::Message as _;
use std::sync::Arc;
use zenoh::Wait as _;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

/// The encoding of a message of `schema` (a full protobuf message name).
pub fn encoding(schema: &str) -> Encoding {
    Encoding::APPLICATION_PROTOBUF.with_schema(schema.to_string())
}

/// The schema name of the reply to `<prefix>/position/latest`.
pub const LATEST_SCHEMA: &str = "iar.v1.PositionSample";
/// The key suffix of the newest-sample queryable.
pub const LATEST_SUFFIX: &str = "position/latest";

/// The Zenoh session configuration `[zenoh]` describes.
pub fn session_config(z: &ZenohSection) -> anyhow::Result<zenoh::Config> {
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("zenoh: {key} = {value}: {e}"))
    };
    set(&mut c, "mode", format!("{:?}", z.mode.as_str()))?;
    set(&mut c, "connect/endpoints", json(&z.connect))?;
    // Exactly what is configured listens (Zenoh's own default for a peer is every
    // interface, on a random port).
    if z.mode == ZenohMode::Peer {
        set(&mut c, "listen/endpoints", json(&z.listen))?;
    }
    // A router that is down is retried in the background: the position service does
    // not depend on it.
    set(&mut c, "connect/exit_on_failure", "false".into())?;
    set(
        &mut c,
        "scouting/multicast/enabled",
        z.multicast_scouting.to_string(),
    )?;
    Ok(c)
}

/// Opens the session and starts publishing (a task on the current runtime, until the
/// daemon shuts down). A session that does not open (a listen endpoint taken or not
/// this machine's) is the error, naming the keys.
pub fn start(core: &Arc<Core>, conns: &Arc<Connections>, z: &ZenohSection) -> anyhow::Result<()> {
    let cfg = session_config(z)?;
    let named = || {
        format!(
            "zenoh.mode = {:?}, zenoh.listen = {:?}, zenoh.connect = {:?}",
            z.mode.as_str(),
            z.listen,
            z.connect
        )
    };
    // `wait` (not `.await`): start_sinks is synchronous; the daemon's runtime is
    // multi-threaded, where Zenoh's blocking resolve is allowed.
    // The operator's to fix (a port taken, an address not this host's): a
    // configuration error naming the keys, exit 2 from iard.
    let session = zenoh::open(cfg).wait().map_err(|e| ConfigError {
        key: if z.listen.is_empty() {
            "zenoh.connect"
        } else {
            "zenoh.listen"
        }
        .into(),
        message: format!("the Zenoh session did not open ({}): {e}", named()),
    })?;
    let bus = Bus::declare(session, z, core, conns)
        .map_err(|e| anyhow::anyhow!("zenoh: declaring the keys under {:?}: {e}", z.key_prefix))?;
    tracing::info!(prefix = %z.key_prefix, mode = z.mode.as_str(), listen = ?z.listen, connect = ?z.connect, "publishing on zenoh");
    tokio::spawn(bus.run());
    Ok(())
}

struct Bus {
    session: zenoh::Session,
    prefix: String,
    feed: Feed,
    core: Arc<Core>,
    conns: Arc<Connections>,
    position: zenoh::pubsub::Publisher<'static>,
    das: Option<zenoh::pubsub::Publisher<'static>>,
    table: zenoh::pubsub::Publisher<'static>,
    status: zenoh::pubsub::Publisher<'static>,
    latest_q: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    status_q: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    token: Option<zenoh::liveliness::LivelinessToken>,
}

impl Bus {
    fn declare(
        session: zenoh::Session,
        z: &ZenohSection,
        core: &Arc<Core>,
        conns: &Arc<Connections>,
    ) -> zenoh::Result<Self> {
        let p = &z.key_prefix;
        let publisher = |c: Channel, cc: CongestionControl| {
            session
                .declare_publisher(format!("{p}/{}", c.topic()))
                .encoding(encoding(c.schema_name()))
                .congestion_control(cc)
                .wait()
        };
        let mut channels = vec![
            Channel::Position,
            Channel::Table,
            Channel::Status,
            Channel::Experiment,
        ];
        if z.das {
            channels.push(Channel::Das);
        }
        let feed = Feed::new(
            core.clone(),
            conns.clone(),
            FeedConfig {
                batch_samples: z.batch_samples,
                channels,
                ..FeedConfig::default()
            },
        );
        Ok(Self {
            position: publisher(Channel::Position, CongestionControl::Drop)?,
            das: if z.das {
                Some(publisher(Channel::Das, CongestionControl::Drop)?)
            } else {
                None
            },
            table: publisher(Channel::Table, CongestionControl::Block)?,
            status: publisher(Channel::Status, CongestionControl::Block)?,
            latest_q: session
                .declare_queryable(format!("{p}/{LATEST_SUFFIX}"))
                .wait()?,
            status_q: session
                .declare_queryable(format!("{p}/{}", Channel::Status.topic()))
                .wait()?,
            token: None,
            prefix: p.clone(),
            feed,
            core: core.clone(),
            conns: conns.clone(),
            session,
        })
    }

    async fn run(mut self) {
        loop {
            tokio::select! {
                item = self.feed.next() => match item {
                    Some(item) => self.publish(item).await,
                    None => break,
                },
                Ok(q) = self.latest_q.recv_async() => self.answer_latest(q).await,
                Ok(q) = self.status_q.recv_async() => self.answer_status(q).await,
            }
        }
        // The daemon stops: gone from the bus (the token first, so that a liveliness
        // subscriber sees it leave even if the close is slow).
        if let Some(t) = self.token.take() {
            let _ = t.undeclare().await;
        }
        let _ = self.session.close().await;
        tracing::info!("zenoh: session closed");
    }

    async fn publish(&mut self, item: Item) {
        let r = match item.channel {
            Channel::Position => self.position.put(item.payload).await,
            Channel::Das => match &self.das {
                Some(p) => p.put(item.payload).await,
                None => Ok(()),
            },
            Channel::Table => self.table.put(item.payload).await,
            Channel::Status => {
                let r = self.status.put(item.payload).await;
                self.liveliness(item.serving).await;
                r
            }
            Channel::Experiment => {
                let key = format!(
                    "{}/{}/{}",
                    self.prefix,
                    Channel::Experiment.topic(),
                    item.set_id.unwrap_or_default()
                );
                self.session
                    .put(key, item.payload)
                    .encoding(encoding(Channel::Experiment.schema_name()))
                    .congestion_control(CongestionControl::Block)
                    .await
            }
        };
        if let Err(e) = r {
            tracing::warn!("zenoh: a {:?} message was not sent: {e}", item.channel);
        }
    }

    /// The token held exactly while the status says SERVING.
    async fn liveliness(&mut self, serving: bool) {
        match (serving, self.token.is_some()) {
            (true, false) => {
                match self
                    .session
                    .liveliness()
                    .declare_token(self.prefix.clone())
                    .await
                {
                    Ok(t) => self.token = Some(t),
                    Err(e) => tracing::warn!("zenoh: the liveliness token was refused: {e}"),
                }
            }
            (false, true) => {
                if let Some(t) = self.token.take() {
                    if let Err(e) = t.undeclare().await {
                        tracing::warn!("zenoh: the liveliness token was not undeclared: {e}");
                    }
                }
            }
            _ => {}
        }
    }

    async fn answer_latest(&self, q: zenoh::query::Query) {
        let key = format!("{}/{LATEST_SUFFIX}", self.prefix);
        let r = match self.core.current_position() {
            Ok(e) => {
                let m = crate::grpc::convert::sample(&e);
                q.reply(key.clone(), m.encode_to_vec())
                    .encoding(encoding(LATEST_SCHEMA))
                    .await
            }
            Err(e) => {
                q.reply_err(e.to_string())
                    .encoding(Encoding::TEXT_PLAIN)
                    .await
            }
        };
        if let Err(e) = r {
            tracing::debug!("zenoh: a {key} reply was not sent: {e}");
        }
    }

    async fn answer_status(&self, q: zenoh::query::Query) {
        let key = format!("{}/{}", self.prefix, Channel::Status.topic());
        let s = crate::grpc::service::system_status(self.core.status(), &self.conns);
        if let Err(e) = q
            .reply(key.clone(), s.encode_to_vec())
            .encoding(encoding(Channel::Status.schema_name()))
            .await
        {
            tracing::debug!("zenoh: a {key} reply was not sent: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_encoding_is_protobuf_with_the_schema_name() {
        let e = encoding("iar.v1.PositionBatch");
        // Zenoh's textual form of an encoding is `<mime>;<schema>`.
        assert_eq!(e.to_string(), "application/protobuf;iar.v1.PositionBatch");
    }

    #[test]
    fn the_session_listens_on_exactly_what_is_configured() {
        let raw = crate::daemon::config::RawConfig::from_toml(
            "[zenoh]\nenabled = true\nlisten = [\"tcp/127.0.0.1:7447\"]",
        )
        .unwrap();
        let c = raw.validate().unwrap();
        let s = session_config(&c.zenoh).unwrap();
        let listen = s.get_json("listen/endpoints").unwrap();
        assert!(listen.contains("tcp/127.0.0.1:7447"), "{listen}");
        assert_eq!(s.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(s.get_json("mode").unwrap(), "\"peer\"");
    }
}
