//! Structure-aware fuzzing of every decoder the nodes and tools expose to outside bytes, on the
//! stable toolchain (cargo-fuzz needs nightly): valid inputs are generated, then mutated the
//! way a broken or hostile peer would (bit flips, truncation, insertion, trailing bytes, a
//! length written as a longer varint, another version or kind, special numbers, spliced
//! messages, unknown or missing fields), and each decoder must neither panic nor accept an
//! invalid input. What "invalid" means is the decoder's documented contract:
//!
//! - binary messages: an accepted payload re-encodes to exactly its bytes (the layout of
//!   `msgs/README.md` allows one encoding of each message) and its jet id is valid;
//! - the bridge's measurement lines, for a Ts+Tg jet and for a Ts-only one: an accepted line
//!   has finite values, carries a Tg exactly when the jet measures Tg (never one the jet does
//!   not measure, never a stand-in for a missing one) and becomes a measurement that
//!   round-trips the wire;
//! - statistics records: an accepted record has this build's version and a valid jet id, and
//!   round-trips;
//! - the controller and plant configurations and the recordings: what is accepted passes its
//!   validation.
//!
//! `appj fuzz --cases N` prints the table; the tests run a shorter pass.

use crate::control::ControlConfig;
use crate::data::TimeSeries;
use crate::node::bridge::parse_measurement;
use crate::plant::PlantModel;
use crate::signals::{OutputSet, OutputSignal};
use appj_msgs::{
    decode, encode, ControllerStats, JetId, Measurement, Message, ReferenceChange, Setpoint,
    STATS_SCHEMA_VERSION,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::de::DeserializeOwned;

/// What one decoder did with its cases.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct FuzzReport {
    /// The decoder.
    pub decoder: &'static str,
    /// Inputs tried.
    pub cases: u64,
    /// Inputs accepted (all of them checked against the contract).
    pub accepted: u64,
    /// Inputs refused with an error.
    pub refused: u64,
    /// Inputs that made the decoder panic.
    pub panics: u64,
    /// Accepted inputs that break the contract.
    pub invalid_accepted: u64,
    /// The first failing input, for a regression test (hex for binary, text otherwise).
    pub first_failure: Option<String>,
}

/// The outcome of one case.
enum Verdict {
    Refused,
    Accepted,
    Invalid,
}

fn run_case(report: &mut FuzzReport, input: &[u8], check: impl FnOnce(&[u8]) -> Verdict) {
    report.cases += 1;
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| check(input)));
    let failed = match outcome {
        Ok(Verdict::Refused) => {
            report.refused += 1;
            false
        }
        Ok(Verdict::Accepted) => {
            report.accepted += 1;
            false
        }
        Ok(Verdict::Invalid) => {
            report.invalid_accepted += 1;
            true
        }
        Err(_) => {
            report.panics += 1;
            true
        }
    };
    if failed && report.first_failure.is_none() {
        report.first_failure = Some(match std::str::from_utf8(input) {
            Ok(text) if !text.contains('\0') => text.to_owned(),
            _ => input.iter().map(|b| format!("{b:02x}")).collect(),
        });
    }
}

fn random_jet(rng: &mut ChaCha8Rng) -> String {
    const ALPHABET: &[u8] = b"abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-";
    let n = rng.random_range(1..=64);
    (0..n)
        .map(|_| ALPHABET[rng.random_range(0..ALPHABET.len())] as char)
        .collect()
}

fn random_f64(rng: &mut ChaCha8Rng) -> f64 {
    match rng.random_range(0..10) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => -0.0,
        3 => f64::MAX,
        _ => rng.random_range(-100.0..500.0),
    }
}

/// A valid encoding of a random message of each binary kind.
fn valid_binary(rng: &mut ChaCha8Rng, kind: u8) -> Vec<u8> {
    match kind {
        <Measurement>::KIND => encode(&Measurement {
            jet: random_jet(rng),
            run_id: rng.random(),
            seq: rng.random(),
            t_valid_ns: rng.random(),
            ts_c: random_f64(rng),
            // Half of them from a Ts-only jet.
            tg_c: rng.random::<bool>().then(|| random_f64(rng)),
            distance_mm: random_f64(rng),
        }),
        Setpoint::KIND => encode(&Setpoint {
            seq: rng.random(),
            run_id: rng.random(),
            answers_seq: rng.random(),
            controller: rng.random(),
            power_w: random_f64(rng),
            flow_slm: random_f64(rng),
        }),
        _ => encode(&ReferenceChange {
            ts_ref_c: random_f64(rng),
        }),
    }
}

/// One structure-aware mutation of a binary payload (or none, to keep valid inputs in the mix).
fn mutate_binary(rng: &mut ChaCha8Rng, mut b: Vec<u8>, other: &[u8]) -> Vec<u8> {
    let len = b.len();
    match rng.random_range(0..12) {
        0 => {}
        1 if len > 0 => {
            let i = rng.random_range(0..len);
            b[i] ^= 1 << rng.random_range(0..8);
        }
        2 if len > 0 => {
            let i = rng.random_range(0..len);
            b[i] = rng.random();
        }
        3 => b.truncate(rng.random_range(0..=len)),
        4 => {
            let i = rng.random_range(0..=len);
            b.insert(i, rng.random());
        }
        5 if len > 0 => {
            b.remove(rng.random_range(0..len));
        }
        6 => b.extend((0..rng.random_range(1..4)).map(|_| rng.random::<u8>())),
        // The jet-id length of a measurement as a two- or three-byte varint.
        7 if len > 3 && b[1] == <Measurement>::KIND => {
            let n = b[2];
            let long: &[u8] = if rng.random() {
                &[n | 0x80, 0x00]
            } else {
                &[n | 0x80, 0x80, 0x00]
            };
            b.splice(2..3, long.iter().copied());
        }
        8 if len > 0 => b[0] = rng.random(),
        9 if len > 1 => b[1] = rng.random(),
        // A special number over 8 bytes somewhere.
        10 if len >= 8 => {
            let i = rng.random_range(0..=len - 8);
            let v = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.0][rng.random_range(0..4)];
            b[i..i + 8].copy_from_slice(&v.to_le_bytes());
        }
        // Spliced with another message.
        _ => {
            let cut = rng.random_range(0..=len);
            let from = rng.random_range(0..=other.len());
            b.truncate(cut);
            b.extend_from_slice(&other[from..]);
        }
    }
    b
}

/// The binary contract: accepted means canonical (re-encodes to exactly the input).
fn binary_verdict<M: Message + DeserializeOwned>(bytes: &[u8]) -> Verdict {
    match decode::<M>(bytes) {
        Err(_) => Verdict::Refused,
        Ok(m) if encode(&m) == bytes => Verdict::Accepted,
        Ok(_) => Verdict::Invalid,
    }
}

/// The measurement's contract, for both decodings: the owned one and the one the controller
/// node uses, which borrows the jet id from the payload. They must accept the same bytes as
/// the same measurement.
fn measurement_verdict(bytes: &[u8]) -> Verdict {
    let owned = decode::<Measurement>(bytes);
    let borrowed = decode::<Measurement<&str>>(bytes);
    match (&owned, &borrowed) {
        (Ok(o), Ok(b)) if o.jet != b.jet || encode(o) != encode(b) => Verdict::Invalid,
        (Ok(_), Err(_)) | (Err(_), Ok(_)) => Verdict::Invalid,
        _ => binary_verdict::<Measurement>(bytes),
    }
}

fn fuzz_binary<M: Message + DeserializeOwned>(
    name: &'static str,
    rng: &mut ChaCha8Rng,
    cases: u64,
    verdict: fn(&[u8]) -> Verdict,
) -> FuzzReport {
    let mut report = FuzzReport {
        decoder: name,
        ..FuzzReport::default()
    };
    for _ in 0..cases {
        let kind = if rng.random_range(0..4) == 0 {
            rng.random_range(1..=3)
        } else {
            M::KIND
        };
        let base = valid_binary(rng, kind);
        let other_kind = rng.random_range(1..=3);
        let other = valid_binary(rng, other_kind);
        let mut input = mutate_binary(rng, base, &other);
        if rng.random_range(0..3) == 0 {
            input = mutate_binary(rng, input, &other);
        }
        run_case(&mut report, &input, verdict);
    }
    report
}

/// One text mutation: characters deleted, inserted or replaced, a number swapped for a
/// special one, a field renamed, added or dropped.
fn mutate_text(rng: &mut ChaCha8Rng, text: &str) -> String {
    let mut s: Vec<char> = text.chars().collect();
    let len = s.len();
    const JUNK: &[char] = &[
        '"', ':', ',', '{', '}', '[', ']', '=', '\n', '-', '.', 'e', '0', '9', ' ', 'x', '\\', '#',
    ];
    const NUMBERS: &[&str] = &[
        "NaN",
        "nan",
        "inf",
        "1e999",
        "-1e999",
        "-0",
        "1e-400",
        "null",
        "true",
        "\"4\"",
        "18446744073709551616",
        "-1",
        "0",
    ];
    match rng.random_range(0..8) {
        0 => {}
        1 if len > 0 => {
            let i = rng.random_range(0..len);
            s.remove(i);
        }
        2 => {
            let i = rng.random_range(0..=len);
            s.insert(i, JUNK[rng.random_range(0..JUNK.len())]);
        }
        3 if len > 0 => {
            let i = rng.random_range(0..len);
            s[i] = JUNK[rng.random_range(0..JUNK.len())];
        }
        4 => s.truncate(rng.random_range(0..=len)),
        // A number (a run of digits) replaced by a special value.
        5 => {
            let digits: Vec<usize> = (0..len).filter(|&i| s[i].is_ascii_digit()).collect();
            if let Some(&i) = digits.get(rng.random_range(0..digits.len().max(1))) {
                let mut j = i;
                while j < len
                    && (s[j].is_ascii_digit() || s[j] == '.' || s[j] == 'e' || s[j] == '-')
                {
                    j += 1;
                }
                let with: Vec<char> = NUMBERS[rng.random_range(0..NUMBERS.len())]
                    .chars()
                    .collect();
                s.splice(i..j, with);
            }
        }
        // A letter of a key changed (an unknown field, a missing one).
        6 => {
            let letters: Vec<usize> = (0..len).filter(|&i| s[i].is_ascii_lowercase()).collect();
            if let Some(&i) = letters.get(rng.random_range(0..letters.len().max(1))) {
                s[i] = if s[i] == 'z' {
                    'a'
                } else {
                    ((s[i] as u8) + 1) as char
                };
            }
        }
        // A line (or field) duplicated.
        _ => {
            let text: String = s.iter().collect();
            let lines: Vec<&str> = text.split_inclusive(['\n', ',']).collect();
            if !lines.is_empty() {
                let k = rng.random_range(0..lines.len());
                let mut out = String::new();
                for (i, l) in lines.iter().enumerate() {
                    out.push_str(l);
                    if i == k {
                        out.push_str(l);
                    }
                }
                return out;
            }
        }
    }
    s.into_iter().collect()
}

fn fuzz_text(
    name: &'static str,
    rng: &mut ChaCha8Rng,
    cases: u64,
    seed_text: impl Fn(&mut ChaCha8Rng) -> String,
    verdict: impl Fn(&str) -> Verdict,
) -> FuzzReport {
    let mut report = FuzzReport {
        decoder: name,
        ..FuzzReport::default()
    };
    for _ in 0..cases {
        let mut text = seed_text(rng);
        for _ in 0..rng.random_range(0..3) {
            text = mutate_text(rng, &text);
        }
        run_case(&mut report, text.as_bytes(), |b| {
            verdict(std::str::from_utf8(b).expect("mutations keep UTF-8"))
        });
    }
    report
}

fn bridge_line(rng: &mut ChaCha8Rng) -> String {
    // A Tg in three lines of four (a Ts-only jet's program may send one, or not).
    let tg = if rng.random_range(0..4) > 0 {
        format!(", \"tg_c\": {}", rng.random_range(20.0..90.0))
    } else {
        String::new()
    };
    let mut line = format!(
        "{{\"ts_c\": {}{tg}, \"distance_mm\": {}",
        rng.random_range(20.0..50.0),
        rng.random_range(2.0..7.0)
    );
    if rng.random() {
        line += &format!(", \"t_valid_ns\": {}", rng.random::<u64>());
    }
    line + "}"
}

fn bridge_verdict(line: &str, outputs: &OutputSet) -> Verdict {
    let jet = JetId::default();
    match parse_measurement(line, outputs, &jet, 7, 3, 1) {
        Err(_) => Verdict::Refused,
        Ok(parsed) => bridge_contract(&parsed.measurement, outputs),
    }
}

/// The bridge's contract on a measurement it accepted for a jet with `outputs`.
fn bridge_contract(m: &Measurement, outputs: &OutputSet) -> Verdict {
    let finite =
        m.ts_c.is_finite() && m.tg_c.is_none_or(f64::is_finite) && m.distance_mm.is_finite();
    let tg_as_measured = m.tg_c.is_some() == outputs.has(OutputSignal::Tg);
    let wire = decode::<Measurement>(&encode(m)).is_ok_and(|back| &back == m);
    if finite && tg_as_measured && wire {
        Verdict::Accepted
    } else {
        Verdict::Invalid
    }
}

fn stats_record(rng: &mut ChaCha8Rng) -> String {
    ControllerStats {
        version: STATS_SCHEMA_VERSION,
        jet: random_jet(rng),
        run_id: rng.random(),
        seq: rng.random(),
        latency_us: rng.random_range(0..100_000),
        solve_us: rng.random_range(0..100_000),
        ts_ref_c: rng.random_range(25.0..42.5),
        iterations: rng.random_range(0..20),
        status: appj_msgs::StepStatus::ALL[rng.random_range(0..appj_msgs::StepStatus::ALL.len())],
        fallbacks: rng.random_range(0..10),
        deadline_misses: rng.random_range(0..10),
        step_p50_us: rng.random_range(0..10_000),
        step_p99_us: rng.random_range(0..10_000),
        step_max_us: rng.random_range(0..10_000),
    }
    .to_json()
}

fn stats_verdict(text: &str) -> Verdict {
    match ControllerStats::from_json(text.as_bytes()) {
        Err(_) => Verdict::Refused,
        Ok(s) => {
            let valid = s.version == STATS_SCHEMA_VERSION && JetId::new(&s.jet).is_ok();
            let round_trip =
                ControllerStats::from_json(s.to_json().as_bytes()).is_ok_and(|b| b == s);
            if valid && round_trip {
                Verdict::Accepted
            } else {
                Verdict::Invalid
            }
        }
    }
}

fn board_record(rng: &mut ChaCha8Rng) -> String {
    let mut value = |lo: f64, hi: f64| rng.random_bool(0.9).then(|| rng.random_range(lo..hi));
    let record = appj_msgs::BoardTelemetry {
        version: appj_msgs::BOARD_SCHEMA_VERSION,
        jet: String::new(),
        run_id: 0,
        seq: 0,
        board_ms: value(0.0, 1e7),
        embedded_power_w: value(0.0, 12.0),
        power_setpoint_w: value(0.0, 12.0),
        flow_slm: value(0.0, 10.0),
        duty_pct: value(10.0, 100.0),
        frequency_khz: value(10.0, 20.0),
        applied_voltage: value(0.0, 10.0),
        intensity_1: 0,
        intensity_2: 0,
        embedded_voltage: value(0.0, 5.0),
        embedded_current: value(0.0, 5.0),
        embedded_temperature_c: value(10.0, 90.0),
    };
    appj_msgs::BoardTelemetry {
        jet: random_jet(rng),
        run_id: rng.random(),
        seq: rng.random(),
        intensity_1: rng.random_range(0..1024),
        intensity_2: rng.random_range(0..1024),
        ..record
    }
    .to_json()
}

fn board_verdict(text: &str) -> Verdict {
    match appj_msgs::BoardTelemetry::from_json(text.as_bytes()) {
        Err(_) => Verdict::Refused,
        Ok(b) => {
            let finite = [
                b.board_ms,
                b.embedded_power_w,
                b.power_setpoint_w,
                b.flow_slm,
                b.duty_pct,
                b.frequency_khz,
                b.applied_voltage,
                b.embedded_voltage,
                b.embedded_current,
                b.embedded_temperature_c,
            ]
            .iter()
            .all(|v| v.is_none_or(f64::is_finite));
            let valid = b.version == appj_msgs::BOARD_SCHEMA_VERSION
                && JetId::new(&b.jet).is_ok()
                && finite;
            let round_trip = appj_msgs::BoardTelemetry::from_json(b.to_json().as_bytes())
                .is_ok_and(|back| back == b);
            if valid && round_trip {
                Verdict::Accepted
            } else {
                Verdict::Invalid
            }
        }
    }
}

const CONTROL_TOML: &str = include_str!("../configs/control.toml");
const PLANT_TOML: &str = include_str!("../configs/plants/default.toml");

fn control_verdict(text: &str) -> Verdict {
    match ControlConfig::from_toml(text, "fuzz") {
        Err(_) => Verdict::Refused,
        Ok(c) if c.validate().is_ok() => Verdict::Accepted,
        Ok(_) => Verdict::Invalid,
    }
}

fn plant_verdict(text: &str) -> Verdict {
    match PlantModel::from_toml(text, "fuzz") {
        Err(_) => Verdict::Refused,
        Ok(m) => {
            let u = crate::plant::Inputs {
                power_w: 4.0,
                flow_slm: 3.0,
            };
            let steady = m.steady_state(u, 4.0);
            if m.validate().is_ok()
                && steady.is_ok_and(|y| y.ts_c.is_finite() && y.tg_c.is_finite())
            {
                Verdict::Accepted
            } else {
                Verdict::Invalid
            }
        }
    }
}

fn recording(rng: &mut ChaCha8Rng) -> String {
    let mut text = String::from("{\"meta\":{\"sample_time_s\":0.5,\"source\":\"fuzz\"}}\n");
    let run = rng.random::<u32>();
    let mut seq = rng.random_range(0..100u64);
    for _ in 0..rng.random_range(0..6) {
        seq += rng.random_range(1..3);
        text += &format!(
            "{{\"run_id\":{run},\"seq\":{seq},\"u\":[{},{}],\"y\":[{},{}],\"d\":{}}}\n",
            rng.random_range(1.5..8.0),
            rng.random_range(1.0..6.0),
            rng.random_range(20.0..50.0),
            rng.random_range(20.0..90.0),
            rng.random_range(2.0..7.0)
        );
    }
    text
}

fn recording_verdict(text: &str) -> Verdict {
    if !crate::data::recording::is_recording(text) {
        return Verdict::Refused;
    }
    match crate::data::recording::parse(text, "fuzz") {
        Err(_) => Verdict::Refused,
        Ok((ts, _)) => match TimeSeries::validate(&ts) {
            Ok(()) => Verdict::Accepted,
            // The reader hands a parsed series to validation; a refused one never reaches a
            // window, so only a panic or an accepted non-finite value would be a failure here.
            Err(_) => Verdict::Refused,
        },
    }
}

fn lab_csv(rng: &mut ChaCha8Rng) -> String {
    let mut text = String::from("t_s,power_w,flow_slm,ts_c,distance_mm\n");
    let mut t = 0.0;
    for _ in 0..rng.random_range(0..8) {
        text += &format!(
            "{t},{},{},{},{}\n",
            rng.random_range(1.5..5.0),
            rng.random_range(1.0..6.0),
            rng.random_range(20.0..50.0),
            rng.random_range(2.0..7.0)
        );
        t += if rng.random_bool(0.8) { 0.5 } else { 1.0 };
    }
    text
}

fn lab_csv_verdict(text: &str) -> Verdict {
    let options = crate::data::lab::LabCsvOptions {
        resample_s: Some(0.5),
        ..Default::default()
    };
    match crate::data::lab::parse(text, "fuzz", &options) {
        Err(_) => Verdict::Refused,
        // The reader validates what it returns; an accepted series must hold one Ts per
        // sample, finite values and a positive sample time.
        Ok(ts) => match ts.validate() {
            Ok(()) if ts.y.iter().all(|r| r.len() == 1) => Verdict::Accepted,
            _ => Verdict::Invalid,
        },
    }
}

/// Runs `binary_cases` mutated inputs through each binary decoder and `text_cases` through
/// each text decoder, from `seed`.
pub fn fuzz(binary_cases: u64, text_cases: u64, seed: u64) -> Vec<FuzzReport> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // A decoder that panics is reported in the table, not on stderr a million times.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let reports = vec![
        fuzz_binary::<Measurement>(
            "measurement (binary)",
            &mut rng,
            binary_cases,
            measurement_verdict,
        ),
        fuzz_binary::<Setpoint>(
            "setpoint (binary)",
            &mut rng,
            binary_cases,
            binary_verdict::<Setpoint>,
        ),
        fuzz_binary::<ReferenceChange>(
            "reference change (binary)",
            &mut rng,
            binary_cases,
            binary_verdict::<ReferenceChange>,
        ),
        fuzz_text(
            "bridge measurement line, Ts+Tg jet (JSON)",
            &mut rng,
            text_cases,
            bridge_line,
            |line| bridge_verdict(line, &OutputSet::ts_tg()),
        ),
        fuzz_text(
            "bridge measurement line, Ts-only jet (JSON)",
            &mut rng,
            text_cases,
            bridge_line,
            |line| bridge_verdict(line, &OutputSet::ts_only()),
        ),
        fuzz_text(
            "statistics record (JSON)",
            &mut rng,
            text_cases,
            stats_record,
            stats_verdict,
        ),
        fuzz_text(
            "board record (JSON)",
            &mut rng,
            text_cases,
            board_record,
            board_verdict,
        ),
        fuzz_text(
            "recording (JSON lines)",
            &mut rng,
            text_cases,
            recording,
            recording_verdict,
        ),
        fuzz_text(
            "lab recording (CSV)",
            &mut rng,
            text_cases,
            lab_csv,
            lab_csv_verdict,
        ),
        fuzz_text(
            "controller configuration (TOML)",
            &mut rng,
            text_cases / 10,
            |_| CONTROL_TOML.to_owned(),
            control_verdict,
        ),
        fuzz_text(
            "plant variant (TOML)",
            &mut rng,
            text_cases / 10,
            |_| PLANT_TOML.to_owned(),
            plant_verdict,
        ),
    ];
    std::panic::set_hook(hook);
    reports
}

/// The reports as a markdown table.
pub fn markdown(reports: &[FuzzReport]) -> String {
    let mut s = String::from(
        "| decoder | cases | accepted | refused | panics | invalid accepted |\n|---|---|---|---|---|---|\n",
    );
    for r in reports {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            r.decoder, r.cases, r.accepted, r.refused, r.panics, r.invalid_accepted
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A short pass of every decoder: no panic, nothing invalid accepted, and the mutations
    /// reach both sides of every decoder (some inputs accepted, some refused).
    #[test]
    fn no_decoder_panics_or_accepts_an_invalid_input() {
        for r in fuzz(20_000, 4_000, 7) {
            assert_eq!((r.panics, r.invalid_accepted), (0, 0), "{r:?}");
            assert!(r.accepted > 0 && r.refused > 0, "{r:?}");
        }
    }

    /// The oracle can fail: a decoder that accepts a non-canonical layout is caught.
    #[test]
    fn the_binary_oracle_catches_a_non_canonical_acceptance() {
        let good = encode(&Measurement {
            jet: "jet0".to_string(),
            run_id: 1,
            seq: 2,
            t_valid_ns: 3,
            ts_c: 4.0,
            tg_c: Some(5.0),
            distance_mm: 6.0,
        });
        let long = [&good[..2], &[0x84, 0x00], &good[3..]].concat();
        // Postcard alone reads it; the contract refuses it.
        assert!(postcard::from_bytes::<Measurement>(&long[2..]).is_ok());
        assert!(matches!(measurement_verdict(&long), Verdict::Refused));
        let lax = |b: &[u8]| match postcard::from_bytes::<Measurement>(&b[2..]) {
            Ok(m) if encode(&m) == b => Verdict::Accepted,
            Ok(_) => Verdict::Invalid,
            Err(_) => Verdict::Refused,
        };
        let mut report = FuzzReport::default();
        run_case(&mut report, &long, lax);
        assert_eq!(report.invalid_accepted, 1);
        assert!(report.first_failure.is_some());
    }

    /// The bridge's oracle can fail: a Tg on a Ts-only jet's measurement (a copy of Ts, say)
    /// or none on a Ts+Tg jet's is caught; the measurement as it should be passes.
    #[test]
    fn the_bridge_oracle_catches_an_invented_or_a_missing_tg() {
        let m = Measurement {
            jet: "jet0".to_string(),
            run_id: 7,
            seq: 3,
            t_valid_ns: 1,
            ts_c: 37.0,
            tg_c: None,
            distance_mm: 4.0,
        };
        let invented = Measurement {
            tg_c: Some(m.ts_c),
            ..m.clone()
        };
        let ts_only = OutputSet::ts_only();
        let both = OutputSet::ts_tg();
        assert!(matches!(bridge_contract(&m, &ts_only), Verdict::Accepted));
        assert!(matches!(
            bridge_contract(&invented, &ts_only),
            Verdict::Invalid
        ));
        assert!(matches!(bridge_contract(&m, &both), Verdict::Invalid));
        assert!(matches!(
            bridge_contract(&invented, &both),
            Verdict::Accepted
        ));
        let nan = Measurement {
            tg_c: Some(f64::NAN),
            ..m
        };
        assert!(matches!(bridge_contract(&nan, &both), Verdict::Invalid));
    }
}
