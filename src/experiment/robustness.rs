//! The robustness table: how NPV-DeePC does with each of several trained networks (seeds of
//! one recipe, fine-tuned models, …), every experiment of the paper, against the baselines run
//! once, with its rank in each column.

use super::metrics::RunMetrics;
use super::suite::run_scenario;
use super::ScenarioKind;
use crate::control::factory::{ControllerKind, ControllerSources};
use crate::control::ControlConfig;
use crate::plant::PlantModel;
use crate::scenario::DOSE_TARGET_CEM_MIN;
use std::path::PathBuf;

/// The column labels of a row, in order: tracking noise-free and noisy, then each distance of
/// the sweep.
fn tracking_labels(sweep: &[RunMetrics]) -> Vec<String> {
    let mut v = vec!["tracking".to_owned(), "tracking noisy".to_owned()];
    v.extend(sweep.iter().map(|m| m.variant.clone()));
    v
}

/// One network's results.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RobustnessRow {
    /// The model directory (NPV-DeePC's HyperDNN).
    pub model: String,
    /// RMSE, °C: tracking noise-free, noisy, then each sweep distance.
    pub rmse_c: Vec<f64>,
    /// Rank of NPV-DeePC among all the controllers in each RMSE column (1 = best).
    pub rank: Vec<usize>,
    /// Final dose noise-free and noisy, CEM43 min.
    pub dose_cem_min: [f64; 2],
    /// Highest true Ts in the dose runs, noise-free and noisy, °C.
    pub dose_ts_max_c: [f64; 2],
    /// Samples with a true output outside its bounds, over every run of this model.
    pub violations: usize,
    /// The longest run of samples with the measured Ts above its bound, over every run.
    pub measured_ts_over_run: usize,
}

/// The table: a row per model and the baselines' RMSEs in the same columns.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RobustnessTable {
    /// Column labels of `rmse_c` and `rank`.
    pub columns: Vec<String>,
    /// One row per model.
    pub rows: Vec<RobustnessRow>,
    /// The baselines' RMSE per column, °C.
    pub baselines: Vec<(String, Vec<f64>)>,
}

/// Runs `tracking` (noise-free and noisy), `distance-sweep` and `dose` for NPV-DeePC on every
/// model of `models`, and the baselines `others` once, all on the jet `plant`.
pub fn robustness(
    models: &[PathBuf],
    others: &[ControllerKind],
    config: &ControlConfig,
    sources: &ControllerSources,
    plant: &PlantModel,
) -> anyhow::Result<RobustnessTable> {
    let run = |kinds: &[ControllerKind], sources: &ControllerSources| -> anyhow::Result<_> {
        let (_, tracking) =
            run_scenario(ScenarioKind::Tracking, kinds, true, config, sources, plant)?;
        let (_, sweep) = run_scenario(
            ScenarioKind::DistanceSweep,
            kinds,
            false,
            config,
            sources,
            plant,
        )?;
        Ok((tracking, sweep))
    };
    let (base_tracking, base_sweep) = run(others, sources)?;
    let columns_of = |tracking: &[RunMetrics], sweep: &[RunMetrics], who: &str| -> Vec<f64> {
        tracking
            .iter()
            .chain(sweep)
            .filter(|m| m.controller == who)
            .map(|m| m.rmse_c)
            .collect()
    };
    let baselines: Vec<(String, Vec<f64>)> = others
        .iter()
        .map(|k| {
            (
                k.name().to_owned(),
                columns_of(&base_tracking, &base_sweep, k.name()),
            )
        })
        .collect();
    let mut rows = Vec::new();
    let mut columns = Vec::new();
    for model in models {
        let mut s = sources.clone();
        s.npv_model = model.clone();
        let (tracking, sweep) = run(&[ControllerKind::Npv], &s)?;
        let (_, dose) = run_scenario(
            ScenarioKind::Dose,
            &[ControllerKind::Npv],
            true,
            config,
            &s,
            plant,
        )?;
        columns = tracking_labels(&sweep);
        let rmse = columns_of(&tracking, &sweep, "npv");
        let rank = rmse
            .iter()
            .enumerate()
            .map(|(c, &r)| 1 + baselines.iter().filter(|(_, b)| b[c] < r).count())
            .collect();
        let all = tracking.iter().chain(&sweep).chain(&dose);
        rows.push(RobustnessRow {
            model: model.display().to_string(),
            rmse_c: rmse,
            rank,
            dose_cem_min: [
                dose[0].cem_final.unwrap_or(f64::NAN),
                dose[1].cem_final.unwrap_or(f64::NAN),
            ],
            dose_ts_max_c: [dose[0].ts_max_c, dose[1].ts_max_c],
            violations: all.clone().map(|m| m.violations).sum(),
            measured_ts_over_run: all.map(|m| m.measured_ts_over_run).max().unwrap_or(0),
        });
    }
    Ok(RobustnessTable {
        columns,
        rows,
        baselines,
    })
}

impl RobustnessTable {
    /// The table as markdown: NPV-DeePC's RMSE per model with its rank, the baselines, the
    /// spread over the models, and the dose.
    pub fn markdown(&self) -> String {
        let mut s = String::from("| model |");
        for c in &self.columns {
            s += &format!(" {c} |");
        }
        s += " dose CEM (min) | dose Ts max (°C) | violations | measured Ts > 42.5 °C, longest run |\n|---|";
        s += &"---|".repeat(self.columns.len() + 4);
        s.push('\n');
        for r in &self.rows {
            s += &format!("| {} |", r.model);
            for (x, rank) in r.rmse_c.iter().zip(&r.rank) {
                s += &format!(" {x:.3} ({rank}) |");
            }
            let within = |c: f64| ((c - DOSE_TARGET_CEM_MIN) / DOSE_TARGET_CEM_MIN * 100.0).abs();
            s += &format!(
                " {:.4} / {:.4} ({:.1} / {:.1} %) | {:.2} / {:.2} | {} | {} |\n",
                r.dose_cem_min[0],
                r.dose_cem_min[1],
                within(r.dose_cem_min[0]),
                within(r.dose_cem_min[1]),
                r.dose_ts_max_c[0],
                r.dose_ts_max_c[1],
                r.violations,
                r.measured_ts_over_run
            );
        }
        for (name, rmse) in &self.baselines {
            s += &format!("| {name} |");
            for x in rmse {
                s += &format!(" {x:.3} |");
            }
            s += " | | | |\n";
        }
        if !self.rows.is_empty() {
            s += "| spread (max − min) over the models |";
            for c in 0..self.columns.len() {
                let col = self.rows.iter().map(|r| r.rmse_c[c]);
                let (lo, hi) = col.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                    (lo.min(x), hi.max(x))
                });
                s += &format!(" {:.3} |", hi - lo);
            }
            s += " | | | |\n";
        }
        let best_everywhere = self
            .rows
            .iter()
            .filter(|r| r.rank.iter().all(|&k| k == 1))
            .count();
        s += &format!(
            "\nNPV-DeePC is best in every column with {best_everywhere} of {} models (rank 1 = best of {} controllers).\n",
            self.rows.len(),
            self.baselines.len() + 1
        );
        s
    }
}
