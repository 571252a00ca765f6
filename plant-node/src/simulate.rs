//! `plant-node simulate`: the plant as a filter from input rows to output rows, for checking the
//! model from any language.

use anyhow::{bail, Context};
use appj::plant::{Inputs, MeasurementNoise, Outputs, Plant, PlantModel, SAMPLE_TIME_S};
use appj::signals::{OutputSet, OutputSignal};
use std::io::{BufRead, Write};

/// The header the input must start with.
pub const INPUT_HEADER: &str = "power_w,flow_slm,distance_mm";

/// One row of input: the inputs held over one 0.5 s sample and the distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Inputs held over the sample.
    pub input: Inputs,
    /// Distance over the sample, mm.
    pub distance_mm: f64,
}

/// Reads and validates every row before anything is simulated, so that bad input produces an
/// error naming its line and no output at all.
pub fn read_rows(reader: impl BufRead) -> anyhow::Result<Vec<Row>> {
    let mut lines = reader.lines();
    let header = lines
        .next()
        .context("empty input: expected a CSV header")??;
    if header.trim() != INPUT_HEADER {
        bail!(
            "line 1: header must be `{INPUT_HEADER}`, got `{}`",
            header.trim()
        );
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let line = line?;
        let n = i + 2;
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let [p, q, d] = fields[..] else {
            bail!("line {n}: expected 3 fields, got {}", fields.len());
        };
        let number = |s: &str, what: &str| -> anyhow::Result<f64> {
            let x: f64 = s
                .parse()
                .with_context(|| format!("line {n}: {what} `{s}` is not a number"))?;
            anyhow::ensure!(x.is_finite(), "line {n}: {what} must be finite, got {s}");
            Ok(x)
        };
        let row = Row {
            input: Inputs {
                power_w: number(p, "power_w")?,
                flow_slm: number(q, "flow_slm")?,
            },
            distance_mm: number(d, "distance_mm")?,
        };
        anyhow::ensure!(row.input.flow_slm > 0.0, "line {n}: flow_slm must be > 0");
        anyhow::ensure!(row.distance_mm > 0.0, "line {n}: distance_mm must be > 0");
        rows.push(row);
    }
    if rows.is_empty() {
        bail!("no data rows after the header");
    }
    Ok(rows)
}

/// The value of one measured output in a plant output, °C (the model has Ts and Tg only).
fn column(y: &Outputs, signal: OutputSignal) -> anyhow::Result<f64> {
    match signal {
        OutputSignal::Ts => Ok(y.ts_c),
        OutputSignal::Tg => Ok(y.tg_c),
        OutputSignal::Intensity => anyhow::bail!(
            "the jet measures {}, which the plant model does not simulate",
            signal.name()
        ),
    }
}

/// Simulates `rows` from the steady state of the first row and writes one output row per input
/// row: the plant output at the end of that sample, in the columns of the outputs the jet
/// measures (`outputs`, in its order: `ts_c,tg_c` for the paper's jet, `ts_c` for a Ts-only
/// one), so that a Ts-only jet's simulated Tg is never written.
pub fn simulate(
    model: &PlantModel,
    outputs: &OutputSet,
    rows: &[Row],
    mut noise: MeasurementNoise,
    mut out: impl Write,
) -> anyhow::Result<()> {
    let first = rows.first().context("no rows")?;
    let mut plant = Plant::new(model, first.input, first.distance_mm)?;
    // Checked before any output, so that an unsupported set writes nothing.
    let probe = plant.outputs();
    for &s in outputs.signals() {
        column(&probe, s)?;
    }
    writeln!(out, "{}", outputs.describe())?;
    for row in rows {
        let y = noise.measure(plant.advance(row.input, row.distance_mm, SAMPLE_TIME_S)?);
        let cells: Vec<String> = outputs
            .signals()
            .iter()
            .map(|&s| column(&y, s).map(|v| v.to_string()))
            .collect::<anyhow::Result<_>>()?;
        writeln!(out, "{}", cells.join(","))?;
    }
    out.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(outputs: &OutputSet) -> String {
        let rows = read_rows("power_w,flow_slm,distance_mm\n3,3,4\n5,3,4\n".as_bytes()).unwrap();
        let noise = MeasurementNoise::new(0.0, 1).unwrap();
        let mut out = Vec::new();
        simulate(&PlantModel::default(), outputs, &rows, noise, &mut out).unwrap();
        String::from_utf8(out).unwrap()
    }

    /// A Ts-only jet's rows hold Ts alone; the paper's jet's Ts then Tg, the same Ts.
    #[test]
    fn only_the_measured_outputs_are_written() {
        let ts_only = run(&OutputSet::ts_only());
        let both = run(&OutputSet::ts_tg());
        let ts_lines: Vec<&str> = ts_only.lines().collect();
        let both_lines: Vec<&str> = both.lines().collect();
        assert_eq!(ts_lines[0], "ts_c");
        assert_eq!(both_lines[0], "ts_c,tg_c");
        assert_eq!(ts_lines.len(), 3);
        for (t, b) in ts_lines[1..].iter().zip(&both_lines[1..]) {
            assert!(!t.contains(','), "{t}");
            assert_eq!(b.split(',').count(), 2);
            assert_eq!(Some(*t), b.split(',').next());
        }
        let intensity = OutputSet::new(vec![OutputSignal::Ts, OutputSignal::Intensity]).unwrap();
        let rows = read_rows("power_w,flow_slm,distance_mm\n3,3,4\n".as_bytes()).unwrap();
        let mut out = Vec::new();
        let noise = MeasurementNoise::new(0.0, 1).unwrap();
        assert!(simulate(&PlantModel::default(), &intensity, &rows, noise, &mut out).is_err());
        assert!(out.is_empty(), "an unsupported set wrote output");
    }

    #[test]
    fn bad_rows_name_their_line() {
        let cases = [
            ("", "empty input"),
            ("p,q,d\n1,2,3\n", "header"),
            ("power_w,flow_slm,distance_mm\n", "no data rows"),
            ("power_w,flow_slm,distance_mm\n3,3,4\n3,3\n", "line 3"),
            ("power_w,flow_slm,distance_mm\n3,x,4\n", "line 2"),
            ("power_w,flow_slm,distance_mm\n3,NaN,4\n", "finite"),
            (
                "power_w,flow_slm,distance_mm\n3,0,4\n",
                "flow_slm must be > 0",
            ),
        ];
        for (text, want) in cases {
            let err = read_rows(text.as_bytes()).unwrap_err().to_string();
            assert!(err.contains(want), "{text:?}: {err}");
        }
    }
}
