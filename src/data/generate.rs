//! The open-loop experiment of the paper (Section IV.A) on the simulated jet: one producer of a
//! [`TimeSeries`].
//!
//! Each input is drawn uniformly in its bounds and held for a uniformly random number of samples
//! in `input_hold` (independently for P and q), so the data hold both fast changes (one-sample
//! holds, shorter than the ≈1 s time constant of Ts) and settled responses (holds up to several
//! time constants). The distance is piecewise constant with levels uniform in
//! [`DISTANCE_RANGE_MM`] and hold lengths uniform in `distance_hold`. Noise-free. Seeded with
//! ChaCha8, which gives the same stream on every platform.

use super::{TimeSeries, TimeSeriesMeta};
use crate::limits::{InputBounds, DISTANCE_RANGE_MM, INPUT_BOUNDS};
use crate::plant::{Inputs, Outputs, Plant, PlantError, PlantModel, SAMPLE_TIME_S};
use crate::signals::OutputSet;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Settings of the open-loop experiment; the defaults are the project's training data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerateSettings {
    /// Number of samples (paper: 25 000).
    pub samples: usize,
    /// Seed of the ChaCha8 generator.
    pub seed: u64,
    /// Inclusive range of input hold lengths, samples (default 1–20, i.e. 0.5–10 s).
    pub input_hold: (usize, usize),
    /// Inclusive range of distance hold lengths, samples (default 10–100, i.e. 5–50 s).
    pub distance_hold: (usize, usize),
    /// The simulated jet (the built-in model unless a plant variant is given).
    #[serde(default, skip_serializing_if = "PlantModel::is_default")]
    pub plant: PlantModel,
    /// The bounds the inputs are drawn in: the jet's own (its jet file's `[limits]`), Table I
    /// by default. Data of a jet whose power saturates at 3 W and ends at 5 W are wasted above
    /// its bound, which no controller of it may use.
    #[serde(default = "table_one_inputs", skip_serializing_if = "is_table_one")]
    pub inputs: InputBounds,
    /// The outputs recorded, in stacking order: what the jet measures (Ts alone for the lab's
    /// jets), Ts and Tg by default. Only what the simulator computes can be asked for.
    #[serde(default = "OutputSet::ts_tg", skip_serializing_if = "is_ts_tg")]
    pub outputs: OutputSet,
}

fn table_one_inputs() -> InputBounds {
    INPUT_BOUNDS
}

fn is_table_one(b: &InputBounds) -> bool {
    *b == INPUT_BOUNDS
}

fn is_ts_tg(o: &OutputSet) -> bool {
    *o == OutputSet::ts_tg()
}

impl Default for GenerateSettings {
    fn default() -> Self {
        Self {
            samples: 25_000,
            seed: 42,
            input_hold: (1, 20),
            distance_hold: (10, 100),
            plant: PlantModel::default(),
            inputs: INPUT_BOUNDS,
            outputs: OutputSet::ts_tg(),
        }
    }
}

/// A piecewise-constant random signal: a uniform level held for a uniform number of samples.
#[derive(Debug, Clone)]
pub(crate) struct HeldUniform {
    lo: f64,
    hi: f64,
    hold: (usize, usize),
    left: usize,
    value: f64,
}

impl HeldUniform {
    /// Levels uniform in `[lo, hi]`, each held for a uniform number of samples in `hold`.
    pub(crate) fn new(lo: f64, hi: f64, hold: (usize, usize)) -> Self {
        Self {
            lo,
            hi,
            hold,
            left: 0,
            value: lo,
        }
    }

    /// The value of the next sample.
    pub(crate) fn next(&mut self, rng: &mut ChaCha8Rng) -> f64 {
        if self.left == 0 {
            self.value = rng.random_range(self.lo..=self.hi);
            self.left = rng.random_range(self.hold.0..=self.hold.1);
        }
        self.left -= 1;
        self.value
    }
}

/// Runs the open-loop experiment. The plant starts at the steady state of the first sample's
/// inputs and distance; `y(k)` is the output at the end of interval `k` (see [`TimeSeries`]).
pub fn generate(settings: &GenerateSettings) -> Result<TimeSeries, PlantError> {
    let hold_ok = |(a, b): (usize, usize)| a >= 1 && b >= a;
    assert!(
        hold_ok(settings.input_hold) && hold_ok(settings.distance_hold),
        "hold ranges must satisfy 1 <= min <= max"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    if let Some(s) = settings.outputs.signals().iter().find(|s| {
        Outputs {
            ts_c: 0.0,
            tg_c: 0.0,
        }
        .get(**s)
        .is_none()
    }) {
        return Err(PlantError::NotSimulated(s.name()));
    }
    let b = settings.inputs;
    let mut power = HeldUniform::new(b.power_w.min, b.power_w.max, settings.input_hold);
    let mut flow = HeldUniform::new(b.flow_slm.min, b.flow_slm.max, settings.input_hold);
    let mut dist = HeldUniform::new(
        DISTANCE_RANGE_MM.min,
        DISTANCE_RANGE_MM.max,
        settings.distance_hold,
    );
    let n = settings.samples;
    let (mut u, mut y, mut d) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    let mut plant: Option<Plant> = None;
    for _ in 0..n {
        let ui = Inputs {
            power_w: power.next(&mut rng),
            flow_slm: flow.next(&mut rng),
        };
        let di = dist.next(&mut rng);
        let p = match plant.as_mut() {
            Some(p) => p,
            None => plant.insert(Plant::new(&settings.plant, ui, di)?),
        };
        let yi = p.advance(ui, di, SAMPLE_TIME_S)?;
        u.push([ui.power_w, ui.flow_slm]);
        y.push(
            settings
                .outputs
                .signals()
                .iter()
                .filter_map(|s| yi.get(*s))
                .collect(),
        );
        d.push(di);
    }
    Ok(TimeSeries {
        meta: TimeSeriesMeta {
            sample_time_s: SAMPLE_TIME_S,
            source: if settings.plant.is_default() {
                "simulation (appj::plant open-loop experiment, noise-free)".into()
            } else {
                "simulation of a plant variant (appj::plant open-loop experiment, noise-free)"
                    .into()
            },
            generator: serde_json::json!({
                "kind": "appj gen-data",
                "settings": settings,
                "input_distribution": format!(
                    "uniform in P {}-{} W, q {}-{} slm (the jet's bounds), P and q held independently",
                    b.power_w.min, b.power_w.max, b.flow_slm.min, b.flow_slm.max
                ),
                "distance_distribution": "uniform in DISTANCE_RANGE_MM (2-7 mm), piecewise constant",
                "hold_distribution": "uniform integer in the inclusive hold ranges, samples",
                "rng": "rand_chacha::ChaCha8Rng::seed_from_u64(seed), draws in order P, q, d per sample",
            }),
            outputs: settings.outputs.clone(),
        },
        u,
        y,
        d,
        breaks: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A jet of its own limits and sensors (the lab's: 1.5–5 W, Ts alone) gets data inside
    /// those limits, of Ts alone, and the recorded settings regenerate them; an output the
    /// simulator lacks is refused by name.
    #[test]
    fn a_jets_own_bounds_and_outputs_shape_its_data() {
        use crate::limits::Interval;
        use crate::signals::OutputSignal;
        let inputs = InputBounds {
            power_w: Interval { min: 1.5, max: 5.0 },
            flow_slm: Interval { min: 3.5, max: 7.5 },
        };
        let s = GenerateSettings {
            samples: 400,
            inputs,
            outputs: OutputSet::ts_only(),
            ..Default::default()
        };
        let ts = generate(&s).unwrap();
        ts.validate().unwrap();
        assert_eq!(ts.meta.outputs, OutputSet::ts_only());
        assert!(ts.y.iter().all(|y| y.len() == 1));
        assert!(ts
            .u
            .iter()
            .all(|u| inputs.power_w.contains(u[0]) && inputs.flow_slm.contains(u[1])));
        // Both ends of each range are reached within a few percent, so the bounds are used.
        let max_p = ts.u.iter().map(|u| u[0]).fold(f64::MIN, f64::max);
        let min_q = ts.u.iter().map(|u| u[1]).fold(f64::MAX, f64::min);
        assert!(
            max_p > 4.8 && min_q < 3.7,
            "P up to {max_p} W, q down to {min_q} slm"
        );
        let recorded: GenerateSettings =
            serde_json::from_value(ts.meta.generator["settings"].clone()).unwrap();
        assert_eq!(recorded, s);
        assert_eq!(generate(&recorded).unwrap(), ts);
        // The default settings are recorded without the new fields, as before.
        let default = serde_json::to_value(GenerateSettings::default()).unwrap();
        assert!(default.get("inputs").is_none() && default.get("outputs").is_none());
        let with_intensity = GenerateSettings {
            outputs: OutputSet::new(vec![OutputSignal::Ts, OutputSignal::Intensity]).unwrap(),
            ..s
        };
        let err = generate(&with_intensity).unwrap_err();
        assert!(
            err.to_string().contains(OutputSignal::Intensity.name()),
            "{err}"
        );
    }

    #[test]
    fn seeded_generation_is_reproducible_and_in_bounds() {
        let s = GenerateSettings {
            samples: 300,
            seed: 7,
            ..Default::default()
        };
        let a = generate(&s).unwrap();
        let b = generate(&s).unwrap();
        assert_eq!(a, b);
        let c = generate(&GenerateSettings {
            seed: 8,
            ..s.clone()
        })
        .unwrap();
        assert_ne!(a.u, c.u);
        a.validate().unwrap();
        assert!(a
            .u
            .iter()
            .all(|u| INPUT_BOUNDS.power_w.contains(u[0]) && INPUT_BOUNDS.flow_slm.contains(u[1])));
        assert!(a.d.iter().all(|&d| DISTANCE_RANGE_MM.contains(d)));
        // Distance is piecewise constant with holds of at least 10 samples.
        let changes = a.d.windows(2).filter(|w| w[0] != w[1]).count();
        assert!((1..=300 / 10).contains(&changes));
        // Outputs respond: the surface temperature is not constant.
        assert!(a.y.iter().any(|y| (y[0] - a.y[0][0]).abs() > 0.5));
    }
}
