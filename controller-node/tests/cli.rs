//! The `controller-node` binary, run as a user or a launch script runs it.

#[path = "../../tests/support/process.rs"]
mod process;

use process::{endpoint, free_port, Daemon, Signal};
use std::path::Path;
use std::time::Duration;

/// Ctrl-C stops the controller daemon with success once it has loaded the shipped model and
/// is waiting for measurements.
#[test]
fn ctrl_c_stops_the_controller_daemon_cleanly() {
    let ep = endpoint(free_port());
    let args = ["run", "--jet", "interrupted", "--listen", &ep];
    // The workspace root, where the default model paths (`models/…`) resolve.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let mut controller = Daemon::start(env!("CARGO_BIN_EXE_controller-node"), &args, root);
    controller.expect_log("controller node running", Duration::from_secs(60));
    let log = controller.stop_cleanly(Signal::SIGINT);
    assert!(log.contains("controller node stopped"), "{log}");
}
