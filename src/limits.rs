//! The constraints of the paper's Table I, in one place: hard input bounds and soft output
//! bounds.

use crate::plant::{Inputs, Outputs};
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
}
