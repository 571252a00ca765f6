//! NPV-DeePC for a cold atmospheric pressure plasma jet (APPJ).
//!
//! The core library behind the `appj` tools and the two daemons:
//! - [`plant`]: the simulated jet (model, integrator, noise, distance profiles, thermal dose);
//! - [`limits`]: the input and output constraints of the paper's Table I;
//! - [`scenario`]: the fixed experiments of `shared/docs/scenarios.md`;
//! - [`node`]: the Zenoh run loops of the plant node, kept here so tests can run them in one
//!   process.

pub mod control;
pub mod experiment;
pub mod limits;
pub mod node;
pub mod plant;
pub mod scenario;
pub mod sysid;
