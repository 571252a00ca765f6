//! Key expressions of a jet's topics, from one place.

use std::fmt;

/// The jet id used when none is given.
pub const DEFAULT_JET: &str = "jet0";

/// A jet id: 1 to 64 characters of `A–Z a–z 0–9 _ -`, so that it is one chunk of a key
/// expression and its postcard length prefix is a single byte.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct JetId(String);

/// Why a jet id was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("jet id {0:?} must be 1 to 64 characters of A-Z, a-z, 0-9, '_' or '-'")]
pub struct JetIdError(pub String);

impl JetId {
    /// Validates `id`.
    pub fn new(id: &str) -> Result<Self, JetIdError> {
        let ok = !id.is_empty()
            && id.len() <= 64
            && id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(Self(id.to_owned()))
        } else {
            Err(JetIdError(id.to_owned()))
        }
    }

    /// The id as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl Default for JetId {
    fn default() -> Self {
        Self(DEFAULT_JET.to_owned())
    }
}

impl fmt::Display for JetId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::str::FromStr for JetId {
    type Err = JetIdError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

/// The topics of a jet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// [`crate::Measurement`]s from the plant or a bridge.
    Measurement,
    /// [`crate::Setpoint`]s from the controller.
    Setpoint,
    /// [`crate::ControllerStats`] JSON records from the controller.
    Stats,
    /// Live changes of the controller's reference.
    Reference,
}

impl Topic {
    /// The last chunk of the topic's key expression.
    pub fn suffix(self) -> &'static str {
        match self {
            Self::Measurement => "measurement",
            Self::Setpoint => "setpoint",
            Self::Stats => "stats",
            Self::Reference => "reference",
        }
    }
}

/// `appj/{jet}/{topic}`.
pub fn topic_key(jet: &JetId, topic: Topic) -> String {
    format!("appj/{jet}/{}", topic.suffix())
}

/// `appj/{jet}/alive/{node}`: the liveliness token of a node (`plant`, `controller`, …).
pub fn alive_key(jet: &JetId, node: &str) -> String {
    format!("appj/{jet}/alive/{node}")
}
