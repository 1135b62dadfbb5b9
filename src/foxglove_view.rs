//! The daemon's channels (`feed`) on Foxglove's WebSocket server: issue 21, item 3.
