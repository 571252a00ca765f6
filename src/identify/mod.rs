//! `appj identify`: learns a jet through its topics. It drives whatever answers on
//! `appj/{jet}/…` (the plant node or a hardware bridge) with the open-loop excitation of
//! `gen-data` (random levels and holds of P and q within the jet's input bounds: Table I, or a
//! jet file's `[limits]`), published as setpoints, and records the measured `(u, y, d)` sample
//! by sample as a recording that `appj train --data` reads (see [`crate::data::recording`]).
//! The recording holds the outputs the jet measures (its jet file's `outputs`): Ts and Tg for
//! the paper's jet, Ts only for the lab's.
//!
//! A [`Supervisor`] keeps the jet safe: it lowers the power when a measured temperature, or the
//! level it is heading for, comes within a margin of its bound, and limits every move that heats
//! so that the next sample stays below the bound. Gaps in the sequence numbers and restarts of
//! the plant stay gaps in the recording.

mod core;
mod net;
mod supervisor;

pub use self::core::{IdentifyCore, IdentifyCounters, IdentifySettings, IdentifyStep};
pub use net::{run_identify, IdentifyProgress, IdentifyReport};
pub use supervisor::{Intervention, Measured, Supervisor, SupervisorSettings};

#[cfg(test)]
mod tests;
