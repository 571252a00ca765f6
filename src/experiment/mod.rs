//! The paper's experiments in lock-step simulation (no network, as fast as the controllers
//! compute): the closed loop, its trace and its indices.

pub mod floor;
pub mod metrics;
pub mod oracle;
pub mod report;
pub mod robustness;
pub mod suite;

use crate::control::{Controller, Objective, PastWindow, StepRequest, StepStatus};
use crate::plant::{
    DistanceProfile, MeasurementNoise, Plant, PlantModel, ThermalDose, SAMPLE_TIME_S,
};
use crate::scenario::{self, Reference};
use serde::Serialize;

/// The experiments of `shared/docs/scenarios.md`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScenarioKind {
    /// Ts tracking under the varying distance.
    Tracking,
    /// Ts tracking at fixed distances.
    DistanceSweep,
    /// Thermal dose delivery.
    Dose,
}

impl std::str::FromStr for ScenarioKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "tracking" => Ok(Self::Tracking),
            "distance-sweep" => Ok(Self::DistanceSweep),
            "dose" => Ok(Self::Dose),
            other => Err(format!(
                "unknown scenario {other:?} (tracking, distance-sweep, dose)"
            )),
        }
    }
}

/// One closed-loop run to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    /// The experiment.
    pub scenario: ScenarioKind,
    /// Label of the variant (`noise-free`, `noisy`, `d=4mm`, …).
    pub variant: String,
    /// Distance over time.
    pub distance: DistanceProfile,
    /// The Ts reference over time (unused by the dose objective).
    pub reference: Reference,
    /// Control steps (0.5 s each).
    pub steps: usize,
    /// Measurement noise σ, °C (0 for none).
    pub noise_std_c: f64,
    /// Seed of the noise.
    pub noise_seed: u64,
    /// The simulated jet (the built-in model unless a plant variant is given).
    pub plant: PlantModel,
    /// The jet's bounds (Table I unless its jet file says otherwise): what the controllers
    /// plan within and what the metrics count violations of.
    pub limits: crate::limits::JetLimits,
    /// The outputs the jet measures (Ts and Tg unless its jet file says otherwise): a bound
    /// on an output it does not measure is neither the oracle's nor counted by the metrics
    /// (a calibrated variant's simulated Tg means nothing).
    pub outputs: crate::signals::OutputSet,
}

impl RunSpec {
    /// The runs of a scenario: both noise variants, or one per fixed distance.
    pub fn for_scenario(scenario: ScenarioKind, noisy: bool, seed: u64) -> Vec<RunSpec> {
        let steps_of = |s: f64| (s / SAMPLE_TIME_S).round() as usize;
        let noise = |n: bool| if n { scenario::NOISE_STD_C } else { 0.0 };
        let variants = |label_free: &str| {
            let mut v = vec![(label_free.to_owned(), false)];
            if noisy {
                v.push(("noisy".to_owned(), true));
            }
            v
        };
        match scenario {
            ScenarioKind::Tracking | ScenarioKind::Dose => {
                let (distance, steps) = if scenario == ScenarioKind::Tracking {
                    (
                        scenario::tracking_distance(),
                        steps_of(scenario::TRACKING_DURATION_S),
                    )
                } else {
                    (
                        scenario::dose_distance(),
                        steps_of(scenario::DOSE_DURATION_S),
                    )
                };
                variants("noise-free")
                    .into_iter()
                    .map(|(variant, n)| RunSpec {
                        scenario,
                        variant,
                        distance: distance.clone(),
                        reference: Reference::Tracking,
                        steps,
                        noise_std_c: noise(n),
                        noise_seed: seed,
                        plant: PlantModel::default(),
                        limits: crate::limits::JetLimits::paper(),
                        outputs: crate::signals::OutputSet::ts_tg(),
                    })
                    .collect()
            }
            ScenarioKind::DistanceSweep => scenario::SWEEP_DISTANCES_MM
                .iter()
                .map(|&d| RunSpec {
                    scenario,
                    variant: format!("d={d}mm"),
                    distance: DistanceProfile::Constant(d),
                    reference: Reference::Tracking,
                    steps: steps_of(scenario::TRACKING_DURATION_S),
                    noise_std_c: 0.0,
                    noise_seed: seed,
                    plant: PlantModel::default(),
                    limits: crate::limits::JetLimits::paper(),
                    outputs: crate::signals::OutputSet::ts_tg(),
                })
                .collect(),
        }
    }

    /// Whether the run uses the dose objective.
    pub fn is_dose(&self) -> bool {
        self.scenario == ScenarioKind::Dose
    }
}

/// One sample of a closed-loop trace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TraceRow {
    /// Time at the end of the interval, s from the start of control.
    pub t_s: f64,
    /// Input applied over the interval.
    pub power_w: f64,
    /// Input applied over the interval.
    pub flow_slm: f64,
    /// Distance over the interval, mm.
    pub distance_mm: f64,
    /// True Ts at the end of the interval, °C.
    pub ts_c: f64,
    /// True Tg at the end of the interval, °C.
    pub tg_c: f64,
    /// Measured Ts (with noise), °C.
    pub ts_meas_c: f64,
    /// Measured Tg (with noise), °C.
    pub tg_meas_c: f64,
    /// The Ts reference at that time, °C (NaN in the dose experiment).
    pub ts_ref_c: f64,
    /// Dose delivered by the end of the interval, CEM43 min (true Ts).
    pub cem_min: f64,
    /// Time to compute the input, ms.
    pub step_ms: f64,
    /// SQP iterations.
    pub iterations: u32,
    /// How the step ended.
    pub status: StepStatus,
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct RunTrace {
    /// What was run.
    pub spec: RunSpec,
    /// The controller's name.
    pub controller: &'static str,
    /// One row per control step.
    pub rows: Vec<TraceRow>,
    /// Fallbacks used.
    pub fallbacks: u64,
}

/// Why a run could not finish.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The plant refused a step.
    #[error("plant: {0}")]
    Plant(#[from] crate::plant::PlantError),
    /// The controller refused a request.
    #[error("controller: {0}")]
    Control(#[from] crate::control::ControlError),
    /// Noise settings.
    #[error("invalid noise σ {0}")]
    Noise(f64),
}

/// Runs `controller` in closed loop on the simulated plant.
///
/// Before t = 0 the plant rests at the steady state of [`scenario::INITIAL_INPUT`] at d(0), and
/// that input is applied for T_ini samples to fill the past window; then each step the controller
/// sees the window, the reference (or dose) over its horizon and the last input.
pub fn run_closed_loop(
    controller: &mut dyn Controller,
    spec: &RunSpec,
) -> Result<RunTrace, RunError> {
    controller.reset();
    let t_ini = controller.t_ini();
    let n = controller.horizon();
    // The controller sees the outputs its model has (Ts only for a real jet's model).
    let outputs = controller.outputs().clone();
    let u0 = scenario::INITIAL_INPUT;
    let d0 = spec.distance.at(0.0);
    let mut plant = Plant::new(&spec.plant, u0, d0)?;
    let mut noise = MeasurementNoise::new(spec.noise_std_c, spec.noise_seed)
        .ok_or(RunError::Noise(spec.noise_std_c))?;
    // The question of each step, rewritten in place as the run goes.
    let mut request = StepRequest {
        past: PastWindow::with_capacity(t_ini, outputs.len()),
        objective: Objective::Tracking {
            ts_ref_c: Vec::with_capacity(n),
        },
        last_input: u0,
        distance_mm: d0,
        continues: false,
    };
    for _ in 0..t_ini {
        let y = plant.advance(u0, d0, SAMPLE_TIME_S)?;
        let y = noise.measure(y);
        request.past.push_plant_keeping(t_ini, &outputs, u0, y, d0);
    }
    let mut last = u0;
    let mut true_dose = ThermalDose::default();
    let mut measured_dose = ThermalDose::default();
    let mut rows = Vec::with_capacity(spec.steps);
    let mut fallbacks = 0;
    let mut ts_true_now = plant.outputs().ts_c;
    for k in 0..spec.steps {
        let t = k as f64 * SAMPLE_TIME_S;
        // The dose of interval k accrues at the Ts at its start (plant-model.md).
        true_dose.accumulate(ts_true_now, SAMPLE_TIME_S);
        let ts_meas_now = request.past.last_outputs().map_or(ts_true_now, |y| y[0]);
        measured_dose.accumulate(ts_meas_now, SAMPLE_TIME_S);
        if spec.is_dose() {
            request.objective = Objective::Dose {
                delivered_cem_min: measured_dose.cem_min(),
                target_cem_min: scenario::DOSE_TARGET_CEM_MIN,
            };
        } else {
            request
                .objective
                .set_tracking((1..=n).map(|i| spec.reference.at(t + i as f64 * SAMPLE_TIME_S)));
        }
        let d = spec.distance.at(t);
        request.last_input = last;
        request.distance_mm = d;
        request.continues = k > 0;
        let outcome = controller.step(&request)?;
        debug_assert!(spec.limits.inputs.contains(outcome.input));
        fallbacks = outcome.fallbacks;
        let y_true = plant.advance(outcome.input, d, SAMPLE_TIME_S)?;
        let y_meas = noise.measure(y_true);
        ts_true_now = y_true.ts_c;
        request
            .past
            .push_plant_keeping(t_ini, &outputs, outcome.input, y_meas, d);
        last = outcome.input;
        let t_end = t + SAMPLE_TIME_S;
        rows.push(TraceRow {
            t_s: t_end,
            power_w: outcome.input.power_w,
            flow_slm: outcome.input.flow_slm,
            distance_mm: d,
            ts_c: y_true.ts_c,
            tg_c: y_true.tg_c,
            ts_meas_c: y_meas.ts_c,
            tg_meas_c: y_meas.tg_c,
            ts_ref_c: if spec.is_dose() {
                f64::NAN
            } else {
                spec.reference.at(t_end)
            },
            cem_min: true_dose.cem_min(),
            step_ms: outcome.solve_time.as_secs_f64() * 1e3,
            iterations: outcome.iterations,
            status: outcome.status,
        });
    }
    Ok(RunTrace {
        spec: spec.clone(),
        controller: controller.name(),
        rows,
        fallbacks,
    })
}
