use super::*;

const CHECKS: TsChecks = TsChecks {
    max_silence: Duration::from_millis(500),
    max_rate_c_per_s: 10.0,
};

#[test]
fn the_monitor_reports_repeats_jumps_and_silence() {
    let t0 = Instant::now();
    let s = |ms: u64| t0 + Duration::from_millis(ms);
    let mut m = TsMonitor::new(CHECKS, t0);
    assert_eq!(m.observe(35.0, s(100)), None);
    // 1 °C in 0.5 s: 2 °C/s, fine.
    assert_eq!(m.observe(36.0, s(600)), None);
    // The same frame twice more.
    assert_eq!(
        m.observe(36.0, s(1100)),
        Some(TsEvent::Repeated { times: 1 })
    );
    assert_eq!(
        m.observe(36.0, s(1600)),
        Some(TsEvent::Repeated { times: 2 })
    );
    // 6 °C in 0.5 s: 12 °C/s, faster than 10.
    match m.observe(42.0, s(2100)) {
        Some(TsEvent::Jump {
            delta_c,
            rate_c_per_s,
        }) => {
            assert!((delta_c - 6.0).abs() < 1e-12);
            assert!((rate_c_per_s - 12.0).abs() < 1e-9);
        }
        other => panic!("{other:?}"),
    }
    // A fall as fast is a jump too; after it the repeat count starts over.
    assert!(matches!(
        m.observe(36.0, s(2600)),
        Some(TsEvent::Jump { delta_c, .. }) if delta_c < 0.0
    ));
    assert_eq!(m.observe(36.5, s(3100)), None);
    // Silence: nothing at 0.5 s, reported once after it, again only after a new reading.
    assert_eq!(m.check_silence(s(3600)), None);
    assert_eq!(
        m.check_silence(s(3700)),
        Some(TsEvent::Stopped {
            silent: Duration::from_millis(600)
        })
    );
    assert_eq!(m.check_silence(s(5000)), None);
    assert_eq!(m.observe(36.6, s(5100)), None);
    assert!(m.check_silence(s(5700)).is_some());
    assert_eq!(m.last(), Some((36.6, s(5100))));
}

/// Collects readings and events until the source ends or `limit` passes.
fn drain(source: &mut TsSource, limit: Duration) -> (Vec<f64>, Vec<TsEvent>) {
    let (mut readings, mut events) = (vec![], vec![]);
    let until = Instant::now() + limit;
    while Instant::now() < until {
        let (reading, event) = source.next(Duration::from_millis(50));
        readings.extend(reading.map(|r| r.ts_c));
        if let Some(e) = event {
            let end = matches!(e, TsEvent::Ended { .. });
            events.push(e);
            if end {
                break;
            }
        }
    }
    (readings, events)
}

#[test]
fn a_command_that_prints_one_ts_per_line_is_read_and_checked() {
    let spec = TsSourceSpec::Command(vec![
        "sh".into(),
        "-c".into(),
        "printf '35.0\\n35.5\\n35.5\\nno frame\\n 36.0 \\n'".into(),
    ]);
    let checks = TsChecks {
        max_silence: Duration::from_secs(30),
        max_rate_c_per_s: 1e9,
    };
    let mut source = TsSource::start(&spec, checks).unwrap();
    let (readings, events) = drain(&mut source, Duration::from_secs(10));
    assert_eq!(readings, [35.0, 35.5, 35.5, 36.0]);
    assert_eq!(events[0], TsEvent::Repeated { times: 1 });
    assert_eq!(
        events[1],
        TsEvent::NotANumber {
            line: "no frame".into()
        }
    );
    assert!(
        matches!(&events[2], TsEvent::Ended { reason } if reason.contains("exited")),
        "{events:?}"
    );
    assert_eq!(source.last().unwrap().ts_c, 36.0);
}

#[test]
fn a_command_that_prints_nothing_is_reported_as_stopped_and_one_that_cannot_start_is_refused() {
    let spec = TsSourceSpec::Command(vec!["sh".into(), "-c".into(), "sleep 5".into()]);
    let checks = TsChecks {
        max_silence: Duration::from_millis(200),
        ..CHECKS
    };
    let mut source = TsSource::start(&spec, checks).unwrap();
    let (readings, events) = drain(&mut source, Duration::from_millis(600));
    assert!(readings.is_empty());
    assert!(
        matches!(events.as_slice(), [TsEvent::Stopped { silent }] if *silent > Duration::from_millis(200)),
        "{events:?}"
    );
    let missing = TsSourceSpec::Command(vec!["/nonexistent/lepton-reader".into()]);
    let err = TsSource::start(&missing, CHECKS).unwrap_err();
    assert!(
        err.to_string().contains("/nonexistent/lepton-reader"),
        "{err}"
    );
}

#[cfg(unix)]
#[test]
fn a_fifo_is_read_across_writers_and_a_jump_is_reported() {
    use std::io::Write;
    let dir = std::env::temp_dir().join(format!("appj-ts-fifo-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("ts");
    let _ = std::fs::remove_file(&path);
    nix::unistd::mkfifo(&path, nix::sys::stat::Mode::S_IRWXU).unwrap();
    let mut source = TsSource::start(&TsSourceSpec::File(path.clone()), CHECKS).unwrap();
    // Two writers one after the other, as a camera program restarted.
    // The rate is taken between arrivals: readings 0.1 s apart.
    for chunk in [&["40.0\n", "40.2\n"][..], &["55.0\n"]] {
        let mut w = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        for reading in chunk {
            w.write_all(reading.as_bytes()).unwrap();
            w.flush().unwrap();
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let (readings, events) = drain(&mut source, Duration::from_millis(400));
    assert_eq!(readings, [40.0, 40.2, 55.0]);
    assert!(
        matches!(events.first(), Some(TsEvent::Jump { delta_c, .. }) if (*delta_c - 14.8).abs() < 1e-9),
        "{events:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_regular_file_is_followed_as_it_grows() {
    use std::io::Write;
    let path = std::env::temp_dir().join(format!("appj-ts-file-{}.txt", std::process::id()));
    std::fs::write(&path, "30.0\n").unwrap();
    let mut source = TsSource::start(&TsSourceSpec::File(path.clone()), CHECKS).unwrap();
    let (first, _) = drain(&mut source, Duration::from_millis(200));
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(&path)
        .unwrap();
    f.write_all(b"30.5\n31.0").unwrap();
    f.flush().unwrap();
    let (second, _) = drain(&mut source, Duration::from_millis(200));
    // The unfinished "31.0" is not read until its line ends.
    f.write_all(b"\n").unwrap();
    let (third, _) = drain(&mut source, Duration::from_millis(200));
    assert_eq!((first, second, third), (vec![30.0], vec![30.5], vec![31.0]));
    let missing = std::env::temp_dir().join("appj-no-such-ts-file");
    let mut gone = TsSource::start(&TsSourceSpec::File(missing), CHECKS).unwrap();
    let (_, events) = drain(&mut gone, Duration::from_secs(2));
    assert!(
        matches!(events.as_slice(), [TsEvent::Ended { reason }] if reason.contains("appj-no-such-ts-file")),
        "{events:?}"
    );
    let _ = std::fs::remove_file(&path);
}
