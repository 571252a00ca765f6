//! Hankel columns of the paper (Section III.C): for every window position `k` of a (scaled)
//! time series,
//! - `u_NN = col(u_ini, y_ini, u_f)` with `u_ini = col(u(k−T_ini), …, u(k−1))`,
//!   `y_ini = col(y(k−T_ini), …, y(k−1))`, `u_f = col(u(k), …, u(k+N−1))`; each sample stacks
//!   `[P, q]` or the series' outputs (`[Ts, Tg]` for the simulator, `[Ts]` for a real jet), so
//!   `u_NN` has `(2 + n_y)·T_ini + 2·N` rows;
//! - `p = col(d(k−T_ini+1), …, d(k))` (`T_ini` rows), the hypernetwork's context. The paper
//!   uses `d(k−T_ini) … d(k−1)`; we shift it by one sample to include `d(k)`, the distance over
//!   the first predicted interval, which the measurement at time `k` carries: without it every
//!   distance step is seen by the network only one sample late (see `docs/training.md`);
//! - `Y_f = col(y(k), …, y(k+N−1))` (`n_y·N` rows), the targets.
//!
//! Columns are samples (`K = L − T_ini − N + 1` of them, as in the paper, for a series
//! without gaps); no column spans a break of the series.

use super::{TimeSeries, TimeSeriesError};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// Number of inputs (P, q).
pub const N_U: usize = 2;

/// Past window and prediction horizon, in samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Horizons {
    /// Past window length T_ini (paper: 5).
    pub t_ini: usize,
    /// Prediction horizon N (paper: 10).
    pub n: usize,
}

impl Default for Horizons {
    /// The paper's `T_ini = 5`, `N = 10`.
    fn default() -> Self {
        Self { t_ini: 5, n: 10 }
    }
}

impl Horizons {
    /// The sizes of the network's vectors for these horizons and `ny` outputs.
    pub fn dims(&self, ny: usize) -> Dims {
        Dims {
            t_ini: self.t_ini,
            n: self.n,
            ny,
        }
    }
}

/// The sizes and offsets of `u_NN`, `p` and `Y_f` for a past window, a horizon and a number of
/// outputs: the one place that knows how samples are stacked, so that no code assumes two
/// outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    /// Past window T_ini.
    pub t_ini: usize,
    /// Prediction horizon N.
    pub n: usize,
    /// Outputs per sample n_y.
    pub ny: usize,
}

impl Dims {
    /// Rows of `u_NN`: `(n_u + n_y)·T_ini + n_u·N`.
    pub fn input_dim(&self) -> usize {
        (N_U + self.ny) * self.t_ini + N_U * self.n
    }
    /// Rows of `p`: `T_ini` (one distance per past sample).
    pub fn context_dim(&self) -> usize {
        self.t_ini
    }
    /// Rows of `Y_f`: `n_y·N`.
    pub fn output_dim(&self) -> usize {
        self.ny * self.n
    }
    /// Row of `u_NN` where the past outputs `y_ini` start: `n_u·T_ini`.
    pub fn past_y_offset(&self) -> usize {
        N_U * self.t_ini
    }
    /// Row of `u_NN` where the future inputs `u_f` start: `(n_u + n_y)·T_ini`.
    pub fn future_offset(&self) -> usize {
        (N_U + self.ny) * self.t_ini
    }
    /// Whether row `j` of `u_NN` holds an input (else a past output).
    pub fn is_input_row(&self, j: usize) -> bool {
        j < self.past_y_offset() || j >= self.future_offset()
    }
    /// Which input (0 = P, 1 = q) or output (its index in the output set) row `j` of `u_NN`
    /// holds.
    pub fn signal_of_row(&self, j: usize) -> usize {
        if j < self.past_y_offset() {
            j % N_U
        } else if j < self.future_offset() {
            (j - self.past_y_offset()) % self.ny
        } else {
            (j - self.future_offset()) % N_U
        }
    }
}

/// The Hankel matrices of one part of a dataset, in scaled units, one column per window.
#[derive(Debug, Clone, PartialEq)]
pub struct HankelData {
    /// `col(U_p, Y_p, U_f)`: `input_dim × K`.
    pub u_nn: DMatrix<f64>,
    /// `P = H_Tini(d)`: `context_dim × K`.
    pub p: DMatrix<f64>,
    /// `Y_f`: `output_dim × K`.
    pub y_f: DMatrix<f64>,
}

impl HankelData {
    /// Builds all windows of `ts` (already scaled) that cross no break, with as many outputs
    /// as the series measures; fails if there is none.
    pub fn build(ts: &TimeSeries, horizons: Horizons) -> Result<Self, TimeSeriesError> {
        let h = horizons.dims(ts.ny());
        let ny = h.ny;
        let starts = ts.window_starts(h.t_ini + h.n);
        if starts.is_empty() {
            return Err(TimeSeriesError::Invalid(format!(
                "{} samples hold no unbroken window of T_ini + N = {}",
                ts.len(),
                h.t_ini + h.n
            )));
        }
        let k_cols = starts.len();
        let mut u_nn = DMatrix::zeros(h.input_dim(), k_cols);
        let mut p = DMatrix::zeros(h.context_dim(), k_cols);
        let mut y_f = DMatrix::zeros(h.output_dim(), k_cols);
        for (j, &start) in starts.iter().enumerate() {
            let k = start + h.t_ini;
            let mut col = u_nn.column_mut(j);
            for i in 0..h.t_ini {
                let s = k - h.t_ini + i;
                col[N_U * i] = ts.u[s][0];
                col[N_U * i + 1] = ts.u[s][1];
                for c in 0..ny {
                    col[h.past_y_offset() + ny * i + c] = ts.y[s][c];
                }
                // The context ends with d(k), the distance over the first predicted interval:
                // it is measured at time k (the measurement carries it), so the hypernetwork
                // can adapt the prediction to a distance change at once.
                p[(i, j)] = ts.d[s + 1];
            }
            let off = h.future_offset();
            for i in 0..h.n {
                col[off + N_U * i] = ts.u[k + i][0];
                col[off + N_U * i + 1] = ts.u[k + i][1];
                for c in 0..ny {
                    y_f[(ny * i + c, j)] = ts.y[k + i][c];
                }
            }
        }
        Ok(Self { u_nn, p, y_f })
    }

    /// Number of columns K.
    pub fn len(&self) -> usize {
        self.u_nn.ncols()
    }

    /// Whether there are no columns.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The first `k` columns (for quick tests and studies).
    pub fn truncated(&self, k: usize) -> Self {
        let k = k.min(self.len());
        Self {
            u_nn: self.u_nn.columns(0, k).into_owned(),
            p: self.p.columns(0, k).into_owned(),
            y_f: self.y_f.columns(0, k).into_owned(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::TimeSeriesMeta;
    use crate::signals::OutputSet;

    /// `n` samples with the sample index encoded in every signal, so that each entry of a
    /// column names its source: P = k, q = 100 + k, Ts = 200 + k, Tg = 300 + k, d = 400 + k.
    fn indexed(n: usize, outputs: OutputSet) -> TimeSeries {
        let ny = outputs.len();
        TimeSeries {
            meta: TimeSeriesMeta {
                sample_time_s: 0.5,
                source: "test".into(),
                generator: serde_json::Value::Null,
                outputs,
            },
            u: (0..n).map(|k| [k as f64, 100.0 + k as f64]).collect(),
            y: (0..n)
                .map(|k| vec![200.0 + k as f64, 300.0 + k as f64][..ny].to_vec())
                .collect(),
            d: (0..n).map(|k| 400.0 + k as f64).collect(),
            breaks: vec![],
        }
    }

    #[test]
    fn columns_hold_the_right_samples() {
        let n = 30;
        let ts = indexed(n, OutputSet::ts_tg());
        let h = Horizons::default();
        let hd = HankelData::build(&ts, h).unwrap();
        assert_eq!(hd.len(), n - 5 - 10 + 1);
        assert_eq!(hd.u_nn.nrows(), 40);
        let j = 3; // k = 8
        let c = hd.u_nn.column(j);
        assert_eq!(c[0], 3.0); // P(k-5)
        assert_eq!(c[1], 103.0); // q(k-5)
        assert_eq!(c[9], 107.0); // q(k-1)
        assert_eq!(c[10], 203.0); // Ts(k-5)
        assert_eq!(c[19], 307.0); // Tg(k-1)
        assert_eq!(c[20], 8.0); // P(k)
        assert_eq!(c[39], 117.0); // q(k+9)
        assert_eq!(hd.p[(0, j)], 404.0); // d(k-4)
        assert_eq!(hd.p[(4, j)], 408.0); // d(k), the distance over the first predicted interval
        assert_eq!(hd.y_f[(0, j)], 208.0); // Ts(k)
        assert_eq!(hd.y_f[(19, j)], 317.0); // Tg(k+9)
        assert!(HankelData::build(&ts.slice(0, 14), h).is_err());
        // With a gap before sample 20, only the windows of 0..20 remain: 20 − 15 + 1 = 6,
        // the last ending at sample 19.
        let gapped = TimeSeries {
            breaks: vec![20],
            ..ts
        };
        let hd = HankelData::build(&gapped, h).unwrap();
        assert_eq!(hd.len(), 6);
        assert_eq!(hd.y_f[(19, 5)], 319.0);
    }

    #[test]
    fn one_output_stacks_ts_alone() {
        let ts = indexed(30, OutputSet::ts_only());
        let h = Horizons::default();
        let dims = h.dims(1);
        let hd = HankelData::build(&ts, h).unwrap();
        assert_eq!(hd.u_nn.nrows(), dims.input_dim());
        assert_eq!(dims.input_dim(), 3 * 5 + 2 * 10);
        assert_eq!(hd.y_f.nrows(), 10);
        let j = 3; // k = 8
        let c = hd.u_nn.column(j);
        assert_eq!(c[9], 107.0); // q(k-1)
        assert_eq!(c[10], 203.0); // Ts(k-5)
        assert_eq!(c[14], 207.0); // Ts(k-1)
        assert_eq!(c[15], 8.0); // P(k)
        assert_eq!(c[34], 117.0); // q(k+9)
        assert_eq!(hd.y_f[(0, j)], 208.0);
        assert_eq!(hd.y_f[(9, j)], 217.0);
        // The row map: inputs, then outputs, then inputs.
        assert!(dims.is_input_row(9) && !dims.is_input_row(10) && dims.is_input_row(15));
        assert_eq!((dims.signal_of_row(14), dims.signal_of_row(16)), (0, 1));
        let two = h.dims(2);
        assert_eq!((two.signal_of_row(11), two.signal_of_row(21)), (1, 1));
    }
}
