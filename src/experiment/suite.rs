//! The experiments' runs of the controllers: every controller of a list through the runs of a
//! scenario, and the step-time benchmark. The controllers come from [`crate::control::factory`].

use crate::control::config::{ControlConfig, ObjectiveKind};
use crate::control::factory::{build, training_data, ControllerKind, ControllerSources};
use crate::plant::PlantModel;

/// Runs every controller of `kinds` on every run of `scenario`, on the jet `plant`, and returns
/// the traces and their indices, in that order.
pub fn run_scenario(
    scenario: super::ScenarioKind,
    kinds: &[ControllerKind],
    noisy: bool,
    config: &ControlConfig,
    sources: &ControllerSources,
    plant: &PlantModel,
) -> anyhow::Result<(Vec<super::RunTrace>, Vec<super::metrics::RunMetrics>)> {
    let mut specs = super::RunSpec::for_scenario(scenario, noisy, 7);
    for spec in &mut specs {
        spec.plant = *plant;
    }
    run_specs(&specs, kinds, config, sources)
}

/// Runs every controller of `kinds` on every run of `specs` (all tracking or all dose), and
/// returns the traces and their indices, in that order.
pub fn run_specs(
    specs: &[super::RunSpec],
    kinds: &[ControllerKind],
    config: &ControlConfig,
    sources: &ControllerSources,
) -> anyhow::Result<(Vec<super::RunTrace>, Vec<super::metrics::RunMetrics>)> {
    let dose = specs.first().is_some_and(super::RunSpec::is_dose);
    anyhow::ensure!(
        specs.iter().all(|s| s.is_dose() == dose),
        "runs of the dose objective and of tracking cannot share controllers"
    );
    let objective = if dose {
        ObjectiveKind::Dose
    } else {
        ObjectiveKind::Tracking
    };
    // The controllers plan within the jet's bounds, the runs' own.
    let limits = specs
        .first()
        .map_or_else(crate::limits::JetLimits::paper, |s| s.limits);
    anyhow::ensure!(
        specs.iter().all(|s| s.limits == limits),
        "runs of jets with other bounds cannot share controllers"
    );
    let config = &ControlConfig {
        limits,
        ..config.clone()
    };
    let train = training_data(&sources.data)?;
    let mut traces = Vec::new();
    let mut metrics = Vec::new();
    for &kind in kinds {
        let mut controller = build(kind, objective, config, sources, Some(&train))?;
        for spec in specs {
            let trace = super::run_closed_loop(controller.as_mut(), spec)?;
            let m = super::metrics::metrics(&trace);
            tracing::info!(
                controller = kind.name(),
                variant = %spec.variant,
                rmse_c = m.rmse_c,
                step_ms_p99 = m.step_ms_p99,
                "run finished"
            );
            traces.push(trace);
            metrics.push(m);
        }
    }
    Ok((traces, metrics))
}

/// Times `runs` runs of `spec` after a warm-up run.
fn time_runs(
    controller: &mut dyn crate::control::Controller,
    spec: &super::RunSpec,
    runs: usize,
    kind: ControllerKind,
    mode: &'static str,
    run: &'static str,
) -> anyhow::Result<StepTimes> {
    use super::metrics::quantile;
    super::run_closed_loop(controller, spec)?;
    let mut times = Vec::new();
    let (mut iterations, mut iterations_max, mut not_converged) = (0u64, 0, 0);
    let mut rmse_c = f64::NAN;
    for _ in 0..runs.max(1) {
        let trace = super::run_closed_loop(controller, spec)?;
        for r in &trace.rows {
            times.push(r.step_ms);
            iterations += u64::from(r.iterations);
            iterations_max = iterations_max.max(r.iterations);
            not_converged += usize::from(r.status != crate::control::StepStatus::Converged);
        }
        rmse_c = super::metrics::metrics(&trace).rmse_c;
    }
    Ok(StepTimes {
        controller: kind.name(),
        mode,
        run,
        steps: times.len(),
        mean_ms: times.iter().sum::<f64>() / times.len() as f64,
        p50_ms: quantile(&times, 0.5),
        p90_ms: quantile(&times, 0.9),
        p99_ms: quantile(&times, 0.99),
        max_ms: quantile(&times, 1.0),
        iterations_mean: iterations as f64 / times.len() as f64,
        iterations_max,
        not_converged,
        rmse_c,
    })
}

/// The step-reference run of the benchmark: the `tracking` run's distance with the reference
/// jumping 2 and 3 °C. Its steps are where the SQP iterates most (the reference enters the
/// 10-sample preview and the soft Ts bound becomes active), so they make the latency tail.
pub const BENCH_STEP_REFERENCE: &str = "0:38,25:40,50:37,75:41,100:38";

/// The distribution of one controller's step time over closed-loop runs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StepTimes {
    /// Controller name.
    pub controller: &'static str,
    /// How the SQP ran: `converged` (the configuration's iteration cap and tolerances) or
    /// `rti` (the real-time iteration, `sqp.real_time_iteration`: one QP per sample, its step
    /// in full; for the neural controllers).
    pub mode: &'static str,
    /// The run timed: `tracking` or `steps` ([`BENCH_STEP_REFERENCE`]).
    pub run: &'static str,
    /// Steps timed.
    pub steps: usize,
    /// Mean, ms.
    pub mean_ms: f64,
    /// Median, ms.
    pub p50_ms: f64,
    /// 90th percentile, ms.
    pub p90_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
    /// Largest, ms.
    pub max_ms: f64,
    /// Mean SQP iterations.
    pub iterations_mean: f64,
    /// Most SQP iterations in one step.
    pub iterations_max: u32,
    /// Steps that did not converge (iteration or time cap, fallback).
    pub not_converged: usize,
    /// RMSE of the true Ts against the reference in the last timed run, °C: what the mode
    /// costs the closed loop (the runs are noise-free, so every one is the same).
    pub rmse_c: f64,
}

/// Times every control step of `runs` noise-free runs per controller and per run kind (the
/// `tracking` run given, and the same with [`BENCH_STEP_REFERENCE`] where that reference lies
/// within the run's Ts bounds and the run tracks the scenario's own), after one warm-up run
/// that is not counted. The neural controllers are timed twice: with the configuration's SQP
/// (`converged`) and with the real-time iteration (`rti`, `sqp.real_time_iteration`: one QP
/// per sample, its step in full), whose tracking error the table shows beside it.
pub fn bench_steps(
    kinds: &[ControllerKind],
    runs: usize,
    config: &ControlConfig,
    sources: &ControllerSources,
    tracking: &super::RunSpec,
) -> anyhow::Result<Vec<StepTimes>> {
    // The controllers plan within the jet's bounds, the run's own (as `run_specs`).
    let config = &ControlConfig {
        limits: tracking.limits,
        ..config.clone()
    };
    let train = training_data(&sources.data)?;
    let scenario = super::RunSpec::for_scenario(super::ScenarioKind::Tracking, false, 7).remove(0);
    let step_reference: crate::scenario::Reference =
        BENCH_STEP_REFERENCE.parse().map_err(anyhow::Error::msg)?;
    let steps = (tracking.reference == scenario.reference
        && step_reference
            .check_within(tracking.limits.outputs.ts_c)
            .is_ok())
    .then(|| super::RunSpec {
        variant: "steps".into(),
        reference: step_reference,
        ..tracking.clone()
    });
    let mut table = Vec::new();
    for &kind in kinds {
        let iterating = matches!(kind, ControllerKind::Npv | ControllerKind::Neural);
        let rti = ControlConfig {
            sqp: crate::control::config::SqpSettings {
                real_time_iteration: true,
                ..config.sqp.clone()
            },
            ..config.clone()
        };
        let modes: &[(&'static str, &ControlConfig)] = if iterating {
            &[("converged", config), ("rti", &rti)]
        } else {
            &[("converged", config)]
        };
        for &(mode, config) in modes {
            let mut controller =
                build(kind, ObjectiveKind::Tracking, config, sources, Some(&train))?;
            let runs_of =
                std::iter::once(("tracking", tracking)).chain(steps.as_ref().map(|s| ("steps", s)));
            for (run, spec) in runs_of {
                table.push(time_runs(controller.as_mut(), spec, runs, kind, mode, run)?);
            }
        }
    }
    Ok(table)
}
