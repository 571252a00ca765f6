//! `plant-node variants`: how far each plant variant is from the built-in model, as a table.

use anyhow::Context;
use appj::plant::{Inputs, Plant, PlantModel};
use std::path::{Path, PathBuf};

/// Operating points `(P W, q slm, d mm)` of the table: the tracking experiment's region.
pub const POINTS: [(f64, f64, f64); 6] = [
    (2.0, 1.5, 4.0),
    (3.0, 3.0, 4.0),
    (4.0, 3.0, 6.0),
    (5.0, 2.0, 3.0),
    (6.0, 4.0, 5.0),
    (8.0, 6.0, 4.0),
];

/// Time for Ts to cover 63 % of its response to a power step 3 → 5 W at 3 slm, 4 mm, s.
pub fn step_time_constant_s(model: &PlantModel) -> anyhow::Result<f64> {
    let u = |p| Inputs {
        power_w: p,
        flow_slm: 3.0,
    };
    let mut plant = Plant::new(model, u(3.0), 4.0)?;
    let (start, end) = (
        model.steady_state(u(3.0), 4.0)?.ts_c,
        model.steady_state(u(5.0), 4.0)?.ts_c,
    );
    let dt = 0.01;
    let mut t = 0.0;
    while t < 30.0 {
        let y = plant.advance(u(5.0), 4.0, dt)?;
        t += dt;
        if (y.ts_c - start) >= 0.632 * (end - start) {
            return Ok(t);
        }
    }
    anyhow::bail!("Ts did not respond to the power step within 30 s")
}

fn shipped_files() -> anyhow::Result<Vec<PathBuf>> {
    let dir = Path::new(appj::plant::SHIPPED_PLANTS_DIR);
    appj::plant::plant_files_in(dir).with_context(|| {
        format!(
            "listing {} (run from the repository, or name the files)",
            dir.display()
        )
    })
}

/// Prints the table for `files` (the shipped variants if empty).
pub fn print_table(files: &[PathBuf]) -> anyhow::Result<()> {
    let files = if files.is_empty() {
        shipped_files()?
    } else {
        files.to_vec()
    };
    let reference = PlantModel::default();
    let mut header = String::from("| plant |");
    let mut rule = String::from("|---|");
    for (p, q, d) in POINTS {
        header += &format!(" Ts at {p} W, {q} slm, {d} mm |");
        rule += "---|";
    }
    appj::outln!("{header} Ts step, 63 % |\n{rule}---|")?;
    let mut rows = vec![("built-in model".to_owned(), reference)];
    for f in &files {
        let name = f.file_stem().map_or_else(
            || f.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        );
        rows.push((name, PlantModel::load(f)?));
    }
    for (name, model) in rows {
        let mut line = format!("| {name} |");
        for (p, q, d) in POINTS {
            let u = Inputs {
                power_w: p,
                flow_slm: q,
            };
            let ts = model.steady_state(u, d)?.ts_c;
            let base = reference.steady_state(u, d)?.ts_c;
            if model == reference {
                line += &format!(" {ts:.2} °C |");
            } else {
                line += &format!(" {ts:.2} ({:+.2}) |", ts - base);
            }
        }
        appj::outln!("{line} {:.2} s |", step_time_constant_s(&model)?)?;
    }
    Ok(())
}
