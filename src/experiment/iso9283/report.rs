//! An ISO 9283 run's report: its conditions, every visit's points, the standard's
//! figures for the robot and for each measuring system, and the report's own
//! mean/σ/max of the position error; rendered as a table, JSON or CSV.

use super::cube::Cube;
use super::metrics::{PathFigures, PoseFigures};

/// What a run was made with.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IsoConditions {
    pub arm: String,
    pub payload_kg: f64,
    pub cycles: u32,
    pub path_cycles: u32,
    pub seed: u64,
    pub cube: Cube,
    /// The IMU's DAS profile and output rate.
    pub imu_profile: String,
    pub imu_rate_hz: f64,
    /// The gyro's grade (its datasheet), as the IMU model names it.
    pub gyro: String,
    /// Cartesian speed of the moves between poses and along the path.
    pub speed_mps: f64,
    /// Time at rest at each pose before it is measured.
    pub dwell_s: f64,
    /// The reference station (P1) fix's stated σ.
    pub station_sigma_m: f64,
    pub station_sigma_rad: f64,
    /// The flange's droop under the payload at P1, true against the joints, m.
    pub droop_at_p1_m: f64,
    /// The inertial pose was extrapolated over the IMU chain's group delay (runs
    /// stored before it existed were not: false when absent).
    #[serde(default)]
    pub delay_compensation: bool,
    /// The arm's warm-up over the run, K (runs stored before it existed were of the
    /// ideal arm: 0 when absent).
    #[serde(default)]
    pub thermal_rise_k: f64,
    /// The filter held the position at rest (older runs did not: false when absent).
    #[serde(default)]
    pub zero_displacement: bool,
}

/// One visit to a pose: the commanded, true, joint-sensor and inertial positions (m)
/// and orientations (rotation vectors of `q · q_commanded⁻¹`, rad), and the filter's
/// position σ (m, per axis).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Visit {
    pub cycle: u32,
    /// 1 … 5 for P1 … P5.
    pub pose: u8,
    pub t_s: f64,
    pub true_m: [f64; 3],
    pub joints_m: [f64; 3],
    pub inertial_m: [f64; 3],
    pub true_rad: [f64; 3],
    pub joints_rad: [f64; 3],
    pub inertial_rad: [f64; 3],
    pub inertial_sigma_m: [f64; 3],
    pub inertial_sigma_rad: [f64; 3],
    /// The inertial estimate after the RTS smoother over the cycle, the station
    /// fixes at both of its ends (runs stored before it existed: absent).
    #[serde(default)]
    pub smoothed_m: Option<[f64; 3]>,
    #[serde(default)]
    pub smoothed_rad: Option<[f64; 3]>,
    #[serde(default)]
    pub smoothed_sigma_m: Option<[f64; 3]>,
    #[serde(default)]
    pub smoothed_sigma_rad: Option<[f64; 3]>,
}

/// One point of the path cycles' trace, m and s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    pub t_s: f64,
    pub true_m: [f64; 3],
    pub joints_m: [f64; 3],
    pub inertial_m: [f64; 3],
}

/// The standard's figures at one pose.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseReport {
    pub pose: u8,
    pub commanded_m: [f64; 3],
    /// The robot's AP/RP: the truth against the command.
    pub robot: PoseFigures,
    /// The robot's AP/RP as each measuring system would report it.
    pub robot_by_joints: PoseFigures,
    pub robot_by_inertial: PoseFigures,
    /// Each measuring system's error against the truth, as AP/RP.
    pub joints_error: PoseFigures,
    pub inertial_error: PoseFigures,
    /// The smoothed inertial estimate's error (absent in runs stored before it).
    #[serde(default)]
    pub smoothed_error: Option<PoseFigures>,
}

/// The straight path's figures.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PathReport {
    pub from_pose: u8,
    pub to_pose: u8,
    pub robot: PathFigures,
    pub joints_error: PathFigures,
    pub inertial_error: PathFigures,
}

/// The report's statistics (Table 10's columns) of |position error| over all visits.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ErrorStats {
    pub mean_m: f64,
    pub sd_m: f64,
    pub max_m: f64,
}

impl ErrorStats {
    /// Table 10's mean, population σ and largest, by the set summary's own function.
    pub fn of(errors_m: impl Iterator<Item = f64>) -> Self {
        let pairs: Vec<(f64, f64)> = errors_m.map(|e| (e, f64::NAN)).collect();
        let (mean_m, sd_m, max_m, _) = crate::experiment::record::stats(&pairs);
        Self {
            mean_m,
            sd_m,
            max_m,
        }
    }
}

/// Whether the filter's σ held: per axis (position x, y, z, attitude x, y, z), the
/// fraction of visits whose error was within 2σ.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SigmaHonesty {
    pub within_2sigma: [f64; 6],
    pub visits: usize,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct IsoReport {
    pub conditions: IsoConditions,
    pub poses: Vec<PoseReport>,
    pub path: Option<PathReport>,
    pub joints_error: ErrorStats,
    pub inertial_error: ErrorStats,
    /// The smoothed estimate's, and its σ's honesty (absent in older runs).
    #[serde(default)]
    pub smoothed_error: Option<ErrorStats>,
    #[serde(default)]
    pub smoothed_sigma: Option<SigmaHonesty>,
    /// |position error| of the estimate arriving at P1, before its station fix:
    /// dead-reckoned through four stops since the last one.
    pub closure: ErrorStats,
    /// The stand-still detector against the arm's controller, sample by sample.
    pub detector: crate::lab::arm_lab::DetectorCounts,
    pub sigma: SigmaHonesty,
    /// The largest attitude error of the inertial estimate at a pose, rad.
    pub inertial_max_attitude_error_rad: f64,
    pub visits: Vec<Visit>,
    /// The path cycles' flange positions every 10 ms: t, truth, joint sensors,
    /// inertial (for the figure; not serialised — the visits carry the figures).
    #[serde(skip)]
    pub path_trace: Vec<PathPoint>,
    pub simulated_s: f64,
    pub wall_s: f64,
}

/// `table`, `json` or `csv`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IsoFormat {
    Table,
    Json,
    Csv,
}

impl IsoFormat {
    pub fn from_name(s: &str) -> Result<Self, String> {
        match s {
            "table" => Ok(Self::Table),
            "json" => Ok(Self::Json),
            "csv" => Ok(Self::Csv),
            other => Err(format!(
                "invalid value '{other}' for '--format': use table, json or csv"
            )),
        }
    }
}

fn mm(m: f64) -> f64 {
    m * 1e3
}

/// The report in a format.
pub fn render(r: &IsoReport, f: IsoFormat) -> String {
    match f {
        IsoFormat::Json => serde_json::to_string_pretty(r).unwrap_or_default() + "\n",
        IsoFormat::Csv => csv(r),
        IsoFormat::Table => table(r),
    }
}

fn table(r: &IsoReport) -> String {
    let c = &r.conditions;
    let mut s = format!(
        "ISO 9283 cube test: {arm}, payload {p} kg, {n} cycles (seed {seed}); cube {side} mm \
         at ({cx:.0}, {cy:.0}, {cz:.0}) mm; IMU {prof} at {rate} Hz, gyro {gyro}\n\
         droop at P1 under the payload: {droop:.3} mm (true flange against the joint sensors); \
         the arm warming by {rise} K (thermal growth the joint sensors cannot see)\n\
         inertial pose: {comp}; {zd}\n\n",
        arm = c.arm,
        p = c.payload_kg,
        n = c.cycles,
        seed = c.seed,
        side = mm(c.cube.side_m),
        cx = mm(c.cube.centre_m[0]),
        cy = mm(c.cube.centre_m[1]),
        cz = mm(c.cube.centre_m[2]),
        prof = c.imu_profile,
        rate = c.imu_rate_hz,
        gyro = c.gyro,
        droop = mm(c.droop_at_p1_m),
        rise = c.thermal_rise_k,
        zd = if c.zero_displacement {
            "the position held while the arm is still"
        } else {
            "dead-reckoned at rest too (zero-velocity updates only)"
        },
        comp = if c.delay_compensation {
            "extrapolated over the IMU chain's group delay"
        } else {
            "the filter's, uncompensated for the IMU chain's group delay"
        },
    );
    s.push_str(
        "pose  robot AP   robot RP | joints err AP   RP | inertial err AP   RP | smoothed err AP   RP   (mm)\n",
    );
    for p in &r.poses {
        let (sa, sr) = match &p.smoothed_error {
            Some(f) => (
                format!("{:15.4}", mm(f.ap_m)),
                format!("{:6.4}", mm(f.rp_m)),
            ),
            None => (format!("{:>15}", "-"), format!("{:>6}", "-")),
        };
        s.push_str(&format!(
            "P{}    {:8.4} {:9.4} | {:13.4} {:6.4} | {:15.4} {:6.4} | {sa} {sr}\n",
            p.pose,
            mm(p.robot.ap_m),
            mm(p.robot.rp_m),
            mm(p.joints_error.ap_m),
            mm(p.joints_error.rp_m),
            mm(p.inertial_error.ap_m),
            mm(p.inertial_error.rp_m),
        ));
    }
    if let Some(p) = &r.path {
        s.push_str(&format!(
            "\npath P{}→P{} ({} cycles): robot AT {:.4} RT {:.4} | joints err AT {:.4} RT {:.4} | inertial err AT {:.4} RT {:.4} mm\n",
            p.from_pose,
            p.to_pose,
            p.robot.n,
            mm(p.robot.at_m),
            mm(p.robot.rt_m),
            mm(p.joints_error.at_m),
            mm(p.joints_error.rt_m),
            mm(p.inertial_error.at_m),
            mm(p.inertial_error.rt_m),
        ));
    }
    s.push_str(&format!(
        "\n|position error| over {} visits (the report's columns), mm:\n\
         joints    mean {:.4}  σ {:.4}  max {:.4}\n\
         inertial  mean {:.4}  σ {:.4}  max {:.4}\n",
        r.visits.len(),
        mm(r.joints_error.mean_m),
        mm(r.joints_error.sd_m),
        mm(r.joints_error.max_m),
        mm(r.inertial_error.mean_m),
        mm(r.inertial_error.sd_m),
        mm(r.inertial_error.max_m),
    ));
    if let Some(e) = &r.smoothed_error {
        s.push_str(&format!(
            "smoothed  mean {:.4}  σ {:.4}  max {:.4}\n",
            mm(e.mean_m),
            mm(e.sd_m),
            mm(e.max_m),
        ));
    }
    s.push_str(&format!(
        "inertial at P1 before its station fix (closure): mean {:.4}  σ {:.4}  max {:.4}\n",
        mm(r.closure.mean_m),
        mm(r.closure.sd_m),
        mm(r.closure.max_m),
    ));
    s.push_str(&format!(
        "detector against the controller: {} agree, {} false rest, {} missed rest\n",
        r.detector.agree, r.detector.false_rest, r.detector.missed_rest
    ));
    let within = |w: &[f64; 6]| {
        format!(
            "position x {:.0} % y {:.0} % z {:.0} %, attitude x {:.0} % y {:.0} % z {:.0} %",
            w[0] * 100.0,
            w[1] * 100.0,
            w[2] * 100.0,
            w[3] * 100.0,
            w[4] * 100.0,
            w[5] * 100.0,
        )
    };
    s.push_str(&format!(
        "inertial within 2σ: {}; largest attitude error {:.3} mrad\n",
        within(&r.sigma.within_2sigma),
        r.inertial_max_attitude_error_rad * 1e3,
    ));
    if let Some(h) = &r.smoothed_sigma {
        s.push_str(&format!(
            "smoothed within 2σ: {}\n",
            within(&h.within_2sigma)
        ));
    }
    s.push_str(&format!(
        "{:.1} s simulated in {:.2} s wall\n",
        r.simulated_s, r.wall_s
    ));
    s
}

/// One row per visit: the points the figures are computed from (so a reader can
/// recompute them), in m and rad.
fn csv(r: &IsoReport) -> String {
    let mut s = String::from(
        "cycle,pose,t_s,true_x_m,true_y_m,true_z_m,joints_x_m,joints_y_m,joints_z_m,\
         inertial_x_m,inertial_y_m,inertial_z_m,sigma_x_m,sigma_y_m,sigma_z_m,\
         true_a_rad,true_b_rad,true_c_rad,joints_a_rad,joints_b_rad,joints_c_rad,\
         inertial_a_rad,inertial_b_rad,inertial_c_rad,\
         smoothed_x_m,smoothed_y_m,smoothed_z_m,smoothed_sigma_x_m,smoothed_sigma_y_m,smoothed_sigma_z_m\n",
    );
    for v in &r.visits {
        let mut row = vec![
            v.cycle.to_string(),
            v.pose.to_string(),
            format!("{}", v.t_s),
        ];
        for a in [
            v.true_m,
            v.joints_m,
            v.inertial_m,
            v.inertial_sigma_m,
            v.true_rad,
            v.joints_rad,
            v.inertial_rad,
        ] {
            row.extend(a.iter().map(|x| format!("{x:e}")));
        }
        for a in [v.smoothed_m, v.smoothed_sigma_m] {
            match a {
                Some(a) => row.extend(a.iter().map(|x| format!("{x:e}"))),
                None => row.extend(std::iter::repeat_n(String::new(), 3)),
            }
        }
        s.push_str(&row.join(","));
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_stats_are_table_10s_mean_population_sigma_and_largest() {
        // 1 and 3 mm: mean 2, population σ 1 (the sample σ would be √2), largest 3.
        let s = ErrorStats::of([1e-3, 3e-3].into_iter());
        assert!((s.mean_m - 2e-3).abs() < 1e-15, "{s:?}");
        assert!((s.sd_m - 1e-3).abs() < 1e-15, "{s:?}");
        assert!((s.max_m - 3e-3).abs() < 1e-15, "{s:?}");
    }
}
