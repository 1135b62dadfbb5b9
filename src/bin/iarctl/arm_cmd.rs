//! `iarctl arm`: the six-axis arm's ISO 9283 tests on the virtual arm lab, the
//! stored runs (`list`, `show`), and the daemon's live arm lab (`arm_live`).

use crate::Failure;
use crate::experiment_run::default_db;
use anyhow::Context;
use clap::{Args, Subcommand};
use iar::experiment::iso9283::report::{IsoFormat, IsoReport, render};
use iar::experiment::iso9283::run::{IsoParams, run};
use iar::experiment::iso9283::{cube::Cube, plot};
use iar::experiment::runner::system_unix_s;
use iar::experiment::store::{IsoRecord, Store};
use std::io::Write;
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum ArmCommand {
    /// ISO 9283's cube test (P1-P5, AP/RP) and straight path (AT/RT) of the robot,
    /// its joint sensors and the inertial estimate, each against the simulated truth;
    /// stored in the run store.
    Iso9283(IsoArgs),
    /// The stored ISO 9283 runs, newest first.
    List {
        #[arg(long, value_name = "FILE")]
        db: Option<PathBuf>,
    },
    /// One stored ISO 9283 run's report (table, json or csv).
    Show {
        id: i64,
        #[arg(long, default_value = "table")]
        format: String,
        #[arg(long, value_name = "FILE")]
        db: Option<PathBuf>,
    },
    /// The daemon's arm ([lab] kind = "arm"): joints, pose, faults, workspace box.
    Status,
    /// The daemon's inertial pose, one line a sample: estimate, σ, and its error and
    /// the joint sensors' against the simulated truth.
    Pose {
        /// Samples a second (the newest each time).
        #[arg(long, default_value_t = 10.0, value_parser = crate::cli::positive)]
        rate: f64,
        #[arg(long)]
        count: Option<u64>,
    },
    /// A joint move to JOINTS (six angles, rad, comma-separated), waited for.
    MoveJoints {
        #[arg(allow_hyphen_values = true)]
        joints: String,
    },
    /// A straight line of the flange to X,Y,Z (m, base frame), orientation kept.
    MoveLinear {
        #[arg(allow_hyphen_values = true)]
        to: String,
    },
    /// A move to the reference station, then a station fix there.
    Station,
    /// A station fix (the arm at rest at the station).
    Fix,
    /// Stops the arm; answers once its standstill is confirmed.
    Stop,
}

#[derive(Args, Debug)]
pub struct IsoArgs {
    /// Run on the virtual arm lab (required: ISO runs on the daemon's live arm lab are
    /// not built).
    #[arg(long = "virtual")]
    virtual_lab: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Cube cycles (ISO 9283: 30).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(2..=1000))]
    cycles: u32,
    /// Path cycles (ISO 9283: 10; 0 for none).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(0..=1000))]
    path_cycles: u32,
    /// Payload at the flange, kg.
    #[arg(long = "payload", default_value_t = 5.0, value_parser = crate::cli::finite)]
    payload_kg: f64,
    /// ur5e or puma560.
    #[arg(long, default_value = "ur5e", value_parser = ["ur5e", "puma560"])]
    arm: String,
    /// The IMU's DAS profile: economy (4 kHz / 4:1) or modern (20 kHz / 4:1).
    #[arg(long, default_value = "economy", value_parser = ["economy", "modern"])]
    chain: String,
    /// The gyros' grade: dsp1760 (fibre-optic) or adis16495 (MEMS).
    #[arg(long, default_value = "dsp1760", value_parser = ["dsp1760", "adis16495"])]
    gyro: String,
    /// Speed of the moves, m/s.
    #[arg(long = "speed", default_value_t = 0.25, value_parser = crate::cli::positive)]
    speed_mps: f64,
    /// Cube edge, m (the arm's default cube's centre).
    #[arg(long = "cube-side", value_parser = crate::cli::positive)]
    cube_side_m: Option<f64>,
    /// Report the filter's pose as it is, lagging the motion by the IMU chain's group
    /// delay (the default extrapolates over it).
    #[arg(long)]
    no_delay_compensation: bool,
    /// Dead-reckon at rest too, the stops aided by zero-velocity updates only (the
    /// default holds the position while the arm is still).
    #[arg(long)]
    no_zero_displacement: bool,
    /// The arm's structure warms by this much over the run, K (aluminium links, a
    /// 10-minute time constant): the non-repeatability the joint sensors cannot see.
    /// 0: the ideal, exactly repeatable arm.
    #[arg(long = "thermal-rise", value_name = "K",
          default_value_t = iar::experiment::iso9283::run::DEFAULT_THERMAL_RISE_K,
          value_parser = crate::cli::finite)]
    thermal_rise_k: f64,
    /// table, json or csv.
    #[arg(long, default_value = "table")]
    format: String,
    /// Draw the path, the estimate and the truth to FILE (.svg or .png).
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    #[arg(long, value_name = "FILE")]
    db: Option<PathBuf>,
}

pub fn dispatch(conn: crate::client::Conn, c: ArmCommand) -> Result<(), Failure> {
    use crate::arm_live::{ArmCall, call, numbers};
    match c {
        ArmCommand::Status => call(conn, ArmCall::Status),
        ArmCommand::Pose { rate, count } => crate::arm_live::pose(conn, rate, count),
        ArmCommand::MoveJoints { joints } => {
            call(conn, ArmCall::MoveJoints(numbers("JOINTS", &joints, 6)?))
        }
        ArmCommand::MoveLinear { to } => {
            let v = numbers("X,Y,Z", &to, 3)?;
            call(conn, ArmCall::MoveLinear([v[0], v[1], v[2]]))
        }
        ArmCommand::Station => call(conn, ArmCall::Station),
        ArmCommand::Fix => call(conn, ArmCall::Fix),
        ArmCommand::Stop => call(conn, ArmCall::Stop),
        ArmCommand::Iso9283(a) => iso9283(a),
        ArmCommand::List { db } => {
            let db = db.unwrap_or_else(default_db);
            let store = Store::open(&db).with_context(|| format!("opening {}", db.display()))?;
            let mut out = String::from("id  arm      payload_kg  cycles  path  seed  started\n");
            for r in store.list_iso9283().map_err(anyhow::Error::from)? {
                out.push_str(&format!(
                    "{:<3} {:<8} {:>10} {:>7} {:>5} {:>5}  {:.0}\n",
                    r.id,
                    r.arm,
                    r.payload_kg,
                    r.cycles,
                    r.path_cycles,
                    r.seed.map_or("-".into(), |s| s.to_string()),
                    r.started_unix_s
                ));
            }
            std::io::stdout().lock().write_all(out.as_bytes())?;
            Ok(())
        }
        ArmCommand::Show { id, format, db } => {
            let f = IsoFormat::from_name(&format).map_err(Failure::Usage)?;
            let db = db.unwrap_or_else(default_db);
            let store = Store::open(&db).with_context(|| format!("opening {}", db.display()))?;
            let r = store.get_iso9283(id).map_err(anyhow::Error::from)?;
            let report: IsoReport = serde_json::from_str(&r.report_json)
                .with_context(|| format!("ISO 9283 run {id}: its stored report"))?;
            std::io::stdout()
                .lock()
                .write_all(render(&report, f).as_bytes())?;
            Ok(())
        }
    }
}

fn iso9283(a: IsoArgs) -> Result<(), Failure> {
    let format = IsoFormat::from_name(&a.format).map_err(Failure::Usage)?;
    if !a.virtual_lab {
        return Err(Failure::Usage(
            "iarctl arm iso9283 runs on the virtual arm lab only (--virtual): a run on the \
             daemon's live arm lab ([lab] kind = \"arm\") is not built (its 30 cycles take \
             ≈ 9 min of wall time there); the live arm moves with `iarctl arm move-joints`, \
             `move-linear` and `station`"
                .into(),
        ));
    }
    if a.payload_kg < 0.0 {
        return Err(Failure::Usage(format!(
            "invalid value '{}' for '--payload': must be >= 0 kg",
            a.payload_kg
        )));
    }
    if a.thermal_rise_k < 0.0 {
        return Err(Failure::Usage(format!(
            "invalid value '{}' for '--thermal-rise': must be >= 0 K",
            a.thermal_rise_k
        )));
    }
    let mut p = IsoParams {
        thermal_rise_k: a.thermal_rise_k,
        zero_displacement: !a.no_zero_displacement,
        arm: a.arm.clone(),
        payload_kg: a.payload_kg,
        cycles: a.cycles,
        path_cycles: a.path_cycles,
        seed: a.seed,
        speed_mps: a.speed_mps,
        chain: a.chain.clone(),
        gyro: a.gyro.clone(),
        delay_compensation: !a.no_delay_compensation,
        ..IsoParams::default()
    };
    if let Some(side) = a.cube_side_m {
        let c = iar::experiment::iso9283::run::default_cube(&a.arm);
        p.cube = Some(
            Cube::new(c.centre_m, side).map_err(|e| Failure::Usage(format!("--cube-side: {e}")))?,
        );
    }
    let db = a.db.clone().unwrap_or_else(default_db);
    let store = Store::open(&db).with_context(|| format!("opening {}", db.display()))?;
    let started = system_unix_s();
    let t0 = std::time::Instant::now();
    let report = run(&p, &|| t0.elapsed().as_secs_f64()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let json = serde_json::to_string(&report).map_err(anyhow::Error::from)?;
    let id = store
        .add_iso9283(&IsoRecord {
            id: 0,
            arm: p.arm.clone(),
            payload_kg: p.payload_kg,
            cycles: p.cycles,
            path_cycles: p.path_cycles,
            seed: Some(p.seed),
            source: "virtual".into(),
            software_version: env!("CARGO_PKG_VERSION").to_string(),
            started_unix_s: started,
            ended_unix_s: system_unix_s(),
            report_json: json,
        })
        .map_err(anyhow::Error::from)
        .with_context(|| format!("run store {}", db.display()))?;
    eprintln!("stored as ISO 9283 run {id} in {}", db.display());
    if let Some(path) = &a.plot {
        // The path cycles' trace when there is one (the flange in motion), else the
        // cube's visits.
        let poses: Vec<[f64; 3]> = report.poses.iter().map(|p| p.commanded_m).collect();
        let (ts, t, j, i, title): (Vec<f64>, Vec<_>, Vec<_>, Vec<_>, &str) =
            if report.path_trace.is_empty() {
                let v = &report.visits;
                (
                    v.iter().map(|v| v.t_s).collect(),
                    v.iter().map(|v| v.true_m).collect(),
                    v.iter().map(|v| v.joints_m).collect(),
                    v.iter().map(|v| v.inertial_m).collect(),
                    "ISO 9283 cube: the poses as truth, joints and inertial saw them",
                )
            } else {
                let p = &report.path_trace;
                (
                    p.iter().map(|p| p.t_s).collect(),
                    p.iter().map(|p| p.true_m).collect(),
                    p.iter().map(|p| p.joints_m).collect(),
                    p.iter().map(|p| p.inertial_m).collect(),
                    "ISO 9283 path P2 → P4: the flange as truth, joints and inertial saw it",
                )
            };
        plot::path_figure(
            path,
            &plot::PathTraces {
                poses_m: &poses,
                t_s: &ts,
                truth_m: &t,
                joints_m: &j,
                inertial_m: &i,
                title,
            },
        )?;
        eprintln!("wrote {}", path.display());
    }
    std::io::stdout()
        .lock()
        .write_all(render(&report, format).as_bytes())?;
    Ok(())
}
