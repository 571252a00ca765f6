//! The lab's real jet, from its recordings in `shared/real-appj/` (beside the repository; not
//! copied into it): the lab CSV files read wherever a recording is, and `appj predict-bench`;
//! and a jet that measures Ts only (a made-up one, no recordings needed) through training.
//!
//! Without the recordings these tests fail in CI (`CI=true`) and, on a user's machine, do not
//! run and say so on stderr.

use std::path::PathBuf;
use std::process::Command;

/// Where the recordings come from, for the message when they are missing.
const SOURCE: &str = "the public repositories kchan45/BO4Policy_Search_Plasma and \
    kchan45/APPJ_Control (MIT licence), as shared/real-appj/README.md lists them";

/// The directory of the recordings, or `None` (after failing in CI, or saying so elsewhere)
/// where the test cannot run.
fn recordings() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/real-appj");
    if dir.join("appj_mesbah_2022-09-22_ol.csv").is_file() {
        return Some(dir);
    }
    crate::support::tools::unavailable(
        "a real-jet test",
        &format!("the recordings are not at {}", dir.display()),
        &format!("put them there, from {SOURCE}"),
    );
    None
}

fn appj(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_appj"))
        .args(args)
        .output()
        .expect("run appj")
}

#[test]
fn predict_bench_scores_every_class_on_the_real_files_as_json() {
    let Some(dir) = recordings() else { return };
    let f2022 = dir.join("appj_mesbah_2022-09-22_ol.csv");
    let f2019 = dir.join("appj_mesbah_2019-10-16_ol_glass.csv");
    let out = appj(&[
        "predict-bench",
        "--resample",
        "0.5",
        "--distance-mm",
        "4",
        "--json",
        "--data",
        f2022.to_str().unwrap(),
        f2019.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    // Two classes × two training files × two test files.
    assert_eq!(rows.len(), 8, "{rows:#?}");
    for r in &rows {
        for key in ["model", "train_file", "test_file", "split"] {
            assert!(r[key].is_string(), "{key} in {r}");
        }
        let split = r["split"].as_str().unwrap();
        assert_eq!(
            split == "held_out",
            r["train_file"] == r["test_file"],
            "{r}"
        );
        for h in ["1", "5", "10", "20"] {
            let e = r["rmse_c"][h].as_f64().unwrap();
            assert!(e.is_finite() && e > 0.0, "{h} in {r}");
        }
        assert!(r["free_run_bfr_percent"].as_f64().unwrap().is_finite());
        // Errors grow with the horizon on a jet with a slow mode.
        assert!(
            r["rmse_c"]["1"].as_f64() < r["rmse_c"]["20"].as_f64(),
            "{r}"
        );
    }
    // The ARX baseline on the 2022 file's held-out part, as docs/real-jet.md reports it
    // (0.83 °C at 10 steps): within 0.3 °C of it and well under the spread of Ts.
    let arx = rows
        .iter()
        .find(|r| {
            r["model"] == "arx3-sat"
                && r["split"] == "held_out"
                && r["train_file"] == "appj_mesbah_2022-09-22_ol.csv"
        })
        .unwrap();
    let e10 = arx["rmse_c"]["10"].as_f64().unwrap();
    assert!((e10 - 0.83).abs() < 0.3, "{arx}");
}

#[test]
fn an_irregular_real_file_is_refused_by_line_unless_resampled() {
    let Some(dir) = recordings() else { return };
    let f2019 = dir.join("appj_mesbah_2019-10-16_ol_glass.csv");
    let out = appj(&["predict-bench", "--data", f2019.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("irregular sampling") && err.contains("line 2 (2 s after line 1)"),
        "{err}"
    );
    // A file without a distance column needs one declared, and nothing is invented.
    let f2020 = dir.join("appj_mesbah_2020-12-07_grid.csv");
    let out = appj(&["predict-bench", "--data", f2020.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--distance-mm"),
        "{err}"
    );
}

/// DeePC's Hankel predictor and MPC's identified model are built from a real jet's recording,
/// which has no Tg: they predict Ts alone and run the tracking experiment (on the simulator,
/// another jet than the recording's: the point is the path, not the figure).
#[test]
fn deepc_and_mpc_are_built_from_a_ts_only_recording() {
    let Some(dir) = recordings() else { return };
    let f2022 = dir.join("appj_mesbah_2022-09-22_ol.csv");
    let out_dir = crate::support::tempdir("ts-only-deepc");
    for controller in ["deepc", "mpc"] {
        let run = out_dir.join(controller);
        let out = appj(&[
            "experiment",
            "tracking",
            "--controller",
            controller,
            "--distance-mm",
            "4",
            "--data",
            f2022.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{controller}: {err}");
        let results: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("results.json")).unwrap())
                .unwrap();
        let r = &results[0];
        assert_eq!(r["controller"], controller);
        assert!(r["rmse_c"].as_f64().is_some_and(f64::is_finite), "{r}");
        assert_eq!(r["fallbacks"], 0, "{r}");
    }
    std::fs::remove_dir_all(out_dir).unwrap();
}

/// A Ts-only lab file of a made-up jet (a first-order response to a saturating power), with
/// the lab's row convention, `rows` rows at 0.5 s.
fn synthetic_lab_csv(rows: usize) -> String {
    let mut text = String::from("t_s,power_w,flow_slm,ts_c\n");
    let mut ts = 30.0;
    for k in 0..rows {
        let p = 1.5 + 0.5 * ((k / 17) % 6) as f64;
        let q = 2.0 + ((k / 23) % 4) as f64;
        text += &format!("{},{p},{q},{ts:.3}\n", k as f64 * 0.5);
        ts += 0.1 * (25.0 + 6.0 * p.min(3.0) - 0.8 * q - ts);
    }
    text
}

/// Trains a C1 model of Ts alone on 600 rows of `synthetic_lab_csv` in `dir/model` for
/// `epochs` epochs, with `extra` flags, and returns the model directory and its `model.json`.
fn train_on_a_synthetic_lab_file(
    dir: &std::path::Path,
    epochs: &str,
    extra: &[&str],
) -> (PathBuf, serde_json::Value) {
    let csv = dir.join("jet.csv");
    std::fs::write(&csv, synthetic_lab_csv(600)).unwrap();
    let model = dir.join("model");
    let mut args = vec![
        "train",
        "--config",
        "c1",
        "--epochs",
        epochs,
        "--distance-mm",
        "4",
    ];
    args.extend_from_slice(extra);
    args.extend([
        "--data",
        csv.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
    ]);
    let out = appj(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta =
        serde_json::from_str(&std::fs::read_to_string(model.join("model.json")).unwrap()).unwrap();
    (model, meta)
}

#[test]
fn a_ts_only_model_is_trained_evaluated_and_controls() {
    let dir = crate::support::tempdir("ts-only-model");
    let (model, meta) = train_on_a_synthetic_lab_file(&dir, "3", &[]);
    let csv = dir.join("jet.csv");
    assert_eq!(meta["architecture"]["outputs"], serde_json::json!(["ts_c"]));
    assert!(meta["scalers"].get("tg_c").is_none(), "{}", meta["scalers"]);
    assert_eq!(
        meta["data"]["timeseries"]["outputs"],
        serde_json::json!(["ts_c"])
    );
    // Ts only: the Hankel columns hold 3 values per past sample, 2 per future one.
    assert_eq!(
        meta["theta_ls"].as_array().unwrap().len(),
        10,
        "n_y N rows of θ"
    );
    let out = appj(&[
        "evaluate",
        "--distance-mm",
        "4",
        "--model",
        model.to_str().unwrap(),
        "--data",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let metrics: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        metrics["test_bfr_ts_percent"].as_f64().is_some(),
        "{metrics}"
    );
    assert!(metrics.get("test_bfr_tg_percent").is_none(), "{metrics}");
    // NPV-DeePC on the model of Ts alone: its window and its QP hold Ts alone, and it keeps
    // the bounds on the simulator (another jet than the one it learnt, three epochs).
    let run = dir.join("run");
    let out = appj(&[
        "experiment",
        "tracking",
        "--controller",
        "npv",
        "--model",
        model.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("results.json")).unwrap()).unwrap();
    assert!(
        results[0]["rmse_c"].as_f64().is_some_and(f64::is_finite),
        "{results}"
    );
    // On a calibrated variant without --reference or --distance, the run its file names
    // (`tracking_reference`, `tracking_distance`): 52, 48, 50 °C at 4 mm.
    let calibrated = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("configs/plants/calibrated/mesbah-2022.toml");
    let out = appj(&[
        "experiment",
        "tracking",
        "--controller",
        "npv",
        "--plant",
        calibrated.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let trace = std::fs::read_to_string(run.join("traces/tracking-noise-free-npv.csv")).unwrap();
    let header: Vec<&str> = trace.lines().next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (t, d, r) = (column("t_s"), column("distance_mm"), column("ts_ref_c"));
    for line in trace.lines().skip(1) {
        let cells: Vec<f64> = line
            .split(',')
            .map(|c| c.parse().unwrap_or(f64::NAN))
            .collect();
        assert_eq!(cells[d], 4.0, "{line}");
        let want = match cells[t] {
            x if x < 25.0 => 52.0,
            x if x < 55.0 => 48.0,
            _ => 50.0,
        };
        assert_eq!(cells[r], want, "{line}");
    }
    std::fs::remove_dir_all(dir).unwrap();
}

/// A model trained for a slow jet's horizons (`--t-ini 10 --horizon 20`) stores them; a
/// controller configured for others refuses it and says what to set, and one configured for
/// them (`configs/control-slow-jet.toml`) runs.
#[test]
fn a_model_of_longer_horizons_serves_a_controller_configured_for_them() {
    let dir = crate::support::tempdir("long-horizons");
    let (model, meta) =
        train_on_a_synthetic_lab_file(&dir, "2", &["--t-ini", "10", "--horizon", "20"]);
    let horizons = &meta["architecture"]["horizons"];
    assert_eq!(horizons["t_ini"], 10, "{horizons}");
    assert_eq!(horizons["n"], 20, "{horizons}");
    assert_eq!(
        meta["theta_ls"].as_array().unwrap().len(),
        20,
        "n_y N rows of θ"
    );
    let run = |config: Option<&std::path::Path>| {
        let mut args = vec![
            "experiment".to_owned(),
            "tracking".into(),
            "--controller".into(),
            "npv".into(),
            "--model".into(),
            model.display().to_string(),
            "--out".into(),
            dir.join("run").display().to_string(),
        ];
        if let Some(c) = config {
            args.extend(["--config".into(), c.display().to_string()]);
        }
        appj(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    // The shipped configuration plans over T_ini 5, N 10.
    let out = run(None);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("T_ini 10 N 20") && err.contains("--t-ini 5 --horizon 10"),
        "{err}"
    );
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs/control-slow-jet.toml");
    let out = run(Some(&config));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let results: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("run").join("results.json")).unwrap(),
    )
    .unwrap();
    assert!(
        results[0]["rmse_c"].as_f64().is_some_and(f64::is_finite),
        "{results}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_shipped_calibrated_variants_free_run_their_recordings_as_their_headers_say() {
    use appj::data::lab::{self, LabCsvOptions};
    let Some(dir) = recordings() else { return };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    // (variant, recording, how it was read, samples skipped, held-out BFR of its header).
    let cases = [
        (
            "mesbah-2022",
            "appj_mesbah_2022-09-22_ol.csv",
            None,
            0,
            78.8,
        ),
        (
            "mesbah-2020",
            "appj_mesbah_2020-12-07_grid.csv",
            None,
            3,
            84.0,
        ),
        (
            "mesbah-2019-glass",
            "appj_mesbah_2019-10-16_ol_glass.csv",
            Some(1.3),
            0,
            69.5,
        ),
    ];
    for (variant, file, resample_s, skip, bfr) in cases {
        let path = root.join(format!("configs/plants/calibrated/{variant}.toml"));
        let model = appj::plant::PlantModel::load(&path).unwrap();
        let options = LabCsvOptions {
            resample_s,
            distance_mm: Some(4.0),
            ..LabCsvOptions::default()
        };
        let ts = lab::read(&dir.join(file), &options).unwrap();
        let n = ts.len();
        let cut = n - ((n - skip) as f64 * 0.3).round() as usize;
        let sim = appj::calibrate::simulate(&model, &ts, skip..n).unwrap();
        let score = sim.score(&ts, cut..n);
        assert!(
            (score.bfr_percent - bfr).abs() < 0.15,
            "{variant}: held-out BFR {:.2} %, its header says {bfr} %",
            score.bfr_percent
        );
    }
}

#[test]
fn horizons_measures_the_real_jets_step_response_as_its_readme_does() {
    let Some(dir) = recordings() else { return };
    let f2022 = dir.join("appj_mesbah_2022-09-22_ol.csv");
    let f2020 = dir.join("appj_mesbah_2020-12-07_grid.csv");
    let out = appj(&[
        "horizons",
        "--distance-mm",
        "4",
        "--json",
        "--data",
        f2022.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let json = &stdout[stdout.find("\n[").expect("the JSON after the table")..];
    let rows: Vec<serde_json::Value> = serde_json::from_str(json).unwrap();
    let fractions = rows[0]["response"]["fractions"].as_array().unwrap();
    // shared/real-appj/README.md, measured there independently over the file's 43 steps of
    // more than 1 °C: 22 % of the change after two samples, 55 % after ten (5 s), 74 % after
    // twenty, 93 % after forty.
    for (samples, readme) in [(2, 0.22), (10, 0.55), (20, 0.74), (40, 0.93)] {
        let f = fractions[samples - 1].as_f64().unwrap();
        assert!((f - readme).abs() < 0.015, "{samples} samples: {f}");
    }
    assert!(
        (40..=43).contains(&rows[0]["response"]["steps"].as_u64().unwrap()),
        "{}",
        rows[0]
    );
    // From the README's 2,000 identified samples the paper's horizons; from 25,000 the
    // longer ones, covering 70 % of the response.
    assert_eq!(rows[0]["horizons"]["t_ini"], 5, "{}", rows[0]);
    assert_eq!(rows[0]["horizons"]["n"], 10, "{}", rows[0]);
    assert_eq!(rows[0]["horizons"]["samples_to_covered"], 18, "{}", rows[0]);
    let out = appj(&[
        "horizons",
        "--distance-mm",
        "4",
        "--training-samples",
        "25000",
        "--data",
        f2022.to_str().unwrap(),
    ]);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("| 18 | 9 | 18 |"), "{table}");
    // The 2020 file is sampled every second: its horizons would be counted in the wrong
    // samples.
    let out = appj(&[
        "horizons",
        "--distance-mm",
        "4",
        "--data",
        f2020.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("--resample 0.5"),
        "{stderr}"
    );
}
