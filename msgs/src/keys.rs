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
        Self::check(id).map(|()| Self(id.to_owned()))
    }

    /// Checks that `id` is a valid jet id without keeping it (allocates only for the error).
    pub fn check(id: &str) -> Result<(), JetIdError> {
        let ok = !id.is_empty()
            && id.len() <= 64
            && id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(())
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
    /// [`crate::BoardTelemetry`] JSON records from a lab board's bridge.
    Board,
}

impl Topic {
    /// The last chunk of the topic's key expression.
    pub fn suffix(self) -> &'static str {
        match self {
            Self::Measurement => "measurement",
            Self::Setpoint => "setpoint",
            Self::Stats => "stats",
            Self::Reference => "reference",
            Self::Board => "board",
        }
    }
}

/// `appj/{jet}/{topic}`.
pub fn topic_key(jet: &JetId, topic: Topic) -> String {
    format!("appj/{jet}/{}", topic.suffix())
}

/// `appj/{jet}/alive/{node}`: the liveliness token of a node (`plant`, `dashboard`, …). A
/// controller's token is its [`ControllerTicket`]'s key instead.
pub fn alive_key(jet: &JetId, node: &str) -> String {
    format!("appj/{jet}/alive/{node}")
}

/// `appj/{jet}/alive/controller/*`: every controller ticket of the jet.
pub fn controllers_key(jet: &JetId) -> String {
    format!("appj/{jet}/alive/controller/*")
}

/// A controller's place in the queue of a jet's controllers, declared as the liveliness token
/// `appj/{jet}/alive/controller/{started_ms:013}-{id:08x}` while it may drive the jet. The
/// active controller is the alive ticket that sorts first: the oldest, the id breaking a tie.
/// So a controller that joins never displaces the one driving the jet, and when that one goes
/// the next oldest takes over; every node reads the same order from the same keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ControllerTicket {
    /// When the controller started, ms since the Unix epoch (its own clock).
    pub started_ms: u64,
    /// Its id, as in its setpoints.
    pub id: crate::ControllerId,
}

impl ControllerTicket {
    /// The ticket's liveliness key for `jet`.
    pub fn key(&self, jet: &JetId) -> String {
        format!("appj/{jet}/alive/controller/{self}")
    }

    /// The ticket of a key `appj/{jet}/alive/controller/{ticket}`, or `None` for any other key
    /// (another jet is not checked: the subscription names the jet).
    pub fn from_key(key: &str) -> Option<Self> {
        let chunk = key.rsplit_once("/alive/controller/")?.1;
        let (started, id) = chunk.split_once('-')?;
        if started.len() != 13 || id.len() != 8 {
            return None;
        }
        let digits = |s: &str, hex: bool| {
            s.bytes()
                .all(|b| b.is_ascii_digit() || (hex && matches!(b, b'a'..=b'f')))
        };
        if !digits(started, false) || !digits(id, true) {
            return None;
        }
        Some(Self {
            started_ms: started.parse().ok()?,
            id: u32::from_str_radix(id, 16).ok()?,
        })
    }
}

impl fmt::Display for ControllerTicket {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:013}-{:08x}", self.started_ms, self.id)
    }
}
