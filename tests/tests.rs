//! Integration tests: whole nodes over Zenoh in one process.

mod bridge;
mod closed_loop;
mod faults;
mod monitor;
mod plant_node;
mod support;
