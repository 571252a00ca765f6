//! `appj train` and `appj study`: training a model on a time series, and the network study.

use super::{bench_predictor, PipelineError};
use crate::data::{Dataset, Horizons, Scalers, Split, TimeSeries};
use crate::nn::ensemble::{is_ensemble, member_dir_name, member_dirs, save_manifest};
use crate::nn::metrics::Metrics;
use crate::nn::{Architecture, DataProvenance, Model, Preset, Weights, META_FILE};
use crate::train::{self, EpochReport, StopReason, TrainSettings};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// Everything `appj train` needs.
#[derive(Debug, Clone)]
pub struct TrainRequest {
    /// Architecture to train.
    pub arch: Architecture,
    /// Training settings.
    pub settings: TrainSettings,
    /// Chronological split.
    pub split: Split,
    /// A trained model to start from (fine-tuning), with its output layer replaced by its
    /// least-squares `θ_o^LS` (and a linear skip added at zero if `arch` has one and the
    /// model not); `None` starts from random weights.
    pub init_from: Option<PathBuf>,
}

/// What a fine-tuning run starts from: the model in `dir`, whose architecture must be `arch`.
struct Start {
    /// Its weights with the least-squares output layer as the trained one.
    weights: Weights,
    /// Its scalers, which the new data must be scaled with.
    scalers: Scalers,
    /// Its stored metrics, recorded in the new model's provenance.
    metrics: serde_json::Value,
}

fn start_from(dir: &Path, arch: &Architecture) -> Result<Start, PipelineError> {
    let model = Model::load(dir)?;
    // A model without a linear skip starts one with it (the skip from zero); not the other
    // way, which would drop what the skip has learnt.
    let from = &model.meta.architecture;
    let adds_skip = arch.linear_skip && !from.linear_skip;
    let same = from == arch
        || adds_skip
            && Architecture {
                linear_skip: true,
                ..from.clone()
            } == *arch;
    if !same {
        return Err(PipelineError::Init(format!(
            "{} has the architecture {}, not the requested {}",
            dir.display(),
            model.meta.architecture,
            arch
        )));
    }
    let metrics = model.meta.metrics.clone();
    let theta = model.theta_ls();
    let mut weights = model.weights;
    if adds_skip {
        weights.output.w = weights
            .output
            .w
            .clone()
            .resize_horizontally(arch.n_lifted(), 0.0);
    }
    let n = theta.ncols() - 1;
    weights
        .output
        .w
        .columns_mut(0, n)
        .copy_from(&theta.columns(0, n));
    weights.output.b.copy_from(&theta.column(n));
    Ok(Start {
        weights,
        scalers: model.meta.scalers,
        metrics,
    })
}

/// What `appj train` reports.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Metrics of the saved model.
    pub metrics: Metrics,
    /// Best epoch.
    pub best_epoch: usize,
    /// Epochs run.
    pub epochs_run: usize,
    /// Why training stopped.
    pub stop: StopReason,
    /// Wall time of the training loop, s.
    pub train_time_s: f64,
    /// Wall time of the least-squares refinement and metrics, s.
    pub finish_time_s: f64,
}

/// Trains `req` on the time series `ts` and returns the model (not yet saved) and a summary.
pub fn train_model(
    ts: &TimeSeries,
    req: &TrainRequest,
    stop: &AtomicBool,
    on_epoch: &mut dyn FnMut(&EpochReport),
) -> Result<(Model, TrainSummary), PipelineError> {
    // The network predicts what the data measure (Ts and Tg, or Ts alone).
    let arch = Architecture {
        outputs: ts.meta.outputs.clone(),
        ..req.arch.clone()
    };
    let start = match &req.init_from {
        Some(dir) => Some(start_from(dir, &arch)?),
        None => None,
    };
    let data = match &start {
        Some(s) => Dataset::with_scalers(ts, arch.horizons, req.split, s.scalers)?,
        None => Dataset::from_timeseries(ts, arch.horizons, req.split)?,
    };
    let init_record = start.as_ref().map(|s| {
        serde_json::json!({
            "model": req.init_from.as_ref().map(|d| d.display().to_string()),
            "metrics": s.metrics,
        })
    });
    let outcome = train::train(
        &arch,
        &data,
        &req.settings,
        start.map(|s| s.weights),
        stop,
        on_epoch,
    )?;
    let t0 = Instant::now();
    let training = serde_json::json!({
        "settings": req.settings,
        "optimizer": "Adam (candle-nn AdamW with weight_decay 0), f32 on CPU",
        "loss": "mean over batch and outputs of (Y_f - Phi_NN)^2 + lambda_kappa * kappa(col(Phi_HL, 1^T)) on the batch",
        "init_from": init_record,
        "best_epoch": outcome.best_epoch,
        "epochs_run": outcome.history.len(),
        "stop": outcome.stop,
        "train_time_s": outcome.wall_time_s,
        "history": outcome.history,
    });
    let provenance = DataProvenance {
        timeseries: ts.meta.clone(),
        samples: ts.len(),
        split: req.split,
    };
    let (model, metrics) = train::finish(&arch, &data, outcome.weights, provenance, training)?;
    let summary = TrainSummary {
        metrics,
        best_epoch: outcome.best_epoch,
        epochs_run: outcome.history.len(),
        stop: outcome.stop,
        train_time_s: outcome.wall_time_s,
        finish_time_s: t0.elapsed().as_secs_f64(),
    };
    Ok((model, summary))
}

/// How far apart the initialisation seeds of an ensemble's members are: member `j` of an
/// ensemble trained with seed `S` uses `S + 1000 j`, so the ensembles of seeds 1–999 share no
/// network.
pub const MEMBER_SEED_STRIDE: u64 = 1000;

/// The initialisation seed of member `index` (0-based) of an ensemble trained with `seed`.
pub fn member_seed(seed: u64, index: usize) -> u64 {
    seed + MEMBER_SEED_STRIDE * index as u64
}

/// What one member of [`train_and_save`] reports.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MemberSummary {
    /// The member's model directory.
    pub dir: PathBuf,
    /// Its initialisation seed.
    pub seed: u64,
    /// Its training summary.
    pub summary: TrainSummary,
}

/// `appj train`: trains `req` into `out` — one model, or with `members` > 1 an ensemble of
/// that many (`crate::nn::ensemble`), member `j` from seed [`member_seed`]. With
/// `req.init_from` an ensemble, each of its members is fine-tuned (or refitted) into a member
/// of the same index, and `members` must be 1 or its count. Refuses to write a single model
/// over an ensemble or an ensemble over a single model (either would hide the other).
/// `ensemble.json` is written after the last member, so an interrupted run leaves no
/// ensemble that names a missing member; a stop (Ctrl-C) ends the current member with its
/// best weights and starts no other, and the ensemble is the members trained so far.
pub fn train_and_save(
    ts: &TimeSeries,
    req: &TrainRequest,
    members: usize,
    out: &Path,
    stop: &AtomicBool,
    on_epoch: &mut dyn FnMut(usize, &EpochReport),
) -> Result<Vec<MemberSummary>, PipelineError> {
    let starts = req.init_from.as_deref().map(member_dirs).transpose()?;
    let count = match &starts {
        Some(s) if members == 1 || members == s.len() => s.len(),
        Some(s) => {
            return Err(PipelineError::Init(format!(
                "--members {members} with a model of {} member(s); fine-tuning keeps its count",
                s.len()
            )))
        }
        None if members == 0 => {
            return Err(PipelineError::Init(
                "an ensemble needs at least one member".into(),
            ))
        }
        None => members,
    };
    let ensemble = count > 1 || req.init_from.as_deref().is_some_and(is_ensemble);
    if ensemble && out.join(META_FILE).exists() {
        return Err(PipelineError::Init(format!(
            "{} holds a single model; write the ensemble to another directory",
            out.display()
        )));
    }
    if !ensemble && is_ensemble(out) {
        return Err(PipelineError::Init(format!(
            "{} holds an ensemble; write the model to another directory",
            out.display()
        )));
    }
    let mut done = Vec::with_capacity(count);
    for j in 0..count {
        if j > 0 && stop.load(std::sync::atomic::Ordering::Relaxed) {
            break;
        }
        let mut member = req.clone();
        member.settings.seed = member_seed(req.settings.seed, j);
        member.init_from = starts.as_ref().map(|s| s[j].clone());
        let dir = if ensemble {
            out.join(member_dir_name(j))
        } else {
            out.to_path_buf()
        };
        let (model, summary) = train_model(ts, &member, stop, &mut |r| on_epoch(j, r))?;
        model.save(&dir)?;
        done.push(MemberSummary {
            dir,
            seed: member.settings.seed,
            summary,
        });
    }
    if ensemble {
        let names: Vec<String> = (0..done.len()).map(member_dir_name).collect();
        save_manifest(out, &names)?;
    }
    Ok(done)
}

/// One row of the network study.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StudyRow {
    /// Configuration name.
    pub config: String,
    /// Main hidden layers.
    pub main_hidden: Vec<usize>,
    /// Hypernetwork hidden layers.
    pub hyper_hidden: Vec<usize>,
    /// Metrics on the test split.
    pub metrics: Metrics,
    /// Mean time of one forward pass (`set_context` + `evaluate`), µs.
    pub forward_us: f64,
    /// Mean time of forward + Jacobian w.r.t. the future inputs, µs.
    pub forward_jacobian_us: f64,
    /// Training wall time, s.
    pub train_time_s: f64,
    /// Epochs run.
    pub epochs_run: usize,
}

/// `appj study`: trains C1–C5 with identical settings on `ts`.
pub fn study(
    ts: &TimeSeries,
    horizons: Horizons,
    settings: &TrainSettings,
    split: Split,
    stop: &AtomicBool,
    on_epoch: &mut dyn FnMut(Preset, &EpochReport),
) -> Result<Vec<StudyRow>, PipelineError> {
    let mut rows = Vec::new();
    for preset in Preset::ALL {
        let req = TrainRequest {
            arch: preset.architecture(horizons, true),
            settings: settings.clone(),
            split,
            init_from: None,
        };
        let (model, summary) = train_model(ts, &req, stop, &mut |r| on_epoch(preset, r))?;
        let t = bench_predictor(&model, 2000);
        rows.push(StudyRow {
            config: preset.name().to_uppercase(),
            main_hidden: req.arch.main_hidden.clone(),
            hyper_hidden: req.arch.hyper_hidden.clone().unwrap_or_default(),
            metrics: summary.metrics,
            forward_us: t.set_context.mean_us + t.forward.mean_us,
            forward_jacobian_us: t.forward_jacobian_future.mean_us,
            train_time_s: summary.train_time_s,
            epochs_run: summary.epochs_run,
        });
    }
    Ok(rows)
}

/// The study as a markdown table in the layout of the paper's Table "Performance results".
pub fn study_markdown(rows: &[StudyRow]) -> String {
    let mut s = String::from("| | ");
    s += &rows
        .iter()
        .map(|r| r.config.as_str())
        .collect::<Vec<_>>()
        .join(" | ");
    s += " |\n|---|";
    s += &"---|".repeat(rows.len());
    s += "\n";
    let mut line = |name: &str, f: &dyn Fn(&StudyRow) -> String| {
        s += &format!("| {name} | ");
        s += &rows.iter().map(f).collect::<Vec<_>>().join(" | ");
        s += " |\n";
    };
    line("main network", &|r| format!("{:?}", r.main_hidden));
    line("hypernetwork", &|r| format!("{:?}", r.hyper_hidden));
    line("MSE (°C²)", &|r| format!("{:.3}", r.metrics.test_mse));
    line("BFR (%)", &|r| format!("{:.2}", r.metrics.test_bfr_percent));
    line("κ", &|r| format!("{:.2}", r.metrics.kappa));
    line("ς_min (/√K)", &|r| format!("{:.3}", r.metrics.sigma_min));
    line("forward pass (µs)", &|r| format!("{:.1}", r.forward_us));
    line("forward + Jacobian (µs)", &|r| {
        format!("{:.1}", r.forward_jacobian_us)
    });
    line("training (s)", &|r| format!("{:.0}", r.train_time_s));
    line("epochs", &|r| r.epochs_run.to_string());
    s
}

#[cfg(test)]
mod tests {
    use super::super::{evaluate_members, evaluate_model, load_or_generate, recorded_generator};
    use super::*;
    use crate::data::GenerateSettings;

    /// The data of a tiny open-loop experiment and a two-epoch C1 training of them from `seed`:
    /// a training run in a fraction of a second.
    fn tiny_training(seed: u64) -> (GenerateSettings, TimeSeries, TrainRequest) {
        let gen = GenerateSettings {
            samples: 700,
            seed: 5,
            ..GenerateSettings::default()
        };
        let ts = load_or_generate(None, &gen).unwrap();
        let req = TrainRequest {
            arch: Preset::C1.architecture(Horizons::default(), true),
            settings: TrainSettings {
                epochs: 2,
                batch_size: 32,
                seed,
                ..TrainSettings::default()
            },
            split: Split::default(),
            init_from: None,
        };
        (gen, ts, req)
    }

    #[test]
    fn evaluate_regenerates_the_recorded_data_and_reproduces_the_stored_metrics() {
        let (gen, ts, req) = tiny_training(TrainSettings::default().seed);
        let stop = AtomicBool::new(false);
        let (model, summary) = train_model(&ts, &req, &stop, &mut |_| {}).unwrap();
        assert_eq!(summary.epochs_run, 2);
        let dir = std::env::temp_dir().join(format!("appj-pipeline-{}", std::process::id()));
        model.save(&dir).unwrap();
        assert_eq!(
            recorded_generator(&Model::load(&dir).unwrap()).unwrap(),
            gen
        );
        let fresh = evaluate_model(&dir, None).unwrap();
        let stored: Metrics = serde_json::from_value(model.meta.metrics.clone()).unwrap();
        // Same data, same network (weights stored as f32, trained in f32): same metrics.
        assert!((fresh.test_mse - stored.test_mse).abs() < 1e-9 * (1.0 + stored.test_mse));
        assert!((fresh.kappa - stored.kappa).abs() < 1e-9 * stored.kappa);
        assert!((fresh.val_mse - stored.val_mse).abs() < 1e-9 * (1.0 + stored.val_mse));
        // The validation metrics are the validation split's, not a copy of the test split's.
        assert_ne!(fresh.val_mse, fresh.test_mse);
        assert!(fresh.val_bfr_percent > 0.0 && fresh.val_bfr_percent <= 100.0);
        assert_eq!(fresh.train_columns, stored.train_columns);
        let t = bench_predictor(&model, 10);
        assert!(t.forward.mean_us > 0.0 && t.forward_jacobian_full.mean_us > 0.0);

        // Fine-tuning from the saved model: an interrupted run keeps it (with its least-squares
        // output layer), and another architecture is refused by name.
        let tune = TrainRequest {
            init_from: Some(dir.clone()),
            ..req.clone()
        };
        let raised = AtomicBool::new(true);
        let (tuned, s) = train_model(&ts, &tune, &raised, &mut |_| {}).unwrap();
        assert_eq!(s.stop, StopReason::Interrupted);
        assert_eq!(tuned.weights.fixed, model.weights.fixed);
        assert_eq!(tuned.weights.hyper, model.weights.hyper);
        assert!(
            (tuned.weights.trained_theta() - model.theta_ls())
                .abs()
                .max()
                < 1e-12
        );
        assert!((s.metrics.test_mse - stored.test_mse).abs() < 1e-9 * (1.0 + stored.test_mse));
        assert!(tuned.meta.training["init_from"]["metrics"].is_object());
        // A fine-tune that runs its epochs moves the weights from the start model's, keeps
        // its scalers and records where it started.
        let (ran, s) = train_model(&ts, &tune, &stop, &mut |_| {}).unwrap();
        assert_eq!(s.epochs_run, 2);
        assert_ne!(ran.weights.hyper, model.weights.hyper);
        assert_eq!(ran.meta.scalers, model.meta.scalers);
        assert_eq!(
            ran.meta.training["init_from"]["model"],
            serde_json::json!(dir.display().to_string())
        );
        // On other data the start model's scaling is kept, not refitted.
        let other_ts = load_or_generate(None, &GenerateSettings { seed: 6, ..gen }).unwrap();
        let refit = Dataset::from_timeseries(&other_ts, Horizons::default(), Split::default())
            .unwrap()
            .scalers;
        assert_ne!(refit, model.meta.scalers);
        let (on_other, _) = train_model(&other_ts, &tune, &raised, &mut |_| {}).unwrap();
        assert_eq!(on_other.meta.scalers, model.meta.scalers);
        // A refit (no epochs) keeps the network and gives the least-squares output layer of
        // its features on the new data: the normal equations, solved by Cholesky, agree with
        // the stored θ_LS (an SVD solve).
        let refit_req = TrainRequest {
            settings: TrainSettings {
                epochs: 0,
                ..tune.settings.clone()
            },
            ..tune.clone()
        };
        let (refitted, _) = train_model(&other_ts, &refit_req, &stop, &mut |_| {}).unwrap();
        assert_eq!(refitted.weights.fixed, model.weights.fixed);
        assert_eq!(refitted.weights.hyper, model.weights.hyper);
        let data = Dataset::with_scalers(
            &other_ts,
            Horizons::default(),
            Split::default(),
            model.meta.scalers,
        )
        .unwrap();
        let (phi, _) = refitted.network().predict_batch(&data.train);
        let x = crate::nn::lifted::with_ones_row(&phi);
        let normal = (&x * x.transpose()).cholesky().unwrap();
        let theta = normal.solve(&(&x * data.train.y_f.transpose())).transpose();
        let theta_ls = refitted.theta_ls();
        assert!(
            (&theta - &theta_ls).abs().max() < 1e-6 * (1.0 + theta_ls.abs().max()),
            "θ_LS differs from the normal equations' solution"
        );
        assert!(
            (&theta_ls - model.theta_ls()).abs().max() > 1e-6,
            "not refitted"
        );
        let other = TrainRequest {
            arch: Preset::C2.architecture(Horizons::default(), true),
            ..tune
        };
        let err = train_model(&ts, &other, &stop, &mut |_| {}).unwrap_err();
        assert!(
            matches!(err, PipelineError::Init(ref m) if m.contains("architecture")),
            "{err}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// `appj train --linear-skip`: the refit of a model without a skip keeps its network and
    /// fits `θ` over `[φ_HL; u_NN; 1]` (the normal equations agree), which fits the training
    /// part no worse than the features alone; the flag survives the model file, a model
    /// without it writes no such key, and training with it from scratch or fine-tuning from a
    /// skip model runs.
    #[test]
    fn a_linear_skip_is_fitted_beside_the_network_by_least_squares() {
        use nalgebra::DMatrix;
        let (_, ts, req) = tiny_training(3);
        let stop = AtomicBool::new(false);
        let root = std::env::temp_dir().join(format!("appj-skip-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let plain_dir = root.join("plain");
        let (plain, _) = train_model(&ts, &req, &stop, &mut |_| {}).unwrap();
        plain.save(&plain_dir).unwrap();
        let json = std::fs::read_to_string(plain_dir.join("model.json")).unwrap();
        assert!(!json.contains("linear_skip"), "a plain model names no skip");
        let skip_arch = Architecture {
            linear_skip: true,
            ..req.arch.clone()
        };
        let refit = TrainRequest {
            arch: skip_arch.clone(),
            settings: TrainSettings {
                epochs: 0,
                ..req.settings.clone()
            },
            init_from: Some(plain_dir.clone()),
            ..req.clone()
        };
        let (skip, _) = train_model(&ts, &refit, &stop, &mut |_| {}).unwrap();
        assert!(skip.meta.architecture.linear_skip);
        assert!(
            skip.weights.fixed == plain.weights.fixed && skip.weights.hyper == plain.weights.hyper
        );
        let data = Dataset::with_scalers(
            &ts,
            Horizons::default(),
            Split::default(),
            plain.meta.scalers,
        )
        .unwrap();
        // Φ built here from the plain network's features and the windows themselves.
        let (phi_hl, _) = plain.network().predict_batch(&data.train);
        let (n_l, k) = phi_hl.shape();
        let n_in = data.train.u_nn.nrows();
        let mut x = DMatrix::from_element(n_l + n_in + 1, k, 1.0);
        x.rows_mut(0, n_l).copy_from(&phi_hl);
        x.rows_mut(n_l, n_in).copy_from(&data.train.u_nn);
        let normal = (&x * x.transpose()).cholesky().unwrap();
        let theta = normal.solve(&(&x * data.train.y_f.transpose())).transpose();
        let theta_ls = skip.theta_ls();
        assert_eq!(theta_ls.shape(), (theta.nrows(), n_l + n_in + 1));
        assert!(
            (&theta - &theta_ls).abs().max() < 1e-6 * (1.0 + theta_ls.abs().max()),
            "θ_LS with the skip differs from the normal equations' solution"
        );
        let train_mse = |m: &Model| {
            let (_, y) = m.network().predict_batch(&data.train);
            (y - &data.train.y_f).map(|e| e * e).mean()
        };
        assert!(train_mse(&skip) <= train_mse(&plain) + 1e-12);
        let skip_dir = root.join("skip");
        skip.save(&skip_dir).unwrap();
        let loaded = Model::load(&skip_dir).unwrap();
        assert_eq!(loaded.meta.architecture, skip_arch);
        assert_eq!(loaded.theta_ls(), theta_ls);
        let fine_tune = TrainRequest {
            settings: TrainSettings {
                epochs: 1,
                ..req.settings.clone()
            },
            init_from: Some(skip_dir),
            ..refit.clone()
        };
        let (tuned, s) = train_model(&ts, &fine_tune, &stop, &mut |_| {}).unwrap();
        assert_eq!(s.epochs_run, 1);
        assert!(tuned.meta.architecture.linear_skip);
        let dropped = TrainRequest {
            arch: req.arch.clone(),
            ..fine_tune.clone()
        };
        let err = train_model(&ts, &dropped, &stop, &mut |_| {}).unwrap_err();
        assert!(
            matches!(err, PipelineError::Init(ref m) if m.contains("linear skip")),
            "{err}"
        );
        let scratch = TrainRequest {
            arch: skip_arch,
            ..req.clone()
        };
        let (fresh, _) = train_model(&ts, &scratch, &stop, &mut |_| {}).unwrap();
        assert_eq!(fresh.theta_ls().ncols(), n_l + n_in + 1);
        std::fs::remove_dir_all(&root).unwrap();
    }

    /// `appj train --members 2`: two members from two seeds, listed after both are written;
    /// a refit of the ensemble keeps its count and each member's network; writing an ensemble
    /// over a single model, or a count that does not match the start, is refused.
    #[test]
    fn an_ensemble_is_trained_member_by_member_and_refitted_as_one() {
        use crate::nn::ensemble::{load_members, member_dirs, ENSEMBLE_FILE};
        let (_, ts, req) = tiny_training(7);
        let stop = AtomicBool::new(false);
        let root = std::env::temp_dir().join(format!("appj-ensemble-train-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let out = root.join("ens");
        let done = train_and_save(&ts, &req, 2, &out, &stop, &mut |_, _| {}).unwrap();
        assert_eq!(
            done.iter().map(|m| m.seed).collect::<Vec<_>>(),
            vec![7, 7 + MEMBER_SEED_STRIDE]
        );
        assert_eq!(
            member_dirs(&out).unwrap(),
            vec![out.join("member-1"), out.join("member-2")]
        );
        let members = load_members(&out).unwrap();
        assert_ne!(members[0].weights, members[1].weights);
        // Member 1 is what a single model of the same seed is.
        let single = root.join("single");
        train_and_save(&ts, &req, 1, &single, &stop, &mut |_, _| {}).unwrap();
        assert!(!single.join(ENSEMBLE_FILE).exists());
        assert_eq!(Model::load(&single).unwrap().weights, members[0].weights);

        let refit_req = TrainRequest {
            settings: TrainSettings {
                epochs: 0,
                ..req.settings.clone()
            },
            init_from: Some(out.clone()),
            ..req.clone()
        };
        let refitted = root.join("refitted");
        let done = train_and_save(&ts, &refit_req, 1, &refitted, &stop, &mut |_, _| {}).unwrap();
        assert_eq!(done.len(), 2);
        for (a, b) in load_members(&refitted).unwrap().iter().zip(&members) {
            assert_eq!(a.weights.fixed, b.weights.fixed);
        }

        let e = train_and_save(&ts, &req, 2, &single, &stop, &mut |_, _| {}).unwrap_err();
        assert!(e.to_string().contains("single model"), "{e}");
        let e = train_and_save(&ts, &req, 1, &out, &stop, &mut |_, _| {}).unwrap_err();
        assert!(e.to_string().contains("holds an ensemble"), "{e}");
        let e =
            train_and_save(&ts, &refit_req, 3, &root.join("x"), &stop, &mut |_, _| {}).unwrap_err();
        assert!(e.to_string().contains("2 member"), "{e}");
        assert!(!root.join("x").exists());
        std::fs::remove_dir_all(&root).unwrap();
    }

    /// Every shipped model's `model.json` states the metrics that evaluating it on the
    /// regenerated data gives, so the numbers in the docs can be checked from the files; the
    /// κ-regularised C3 meets the HyperDNN targets (BFR ≥ 92.8 %, κ ≤ 3).
    #[test]
    fn shipped_models_reproduce_their_stored_metrics() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        let seeds = (1..=5).map(|s| format!("seeds/c3-seed{s}"));
        let names: Vec<String> = ["npv-c3", "npv-c3-kappa3", "neural-dnn"]
            .into_iter()
            .map(str::to_owned)
            .chain(seeds)
            .collect();
        // Seed 1 of the robustness models is the default recipe's default seed: the shipped
        // NPV-DeePC model itself, an ensemble of three.
        let members = (1..=3).flat_map(|j| {
            ["weights.safetensors", "model.json"].map(move |f| format!("member-{j}/{f}"))
        });
        for file in std::iter::once("ensemble.json".to_owned()).chain(members) {
            let read = |dir: &str| std::fs::read(root.join(dir).join(&file)).unwrap();
            assert!(read("npv-c3") == read("seeds/c3-seed1"), "{file} differs");
        }
        let evaluated = names.iter().flat_map(|name| {
            // The data are regenerated once per directory, not once per member.
            let members = evaluate_members(&root.join(name), None).unwrap();
            let ensemble = name == "npv-c3" || name.starts_with("seeds/");
            assert_eq!(members.len(), if ensemble { 3 } else { 1 }, "{name}");
            members.into_iter().map(move |(d, m)| (name.as_str(), d, m))
        });
        for (name, dir, fresh) in evaluated {
            let stored = Model::load(&dir).unwrap().meta.metrics;
            let fresh = serde_json::to_value(fresh).unwrap();
            let stored = stored.as_object().expect("metrics are an object");
            assert!(stored.contains_key("kappa") && stored.contains_key("test_bfr_percent"));
            // Files written before the validation metrics existed lack them; the rest agree.
            for (key, value) in stored {
                let (a, b) = (value.as_f64().unwrap(), fresh[key].as_f64().unwrap());
                assert!(
                    (a - b).abs() <= 1e-9 * (1.0 + a.abs()),
                    "{name} {key}: {a} vs {b}"
                );
            }
            if name == "npv-c3-kappa3" {
                let (bfr, kappa) = (
                    fresh["test_bfr_percent"].as_f64().unwrap(),
                    fresh["kappa"].as_f64().unwrap(),
                );
                assert!(bfr >= 92.8 && kappa <= 3.0, "BFR {bfr} %, κ {kappa}");
            }
        }
    }
}
