//! The discrete-time LTI model in deviation variables around an operating point.

use super::SysIdError;
use nalgebra::{DMatrix, DVector};

/// A discrete-time LTI model around an operating point,
///
/// ```text
/// x(k+1) = A x(k) + B (u(k) − u₀)
/// y(k)   = C x(k) + D (u(k) − u₀) + y₀
/// ```
///
/// with n states, m inputs and p outputs. `u(k)` and `y(k)` are in physical units (for the jet:
/// W and slm in, °C out); the state x is in deviation variables and has no physical unit (its
/// basis is whatever the identification chose). `(u₀, y₀)` is the operating point, usually the
/// means of the identification record.
///
/// Sampling convention of this project: `u(k)` is held over interval k and `y(k)` is measured at
/// the *end* of interval k, so `y(k)` already responds to `u(k)` and D is in general non-zero;
/// `x(k)` is the state at the *start* of interval k.
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    d: DMatrix<f64>,
    u_offset: DVector<f64>,
    y_offset: DVector<f64>,
}

pub(crate) fn check_finite_matrix(what: &'static str, m: &DMatrix<f64>) -> Result<(), SysIdError> {
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            if !m[(i, j)].is_finite() {
                return Err(SysIdError::NonFinite {
                    what,
                    sample: i,
                    channel: j,
                });
            }
        }
    }
    Ok(())
}

pub(crate) fn check_dim(
    what: &'static str,
    expected: usize,
    found: usize,
) -> Result<(), SysIdError> {
    if expected == found {
        Ok(())
    } else {
        Err(SysIdError::DimensionMismatch {
            what,
            expected,
            found,
        })
    }
}

/// Spectral radius max |λ(M)| of a square matrix.
pub fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    if m.is_empty() {
        return 0.0;
    }
    m.complex_eigenvalues()
        .iter()
        .map(|l| l.norm())
        .fold(0.0, f64::max)
}

impl StateSpace {
    /// A model from its matrices (A: n×n, B: n×m, C: p×n, D: p×m) and operating point
    /// (u₀: m, y₀: p). Fails on inconsistent sizes or non-finite entries; stability is not
    /// required here.
    pub fn new(
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        d: DMatrix<f64>,
        u_offset: DVector<f64>,
        y_offset: DVector<f64>,
    ) -> Result<Self, SysIdError> {
        let n = a.nrows();
        let (p, m) = d.shape();
        check_dim("A (columns)", n, a.ncols())?;
        check_dim("B (rows)", n, b.nrows())?;
        check_dim("B (columns)", m, b.ncols())?;
        check_dim("C (rows)", p, c.nrows())?;
        check_dim("C (columns)", n, c.ncols())?;
        check_dim("u offset", m, u_offset.len())?;
        check_dim("y offset", p, y_offset.len())?;
        if m == 0 || p == 0 {
            return Err(SysIdError::EmptySignal {
                inputs: m,
                outputs: p,
            });
        }
        check_finite_matrix("A", &a)?;
        check_finite_matrix("B", &b)?;
        check_finite_matrix("C", &c)?;
        check_finite_matrix("D", &d)?;
        check_finite_matrix(
            "u offset",
            &DMatrix::from_column_slice(m, 1, u_offset.as_slice()),
        )?;
        check_finite_matrix(
            "y offset",
            &DMatrix::from_column_slice(p, 1, y_offset.as_slice()),
        )?;
        Ok(Self {
            a,
            b,
            c,
            d,
            u_offset,
            y_offset,
        })
    }

    /// The state matrix A (n×n).
    pub fn a(&self) -> &DMatrix<f64> {
        &self.a
    }
    /// The input matrix B (n×m), per unit of input deviation.
    pub fn b(&self) -> &DMatrix<f64> {
        &self.b
    }
    /// The output matrix C (p×n).
    pub fn c(&self) -> &DMatrix<f64> {
        &self.c
    }
    /// The feedthrough D (p×m): output units per input unit within the same interval.
    pub fn d(&self) -> &DMatrix<f64> {
        &self.d
    }
    /// The input operating point u₀ (m, physical input units).
    pub fn u_offset(&self) -> &DVector<f64> {
        &self.u_offset
    }
    /// The output operating point y₀ (p, physical output units).
    pub fn y_offset(&self) -> &DVector<f64> {
        &self.y_offset
    }
    /// The order n (number of states).
    pub fn order(&self) -> usize {
        self.a.nrows()
    }
    /// The number of inputs m.
    pub fn n_inputs(&self) -> usize {
        self.b.ncols()
    }
    /// The number of outputs p.
    pub fn n_outputs(&self) -> usize {
        self.c.nrows()
    }

    /// The first `count` Markov parameters `[D, C B, C A B, …, C A^{count−2} B]` (each p×m):
    /// the impulse response, which does not depend on the state basis.
    pub fn markov_parameters(&self, count: usize) -> Vec<DMatrix<f64>> {
        let mut out = Vec::with_capacity(count);
        if count == 0 {
            return out;
        }
        out.push(self.d.clone());
        let mut ak_b = self.b.clone();
        for _ in 1..count {
            out.push(&self.c * &ak_b);
            ak_b = &self.a * ak_b;
        }
        out
    }

    /// Spectral radius max |λ(A)|; below 1 means stable.
    pub fn spectral_radius(&self) -> f64 {
        spectral_radius(&self.a)
    }

    /// Simulates the model from deviation state `x0` for the physical inputs `u` (rows =
    /// samples, N×m) and returns the physical outputs (N×p), `y(k)` for `k = 0..N`.
    pub fn simulate(
        &self,
        x0: &DVector<f64>,
        u: &DMatrix<f64>,
    ) -> Result<DMatrix<f64>, SysIdError> {
        check_dim("initial state", self.order(), x0.len())?;
        check_dim("input columns", self.n_inputs(), u.ncols())?;
        let mut x = x0.clone();
        let mut y = DMatrix::zeros(u.nrows(), self.n_outputs());
        for k in 0..u.nrows() {
            let du = u.row(k).transpose() - &self.u_offset;
            let yk = &self.c * &x + &self.d * &du + &self.y_offset;
            y.set_row(k, &yk.transpose());
            x = &self.a * &x + &self.b * &du;
        }
        Ok(y)
    }
}
