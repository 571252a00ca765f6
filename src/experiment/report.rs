//! What an experiment leaves on disk: `results.json`, `results.md`, one CSV trace per run and
//! SVG figures like the paper's (outputs against the reference, inputs, distance, dose).

use super::metrics::RunMetrics;
use super::RunTrace;
use plotters::prelude::*;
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
        plot(&path, &format!("{scenario}, {variant}"), &group)
            .map_err(|e| anyhow::anyhow!("drawing {}: {e}", path.display()))?;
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
        let ise = if m.ise.is_nan() {
            "–".to_owned()
        } else {
            format!("{:.2}", m.ise)
        };
        s.push_str(&format!(
            "| {scenario} | {} | {} | {rmse} | {ise} | {:.0} | {:.2} / {:.2} / {:.2} | {:.2} | {:.1} | {} | {} | {cem} |\n",
            m.variant,
            m.controller,
            m.ju,
            m.step_ms_mean,
            m.step_ms_p99,
            m.step_ms_max,
            m.ts_max_c,
            m.tg_max_c,
            m.violations,
            m.fallbacks,
        ));
    }
    s
}

const COLOURS: [RGBColor; 4] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

type Panel<'a> = (
    &'a str,
    fn(&super::TraceRow) -> f64,
    Option<fn(&super::TraceRow) -> f64>,
);

fn plot(path: &Path, title: &str, traces: &[&RunTrace]) -> Result<(), Box<dyn std::error::Error>> {
    let dose = traces.first().is_some_and(|t| t.spec.is_dose());
    let mut panels: Vec<Panel<'_>> = vec![
        (
            "Ts °C",
            |r| r.ts_c,
            if dose { None } else { Some(|r| r.ts_ref_c) },
        ),
        ("Tg °C", |r| r.tg_c, None),
        ("P W", |r| r.power_w, None),
        ("q slm", |r| r.flow_slm, None),
        ("d mm", |r| r.distance_mm, None),
    ];
    if dose {
        panels.push(("CEM min", |r| r.cem_min, None));
    }
    let root = SVGBackend::new(path, (900, 190 * panels.len() as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 20))?;
    let areas = root.split_evenly((panels.len(), 1));
    let t_max = traces
        .iter()
        .flat_map(|t| t.rows.last().map(|r| r.t_s))
        .fold(1.0, f64::max);
    for (area, (label, value, reference)) in areas.iter().zip(panels) {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for t in traces {
            for r in &t.rows {
                for v in [Some(value(r)), reference.map(|f| f(r))]
                    .into_iter()
                    .flatten()
                {
                    if v.is_finite() {
                        lo = lo.min(v);
                        hi = hi.max(v);
                    }
                }
            }
        }
        if !lo.is_finite() {
            continue;
        }
        let pad = ((hi - lo) * 0.08).max(0.05);
        let mut chart = ChartBuilder::on(area)
            .margin(6)
            .x_label_area_size(22)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .y_desc(label)
            .x_desc("t s")
            .light_line_style(WHITE)
            .draw()?;
        if let (Some(reference), Some(first)) = (reference, traces.first()) {
            chart
                .draw_series(LineSeries::new(
                    first.rows.iter().map(|r| (r.t_s, reference(r))),
                    BLACK.stroke_width(1),
                ))?
                .label("reference")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLACK));
        }
        for (i, t) in traces.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            chart
                .draw_series(LineSeries::new(
                    t.rows.iter().map(|r| (r.t_s, value(r))),
                    colour.stroke_width(2),
                ))?
                .label(t.controller)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}
