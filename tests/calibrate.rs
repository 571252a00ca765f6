//! `appj calibrate` through the program: a recording of the synthetic variant in, a plant file
//! that reads back and a figure out; a bad or too short recording refused with a message, and
//! nothing written.

use appj::data::{TimeSeries, TimeSeriesMeta};
use appj::plant::{Inputs, Plant, PlantModel};
use std::path::Path;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// `n` samples of the synthetic variant under holds of 20 s, cycling over a few inputs.
fn recording(n: usize) -> TimeSeries {
    let model =
        PlantModel::load(&root().join("configs/plants/synthetic/slow-substrate.toml")).unwrap();
    let inputs = [(2.0, 3.0), (3.5, 6.0), (1.5, 2.0), (2.6, 5.0), (4.0, 1.5)];
    let u = |k: usize| {
        let (p, q) = inputs[(k / 40) % inputs.len()];
        Inputs {
            power_w: p,
            flow_slm: q,
        }
    };
    let mut plant = Plant::new(&model, u(0), 4.0).unwrap();
    let mut ts = TimeSeries {
        meta: TimeSeriesMeta {
            sample_time_s: 0.5,
            source: "simulation".into(),
            generator: serde_json::Value::Null,
            // A real jet's recording: Ts only.
            outputs: appj::signals::OutputSet::ts_only(),
        },
        u: Vec::new(),
        y: Vec::new(),
        d: Vec::new(),
        breaks: Vec::new(),
    };
    for k in 0..n {
        let y = plant.advance(u(k), 4.0, 0.5).unwrap();
        ts.u.push([u(k).power_w, u(k).flow_slm]);
        ts.y.push(vec![y.ts_c]);
        ts.d.push(4.0);
    }
    ts
}

fn calibrate(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_appj"))
        .current_dir(root())
        .arg("calibrate")
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn calibrate_writes_a_variant_and_refuses_bad_recordings() {
    let dir = crate::support::tempdir("calibrate");
    let (out, svg) = (dir.join("jet.toml"), dir.join("jet.svg"));
    let (out_s, svg_s) = (out.to_str().unwrap(), svg.to_str().unwrap());

    let data = dir.join("rec.json");
    recording(420).save(&data).unwrap();
    let run = calibrate(&[
        "--data",
        data.to_str().unwrap(),
        "--out",
        out_s,
        "--plot",
        svg_s,
        "--also",
        data.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}\n{stdout}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains("| held-out, continued from the fit part |"),
        "{stdout}"
    );
    assert!(stdout.contains("dead time 1 sample(s)"), "{stdout}");
    let model = PlantModel::load(&out).unwrap();
    assert_eq!(model.dead_time_s, 0.5);
    // The recording has no Tg: the variant is a Ts-only jet, within the inputs it held.
    let jet = appj::jet::JetSpec::load(&out).unwrap();
    assert_eq!(jet.outputs, appj::signals::OutputSet::ts_only());
    let rec = recording(420);
    let held = rec.u.iter().map(|u| u[0]).fold(f64::NEG_INFINITY, f64::max);
    assert_eq!(jet.limits.inputs.power_w.max, held);
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(
        text.starts_with("# Calibrated by `appj calibrate --data"),
        "{text}"
    );
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    std::fs::remove_file(&out).unwrap();
    std::fs::remove_file(&svg).unwrap();

    // Not a time series, a missing file, and one too short: an error that says so, no file.
    let bad = dir.join("bad.json");
    std::fs::write(&bad, "t_s,power_w\n0,3\n").unwrap();
    let short = dir.join("short.json");
    recording(150).save(&short).unwrap();
    let missing = dir.join("absent.json");
    for (file, says) in [
        (&bad, "not valid JSON"),
        (&missing, "absent.json"),
        (&short, "at least 100"),
    ] {
        let run = calibrate(&[
            "--data",
            file.to_str().unwrap(),
            "--out",
            out_s,
            "--plot",
            svg_s,
        ]);
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{file:?} accepted");
        assert!(err.contains(says), "{file:?}: {err}");
        assert!(
            !out.exists() && !svg.exists(),
            "{file:?}: a file was written"
        );
    }
    // A bad --also is refused before the fit.
    let run = calibrate(&[
        "--data",
        data.to_str().unwrap(),
        "--out",
        out_s,
        "--also",
        bad.to_str().unwrap(),
    ]);
    assert!(!run.status.success() && !out.exists());
}
