//! The README's headline results, guarded: the `tracking` experiment with every controller
//! (noise-free and noisy), the distance sweep at 4 mm and the dose, in lock-step simulation
//! with the shipped models and configuration. A change that makes NPV-DeePC lose its ranking
//! or worsens its figures beyond the margin fails here (README "Status", docs/results.md).

use appj::control::factory::{ControllerKind, ControllerSources};
use appj::control::ControlConfig;
use appj::experiment::metrics::RunMetrics;
use appj::experiment::suite::run_scenario;
use appj::experiment::{run_closed_loop, RunSpec, ScenarioKind};
use appj::plant::PlantModel;
use std::path::Path;

/// How much worse than the README's figures a result may be before this fails, °C: the
/// figures move by less than a thousandth with the machine (the runs are deterministic).
const MARGIN_C: f64 = 0.005;

fn shipped() -> (ControlConfig, ControllerSources) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = ControlConfig::load(&root.join("configs/control.toml")).unwrap();
    (config, ControllerSources::shipped(root))
}

fn rmse(metrics: &[RunMetrics], controller: &str, variant: &str) -> f64 {
    metrics
        .iter()
        .find(|m| m.controller == controller && m.variant == variant)
        .unwrap_or_else(|| panic!("no {controller} {variant} run"))
        .rmse_c
}

#[test]
fn npv_deepc_tracks_best_at_the_readme_figures() {
    let (config, sources) = shipped();
    let (_, metrics) = run_scenario(
        ScenarioKind::Tracking,
        &ControllerKind::ALL,
        true,
        &config,
        &sources,
        &PlantModel::default(),
    )
    .unwrap();
    // README: "NPV-DeePC tracks best (0.054 / 0.089 °C noise-free / noisy)".
    for (variant, figure) in [("noise-free", 0.054), ("noisy", 0.089)] {
        let npv = rmse(&metrics, "npv", variant);
        assert!(
            npv <= figure + MARGIN_C,
            "{variant}: {npv:.4} °C > {figure}"
        );
        for other in ["neural", "deepc", "mpc"] {
            let theirs = rmse(&metrics, other, variant);
            assert!(
                npv < theirs,
                "{variant}: npv {npv:.4} not better than {other} {theirs:.4}"
            );
        }
    }
    let npv: Vec<&RunMetrics> = metrics.iter().filter(|m| m.controller == "npv").collect();
    assert!(
        npv.iter().all(|m| m.violations == 0 && m.fallbacks == 0),
        "{npv:?}"
    );
}

#[test]
fn npv_deepc_is_best_at_4mm_and_delivers_the_dose_within_its_bounds() {
    let (config, sources) = shipped();
    let train = appj::control::factory::training_data(&sources.data).unwrap();
    let sweep = RunSpec::for_scenario(ScenarioKind::DistanceSweep, false, 7);
    let at_4mm = sweep.iter().find(|s| s.variant == "d=4mm").unwrap();
    let result = |kind: ControllerKind, spec: &RunSpec, objective| {
        let mut c = appj::control::factory::build(kind, objective, &config, &sources, Some(&train))
            .unwrap();
        appj::experiment::metrics::metrics(&run_closed_loop(c.as_mut(), spec).unwrap())
    };
    let tracking = appj::control::ObjectiveKind::Tracking;
    let npv = result(ControllerKind::Npv, at_4mm, tracking).rmse_c;
    let deepc = result(ControllerKind::Deepc, at_4mm, tracking).rmse_c;
    // docs/results.md: 0.025 against DeePC's 0.028 °C at 4 mm.
    assert!(
        npv <= 0.025 + MARGIN_C && npv < deepc,
        "npv {npv:.4}, deepc {deepc:.4}"
    );
    // README: "meets the dose target with Ts ≤ 42.21 °C" (within 2 % of 0.25 min, Ts ≤ 42.5).
    for spec in RunSpec::for_scenario(ScenarioKind::Dose, true, 7) {
        let m = result(
            ControllerKind::Npv,
            &spec,
            appj::control::ObjectiveKind::Dose,
        );
        let cem = m.cem_final.unwrap();
        assert!(
            (cem - 0.25).abs() <= 0.02 * 0.25,
            "{}: CEM {cem:.4}",
            spec.variant
        );
        assert!(m.ts_max_c <= 42.5, "{}: Ts {:.2}", spec.variant, m.ts_max_c);
    }
}

/// With step references the plan lowers the flow before a downward step, where Tg is least
/// well predicted: the Tg back-off keeps the true Tg under its bound there (docs/results.md,
/// "Tg at reference steps"; with the back-off of 0.5 °C it reached 81.2 °C).
#[test]
fn npv_deepc_keeps_tg_under_its_bound_at_reference_steps() {
    let (config, sources) = shipped();
    let tracking = RunSpec::for_scenario(ScenarioKind::Tracking, false, 7).remove(0);
    let steps = RunSpec {
        variant: "steps".into(),
        reference: "0:38,25:40.5,55:37,85:40.5,115:37".parse().unwrap(),
        ..tracking
    };
    let (_, metrics) =
        appj::experiment::suite::run_specs(&[steps], &[ControllerKind::Npv], &config, &sources)
            .unwrap();
    let m = &metrics[0];
    assert!(
        m.tg_max_c < 80.0 && m.violations == 0 && m.fallbacks == 0,
        "Tg max {:.2} °C, {} violations, {} fallbacks",
        m.tg_max_c,
        m.violations,
        m.fallbacks
    );
}

/// The benchmark times the neural controllers' converged SQP and their real-time iteration (one
/// QP per sample, its step in full, after a converged first step) side by side, on `tracking`
/// and on the step references; the RTI tracks within 0.005 °C of the converged SQP
/// (docs/results.md, "Step time": 0.053 against 0.054 °C).
#[test]
fn the_bench_times_the_converged_sqp_and_the_real_time_iteration() {
    let (config, sources) = shipped();
    let tracking = RunSpec::for_scenario(ScenarioKind::Tracking, false, 7).remove(0);
    let rows = appj::experiment::suite::bench_steps(
        &[ControllerKind::Npv],
        1,
        &config,
        &sources,
        &tracking,
    )
    .unwrap();
    let keys: Vec<_> = rows.iter().map(|r| (r.mode, r.run)).collect();
    assert_eq!(
        keys,
        [
            ("converged", "tracking"),
            ("converged", "steps"),
            ("rti", "tracking"),
            ("rti", "steps")
        ]
    );
    for r in &rows {
        assert_eq!(r.steps, 240, "{r:?}");
        assert!(
            r.p50_ms > 0.0 && r.p50_ms <= r.p99_ms && r.p99_ms <= r.max_ms,
            "{r:?}"
        );
    }
    let (converged, rti) = (&rows[0], &rows[2]);
    assert!(converged.iterations_mean > 2.0 && converged.not_converged == 0);
    // One QP in every step but the first, which converges.
    assert_eq!(rti.not_converged, rti.steps - 1);
    let first = rti.iterations_mean * rti.steps as f64 - (rti.steps - 1) as f64;
    assert!(
        (first - f64::from(rti.iterations_max)).abs() < 1e-9,
        "{rti:?}"
    );
    assert!(
        (converged.rmse_c - 0.054).abs() < 0.005 && (rti.rmse_c - converged.rmse_c).abs() < 0.005,
        "converged {:.3} °C, rti {:.3} °C",
        converged.rmse_c,
        rti.rmse_c
    );
}

/// The benchmark times the run it is given: a jet and reference of the caller's, where the
/// step references are not that jet's (another reference, or one outside its Ts bounds), is
/// timed on its own run alone.
#[test]
fn the_bench_times_the_run_given_and_the_step_references_only_where_they_fit() {
    let (config, sources) = shipped();
    let mut tracking = RunSpec::for_scenario(ScenarioKind::Tracking, false, 7).remove(0);
    tracking.reference = "0:38,60:39".parse().unwrap();
    let rows = appj::experiment::suite::bench_steps(
        &[ControllerKind::Deepc],
        1,
        &config,
        &sources,
        &tracking,
    )
    .unwrap();
    let keys: Vec<_> = rows.iter().map(|r| (r.mode, r.run)).collect();
    assert_eq!(keys, [("converged", "tracking")]);
    // The scenario's own run has its step references timed too, and another RMSE.
    let scenario = RunSpec::for_scenario(ScenarioKind::Tracking, false, 7).remove(0);
    let rows_scenario = appj::experiment::suite::bench_steps(
        &[ControllerKind::Deepc],
        1,
        &config,
        &sources,
        &scenario,
    )
    .unwrap();
    assert_eq!(rows_scenario.len(), 2);
    assert!(
        (rows[0].rmse_c - rows_scenario[0].rmse_c).abs() > 1e-3,
        "{:?} {:?}",
        rows[0],
        rows_scenario[0]
    );
}

/// `appj experiment --reference` runs the scenario on the given reference and records it in
/// the traces; with the dose experiment, or a reference outside the Ts bounds, it is refused
/// with the reason and writes nothing.
#[test]
fn the_experiment_command_tracks_a_given_reference_and_refuses_a_bad_one() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::env::temp_dir().join(format!("appj-experiment-ref-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let appj = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_appj"))
            .current_dir(root)
            .args(args)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    for (args, reason) in [
        (
            &[
                "experiment",
                "dose",
                "--controller",
                "mpc",
                "--reference",
                "38",
            ][..],
            "the dose experiment tracks a dose",
        ),
        (
            &[
                "experiment",
                "tracking",
                "--controller",
                "mpc",
                "--reference",
                "0:38,25:50",
            ][..],
            "outside 25–42.5 °C",
        ),
    ] {
        let o = appj(args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && stderr.contains(reason),
            "{args:?}: {stderr}"
        );
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
    let o = appj(&[
        "experiment",
        "tracking",
        "--controller",
        "mpc",
        "--reference",
        "0:37,60:40",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let trace = std::fs::read_to_string(out.join("traces/tracking-noise-free-mpc.csv")).unwrap();
    let column = trace
        .lines()
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == "ts_ref_c")
        .unwrap();
    let refs: Vec<f64> = trace
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(column).unwrap().parse().unwrap())
        .collect();
    // Rows are at the end of each interval: 37 °C until 60 s, 40 °C from then on.
    assert_eq!(
        (refs[0], refs[118], refs[119], refs[239]),
        (37.0, 37.0, 40.0, 40.0)
    );
    std::fs::remove_dir_all(&out).unwrap();
}

/// `appj floor` from the command line: a variant's row with its floor, and a missing plant
/// file refused with its name and nothing printed on stdout.
#[test]
fn the_floor_command_prints_a_row_per_plant_and_refuses_a_missing_file() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let appj = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_appj"))
            .current_dir(root)
            .arg("floor")
            .args(args)
            .output()
            .unwrap()
    };
    let ok = appj(&["configs/plants/thick-glass.toml", "--json"]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let text = String::from_utf8(ok.stdout).unwrap();
    let row = text
        .lines()
        .find(|l| l.starts_with("| thick-glass |"))
        .unwrap_or_else(|| panic!("no thick-glass row in\n{text}"));
    let floor: f64 = row.split('|').nth(6).unwrap().trim().parse().unwrap();
    assert!(floor > 0.15, "tracking floor {floor} in {row}");
    assert!(text.contains("\"rmse_floor_c\""), "no JSON in\n{text}");

    let missing = appj(&["configs/plants/no-such-jet.toml"]);
    assert!(!missing.status.success());
    assert!(missing.stdout.is_empty());
    let err = String::from_utf8_lossy(&missing.stderr);
    assert!(err.contains("no-such-jet.toml"), "{err}");
}

/// `appj experiment`'s models and data: under `--root` by default, each replaced by its own
/// option; the path it could not load is named in the error, before anything runs.
#[test]
fn experiment_models_default_to_the_root_and_each_can_be_replaced() {
    let out = crate::support::tempdir("experiment-sources").join("out");
    let refused = |args: &[&str]| {
        let run = std::process::Command::new(env!("CARGO_BIN_EXE_appj"))
            .args(["experiment", "tracking", "--root", "/no-root", "--out"])
            .arg(&out)
            .args(args)
            .output()
            .unwrap();
        assert!(!run.status.success(), "{args:?} ran");
        String::from_utf8_lossy(&run.stderr).into_owned()
    };
    let cases: [(&[&str], &str); 5] = [
        (
            &["--controller", "npv"],
            "/no-root/models/npv-c3/model.json",
        ),
        (
            &["--controller", "npv", "--model", "/m/c3k"],
            "/m/c3k/model.json",
        ),
        (
            &["--controller", "neural"],
            "/no-root/models/neural-dnn/model.json",
        ),
        (
            &["--controller", "neural", "--dnn-model", "/m/dnn"],
            "/m/dnn/model.json",
        ),
        (
            &["--controller", "deepc", "--data", "/d/rec.csv"],
            "/d/rec.csv",
        ),
    ];
    for (args, path) in cases {
        let err = refused(args);
        assert!(err.contains(path), "{args:?}: {err}");
    }
    assert!(
        !out.exists(),
        "a refused experiment wrote {}",
        out.display()
    );
}

/// `appj evaluate` on an ensemble prints each member's metrics, and they are the metrics its
/// files store (README "Models", docs/model-format.md "Ensembles"); `bench-nn` times its first
/// member and says so.
#[test]
fn the_evaluate_command_reports_each_member_of_an_ensemble() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = root.join("models/seeds/c3-seed2");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_appj"))
        .args(["evaluate", "--model"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let printed: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let members = printed.as_object().expect("one entry per member");
    assert_eq!(members.len(), 3, "{printed}");
    for j in 1..=3 {
        let member = dir.join(format!("member-{j}"));
        let fresh = &members[&member.display().to_string()];
        let stored: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(member.join("model.json")).unwrap())
                .unwrap();
        let (a, b) = (
            fresh["test_bfr_percent"].as_f64().unwrap(),
            stored["metrics"]["test_bfr_percent"].as_f64().unwrap(),
        );
        assert!((a - b).abs() < 1e-9, "member {j}: BFR {a} vs stored {b}");
    }
    let bench = std::process::Command::new(env!("CARGO_BIN_EXE_appj"))
        .args(["bench-nn", "--reps", "10", "--model"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(bench.status.success());
    assert!(String::from_utf8_lossy(&bench.stderr).contains("ensemble of 3"));
}

/// `appj oracle`: the best any controller could do on `tracking` on a jet of a slow mode (the
/// synthetic slow-substrate variant), beside a controller's RMSE: the oracle keeps every bound,
/// is stationary, and no controller beats it; its inputs go to `oracle.json`. The dose
/// objective is refused by name.
#[test]
fn the_oracle_command_anchors_a_controller_and_refuses_the_dose() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::env::temp_dir().join(format!("appj-oracle-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let appj = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_appj"))
            .current_dir(root)
            .args(args)
            .output()
            .unwrap()
    };
    let o = appj(&[
        "oracle",
        "tracking",
        "--controller",
        "mpc",
        "--plant",
        "configs/plants/synthetic/slow-substrate.toml",
        "--noise",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("| noise-free |") && table.contains("| mpc |"),
        "{table}"
    );
    // The noisy run is measured against its noise-free twin's oracle, solved once.
    assert_eq!(stderr.matches("oracle: noisy …").count(), 0, "{stderr}");
    assert!(table.contains("| noisy |"), "{table}");
    // This jet saturates at 2.8 W: the table says how long MPC pushed above it.
    let mpc_row = table
        .lines()
        .find(|l| l.starts_with("| noise-free |"))
        .unwrap();
    assert!(mpc_row.contains(" % | "), "{mpc_row}");
    // Its start above 42.5 °C is one sample: not a broken bound by issue #30's rule.
    assert!(mpc_row.trim_end().ends_with("| yes |"), "{mpc_row}");
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("oracle.json")).unwrap()).unwrap();
    assert_eq!(rows[0]["oracle"], rows[1]["oracle"]);
    let share = rows[0]["controllers"][0]["saturated_share"]
        .as_f64()
        .unwrap();
    assert!((0.0..=1.0).contains(&share), "{share}");
    let oracle = &rows[0]["oracle"];
    let best = oracle["rmse_c"].as_f64().unwrap();
    let mpc = rows[0]["controllers"][0]["rmse_c"].as_f64().unwrap();
    assert!(
        best.is_finite() && best <= mpc,
        "oracle {best} against MPC {mpc}"
    );
    // This jet starts above Table I's 42.5 °C, and its dead time holds the first sample there
    // whatever the first input: the only violation the oracle leaves.
    let ts: Vec<f64> = serde_json::from_value(oracle["ts_c"].clone()).unwrap();
    assert!(ts[0] > 42.5, "{}", ts[0]);
    assert!(
        (oracle["worst_violation_c"].as_f64().unwrap() - (ts[0] - 42.5)).abs() < 1e-9,
        "{oracle}"
    );
    assert!(ts[1..].iter().all(|&t| t <= 42.5 + 1e-6), "{ts:?}");
    assert!(
        oracle["kkt_decrease"].as_f64().unwrap()
            <= 1e-6 * oracle["tracking_cost"].as_f64().unwrap(),
        "{oracle}"
    );
    assert_eq!(oracle["inputs"].as_array().unwrap().len(), 240);
    let o = appj(&[
        "oracle",
        "distance-sweep",
        "--distance",
        "4",
        "--controller",
        "mpc",
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("only `tracking` takes another distance"),
        "{stderr}"
    );
    let o = appj(&["oracle", "dose", "--controller", "mpc"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("not the dose"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&out).unwrap();
}
