//! `[arm]`: the simulated six-joint arm the daemon runs with `[lab] kind = "arm"`
//! (`daemon::arm`): which arm, its payload, the IMU's grades, the reference station,
//! the workspace box (the arm's soft limits) and the speed limits of its moves.
//!
//! **Invariants:** the model and grades are ones the lab has; the station is inside
//! the workspace box; every limit is finite and positive. Whether the station is
//! reachable is the start-up's to find (it solves the IK there) and says so naming
//! `arm.station_m`.

use super::{ConfigError, err, short};

/// `[arm]` as written.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawArm {
    /// `ur5e` (the default) or `puma560`.
    pub model: String,
    /// The payload on the flange, kg (the UR5e's rated 5 kg by default: it bends the
    /// arm by ≈ 1 mm at the default station).
    pub payload_kg: f64,
    /// The gyros: `dsp1760` (a fibre-optic gyro, the default) or `adis16495` (MEMS).
    pub gyro: String,
    /// The IMU's chain: `economy` (4 kHz / 4:1 → 1 kHz, the default) or `modern`
    /// (20 kHz / 4:1 → 5 kHz, five times the sampling thread's work).
    pub chain: String,
    /// The reference station, base frame, m, tool down: where the arm starts, where
    /// its droop is calibrated at start and where `ArmService/MoveToStation` fixes
    /// the pose. Absent: the arm's ISO 9283 cube's P1.
    pub station_m: Option<[f64; 3]>,
    /// The workspace box the flange must stay inside, base frame, m. Absent: the
    /// ISO cube grown by 0.15 m on every side.
    pub workspace_min_m: Option<[f64; 3]>,
    pub workspace_max_m: Option<[f64; 3]>,
    /// A straight-line move's flange speed and acceleration limits.
    pub max_speed_m_s: f64,
    pub max_accel_m_s2: f64,
    /// A joint move's per-joint limits.
    pub max_joint_speed_rad_s: f64,
    pub max_joint_accel_rad_s2: f64,
}

impl Default for RawArm {
    fn default() -> Self {
        Self {
            model: "ur5e".into(),
            payload_kg: 5.0,
            gyro: "dsp1760".into(),
            chain: "economy".into(),
            station_m: None,
            workspace_min_m: None,
            workspace_max_m: None,
            max_speed_m_s: 0.25,
            max_accel_m_s2: 1.0,
            max_joint_speed_rad_s: 1.0,
            max_joint_accel_rad_s2: 2.0,
        }
    }
}

/// `[arm]`, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSection {
    pub model: String,
    pub payload_kg: f64,
    pub gyro: String,
    pub chain: String,
    pub station_m: [f64; 3],
    pub workspace_min_m: [f64; 3],
    pub workspace_max_m: [f64; 3],
    pub max_speed_m_s: f64,
    pub max_accel_m_s2: f64,
    pub max_joint_speed_rad_s: f64,
    pub max_joint_accel_rad_s2: f64,
}

/// The margin the default workspace box keeps around the ISO cube, m.
pub const DEFAULT_WORKSPACE_MARGIN_M: f64 = 0.15;

impl TryFrom<RawArm> for ArmSection {
    type Error = ConfigError;

    fn try_from(a: RawArm) -> Result<Self, ConfigError> {
        if crate::arm::models::by_name(&a.model).is_none() {
            return Err(err(
                "arm.model",
                format!("{:?}: use \"ur5e\" or \"puma560\"", short(&a.model)),
            ));
        }
        if !matches!(a.gyro.as_str(), "dsp1760" | "adis16495") {
            return Err(err(
                "arm.gyro",
                format!("{:?}: use \"dsp1760\" or \"adis16495\"", short(&a.gyro)),
            ));
        }
        if !matches!(a.chain.as_str(), "economy" | "modern") {
            return Err(err(
                "arm.chain",
                format!("{:?}: use \"economy\" or \"modern\"", short(&a.chain)),
            ));
        }
        if !(a.payload_kg.is_finite() && (0.0..=50.0).contains(&a.payload_kg)) {
            return Err(err(
                "arm.payload_kg",
                format!("{}: must be within 0 to 50 kg", a.payload_kg),
            ));
        }
        for (key, v, max) in [
            ("arm.max_speed_m_s", a.max_speed_m_s, 1.0),
            ("arm.max_accel_m_s2", a.max_accel_m_s2, 10.0),
            ("arm.max_joint_speed_rad_s", a.max_joint_speed_rad_s, 3.2),
            ("arm.max_joint_accel_rad_s2", a.max_joint_accel_rad_s2, 20.0),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= max) {
                return Err(err(key, format!("{v}: must be positive and at most {max}")));
            }
        }
        let cube = crate::experiment::iso9283::run::default_cube(&a.model);
        let station_m = match a.station_m {
            Some(s) => s,
            None => {
                let p1 = cube.poses_m()[0];
                [p1.x, p1.y, p1.z]
            }
        };
        let half = cube.side_m / 2.0 + DEFAULT_WORKSPACE_MARGIN_M;
        let c = cube.centre_m;
        let min = a
            .workspace_min_m
            .unwrap_or([c[0] - half, c[1] - half, c[2] - half]);
        let max = a
            .workspace_max_m
            .unwrap_or([c[0] + half, c[1] + half, c[2] + half]);
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            if !(min[i].is_finite() && max[i].is_finite() && min[i] < max[i]) {
                return Err(err(
                    "arm.workspace_min_m",
                    format!(
                        "{axis}: [{}, {}] m: each axis must be finite with min < max (arm.workspace_max_m)",
                        min[i], max[i]
                    ),
                ));
            }
            if !(station_m[i].is_finite() && station_m[i] >= min[i] && station_m[i] <= max[i]) {
                return Err(err(
                    "arm.station_m",
                    format!(
                        "{axis} = {} m is outside the workspace box [{}, {}] m",
                        station_m[i], min[i], max[i]
                    ),
                ));
            }
        }
        Ok(Self {
            model: a.model,
            payload_kg: a.payload_kg,
            gyro: a.gyro,
            chain: a.chain,
            station_m,
            workspace_min_m: min,
            workspace_max_m: max,
            max_speed_m_s: a.max_speed_m_s,
            max_accel_m_s2: a.max_accel_m_s2,
            max_joint_speed_rad_s: a.max_joint_speed_rad_s,
            max_joint_accel_rad_s2: a.max_joint_accel_rad_s2,
        })
    }
}
