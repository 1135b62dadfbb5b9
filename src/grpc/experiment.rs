//! Experiment messages both ways, in one place: the daemon sends what its store
//! holds, `iarctl` turns it back into the same record types to print it.

use super::pb;
use crate::experiment::record::{
    Conditions, Mode, RunRecord, SetEstimator, SetRecord, SetStatus, Source, Summary, ZvCounts,
};

/// NaN (not known) is an absent optional field, both ways.
fn opt(x: f64) -> Option<f64> {
    (!x.is_nan()).then_some(x)
}

fn nan(x: Option<f64>) -> f64 {
    x.unwrap_or(f64::NAN)
}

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
        smoothed_calc_in: opt(r.smoothed_calc_in),
        smoothed_err_in: opt(r.smoothed_err_in),
        smoothed_sigma_in: opt(r.smoothed_sigma_in),
        zv_agree: r.zv.agree,
        zv_false_rest: r.zv.false_rest,
        zv_missed_rest: r.zv.missed_rest,
        lost_samples: r.lost_samples,
        bridged_samples: r.bridged_samples,
    }
}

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
        smoothed_calc_in: nan(r.smoothed_calc_in),
        smoothed_err_in: nan(r.smoothed_err_in),
        smoothed_sigma_in: nan(r.smoothed_sigma_in),
        zv: ZvCounts {
            agree: r.zv_agree,
            false_rest: r.zv_false_rest,
            missed_rest: r.zv_missed_rest,
        },
        lost_samples: r.lost_samples,
        bridged_samples: r.bridged_samples,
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
        smoothed_mean_in: opt(s.smoothed_mean_in),
        smoothed_std_in: opt(s.smoothed_std_in),
        smoothed_max_err_in: opt(s.smoothed_max_err_in),
        smoothed_within_2sigma: opt(s.smoothed_within_2sigma),
        zv_agree: s.zv.agree,
        zv_false_rest: s.zv.false_rest,
        zv_missed_rest: s.zv.missed_rest,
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
        estimator: s.estimator.map(|e| e.name().to_string()),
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
        estimator: match s.estimator.as_deref() {
            None => None,
            Some(e) => Some(SetEstimator::from_name(e).ok_or_else(|| bad("estimator", e))?),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(smoothed: f64) -> RunRecord {
        RunRecord {
            run: 3,
            calc_in: 3.581,
            actual_in: 3.5792,
            err_in: 0.0018,
            velocity_error_in_s: 1e-4,
            position_error_in: 2e-4,
            elapsed_s: 3.0,
            b0_g: 0.0023,
            b1_g_per_s: 0.0,
            scale_factor: 1.0021,
            sigma_in: 0.013,
            smoothed_calc_in: smoothed,
            smoothed_err_in: smoothed - 3.5792,
            smoothed_sigma_in: smoothed / 1e4,
            zv: ZvCounts {
                agree: 6400,
                false_rest: 180,
                missed_rest: 320,
            },
            lost_samples: 3,
            bridged_samples: 2,
        }
    }

    #[test]
    fn runs_and_sets_cross_the_wire_with_their_smoothed_values_and_counts() {
        // A smoothed run comes back bit for bit, counts included; an unsmoothed one
        // sends no smoothed field (absent, not 0) and reads back NaN.
        let r = run(3.5795);
        assert_eq!(run_from_pb(&run_to_pb(&r)), r);
        let causal = run(f64::NAN);
        let pb = run_to_pb(&causal);
        assert_eq!(
            (
                pb.smoothed_calc_in,
                pb.smoothed_err_in,
                pb.smoothed_sigma_in
            ),
            (None, None, None)
        );
        let back = run_from_pb(&pb);
        assert!(back.smoothed_calc_in.is_nan() && back.smoothed_sigma_in.is_nan());
        assert_eq!(back.zv, causal.zv);
        // The summary carries the smoothed statistics and the summed counts.
        let s = Summary::of(2, Mode::Correct, 300.03, &[r, r]);
        let p = summary_to_pb(&s);
        assert_eq!(p.smoothed_mean_in, Some(s.smoothed_mean_in));
        assert_eq!(
            (p.zv_agree, p.zv_false_rest, p.zv_missed_rest),
            (12800, 360, 640)
        );
        // The set's estimator both ways; one this iarctl does not know is named.
        let set = SetRecord {
            id: 4,
            scheme: 2,
            mode: Mode::Correct,
            runs_asked: 2,
            conditions: Conditions {
                rate_hz: 300.03,
                filter_hz: 40.0,
                range_g: 1.0,
                method: "trapezoidal".into(),
                das_profile: "ad1170".into(),
                seed: Some(1),
                source: Source::Live,
            },
            software_version: "t".into(),
            started_unix_s: 1.0,
            ended_unix_s: Some(2.0),
            status: SetStatus::Completed,
            runs_done: 2,
            error: None,
            estimator: Some(SetEstimator::Kalman),
        };
        assert_eq!(set_from_pb(&set_to_pb(&set)).unwrap(), set);
        let none = SetRecord {
            estimator: None,
            ..set.clone()
        };
        assert_eq!(set_from_pb(&set_to_pb(&none)).unwrap(), none);
        let mut bad = set_to_pb(&set);
        bad.estimator = Some("oracle".into());
        assert!(set_from_pb(&bad).unwrap_err().contains("estimator"));
    }
}
