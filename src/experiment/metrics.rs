//! The indices of a run: the paper's RMSE, ISE and J_u (eq. index), step times, constraint
//! violations and, for the dose experiment, the delivered dose.

use super::{RunTrace, ScenarioKind};
use crate::control::StepStatus;
use crate::scenario::DOSE_TARGET_CEM_MIN;
use crate::signals::OutputSignal;
use serde::Serialize;

/// One line of `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunMetrics {
    /// Controller name.
    pub controller: String,
    /// Scenario.
    pub scenario: ScenarioKind,
    /// Variant label.
    pub variant: String,
    /// Whether measurement noise was on.
    pub noise: bool,
    /// RMSE of the true Ts against the reference, °C (tracking only; NaN for the dose).
    pub rmse_c: f64,
    /// ISE of the true Ts, °C² (sum over samples).
    pub ise: f64,
    /// RMSE of the measured Ts, °C.
    pub rmse_measured_c: f64,
    /// ISE of the measured Ts, °C².
    pub ise_measured: f64,
    /// Control energy Σ‖u‖² (W² + slm²).
    pub ju: f64,
    /// Mean time to compute one input, ms.
    pub step_ms_mean: f64,
    /// 99th percentile of that time, ms.
    pub step_ms_p99: f64,
    /// Largest step time, ms.
    pub step_ms_max: f64,
    /// Mean SQP iterations per step.
    pub iterations_mean: f64,
    /// Steps that ended at the iteration or time cap.
    pub capped_steps: usize,
    /// Highest true Ts, °C.
    pub ts_max_c: f64,
    /// Highest true Tg, °C; NaN (null in JSON) where the jet does not measure Tg, whose
    /// simulated Tg means nothing there (a calibrated variant's).
    pub tg_max_c: f64,
    /// The share of samples whose commanded power is above the jet's saturation power at
    /// the commanded flow, where more power barely heats it (`None` for a plant without a
    /// saturation): how much of a run a controller spends pushing into it.
    pub saturated_share: Option<f64>,
    /// Samples with a true output the jet measures outside its bounds.
    pub violations: usize,
    /// Largest bound violation, °C (0 if none).
    pub worst_violation_c: f64,
    /// The longest run of consecutive samples with the *measured* Ts above its bound (what
    /// the controller saw and had to correct).
    pub measured_ts_over_run: usize,
    /// Whether the run broke a bound by issue #30's rule, under which it beats nobody: the
    /// true Tg above its upper bound where the jet measures Tg, or the measured Ts above its
    /// upper bound for more than two consecutive samples.
    pub breaks_a_bound: bool,
    /// Fallback inputs used.
    pub fallbacks: u64,
    /// Final dose, CEM43 min (dose experiment).
    pub cem_final: Option<f64>,
    /// Final dose minus the target, CEM43 min.
    pub cem_overshoot: Option<f64>,
    /// Time to reach 95 % of the target, s.
    pub t95_s: Option<f64>,
}

/// The `p`-quantile (0–1) of `values` by nearest rank.
pub fn quantile(values: &[f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = ((p * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

/// Computes the indices of `trace`.
pub fn metrics(trace: &RunTrace) -> RunMetrics {
    let rows = &trace.rows;
    let tracking = trace.spec.scenario != ScenarioKind::Dose;
    let (mut ise, mut ise_meas, mut ju) = (0.0, 0.0, 0.0);
    let (mut ts_max, mut tg_max) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    let (mut violations, mut worst) = (0, 0.0f64);
    let (mut over_run, mut over_longest) = (0usize, 0usize);
    let bounds = &trace.spec.limits.outputs;
    let measures_tg = trace.spec.outputs.has(OutputSignal::Tg);
    let saturation = trace.spec.plant.power_saturation;
    for r in rows {
        if r.ts_meas_c > bounds.ts_c.max {
            over_run += 1;
            over_longest = over_longest.max(over_run);
        } else {
            over_run = 0;
        }
        if tracking {
            ise += (r.ts_c - r.ts_ref_c).powi(2);
            ise_meas += (r.ts_meas_c - r.ts_ref_c).powi(2);
        }
        ju += r.power_w.powi(2) + r.flow_slm.powi(2);
        ts_max = ts_max.max(r.ts_c);
        tg_max = tg_max.max(r.tg_c);
        let mut v = (r.ts_c - bounds.ts_c.max).max(bounds.ts_c.min - r.ts_c);
        if measures_tg {
            v = v
                .max(r.tg_c - bounds.tg_c.max)
                .max(bounds.tg_c.min - r.tg_c);
        }
        if v > 0.0 {
            violations += 1;
            worst = worst.max(v);
        }
    }
    let count = rows.len().max(1) as f64;
    let times: Vec<f64> = rows.iter().map(|r| r.step_ms).collect();
    let (cem_final, cem_overshoot, t95_s) = if tracking {
        (None, None, None)
    } else {
        let last = rows.last().map_or(0.0, |r| r.cem_min);
        let t95 = rows
            .iter()
            .find(|r| r.cem_min >= 0.95 * DOSE_TARGET_CEM_MIN)
            .map(|r| r.t_s);
        (Some(last), Some(last - DOSE_TARGET_CEM_MIN), t95)
    };
    let nan_unless = |x: f64| if tracking { x } else { f64::NAN };
    RunMetrics {
        controller: trace.controller.to_owned(),
        scenario: trace.spec.scenario,
        variant: trace.spec.variant.clone(),
        noise: trace.spec.noise_std_c > 0.0,
        rmse_c: nan_unless((ise / count).sqrt()),
        ise: nan_unless(ise),
        rmse_measured_c: nan_unless((ise_meas / count).sqrt()),
        ise_measured: nan_unless(ise_meas),
        ju,
        step_ms_mean: times.iter().sum::<f64>() / count,
        step_ms_p99: quantile(&times, 0.99),
        step_ms_max: times.iter().copied().fold(0.0, f64::max),
        iterations_mean: rows.iter().map(|r| r.iterations as f64).sum::<f64>() / count,
        capped_steps: rows
            .iter()
            .filter(|r| matches!(r.status, StepStatus::MaxIterations | StepStatus::MaxTime))
            .count(),
        ts_max_c: ts_max,
        tg_max_c: if measures_tg { tg_max } else { f64::NAN },
        saturated_share: saturation.is_on().then(|| {
            rows.iter()
                .filter(|r| r.power_w > saturation.limit_w(r.flow_slm))
                .count() as f64
                / count
        }),
        violations,
        worst_violation_c: worst,
        measured_ts_over_run: over_longest,
        breaks_a_bound: over_longest > 2 || (measures_tg && tg_max > bounds.tg_c.max),
        fallbacks: trace.fallbacks,
        cem_final,
        cem_overshoot,
        t95_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::{RunSpec, TraceRow};
    use crate::plant::DistanceProfile;

    fn row(t: f64, ts: f64, r: f64, p: f64) -> TraceRow {
        TraceRow {
            t_s: t,
            power_w: p,
            flow_slm: 2.0,
            distance_mm: 4.0,
            ts_c: ts,
            tg_c: 50.0,
            ts_meas_c: ts + 0.1,
            tg_meas_c: 50.0,
            ts_ref_c: r,
            cem_min: 0.0,
            step_ms: t,
            iterations: 1,
            status: StepStatus::Converged,
        }
    }

    #[test]
    fn indices_follow_the_paper_definitions() {
        let trace = RunTrace {
            spec: RunSpec {
                scenario: ScenarioKind::Tracking,
                variant: "x".into(),
                distance: DistanceProfile::Constant(4.0),
                reference: crate::scenario::Reference::Tracking,
                steps: 4,
                noise_std_c: 0.0,
                noise_seed: 0,
                plant: crate::plant::PlantModel::default(),
                limits: crate::limits::JetLimits::paper(),
                outputs: crate::signals::OutputSet::ts_tg(),
            },
            controller: "c",
            rows: vec![
                row(1.0, 38.0, 38.0, 3.0),
                row(2.0, 39.0, 38.0, 4.0),
                row(3.0, 43.5, 41.5, 1.0),
                row(4.0, 40.0, 40.0, 2.0),
            ],
            fallbacks: 0,
        };
        let m = metrics(&trace);
        assert!((m.ise - 5.0).abs() < 1e-12);
        assert!((m.rmse_c - (5.0f64 / 4.0).sqrt()).abs() < 1e-12);
        assert!((m.ju - (9.0 + 16.0 + 1.0 + 4.0 + 4.0 * 4.0)).abs() < 1e-12);
        assert_eq!(m.violations, 1);
        assert!((m.worst_violation_c - 1.0).abs() < 1e-12);
        assert_eq!(m.ts_max_c, 43.5);
        assert_eq!(m.measured_ts_over_run, 1);
        assert!(!m.breaks_a_bound, "one sample over the Ts bound is allowed");
        assert_eq!(m.step_ms_max, 4.0);
        assert_eq!(quantile(&[5.0, 1.0, 3.0, 2.0, 4.0], 0.99), 5.0);
        assert_eq!(quantile(&[5.0, 1.0, 3.0, 2.0, 4.0], 0.5), 3.0);
        assert_eq!(m.saturated_share, None);
    }

    /// On a jet that measures Ts alone, its simulated Tg is neither reported nor counted
    /// against Tg's bound; a saturating jet's share of samples pushed above its saturation
    /// power is counted at the commanded flow.
    #[test]
    fn a_ts_only_jet_counts_its_own_outputs_and_its_saturation() {
        let hot_gas = |t: f64, p: f64| TraceRow {
            tg_c: 120.0,
            ..row(t, 38.0, 38.0, p)
        };
        let mut spec = RunSpec::for_scenario(ScenarioKind::Tracking, false, 0).remove(0);
        spec.steps = 4;
        spec.plant.power_saturation = crate::plant::model::PowerSaturation {
            power_w: 3.0,
            slope_w_per_slm: 0.5,
            width_w: 0.1,
        };
        // At 2 slm the saturation power is 3 + 0.5 · (2 − 4) = 2 W.
        let rows = vec![
            hot_gas(1.0, 1.5),
            hot_gas(2.0, 2.5),
            hot_gas(3.0, 4.0),
            hot_gas(4.0, 1.9),
        ];
        let both = metrics(&RunTrace {
            spec: spec.clone(),
            controller: "c",
            rows: rows.clone(),
            fallbacks: 0,
        });
        assert_eq!((both.violations, both.tg_max_c), (4, 120.0));
        assert!(both.breaks_a_bound);
        assert_eq!(both.saturated_share, Some(0.5));
        spec.outputs = crate::signals::OutputSet::ts_only();
        let ts_only = metrics(&RunTrace {
            spec,
            controller: "c",
            rows,
            fallbacks: 0,
        });
        assert_eq!((ts_only.violations, ts_only.worst_violation_c), (0, 0.0));
        assert!(ts_only.tg_max_c.is_nan());
        assert!(!ts_only.breaks_a_bound);
    }
}
