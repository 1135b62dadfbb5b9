//! The two faces (issue 22), tested as a person uses them: the web console in a real
//! browser (headless Chromium driven by playwright-core, `#[ignore]`d: `.ci/run`
//! installs Chromium and runs them) and `iarctl console` under tmux.

#[path = "../common/mod.rs"]
mod common;

mod daemon;
mod terminal;
mod web;
mod web_api;
