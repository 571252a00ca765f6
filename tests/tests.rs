//! Integration tests: whole nodes over Zenoh in one process.

mod closed_loop;
mod monitor;
mod plant_node;
mod support;
