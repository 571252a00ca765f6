//! Integration tests of `controller-node`: one binary with modules (as appj's `tests/tests.rs`), which
//! keeps link time down.

#[path = "../../tests/support/process.rs"]
mod process;

mod cli;
mod failover;
