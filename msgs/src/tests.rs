use super::*;
use proptest::prelude::*;

fn measurement() -> Measurement {
    Measurement {
        jet: "jet0".into(),
        run_id: 0x0A0B_0C0D,
        seq: 1,
        t_valid_ns: 2,
        ts_c: 1.0,
        tg_c: Some(-2.0),
        distance_mm: 4.0,
    }
}

/// The same measurement from a jet that measures Ts only.
fn ts_only_measurement() -> Measurement {
    Measurement {
        tg_c: None,
        ..measurement()
    }
}

/// Golden bytes, written out by hand from the layout in msgs/README.md. A failing test here
/// means a protocol migration (bump SCHEMA_VERSION and the README), not a vector to update.
#[test]
fn measurement_golden_bytes() {
    let golden: Vec<u8> = [
        &[4u8, 1][..],
        &[4, b'j', b'e', b't', b'0'],
        &[0x0D, 0x0C, 0x0B, 0x0A],
        &[1, 0, 0, 0, 0, 0, 0, 0],
        &[2, 0, 0, 0, 0, 0, 0, 0],
        &[0, 0, 0, 0, 0, 0, 0xF0, 0x3F],
        &[1],
        &[0, 0, 0, 0, 0, 0, 0, 0xC0],
        &[0, 0, 0, 0, 0, 0, 0x10, 0x40],
    ]
    .concat();
    assert_eq!(golden.len(), 48 + 4);
    assert_eq!(encode(&measurement()), golden);
    assert_eq!(decode::<Measurement>(&golden).unwrap(), measurement());
}

/// A jet that measures Ts only: Tg is the single byte `0`, the payload 9 bytes shorter.
#[test]
fn ts_only_measurement_golden_bytes() {
    let golden: Vec<u8> = [
        &[4u8, 1][..],
        &[4, b'j', b'e', b't', b'0'],
        &[0x0D, 0x0C, 0x0B, 0x0A],
        &[1, 0, 0, 0, 0, 0, 0, 0],
        &[2, 0, 0, 0, 0, 0, 0, 0],
        &[0, 0, 0, 0, 0, 0, 0xF0, 0x3F],
        &[0],
        &[0, 0, 0, 0, 0, 0, 0x10, 0x40],
    ]
    .concat();
    assert_eq!(golden.len(), 40 + 4);
    assert_eq!(encode(&ts_only_measurement()), golden);
    let back = decode::<Measurement>(&golden).unwrap();
    assert_eq!(back, ts_only_measurement());
    assert_eq!(back.tg_c, None);
    // The borrowed decoding reads no Tg either.
    assert_eq!(decode::<Measurement<&str>>(&golden).unwrap().tg_c, None);
}

/// The Tg tag byte is `0` or `1` and nothing else; a `0` tag followed by a Tg, or a `1` tag
/// without one, does not follow the layout.
#[test]
fn a_bad_tg_tag_is_refused() {
    let some = encode(&measurement());
    let none = encode(&ts_only_measurement());
    let tag = 2 + 1 + 4 + 4 + 8 + 8 + 8;
    assert_eq!((some[tag], none[tag]), (1, 0));
    for bad in [2u8, 0x80, 0xFF] {
        let mut b = some.clone();
        b[tag] = bad;
        assert!(
            matches!(
                decode::<Measurement>(&b),
                Err(DecodeError::Malformed { .. })
            ),
            "tag {bad:#x} accepted"
        );
    }
    // Tag 0 with the Tg's 8 bytes still there: 8 trailing bytes.
    let mut b = some.clone();
    b[tag] = 0;
    assert!(matches!(
        decode::<Measurement>(&b),
        Err(DecodeError::TrailingBytes { extra: 8, .. })
    ));
    // Tag 1 without a Tg: the distance is read as Tg and the body ends early.
    let mut b = none.clone();
    b[tag] = 1;
    assert!(matches!(
        decode::<Measurement>(&b),
        Err(DecodeError::Malformed { .. })
    ));
}

/// The borrowed decoding the controller node uses reads the same measurement as the owned one,
/// refuses what it refuses, and a reused buffer encodes the same bytes as `encode`.
#[test]
fn a_borrowed_measurement_and_a_reused_buffer_match_the_owned_forms() {
    let bytes = encode(&measurement());
    let borrowed = decode::<Measurement<&str>>(&bytes).unwrap();
    assert_eq!(borrowed.jet, "jet0");
    assert_eq!(encode(&borrowed), bytes);
    let mut buffer = b"left over from a longer message".to_vec();
    encode_into(&measurement(), &mut buffer);
    assert_eq!(buffer, bytes);
    // The jet id's length as the two-byte varint `84 00`: refused by both.
    let mut long = bytes[..2].to_vec();
    long.extend([0x84, 0x00]);
    long.extend(&bytes[3..]);
    assert!(decode::<Measurement>(&long).is_err());
    assert!(decode::<Measurement<&str>>(&long).is_err());
    // A jet id that breaks the rules, in a well-formed body.
    let bad = encode(&Measurement {
        jet: "jet/0",
        ..borrowed
    });
    assert!(matches!(
        decode::<Measurement<&str>>(&bad),
        Err(DecodeError::Invalid { .. })
    ));
}

#[test]
fn setpoint_golden_bytes() {
    let sp = Setpoint {
        seq: 7,
        run_id: 0x0A0B_0C0D,
        answers_seq: 6,
        controller: 0x1122_3344,
        power_w: 3.5,
        flow_slm: 2.0,
    };
    let golden: Vec<u8> = [
        &[4u8, 2][..],
        &[7, 0, 0, 0, 0, 0, 0, 0],
        &[0x0D, 0x0C, 0x0B, 0x0A],
        &[6, 0, 0, 0, 0, 0, 0, 0],
        &[0x44, 0x33, 0x22, 0x11],
        &[0, 0, 0, 0, 0, 0, 0x0C, 0x40],
        &[0, 0, 0, 0, 0, 0, 0, 0x40],
    ]
    .concat();
    assert_eq!(encode(&sp), golden);
    assert_eq!(decode::<Setpoint>(&golden).unwrap(), sp);
}

#[test]
fn reference_golden_bytes() {
    let r = ReferenceChange { ts_ref_c: 40.0 };
    let golden: Vec<u8> = [&[4u8, 3][..], &[0, 0, 0, 0, 0, 0, 0x44, 0x40]].concat();
    assert_eq!(encode(&r), golden);
    assert_eq!(decode::<ReferenceChange>(&golden).unwrap(), r);
    assert!(matches!(
        decode::<ReferenceChange>(&golden[..9]),
        Err(DecodeError::Malformed { .. })
    ));
    assert!(matches!(
        decode::<Setpoint>(&golden),
        Err(DecodeError::WrongKind {
            found: 3,
            expected: 2,
            ..
        })
    ));
}

#[test]
fn wrong_version_kind_truncation_and_trailing_bytes_are_errors() {
    let good = encode(&measurement());
    let mut v1 = good.clone();
    v1[0] = 1;
    assert!(matches!(
        decode::<Measurement>(&v1),
        Err(DecodeError::WrongVersion { found: 1, .. })
    ));
    assert!(matches!(
        decode::<Setpoint>(&good),
        Err(DecodeError::WrongKind { found: 1, .. })
    ));
    assert!(matches!(
        decode::<Measurement>(&good[..1]),
        Err(DecodeError::TooShort { .. })
    ));
    for cut in 2..good.len() {
        assert!(
            matches!(
                decode::<Measurement>(&good[..cut]),
                Err(DecodeError::Malformed { .. })
            ),
            "truncated to {cut} bytes was accepted"
        );
    }
    let mut long = good.clone();
    long.push(0);
    assert!(matches!(
        decode::<Measurement>(&long),
        Err(DecodeError::TrailingBytes { extra: 1, .. })
    ));
    let bad_jet = encode(&Measurement {
        jet: "a/b".into(),
        ..measurement()
    });
    assert!(matches!(
        decode::<Measurement>(&bad_jet),
        Err(DecodeError::Invalid { .. })
    ));
    // The error says what went wrong in words.
    let text = decode::<Measurement>(&v1).unwrap_err().to_string();
    assert!(
        text.contains("schema version 1") && text.contains("no plant run id"),
        "{text}"
    );
    // A version-3 measurement (Tg mandatory): refused with a hint at the optional Tg.
    let mut v3 = good.clone();
    v3[0] = 3;
    let text = decode::<Measurement>(&v3).unwrap_err().to_string();
    assert!(
        text.contains("schema version 3")
            && text.contains("version 4")
            && text.contains("optional")
            && text.contains("Tg"),
        "{text}"
    );
    // A version-2 setpoint (no controller id) is refused with the same kind of hint.
    let mut v2 = encode(&Setpoint {
        seq: 1,
        run_id: 2,
        answers_seq: 3,
        controller: 4,
        power_w: 3.0,
        flow_slm: 2.0,
    });
    v2[0] = 2;
    let text = decode::<Setpoint>(&v2).unwrap_err().to_string();
    assert!(
        text.contains("schema version 2") && text.contains("no controller id"),
        "{text}"
    );
}

#[test]
fn controller_tickets_sort_by_age_and_round_trip_through_their_key() {
    let jet = JetId::new("lab-3").unwrap();
    let older = ControllerTicket {
        started_ms: 1_765_000_000_123,
        id: 0xffff_fff0,
    };
    let younger = ControllerTicket {
        started_ms: 1_765_000_000_124,
        id: 1,
    };
    assert!(older < younger, "the older ticket must sort first");
    let key = older.key(&jet);
    assert_eq!(key, "appj/lab-3/alive/controller/1765000000123-fffffff0");
    assert_eq!(ControllerTicket::from_key(&key), Some(older));
    // The key's lexicographic order is the tickets' order (fixed-width fields).
    assert!(key < younger.key(&jet));
    assert_eq!(controllers_key(&jet), "appj/lab-3/alive/controller/*");
    for bad in [
        "appj/lab-3/alive/controller",
        "appj/lab-3/alive/plant",
        "appj/lab-3/alive/controller/1765000000123",
        "appj/lab-3/alive/controller/176500000012-fffffff0",
        "appj/lab-3/alive/controller/1765000000123-FFFFFFF0",
        "appj/lab-3/alive/controller/1765000000123-fffffff0x",
        "appj/lab-3/alive/controller/+765000000123-fffffff0",
    ] {
        assert_eq!(ControllerTicket::from_key(bad), None, "{bad} accepted");
    }
}

/// The jet id's length as a longer varint (`84 00`, `84 80 00` for 4) is the same value to
/// postcard, but not the layout of the README: refused.
#[test]
fn a_jet_id_length_in_more_than_one_byte_is_refused() {
    let good = encode(&measurement());
    for long_length in [&[0x84u8, 0x00][..], &[0x84, 0x80, 0x00]] {
        let bytes = [&good[..2], long_length, &good[3..]].concat();
        let err = decode::<Measurement>(&bytes).unwrap_err();
        assert!(
            matches!(err, DecodeError::Malformed { .. }),
            "{bytes:02x?} gave {err:?}"
        );
    }
}

#[test]
fn keys_come_from_one_place() {
    let jet = JetId::new("lab-3").unwrap();
    assert_eq!(
        topic_key(&jet, Topic::Measurement),
        "appj/lab-3/measurement"
    );
    assert_eq!(topic_key(&jet, Topic::Setpoint), "appj/lab-3/setpoint");
    assert_eq!(topic_key(&jet, Topic::Stats), "appj/lab-3/stats");
    assert_eq!(topic_key(&jet, Topic::Reference), "appj/lab-3/reference");
    assert_eq!(alive_key(&jet, "plant"), "appj/lab-3/alive/plant");
    assert_eq!(JetId::default().as_str(), "jet0");
    for bad in ["", "a/b", "a*", "x y", &"j".repeat(65)] {
        assert!(JetId::new(bad).is_err(), "{bad:?} accepted");
    }
}

#[test]
fn stats_round_trip_as_json_and_refuse_other_versions() {
    let stats = ControllerStats {
        version: STATS_SCHEMA_VERSION,
        jet: "jet0".into(),
        run_id: 77,
        seq: 12,
        latency_us: 800,
        solve_us: 600,
        ts_ref_c: 39.5,
        iterations: 3,
        status: crate::StepStatus::Converged,
        fallbacks: 0,
        deadline_misses: 0,
        step_p50_us: 700,
        step_p99_us: 900,
        step_max_us: 950,
    };
    let json = stats.to_json();
    assert!(json.contains("\"latency_us\":800"), "{json}");
    assert_eq!(ControllerStats::from_json(json.as_bytes()).unwrap(), stats);
    let version = format!("\"version\":{STATS_SCHEMA_VERSION}");
    assert!(json.contains(&version), "{json}");
    let other = json.replace(&version, "\"version\":9");
    assert!(ControllerStats::from_json(other.as_bytes()).is_err());
    assert!(ControllerStats::from_json(b"{not json").is_err());
    let older = json
        .replace(&version, "\"version\":2")
        .replace("\"run_id\":77,", "");
    let err = ControllerStats::from_json(older.as_bytes()).unwrap_err();
    assert!(err.contains("version 2"), "{err}");
    let unknown = json.replace("\"seq\"", "\"extra\":1,\"seq\"");
    assert!(ControllerStats::from_json(unknown.as_bytes()).is_err());
    let missing = json.replace("\"run_id\":77,", "");
    assert!(ControllerStats::from_json(missing.as_bytes()).is_err());
    let bad_jet = json.replace("\"jet0\"", "\"a/b\"");
    assert!(ControllerStats::from_json(bad_jet.as_bytes()).is_err());
}

/// Every status is written as its documented word (`msgs/README.md`), reads back, and a word
/// outside the list is refused in a statistics record.
#[test]
fn step_statuses_are_their_documented_words() {
    use crate::StepStatus;
    let words = [
        "converged",
        "max_iterations",
        "max_time",
        "fallback",
        "waiting",
        "invalid",
        "stale",
    ];
    assert_eq!(StepStatus::ALL.len(), words.len());
    for (status, word) in StepStatus::ALL.into_iter().zip(words) {
        assert_eq!(status.as_str(), word);
        assert_eq!(
            serde_json::to_string(&status).unwrap(),
            format!("\"{word}\"")
        );
        assert_eq!(word.parse::<StepStatus>(), Ok(status));
    }
    assert!("solved".parse::<StepStatus>().is_err());
    let record = format!(
        "{{\"version\":{STATS_SCHEMA_VERSION},\"jet\":\"jet0\",\"run_id\":1,\"seq\":1,\
         \"latency_us\":1,\"solve_us\":1,\"ts_ref_c\":38.0,\"iterations\":1,\
         \"status\":\"STATUS\",\"fallbacks\":0,\"deadline_misses\":0,\"step_p50_us\":1,\
         \"step_p99_us\":1,\"step_max_us\":1}}"
    );
    let with = |w: &str| ControllerStats::from_json(record.replace("STATUS", w).as_bytes());
    assert_eq!(with("max_time").unwrap().status, StepStatus::MaxTime);
    assert!(with("solved").is_err());
}

proptest! {
    #[test]
    fn measurements_round_trip(
        jet in "[A-Za-z0-9_-]{1,64}",
        run_id: u32, seq: u64, t: u64, ts: f64, tg: Option<f64>, d: f64,
    ) {
        let m = Measurement { jet, run_id, seq, t_valid_ns: t, ts_c: ts, tg_c: tg, distance_mm: d };
        let back: Measurement = decode(&encode(&m)).unwrap();
        // Compare bit patterns so that NaN payloads round-trip too.
        prop_assert_eq!(back.jet, m.jet);
        prop_assert_eq!((back.run_id, back.seq, back.t_valid_ns), (m.run_id, m.seq, m.t_valid_ns));
        prop_assert_eq!(back.ts_c.to_bits(), m.ts_c.to_bits());
        prop_assert_eq!(back.tg_c.map(f64::to_bits), m.tg_c.map(f64::to_bits));
        prop_assert_eq!(back.distance_mm.to_bits(), m.distance_mm.to_bits());
    }

    #[test]
    fn setpoints_round_trip(seq: u64, run_id: u32, answers: u64, controller: u32, p in -1e6f64..1e6, q in -1e6f64..1e6) {
        let sp = Setpoint { seq, run_id, answers_seq: answers, controller, power_w: p, flow_slm: q };
        prop_assert_eq!(decode::<Setpoint>(&encode(&sp)).unwrap(), sp);
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..80)) {
        let _ = decode::<Measurement>(&bytes);
        let _ = decode::<Setpoint>(&bytes);
        let _ = ControllerStats::from_json(&bytes);
    }

    #[test]
    fn random_bodies_behind_a_valid_header_never_panic(
        body in proptest::collection::vec(any::<u8>(), 0..80),
    ) {
        let mut bytes = vec![SCHEMA_VERSION, <Measurement>::KIND];
        bytes.extend(body);
        let _ = decode::<Measurement>(&bytes);
    }
}

#[test]
fn board_records_round_trip_as_json_with_nulls_and_refuse_what_is_wrong() {
    let record = BoardTelemetry {
        version: BOARD_SCHEMA_VERSION,
        jet: "lab-3".into(),
        run_id: 9,
        seq: 41,
        board_ms: Some(52_310.0),
        embedded_power_w: Some(2.58),
        power_setpoint_w: Some(2.6),
        flow_slm: Some(3.0),
        duty_pct: Some(100.0),
        frequency_khz: Some(20.0),
        applied_voltage: Some(5.2),
        intensity_1: 260,
        intensity_2: 234,
        embedded_voltage: Some(1.61),
        embedded_current: Some(1.61),
        // The board printed `nan`.
        embedded_temperature_c: None,
    };
    let json = record.to_json();
    assert!(
        json.contains("\"embedded_power_w\":2.58")
            && json.contains("\"embedded_temperature_c\":null"),
        "{json}"
    );
    assert_eq!(BoardTelemetry::from_json(json.as_bytes()).unwrap(), record);
    assert_eq!(
        topic_key(&JetId::new("lab-3").unwrap(), Topic::Board),
        "appj/lab-3/board"
    );
    let version = format!("\"version\":{BOARD_SCHEMA_VERSION}");
    let err =
        BoardTelemetry::from_json(json.replace(&version, "\"version\":2").as_bytes()).unwrap_err();
    assert!(err.contains("version 2"), "{err}");
    for bad in [
        json.replace("\"seq\"", "\"extra\":1,\"seq\""),
        json.replace("\"intensity_2\":234,", ""),
        json.replace("\"lab-3\"", "\"a/b\""),
        json.replace("2.58", "NaN"),
        "{not json".to_owned(),
    ] {
        assert!(BoardTelemetry::from_json(bad.as_bytes()).is_err(), "{bad}");
    }
}
