//! The wire format of the lab's Arduino (firmware v14 of Mesbah-Group/Mesbah-APPJ): the
//! setpoint commands we send, the telemetry line it streams, and the CRC-8 that closes each
//! line. The facts and their sources are listed in the module documentation of
//! [`super`]; this file only encodes them.

use crc::{Crc, CRC_8_MAXIM_DOW};
use std::fmt::Write as _;

/// The serial line rate of the firmware, baud (`SERIAL_BAUD` in the v14 sketch; the lab's
/// `stty ... raw 38400`).
pub const BAUD: u32 = 38_400;

/// How far the Z stepper travels in one loop of the firmware at most, mm (v14's `loop` moves
/// it four steps of 0.01 mm towards its setpoint per loop, one telemetry line each).
pub const Z_TRAVEL_PER_LINE_MM: f64 = 0.04;

/// CRC-8/MAXIM-DOW (Dallas 1-Wire: reflected polynomial 0x31, initial value 0, no final XOR),
/// the firmware's `crc8` table.
const CRC8: Crc<u8> = Crc::<u8>::new(&CRC_8_MAXIM_DOW);

/// The line's check value as the firmware computes it and the lab's reader checks it: CRC-8/
/// MAXIM-DOW over the line's text before its last comma *and the C string's terminating NUL*
/// (the firmware hashes `sizeof` of the char array, which includes the NUL; the Python reader
/// hashes `"{}\x00".format(data)`).
pub fn line_crc(data: &str) -> u8 {
    let mut digest = CRC8.digest();
    digest.update(data.as_bytes());
    digest.update(&[0]);
    digest.finalize()
}

/// A setpoint command for the firmware: one ASCII letter, a comma and a value, closed by a
/// newline (`c,value\n`, the firmware's `manual_input`). The firmware saturates each value to
/// its own range (see [`Command::firmware_range`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// `w`: the power setpoint, W (the embedded power loop's target, scaled by the duty cycle).
    Power(f64),
    /// `q`: the primary (helium) flow, slm.
    Flow(f64),
    /// `p`: the duty cycle of the plasma's modulation, %.
    Duty(f64),
    /// `f`: the frequency of the applied voltage, kHz.
    Frequency(f64),
    /// `d`: the tip-to-substrate distance (Z stepper), mm.
    Distance(f64),
    /// `o`: the secondary (oxygen) flow (the docs give sccm; not verified by the lab since 2020).
    SecondaryFlow(f64),
    /// `x`: the X stage position, mm (not verified by the lab since 2020).
    X(f64),
    /// `y`: the Y stage position, mm (not verified by the lab since 2020).
    Y(f64),
    /// `v`: the peak-to-peak voltage, kV (firmware v12 only; v14 parses it but ignores it).
    Voltage(f64),
}

impl Command {
    /// The command's letter.
    pub fn letter(self) -> char {
        match self {
            Command::Power(_) => 'w',
            Command::Flow(_) => 'q',
            Command::Duty(_) => 'p',
            Command::Frequency(_) => 'f',
            Command::Distance(_) => 'd',
            Command::SecondaryFlow(_) => 'o',
            Command::X(_) => 'x',
            Command::Y(_) => 'y',
            Command::Voltage(_) => 'v',
        }
    }

    /// The command's value, in its unit.
    pub fn value(self) -> f64 {
        match self {
            Command::Power(v)
            | Command::Flow(v)
            | Command::Duty(v)
            | Command::Frequency(v)
            | Command::Distance(v)
            | Command::SecondaryFlow(v)
            | Command::X(v)
            | Command::Y(v)
            | Command::Voltage(v) => v,
        }
    }

    /// The command for `letter` with `value`, if the firmware knows the letter.
    pub fn from_letter(letter: char, value: f64) -> Option<Self> {
        Some(match letter {
            'w' => Command::Power(value),
            'q' => Command::Flow(value),
            'p' => Command::Duty(value),
            'f' => Command::Frequency(value),
            'd' => Command::Distance(value),
            'o' => Command::SecondaryFlow(value),
            'x' => Command::X(value),
            'y' => Command::Y(value),
            'v' => Command::Voltage(value),
            _ => return None,
        })
    }

    /// The range v14 saturates the value to, `(min, max)` in the command's unit (its
    /// `manual_input`; `v` has no lower bound there). These are the firmware's, wider than the
    /// documented operating ranges for `w` (docs: 1.5–5 W) and `d` (docs: 0–20 mm).
    pub fn firmware_range(self) -> (f64, f64) {
        match self {
            Command::Power(_) => (0.0, 12.0),
            Command::Flow(_) | Command::SecondaryFlow(_) => (0.0, 10.0),
            Command::Duty(_) => (10.0, 100.0),
            Command::Frequency(_) => (10.0, 20.0),
            Command::Distance(_) => (0.0, 15.0),
            Command::X(_) | Command::Y(_) => (-1000.0, 1000.0),
            Command::Voltage(_) => (f64::NEG_INFINITY, 10.0),
        }
    }

    /// The line to write: `c,value\n` with the value to two decimals, as the lab's Python
    /// sends it (`"w,{:.2f}"` through `echo`, which adds the newline). A NaN or infinite value
    /// is refused: the firmware's `toFloat` would read it as 0.
    pub fn to_line(self) -> Result<String, ProtocolError> {
        let value = self.value();
        if !value.is_finite() {
            return Err(ProtocolError::NonFiniteCommand {
                letter: self.letter(),
            });
        }
        let mut line = String::with_capacity(12);
        let _ = writeln!(line, "{},{:.2}", self.letter(), value);
        Ok(line)
    }
}

/// What a telemetry line carries, in the firmware's field order (its `loop`, and the lab's
/// `getMeasArduino` indices). Values are as the firmware prints them (two decimals for its
/// floats); units are those of the commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Telemetry {
    /// 0: the firmware's clock, ms since its start (`millis()`, printed as a float).
    pub millis: f64,
    /// 1: the applied voltage command of the embedded power loop, 0–10 (the docs' kV; the
    /// reader's "p2p Voltage").
    pub applied_voltage: f64,
    /// 2: the frequency setpoint, kHz.
    pub frequency_khz: f64,
    /// 3: the primary (helium) flow setpoint, slm.
    pub flow_slm: f64,
    /// 4: the Z position the stepper has reached, mm.
    pub distance_mm: f64,
    /// 5: the duty-cycle setpoint, %.
    pub duty_pct: f64,
    /// 5 (glued): intensity 1, the first photodiode's ADC count (0–1023). v14 prints no comma
    /// between the duty cycle and it, so its digits follow the duty's two decimals in field 5.
    pub intensity_1: u32,
    /// 6: intensity 2, the second photodiode's ADC count (0–1023): the lab reader's `Is`.
    pub intensity_2: u32,
    /// 7: the embedded RMS voltage measurement, V at the ADC (the reader's `V_emb`).
    pub embedded_voltage: f64,
    /// 8: the embedded (MLX90614 thermopile) temperature, °C; NaN when the sensor fails.
    pub embedded_temperature_c: f64,
    /// 9: the embedded RMS current measurement (the reader's `I_emb`).
    pub embedded_current: f64,
    /// 10: the X position, mm.
    pub x_mm: f64,
    /// 11: the Y position, mm.
    pub y_mm: f64,
    /// 12: the secondary (oxygen) flow setpoint.
    pub secondary_flow: f64,
    /// 13: the power setpoint, W, as saturated by the firmware.
    pub power_setpoint_w: f64,
    /// 14: the embedded power estimate (voltage × current), W.
    pub embedded_power_w: f64,
}

/// Fields of a v14 telemetry line: 15 values (the duty cycle and intensity 1 glued in one)
/// and the CRC.
pub const TELEMETRY_FIELDS: usize = 16;

/// Why a line was not taken as telemetry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    /// The line is empty (a bare newline, or the rest of a line cut by a reset).
    #[error("empty line")]
    Empty,
    /// A byte that is not printable ASCII (or a carriage return before a line's end).
    #[error("garbled line: byte {byte:#04x} at {at}")]
    Garbled {
        /// The offending byte.
        byte: u8,
        /// Its index in the line.
        at: usize,
    },
    /// Not the firmware's number of comma-separated fields (a short line, two lines run
    /// together, a lost or corrupted comma, a text line of the firmware's).
    #[error("{found} fields, not {expected}")]
    FieldCount {
        /// Fields found.
        found: usize,
        /// Fields a telemetry line has.
        expected: usize,
    },
    /// A field that is not a number in the firmware's format.
    #[error("field {index} ({name}) is not a number as the firmware prints it: {text:?}")]
    NotNumeric {
        /// The field's index.
        index: usize,
        /// What it carries.
        name: &'static str,
        /// Its text.
        text: String,
    },
    /// The last field is not a decimal CRC-8 (0–255).
    #[error("the CRC field is not a byte in decimal: {text:?}")]
    BadCrcField {
        /// Its text.
        text: String,
    },
    /// The CRC does not match the line: the line was corrupted on the way.
    #[error("CRC mismatch: the line says {stated}, its text gives {computed}")]
    Crc {
        /// The CRC the line carries.
        stated: u8,
        /// The CRC of its text.
        computed: u8,
    },
    /// A command with a NaN or infinite value (never sent).
    #[error("command {letter} with a non-finite value")]
    NonFiniteCommand {
        /// The command's letter.
        letter: char,
    },
}

/// The names of the fields, for errors.
const FIELD_NAMES: [&str; TELEMETRY_FIELDS - 1] = [
    "millis",
    "applied voltage",
    "frequency",
    "flow",
    "distance",
    "duty cycle and intensity 1",
    "intensity 2",
    "embedded voltage",
    "embedded temperature",
    "embedded current",
    "x",
    "y",
    "secondary flow",
    "power setpoint",
    "embedded power",
];

/// A float as the firmware prints it (Arduino `String += float`: `dtostrf` with two decimals):
/// an optional minus, digits, a point and exactly two digits; or `nan`, `inf`, `-inf`.
fn firmware_float(text: &str) -> Option<f64> {
    match text {
        "nan" => return Some(f64::NAN),
        "inf" => return Some(f64::INFINITY),
        "-inf" => return Some(f64::NEG_INFINITY),
        _ => {}
    }
    let digits = text.strip_prefix('-').unwrap_or(text);
    let (int, frac) = digits.split_once('.')?;
    let all_digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    (all_digits(int) && frac.len() == 2 && all_digits(frac)).then(|| text.parse().ok())?
}

/// An unsigned integer as the firmware prints one (no sign, no leading zero but for 0).
fn firmware_uint(text: &str) -> Option<u32> {
    let canonical = !text.is_empty()
        && text.bytes().all(|b| b.is_ascii_digit())
        && (text == "0" || !text.starts_with('0'));
    canonical.then(|| text.parse().ok())?
}

/// Parses one telemetry line (with or without its `\r\n`): checks it is printable ASCII, has
/// the firmware's 16 fields, its CRC field is a decimal byte that matches
/// [`line_crc`] of the text before the last comma, and every field is a number in the
/// firmware's format. The CRC is checked before the fields are read, so a corrupted line is
/// reported as such.
pub fn parse_line(line: &str) -> Result<Telemetry, ProtocolError> {
    let line = line.strip_suffix('\n').unwrap_or(line);
    let line = line.strip_suffix('\r').unwrap_or(line);
    if line.is_empty() {
        return Err(ProtocolError::Empty);
    }
    if let Some((at, &byte)) = line
        .as_bytes()
        .iter()
        .enumerate()
        .find(|(_, b)| !(b.is_ascii_graphic() || **b == b' '))
    {
        return Err(ProtocolError::Garbled { byte, at });
    }
    let found = line.split(',').count();
    if found != TELEMETRY_FIELDS {
        return Err(ProtocolError::FieldCount {
            found,
            expected: TELEMETRY_FIELDS,
        });
    }
    let (data, crc_text) = line.rsplit_once(',').expect("16 fields have commas");
    let stated = firmware_uint(crc_text)
        .and_then(|c| u8::try_from(c).ok())
        .ok_or_else(|| ProtocolError::BadCrcField {
            text: crc_text.to_owned(),
        })?;
    let computed = line_crc(data);
    if stated != computed {
        return Err(ProtocolError::Crc { stated, computed });
    }
    let fields: Vec<&str> = data.split(',').collect();
    let not_numeric = |index: usize| ProtocolError::NotNumeric {
        index,
        name: FIELD_NAMES[index],
        text: fields[index].to_owned(),
    };
    let float = |index: usize| firmware_float(fields[index]).ok_or_else(|| not_numeric(index));
    // Field 5: the duty cycle's two decimals, then intensity 1's digits.
    let glued = fields[5];
    let split = glued
        .find('.')
        .map(|p| p + 3)
        .filter(|&end| end < glued.len());
    let (duty_pct, intensity_1) = split
        .and_then(|end| {
            Some((
                firmware_float(&glued[..end])?,
                firmware_uint(&glued[end..])?,
            ))
        })
        .ok_or_else(|| not_numeric(5))?;
    let uint = |index: usize| firmware_uint(fields[index]).ok_or_else(|| not_numeric(index));
    Ok(Telemetry {
        millis: float(0)?,
        applied_voltage: float(1)?,
        frequency_khz: float(2)?,
        flow_slm: float(3)?,
        distance_mm: float(4)?,
        duty_pct,
        intensity_1,
        intensity_2: uint(6)?,
        embedded_voltage: float(7)?,
        embedded_temperature_c: float(8)?,
        embedded_current: float(9)?,
        x_mm: float(10)?,
        y_mm: float(11)?,
        secondary_flow: float(12)?,
        power_setpoint_w: float(13)?,
        embedded_power_w: float(14)?,
    })
}

/// A float as the firmware prints it (see [`firmware_float`]).
fn push_float(out: &mut String, x: f64) {
    if x.is_nan() {
        out.push_str("nan");
    } else if x.is_infinite() {
        out.push_str(if x > 0.0 { "inf" } else { "-inf" });
    } else {
        let _ = write!(out, "{x:.2}");
        // dtostrf prints -0.00 for a small negative number, as Rust does: both parse the same.
    }
}

/// The line the firmware prints for `t`, CRC and `\r\n` included (Arduino `println`): the
/// fake device's output, and the lines the tests build.
pub fn format_line(t: &Telemetry) -> String {
    let mut data = String::with_capacity(120);
    let floats_before = [
        t.millis,
        t.applied_voltage,
        t.frequency_khz,
        t.flow_slm,
        t.distance_mm,
    ];
    for x in floats_before {
        push_float(&mut data, x);
        data.push(',');
    }
    push_float(&mut data, t.duty_pct);
    let _ = write!(data, "{},{},", t.intensity_1, t.intensity_2);
    let floats_after = [
        t.embedded_voltage,
        t.embedded_temperature_c,
        t.embedded_current,
        t.x_mm,
        t.y_mm,
        t.secondary_flow,
        t.power_setpoint_w,
        t.embedded_power_w,
    ];
    for (i, x) in floats_after.into_iter().enumerate() {
        if i > 0 {
            data.push(',');
        }
        push_float(&mut data, x);
    }
    let crc = line_crc(&data);
    let _ = write!(data, ",{crc}\r\n");
    data
}

#[cfg(test)]
mod tests;
