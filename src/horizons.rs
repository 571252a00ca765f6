//! The horizons a jet's controller needs, from an open-loop recording of its steps
//! (`appj horizons`, issue #30, item 2).
//!
//! A recording's step response is the median, over every input step followed by a hold of at
//! least the window, of Ts's change after j samples as a fraction of its change over the
//! window. From it and the size of the training data the rule of [`recommend`] picks `T_ini`
//! and `N` (what `appj train --t-ini --horizon` stores with the model). The rule is what the
//! horizon studies measured (docs/real-jet.md, "Horizons for a slow jet" and "Horizons from a
//! recording"): a network trained on 25,000 samples of a slow jet tracked best with twice the
//! paper's horizons, and networks trained on 2,000 identified samples of the calibrated slow
//! jets tracked best with the paper's own, two to three times better than with the longer ones.

use crate::data::TimeSeries;
use serde::Serialize;

/// The fraction of the change that marks the end of the dead time.
pub const DEAD_TIME_FRACTION: f64 = 0.05;

/// The fraction of the change the prediction horizon should cover.
pub const COVERED_FRACTION: f64 = 0.7;

/// The paper's horizons (T_ini, N), samples: the rule's shortest.
pub const PAPER_HORIZONS: (usize, usize) = (5, 10);

/// The longest prediction horizon the rule picks, samples: the study's N = 40 tracked worse
/// than N = 20 on a slow jet (harder to learn from the same data, its QP at the time cap).
pub const LONGEST_HORIZON: usize = 20;

/// Training samples from which the rule lengthens the horizons of a slow jet: the study that
/// measured longer horizons better trained on this many; from 2,000 they measured worse
/// (between the two nothing is measured, so the rule keeps the paper's).
pub const LONG_HORIZONS_FROM_SAMPLES: usize = 25_000;

/// Steps whose Ts changes by less than this over the window are left out, °C: the
/// recordings' noise (about 0.08 °C) would dominate their fractions.
pub const SMALLEST_CHANGE_C: f64 = 1.0;

/// A recording's median step response.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepResponse {
    /// The recording's sample time, s.
    pub sample_time_s: f64,
    /// The window, samples: each step's change is measured over it.
    pub window: usize,
    /// The steps used (a hold of at least the window, Ts moving by at least
    /// [`SMALLEST_CHANGE_C`]).
    pub steps: usize,
    /// `fractions[j − 1]`: the median fraction of the change j samples after the step.
    pub fractions: Vec<f64>,
}

/// Why a recording's step response could not be measured.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StepResponseError {
    /// The window is not a positive length.
    #[error("the window must be at least one sample, not {0}")]
    Window(usize),
    /// No step with a hold long enough.
    #[error(
        "no input step in {recording} is held for {window} samples ({seconds:.1} s) with Ts moving \
         by {SMALLEST_CHANGE_C} °C or more: a step response needs holds at least as long as \
         the window (shorten it with --window-s)"
    )]
    NoSteps {
        /// The recording.
        recording: String,
        /// The window, samples.
        window: usize,
        /// The window, s.
        seconds: f64,
    },
}

impl StepResponse {
    /// Measures the median step response of `ts` over `window` samples. An input of row k
    /// acts over the interval ending at row k (the project's convention), so Ts of row k is
    /// the first sample after a step there.
    pub fn measure(ts: &TimeSeries, window: usize) -> Result<Self, StepResponseError> {
        if window == 0 {
            return Err(StepResponseError::Window(window));
        }
        let y = ts.ts_c();
        let mut curves: Vec<Vec<f64>> = Vec::new();
        for seg in ts.segments() {
            // Row k where the input changes; its hold lasts until the next change.
            let changes: Vec<usize> = (seg.start + 1..seg.end)
                .filter(|&k| ts.u[k] != ts.u[k - 1])
                .chain(std::iter::once(seg.end))
                .collect();
            for pair in changes.windows(2) {
                let (k, next) = (pair[0], pair[1]);
                if next - k < window {
                    continue;
                }
                let before = y[k - 1];
                let change = y[k - 1 + window] - before;
                if change.abs() < SMALLEST_CHANGE_C {
                    continue;
                }
                curves.push(
                    (1..=window)
                        .map(|j| (y[k - 1 + j] - before) / change)
                        .collect(),
                );
            }
        }
        if curves.is_empty() {
            return Err(StepResponseError::NoSteps {
                recording: ts.meta.source.clone(),
                window,
                seconds: window as f64 * ts.meta.sample_time_s,
            });
        }
        let fractions = (0..window)
            .map(|j| median(curves.iter().map(|c| c[j]).collect()))
            .collect();
        Ok(Self {
            sample_time_s: ts.meta.sample_time_s,
            window,
            steps: curves.len(),
            fractions,
        })
    }

    /// The median fraction of the change `samples` after the step (0 at the step).
    pub fn fraction_at(&self, samples: usize) -> f64 {
        match samples {
            0 => 0.0,
            j => self.fractions[j.min(self.window) - 1],
        }
    }

    /// Samples until the median response first reaches `fraction` of the change (the window
    /// if it never does within it).
    pub fn samples_to(&self, fraction: f64) -> usize {
        self.fractions
            .iter()
            .position(|&f| f >= fraction)
            .map_or(self.window, |j| j + 1)
    }

    /// The dead time, samples: those before the response passes [`DEAD_TIME_FRACTION`].
    pub fn dead_samples(&self) -> usize {
        self.samples_to(DEAD_TIME_FRACTION) - 1
    }
}

/// The horizons the rule picks, with why.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Horizons {
    /// The past window, samples.
    pub t_ini: usize,
    /// The prediction horizon, samples.
    pub n: usize,
    /// Samples the median response takes to reach [`COVERED_FRACTION`] of its change.
    pub samples_to_covered: usize,
}

/// The rule for a model trained on `training_samples`: with at least
/// [`LONG_HORIZONS_FROM_SAMPLES`], N is the samples the response takes to reach
/// [`COVERED_FRACTION`] of its change, no shorter than the paper's 10 and no longer than
/// [`LONGEST_HORIZON`]; with fewer, the paper's 10 (a network learns the longer horizon's
/// map worse from little data). T_ini is half of N (the paper's ratio), and longer than the
/// dead time by at least two samples, so that the past window holds the response to the last
/// command.
pub fn recommend(response: &StepResponse, training_samples: usize) -> Horizons {
    let covered = response.samples_to(COVERED_FRACTION);
    let n = if training_samples >= LONG_HORIZONS_FROM_SAMPLES {
        covered.clamp(PAPER_HORIZONS.1, LONGEST_HORIZON)
    } else {
        PAPER_HORIZONS.1
    };
    let t_ini = (n / 2)
        .max(PAPER_HORIZONS.0)
        .max(response.dead_samples() + 2);
    Horizons {
        t_ini,
        n,
        samples_to_covered: covered,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 0 {
        0.5 * (v[m - 1] + v[m])
    } else {
        v[m]
    }
}

/// One recording's response and the horizons the rule picks from it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// The recording's name.
    pub recording: String,
    /// Its median step response.
    pub response: StepResponse,
    /// The horizons of [`recommend`].
    pub horizons: Horizons,
}

/// The response and the horizons as a markdown table, one row per recording.
pub fn table(rows: &[Row]) -> String {
    let mut s = String::from(
        "| recording | steps | dead time (samples) | 1 | 2 | 5 | 10 | 20 | 40 samples | to 70 % | T_ini | N |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for Row {
        recording: name,
        response: r,
        horizons: h,
    } in rows
    {
        let f = |j: usize| {
            if j <= r.window {
                format!("{:.0} %", 100.0 * r.fraction_at(j))
            } else {
                "–".to_owned()
            }
        };
        s.push_str(&format!(
            "| {name} ({} s) | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.sample_time_s,
            r.steps,
            r.dead_samples(),
            f(1),
            f(2),
            f(5),
            f(10),
            f(20),
            f(40),
            h.samples_to_covered,
            h.t_ini,
            h.n
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::TimeSeriesMeta;

    /// A first-order response with time constant `tau` samples and `dead` samples of dead
    /// time, to steps of `hold` samples alternating between two inputs.
    fn first_order(tau: f64, dead: usize, hold: usize, steps: usize) -> TimeSeries {
        let n = hold * steps;
        let level = |k: usize| if (k / hold) % 2 == 0 { 3.0 } else { 1.5 };
        let u: Vec<[f64; 2]> = (0..n).map(|k| [level(k), 2.0]).collect();
        let mut y = Vec::with_capacity(n);
        let mut x = 30.0 + 4.0 * level(0);
        for k in 0..n {
            let acting = level(k.saturating_sub(dead));
            x += (30.0 + 4.0 * acting - x) * (1.0 - (-1.0 / tau).exp());
            y.push(vec![x]);
        }
        let meta = TimeSeriesMeta {
            sample_time_s: 0.5,
            source: "first-order".into(),
            generator: serde_json::Value::Null,
            outputs: crate::signals::OutputSet::ts_only(),
        };
        TimeSeries {
            meta,
            u,
            y,
            d: vec![4.0; n],
            breaks: Vec::new(),
        }
    }

    #[test]
    fn a_first_order_response_is_measured_as_its_closed_form() {
        let (tau, hold) = (6.0, 80);
        let r = StepResponse::measure(&first_order(tau, 0, hold, 8), 40).unwrap();
        assert_eq!(r.steps, 7, "the first hold has no step before it");
        // Each step starts from the last hold's end, itself within e^(−80/6) of its level.
        let whole = 1.0 - (-40.0 / tau).exp();
        for j in [1, 5, 10, 40] {
            let want = (1.0 - (-(j as f64) / tau).exp()) / whole;
            assert!(
                (r.fraction_at(j) - want).abs() < 1e-4,
                "{j}: {}",
                r.fraction_at(j)
            );
        }
        assert_eq!(r.samples_to(0.7), 8, "1 − e^(−j/6) ≥ 0.7 from j = 7.2 on");
        assert_eq!(r.dead_samples(), 0);
    }

    #[test]
    fn a_dead_time_is_counted_in_samples() {
        let r = StepResponse::measure(&first_order(3.0, 2, 60, 6), 30).unwrap();
        assert_eq!(r.dead_samples(), 2);
        // The hold before settled within e^(−20) of its level.
        assert!(
            r.fraction_at(2).abs() < 1e-6 && r.fraction_at(3) > 0.2,
            "{:?}",
            &r.fractions[..4]
        );
    }

    #[test]
    fn the_rule_keeps_the_paper_horizons_for_a_fast_jet_and_doubles_them_for_a_slow_one() {
        let many = LONG_HORIZONS_FROM_SAMPLES;
        let fast = StepResponse::measure(&first_order(1.0, 0, 60, 6), 40).unwrap();
        assert_eq!(
            recommend(&fast, many),
            Horizons {
                t_ini: 5,
                n: 10,
                samples_to_covered: 2
            }
        );
        // 70 % after 15 samples: N covers it.
        let medium = StepResponse::measure(&first_order(12.5, 0, 80, 6), 60).unwrap();
        let h = recommend(&medium, many);
        assert_eq!((h.t_ini, h.n), (7, h.samples_to_covered), "{h:?}");
        assert!((14..=17).contains(&h.n), "{h:?}");
        // A very slow jet: capped.
        let slow = StepResponse::measure(&first_order(40.0, 1, 120, 6), 100).unwrap();
        let h = recommend(&slow, many);
        assert_eq!((h.t_ini, h.n), (10, LONGEST_HORIZON), "{h:?}");
        // From fewer samples, the paper's horizons, however slow the jet.
        let h = recommend(&slow, many - 1);
        assert_eq!((h.t_ini, h.n), PAPER_HORIZONS, "{h:?}");
        assert_eq!(
            h.samples_to_covered,
            recommend(&slow, many).samples_to_covered
        );
        // A long dead time lengthens the past window.
        let dead = StepResponse::measure(&first_order(1.0, 9, 60, 6), 40).unwrap();
        assert_eq!(recommend(&dead, 2000).t_ini, 11);
        assert_eq!(recommend(&dead, many).t_ini, 11);
    }

    #[test]
    fn a_recording_without_long_holds_is_refused_with_the_window() {
        let err = StepResponse::measure(&first_order(2.0, 0, 10, 20), 40).unwrap_err();
        assert!(
            err.to_string().contains("held for 40 samples (20.0 s)"),
            "{err}"
        );
        assert_eq!(
            StepResponse::measure(&first_order(2.0, 0, 10, 20), 0).unwrap_err(),
            StepResponseError::Window(0)
        );
    }
}
