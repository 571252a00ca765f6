//! Which of a jet's controllers drives it: hot standby through Zenoh liveliness.
//!
//! Every controller (and `appj identify`, the other driver of a jet) declares its
//! [`ControllerTicket`] as a liveliness token while it may drive the jet. The active controller
//! is the alive ticket that sorts first, the oldest; the others are standbys that keep their
//! window warm and take over when the tokens ahead of them go (a process that dies takes its
//! token with it when its session closes). Each node reads the order from its own view of the
//! tokens, so two controllers may both believe they are active while the network is split; the
//! plant settles that, because it applies only the setpoints of the controller that is active
//! in *its* view ([`super::gate::SetpointGate::set_active_controller`]).

use appj_msgs::{controllers_key, ControllerId, ControllerTicket, JetId};
use std::collections::BTreeSet;
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::{Sample, SampleKind};

/// The alive tickets of one jet's controllers, as one node sees them.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Election {
    tickets: BTreeSet<ControllerTicket>,
}

impl Election {
    /// Records that the token `key` appeared (`alive`) or went; keys that are not tickets are
    /// ignored. Returns whether the active controller changed.
    pub fn observe(&mut self, key: &str, alive: bool) -> bool {
        let Some(ticket) = ControllerTicket::from_key(key) else {
            tracing::warn!(key, "liveliness key is not a controller ticket: ignored");
            return false;
        };
        let before = self.active();
        if alive {
            self.tickets.insert(ticket);
        } else {
            self.tickets.remove(&ticket);
        }
        self.active() != before
    }

    /// [`Self::observe`] of a liveliness sample: a put is a token that appeared, a delete one
    /// that went.
    pub fn observe_sample(&mut self, sample: &Sample) -> bool {
        self.observe(sample.key_expr().as_str(), sample.kind() == SampleKind::Put)
    }

    /// The ticket of the controller that drives the jet, if any is alive.
    pub fn active(&self) -> Option<ControllerTicket> {
        self.tickets.first().copied()
    }

    /// The id of the controller that drives the jet, if any is alive.
    pub fn active_id(&self) -> Option<ControllerId> {
        self.active().map(|t| t.id)
    }

    /// The alive tickets, the active one first.
    pub fn tickets(&self) -> impl Iterator<Item = &ControllerTicket> {
        self.tickets.iter()
    }
}

/// A ticket for a controller that starts now, with a random id.
pub fn new_ticket() -> ControllerTicket {
    ControllerTicket {
        started_ms: super::unix_now_ns() / 1_000_000,
        id: rand::random(),
    }
}

/// Declares `ticket` for `jet`: from now until the token is dropped (or the session closes)
/// the controller is a candidate to drive the jet.
pub async fn declare_ticket(
    session: &zenoh::Session,
    jet: &JetId,
    ticket: ControllerTicket,
) -> anyhow::Result<zenoh::liveliness::LivelinessToken> {
    session
        .liveliness()
        .declare_token(ticket.key(jet))
        .await
        .map_err(super::zenoh_error)
}

/// Subscribes to the controller tickets of `jet`, with the ones alive now delivered first
/// (liveliness history), for [`Election::observe_sample`].
pub async fn subscribe_tickets(
    session: &zenoh::Session,
    jet: &JetId,
) -> anyhow::Result<zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>> {
    session
        .liveliness()
        .declare_subscriber(controllers_key(jet))
        .history(true)
        .await
        .map_err(super::zenoh_error)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(started_ms: u64, id: u32) -> String {
        ControllerTicket { started_ms, id }.key(&JetId::default())
    }

    #[test]
    fn the_oldest_alive_ticket_is_active_and_a_newcomer_never_displaces_it() {
        let mut e = Election::default();
        assert_eq!(e.active(), None);
        assert!(
            e.observe(&key(100, 7), true),
            "the first ticket is a change"
        );
        // A younger controller joins: the active one stays.
        assert!(!e.observe(&key(200, 1), true));
        assert_eq!(e.active_id(), Some(7));
        // Same start, the id breaks the tie.
        assert!(e.observe(&key(100, 3), true));
        assert_eq!(e.active_id(), Some(3));
        // The active one goes: the next oldest takes over.
        assert!(e.observe(&key(100, 3), false));
        assert_eq!(e.active_id(), Some(7));
        assert!(e.observe(&key(100, 7), false));
        assert_eq!(e.active_id(), Some(1));
        // A standby that goes changes nothing; a key that is no ticket is ignored.
        assert!(!e.observe(&key(300, 9), true));
        assert!(!e.observe(&key(300, 9), false));
        assert!(!e.observe("appj/jet0/alive/controller", true));
        assert!(e.observe(&key(200, 1), false));
        assert_eq!(e.active(), None);
    }
}
