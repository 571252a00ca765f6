//! What an experiment leaves on disk: `results.json`, `results.md`, one CSV trace per run and
//! SVG figures like the paper's (outputs against the reference, inputs, distance, dose).

use super::metrics::RunMetrics;
use super::RunTrace;
use std::io::Write;
use std::path::Path;

/// Writes every output of an experiment into `dir` (created if missing).
pub fn write_all(dir: &Path, traces: &[RunTrace], metrics: &[RunMetrics]) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir.join("traces"))?;
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(metrics)? + "\n",
    )?;
    std::fs::write(dir.join("results.md"), markdown_table(metrics))?;
    for t in traces {
        write_trace(&dir.join("traces").join(trace_name(t)), t)?;
    }
    // One figure per scenario variant, all controllers overlaid.
    let mut variants: Vec<(String, String)> = traces
        .iter()
        .map(|t| (scenario_name(t), t.spec.variant.clone()))
        .collect();
    variants.dedup();
    for (scenario, variant) in variants {
        let group: Vec<&RunTrace> = traces
            .iter()
            .filter(|t| scenario_name(t) == scenario && t.spec.variant == variant)
            .collect();
        let path = dir.join(format!("{scenario}-{variant}.svg"));
        plot(&path, &format!("{scenario}, {variant}"), &group)?;
    }
    Ok(())
}

fn scenario_name(t: &RunTrace) -> String {
    serde_json::to_value(t.spec.scenario)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
}

fn trace_name(t: &RunTrace) -> String {
    format!(
        "{}-{}-{}.csv",
        scenario_name(t),
        t.spec.variant,
        t.controller
    )
}

fn write_trace(path: &Path, t: &RunTrace) -> anyhow::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        f,
        "t_s,power_w,flow_slm,distance_mm,ts_c,tg_c,ts_meas_c,tg_meas_c,ts_ref_c,cem_min,step_ms,iterations,status"
    )?;
    for r in &t.rows {
        writeln!(
            f,
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.t_s,
            r.power_w,
            r.flow_slm,
            r.distance_mm,
            r.ts_c,
            r.tg_c,
            r.ts_meas_c,
            r.tg_meas_c,
            r.ts_ref_c,
            r.cem_min,
            r.step_ms,
            r.iterations,
            r.status.as_str()
        )?;
    }
    f.flush()?;
    Ok(())
}

/// The results as a markdown table, one row per run.
pub fn markdown_table(metrics: &[RunMetrics]) -> String {
    let mut s = String::from(
        "| scenario | variant | controller | RMSE °C | ISE | J_u | step ms mean / p99 / max | Ts max °C | Tg max °C | violations | fallbacks | CEM final |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for m in metrics {
        let scenario = serde_json::to_value(m.scenario)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        let cem = m.cem_final.map_or("–".to_owned(), |c| format!("{c:.4}"));
        let rmse = if m.rmse_c.is_nan() {
            "–".to_owned()
        } else if m.noise {
            format!("{:.3} (measured {:.3})", m.rmse_c, m.rmse_measured_c)
        } else {
            format!("{:.3}", m.rmse_c)
        };
        let tg_max = tg_max_cell(m);
        let ise = if m.ise.is_nan() {
            "–".to_owned()
        } else {
            format!("{:.2}", m.ise)
        };
        s.push_str(&format!(
            "| {scenario} | {} | {} | {rmse} | {ise} | {:.0} | {:.2} / {:.2} / {:.2} | {:.2} | {tg_max} | {} | {} | {cem} |\n",
            m.variant,
            m.controller,
            m.ju,
            m.step_ms_mean,
            m.step_ms_p99,
            m.step_ms_max,
            m.ts_max_c,
            m.violations,
            m.fallbacks,
        ));
    }
    s
}

/// A run's Tg max as a table cell, °C: a dash where the jet does not measure Tg (its
/// simulated Tg means nothing there).
pub fn tg_max_cell(m: &RunMetrics) -> String {
    if m.tg_max_c.is_nan() {
        "– (not measured)".to_owned()
    } else {
        format!("{:.1}", m.tg_max_c)
    }
}

/// The rows of a trace as drawn.
fn plot_rows(t: &RunTrace) -> Vec<crate::plot::PlotRow> {
    let dose = t.spec.is_dose();
    t.rows
        .iter()
        .map(|r| crate::plot::PlotRow {
            t_s: r.t_s,
            ts_c: r.ts_c,
            ts_ref_c: if dose { f64::NAN } else { r.ts_ref_c },
            tg_c: r.tg_c,
            power_w: r.power_w,
            flow_slm: r.flow_slm,
            distance_mm: r.distance_mm,
            cem_min: r.cem_min,
        })
        .collect()
}

fn plot(path: &Path, title: &str, traces: &[&RunTrace]) -> anyhow::Result<()> {
    let rows: Vec<Vec<crate::plot::PlotRow>> = traces.iter().map(|t| plot_rows(t)).collect();
    let series: Vec<crate::plot::Series<'_>> = traces
        .iter()
        .zip(&rows)
        .map(|(t, rows)| crate::plot::Series {
            label: t.controller,
            rows,
        })
        .collect();
    let dose = traces.first().is_some_and(|t| t.spec.is_dose());
    crate::plot::draw(path, title, &series, dose)
}
