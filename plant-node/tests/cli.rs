//! The `plant-node` command-line tools, run as a user would.

use crate::process::{endpoint, free_port, Daemon, Signal};
use std::io::Write;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

fn plant_node(args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_plant-node"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start plant-node");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    child.wait_with_output().unwrap()
}

#[test]
fn steady_state_prints_json_matching_the_check_points() {
    let out = plant_node(
        &[
            "steady-state",
            "--power",
            "4",
            "--flow",
            "3",
            "--distance",
            "6",
        ],
        "",
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        (json["ts_c"].as_f64().unwrap() - 37.40).abs() <= 0.05,
        "{json}"
    );
    assert!(
        (json["tg_c"].as_f64().unwrap() - 54.88).abs() <= 0.05,
        "{json}"
    );
}

#[test]
fn steady_state_refuses_a_bad_input_clearly() {
    let out = plant_node(
        &[
            "steady-state",
            "--power",
            "4",
            "--flow",
            "0",
            "--distance",
            "6",
        ],
        "",
    );
    assert!(!out.status.success());
    assert!(out.stdout.is_empty());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("flow"), "{err}");
}

#[test]
fn simulate_starts_at_steady_state_and_responds_to_inputs() {
    let mut csv = String::from("power_w,flow_slm,distance_mm\n");
    for _ in 0..4 {
        csv.push_str("3,1,4\n");
    }
    for _ in 0..20 {
        csv.push_str("8,1,4\n");
    }
    let out = plant_node(&["simulate"], &csv);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("ts_c,tg_c"));
    let rows: Vec<(f64, f64)> = lines
        .map(|l| {
            let (a, b) = l.split_once(',').unwrap();
            (a.parse().unwrap(), b.parse().unwrap())
        })
        .collect();
    assert_eq!(rows.len(), 24);
    // The first rows hold the steady state of (3 W, 1 slm, 4 mm): the first check point.
    for &(ts, tg) in &rows[..4] {
        assert!(
            (ts - 41.3).abs() <= 0.05 && (tg - 92.7).abs() <= 0.05,
            "{ts} {tg}"
        );
    }
    assert!(
        rows[23].0 > rows[3].0 + 10.0,
        "Ts must rise at 8 W: {:?}",
        rows[23]
    );
}

#[test]
fn simulate_with_noise_is_seeded() {
    let csv = "power_w,flow_slm,distance_mm\n3,3,4\n3,3,4\n3,3,4\n";
    let a = plant_node(&["simulate", "--noise-std", "0.2", "--seed", "9"], csv);
    let b = plant_node(&["simulate", "--noise-std", "0.2", "--seed", "9"], csv);
    let c = plant_node(&["simulate"], csv);
    assert!(a.status.success());
    assert_eq!(a.stdout, b.stdout);
    assert_ne!(a.stdout, c.stdout);
}

#[test]
fn simulate_refuses_bad_rows_and_writes_nothing() {
    let out = plant_node(
        &["simulate"],
        "power_w,flow_slm,distance_mm\n3,3,4\n3,abc,4\n",
    );
    assert!(!out.status.success());
    assert!(out.stdout.is_empty(), "partial output on error");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 3"), "{err}");
}

fn free_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap();
    format!("tcp/127.0.0.1:{port}")
}

#[test]
fn bridge_runs_the_command_after_the_double_dash_and_reports_its_failure() {
    let ep = free_endpoint();
    let out = plant_node(
        &[
            "bridge",
            "--listen",
            &ep,
            "--",
            "sh",
            "-c",
            "echo oops; exit 3",
        ],
        "",
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("exited with") && err.contains("3"), "{err}");
    let none = plant_node(&["bridge", "--listen", &ep], "");
    assert!(!none.status.success(), "a bridge without a command ran");
}

#[test]
fn sigterm_stops_the_plant_daemon_cleanly() {
    let ep = endpoint(free_port());
    let args = [
        "run",
        "--jet",
        "terminated",
        "--listen",
        &ep,
        "--period",
        "0.05",
    ];
    let mut plant = Daemon::start(
        env!("CARGO_BIN_EXE_plant-node"),
        &args,
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")),
    );
    plant.expect_log("plant node running", Duration::from_secs(30));
    let log = plant.stop_cleanly(Signal::SIGTERM);
    assert!(log.contains("plant node stopped"), "{log}");
}

/// The shipped variants read, each differs from the built-in model by at least 1 °C in Ts at
/// some operating point of the table, and the built-in row is the model itself.
#[test]
fn variants_prints_every_shipped_plant_and_each_differs_by_a_degree() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_plant-node"))
        .arg("variants")
        .current_dir(root)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let rows: Vec<&str> = text.lines().skip(2).collect();
    assert!(
        rows[0].starts_with("| built-in model | 31.79 °C |"),
        "{text}"
    );
    let variants: Vec<&&str> = rows
        .iter()
        .filter(|r| !r.contains("built-in") && !r.contains("| default |"))
        .collect();
    assert!(variants.len() >= 3, "{text}");
    for row in variants {
        let largest = row
            .split('(')
            .skip(1)
            .filter_map(|s| s.split(')').next()?.parse::<f64>().ok())
            .fold(0.0f64, |m, d| m.max(d.abs()));
        assert!(
            largest >= 1.0,
            "within 1 °C of the built-in model everywhere: {row}"
        );
    }
}

#[test]
fn a_reader_that_closes_the_pipe_ends_a_table_quietly() {
    // As `plant-node variants | head -0`: the read end is closed before anything is written.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap();
    let mut rows = String::from("power_w,flow_slm,distance_mm\n");
    rows.push_str(&"3,1,4\n".repeat(200));
    for (args, stdin) in [(&["variants"][..], ""), (&["simulate"][..], rows.as_str())] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_plant-node"))
            .args(args)
            .current_dir(root)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let mut input = child.stdin.take().unwrap();
        input.write_all(stdin.as_bytes()).unwrap();
        drop(input);
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{args:?}: {:?}: {stderr}", out.status);
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        assert!(!stderr.contains("error"), "{args:?}: {stderr}");
    }
}

#[test]
fn a_node_whose_log_reader_goes_runs_on_and_ends_with_success() {
    // As `plant-node run 2>&1 | head -1`: the log's reader takes the first line and goes. The
    // node's next log lines meet the closed pipe; they are dropped, and the node runs its
    // samples to the end and exits with success (it panicked in the logger before).
    use std::io::{BufRead, BufReader};
    let ep = endpoint(free_port());
    let mut child = Command::new("sh")
        .args(["-c", "exec \"$0\" \"$@\" 2>&1"])
        .arg(env!("CARGO_BIN_EXE_plant-node"))
        .args(["run", "--jet", "logged", "--listen", &ep])
        .args(["--period", "0.02", "--samples", "50"])
        .env("RUST_LOG", "info,zenoh=warn")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut log = BufReader::new(child.stdout.take().unwrap());
    let mut first = String::new();
    log.read_line(&mut first).unwrap();
    assert!(first.contains("plant node running"), "{first}");
    drop(log);
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the plant node did not end after its samples"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status}");
}

#[test]
fn steady_state_takes_a_plant_variant_and_refuses_a_bad_one() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap();
    let warm = root.join("configs/plants/warm-lab.toml");
    let args = |plant: &str| {
        vec![
            "steady-state".to_owned(),
            "--plant".into(),
            plant.into(),
            "--power".into(),
            "4".into(),
            "--flow".into(),
            "3".into(),
            "--distance".into(),
            "6".into(),
        ]
    };
    let a: Vec<String> = args(warm.to_str().unwrap());
    let out = plant_node(&a.iter().map(String::as_str).collect::<Vec<_>>(), "");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // 4 K warmer ambient: about 4 °C above the check point's 37.40 °C.
    let ts = json["ts_c"].as_f64().unwrap();
    assert!(ts > 40.5 && ts < 42.5, "{json}");
    let dir = std::env::temp_dir().join(format!("appj-plant-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "k_s = -1.0\n").unwrap();
    let a = args(bad.to_str().unwrap());
    let out = plant_node(&a.iter().map(String::as_str).collect::<Vec<_>>(), "");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("k_s"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// "Output row k is the plant output at the end of input row k": a power step in input row 4
/// shows in output row 4 (the sample over which it was held), not a row later, and matches a
/// one-sample simulation of the library from the steady state.
#[test]
fn simulate_aligns_each_output_row_with_its_input_row() {
    let csv = "power_w,flow_slm,distance_mm\n3,3,4\n3,3,4\n3,3,4\n3,3,4\n7,3,4\n7,3,4\n";
    let out = plant_node(&["simulate"], csv);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let ts: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    let u = |p| appj::plant::Inputs {
        power_w: p,
        flow_slm: 3.0,
    };
    let mut plant = appj::plant::Plant::at_steady_state(u(3.0), 4.0).unwrap();
    let after_one = plant.advance(u(7.0), 4.0, 0.5).unwrap().ts_c;
    assert!(
        (ts[3] - ts[0]).abs() < 1e-9,
        "rows 0–3 hold the steady state: {ts:?}"
    );
    assert!(
        (ts[4] - after_one).abs() < 1e-9,
        "row 4 is the response to row 4: {ts:?}"
    );
    assert!(ts[5] > ts[4], "{ts:?}");
}

/// A Ts-only plant file (a calibrated lab jet): `simulate` writes the `ts_c` column alone,
/// never the model's Tg, and the same Ts as the model gives without the jet keys.
#[test]
fn simulate_writes_only_ts_for_a_ts_only_plant() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap();
    let lab = root.join("configs/plants/calibrated/mesbah-2020.toml");
    let csv = "power_w,flow_slm,distance_mm\n3,3,4\n4,3,4\n4,3,4\n";
    let out = plant_node(&["simulate", "--plant", lab.to_str().unwrap()], csv);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "ts_c", "{text}");
    assert_eq!(lines.len(), 4, "{text}");
    // The same variant without its jet keys: Ts then Tg, with the same Ts.
    let dir = std::env::temp_dir().join(format!("appj-plant-cli-ts-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let constants: String = std::fs::read_to_string(&lab)
        .unwrap()
        .lines()
        .take_while(|l| !l.starts_with("outputs"))
        .map(|l| format!("{l}\n"))
        .collect();
    let both = dir.join("both.toml");
    std::fs::write(&both, constants).unwrap();
    let out = plant_node(&["simulate", "--plant", both.to_str().unwrap()], csv);
    let text_both = String::from_utf8(out.stdout).unwrap();
    let both_lines: Vec<&str> = text_both.lines().collect();
    assert_eq!(both_lines[0], "ts_c,tg_c", "{text_both}");
    for (t, b) in lines[1..].iter().zip(&both_lines[1..]) {
        let ts: f64 = t.parse().expect("one number per row");
        let (ts_b, _) = b.split_once(',').unwrap();
        assert_eq!(ts, ts_b.parse::<f64>().unwrap());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `plant-node serial` refuses bad configuration before it sends anything, naming it: a jet
/// file with Tg, a port that is not there, no Ts source.
#[test]
fn serial_refuses_bad_configuration_naming_it() {
    let ep = free_endpoint();
    let configs = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/plants");
    let lab = format!("{configs}/calibrated/mesbah-2020.toml");
    let with_tg = format!("{configs}/warm-lab.toml");
    let serial = |device: &str, jet_file: &str, ts: &[&str]| {
        let mut args = vec![
            "serial",
            "--listen",
            &ep,
            "--device",
            device,
            "--jet-file",
            jet_file,
        ];
        args.extend_from_slice(ts);
        let out = plant_node(&args, "");
        assert!(!out.status.success(), "{args:?} ran");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let err = serial(
        "/dev/appj-no-such-board",
        &with_tg,
        &["--ts-command", "echo 40"],
    );
    assert!(
        err.contains("warm-lab.toml") && err.contains("no Tg"),
        "{err}"
    );
    let err = serial(
        "/dev/appj-no-such-board",
        &lab,
        &["--ts-command", "echo 40"],
    );
    assert!(err.contains("--device /dev/appj-no-such-board"), "{err}");
    let err = serial("/dev/appj-no-such-board", &lab, &[]);
    assert!(
        err.contains("--ts-command") && err.contains("--ts-file"),
        "{err}"
    );
}

/// `plant-node serial` on the fake board: it starts, publishes, and on SIGTERM leaves the jet at
/// the jet file's minimum power and logs its counters.
#[test]
fn serial_runs_the_fake_board_and_stops_it_at_minimum_power() {
    use appj::node::serial::fake_device::{FakeConfig, FakeDevice};
    let lab = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/plants/calibrated/mesbah-2020.toml"
    );
    let device = FakeDevice::start(FakeConfig {
        model: appj::plant::PlantModel::load(std::path::Path::new(lab)).unwrap(),
        ..FakeConfig::default()
    })
    .unwrap();
    let dir = std::env::temp_dir().join(format!("appj-serial-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ts = dir.join("ts.txt");
    std::fs::write(&ts, "40.0\n").unwrap();
    let ep = free_endpoint();
    let device_path = device.path().display().to_string();
    let args = [
        "serial",
        "--jet",
        "serial-cli",
        "--listen",
        &ep,
        "--device",
        &device_path,
        "--jet-file",
        lab,
        "--ts-file",
        ts.to_str().unwrap(),
        "--ts-max-silence",
        "60",
        "--period",
        "0.05",
        "--watchdog",
        "0.3",
    ];
    let mut bridge = Daemon::start(
        env!("CARGO_BIN_EXE_plant-node"),
        &args,
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")),
    );
    bridge.expect_log("serial bridge running", Duration::from_secs(30));
    // No controller: the watchdog takes the board to the minimum power.
    bridge.expect_log(
        "no valid setpoint within the watchdog time",
        Duration::from_secs(10),
    );
    let log = bridge.stop_cleanly(Signal::SIGTERM);
    assert!(log.contains("serial bridge stopped"), "{log}");
    assert!(log.contains("measurements"), "{log}");
    std::thread::sleep(Duration::from_millis(200));
    let sp = device.setpoints();
    // The watchdog keeps the flow it had (the gate's initial 3 slm, sent with the power).
    assert_eq!((sp.power_w, sp.flow_slm), (1.5, 3.0), "{sp:?}");
    // The duty cycle at the start, a watchdog trip's two commands and the stop's power
    // command.
    assert_eq!(device.counters().commands, 4, "{:?}", device.counters());
    assert_eq!(sp.duty_pct, 100.0, "{sp:?}");
    let _ = std::fs::remove_dir_all(dir);
}

/// A jet whose flow starts above the experiments' 3 slm (the calibrated 2022 jet, 3.5–7.5
/// slm) starts within its bounds by default, as `appj experiment` starts it; an initial input
/// given outside them is refused with its values and the bounds.
#[test]
fn the_default_start_is_within_the_jets_bounds_and_a_given_one_outside_is_refused() {
    let plant = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/plants/calibrated/mesbah-2022.toml"
    );
    let ep = free_endpoint();
    let run = |extra: &[&str]| {
        let mut args = vec![
            "run",
            "--plant",
            plant,
            "--listen",
            &ep,
            "--period",
            "0.02",
            "--samples",
            "2",
        ];
        args.extend_from_slice(extra);
        plant_node(&args, "")
    };
    let ok = run(&[]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let refused = run(&["--initial-flow", "3"]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{err}");
    assert!(
        err.contains("initial input 3 W, 3 slm is outside the jet's input bounds")
            && err.contains("q 3.5–7.5 slm"),
        "{err}"
    );
}
