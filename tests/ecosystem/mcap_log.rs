//! The mcap_log part of the ecosystem tests (issue 21).
