//! NPV-DeePC for a cold atmospheric pressure plasma jet (APPJ).
//!
//! The core library behind the `appj` tools and the two daemons:
//! - [`plant`]: the simulated jet (model, integrator, noise, distance profiles, thermal dose);
//! - [`calibrate`]: a plant variant fitted to a recording by its free-run error (`appj calibrate`);
//! - [`limits`]: the input and output constraints of the paper's Table I;
//! - [`signals`]: the outputs a jet measures (Ts; Ts and Tg), declared once;
//! - [`scenario`]: the fixed experiments of `shared/docs/scenarios.md`;
//! - [`schedule`]: the `start_s:value,…` syntax of distance profiles and reference schedules;
//! - [`data`]: recorded time series, the open-loop experiment, scaling and Hankel matrices;
//! - [`nn`]: the HyperDNN and plain DNN: model files, least squares, inference with Jacobians;
//! - [`train`]: training with candle (Adam, clipping, early stopping, condition-number penalty;
//!   the `train` feature, on by default);
//! - [`plot`]: figures of runs (experiment reports, `appj plot` of recordings); [`records`]:
//!   reading CSV records by column name;
//! - [`pipeline`]: the workflows of the `appj` subcommands (gen-data, train, evaluate, study);
//! - [`control`]: the predictive controllers; [`sysid`]: subspace identification for MPC;
//! - [`predict_bench`]: every predictor class scored on recordings of a jet, side by side;
//! - [`experiment`]: the paper's experiments in lock-step simulation, their metrics and figures;
//! - [`fuzz`]: structure-aware fuzzing of every decoder (`appj fuzz`);
//! - [`identify`]: learning a jet through its topics (open-loop excitation under a safety
//!   supervisor, recorded sample by sample);
//! - [`soak`]: the report of a long run of the separate processes (`launch-scripts/soak.sh`);
//! - [`app`]: the `appj` program (its arguments and subcommands; not in the unit-test build);
//! - [`cli`]: what the command-line tools share (standard output that a closed pipe ends
//!   quietly, the exit code);
//! - [`node`]: the Zenoh run loops of the plant, bridge, controller, monitor and dashboard, kept here so
//!   tests can run them in one process.

// Not in the unit-test build: see the module's documentation.
#[cfg(not(test))]
pub mod app;
pub mod calibrate;
pub mod cli;
pub mod control;
pub mod data;
pub mod experiment;
pub mod fuzz;
pub mod horizons;
pub mod identify;
pub mod jet;
pub mod limits;
pub mod nn;
pub mod node;
pub mod pipeline;
pub mod plant;
pub mod plot;
pub mod predict_bench;
pub mod records;
pub mod scenario;
pub mod schedule;
pub mod signals;
pub mod soak;
pub mod sysid;
pub mod train;
