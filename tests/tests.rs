//! Integration tests: whole nodes over Zenoh in one process.

mod monitor;
mod plant_node;
mod support;
