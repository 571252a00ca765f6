//! Min-max scaling of each signal to `[−3, 3]` (paper, Section IV.A), fitted on the training
//! part only.

use super::{TimeSeries, TimeSeriesError};
use crate::signals::OutputSet;
use serde::{Deserialize, Serialize};

/// The range every signal is scaled to, `[−3, 3]`.
pub const SCALED_RANGE: (f64, f64) = (-3.0, 3.0);

/// An affine map of one physical signal onto [`SCALED_RANGE`]: `min ↦ −3`, `max ↦ 3`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SignalScaler {
    /// Physical value mapped to −3 (the training minimum), physical units.
    pub min: f64,
    /// Physical value mapped to +3 (the training maximum), physical units.
    pub max: f64,
}

impl SignalScaler {
    /// Fits the scaler to the range of `xs`; a constant or empty signal cannot be scaled.
    pub fn fit(name: &str, xs: impl Iterator<Item = f64>) -> Result<Self, TimeSeriesError> {
        let (min, max) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        if !(min.is_finite() && max.is_finite() && max > min) {
            return Err(TimeSeriesError::Invalid(format!(
                "signal {name} has no range to scale (min {min}, max {max})"
            )));
        }
        Ok(Self { min, max })
    }

    /// d(scaled)/d(physical): scaled units per physical unit.
    pub fn gain(&self) -> f64 {
        (SCALED_RANGE.1 - SCALED_RANGE.0) / (self.max - self.min)
    }

    /// Physical → scaled.
    pub fn scale(&self, x: f64) -> f64 {
        SCALED_RANGE.0 + (x - self.min) * self.gain()
    }

    /// Scaled → physical.
    pub fn unscale(&self, s: f64) -> f64 {
        self.min + (s - SCALED_RANGE.0) / self.gain()
    }
}

/// The five scalers of the paper: inputs P, q, outputs Ts, Tg, distance d.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Scalers {
    /// Power, W.
    pub power_w: SignalScaler,
    /// Flow, slm.
    pub flow_slm: SignalScaler,
    /// Surface temperature, °C.
    pub ts_c: SignalScaler,
    /// Gas temperature, °C.
    pub tg_c: SignalScaler,
    /// Tip-to-surface distance, mm.
    pub d_mm: SignalScaler,
}

impl Scalers {
    /// Fits every scaler on `train` (the training part only, to avoid leakage).
    /// A series that does not measure Ts and Tg is refused: these scalers are the HyperDNN's,
    /// which models both.
    pub fn fit(train: &TimeSeries) -> Result<Self, TimeSeriesError> {
        train.require_outputs(&OutputSet::ts_tg(), "the HyperDNN (its scalers)")?;
        Ok(Self {
            power_w: SignalScaler::fit("P", train.u.iter().map(|u| u[0]))?,
            flow_slm: SignalScaler::fit("q", train.u.iter().map(|u| u[1]))?,
            ts_c: SignalScaler::fit("Ts", train.y.iter().map(|y| y[0]))?,
            tg_c: SignalScaler::fit("Tg", train.y.iter().map(|y| y[1]))?,
            d_mm: SignalScaler::fit("d", train.d.iter().copied())?,
        })
    }

    /// The input scalers `[P, q]`, in the order inputs are stacked in `u_NN`.
    pub fn inputs(&self) -> [SignalScaler; 2] {
        [self.power_w, self.flow_slm]
    }

    /// The output scalers `[Ts, Tg]`, in the order outputs are stacked in `y`.
    pub fn outputs(&self) -> [SignalScaler; 2] {
        [self.ts_c, self.tg_c]
    }

    /// The whole series in scaled units (metadata kept); `ts` must measure Ts and Tg
    /// ([`TimeSeries::require_outputs`]), as every series these scalers were fitted on does.
    pub fn scale_series(&self, ts: &TimeSeries) -> TimeSeries {
        let [sp, sq] = self.inputs();
        let [st, sg] = self.outputs();
        TimeSeries {
            meta: ts.meta.clone(),
            u: ts
                .u
                .iter()
                .map(|u| [sp.scale(u[0]), sq.scale(u[1])])
                .collect(),
            y: ts
                .y
                .iter()
                .map(|y| vec![st.scale(y[0]), sg.scale(y[1])])
                .collect(),
            d: ts.d.iter().map(|&d| self.d_mm.scale(d)).collect(),
            breaks: ts.breaks.clone(),
        }
    }

    /// Scales a stacked input vector `[P, q, P, q, …]` (W, slm) in place.
    pub fn scale_inputs_in_place(&self, u: &mut [f64]) {
        let s = self.inputs();
        for (i, x) in u.iter_mut().enumerate() {
            *x = s[i % 2].scale(*x);
        }
    }

    /// Scales a stacked output vector `[Ts, Tg, Ts, Tg, …]` (°C) in place.
    pub fn scale_outputs_in_place(&self, y: &mut [f64]) {
        let s = self.outputs();
        for (i, x) in y.iter_mut().enumerate() {
            *x = s[i % 2].scale(*x);
        }
    }

    /// Unscales a stacked output vector `[Ts, Tg, …]` from scaled units to °C in place.
    pub fn unscale_outputs_in_place(&self, y: &mut [f64]) {
        let s = self.outputs();
        for (i, x) in y.iter_mut().enumerate() {
            *x = s[i % 2].unscale(*x);
        }
    }

    /// Unscales a stacked input vector `[P, q, …]` from scaled units to W, slm in place.
    pub fn unscale_inputs_in_place(&self, u: &mut [f64]) {
        let s = self.inputs();
        for (i, x) in u.iter_mut().enumerate() {
            *x = s[i % 2].unscale(*x);
        }
    }

    /// Builds the scaled network input `u_NN = col(u_ini, y_ini, u_f)` into `out` from physical
    /// values: `u_ini` `[P W, q slm, …]` (T_ini samples), `y_ini` `[Ts °C, Tg °C, …]` (T_ini
    /// samples), `u_f` `[P W, q slm, …]` (N samples). Does not allocate.
    ///
    /// Panics if `out.len() != u_ini.len() + y_ini.len() + u_f.len()`.
    pub fn scale_u_nn_into(&self, u_ini: &[f64], y_ini: &[f64], u_f: &[f64], out: &mut [f64]) {
        assert_eq!(
            out.len(),
            u_ini.len() + y_ini.len() + u_f.len(),
            "u_NN length"
        );
        let (a, rest) = out.split_at_mut(u_ini.len());
        let (b, c) = rest.split_at_mut(y_ini.len());
        a.copy_from_slice(u_ini);
        b.copy_from_slice(y_ini);
        c.copy_from_slice(u_f);
        self.scale_inputs_in_place(a);
        self.scale_outputs_in_place(b);
        self.scale_inputs_in_place(c);
    }

    /// Scales distances (mm) in place.
    pub fn scale_distances_in_place(&self, d: &mut [f64]) {
        for x in d {
            *x = self.d_mm.scale(*x);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_range_onto_minus_three_three_and_back() {
        let s = SignalScaler::fit("x", [2.0, 7.0, 4.0].into_iter()).unwrap();
        assert_eq!(s.scale(2.0), -3.0);
        assert_eq!(s.scale(7.0), 3.0);
        assert!((s.unscale(s.scale(4.3)) - 4.3).abs() < 1e-12);
        assert!((s.gain() - 6.0 / 5.0).abs() < 1e-12);
    }

    #[test]
    fn u_nn_is_stacked_and_scaled_per_signal() {
        let sc = |min, max| SignalScaler { min, max };
        let s = Scalers {
            power_w: sc(0.0, 6.0),
            flow_slm: sc(0.0, 3.0),
            ts_c: sc(20.0, 26.0),
            tg_c: sc(0.0, 60.0),
            d_mm: sc(2.0, 7.0),
        };
        let mut out = [0.0; 6];
        s.scale_u_nn_into(&[3.0, 1.5], &[23.0, 60.0], &[6.0, 0.0], &mut out);
        assert_eq!(out, [0.0, 0.0, 0.0, 3.0, 3.0, -3.0]);
    }

    #[test]
    fn constant_signal_is_rejected() {
        assert!(SignalScaler::fit("x", [1.0, 1.0].into_iter()).is_err());
    }
}
