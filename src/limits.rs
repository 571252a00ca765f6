//! The constraints of a jet, in one place: hard input bounds and soft output bounds. The
//! paper's Table I is the default ([`JetLimits::paper`]); a jet file (`crate::jet`) gives a
//! real jet its own (the lab's jet takes 1.5–5 W, not 1.5–8 W).

use crate::plant::{Inputs, Outputs};
use crate::signals::OutputSignal;
use serde::{Deserialize, Serialize};

/// A closed interval `[min, max]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Lower bound.
    pub min: f64,
    /// Upper bound.
    pub max: f64,
}

impl Interval {
    /// Whether `x` lies in the interval (NaN does not).
    pub fn contains(&self, x: f64) -> bool {
        x >= self.min && x <= self.max
    }

    /// `x` moved into the interval; NaN stays NaN, so callers must reject it first.
    pub fn clamp(&self, x: f64) -> f64 {
        x.clamp(self.min, self.max)
    }
}

/// Hard bounds on the inputs (Table I): the jet never receives anything outside them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InputBounds {
    /// Power, W.
    pub power_w: Interval,
    /// Helium flow, slm.
    pub flow_slm: Interval,
}

/// The paper's input bounds: 1.5 ≤ P ≤ 8 W, 1 ≤ q ≤ 6 slm.
pub const INPUT_BOUNDS: InputBounds = InputBounds {
    power_w: Interval { min: 1.5, max: 8.0 },
    flow_slm: Interval { min: 1.0, max: 6.0 },
};

impl InputBounds {
    /// Whether both inputs are within bounds.
    pub fn contains(&self, u: Inputs) -> bool {
        self.power_w.contains(u.power_w) && self.flow_slm.contains(u.flow_slm)
    }

    /// `u` with each input clamped into its bounds (inputs must be finite).
    pub fn clamp(&self, u: Inputs) -> Inputs {
        Inputs {
            power_w: self.power_w.clamp(u.power_w),
            flow_slm: self.flow_slm.clamp(u.flow_slm),
        }
    }

    /// An input that is safe to send whatever `u` holds: a NaN or infinite component is
    /// replaced by `fallback`'s, then both are clamped into the bounds.
    pub fn sanitize(&self, u: Inputs, fallback: Inputs) -> Inputs {
        let pick = |x: f64, f: f64| if x.is_finite() { x } else { f };
        self.clamp(Inputs {
            power_w: pick(u.power_w, fallback.power_w),
            flow_slm: pick(u.flow_slm, fallback.flow_slm),
        })
    }
}

/// Soft bounds on the outputs (Table I): controllers penalise leaving them; experiments count it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OutputBounds {
    /// Surface temperature, °C.
    pub ts_c: Interval,
    /// Gas temperature, °C.
    pub tg_c: Interval,
}

/// The paper's output bounds: 25 ≤ Ts ≤ 42.5 °C, 20 ≤ Tg ≤ 80 °C.
pub const OUTPUT_BOUNDS: OutputBounds = OutputBounds {
    ts_c: Interval {
        min: 25.0,
        max: 42.5,
    },
    tg_c: Interval {
        min: 20.0,
        max: 80.0,
    },
};

impl OutputBounds {
    /// Whether both outputs are within bounds.
    pub fn contains(&self, y: Outputs) -> bool {
        self.ts_c.contains(y.ts_c) && self.tg_c.contains(y.tg_c)
    }
}

/// The limits of one jet: what it may be sent and where its outputs should stay. Handed to
/// whatever drives or plans for the jet (gate, controllers, identification, dashboard) at
/// construction, so that no part of the system holds a jet's bounds as a constant of its own.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JetLimits {
    /// Hard input bounds.
    pub inputs: InputBounds,
    /// Soft output bounds; Tg's applies only where the jet or a model has Tg.
    pub outputs: OutputBounds,
}

impl Default for JetLimits {
    /// Table I.
    fn default() -> Self {
        Self::paper()
    }
}

impl JetLimits {
    /// The paper's Table I: 1.5–8 W, 1–6 slm, 25–42.5 °C Ts, 20–80 °C Tg.
    pub const fn paper() -> Self {
        Self {
            inputs: INPUT_BOUNDS,
            outputs: OUTPUT_BOUNDS,
        }
    }

    /// The bound of one output signal, if the jet has one for it (the emission intensity has
    /// none).
    pub fn output(&self, signal: OutputSignal) -> Option<Interval> {
        match signal {
            OutputSignal::Ts => Some(self.outputs.ts_c),
            OutputSignal::Tg => Some(self.outputs.tg_c),
            OutputSignal::Intensity => None,
        }
    }

    /// Checks every interval is finite and not empty, and that the inputs stay physical
    /// (power and flow positive); the error names the bound.
    pub fn validate(&self) -> Result<(), String> {
        let named = [
            ("power_w", self.inputs.power_w),
            ("flow_slm", self.inputs.flow_slm),
            ("ts_c", self.outputs.ts_c),
            ("tg_c", self.outputs.tg_c),
        ];
        for (name, i) in named {
            if !(i.min.is_finite() && i.max.is_finite() && i.min < i.max) {
                return Err(format!(
                    "{name} = [{}, {}] must be two finite numbers, the first below the second",
                    i.min, i.max
                ));
            }
        }
        for (name, i) in &named[..2] {
            if i.min <= 0.0 {
                return Err(format!(
                    "{name} = [{}, {}] must stay above 0 (a jet runs at a positive power and flow)",
                    i.min, i.max
                ));
            }
        }
        Ok(())
    }
}

/// Distances the HyperDNN was trained on (scenarios.md, "Data for training"), mm.
pub const DISTANCE_RANGE_MM: Interval = Interval { min: 2.0, max: 7.0 };

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sanitize_replaces_non_finite_values_and_clamps() {
        let fallback = Inputs {
            power_w: 1.5,
            flow_slm: 20.0,
        };
        let u = INPUT_BOUNDS.sanitize(
            Inputs {
                power_w: f64::NAN,
                flow_slm: f64::INFINITY,
            },
            fallback,
        );
        assert_eq!(
            u,
            Inputs {
                power_w: 1.5,
                flow_slm: 6.0
            }
        );
        let v = INPUT_BOUNDS.sanitize(
            Inputs {
                power_w: 9.0,
                flow_slm: 2.0,
            },
            fallback,
        );
        assert_eq!((v.power_w, v.flow_slm), (8.0, 2.0));
        assert!(INPUT_BOUNDS.contains(u) && INPUT_BOUNDS.contains(v));
    }

    #[test]
    fn jet_limits_validate_names_the_bad_bound() {
        assert!(JetLimits::paper().validate().is_ok());
        let mut l = JetLimits::paper();
        l.inputs.power_w.max = 1.0;
        assert!(l.validate().unwrap_err().starts_with("power_w"));
        let mut l = JetLimits::paper();
        l.outputs.tg_c.max = f64::NAN;
        assert!(l.validate().unwrap_err().starts_with("tg_c"));
        let mut l = JetLimits::paper();
        l.inputs.flow_slm = Interval { min: 0.0, max: 5.0 };
        assert!(l.validate().unwrap_err().contains("above 0"));
        assert_eq!(l.output(OutputSignal::Intensity), None);
        assert_eq!(l.output(OutputSignal::Tg), Some(OUTPUT_BOUNDS.tg_c));
    }
}
