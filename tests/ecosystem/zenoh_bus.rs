//! The zenoh_bus part of the ecosystem tests (issue 21).
