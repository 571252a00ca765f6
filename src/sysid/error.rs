//! The one error type of system identification, state estimation and prediction.

/// Why an identification, a filter or a prediction could not be built or stepped.
///
/// Every variant is `Copy`-sized data (no heap), so returning one from the allocation-free
/// [`KalmanFilter::update`](super::KalmanFilter::update) allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SysIdError {
    /// The input or output record has no columns (no signal at all).
    #[error(
        "empty signal: {inputs} input and {outputs} output channels (need at least one of each)"
    )]
    EmptySignal {
        /// Number of input channels m.
        inputs: usize,
        /// Number of output channels p.
        outputs: usize,
    },
    /// The input and output records have a different number of samples (rows).
    #[error("input record has {inputs} samples but output record has {outputs}")]
    LengthMismatch {
        /// Rows of the input record.
        inputs: usize,
        /// Rows of the output record.
        outputs: usize,
    },
    /// A NaN or infinite value in the data.
    #[error("non-finite value in {what} at sample {sample}, channel {channel}")]
    NonFinite {
        /// Which record or vector (`"inputs"`, `"outputs"`, a matrix name…).
        what: &'static str,
        /// Sample (row) index.
        sample: usize,
        /// Channel (column) index.
        channel: usize,
    },
    /// Too few samples for the requested number of block rows.
    #[error("too little data: {samples} samples, need at least {needed} for these settings")]
    TooLittleData {
        /// Samples given.
        samples: usize,
        /// Samples needed.
        needed: usize,
    },
    /// A setting is out of its range.
    #[error("invalid settings: {0}")]
    InvalidSettings(&'static str),
    /// A fixed order outside `1..=max` (max = (block rows − 1) · outputs).
    #[error("model order {requested} is not in 1..={max}")]
    InvalidOrder {
        /// The order asked for.
        requested: usize,
        /// The largest order these block rows can identify.
        max: usize,
    },
    /// The input is not persistently exciting of order 2·(block rows): its block Hankel matrix
    /// is (numerically) rank deficient, e.g. a constant input.
    #[error("input is not persistently exciting of order {order}")]
    NotPersistentlyExciting {
        /// The order of excitation required (2 · block rows).
        order: usize,
    },
    /// A least-squares or pseudo-inverse step met a (numerically) rank-deficient matrix.
    #[error("rank-deficient {0}")]
    RankDeficient(&'static str),
    /// The identified A has an eigenvalue on or outside the unit circle.
    #[error("identified model is not stable: spectral radius of A is {spectral_radius}")]
    UnstableModel {
        /// max |λ(A)|.
        spectral_radius: f64,
    },
    /// A matrix or vector has the wrong size.
    #[error("{what} has dimension {found}, expected {expected}")]
    DimensionMismatch {
        /// What was checked.
        what: &'static str,
        /// Expected size.
        expected: usize,
        /// Size found.
        found: usize,
    },
    /// A covariance that must be symmetric positive (semi)definite is not.
    #[error("{0} is not symmetric positive definite")]
    NotPositiveDefinite(&'static str),
    /// The Riccati iteration did not converge (the pair (A, C) is probably not detectable).
    #[error("Riccati iteration did not converge in {iterations} iterations")]
    RiccatiNotConverged {
        /// Iterations spent.
        iterations: usize,
    },
    /// The filter's error dynamics A − K C are not stable, so the estimate would diverge.
    #[error("estimator is not stable: spectral radius of A − K C is {spectral_radius}")]
    UnstableEstimator {
        /// max |λ(A − K C)|.
        spectral_radius: f64,
    },
}
