//! Integration tests of `plant-node`: one binary with modules (as appj's `tests/tests.rs`), which
//! keeps link time down.

#[path = "../../tests/support/process.rs"]
mod process;

mod cli;
mod restart;
