//! `appj monitor` prints and records the loop as it runs, one row per measurement.

use crate::support::process::{Daemon, Signal};
use crate::support::{endpoint, free_port, publisher_to, session, spawn_plant, subscriber_to};
use appj::node::monitor::{run_monitor, MonitorSinks, CSV_HEADER, HEADER};
use appj::node::plant::PlantSettings;
use appj_msgs::{decode, encode, JetId, Measurement, Setpoint, Topic};
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn monitor_prints_and_records_a_row_per_measurement_with_its_answer() {
    let s = session(None, None).await;
    let jet = JetId::new("watched").unwrap();
    let settings = PlantSettings {
        jet: jet.clone(),
        period: Duration::from_millis(30),
        max_samples: Some(200),
        ..PlantSettings::default()
    };
    let (plant, _) = spawn_plant(&s, settings);
    // A stand-in controller answers every measurement with 5.25 W.
    let setpoints = publisher_to(&s, &jet, Topic::Setpoint).await;
    let measurements = subscriber_to(&s, &jet, Topic::Measurement).await;
    let (controller, ticket) = crate::support::controller_ticket(&s, &jet).await;
    let sender = tokio::spawn(async move {
        let _ticket = ticket;
        for seq in 0..12 {
            let Ok(sample) = measurements.recv_async().await else {
                break;
            };
            let m: Measurement = decode(&sample.payload().to_bytes()).unwrap();
            let sp = Setpoint {
                seq,
                run_id: m.run_id,
                answers_seq: m.seq,
                controller,
                power_w: 5.25,
                flow_slm: 2.5,
            };
            setpoints.put(encode(&sp)).await.unwrap();
        }
    });
    let mut out = Vec::new();
    let mut csv = Vec::new();
    let sinks = MonitorSinks {
        table: &mut out,
        record: Some(&mut csv),
    };
    let counts = tokio::time::timeout(
        Duration::from_secs(10),
        run_monitor(&s, &jet, Some(8), sinks, std::future::pending()),
    )
    .await
    .expect("monitor finishes after its count")
    .unwrap();
    sender.await.unwrap();
    plant.abort();
    let text = String::from_utf8(out).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], HEADER);
    assert_eq!(lines.len(), 9, "{text}");
    assert_eq!(counts.rows, 8);
    assert!(counts.setpoints > 0);
    // No controller publishes statistics here, so rows are released by the next measurement,
    // each with the setpoint that answered it.
    assert!(
        lines[1..].iter().all(|l| l.contains("5.250")),
        "setpoints missing: {text}"
    );
    let csv = String::from_utf8(csv).unwrap();
    let records: Vec<&str> = csv.lines().collect();
    assert_eq!(records[0], CSV_HEADER);
    assert_eq!(records.len(), 9, "{csv}");
    let seqs: Vec<u64> = records[1..]
        .iter()
        .map(|r| r.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "{seqs:?}");
    s.close().await.unwrap();
}

/// Ctrl-C stops the `appj monitor` binary cleanly: it exits with success, and its recording
/// holds whole rows with no gap, as a user who stops a recording at the terminal expects.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ctrl_c_stops_the_monitor_binary_with_its_recording_whole() {
    let ep = endpoint(free_port());
    let s = session(Some(&ep), None).await;
    let jet = JetId::new("interrupted").unwrap();
    let settings = PlantSettings {
        jet: jet.clone(),
        period: Duration::from_millis(40),
        ..PlantSettings::default()
    };
    let (plant, stop_plant) = spawn_plant(&s, settings);
    let dir = std::env::temp_dir().join(format!("appj-monitor-sigint-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let record = dir.join("loop.csv");
    let args = [
        "monitor",
        "--jet",
        jet.as_str(),
        "--connect",
        &ep,
        "--record",
        record.to_str().unwrap(),
    ]
    .map(String::from);
    let record_text = tokio::task::spawn_blocking({
        let (record, dir) = (record.clone(), dir.clone());
        move || {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            let mut monitor = Daemon::start(env!("CARGO_BIN_EXE_appj"), &args, &dir);
            let rows = || {
                std::fs::read_to_string(&record)
                    .map(|t| t.lines().count().saturating_sub(1))
                    .unwrap_or(0)
            };
            let deadline = std::time::Instant::now() + Duration::from_secs(20);
            while rows() < 5 && std::time::Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(50));
            }
            monitor.stop_cleanly(Signal::SIGINT);
            std::fs::read_to_string(&record).unwrap()
        }
    })
    .await
    .unwrap();
    let _ = stop_plant.send(());
    plant.await.unwrap().unwrap();
    s.close().await.unwrap();
    std::fs::remove_dir_all(&dir).unwrap();

    let lines: Vec<&str> = record_text.lines().collect();
    assert_eq!(lines[0], CSV_HEADER);
    assert!(
        lines.len() > 5,
        "too few rows before the signal:\n{record_text}"
    );
    let fields = CSV_HEADER.split(',').count();
    assert!(
        lines[1..].iter().all(|l| l.split(',').count() == fields),
        "a partial row:\n{record_text}"
    );
    assert!(record_text.ends_with('\n'), "the last row is cut short");
    let seqs: Vec<u64> = lines[1..]
        .iter()
        .map(|r| r.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "{seqs:?}");
}

/// `appj monitor | head -2`: the reader takes the header and a row and goes. The monitor, which
/// would print a row per measurement for as long as the plant runs, ends at its next row,
/// with success and without a panic, as the usual Unix tools do; also with its log in the same
/// pipe (`2>&1`), where its next log line would meet the closed pipe too (src/cli.rs).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reader_that_closes_the_pipe_ends_the_monitor_quietly() {
    use std::io::{BufRead, BufReader, Read};
    use std::process::{Command, Stdio};
    let ep = endpoint(free_port());
    let s = session(Some(&ep), None).await;
    let jet = JetId::new("piped").unwrap();
    let settings = PlantSettings {
        jet: jet.clone(),
        period: Duration::from_millis(40),
        ..PlantSettings::default()
    };
    let (plant, stop_plant) = spawn_plant(&s, settings);
    let exe = env!("CARGO_BIN_EXE_appj");
    let args = ["monitor", "--jet", jet.as_str(), "--connect", &ep].map(String::from);
    tokio::task::spawn_blocking(move || {
        for log_in_the_pipe in [false, true] {
            let mut command = if log_in_the_pipe {
                let mut sh = Command::new("sh");
                sh.args(["-c", "exec \"$0\" \"$@\" 2>&1", exe]);
                sh
            } else {
                Command::new(exe)
            };
            let mut child = command
                .args(&args)
                .env("RUST_LOG", "info,zenoh=warn")
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("start appj monitor");
            let mut out = BufReader::new(child.stdout.take().unwrap());
            // The header, then one row (log lines may come before them through `2>&1`).
            let (mut header, mut row, mut seen) = (false, false, Vec::new());
            while !row {
                let mut line = String::new();
                assert!(
                    out.read_line(&mut line).unwrap() > 0,
                    "the monitor ended before its first row: {seen:?}"
                );
                let line = line.trim_end().to_owned();
                let seq = line.split_whitespace().next().map(str::parse::<u64>);
                row = header && matches!(seq, Some(Ok(_)));
                header |= line == HEADER;
                seen.push(line);
            }
            drop(out);
            let deadline = std::time::Instant::now() + Duration::from_secs(15);
            let status = loop {
                if let Some(status) = child.try_wait().unwrap() {
                    break status;
                }
                if std::time::Instant::now() > deadline {
                    let _ = child.kill();
                    panic!("the monitor kept running after its reader closed the pipe");
                }
                std::thread::sleep(Duration::from_millis(20));
            };
            let mut stderr = String::new();
            child
                .stderr
                .take()
                .unwrap()
                .read_to_string(&mut stderr)
                .unwrap();
            assert!(
                status.success(),
                "log in the pipe {log_in_the_pipe}: {status}: {stderr}"
            );
            assert!(!stderr.contains("panicked"), "{stderr}");
            assert!(!stderr.contains("error"), "{stderr}");
        }
    })
    .await
    .unwrap();
    let _ = stop_plant.send(());
    plant.await.unwrap().unwrap();
    s.close().await.unwrap();
}

/// The appj binary run with `args`, to its end.
fn run_appj(args: &[&std::ffi::OsStr]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_appj"))
        .args(args)
        .output()
        .unwrap()
}

/// `appj plot` draws a recording as an SVG and `appj summary` prints its figures as JSON, as
/// the commands a user runs on `runs/<timestamp>/recording.csv`.
#[test]
fn plot_and_summary_read_a_recording() {
    let dir = std::env::temp_dir().join(format!("appj-plot-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("recording.csv");
    let mut text = String::from(CSV_HEADER);
    for k in 0..40 {
        let status = if k < 5 { "waiting" } else { "converged" };
        let ts = 32.0 + 0.15 * k as f64;
        text += &format!(
            "\n7,{k},{},{},{ts},55,4,4,3,38,1.5,1.2,3,0,0,{status},,,",
            0.5 * k as f64,
            0.05 * k as f64
        );
    }
    std::fs::write(&csv, text).unwrap();
    let svg = dir.join("figure.svg");
    let out = run_appj(&[
        std::ffi::OsStr::new("plot"),
        csv.as_ref(),
        "--out".as_ref(),
        svg.as_ref(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let drawn = std::fs::read_to_string(&svg).unwrap();
    assert!(
        drawn.contains("<svg") && drawn.contains("polyline"),
        "not a figure"
    );
    let out = run_appj(&["summary".as_ref(), csv.as_ref()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["rows"], 40);
    assert_eq!(summary["statuses"]["converged"], 35);
    assert_eq!(summary["latency_p99_ms"], 1.5);
    // A file that is not a recording: an error that names it, and no output.
    let out = run_appj(&["summary".as_ref(), dir.join("missing.csv").as_ref()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.csv"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `appj stall-watch` writes its CSV and stops when asked; a bad threshold is refused before
/// any file is written; `appj soak-report --stalls` prints the machine's stops beside the
/// verdict, which they do not change.
#[test]
fn the_stall_watch_feeds_the_soak_report() {
    let dir = crate::support::tempdir("stall-watch-cli");
    let refused = dir.join("refused.csv");
    let out = run_appj(&[
        "stall-watch".as_ref(),
        "--out".as_ref(),
        refused.as_ref(),
        "--min-ms".as_ref(),
        "NaN".as_ref(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--min-ms"));
    assert!(!refused.exists(), "a refused watch wrote a file");
    let stalls = dir.join("stalls.csv");
    let out = run_appj(&[
        "stall-watch".as_ref(),
        "--out".as_ref(),
        stalls.as_ref(),
        "--min-ms".as_ref(),
        "0".as_ref(),
        "--seconds".as_ref(),
        "0.05".as_ref(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&stalls).unwrap();
    assert!(
        text.starts_with("t_s,gap_ms\n") && text.lines().count() > 1,
        "{text}"
    );

    let mut rec = String::from(CSV_HEADER);
    for k in 0..50 {
        let t = 0.5 * k as f64;
        rec += &format!("\n1,{k},{t},{t},38,60,4,3,3,38,1.0,0.8,2,0,0,converged,,,");
    }
    let rec_path = dir.join("recording.csv");
    std::fs::write(&rec_path, rec).unwrap();
    let rss = dir.join("rss.csv");
    std::fs::write(
        &rss,
        "t_s,plant_kib,controller_kib,monitor_kib\n0,1,1,1\n5,1,1,1\n10,1,1,1",
    )
    .unwrap();
    let report = |extra: &[&std::ffi::OsStr]| {
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "soak-report".as_ref(),
            "--rss".as_ref(),
            rss.as_ref(),
            "--recording".as_ref(),
            rec_path.as_ref(),
        ];
        args.extend_from_slice(extra);
        run_appj(&args)
    };
    let with = report(&["--stalls".as_ref(), stalls.as_ref()]);
    assert!(
        with.status.success(),
        "{}",
        String::from_utf8_lossy(&with.stderr)
    );
    assert!(String::from_utf8_lossy(&with.stdout).contains("Stops of the machine"));
    let without = report(&[]);
    assert!(without.status.success());
    assert!(!String::from_utf8_lossy(&without.stdout).contains("Stops of the machine"));
    let missing = report(&["--stalls".as_ref(), dir.join("absent.csv").as_ref()]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("stall record"));
}
