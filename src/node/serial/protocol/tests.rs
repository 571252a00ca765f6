use super::*;

/// CRC-8/MAXIM-DOW bit by bit (reflected polynomial 0x8C), independent of the `crc` crate.
fn crc8_bitwise(bytes: &[u8]) -> u8 {
    let mut crc = 0u8;
    for &b in bytes {
        let mut x = crc ^ b;
        for _ in 0..8 {
            x = if x & 1 != 0 { (x >> 1) ^ 0x8C } else { x >> 1 };
        }
        crc = x;
    }
    crc
}

/// A v14 line's data as the firmware prints it, by hand: 1.5 s after start, 6.10 (voltage),
/// 20 kHz, 3 slm, 4 mm, duty 100 % glued to intensity 1 = 512, intensity 2 = 487, 1.20 V,
/// 36.50 °C, 2.10, x = y = 0, no oxygen, 3 W set, 2.52 W measured.
const DATA: &str =
    "1500.00,6.10,20.00,3.00,4.00,100.00512,487,1.20,36.50,2.10,0.00,0.00,0.00,3.00,2.52";

fn line_of(data: &str) -> String {
    format!(
        "{data},{}\r\n",
        crc8_bitwise(format!("{data}\0").as_bytes())
    )
}

#[test]
fn the_crc_is_crc8_maxim_over_the_text_and_a_nul_as_the_lab_reader_computes_it() {
    // The catalogue's check value of CRC-8/MAXIM-DOW.
    assert_eq!(CRC8.checksum(b"123456789"), 0xA1);
    assert_eq!(crc8_bitwise(b"123456789"), 0xA1);
    // The NUL counts: the line's CRC is not the CRC of its text alone.
    let with_nul = crc8_bitwise(format!("{DATA}\0").as_bytes());
    assert_eq!(line_crc(DATA), with_nul);
    assert_ne!(line_crc(DATA), crc8_bitwise(DATA.as_bytes()));
}

#[test]
fn a_hand_built_line_parses_into_the_fields_in_the_readers_order() {
    let line = line_of(DATA);
    let t = parse_line(&line).unwrap();
    assert_eq!(t.millis, 1500.0);
    assert_eq!(t.applied_voltage, 6.1);
    assert_eq!(t.frequency_khz, 20.0);
    assert_eq!(t.flow_slm, 3.0);
    assert_eq!(t.distance_mm, 4.0);
    assert_eq!(t.duty_pct, 100.0);
    assert_eq!(t.intensity_1, 512);
    assert_eq!(t.intensity_2, 487);
    assert_eq!(t.embedded_voltage, 1.2);
    assert_eq!(t.embedded_temperature_c, 36.5);
    assert_eq!(t.embedded_current, 2.1);
    assert_eq!((t.x_mm, t.y_mm, t.secondary_flow), (0.0, 0.0, 0.0));
    assert_eq!(t.power_setpoint_w, 3.0);
    assert_eq!(t.embedded_power_w, 2.52);
    // The lab reader's view of the same line: `line.split(',')`, index 13 the power setpoint,
    // 14 the embedded power, 6 the intensity `Is`, the last the CRC as a decimal integer.
    let l: Vec<&str> = line.trim_end().split(',').collect();
    assert_eq!(l.len(), TELEMETRY_FIELDS);
    assert_eq!(l[13].parse::<f64>().unwrap(), t.power_setpoint_w);
    assert_eq!(l[14].parse::<f64>().unwrap(), t.embedded_power_w);
    assert_eq!(l[6].parse::<u32>().unwrap(), t.intensity_2);
    assert_eq!(l[15].parse::<u8>().unwrap(), line_crc(&l[..15].join(",")));
    // Without its line end, and with `\n` alone, it is the same line.
    assert_eq!(parse_line(line.trim_end()).unwrap(), t);
    assert_eq!(parse_line(&line.replace('\r', "")).unwrap(), t);
}

#[test]
fn format_line_writes_what_parse_line_reads_and_what_the_firmware_prints() {
    let t = parse_line(&line_of(DATA)).unwrap();
    assert_eq!(format_line(&t), line_of(DATA));
    let mut sensor_failed = t;
    sensor_failed.embedded_temperature_c = f64::NAN;
    let line = format_line(&sensor_failed);
    assert!(line.contains(",nan,"), "{line}");
    assert!(parse_line(&line).unwrap().embedded_temperature_c.is_nan());
}

#[test]
fn bad_lines_are_refused_with_what_is_wrong() {
    let good = line_of(DATA);
    let (data, crc) = good.trim_end().rsplit_once(',').unwrap();
    let crc: u8 = crc.parse().unwrap();
    assert_eq!(parse_line("\r\n"), Err(ProtocolError::Empty));
    // A bad CRC.
    let wrong = crc.wrapping_add(1);
    assert_eq!(
        parse_line(&format!("{data},{wrong}\r\n")),
        Err(ProtocolError::Crc {
            stated: wrong,
            computed: crc
        })
    );
    // A short line (the firmware's first line after the port opens is often cut).
    assert_eq!(
        parse_line("20.00,3.00,4.00,100.00512,487,1.20\r\n"),
        Err(ProtocolError::FieldCount {
            found: 6,
            expected: 16
        })
    );
    // Two lines run together (a lost line end).
    let two = format!("{}{}", good.trim_end(), good);
    assert!(matches!(
        parse_line(&two),
        Err(ProtocolError::FieldCount { found: 31, .. })
    ));
    // Garbled bytes.
    assert!(matches!(
        parse_line("1500.00,6.1\u{7f}0\r\n"),
        Err(ProtocolError::Garbled { byte: 0x7f, at: 11 })
    ));
    assert!(matches!(
        parse_line(&good.replacen('\r', "", 1).replacen(',', "\r,", 1)),
        Err(ProtocolError::Garbled { byte: b'\r', .. })
    ));
    // A CRC field that is no byte.
    for bad in ["256", "0x3f", "", "-1", "012"] {
        assert_eq!(
            parse_line(&format!("{data},{bad}")),
            Err(ProtocolError::BadCrcField { text: bad.into() }),
            "{bad}"
        );
    }
    // A non-numeric field with a right CRC (the firmware never prints one; a line made so).
    let not_number = DATA.replace("36.50", "36.5x");
    assert_eq!(
        parse_line(&line_of(&not_number)),
        Err(ProtocolError::NotNumeric {
            index: 8,
            name: "embedded temperature",
            text: "36.5x".into()
        })
    );
    // A float not in the firmware's two-decimal format.
    let one_decimal = DATA.replace("3.00,4.00", "3.0,4.00");
    assert!(matches!(
        parse_line(&line_of(&one_decimal)),
        Err(ProtocolError::NotNumeric { index: 3, .. })
    ));
    // Field 5 without intensity 1's digits after the duty's decimals.
    let no_glue = DATA.replace("100.00512", "100.00");
    assert!(matches!(
        parse_line(&line_of(&no_glue)),
        Err(ProtocolError::NotNumeric { index: 5, .. })
    ));
    // A firmware text line (its DEBUG messages).
    assert!(matches!(
        parse_line("duty cycle set!\r\n"),
        Err(ProtocolError::FieldCount { found: 1, .. })
    ));
}

/// Lines like the firmware's over a range of values (deterministic).
fn sample_lines() -> Vec<String> {
    let mut lines = vec![line_of(DATA)];
    for i in 0..60u32 {
        let f = f64::from(i);
        let t = Telemetry {
            millis: 1000.0 + 37.0 * f,
            applied_voltage: (f * 0.17) % 10.0,
            frequency_khz: 10.0 + (f * 0.3) % 10.0,
            flow_slm: (f * 0.41) % 10.0,
            distance_mm: 2.0 + (f * 0.13) % 5.0,
            duty_pct: 10.0 + (f * 7.0) % 90.0,
            intensity_1: (i * 97) % 1024,
            intensity_2: (i * 31) % 1024,
            embedded_voltage: (f * 0.07) % 5.0,
            embedded_temperature_c: 25.0 + (f * 0.9) % 30.0,
            embedded_current: (f * 0.11) % 5.0,
            x_mm: -5.0 + (f * 0.5) % 10.0,
            y_mm: 0.0,
            secondary_flow: 0.0,
            power_setpoint_w: 1.5 + (f * 0.23) % 3.5,
            embedded_power_w: 1.0 + (f * 0.19) % 4.0,
        };
        lines.push(format_line(&t));
    }
    lines
}

#[test]
fn every_single_byte_substitution_is_refused() {
    // CRC-8 detects every error burst of at most 8 bits, so any one byte of the text changed
    // to any other value is caught; a changed CRC digit no longer states the CRC, and a changed
    // line end or comma breaks the layout. Every position, every other byte value.
    let mut tried = 0;
    for line in sample_lines() {
        let bytes = line.as_bytes();
        // The final `\n` is the line's delimiter, not read as part of it.
        for at in 0..bytes.len() - 1 {
            for value in 0..=255u8 {
                if value == bytes[at] {
                    continue;
                }
                let mut corrupted = bytes.to_vec();
                corrupted[at] = value;
                let text = String::from_utf8_lossy(&corrupted);
                // A `\r` turned into `\n` cuts the line there: what is before is the line read,
                // the rest is empty: both are refused or the same line.
                let accepted = text
                    .split_inclusive('\n')
                    .filter_map(|l| parse_line(l).ok())
                    .collect::<Vec<_>>();
                let intact = parse_line(&line).unwrap();
                assert!(
                    (accepted.is_empty() || at >= bytes.len() - 2)
                        && accepted.iter().all(|t| *t == intact),
                    "byte {at} of {line:?} set to {value:#04x} was accepted"
                );
                tried += 1;
            }
        }
    }
    assert!(tried > 100_000, "{tried}");
}

#[test]
fn a_dropped_byte_is_refused_but_for_crc8_collisions_which_are_counted() {
    // CRC-8 does not guarantee to catch a deleted byte (the text is one byte shorter, not
    // changed in a burst). Beyond the CRC, the format catches deletions of a comma (field
    // count), a point or a decimal (two-decimal floats), a CRC digit (it no longer states the
    // CRC) and the `\n` (two lines run together). What is left are deletions of an integer
    // digit, a minus or a digit of an intensity, which only the CRC can catch: it misses one
    // in 256 of those on average. The `\r` may go: the line is intact.
    let (mut dropped, mut accepted_corrupt, mut crc_only) = (0u32, 0u32, 0u32);
    for line in sample_lines() {
        let intact = parse_line(&line).unwrap();
        let bytes = line.as_bytes();
        for at in 0..bytes.len() {
            let mut shorter = bytes.to_vec();
            shorter.remove(at);
            let text = String::from_utf8(shorter).unwrap();
            dropped += 1;
            let result = parse_line(&text);
            if bytes[at] == b'\r' {
                assert_eq!(result, Ok(intact), "a dropped \\r changes nothing");
                continue;
            }
            if bytes[at] == b'\n' {
                // The next line runs on into this one.
                assert!(parse_line(&format!("{text}{line}")).is_err());
                continue;
            }
            let data_end = line.rfind(',').unwrap();
            let integer_digit = at < data_end
                && bytes[at].is_ascii_digit()
                && !line[..at].ends_with('.')
                && !line[..at.saturating_sub(1)].ends_with('.');
            if integer_digit || bytes[at] == b'-' {
                crc_only += 1;
            }
            if let Ok(t) = result {
                // Only a deletion that the format cannot see, missed by the CRC.
                assert!(
                    integer_digit || bytes[at] == b'-',
                    "dropping byte {at} ({:?}) of {line:?} was accepted",
                    bytes[at] as char
                );
                assert_ne!(t, intact);
                accepted_corrupt += 1;
            }
        }
    }
    assert!(dropped > 4000, "{dropped}");
    // About 1/256 of the deletions only the CRC sees; allow three times that.
    assert!(
        f64::from(accepted_corrupt) <= 3.0 * f64::from(crc_only) / 256.0 + 1.0,
        "{accepted_corrupt} of {crc_only} deletions seen by the CRC only were accepted"
    );
}

#[test]
fn commands_are_written_as_the_lab_sends_them_and_non_finite_ones_refused() {
    assert_eq!(Command::Power(3.456).to_line().unwrap(), "w,3.46\n");
    assert_eq!(Command::Flow(2.0).to_line().unwrap(), "q,2.00\n");
    assert_eq!(Command::Duty(100.0).to_line().unwrap(), "p,100.00\n");
    assert_eq!(Command::Frequency(15.0).to_line().unwrap(), "f,15.00\n");
    assert_eq!(Command::Distance(4.0).to_line().unwrap(), "d,4.00\n");
    assert_eq!(
        Command::Power(f64::NAN).to_line(),
        Err(ProtocolError::NonFiniteCommand { letter: 'w' })
    );
    assert!(Command::Flow(f64::INFINITY).to_line().is_err());
    for c in [
        Command::Power(1.0),
        Command::Flow(1.0),
        Command::Duty(1.0),
        Command::Frequency(1.0),
        Command::Distance(1.0),
        Command::SecondaryFlow(1.0),
        Command::X(1.0),
        Command::Y(1.0),
        Command::Voltage(1.0),
    ] {
        assert_eq!(Command::from_letter(c.letter(), 1.0), Some(c));
    }
    assert_eq!(Command::from_letter('z', 1.0), None);
    assert_eq!(Command::Power(0.0).firmware_range(), (0.0, 12.0));
    assert_eq!(Command::Duty(0.0).firmware_range(), (10.0, 100.0));
}
