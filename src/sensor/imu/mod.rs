//! The six-axis IMU on the end-effector (issue 23): three accelerometers and three
//! gyros in the case's own axes (the body frame b), as streaming models stepped at a
//! fixed internal rate. Pure, like the rest of `sensor`: time is the step count,
//! randomness comes from a seeded generator, nothing allocates per step.
//!
//! Conventions shared with `arm` (which produces [`BodyMotion`]) and `nav` (which
//! consumes [`ImuSample`]), fixed so the three can be built apart:
//! - The base frame n is the arm's base: z up, gravity `(0, 0, −g)` with `g` the
//!   local gravity in m/s². It is treated as inertial (the Earth's 7.3e-5 rad/s is
//!   neither simulated nor compensated; a real installation with a navigation-grade
//!   gyro would add it to both).
//! - The body frame b is the IMU's case, aligned with the tool flange; a unit
//!   quaternion `q_nb` maps b-vectors to n (`v_n = q_nb * v_b`).
//! - SI units throughout the six-axis path (m, m/s, m/s², rad, rad/s), named in fields.

mod kalibr;
mod model;

pub use kalibr::{ImuDatasheet, KalibrImu};
pub use model::{
    G_MPS2, GyroParams, IDENTITY, Imu, ImuChain, ImuParams, Rows3, butterworth4_dc_delay_s,
};

use nalgebra::Vector3;

/// The IMU case's true motion at one instant, in its own axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyMotion {
    /// Angular rate of b relative to the base frame, resolved in b.
    pub omega_b_rad_s: Vector3<f64>,
    /// Specific force (the case's acceleration minus gravity), resolved in b: at rest
    /// with b = n it is `(0, 0, +g)`.
    pub specific_force_b_mps2: Vector3<f64>,
}

impl BodyMotion {
    /// At rest with b level (b = n up to a heading): no rotation, `(0, 0, +g)`.
    pub fn at_rest_level(g_mps2: f64) -> Self {
        Self {
            omega_b_rad_s: Vector3::zeros(),
            specific_force_b_mps2: Vector3::new(0.0, 0.0, g_mps2),
        }
    }
}

/// One IMU output sample: the mean angular rate and mean specific force over its
/// interval `(t_s − dt_s, t_s]`, as the DAS's averaging decimator delivers them; the
/// increments a strapdown algorithm integrates are these means times `dt_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Consecutive from 0; a missing number is a lost sample.
    pub seq: u64,
    /// End of the interval.
    pub t_s: f64,
    pub dt_s: f64,
    pub gyro_rad_s: Vector3<f64>,
    pub accel_mps2: Vector3<f64>,
}

impl ImuSample {
    /// The angle increment over the interval, rad.
    pub fn delta_theta_rad(&self) -> Vector3<f64> {
        self.gyro_rad_s * self.dt_s
    }

    /// The velocity increment (of specific force) over the interval, m/s.
    pub fn delta_v_mps(&self) -> Vector3<f64> {
        self.accel_mps2 * self.dt_s
    }
}

#[cfg(test)]
mod tests;
