//! The dashboard's event hub: every event the pages are sent, numbered, with the recent ones
//! kept so that a page opened in the middle of a run starts with its last minutes.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use tokio::sync::broadcast;

/// Events kept for pages that connect later: about four minutes of one jet at 0.5 s (three
/// events per sample), enough to fill the plots' window.
pub const HISTORY_EVENTS: usize = 1500;

/// Events a slow page may fall behind by before it misses some (it is then told so).
const LIVE_BUFFER: usize = 4096;

/// One event as the pages receive it: a Server-Sent Event with a name and a JSON body.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Position in the hub's sequence, from 1: the SSE `id` (the history and the live events
    /// of one connection follow each other without a gap or an overlap).
    pub id: u64,
    /// `measurement`, `setpoint`, `stats`, `alive`, `recording`, `reference` or `problem`.
    pub name: &'static str,
    /// The event's JSON object.
    pub json: Arc<str>,
}

/// Numbers events, keeps the recent ones and hands them to every connected page.
#[derive(Debug)]
pub struct Hub {
    history: Mutex<(u64, VecDeque<Event>)>,
    live: broadcast::Sender<Event>,
}

impl Default for Hub {
    fn default() -> Self {
        Self {
            history: Mutex::new((0, VecDeque::with_capacity(HISTORY_EVENTS))),
            live: broadcast::channel(LIVE_BUFFER).0,
        }
    }
}

impl Hub {
    /// Sends `body` (serialised to JSON) as an event `name` to every page, now and in the
    /// history of later ones.
    pub fn publish(&self, name: &'static str, body: &impl serde::Serialize) {
        let json: Arc<str> = serde_json::to_string(body)
            .expect("dashboard events are plain data")
            .into();
        let mut guard = self.history.lock().expect("hub lock");
        let (last_id, history) = &mut *guard;
        *last_id += 1;
        let event = Event {
            id: *last_id,
            name,
            json,
        };
        if history.len() == HISTORY_EVENTS {
            history.pop_front();
        }
        history.push_back(event.clone());
        // No page connected is not an error: the history keeps the event.
        let _ = self.live.send(event);
    }

    /// The kept history and a receiver of every later event. Subscribed under the history's
    /// lock, so nothing falls between the two.
    pub fn subscribe(&self) -> (Vec<Event>, broadcast::Receiver<Event>) {
        let guard = self.history.lock().expect("hub lock");
        let rx = self.live.subscribe();
        (guard.1.iter().cloned().collect(), rx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn history_is_bounded_numbered_and_followed_by_the_live_events() {
        let hub = Hub::default();
        for i in 0..HISTORY_EVENTS + 10 {
            hub.publish("measurement", &serde_json::json!({ "i": i }));
        }
        let (history, mut rx) = hub.subscribe();
        assert_eq!(history.len(), HISTORY_EVENTS);
        assert_eq!(history[0].id, 11);
        assert!(history.windows(2).all(|w| w[1].id == w[0].id + 1));
        hub.publish("stats", &serde_json::json!({ "late": true }));
        let next = rx.try_recv().expect("live event");
        assert_eq!(next.id, history.last().unwrap().id + 1);
        assert_eq!((next.name, &*next.json), ("stats", r#"{"late":true}"#));
    }
}
