//! The foxglove_view part of the ecosystem tests (issue 21).
