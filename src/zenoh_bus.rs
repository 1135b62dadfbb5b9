//! The daemon's channels (`feed`) on Zenoh: issue 21, item 1.
