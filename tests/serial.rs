//! The lab's Arduino protocol against the simulated board (src/node/serial/fake_device.rs) on a
//! pseudo-terminal, opened as a serial port with the `serialport` crate as the bridge will.

use appj::jet::JetSpec;
use appj::node::serial::backend::{SerialBackend, SerialConfig};
use appj::node::serial::fake_device::{FakeConfig, FakeDevice, Setpoints};
use appj::node::serial::protocol::{parse_line, Command, ProtocolError, BAUD};
use appj::node::serial::ts_source::{TsChecks, TsSource, TsSourceSpec};
use appj::plant::{Inputs, PlantModel};
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::time::{Duration, Instant};

fn calibrated() -> (PlantModel, JetSpec) {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/plants/calibrated/mesbah-2020.toml");
    (
        PlantModel::load(&path).unwrap(),
        JetSpec::load(&path).unwrap(),
    )
}

fn fake(config: FakeConfig) -> FakeDevice {
    FakeDevice::start(FakeConfig {
        model: calibrated().0,
        ..config
    })
    .unwrap()
}

fn open(device: &FakeDevice) -> Box<dyn serialport::SerialPort> {
    serialport::new(device.path().to_string_lossy(), BAUD)
        .timeout(Duration::from_secs(2))
        .open()
        .unwrap()
}

/// Reads lines until `f` says stop or `limit` passes; returns them all.
fn read_until(
    reader: &mut impl BufRead,
    limit: Duration,
    mut f: impl FnMut(&str) -> bool,
) -> Vec<String> {
    let until = Instant::now() + limit;
    let mut lines = vec![];
    while Instant::now() < until {
        let mut buf = Vec::new();
        if reader.read_until(b'\n', &mut buf).is_err() {
            continue;
        }
        let line = String::from_utf8_lossy(&buf).into_owned();
        let stop = f(&line);
        lines.push(line);
        if stop {
            break;
        }
    }
    lines
}

#[test]
fn the_fake_board_takes_commands_saturates_them_and_streams_lines_with_the_crc() {
    let device = fake(FakeConfig {
        period: Duration::from_millis(10),
        debug_acks: true,
        ..FakeConfig::default()
    });
    let mut port = open(&device);
    let mut reader = BufReader::new(port.try_clone().unwrap());
    // Defaults first: no power, no flow, 20 kHz, 4 mm.
    let first_valid = read_until(&mut reader, Duration::from_secs(5), |l| {
        parse_line(l).is_ok()
    });
    let t = parse_line(first_valid.last().unwrap()).unwrap();
    assert_eq!(
        (
            t.power_setpoint_w,
            t.flow_slm,
            t.frequency_khz,
            t.distance_mm
        ),
        (0.0, 0.0, 20.0, 4.0)
    );
    // Ignite as the lab does (duty, power, flow), the power above the firmware's 12 W and the
    // flow above its 10 slm; then a duty below its 10 %.
    for c in [
        Command::Duty(100.0),
        Command::Power(20.0),
        Command::Flow(12.5),
    ] {
        port.write_all(c.to_line().unwrap().as_bytes()).unwrap();
    }
    port.flush().unwrap();
    // The DEBUG acknowledgement comes as a text line, which is no telemetry.
    let lines = read_until(&mut reader, Duration::from_secs(5), |l| {
        parse_line(l).is_ok_and(|t| t.flow_slm == 10.0)
    });
    assert!(
        lines.iter().any(|l| l == "duty cycle set!\r\n"),
        "{lines:?}"
    );
    assert!(matches!(
        parse_line("duty cycle set!\r\n"),
        Err(ProtocolError::FieldCount { .. })
    ));
    let t = parse_line(lines.last().unwrap()).unwrap();
    assert_eq!(
        (t.power_setpoint_w, t.flow_slm, t.duty_pct),
        (12.0, 10.0, 100.0)
    );
    // The loop's target, 12 W × 100 %, is outside 1–10 W: the firmware's clamps are no-ops
    // there, so the target keeps its value (none yet) and nothing is delivered.
    let lines = read_until(&mut reader, Duration::from_millis(300), |_| false);
    assert!(lines
        .iter()
        .filter_map(|l| parse_line(l).ok())
        .all(|t| t.embedded_power_w == 0.0));
    let s = device.setpoints();
    assert_eq!((s.power_w, s.flow_slm, s.duty_pct), (12.0, 10.0, 100.0));
    // 8 W is a target, beyond what the voltage (at most 10, 2 per watt) delivers: 5 W.
    port.write_all(b"w,8\n").unwrap();
    let lines = read_until(&mut reader, Duration::from_secs(5), |l| {
        parse_line(l).is_ok_and(|t| t.applied_voltage >= 10.0)
    });
    let t = parse_line(lines.last().unwrap()).unwrap();
    assert_eq!((t.applied_voltage, t.power_setpoint_w), (10.0, 8.0));
    assert!((t.embedded_power_w - 5.0).abs() < 0.01, "{t:?}");
    // The lab's reader's check of a line from the board: CRC-8/Maxim of the text and a NUL.
    let line = lines.last().unwrap().trim_end().to_owned();
    let (data, crc) = line.rsplit_once(',').unwrap();
    let crc8 = crc::Crc::<u8>::new(&crc::CRC_8_MAXIM_DOW);
    assert_eq!(
        crc.parse::<u8>().unwrap(),
        crc8.checksum(format!("{data}\0").as_bytes())
    );
    // An unknown letter changes nothing; the Z stepper travels 0.04 mm a line.
    port.write_all(b"z,1\nd,5\n").unwrap();
    let lines = read_until(&mut reader, Duration::from_secs(5), |l| {
        parse_line(l).is_ok_and(|t| t.distance_mm >= 5.0)
    });
    let moved: Vec<f64> = lines
        .iter()
        .filter_map(|l| parse_line(l).ok())
        .map(|t| t.distance_mm)
        .collect();
    assert!(moved.len() >= 24, "{moved:?}");
    assert!(
        moved.windows(2).all(|w| w[1] - w[0] <= 0.04 + 1e-9),
        "{moved:?}"
    );
    assert_eq!(device.counters().unknown, 1);
}

#[test]
fn the_watchdog_restarts_a_hung_board_with_its_defaults() {
    let device = fake(FakeConfig {
        period: Duration::from_millis(10),
        watchdog: Duration::from_millis(300),
        ..FakeConfig::default()
    });
    let mut port = open(&device);
    port.write_all(b"p,100\nw,3\nq,3\n").unwrap();
    let mut reader = BufReader::new(port.try_clone().unwrap());
    read_until(&mut reader, Duration::from_secs(5), |l| {
        parse_line(l).is_ok_and(|t| t.power_setpoint_w == 3.0)
    });
    // A hang shorter than the watchdog: the setpoints stay.
    device.hang(Duration::from_millis(100));
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(device.counters().restarts, 0);
    assert_eq!(device.setpoints().power_w, 3.0);
    // Longer: the board restarts, its clock from 0, its setpoints the defaults.
    device.hang(Duration::from_secs(2));
    let lines = read_until(&mut reader, Duration::from_secs(5), |l| {
        parse_line(l).is_ok_and(|t| t.millis < 100.0)
    });
    let t = parse_line(lines.last().unwrap()).unwrap();
    assert_eq!(
        (t.power_setpoint_w, t.flow_slm, t.duty_pct),
        (0.0, 0.0, 0.0)
    );
    assert_eq!(device.counters().restarts, 1);
    assert_eq!(device.setpoints(), Setpoints::DEFAULT);
}

#[test]
fn corrupted_and_shortened_lines_are_refused_by_the_check() {
    let device = fake(FakeConfig {
        period: Duration::from_millis(2),
        corrupt_fraction: 0.1,
        drop_fraction: 0.1,
        seed: 7,
        ..FakeConfig::default()
    });
    let port = open(&device);
    let mut reader = BufReader::new(port);
    let mut lines = read_until(&mut reader, Duration::from_secs(20), {
        let mut n = 0;
        move |_| {
            n += 1;
            n == 1500
        }
    });
    lines.remove(0); // may be cut by the open
    let valid = lines.iter().filter(|l| parse_line(l).is_ok()).count();
    let bad = lines.len() - valid;
    // About 19 % of the lines are damaged (one in ten corrupted, one in ten shortened); the
    // check refuses all but the rare CRC-8 miss of a dropped digit (protocol's unit tests).
    let c = device.counters();
    assert!(c.corrupted > 50 && c.dropped > 50, "{c:?}");
    let damaged_share = bad as f64 / lines.len() as f64;
    assert!(
        (0.12..0.26).contains(&damaged_share),
        "{bad} of {} refused, {c:?}",
        lines.len()
    );
}

#[test]
fn the_backend_sends_setpoints_within_the_jets_limits_skips_bad_lines_and_reads_ts() {
    let (_, jet) = calibrated();
    let device = fake(FakeConfig {
        period: Duration::from_millis(5),
        corrupt_fraction: 0.05,
        drop_fraction: 0.05,
        seed: 3,
        ..FakeConfig::default()
    });
    let ts = TsSource::start(
        &TsSourceSpec::Command(vec![
            "sh".into(),
            "-c".into(),
            "while :; do echo 41.5; sleep 0.05; done".into(),
        ]),
        TsChecks::default(),
    )
    .unwrap();
    let mut backend =
        SerialBackend::open(SerialConfig::new(device.path(), jet.limits), Some(ts)).unwrap();
    assert_eq!(
        backend.counters().commands,
        0,
        "nothing is sent before a valid line"
    );
    // Ignite: the duty cycle, then a setpoint beyond the jet's highest power and flow.
    backend.send(Command::Duty(100.0)).unwrap();
    let sent = backend
        .apply(Inputs {
            power_w: 9.0,
            flow_slm: 9.0,
        })
        .unwrap();
    assert!(jet.limits.inputs.power_w.max < 9.0 && jet.limits.inputs.flow_slm.max < 9.0);
    assert_eq!(
        sent,
        Inputs {
            power_w: jet.limits.inputs.power_w.max,
            flow_slm: jet.limits.inputs.flow_slm.max
        }
    );
    assert!(backend
        .apply(Inputs {
            power_w: f64::NAN,
            flow_slm: 3.0
        })
        .is_err());
    let mut last = None;
    for _ in 0..400 {
        let r = backend
            .next_reading(Duration::from_secs(1))
            .unwrap()
            .expect("a valid line");
        last = Some(r);
    }
    let r = last.unwrap();
    assert_eq!(
        (r.telemetry.power_setpoint_w, r.telemetry.flow_slm),
        (sent.power_w, sent.flow_slm)
    );
    assert_eq!(r.ts.map(|t| t.ts_c), Some(41.5));
    let c = backend.counters();
    assert!(c.bad_crc + c.malformed > 10, "{c:?}");
    assert_eq!(c.valid, c.lines - c.bad_crc - c.malformed, "{c:?}");
    assert_eq!(c.clamped, 1);
    // Close: the jet left at its minimum power.
    let counters = backend.close().unwrap();
    assert_eq!(counters.commands, 4);
    let until = Instant::now() + Duration::from_secs(2);
    while device.setpoints().power_w != 1.5 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(device.setpoints().power_w, 1.5);
}

#[test]
fn a_missing_device_or_a_silent_one_is_refused_at_open() {
    let (_, jet) = calibrated();
    let err = SerialBackend::open(SerialConfig::new("/dev/no-such-arduino", jet.limits), None)
        .unwrap_err();
    assert!(err.to_string().contains("/dev/no-such-arduino"), "{err}");
    let device = fake(FakeConfig {
        period: Duration::from_millis(10),
        ..FakeConfig::default()
    });
    device.hang(Duration::from_secs(3));
    let config = SerialConfig {
        first_line_timeout: Duration::from_millis(300),
        ..SerialConfig::new(device.path(), jet.limits)
    };
    let err = SerialBackend::open(config, None).unwrap_err();
    assert!(err.to_string().contains("no valid telemetry line"), "{err}");
}
