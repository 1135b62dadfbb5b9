//! Experiment messages both ways, in one place: the daemon sends what its store
//! holds, `iarctl` turns it back into the same record types to print it.

use super::pb;
use crate::experiment::record::{
    Conditions, Mode, RunRecord, SetRecord, SetStatus, Source, Summary,
};

pub fn run_to_pb(r: &RunRecord) -> pb::ExperimentRun {
    pb::ExperimentRun {
        run: r.run,
        calc_in: r.calc_in,
        actual_in: r.actual_in,
        err_in: r.err_in,
        velocity_error_in_s: r.velocity_error_in_s,
        position_error_in: r.position_error_in,
        elapsed_s: r.elapsed_s,
        b0_g: r.b0_g,
        b1_g_per_s: r.b1_g_per_s,
        scale_factor: r.scale_factor,
        sigma_in: r.sigma_in,
    }
}

/// (The daemon's runs are causal: the proto carries no smoothed values.)
pub fn run_from_pb(r: &pb::ExperimentRun) -> RunRecord {
    RunRecord {
        run: r.run,
        calc_in: r.calc_in,
        actual_in: r.actual_in,
        err_in: r.err_in,
        velocity_error_in_s: r.velocity_error_in_s,
        position_error_in: r.position_error_in,
        elapsed_s: r.elapsed_s,
        b0_g: r.b0_g,
        b1_g_per_s: r.b1_g_per_s,
        scale_factor: r.scale_factor,
        sigma_in: r.sigma_in,
        smoothed_calc_in: f64::NAN,
        smoothed_err_in: f64::NAN,
        smoothed_sigma_in: f64::NAN,
        zv: Default::default(),
    }
}

pub fn summary_to_pb(s: &Summary) -> pb::ExperimentSummary {
    pb::ExperimentSummary {
        scheme: s.scheme as u32,
        mode: s.mode.name().into(),
        runs: s.runs,
        rate_hz: s.rate_hz,
        mean_in: s.mean_in,
        std_in: s.std_in,
        max_err_in: s.max_err_in,
        within_2sigma: s.within_2sigma,
    }
}

pub fn set_to_pb(s: &SetRecord) -> pb::ExperimentSet {
    pb::ExperimentSet {
        id: s.id,
        scheme: s.scheme as u32,
        mode: s.mode.name().into(),
        runs_asked: s.runs_asked,
        runs_done: s.runs_done,
        status: s.status.name().into(),
        rate_hz: s.conditions.rate_hz,
        filter_hz: s.conditions.filter_hz,
        range_g: s.conditions.range_g,
        method: s.conditions.method.clone(),
        das_profile: s.conditions.das_profile.clone(),
        source: s.conditions.source.name().into(),
        software_version: s.software_version.clone(),
        started_unix_s: s.started_unix_s,
        ended_unix_s: s.ended_unix_s,
        error: s.error.clone().unwrap_or_default(),
        seed: s.conditions.seed,
    }
}

/// Back to the record; an unknown mode, status or source names the field.
pub fn set_from_pb(s: &pb::ExperimentSet) -> Result<SetRecord, String> {
    let bad = |field: &str, v: &str| {
        format!("the daemon sent {field} = {v:?}, which this iarctl does not know")
    };
    Ok(SetRecord {
        id: s.id,
        scheme: s.scheme.min(u8::MAX as u32) as u8,
        mode: Mode::from_name(&s.mode).ok_or_else(|| bad("mode", &s.mode))?,
        runs_asked: s.runs_asked,
        conditions: Conditions {
            rate_hz: s.rate_hz,
            filter_hz: s.filter_hz,
            range_g: s.range_g,
            method: s.method.clone(),
            das_profile: s.das_profile.clone(),
            seed: s.seed,
            source: Source::from_name(&s.source).ok_or_else(|| bad("source", &s.source))?,
        },
        software_version: s.software_version.clone(),
        started_unix_s: s.started_unix_s,
        ended_unix_s: s.ended_unix_s,
        status: SetStatus::from_name(&s.status).ok_or_else(|| bad("status", &s.status))?,
        runs_done: s.runs_done,
        error: (!s.error.is_empty()).then(|| s.error.clone()),
        estimator: None,
    })
}
