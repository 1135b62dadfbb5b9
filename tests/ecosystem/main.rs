//! The robotics ecosystem end to end (issue 21): the daemon's channels on Zenoh, in
//! MCAP files and on Foxglove's WebSocket server, each read back by a real client.
//! (Module names differ from the crates' so that `zenoh::…` names the crate.)

#[path = "../common/mod.rs"]
mod common;

mod feed;
mod foxglove_view;
mod mcap_log;
mod zenoh_bus;
