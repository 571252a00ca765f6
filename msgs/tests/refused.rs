//! The corpus of refused layouts (`refused.txt`): each payload must be refused by its decoder,
//! with the error the line names.

use appj_msgs::{decode, DecodeError, Measurement, ReferenceChange, Setpoint};

fn error_name(e: &DecodeError) -> &'static str {
    match e {
        DecodeError::TooShort { .. } => "too_short",
        DecodeError::WrongVersion { .. } => "wrong_version",
        DecodeError::WrongKind { .. } => "wrong_kind",
        DecodeError::Malformed { .. } => "malformed",
        DecodeError::TrailingBytes { .. } => "trailing_bytes",
        DecodeError::Invalid { .. } => "invalid",
    }
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex"))
        .collect()
}

#[test]
fn every_payload_of_the_corpus_is_refused_with_its_error() {
    let corpus = include_str!("refused.txt");
    let mut checked = 0;
    for (n, line) in corpus.lines().enumerate() {
        let line = line.split('#').next().unwrap().trim();
        if line.is_empty() {
            continue;
        }
        let [message, expected, bytes] = line.split_whitespace().collect::<Vec<_>>()[..] else {
            panic!("line {}: expected `message error hex`", n + 1);
        };
        let bytes = hex(bytes);
        let result = match message {
            "measurement" => decode::<Measurement>(&bytes).map(|_| ()),
            "setpoint" => decode::<Setpoint>(&bytes).map(|_| ()),
            "reference" => decode::<ReferenceChange>(&bytes).map(|_| ()),
            other => panic!("line {}: unknown message {other}", n + 1),
        };
        match result {
            Ok(()) => panic!("line {}: {message} accepted: {line}", n + 1),
            Err(e) => assert_eq!(error_name(&e), expected, "line {}: {e}", n + 1),
        }
        checked += 1;
    }
    assert!(checked >= 15, "the corpus lost its lines");
}
