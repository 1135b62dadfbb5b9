//! The web console in headless Chromium (helper h22-web).
