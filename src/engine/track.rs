//! The reported position and velocity, and the formula's integrator.
//!
//! Invariant: under Formula the position and velocity are the integrator's output,
//! and whatever sets them (a command, a ZUPT's end) restarts the integrator from what
//! it set, so the next sample continues from what was reported; under Kalman both are
//! the filter's, taken after each of its steps ([`Track::take_filter`]), and the
//! integrator is not stepped.

use crate::dsp::{DoubleIntegrator, Method};
use crate::estimate::log::LoggedKalman;

pub(super) struct Track {
    pub(super) integ: DoubleIntegrator,
    pub(super) position_in: f64,
    pub(super) velocity_in_s: f64,
}

impl Track {
    /// At rest at 0, integrating with `method` at period `dt`.
    pub(super) fn new(method: Method, dt: f64) -> Self {
        Self {
            integ: DoubleIntegrator::new(method, dt),
            position_in: 0.0,
            velocity_in_s: 0.0,
        }
    }

    /// A new integrator (method or period), restarted from the current state.
    pub(super) fn restart(&mut self, method: Method, dt: f64) {
        self.integ = DoubleIntegrator::new(method, dt);
        self.hold();
    }

    /// Restarts the integrator from the current velocity and position.
    pub(super) fn hold(&mut self) {
        self.integ.reset_to(self.velocity_in_s, self.position_in);
    }

    /// The formula's step.
    pub(super) fn integrate(&mut self, accel_in_s2: f64) {
        let k = self.integ.step(accel_in_s2);
        self.velocity_in_s = k.velocity;
        self.position_in = k.position;
    }

    /// Position and velocity from the filter (Kalman only).
    pub(super) fn take_filter(&mut self, kf: &LoggedKalman) {
        self.position_in = kf.position_in();
        self.velocity_in_s = kf.velocity_in_s();
    }
}
