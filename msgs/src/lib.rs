//! The messages that cross the wire between the APPJ nodes, and the Zenoh key expressions they
//! travel on.
//!
//! Measurements, setpoints and references are binary: one schema-version byte, one kind byte,
//! then the postcard encoding of the message with fixed-width little-endian integers (the exact
//! layouts are in `msgs/README.md`, for clients in other languages). The controller's statistics
//! are JSON so that any tool can read them. There is exactly one [`encode`] and one [`decode`];
//! no call site names the codec.

mod board;
mod keys;
mod stats;

pub use board::{BoardTelemetry, BOARD_SCHEMA_VERSION};
pub use keys::{
    alive_key, controllers_key, topic_key, ControllerTicket, JetId, JetIdError, Topic, DEFAULT_JET,
};
pub use stats::{ControllerStats, StepStatus, STATS_SCHEMA_VERSION};

use serde::{Deserialize, Serialize};

/// Version of the binary layouts; bumped on any change of a layout. Version 4 made the
/// measurement's Tg optional (a jet that measures Ts only sends none), version 3 added the
/// publishing controller's id to the setpoint, version 2 the plant run id to the measurement
/// and the setpoint; versions 1 to 3 are refused.
pub const SCHEMA_VERSION: u8 = 4;

/// Identifies one run of a plant node or bridge: drawn at random when it starts, carried by
/// every measurement it publishes and echoed by every setpoint that answers one. Sequence
/// numbers start again at 0 in a new run; the run id is how a receiver tells a restarted plant
/// from a duplicate, and a setpoint meant for an earlier run from one meant for this run.
/// A `u32`, so that it survives JSON and JavaScript numbers unchanged.
pub type RunId = u32;

/// Identifies one controller process (or any driver of a jet, such as `appj identify`): drawn
/// at random when it starts, carried by every setpoint it publishes and by its liveliness
/// ticket ([`ControllerTicket`]). With several controllers on one jet (hot standby), the plant
/// applies the setpoints of the active one only, and this is how it tells them apart. A `u32`
/// for the same reason as [`RunId`].
pub type ControllerId = u32;

/// A binary wire message: its kind byte and a check of what the layout alone cannot express.
/// [`decode`] reads any message that also implements `Deserialize` for the bytes' lifetime, so
/// a message with a borrowed field (`Measurement<&str>`) decodes without allocating.
pub trait Message: Serialize {
    /// The kind byte that follows the version byte.
    const KIND: u8;
    /// The message's name in errors.
    const NAME: &'static str;
    /// Checks what postcard cannot, such as the form of a jet id.
    fn check(&self) -> Result<(), String> {
        Ok(())
    }
}

/// A measurement of the jet, published by the plant node (or a hardware bridge) every period.
///
/// The jet id is a `String` by default; a receiver on its hot path decodes a
/// `Measurement<&str>`, which borrows it from the payload (the layout is the same).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Measurement<J = String> {
    /// The jet this measurement is of (also in the key expression).
    pub jet: J,
    /// The run of the plant node or bridge that took it (see [`RunId`]).
    #[serde(with = "postcard::fixint::le")]
    pub run_id: RunId,
    /// Sequence number, +1 per sample from the start of the run.
    #[serde(with = "postcard::fixint::le")]
    pub seq: u64,
    /// Time of validity: when the outputs were sampled, ns since the Unix epoch.
    #[serde(with = "postcard::fixint::le")]
    pub t_valid_ns: u64,
    /// Surface temperature Ts, °C.
    pub ts_c: f64,
    /// Gas temperature Tg, °C; `None` when the jet does not measure Tg (the lab's jets measure
    /// Ts only). A receiver never stands a number in for a missing Tg. On the wire: one byte
    /// `0` for `None`, or `1` then the 8-byte f64.
    pub tg_c: Option<f64>,
    /// Tip-to-surface distance d, mm.
    pub distance_mm: f64,
}

impl<J: AsRef<str> + Serialize> Message for Measurement<J> {
    const KIND: u8 = 1;
    const NAME: &'static str = "measurement";
    fn check(&self) -> Result<(), String> {
        JetId::check(self.jet.as_ref()).map_err(|e| e.to_string())
    }
}

/// Inputs for the jet, published by the controller in answer to a measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Setpoint {
    /// Sequence number of this setpoint, +1 per setpoint from the publisher's start.
    #[serde(with = "postcard::fixint::le")]
    pub seq: u64,
    /// The plant run of the measurement this setpoint answers; a plant refuses a setpoint of
    /// another run.
    #[serde(with = "postcard::fixint::le")]
    pub run_id: RunId,
    /// Sequence number of the measurement this setpoint answers.
    #[serde(with = "postcard::fixint::le")]
    pub answers_seq: u64,
    /// The controller that published it; a plant applies only the active controller's.
    #[serde(with = "postcard::fixint::le")]
    pub controller: ControllerId,
    /// Power P, W.
    pub power_w: f64,
    /// Helium flow q, slm.
    pub flow_slm: f64,
}

impl Message for Setpoint {
    const KIND: u8 = 2;
    const NAME: &'static str = "setpoint";
}

/// A new Ts reference for the controller, published by an operator's tool on
/// `appj/{jet}/reference`; it holds from the next control step until the next change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceChange {
    /// The surface-temperature reference, °C.
    pub ts_ref_c: f64,
}

impl Message for ReferenceChange {
    const KIND: u8 = 3;
    const NAME: &'static str = "reference";
}

/// Why bytes could not be decoded as a message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// Fewer bytes than the two-byte header.
    #[error("{name}: payload of {len} bytes is shorter than the 2-byte header")]
    TooShort {
        /// The expected message.
        name: &'static str,
        /// Bytes received.
        len: usize,
    },
    /// A schema version this build does not speak.
    #[error("{name}: schema version {found}, this build speaks version {expected}{}", version_hint(*found))]
    WrongVersion {
        /// The expected message.
        name: &'static str,
        /// The version byte received.
        found: u8,
        /// [`SCHEMA_VERSION`].
        expected: u8,
    },
    /// Another kind of message (published on the wrong key, say).
    #[error("{name}: kind byte {found}, expected {expected}")]
    WrongKind {
        /// The expected message.
        name: &'static str,
        /// The kind byte received.
        found: u8,
        /// The kind byte of the expected message.
        expected: u8,
    },
    /// The body does not follow the layout (truncated, bad string, a length written in more
    /// bytes than its value needs, …).
    #[error("{name}: malformed body: {reason}")]
    Malformed {
        /// The expected message.
        name: &'static str,
        /// What postcard reported.
        reason: String,
    },
    /// Bytes left over after a complete message.
    #[error("{name}: {extra} trailing bytes after the message")]
    TrailingBytes {
        /// The expected message.
        name: &'static str,
        /// How many bytes were left.
        extra: usize,
    },
    /// A well-formed message with a field that breaks the rules (a bad jet id, say).
    #[error("{name}: invalid field: {reason}")]
    Invalid {
        /// The expected message.
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// What a peer speaking `found` should do about it.
fn version_hint(found: u8) -> &'static str {
    match found {
        1 => " (version 1 has no plant run id: update the publisher to the layouts of msgs/README.md)",
        2 => " (version 2 has no controller id in the setpoint: update the publisher to the layouts of msgs/README.md)",
        3 => " (version 3 has a mandatory Tg in the measurement, version 4 an optional one: update the publisher to the layouts of msgs/README.md)",
        _ => "",
    }
}

/// Encodes a message: version byte, kind byte, postcard body.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    // Room for the longest message (a measurement with a 64-character jet id and a Tg is 112
    // bytes):
    // one allocation.
    let mut bytes = Vec::with_capacity(128);
    encode_into(message, &mut bytes);
    bytes
}

/// Encodes a message into `bytes`, replacing what it held; allocates only when `bytes` has too
/// little capacity, so a publisher that keeps one buffer encodes without allocating.
pub fn encode_into<M: Message>(message: &M, bytes: &mut Vec<u8>) {
    bytes.clear();
    bytes.extend_from_slice(&[SCHEMA_VERSION, M::KIND]);
    let buffer = std::mem::take(bytes);
    // Serialising these plain structs into a Vec cannot fail.
    *bytes = postcard::to_extend(message, buffer).expect("postcard serialises plain structs");
}

/// A postcard flavor that compares what is serialised with `expected` instead of keeping it,
/// for the canonical-layout check of [`decode`] without a buffer. postcard's flavors all store
/// or transform the bytes; a comparison is two short methods.
struct SameBytes<'a> {
    expected: &'a [u8],
    at: usize,
    same: bool,
}

impl postcard::ser_flavors::Flavor for SameBytes<'_> {
    type Output = bool;

    fn try_push(&mut self, byte: u8) -> postcard::Result<()> {
        self.same &= self.expected.get(self.at) == Some(&byte);
        self.at += 1;
        Ok(())
    }

    fn finalize(self) -> postcard::Result<bool> {
        Ok(self.same && self.at == self.expected.len())
    }
}

/// Decodes a message, refusing another version or kind, a malformed body and trailing bytes.
/// Allocates nothing beyond what the message's own fields need (none for `Measurement<&str>`,
/// `Setpoint` and `ReferenceChange`).
pub fn decode<'a, M: Message + Deserialize<'a>>(bytes: &'a [u8]) -> Result<M, DecodeError> {
    let name = M::NAME;
    let [version, kind, body @ ..] = bytes else {
        return Err(DecodeError::TooShort {
            name,
            len: bytes.len(),
        });
    };
    if *version != SCHEMA_VERSION {
        return Err(DecodeError::WrongVersion {
            name,
            found: *version,
            expected: SCHEMA_VERSION,
        });
    }
    if *kind != M::KIND {
        return Err(DecodeError::WrongKind {
            name,
            found: *kind,
            expected: M::KIND,
        });
    }
    let (message, rest): (M, &[u8]) =
        postcard::take_from_bytes(body).map_err(|e| DecodeError::Malformed {
            name,
            reason: e.to_string(),
        })?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes {
            name,
            extra: rest.len(),
        });
    }
    // Postcard also reads varints written in more bytes than needed (`84 00` for 4); the
    // layout allows one encoding of each message, the one `encode` writes.
    let canonical = postcard::serialize_with_flavor(
        &message,
        SameBytes {
            expected: body,
            at: 0,
            same: true,
        },
    )
    .expect("the comparison cannot fail");
    if !canonical {
        return Err(DecodeError::Malformed {
            name,
            reason: "a length is not written in the fewest bytes (a jet id's length is one byte)"
                .into(),
        });
    }
    message
        .check()
        .map_err(|reason| DecodeError::Invalid { name, reason })?;
    Ok(message)
}

#[cfg(test)]
mod tests;
