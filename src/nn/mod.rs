//! The HyperDNN (paper, Section III.B) and the plain DNN of the Neural DeePC baseline:
//! architecture, weights, the model directory, least-squares refinement and allocation-free
//! inference with Jacobians for the controller.
//!
//! The controller's entry point: [`Model::load`] then [`Model::network`]; per control step
//! [`Network::set_context`] once, then [`Network::evaluate_with_jacobian`] per SQP iterate.
//! `θ_o^LS` and `M` are [`Model::theta_ls`] and [`Model::m`]. A model directory may also be an
//! [`ensemble`] of several such models, which the controller averages.

mod arch;
pub mod ensemble;
mod file;
mod infer;
pub mod lifted;
pub mod metrics;
mod weights;

pub use arch::{Architecture, Preset};
pub use file::{
    matrix_to_rows, DataProvenance, Model, ModelError, ModelMeta, FORMAT_VERSION, META_FILE,
    WEIGHTS_FILE,
};
pub use infer::{JacobianWrt, Network};
pub use weights::{Dense, Weights};
