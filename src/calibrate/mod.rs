//! A plant variant calibrated to a recording (`appj calibrate`): the constants of the model
//! that shape Ts, and what a real jet adds to it (a slow bulk mode, a dead time, a power
//! saturation, an offset), fitted by the free-run simulation error of Ts.
//!
//! The simulation is the plant itself ([`Plant`]), so the variant written out behaves in
//! `plant-node run --plant` as it did in the fit. It runs open loop on the recorded inputs and
//! distance, from the first sample of each run of the recording on: a break of the series, and
//! samples with the jet off (power or flow at or below [`JET_OFF_BELOW`]; the model divides by
//! the flow), end a run, and the next run starts again from its first measured Ts. Such
//! samples are left out of the fit and the scores, so a recording that starts with the jet off
//! is fitted from its ignition on. A run starts with the plant at rest at the measured Ts
//! ([`Plant::resting_at`]: every state's rise over the ambient that of the steady state of the
//! first inputs, scaled to the Ts measured), so a jet just lit starts with a cold bulk.
//!
//! What is fitted ([`Knob`]), each in a transform that keeps the variant valid (logarithms of
//! the positive constants, the others clamped to their ranges):
//! - the fast path: `Mw`, the source model's own calibration constant, as the gain of the gas
//!   heating (the gas's rise goes as η/Mw; at one distance η and Mw are one gain, and the lab's
//!   jet needs more gain than η ≤ 1 allows); `k_s`, the surface's loss, which sets how much of
//!   the gas's rise reaches the surface and so how Ts falls with the flow; `rho_s`, the
//!   surface's heat capacity, its time constant. `eta_gain`, the η law's growth with the
//!   distance, too when the recording's distance moves by 0.5 mm or more;
//! - the slow modes: `bulk_tau_s`, `bulk_k_per_w`, `bulk_flow_exponent` and the holder's
//!   `holder_tau_s`, `holder_k_per_w`, `holder_flow_exponent`;
//! - the power saturation: `power_sat_w`, `power_sat_slope_w_per_slm`, `power_sat_width_w`;
//! - the offset `ts_offset_c`;
//! - the dead time, by trying each whole number of samples in a range (0–3) and keeping the
//!   one of least error.
//!
//! The least squares are Levenberg–Marquardt (the `levenberg-marquardt` crate) on the residuals
//! `Ts_sim − Ts` of the fit part, with a forward-difference Jacobian (a column costs one more
//! simulation). The recording's last part (30 % by default) is held out: it is scored by the
//! same simulation continued from the fit part (the free run of the whole recording, which uses
//! no measurement after the first), and also started afresh at its first sample.
//!
//! Only `y[k][0]` (Ts) of a series is read: a jet need not measure Tg.

use crate::data::TimeSeries;
use crate::plant::{Inputs, Plant, PlantError, PlantModel};
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned};
use serde::Serialize;
use std::ops::Range;
use std::time::Instant;

#[cfg(test)]
pub(crate) mod tests;

/// A sample whose power (W) or flow (slm) is at or below this has the jet off: it is no part
/// of a simulated run.
pub const JET_OFF_BELOW: f64 = 0.05;

/// The fewest samples a fit part must score, and the held-out part too: fewer do not fix a
/// dozen constants and time constants of tens of seconds and minutes.
pub const MIN_SCORED_SAMPLES: usize = 100;

/// The recording's distance must move by this much (mm) for the η law's slope to be fitted.
pub const DISTANCE_SPAN_FOR_ETA_MM: f64 = 0.5;

/// Why a calibration could not be made.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// A setting out of range.
    #[error("calibrate: {0}")]
    Settings(String),
    /// The recording holds too little to fit to.
    #[error("calibrate: {0}")]
    TooShort(String),
    /// The plant refused a simulation (an input or distance it cannot take).
    #[error("calibrate: simulating the recording: {0}")]
    Plant(#[from] PlantError),
}

/// What a calibration fits and how much of the recording it holds out.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationSettings {
    /// The last fraction of the recording held out of the fit, in (0, 0.9].
    pub held_out: f64,
    /// The dead times tried, in whole samples.
    pub dead_samples: Range<usize>,
    /// Samples left out at the start of the recording (before the jet was lit, say).
    pub skip: usize,
    /// The model whose constants the fit starts from and keeps where it does not fit them.
    pub start: PlantModel,
    /// Largest number of the optimiser's steps per dead time (each simulates the fit part
    /// once, and once more per fitted knob for its Jacobian).
    pub max_iterations: usize,
}

impl Default for CalibrationSettings {
    fn default() -> Self {
        Self {
            held_out: 0.3,
            dead_samples: 0..4,
            skip: 0,
            start: PlantModel::default(),
            max_iterations: 100,
        }
    }
}

/// A constant the calibration fits: one key of a plant file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Knob {
    /// `Mw`, kg/mol: the gain of the gas heating (the gas's rise goes as η/Mw).
    GasGain,
    /// `k_s`, W/(m K): the surface's conduction loss.
    SurfaceLoss,
    /// `rho_s`, kg/m³: the surface's heat capacity (its time constant).
    SurfaceCapacity,
    /// `eta_gain`: the η law's growth per 4 mm of distance.
    EtaSlope,
    /// `bulk_tau_s`, s.
    BulkTau,
    /// `bulk_k_per_w`, K/W.
    BulkGain,
    /// `bulk_flow_exponent`.
    BulkFlowExponent,
    /// `holder_tau_s`, s.
    HolderTau,
    /// `holder_k_per_w`, K/W.
    HolderGain,
    /// `holder_flow_exponent`.
    HolderFlowExponent,
    /// `power_sat_w`, W.
    SatPower,
    /// `power_sat_slope_w_per_slm`, W/slm.
    SatSlope,
    /// `power_sat_width_w`, W.
    SatWidth,
    /// `ts_offset_c`, °C.
    Offset,
}

impl Knob {
    /// The knobs fitted when the distance does not move (all but the η slope), in the order
    /// of the parameter vector.
    pub const AT_ONE_DISTANCE: [Knob; 13] = [
        Knob::GasGain,
        Knob::SurfaceLoss,
        Knob::SurfaceCapacity,
        Knob::BulkTau,
        Knob::BulkGain,
        Knob::BulkFlowExponent,
        Knob::HolderTau,
        Knob::HolderGain,
        Knob::HolderFlowExponent,
        Knob::SatPower,
        Knob::SatSlope,
        Knob::SatWidth,
        Knob::Offset,
    ];

    /// The plant file's key.
    pub fn key(self) -> &'static str {
        match self {
            Knob::GasGain => "Mw",
            Knob::SurfaceLoss => "k_s",
            Knob::SurfaceCapacity => "rho_s",
            Knob::EtaSlope => "eta_gain",
            Knob::BulkTau => "bulk_tau_s",
            Knob::BulkGain => "bulk_k_per_w",
            Knob::BulkFlowExponent => "bulk_flow_exponent",
            Knob::HolderTau => "holder_tau_s",
            Knob::HolderGain => "holder_k_per_w",
            Knob::HolderFlowExponent => "holder_flow_exponent",
            Knob::SatPower => "power_sat_w",
            Knob::SatSlope => "power_sat_slope_w_per_slm",
            Knob::SatWidth => "power_sat_width_w",
            Knob::Offset => "ts_offset_c",
        }
    }

    /// The knob's value in `m`.
    pub fn get(self, m: &PlantModel) -> f64 {
        match self {
            Knob::GasGain => m.constants.Mw,
            Knob::SurfaceLoss => m.constants.k_s,
            Knob::SurfaceCapacity => m.constants.rho_s,
            Knob::EtaSlope => m.constants.eta_gain,
            Knob::BulkTau => m.bulk.tau_s,
            Knob::BulkGain => m.bulk.k_per_w,
            Knob::BulkFlowExponent => m.bulk.flow_exponent,
            Knob::HolderTau => m.holder.tau_s,
            Knob::HolderGain => m.holder.k_per_w,
            Knob::HolderFlowExponent => m.holder.flow_exponent,
            Knob::SatPower => m.power_saturation.power_w,
            Knob::SatSlope => m.power_saturation.slope_w_per_slm,
            Knob::SatWidth => m.power_saturation.width_w,
            Knob::Offset => m.ts_offset_c,
        }
    }

    /// Sets the knob in `m`, clamped to the range that keeps `m` valid (given the knobs set
    /// before it: the saturation's slope depends on its power).
    fn set(self, m: &mut PlantModel, v: f64) {
        let (lo, hi) = self.range(m);
        let v = v.clamp(lo, hi);
        match self {
            Knob::GasGain => m.constants.Mw = v,
            Knob::SurfaceLoss => m.constants.k_s = v,
            Knob::SurfaceCapacity => m.constants.rho_s = v,
            Knob::EtaSlope => m.constants.eta_gain = v,
            Knob::BulkTau => m.bulk.tau_s = v,
            Knob::BulkGain => m.bulk.k_per_w = v,
            Knob::BulkFlowExponent => m.bulk.flow_exponent = v,
            Knob::HolderTau => m.holder.tau_s = v,
            Knob::HolderGain => m.holder.k_per_w = v,
            Knob::HolderFlowExponent => m.holder.flow_exponent = v,
            Knob::SatPower => m.power_saturation.power_w = v,
            Knob::SatSlope => m.power_saturation.slope_w_per_slm = v,
            Knob::SatWidth => m.power_saturation.width_w = v,
            Knob::Offset => m.ts_offset_c = v,
        }
    }

    /// The values a valid variant may take (inside [`PlantModel::validate`]'s ranges).
    fn range(self, m: &PlantModel) -> (f64, f64) {
        match self {
            Knob::GasGain => (1e-5, 0.1),
            Knob::SurfaceLoss => (1e-3, 1e3),
            Knob::SurfaceCapacity => (1.0, 1e6),
            // η ≤ 1 at 7 mm.
            Knob::EtaSlope => (0.0, (1.0 - m.constants.eta_base) * 4.0 / 7.0 * 0.999),
            Knob::BulkTau => (0.5, 3600.0),
            Knob::BulkGain => (1e-4, 100.0),
            Knob::BulkFlowExponent => (-3.0, 3.0),
            Knob::HolderTau => (5.0, 36_000.0),
            Knob::HolderGain => (1e-4, 100.0),
            Knob::HolderFlowExponent => (-3.0, 3.0),
            Knob::SatPower => (0.05, 100.0),
            // The saturation power stays > 0 over 0–10 slm.
            Knob::SatSlope => {
                let p = m.power_saturation.power_w;
                (-p / 6.0 * 0.99, p / 4.0 * 0.99)
            }
            Knob::SatWidth => (1e-3, 10.0),
            Knob::Offset => (-50.0, 50.0),
        }
    }

    /// Whether the fit moves the knob's logarithm (a positive constant) or the value itself.
    fn logarithmic(self) -> bool {
        !matches!(
            self,
            Knob::EtaSlope
                | Knob::BulkFlowExponent
                | Knob::HolderFlowExponent
                | Knob::SatSlope
                | Knob::Offset
        )
    }
}

/// A free-run score over some samples of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Score {
    /// Samples scored (the first sample of each run is where the simulation starts, not a
    /// prediction, and is not scored).
    pub samples: usize,
    /// Root-mean-square error of the simulated Ts, °C.
    pub rmse_c: f64,
    /// Best-fit ratio, %: `100 (1 − ‖y − ŷ‖ / ‖y − mean(y)‖)`.
    pub bfr_percent: f64,
}

/// A simulation of a recording: Ts and the delivered power per sample (NaN where the jet is
/// off or the sample lies outside the simulated range), and which samples are predictions.
#[derive(Debug, Clone, PartialEq)]
pub struct Simulation {
    /// Simulated Ts per sample of the series, °C.
    pub ts_c: Vec<f64>,
    /// The power the simulated jet received per sample (after its dead time and saturation),
    /// W.
    pub delivered_w: Vec<f64>,
    /// Whether sample k is a prediction (simulated and not the first sample of a run).
    pub scored: Vec<bool>,
}

impl Simulation {
    /// The free-run score over the samples of `range` that are predictions.
    pub fn score(&self, ts: &TimeSeries, range: Range<usize>) -> Score {
        let ks: Vec<usize> = range.filter(|&k| self.scored[k]).collect();
        let n = ks.len();
        if n == 0 {
            return Score {
                samples: 0,
                rmse_c: f64::NAN,
                bfr_percent: f64::NAN,
            };
        }
        let measured: Vec<f64> = ks.iter().map(|&k| ts.y[k][0]).collect();
        let simulated: Vec<f64> = ks.iter().map(|&k| self.ts_c[k]).collect();
        let err: f64 = measured
            .iter()
            .zip(&simulated)
            .map(|(y, s)| (y - s).powi(2))
            .sum();
        Score {
            samples: n,
            rmse_c: (err / n as f64).sqrt(),
            bfr_percent: crate::nn::metrics::fit_rate_percent(&measured, &simulated),
        }
    }
}

/// The runs of `range` that the plant can simulate: split at the series' breaks and at
/// samples with the jet off (which belong to no run), each of at least two samples.
pub fn runs(ts: &TimeSeries, range: Range<usize>) -> Vec<Range<usize>> {
    let on = |k: usize| ts.u[k][0] > JET_OFF_BELOW && ts.u[k][1] > JET_OFF_BELOW;
    let mut out = Vec::new();
    let mut start = None;
    for k in range.clone() {
        let breaks_here = ts.breaks.binary_search(&k).is_ok();
        if let Some(s) = start {
            if !on(k) || breaks_here {
                out.push(s..k);
                start = None;
            }
        }
        if start.is_none() && on(k) {
            start = Some(k);
        }
    }
    if let Some(s) = start {
        out.push(s..range.end);
    }
    out.retain(|r| r.len() >= 2);
    out
}

/// Simulates `model` on the recording's inputs and distance over `range`, run by run (see
/// [`runs`]): each run starts at rest at its first measured Ts and goes open loop from there.
pub fn simulate(
    model: &PlantModel,
    ts: &TimeSeries,
    range: Range<usize>,
) -> Result<Simulation, PlantError> {
    let n = ts.len();
    let mut sim = Simulation {
        ts_c: vec![f64::NAN; n],
        delivered_w: vec![f64::NAN; n],
        scored: vec![false; n],
    };
    let dt = ts.meta.sample_time_s;
    let input = |k: usize| Inputs {
        power_w: ts.u[k][0],
        flow_slm: ts.u[k][1],
    };
    for run in runs(ts, range) {
        let first = run.start;
        let mut plant = Plant::resting_at(model, input(first), ts.d[first], ts.y[first][0])?;
        sim.ts_c[first] = plant.outputs().ts_c;
        sim.delivered_w[first] = plant.delivered().power_w;
        for k in run.start + 1..run.end {
            sim.ts_c[k] = plant.advance(input(k), ts.d[k], dt)?.ts_c;
            sim.delivered_w[k] = plant.delivered().power_w;
            sim.scored[k] = true;
        }
    }
    Ok(sim)
}

/// The result of a calibration.
#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    /// The calibrated variant (its dead time included).
    #[serde(serialize_with = "model_table")]
    pub model: PlantModel,
    /// The dead time chosen, samples.
    pub dead_samples: usize,
    /// The fit part's samples (after the skipped ones).
    pub fit_range: Range<usize>,
    /// The held-out samples (the recording's end).
    pub held_out_range: Range<usize>,
    /// The knobs fitted, with their values.
    pub fitted: Vec<(&'static str, f64)>,
    /// The free-run score on the fit part.
    pub fit: Score,
    /// The free-run score on the held-out part, the simulation continued from the fit part.
    pub held_out: Score,
    /// The free-run score on the held-out part, the simulation started at its first sample.
    pub held_out_restarted: Score,
    /// Each dead time tried (samples) with the fit part's RMSE it reached, °C.
    pub dead_time_trials: Vec<(usize, f64)>,
    /// The optimiser's verdict for the chosen dead time.
    pub termination: String,
    /// Simulations of the fit part run, over all dead times.
    pub simulations: usize,
    /// Wall time of the fit, s.
    pub seconds: f64,
}

fn model_table<S: serde::Serializer>(m: &PlantModel, s: S) -> Result<S::Ok, S::Error> {
    m.to_json().serialize(s)
}

/// The least-squares problem of one dead time: the free-run residuals of the fit part as a
/// function of the knobs' (transformed) values.
struct Problem<'a> {
    ts: &'a TimeSeries,
    range: Range<usize>,
    base: PlantModel,
    knobs: Vec<Knob>,
    theta: DVector<f64>,
    residuals: Option<DVector<f64>>,
    /// Simulations run (a cell: the trait computes the Jacobian through `&self`).
    simulations: std::cell::Cell<usize>,
}

/// The forward-difference step of the Jacobian, in the transformed parameters (0.1 % of a
/// logarithmic knob): large against the integrator's error (1e-4 K per step, which moves with
/// the step sizes it picks), small against the curvature.
const JACOBIAN_STEP: f64 = 1e-3;

impl Problem<'_> {
    fn model(&self, theta: &DVector<f64>) -> PlantModel {
        let mut m = self.base;
        for (knob, &t) in self.knobs.iter().zip(theta.iter()) {
            knob.set(&mut m, if knob.logarithmic() { t.exp() } else { t });
        }
        m
    }

    fn theta_of(knobs: &[Knob], m: &PlantModel) -> DVector<f64> {
        DVector::from_iterator(
            knobs.len(),
            knobs.iter().map(|k| {
                let v = k.get(m);
                if k.logarithmic() {
                    v.ln()
                } else {
                    v
                }
            }),
        )
    }

    fn residuals_at(&self, theta: &DVector<f64>) -> Option<DVector<f64>> {
        self.simulations.set(self.simulations.get() + 1);
        let m = self.model(theta);
        let sim = simulate(&m, self.ts, self.range.clone()).ok()?;
        let r: Vec<f64> = self
            .range
            .clone()
            .filter(|&k| sim.scored[k])
            .map(|k| sim.ts_c[k] - self.ts.y[k][0])
            .collect();
        r.iter()
            .all(|v| v.is_finite())
            .then(|| DVector::from_vec(r))
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.theta = x.clone();
        self.residuals = self.residuals_at(x);
    }

    fn params(&self) -> DVector<f64> {
        self.theta.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        self.residuals.clone()
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let r0 = self.residuals.as_ref()?;
        let mut jac = DMatrix::zeros(r0.len(), self.theta.len());
        for j in 0..self.theta.len() {
            let mut t = self.theta.clone();
            t[j] += JACOBIAN_STEP;
            let r = self.residuals_at(&t)?;
            jac.set_column(j, &((r - r0) / JACOBIAN_STEP));
        }
        Some(jac)
    }
}

/// The fit part and the held-out part of a recording of `n` samples.
fn split(n: usize, settings: &CalibrationSettings) -> (Range<usize>, Range<usize>) {
    let start = settings.skip.min(n);
    let held = ((n - start) as f64 * settings.held_out).round() as usize;
    let cut = n - held;
    (start..cut, cut..n)
}

/// The model the fit starts from: `start` with the bulk mode, the saturation and the offset
/// on at first guesses read off the recording (the saturation at the upper quartile of the
/// powers commanded, so that its gradient is not zero; the bulk carrying about half of the
/// gain), then the gains scaled together by the best of a few factors.
fn first_guess(
    ts: &TimeSeries,
    fit: Range<usize>,
    start: &PlantModel,
    dead_samples: usize,
) -> Result<PlantModel, PlantError> {
    let mut powers: Vec<f64> = runs(ts, fit.clone())
        .into_iter()
        .flatten()
        .map(|k| ts.u[k][0])
        .collect();
    powers.sort_by(f64::total_cmp);
    let mut flows: Vec<f64> = runs(ts, fit.clone())
        .into_iter()
        .flatten()
        .map(|k| ts.u[k][1])
        .collect();
    flows.sort_by(f64::total_cmp);
    let median = |v: &[f64]| v[v.len() / 2];
    let (p, q) = (median(&powers), median(&flows));
    let mut distances = ts.d[fit.clone()].to_vec();
    distances.sort_by(f64::total_cmp);
    let d = median(&distances);
    let mut m = *start;
    m.dead_time_s = dead_samples as f64 * ts.meta.sample_time_s;
    m.power_saturation.power_w = powers[powers.len() * 3 / 4].max(0.1);
    m.power_saturation.slope_w_per_slm = 0.0;
    m.power_saturation.width_w = 0.2;
    // The bulk's gain that gives it half of the steady rise at the median input.
    let u = Inputs {
        power_w: p,
        flow_slm: q,
    };
    let c = crate::plant::model::Coefficients::new(&m.constants, u, d);
    let surface_share = c.b_gs / (c.b_gs + c.b_loss);
    let gas_rise = c.equilibrium()[0] - m.constants.T_inf;
    // Three quarters of it in the bulk (30 s), a quarter in the holder (5 min).
    let slow_k_per_w = surface_share * gas_rise / ((1.0 - surface_share) * p);
    m.bulk.tau_s = 30.0;
    m.bulk.flow_exponent = 0.0;
    m.bulk.k_per_w = (0.75 * slow_k_per_w).clamp(0.01, 50.0);
    m.holder.tau_s = 300.0;
    m.holder.flow_exponent = 0.0;
    m.holder.k_per_w = (0.25 * slow_k_per_w).clamp(0.01, 50.0);
    m.ts_offset_c = 0.0;
    // One overall gain: Mw down and the bulk's gain up by the same factor; the offset that
    // centres the error with each.
    let y_mean = {
        let ks: Vec<usize> = runs(ts, fit.clone()).into_iter().flatten().collect();
        ks.iter().map(|&k| ts.y[k][0]).sum::<f64>() / ks.len() as f64
    };
    let mut best = (f64::INFINITY, m);
    for g in [0.5, 1.0, 2.0, 4.0, 8.0] {
        let mut t = m;
        Knob::GasGain.set(&mut t, m.constants.Mw / g);
        Knob::BulkGain.set(&mut t, m.bulk.k_per_w * g);
        Knob::HolderGain.set(&mut t, m.holder.k_per_w * g);
        let sim = simulate(&t, ts, fit.clone())?;
        let ks: Vec<usize> = fit.clone().filter(|&k| sim.scored[k]).collect();
        let sim_mean = ks.iter().map(|&k| sim.ts_c[k]).sum::<f64>() / ks.len() as f64;
        Knob::Offset.set(&mut t, y_mean - sim_mean);
        let sim = simulate(&t, ts, fit.clone())?;
        let sse: f64 = ks.iter().map(|&k| (sim.ts_c[k] - ts.y[k][0]).powi(2)).sum();
        if sse < best.0 {
            best = (sse, t);
        }
    }
    Ok(best.1)
}

/// Fits a plant variant to the recording `ts` (see the module documentation).
pub fn calibrate(
    ts: &TimeSeries,
    settings: &CalibrationSettings,
) -> Result<Calibration, CalibrateError> {
    let started = Instant::now();
    if !(settings.held_out > 0.0 && settings.held_out <= 0.9) {
        return Err(CalibrateError::Settings(format!(
            "the held-out fraction must be in (0, 0.9], not {}",
            settings.held_out
        )));
    }
    if settings.dead_samples.is_empty() {
        return Err(CalibrateError::Settings("no dead time to try".into()));
    }
    let (fit_range, held_range) = split(ts.len(), settings);
    let count = |r: Range<usize>| -> usize { runs(ts, r).iter().map(|r| r.len() - 1).sum() };
    let (n_fit, n_held) = (count(fit_range.clone()), count(held_range.clone()));
    if n_fit < MIN_SCORED_SAMPLES || n_held < MIN_SCORED_SAMPLES {
        return Err(CalibrateError::TooShort(format!(
            "the recording has {} samples ({} skipped); with the jet on, {n_fit} fall in the fit \
             part and {n_held} in the held-out part (after the first of each run), and each \
             part needs at least {MIN_SCORED_SAMPLES}",
            ts.len(),
            settings.skip
        )));
    }
    let d_fit = &ts.d[fit_range.clone()];
    let d_span = d_fit.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b))
        - d_fit.iter().fold(f64::INFINITY, |a, &b| a.min(b));
    let mut knobs = Knob::AT_ONE_DISTANCE.to_vec();
    if d_span >= DISTANCE_SPAN_FOR_ETA_MM {
        knobs.insert(3, Knob::EtaSlope);
    }
    // The middle of the dead times first, then the others from its result.
    let tries: Vec<usize> = settings.dead_samples.clone().collect();
    let first = tries[(tries.len() - 1) / 2];
    let mut order = vec![first];
    order.extend(tries.iter().copied().filter(|&n| n != first));
    let mut simulations = 0;
    let mut trials = Vec::new();
    let mut best: Option<(f64, usize, PlantModel, String)> = None;
    let mut warm: Option<PlantModel> = None;
    for &dead in &order {
        let start = match warm {
            Some(m) => PlantModel {
                dead_time_s: dead as f64 * ts.meta.sample_time_s,
                ..m
            },
            None => {
                simulations += 10;
                first_guess(ts, fit_range.clone(), &settings.start, dead)?
            }
        };
        let mut problem = Problem {
            ts,
            range: fit_range.clone(),
            base: start,
            theta: Problem::theta_of(&knobs, &start),
            knobs: knobs.clone(),
            residuals: None,
            simulations: std::cell::Cell::new(0),
        };
        let theta0 = problem.theta.clone();
        problem.set_params(&theta0);
        // The crate's patience counts residual evaluations, in units of (knobs + 1).
        let patience = settings.max_iterations.div_ceil(knobs.len() + 1).max(1);
        let (problem, report) = LevenbergMarquardt::new()
            .with_ftol(1e-7)
            .with_xtol(1e-7)
            .with_patience(patience)
            .minimize(problem);
        simulations += problem.simulations.get();
        let model = problem.model(&problem.theta);
        let sim = simulate(&model, ts, fit_range.clone())?;
        let rmse = sim.score(ts, fit_range.clone()).rmse_c;
        trials.push((dead, rmse));
        tracing::debug!(dead, rmse, ?report.termination, "calibrate: dead time tried");
        if warm.is_none() {
            warm = Some(model);
        }
        if best.as_ref().is_none_or(|b| rmse < b.0) {
            best = Some((rmse, dead, model, format!("{:?}", report.termination)));
        }
    }
    trials.sort_by_key(|t| t.0);
    let (_, dead_samples, model, termination) = best.expect("at least one dead time was tried");
    let whole = simulate(&model, ts, fit_range.start..ts.len())?;
    let restarted = simulate(&model, ts, held_range.clone())?;
    Ok(Calibration {
        fitted: knobs.iter().map(|k| (k.key(), k.get(&model))).collect(),
        model,
        dead_samples,
        fit: whole.score(ts, fit_range.clone()),
        held_out: whole.score(ts, held_range.clone()),
        held_out_restarted: restarted.score(ts, held_range.clone()),
        fit_range,
        held_out_range: held_range,
        dead_time_trials: trials,
        termination,
        simulations,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The plant file of a calibration: a comment header on its source and fit (`header` lines,
/// then the figures), every key that differs from the built-in model, then the jet's own keys
/// from `recording` ([`jet_keys`]).
pub fn variant_toml(cal: &Calibration, header: &[String], recording: &TimeSeries) -> String {
    let mut out = String::new();
    for line in header {
        out.push_str(&format!("# {line}\n"));
    }
    let fitted: Vec<String> = cal.fitted.iter().map(|(k, _)| (*k).to_owned()).collect();
    out.push_str(&format!(
        "# Fitted by the free-run error of Ts (Levenberg-Marquardt): {}; the dead time, {} \
         sample(s), of 0-3 tried.\n",
        fitted.join(", "),
        cal.dead_samples
    ));
    out.push_str(&format!(
        "# Fit part (samples {}-{}): RMSE {:.3} °C, BFR {:.1} %. Held-out (samples {}-{}): \
         RMSE {:.3} °C, BFR {:.1} % continued from the fit part, {:.3} °C and {:.1} % started \
         afresh.\n",
        cal.fit_range.start,
        cal.fit_range.end - 1,
        cal.fit.rmse_c,
        cal.fit.bfr_percent,
        cal.held_out_range.start,
        cal.held_out_range.end - 1,
        cal.held_out.rmse_c,
        cal.held_out.bfr_percent,
        cal.held_out_restarted.rmse_c,
        cal.held_out_restarted.bfr_percent,
    ));
    out.push_str("# Keys not named here are the built-in model's (configs/plants/default.toml).\n");
    // The table in its own order (the model's file layout), the keys that differ only.
    let ours = toml::to_string(&cal.model).expect("plain numbers serialise");
    let builtin = toml::to_string(&PlantModel::default()).expect("plain numbers serialise");
    for line in ours.lines() {
        if !builtin.lines().any(|b| b == line) {
            out.push_str(line);
            out.push('\n');
        }
    }
    out.push_str(&jet_keys(recording));
    out
}

/// The jet keys (`crate::jet`) a variant calibrated to `ts` needs: the outputs the recording
/// measures (so a jet without a Tg sensor reports none, rather than the model's meaningless
/// simulated Tg), and input bounds of the range the recording held with the jet on (the
/// constants are fitted there and nowhere else). The Ts bound is the lab's to set: the
/// recording's range is named in a comment and Table I's bound kept.
pub fn jet_keys(ts: &TimeSeries) -> String {
    let outputs: Vec<String> = ts
        .meta
        .outputs
        .signals()
        .iter()
        .map(|s| format!("\"{}\"", s.name()))
        .collect();
    let on: Vec<&[f64; 2]> =
        ts.u.iter()
            .filter(|u| u[0] > JET_OFF_BELOW && u[1] > JET_OFF_BELOW)
            .collect();
    let range = |i: usize| {
        on.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), u| {
                (lo.min(u[i]), hi.max(u[i]))
            })
    };
    let ts_c = ts.ts_c();
    let (ts_lo, ts_hi) = ts_c
        .iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    let mut out = String::from(
        "\n# The jet's own keys (src/jet.rs), from the recording: the outputs it measures, and \
         the\n# inputs it held with the jet on (the constants are not fitted beyond them).\n",
    );
    out.push_str(&format!("outputs = [{}]\n", outputs.join(", ")));
    let ((p_lo, p_hi), (q_lo, q_hi)) = (range(0), range(1));
    if p_lo < p_hi && q_lo < q_hi {
        out.push_str("\n[limits]\n");
        out.push_str(&format!("power_w = [{p_lo:?}, {p_hi:?}]\n"));
        out.push_str(&format!("flow_slm = [{q_lo:?}, {q_hi:?}]\n"));
    }
    if ts_lo.is_finite() {
        out.push_str(&format!(
            "# The recording's Ts spans {ts_lo:.1}-{ts_hi:.1} °C; Table I's Ts bound holds unless \
             a `ts_c = [min, max]`\n# here gives the lab's own.\n"
        ));
    }
    out
}

/// Draws the recording's Ts against the simulation's (with the inputs, and the power the
/// simulated jet received) as an SVG, as `appj plot` draws a trace.
pub fn plot(
    path: &std::path::Path,
    title: &str,
    ts: &TimeSeries,
    sim: &Simulation,
) -> anyhow::Result<()> {
    use crate::plot::{PlotRow, Series};
    let dt = ts.meta.sample_time_s;
    let row = |k: usize, ts_c: f64, power_w: f64, flow_slm: f64| PlotRow {
        t_s: (k + 1) as f64 * dt,
        ts_c,
        ts_ref_c: f64::NAN,
        tg_c: f64::NAN,
        power_w,
        flow_slm,
        distance_mm: ts.d[k],
        cem_min: f64::NAN,
    };
    let measured: Vec<PlotRow> = (0..ts.len())
        .map(|k| row(k, ts.y[k][0], ts.u[k][0], ts.u[k][1]))
        .collect();
    let simulated: Vec<PlotRow> = (0..ts.len())
        .map(|k| row(k, sim.ts_c[k], sim.delivered_w[k], f64::NAN))
        .collect();
    crate::plot::draw(
        path,
        title,
        &[
            Series {
                label: "measured (P commanded)",
                rows: &measured,
            },
            Series {
                label: "simulated (P delivered)",
                rows: &simulated,
            },
        ],
        false,
    )
}
