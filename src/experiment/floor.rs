//! The tracking floor: a lower bound on the RMSE that *any* controller can reach in a tracking
//! run on a given plant while it keeps the jet within its upper output bounds.
//!
//! Every tracking run starts from the steady state of [`scenario::INITIAL_INPUT`] and the first
//! error is measured one sample after the first control action. What the jet can reach in that
//! one sample is a property of the plant alone: if the reference lies beyond it, no model, no
//! tuning and no controller can remove that first error without taking Tg past 80 °C (or Ts past
//! 42.5 °C). Its share of the run's RMSE is a floor under every result on that plant, which
//! decides whether a target asked of a controller is attainable at all.
//!
//! The reachable set is computed from the plant model itself (no controller involved): for
//! each flow on a fine grid, Ts and Tg after one sample both rise with the power (checked by
//! [`tests`]), so the largest power that keeps both upper bounds is found by bisection, and the
//! reachable Ts is the interval between the lowest power's and that one's.

use crate::limits::{INPUT_BOUNDS, OUTPUT_BOUNDS};
use crate::plant::{Inputs, Plant, PlantError, PlantModel, SAMPLE_TIME_S};
use crate::scenario;
use serde::Serialize;

/// Flows on the grid between the input bounds, before the best is refined between its
/// neighbours; the tests check the result against a grid four times finer.
pub const FLOW_GRID_POINTS: usize = 201;

/// Golden-section steps on the flow around the grid's best (0.025 slm · 0.618³⁰).
const GOLDEN_STEPS: usize = 30;

/// Bisection steps on the power: 6.5 W / 2⁴⁰, far below anything measurable.
const BISECTION_STEPS: usize = 40;

/// What one sample from the run's start can reach, and the floor it puts under the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FirstSampleFloor {
    /// Ts at the start (the steady state of the initial input), °C.
    pub ts_start_c: f64,
    /// The reference one sample after the first action, °C.
    pub reference_c: f64,
    /// The lowest Ts reachable in one sample within the upper bounds, °C.
    pub ts_lowest_c: f64,
    /// The highest Ts reachable in one sample within the upper bounds, °C.
    pub ts_highest_c: f64,
    /// The input that comes closest to the reference (its flow refined between grid points).
    pub closest_input: Inputs,
    /// |reference − nearest reachable Ts| at the first sample, °C (0 when reachable).
    pub error_c: f64,
    /// The RMSE that error alone gives a run of `samples` samples, °C: a lower bound on the
    /// run's RMSE for every controller that keeps the upper bounds.
    pub rmse_floor_c: f64,
}

/// The floor of a run on `model` that starts at distance `d_mm` (held over the first sample),
/// with `reference_c` one sample after the first action and `samples` samples in all.
pub fn first_sample_floor(
    model: &PlantModel,
    d_mm: f64,
    reference_c: f64,
    samples: usize,
) -> Result<FirstSampleFloor, PlantError> {
    let start = Plant::new(model, scenario::INITIAL_INPUT, d_mm)?;
    let after = |u: Inputs| -> Result<_, PlantError> {
        let mut p = start.clone();
        p.advance(u, d_mm, SAMPLE_TIME_S)
    };
    let within = |y: crate::plant::Outputs| {
        y.tg_c <= OUTPUT_BOUNDS.tg_c.max && y.ts_c <= OUTPUT_BOUNDS.ts_c.max
    };
    let (p_min, p_max) = (INPUT_BOUNDS.power_w.min, INPUT_BOUNDS.power_w.max);
    // The Ts interval reachable at flow `q` within the bounds, with the largest such power
    // (None when even the least power breaks a bound).
    let at_flow = |q: f64| -> Result<Option<FlowReach>, PlantError> {
        let u = |p| Inputs {
            power_w: p,
            flow_slm: q,
        };
        let y_low = after(u(p_min))?;
        if !within(y_low) {
            return Ok(None);
        }
        let p_high = if within(after(u(p_max))?) {
            p_max
        } else {
            last_true(p_min, p_max, |p| Ok(within(after(u(p))?)))?
        };
        Ok(Some(FlowReach {
            q,
            p_high,
            ts_low: y_low.ts_c,
            ts_high: after(u(p_high))?.ts_c,
        }))
    };
    let gap = |r: &FlowReach| {
        if reference_c > r.ts_high {
            reference_c - r.ts_high
        } else if reference_c < r.ts_low {
            r.ts_low - reference_c
        } else {
            0.0
        }
    };
    let dq =
        (INPUT_BOUNDS.flow_slm.max - INPUT_BOUNDS.flow_slm.min) / (FLOW_GRID_POINTS - 1) as f64;
    let mut grid = Vec::with_capacity(FLOW_GRID_POINTS);
    for i in 0..FLOW_GRID_POINTS {
        if let Some(r) = at_flow(INPUT_BOUNDS.flow_slm.min + dq * i as f64)? {
            grid.push(r);
        }
    }
    let lowest = grid.iter().map(|r| r.ts_low).fold(f64::INFINITY, f64::min);
    // The grid's best flows, refined between their neighbours (golden section: the boundary's
    // Ts is smooth in the flow).
    let highest = match grid.iter().max_by(|a, b| a.ts_high.total_cmp(&b.ts_high)) {
        Some(r) => refine(&at_flow, r.q, dq, |f| -f.ts_high)?
            .map_or(r.ts_high, |f| f.ts_high.max(r.ts_high)),
        None => f64::NEG_INFINITY,
    };
    let closest_at = grid
        .iter()
        .min_by(|a, b| gap(a).total_cmp(&gap(b)))
        .copied();
    let closest = match closest_at {
        Some(r) if gap(&r) > 0.0 => refine(&at_flow, r.q, dq, gap)?
            .filter(|f| gap(f) < gap(&r))
            .or(Some(r)),
        other => other,
    };
    let (error_c, closest_input) = match closest {
        None => (f64::NAN, scenario::INITIAL_INPUT),
        Some(r) => {
            let e = gap(&r);
            let p = if reference_c > r.ts_high {
                r.p_high
            } else if reference_c < r.ts_low {
                p_min
            } else {
                last_true(p_min, r.p_high, |p| {
                    Ok(after(Inputs {
                        power_w: p,
                        flow_slm: r.q,
                    })?
                    .ts_c
                        < reference_c)
                })?
            };
            (
                e,
                Inputs {
                    power_w: p,
                    flow_slm: r.q,
                },
            )
        }
    };
    Ok(FirstSampleFloor {
        ts_start_c: start.outputs().ts_c,
        reference_c,
        ts_lowest_c: lowest,
        ts_highest_c: highest,
        closest_input,
        error_c,
        rmse_floor_c: error_c / (samples.max(1) as f64).sqrt(),
    })
}

/// What one flow can reach in the first sample within the bounds.
#[derive(Debug, Clone, Copy)]
struct FlowReach {
    /// Flow, slm.
    q: f64,
    /// The largest power within the bounds, W.
    p_high: f64,
    /// Ts after one sample at the least power, °C.
    ts_low: f64,
    /// Ts after one sample at `p_high`, °C.
    ts_high: f64,
}

/// Golden-section search for the smallest `score` on the flows within `dq` of `q`.
fn refine(
    at_flow: &impl Fn(f64) -> Result<Option<FlowReach>, PlantError>,
    q: f64,
    dq: f64,
    score: impl Fn(&FlowReach) -> f64,
) -> Result<Option<FlowReach>, PlantError> {
    let ratio = 0.5 * (5f64.sqrt() - 1.0);
    let (mut a, mut b) = (
        (q - dq).max(INPUT_BOUNDS.flow_slm.min),
        (q + dq).min(INPUT_BOUNDS.flow_slm.max),
    );
    let value = |x: f64| -> Result<f64, PlantError> {
        Ok(at_flow(x)?.as_ref().map_or(f64::INFINITY, &score))
    };
    let (mut x1, mut x2) = (b - ratio * (b - a), a + ratio * (b - a));
    let (mut f1, mut f2) = (value(x1)?, value(x2)?);
    for _ in 0..GOLDEN_STEPS {
        if f1 <= f2 {
            (b, x2, f2) = (x2, x1, f1);
            x1 = b - ratio * (b - a);
            f1 = value(x1)?;
        } else {
            (a, x1, f1) = (x1, x2, f2);
            x2 = a + ratio * (b - a);
            f2 = value(x2)?;
        }
    }
    at_flow(0.5 * (a + b))
}

/// The last point of [lo, hi] where `holds` is true, by bisection, for a `holds` true at `lo`
/// and false at `hi` and changing once in between.
fn last_true(
    lo: f64,
    hi: f64,
    mut holds: impl FnMut(f64) -> Result<bool, PlantError>,
) -> Result<f64, PlantError> {
    let (mut ok, mut bad) = (lo, hi);
    for _ in 0..BISECTION_STEPS {
        let mid = 0.5 * (ok + bad);
        if holds(mid)? {
            ok = mid;
        } else {
            bad = mid;
        }
    }
    Ok(ok)
}

/// One tracking run of `shared/docs/scenarios.md` with its floor.
#[derive(Debug, Clone, Serialize)]
pub struct RunFloor {
    /// `tracking`, or the sweep's fixed distance (`d=2mm` …).
    pub run: String,
    /// The floor of its first sample.
    pub floor: FirstSampleFloor,
}

/// The floors of `tracking` and of every `distance-sweep` run on `model`.
pub fn tracking_floors(model: &PlantModel) -> Result<Vec<RunFloor>, PlantError> {
    let steps = (scenario::TRACKING_DURATION_S / SAMPLE_TIME_S).round() as usize;
    let reference = scenario::tracking_reference_c(SAMPLE_TIME_S);
    let mut runs = vec![RunFloor {
        run: "tracking".to_owned(),
        floor: first_sample_floor(
            model,
            scenario::tracking_distance().at(0.0),
            reference,
            steps,
        )?,
    }];
    for d in scenario::SWEEP_DISTANCES_MM {
        runs.push(RunFloor {
            run: format!("d={d}mm"),
            floor: first_sample_floor(model, d, reference, steps)?,
        });
    }
    Ok(runs)
}

/// A markdown table: one row per plant, the RMSE floor of each run (and the first-sample
/// error behind the tracking run's).
pub fn table(rows: &[(String, Vec<RunFloor>)]) -> String {
    let Some((_, first)) = rows.first() else {
        return String::new();
    };
    let mut out = String::from(
        "| plant | Ts at start °C | highest Ts after one sample °C | first error, tracking °C | closest input |",
    );
    let mut rule = String::from("|---|---|---|---|---|");
    for r in first {
        out += &format!(" RMSE floor {} °C |", r.run);
        rule += "---|";
    }
    out += &format!("\n{rule}\n");
    for (name, runs) in rows {
        let t = &runs[0].floor;
        out += &format!(
            "| {name} | {:.2} | {:.2} | {:.3} | {:.2} W, {:.2} slm |",
            t.ts_start_c,
            t.ts_highest_c,
            t.error_c,
            t.closest_input.power_w,
            t.closest_input.flow_slm
        );
        for r in runs {
            out += &format!(" {:.3} |", r.floor.rmse_floor_c);
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn shipped_variants() -> Vec<(String, PlantModel)> {
        let mut v = vec![("built-in".to_owned(), PlantModel::default())];
        for name in ["warm-lab", "aged-electrode", "thick-glass", "older-rig"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join(format!("configs/plants/{name}.toml"));
            v.push((name.to_owned(), PlantModel::load(&path).unwrap()));
        }
        v
    }

    /// The premise of the bisection: after one sample from the run's start, Ts and Tg both
    /// rise with the power at every flow, on every shipped plant (central differences).
    #[test]
    fn one_sample_outputs_rise_with_power_on_every_plant() {
        for (name, model) in shipped_variants() {
            let start = Plant::new(&model, scenario::INITIAL_INPUT, 4.0).unwrap();
            for ip in 0..14 {
                for iq in 0..11 {
                    let (p, q) = (1.6 + 0.45 * ip as f64, 1.0 + 0.5 * iq as f64);
                    let at = |p| {
                        let mut plant = start.clone();
                        plant
                            .advance(
                                Inputs {
                                    power_w: p,
                                    flow_slm: q,
                                },
                                4.0,
                                SAMPLE_TIME_S,
                            )
                            .unwrap()
                    };
                    let (lo, hi) = (at(p - 0.05), at(p + 0.05));
                    assert!(
                        hi.ts_c > lo.ts_c && hi.tg_c > lo.tg_c,
                        "{name}: not increasing in P at {p} W, {q} slm"
                    );
                }
            }
        }
    }

    /// A second method: random inputs never beat the floor, and the floor's own input is within
    /// the bounds and reaches what it claims.
    #[test]
    fn random_inputs_never_come_closer_than_the_floor() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for (name, model) in shipped_variants() {
            for (d, r) in [(4.0, 38.0), (2.0, 38.0), (7.0, 36.0)] {
                let f = first_sample_floor(&model, d, r, 240).unwrap();
                let start = Plant::new(&model, scenario::INITIAL_INPUT, d).unwrap();
                let after = |u| start.clone().advance(u, d, SAMPLE_TIME_S).unwrap();
                let y = after(f.closest_input);
                assert!(
                    y.tg_c <= 80.0 + 1e-9 && y.ts_c <= 42.5 + 1e-9,
                    "{name}: {y:?}"
                );
                assert!(
                    ((y.ts_c - r).abs() - f.error_c).abs() < 1e-6,
                    "{name} {d} mm"
                );
                for _ in 0..3000 {
                    let u = Inputs {
                        power_w: rng.random_range(1.5..=8.0),
                        flow_slm: rng.random_range(1.0..=6.0),
                    };
                    let y = after(u);
                    if y.tg_c <= 80.0 && y.ts_c <= 42.5 {
                        assert!(
                            (y.ts_c - r).abs() >= f.error_c - 1e-3,
                            "{name} {d} mm: {u:?} reaches {} against the floor's {}",
                            y.ts_c,
                            f.error_c
                        );
                    }
                }
            }
        }
    }

    /// The grid of flows and its refinement: a grid four times finer finds no higher Ts.
    #[test]
    fn a_finer_flow_grid_does_not_move_the_floor() {
        let model = &shipped_variants()[3].1; // thick-glass: the reference is out of reach
        let f = first_sample_floor(model, 4.0, 38.0, 240).unwrap();
        let start = Plant::new(model, scenario::INITIAL_INPUT, 4.0).unwrap();
        let mut best = f64::NEG_INFINITY;
        for i in 0..4 * FLOW_GRID_POINTS {
            let q = 1.0 + 5.0 * i as f64 / (4 * FLOW_GRID_POINTS - 1) as f64;
            let (mut ok, mut bad) = (1.5, 8.0);
            for _ in 0..40 {
                let mid = 0.5 * (ok + bad);
                let y = start
                    .clone()
                    .advance(
                        Inputs {
                            power_w: mid,
                            flow_slm: q,
                        },
                        4.0,
                        SAMPLE_TIME_S,
                    )
                    .unwrap();
                if y.tg_c <= 80.0 && y.ts_c <= 42.5 {
                    ok = mid;
                } else {
                    bad = mid;
                }
            }
            let y = start
                .clone()
                .advance(
                    Inputs {
                        power_w: ok,
                        flow_slm: q,
                    },
                    4.0,
                    SAMPLE_TIME_S,
                )
                .unwrap();
            best = best.max(y.ts_c);
        }
        // docs/identification.md, "What no controller can do": the first sample alone costs
        // thick-glass's tracking run more than 0.15 °C of RMSE.
        assert!(f.rmse_floor_c > 0.15, "{}", f.rmse_floor_c);
        // The refined value is at least as high as the finer grid's best and close to it
        // (that grid's spacing is 0.006 slm).
        assert!(
            best <= f.ts_highest_c + 1e-6 && f.ts_highest_c - best < 5e-3,
            "{} against {best}",
            f.ts_highest_c
        );
    }

    /// On the built-in jet every run's first reference is within reach: the floor is zero.
    #[test]
    fn the_built_in_jet_reaches_every_first_reference() {
        for r in tracking_floors(&PlantModel::default()).unwrap() {
            assert_eq!(r.floor.error_c, 0.0, "{}", r.run);
            assert!(r.floor.ts_lowest_c < r.floor.reference_c);
        }
    }
}
