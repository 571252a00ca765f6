//! Figures like the paper's: Ts against its reference, Tg, the inputs, the distance and (for the
//! dose experiment) the delivered dose over time, one panel each, several runs overlaid. Used by
//! `appj experiment` for its reports and by `appj plot` for recordings of live runs.

use plotters::prelude::*;
use serde::Deserialize;
use std::path::Path;

/// One sample of a run, as drawn. NaN marks a value that is not known (it is not drawn).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct PlotRow {
    /// Time, s.
    pub t_s: f64,
    /// Surface temperature, °C.
    #[serde(deserialize_with = "number_or_nan")]
    pub ts_c: f64,
    /// Ts reference, °C.
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub ts_ref_c: f64,
    /// Gas temperature, °C.
    #[serde(deserialize_with = "number_or_nan")]
    pub tg_c: f64,
    /// Power, W.
    #[serde(deserialize_with = "number_or_nan")]
    pub power_w: f64,
    /// Helium flow, slm.
    #[serde(deserialize_with = "number_or_nan")]
    pub flow_slm: f64,
    /// Tip-to-surface distance, mm.
    #[serde(deserialize_with = "number_or_nan")]
    pub distance_mm: f64,
    /// Delivered thermal dose, CEM43 min.
    #[serde(default = "nan", deserialize_with = "number_or_nan")]
    pub cem_min: f64,
}

fn nan() -> f64 {
    f64::NAN
}

/// An empty CSV field is a value that did not arrive (a step the controller did not answer).
fn number_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Reads a CSV trace by column name: an `appj monitor --record` file or an experiment trace
/// (`runs/experiment-*/traces/*.csv`). Needs `t_s`, `ts_c`, `tg_c`, `power_w`, `flow_slm` and
/// `distance_mm`; `ts_ref_c` and `cem_min` are drawn when present.
pub fn read_csv(path: &Path) -> anyhow::Result<Vec<PlotRow>> {
    crate::records::read(path, "the trace")
}

/// One run to draw, with its legend label.
#[derive(Debug, Clone, Copy)]
pub struct Series<'a> {
    /// Legend label (the controller, say).
    pub label: &'a str,
    /// The samples, in time order.
    pub rows: &'a [PlotRow],
}

const COLOURS: [RGBColor; 4] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

type Panel = (
    &'static str,
    fn(&PlotRow) -> f64,
    Option<fn(&PlotRow) -> f64>,
);

/// Draws `series` into the SVG file `path`. The reference is drawn from the first series; the
/// dose panel is added when `dose` is set.
pub fn draw(path: &Path, title: &str, series: &[Series<'_>], dose: bool) -> anyhow::Result<()> {
    draw_svg(path, title, series, dose)
        .map_err(|e| anyhow::anyhow!("drawing {}: {e}", path.display()))
}

fn draw_svg(
    path: &Path,
    title: &str,
    series: &[Series<'_>],
    dose: bool,
) -> Result<(), Box<dyn std::error::Error>> {
    let mut panels: Vec<Panel> = vec![
        ("Ts °C", |r| r.ts_c, Some(|r| r.ts_ref_c)),
        ("Tg °C", |r| r.tg_c, None),
        ("P W", |r| r.power_w, None),
        ("q slm", |r| r.flow_slm, None),
        ("d mm", |r| r.distance_mm, None),
    ];
    if dose {
        panels.push(("CEM min", |r| r.cem_min, None));
    }
    // A signal no run has (Tg of a jet that measures Ts only) gets no panel.
    panels.retain(|(_, value, _)| {
        series
            .iter()
            .any(|s| s.rows.iter().any(|r| value(r).is_finite()))
    });
    let root = SVGBackend::new(path, (900, 190 * panels.len() as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 20))?;
    let areas = root.split_evenly((panels.len(), 1));
    let t_min = series
        .iter()
        .flat_map(|s| s.rows.first().map(|r| r.t_s))
        .fold(0.0, f64::min);
    let t_max = series
        .iter()
        .flat_map(|s| s.rows.last().map(|r| r.t_s))
        .fold(t_min + 1.0, f64::max);
    for (area, (label, value, reference)) in areas.iter().zip(panels) {
        let finite = |f: fn(&PlotRow) -> f64| {
            series
                .iter()
                .flat_map(|s| s.rows.iter().map(f))
                .filter(|v| v.is_finite())
                .collect::<Vec<f64>>()
        };
        let mut values = finite(value);
        values.extend(reference.map(finite).unwrap_or_default());
        let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !lo.is_finite() {
            continue;
        }
        let pad = ((hi - lo) * 0.08).max(0.05);
        let mut chart = ChartBuilder::on(area)
            .margin(6)
            .x_label_area_size(22)
            .y_label_area_size(55)
            .build_cartesian_2d(t_min..t_max, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .y_desc(label)
            .x_desc("t s")
            .light_line_style(WHITE)
            .draw()?;
        let points = |rows: &[PlotRow], f: fn(&PlotRow) -> f64| {
            rows.iter()
                .map(move |r| (r.t_s, f(r)))
                .filter(|p| p.1.is_finite())
                .collect::<Vec<_>>()
        };
        if let (Some(reference), Some(first)) = (reference, series.first()) {
            let line = points(first.rows, reference);
            if !line.is_empty() {
                chart
                    .draw_series(LineSeries::new(line, BLACK.stroke_width(1)))?
                    .label("reference")
                    .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLACK));
            }
        }
        for (i, s) in series.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            chart
                .draw_series(LineSeries::new(
                    points(s.rows, value),
                    colour.stroke_width(2),
                ))?
                .label(s.label)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_recordings_with_missing_values_and_refuses_missing_columns() {
        let dir = std::env::temp_dir().join(format!("appj-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("rec.csv");
        std::fs::write(
            &good,
            "seq,t_s,ts_c,tg_c,distance_mm,power_w,flow_slm,ts_ref_c,status\n\
             0,0,32.1,50,4,,,,\n\
             1,0.5,32.3,51,4,3.5,2,38,converged\n",
        )
        .unwrap();
        let rows = read_csv(&good).unwrap();
        assert_eq!(rows.len(), 2);
        assert!(rows[0].power_w.is_nan() && rows[0].cem_min.is_nan());
        assert_eq!((rows[1].power_w, rows[1].ts_ref_c), (3.5, 38.0));
        let svg = dir.join("rec.svg");
        draw(
            &svg,
            "test",
            &[Series {
                label: "live",
                rows: &rows,
            }],
            false,
        )
        .unwrap();
        assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));

        let no_ts = dir.join("bad.csv");
        std::fs::write(
            &no_ts,
            "t_s,tg_c,distance_mm,power_w,flow_slm\n0,50,4,3,2\n",
        )
        .unwrap();
        let e = format!("{:#}", read_csv(&no_ts).unwrap_err());
        assert!(e.contains("ts_c"), "{e}");
        let bad_number = dir.join("bad2.csv");
        std::fs::write(
            &bad_number,
            "t_s,ts_c,tg_c,distance_mm,power_w,flow_slm\n0,x,50,4,3,2\n",
        )
        .unwrap();
        assert!(format!("{:#}", read_csv(&bad_number).unwrap_err()).contains("record 1"));
        assert!(read_csv(&dir.join("absent.csv")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
