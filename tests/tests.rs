//! Integration tests: whole nodes over Zenoh in one process.

mod access_control;
mod bridge;
mod calibrate;
mod closed_loop;
mod dashboard;
mod dashboard_browser;
mod experiments;
mod faults;
mod fleet_view;
// Fine-tunes a model: needs the training stack.
#[cfg(feature = "train")]
mod identify;
mod monitor;
mod plant_node;
mod real_jet;
mod router;
mod serial;
mod serial_bridge;
mod sqp_optimum;
mod standby;
mod support;
