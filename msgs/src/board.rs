//! What a lab board reports beside a measurement (the Mesbah-APPJ Arduino's telemetry),
//! published as JSON on `appj/{jet}/board` by `plant-node serial`: the embedded power estimate,
//! the optical intensities and the board's own view of its inputs. No controller reads it; it
//! is for the people and tools that watch the jet, and for the monitor's recording.

use serde::{Deserialize, Serialize};

/// Version of the board record, carried in every record as `version`.
pub const BOARD_SCHEMA_VERSION: u32 = 1;

/// One telemetry line of the board, as it stood when the measurement `seq` was published.
///
/// A value the board printed as `nan` or `inf` is `null`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardTelemetry {
    /// [`BOARD_SCHEMA_VERSION`].
    pub version: u32,
    /// The jet id.
    pub jet: String,
    /// The run of the bridge that published the measurement.
    pub run_id: crate::RunId,
    /// The measurement this record accompanies.
    pub seq: u64,
    /// The board's clock, ms since its start (a restart takes it back to 0).
    pub board_ms: Option<f64>,
    /// The embedded power estimate (RMS voltage × RMS current), W.
    pub embedded_power_w: Option<f64>,
    /// The power setpoint the board holds (after its own saturation), W.
    pub power_setpoint_w: Option<f64>,
    /// The helium flow setpoint the board holds, slm.
    pub flow_slm: Option<f64>,
    /// The duty cycle the board holds, %.
    pub duty_pct: Option<f64>,
    /// The frequency the board holds, kHz.
    pub frequency_khz: Option<f64>,
    /// The applied voltage command of its power loop, 0–10 (the firmware's units).
    pub applied_voltage: Option<f64>,
    /// The first photodiode's intensity, ADC counts (0–1023).
    pub intensity_1: u32,
    /// The second photodiode's intensity, ADC counts (0–1023).
    pub intensity_2: u32,
    /// The embedded RMS voltage, V (at the sensor).
    pub embedded_voltage: Option<f64>,
    /// The embedded RMS current, A (at the sensor).
    pub embedded_current: Option<f64>,
    /// The embedded infrared temperature sensor's reading, °C.
    pub embedded_temperature_c: Option<f64>,
}

impl BoardTelemetry {
    /// The record as one line of JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("plain struct serialises")
    }

    /// Reads a record, refusing another schema version, a missing or unknown field, a
    /// non-finite number and a jet id that breaks the rules of [`crate::JetId`].
    pub fn from_json(bytes: &[u8]) -> Result<Self, String> {
        #[derive(Deserialize)]
        struct Version {
            version: u32,
        }
        let Version { version } = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
        if version != BOARD_SCHEMA_VERSION {
            return Err(format!(
                "board schema version {version}, this build reads {BOARD_SCHEMA_VERSION}"
            ));
        }
        let record: Self = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
        crate::JetId::new(&record.jet).map_err(|e| e.to_string())?;
        Ok(record)
    }
}
