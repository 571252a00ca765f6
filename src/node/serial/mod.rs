//! Groundwork for the lab's Arduino serial bridge (issue #31): the jet of Mesbah-Group/
//! Mesbah-APPJ is driven through an Arduino on a USB serial port, and its surface temperature
//! comes from a separate thermal camera. `plant-node serial` runs [`bridge`].
//!
//! - [`protocol`]: the commands, the telemetry line and its CRC.
//! - [`ts_source`]: the pluggable surface-temperature source (a command, a file or a FIFO)
//!   and the checks on its readings.
//! - [`fake_device`]: a simulated Arduino on a pseudo-terminal for the tests.
//! - [`backend`]: the serial port, the setpoints as commands within a jet's limits, and the
//!   readings, for a bridge loop to call.
//! - [`bridge`]: the bridge loop on Zenoh, in the plant node's place (`plant-node serial`).
//!
//! # The protocol as the lab's repository gives it
//!
//! Sources, in Mesbah-Group/Mesbah-APPJ: `Documentation/APPJ_communication.md` (docs),
//! `Firmware/Firmware-Dogan-Gidon/README.md` (firmware README), the v14 sketch under
//! `Firmware/Firmware-Dogan-Gidon/_14-dac-serialcontrol_embeddedP_…/` (firmware),
//! `Software/utils/arduino.py` (reader) and `Software/utils/thermal_camera.py` (camera).
//!
//! - Line: 38,400 baud, raw (docs: `stty … raw 38400 -hupcl`; firmware: `SERIAL_BAUD`).
//! - Commands: `c,value` and a newline; the firmware collects bytes up to `\n`, switches on
//!   the first character and reads `substring(2).toFloat()` (firmware, `get_serial`,
//!   `manual_input`). Letters (docs Table 1, firmware README): `p` duty cycle %, `q` helium
//!   flow slm, `o` oxygen flow, `f` frequency kHz, `w` power W, `x`/`y` stage mm, `d` Z
//!   distance mm, `v` peak-to-peak voltage (v12 only). The lab's Python writes them with two
//!   decimals and pauses 0.05 s between `w` and `q` (0.5 s when it also sets `p`) (reader,
//!   `sendControlledInputsArduino`, `sendInputsArduino`).
//! - Saturation (firmware, `manual_input`): `w` to 0–12 W, `q` and `o` to 0–10, `p` to
//!   10–100 %, `f` to 10–20 kHz, `d` to 0–15 mm, `x`/`y` to ±1000, `v` to at most 10. The
//!   docs' operating ranges are narrower (`w` 1.5–5 W, `d` 0–20 mm): the bridge keeps within
//!   the jet file's limits itself. The embedded power loop's target is `w × p / 100`; the
//!   firmware means to hold it within 1–10 W, but its two clamps are comparisons (`==`), so
//!   out of that range the target keeps its previous value; the applied voltage is held
//!   within 0–10 (firmware, `loop`, `actuate_inputs`). Duty, power and flow must be set to
//!   ignite (docs).
//! - Acknowledgements: v14 prints none. Its messages ("flowrate set!", …) are under
//!   `#if DEBUG`, which is false, and would not compile (a stray `wa` after one of them).
//! - Telemetry (firmware, `loop`; reader, `getMeasArduino`): one line per loop, fields joined
//!   by commas, then a comma and the CRC in decimal, then `\r\n` (`println`). The floats are
//!   printed with two decimals (Arduino `String += float`). The fields: millis, applied voltage,
//!   frequency, helium flow, Z position, duty cycle, intensity 1, intensity 2, embedded RMS
//!   voltage, embedded temperature, embedded RMS current, X, Y, oxygen flow, power setpoint,
//!   embedded power (firmware README). v14 omits the comma between the duty cycle and
//!   intensity 1, so a line has 15 values and the CRC; the reader's indices (5 duty, 6 `Is`,
//!   13 power setpoint, 14 embedded power) agree with that.
//! - CRC: the Dallas/Maxim table (CRC-8/MAXIM-DOW) over the line before its last comma *plus
//!   the terminating NUL* (firmware: `sizeof(mychars)` with `toCharArray`; reader:
//!   `crc8("{}\x00".format(data))` with crcmod's `crc-8-maxim`). The reader drops the first line
//!   after it empties the input buffer (it may be cut) and retries until a line checks.
//! - Watchdog: an 8 s hardware watchdog (`wdt_enable(WDTO_8S)`, reset once per loop): if the
//!   loop hangs for 8 s the board restarts, and every setpoint returns to its default (power
//!   0, flow 0, duty 0, 20 kHz, Z 4 mm) (firmware; docs, "The Arduino can be reset …"). It does
//!   not watch the commands: a board that stops hearing from the computer keeps its setpoints.
//! - Surface temperature: not from the Arduino, but the maximum of a radiometric camera frame
//!   (FLIR Lepton over UVC, Y16 in centi-kelvin) (camera, `getSurfaceTemperature`).

pub mod backend;
pub mod bridge;
#[cfg(unix)]
pub mod fake_device;
pub mod protocol;
pub mod ts_source;
