//! `controller-node`: the NPV-DeePC controller daemon on Zenoh.
//!
//! The controller's run loop is not built yet (it follows the controllers issue); until then this
//! binary says so and exits with an error rather than pretending to control the jet.

use std::process::ExitCode;

fn main() -> ExitCode {
    eprintln!("controller-node: the controller daemon is not implemented yet; see the README's status section");
    ExitCode::from(2)
}
