//! The `controller-node` binary, run as a user or a launch script runs it.

use crate::process::{endpoint, free_port, Daemon, Signal};
use std::path::Path;
use std::time::Duration;

/// Ctrl-C stops the controller daemon with success once it has loaded the shipped model and
/// is waiting for measurements.
#[test]
fn ctrl_c_stops_the_controller_daemon_cleanly() {
    // Its own endpoints only: the default connect endpoint may be another loop's (a soak).
    let (ep, nobody) = (endpoint(free_port()), endpoint(free_port()));
    let args = [
        "run",
        "--jet",
        "interrupted",
        "--listen",
        &ep,
        "--connect",
        &nobody,
    ];
    // The workspace root, where the default model paths (`models/…`) resolve.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let mut controller = Daemon::start(env!("CARGO_BIN_EXE_controller-node"), &args, root);
    controller.expect_log("controller node running", Duration::from_secs(60));
    let log = controller.stop_cleanly(Signal::SIGINT);
    assert!(log.contains("controller node stopped"), "{log}");
}

/// What a model directory that cannot serve does to the daemon at start: it exits with an
/// error that names the problem, before it joins the network.
#[test]
fn a_missing_corrupt_or_mismatched_model_stops_the_daemon_at_start() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let dir = std::env::temp_dir().join(format!("appj-bad-models-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Corrupt: the shipped model with its weights cut in half.
    let corrupt = dir.join("corrupt");
    std::fs::create_dir_all(&corrupt).unwrap();
    let shipped = root.join("models/npv-c3/member-1");
    std::fs::copy(shipped.join("model.json"), corrupt.join("model.json")).unwrap();
    let weights = std::fs::read(shipped.join("weights.safetensors")).unwrap();
    std::fs::write(
        corrupt.join("weights.safetensors"),
        &weights[..weights.len() / 2],
    )
    .unwrap();
    // Mismatched: a configuration asking for a past horizon the model was not trained for.
    let config = dir.join("t_ini4.toml");
    std::fs::write(&config, "[horizons]\nt_ini = 4\n").unwrap();
    let missing = dir.join("no-such-model");
    let cases: [(Vec<&str>, &str); 4] = [
        (vec!["--model", missing.to_str().unwrap()], "no-such-model"),
        // One process for several jets, one of them given twice.
        (
            vec!["--also-jet", "other", "--also-jet", "badmodel"],
            "jet badmodel is given twice",
        ),
        (vec!["--model", corrupt.to_str().unwrap()], "corrupt"),
        (
            vec!["--config", config.to_str().unwrap()],
            "cannot serve T_ini 4",
        ),
    ];
    for (extra, want) in cases {
        let ep = endpoint(free_port());
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_controller-node"))
            .args(["run", "--jet", "badmodel", "--connect", &ep])
            .args(&extra)
            .current_dir(root)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{extra:?} started:\n{err}");
        assert!(err.contains(want), "{extra:?}: {err}");
        assert!(!err.contains("controller node running"), "{err}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `--controller neural|deepc|mpc`: each daemon builds its controller (DeePC and MPC from the
/// regenerated training data), runs, declares a controller ticket of the jet (what the
/// plant's `--wait-for-controller` waits for), and stops cleanly.
#[test]
fn every_controller_kind_starts_declares_its_token_and_stops() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    for kind in ["neural", "deepc", "mpc"] {
        let (ep, nobody) = (endpoint(free_port()), endpoint(free_port()));
        let jet = format!("cli-{kind}");
        let args = [
            "run",
            "--jet",
            &jet,
            "--controller",
            kind,
            "--listen",
            &ep,
            "--connect",
            &nobody,
        ];
        let mut controller = Daemon::start(env!("CARGO_BIN_EXE_controller-node"), &args, root);
        controller.expect_log("controller node running", Duration::from_secs(120));
        let key = appj_msgs::controllers_key(&appj_msgs::JetId::new(&jet).unwrap());
        let found = rt.block_on(async {
            let mut config =
                appj::node::net::loopback_config(&[], std::slice::from_ref(&ep)).unwrap();
            config.insert_json5("listen/endpoints", "[]").unwrap();
            let session = zenoh::open(config).await.unwrap();
            let tokens = session
                .liveliness()
                .declare_subscriber(key.as_str())
                .history(true)
                .await
                .unwrap();
            let token = tokio::time::timeout(Duration::from_secs(10), tokens.recv_async()).await;
            let found = token
                .ok()
                .and_then(|t| t.ok())
                .map(|t| t.key_expr().to_string());
            session.close().await.unwrap();
            found
        });
        let ticket = found
            .as_deref()
            .and_then(appj_msgs::ControllerTicket::from_key);
        assert!(
            ticket.is_some(),
            "{kind}: no controller ticket, found {found:?}"
        );
        let log = controller.stop_cleanly(Signal::SIGINT);
        assert!(log.contains(&format!("controller=\"{kind}\"")), "{log}");
    }
}
