//! NPV-DeePC for a cold atmospheric pressure plasma jet (APPJ).
//!
//! The core library behind the `appj` tools and the two daemons:
//! - [`plant`]: the simulated jet (model, integrator, noise, distance profiles, thermal dose);
//! - [`limits`]: the input and output constraints of the paper's Table I;
//! - [`scenario`]: the fixed experiments of `shared/docs/scenarios.md`;
//! - [`data`]: recorded time series, the open-loop experiment, scaling and Hankel matrices;
//! - [`nn`]: the HyperDNN and plain DNN: model files, least squares, inference with Jacobians;
//! - [`train`]: training with candle (Adam, clipping, early stopping, condition-number penalty);
//! - [`pipeline`]: the workflows of the `appj` subcommands (gen-data, train, evaluate, study);
//! - [`node`]: the Zenoh run loops of the plant node, kept here so tests can run them in one
//!   process.

pub mod control;
pub mod data;
pub mod experiment;
pub mod limits;
pub mod nn;
pub mod node;
pub mod pipeline;
pub mod plant;
pub mod scenario;
pub mod sysid;
pub mod train;
