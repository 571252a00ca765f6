//! Min-max scaling of each signal to `[−3, 3]` (paper, Section IV.A), fitted on the training
//! part only.

use super::{TimeSeries, TimeSeriesError};
use crate::signals::{OutputSet, OutputSignal};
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

    /// As [`SignalScaler::fit`], but a constant signal `c` (a recording at one distance) maps
    /// `[c − half_width, c + half_width]` instead of being refused: the hypernetwork's context is
    /// then the constant 0, and the network learns nothing about the signal (it cannot, from
    /// such data), which is what a model of that recording should do.
    pub fn fit_context(
        name: &str,
        xs: impl Iterator<Item = f64>,
        half_width: f64,
    ) -> Result<Self, TimeSeriesError> {
        let xs: Vec<f64> = xs.collect();
        match Self::fit(name, xs.iter().copied()) {
            Ok(s) => Ok(s),
            Err(_) if xs.first().is_some_and(|x| x.is_finite()) => Ok(Self {
                min: xs[0] - half_width,
                max: xs[0] + half_width,
            }),
            Err(e) => Err(e),
        }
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

/// The five scalers of the paper: inputs P, q, outputs Ts, Tg, distance d. A model of a jet
/// that measures Ts only has no Tg scaler (and no `tg_c` in its `model.json`); the number of
/// outputs a model predicts is the number of its output scalers ([`Scalers::ny`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Scalers {
    /// Power, W.
    pub power_w: SignalScaler,
    /// Flow, slm.
    pub flow_slm: SignalScaler,
    /// Surface temperature, °C.
    pub ts_c: SignalScaler,
    /// Gas temperature, °C, where the data measure it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tg_c: Option<SignalScaler>,
    /// Tip-to-surface distance, mm.
    pub d_mm: SignalScaler,
}

impl Scalers {
    /// Fits every scaler on `train` (the training part only, to avoid leakage): Ts, and Tg
    /// where the series measures it. Another output (the emission intensity) is refused: no
    /// model learns it yet.
    pub fn fit(train: &TimeSeries) -> Result<Self, TimeSeriesError> {
        let outputs = &train.meta.outputs;
        if *outputs != OutputSet::ts_only() && *outputs != OutputSet::ts_tg() {
            return Err(TimeSeriesError::Invalid(format!(
                "the HyperDNN learns ts_c or ts_c,tg_c, not {outputs}"
            )));
        }
        let tg = outputs.index_of(OutputSignal::Tg);
        Ok(Self {
            power_w: SignalScaler::fit("P", train.u.iter().map(|u| u[0]))?,
            flow_slm: SignalScaler::fit("q", train.u.iter().map(|u| u[1]))?,
            ts_c: SignalScaler::fit("Ts", train.y.iter().map(|y| y[0]))?,
            tg_c: tg
                .map(|i| SignalScaler::fit("Tg", train.y.iter().map(|y| y[i])))
                .transpose()?,
            d_mm: SignalScaler::fit_context("d", train.d.iter().copied(), 1.0)?,
        })
    }

    /// The outputs these scalers serve, in stacking order.
    pub fn output_set(&self) -> OutputSet {
        if self.tg_c.is_some() {
            OutputSet::ts_tg()
        } else {
            OutputSet::ts_only()
        }
    }

    /// Number of outputs `n_y` (1 or 2).
    pub fn ny(&self) -> usize {
        1 + usize::from(self.tg_c.is_some())
    }

    /// The input scalers `[P, q]`, in the order inputs are stacked in `u_NN`.
    pub fn inputs(&self) -> [SignalScaler; 2] {
        [self.power_w, self.flow_slm]
    }

    /// The scaler of output `i` in stacking order (0 = Ts, 1 = Tg where present).
    ///
    /// Panics for an output these scalers do not have.
    pub fn output(&self, i: usize) -> SignalScaler {
        match (i, self.tg_c) {
            (0, _) => self.ts_c,
            (1, Some(tg)) => tg,
            _ => panic!("no output scaler {i} (the model has {} outputs)", self.ny()),
        }
    }

    /// Refuses a series whose outputs are not the ones these scalers were fitted on.
    pub fn check_outputs(&self, ts: &TimeSeries, user: &str) -> Result<(), TimeSeriesError> {
        ts.require_outputs(&self.output_set(), user)
    }

    /// The whole series in scaled units (metadata kept); its outputs must be these scalers'
    /// ([`Scalers::check_outputs`]).
    pub fn scale_series(&self, ts: &TimeSeries) -> TimeSeries {
        let [sp, sq] = self.inputs();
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
                .map(|y| {
                    y.iter()
                        .enumerate()
                        .map(|(i, &v)| self.output(i).scale(v))
                        .collect()
                })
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

    /// Scales a stacked output vector `[Ts, Tg, Ts, Tg, …]` (or `[Ts, Ts, …]`), °C, in place.
    pub fn scale_outputs_in_place(&self, y: &mut [f64]) {
        let ny = self.ny();
        for (i, x) in y.iter_mut().enumerate() {
            *x = self.output(i % ny).scale(*x);
        }
    }

    /// Unscales a stacked output vector (as [`Scalers::scale_outputs_in_place`]) to °C in
    /// place.
    pub fn unscale_outputs_in_place(&self, y: &mut [f64]) {
        let ny = self.ny();
        for (i, x) in y.iter_mut().enumerate() {
            *x = self.output(i % ny).unscale(*x);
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
            tg_c: Some(sc(0.0, 60.0)),
            d_mm: sc(2.0, 7.0),
        };
        let mut out = [0.0; 6];
        s.scale_u_nn_into(&[3.0, 1.5], &[23.0, 60.0], &[6.0, 0.0], &mut out);
        assert_eq!(out, [0.0, 0.0, 0.0, 3.0, 3.0, -3.0]);
        // Ts only: every output entry is a Ts.
        let ts_only = Scalers { tg_c: None, ..s };
        assert_eq!(ts_only.ny(), 1);
        let mut out = [0.0; 6];
        ts_only.scale_u_nn_into(&[3.0, 1.5], &[23.0, 26.0], &[6.0, 0.0], &mut out);
        assert_eq!(out, [0.0, 0.0, 0.0, 3.0, 3.0, -3.0]);
        let json = serde_json::to_value(ts_only).unwrap();
        assert!(json.get("tg_c").is_none(), "{json}");
    }

    #[test]
    fn constant_signal_is_rejected() {
        assert!(SignalScaler::fit("x", [1.0, 1.0].into_iter()).is_err());
    }
}
