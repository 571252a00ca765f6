//! `appj monitor --all`: the fleet view, one line per jet that speaks on the network, refreshed
//! live: whether its plant is alive, its controllers (the active one first), the last Ts and
//! reference, the last step's status, the controller's latency p99 and deadline misses.

use super::election::Election;
use appj_msgs::{decode, ControllerStats, Measurement, StepStatus};
use std::collections::BTreeMap;
use std::future::Future;
use std::io::Write;
use std::time::Duration;

/// What the fleet view knows of one jet.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JetLine {
    /// The plant node (or bridge) holds its liveliness token.
    pub plant_alive: bool,
    /// The controllers' tickets.
    pub controllers: Election,
    /// The last measured Ts, °C.
    pub ts_c: Option<f64>,
    /// The last statistics record's reference, °C.
    pub ts_ref_c: Option<f64>,
    /// The last step's status.
    pub status: Option<StepStatus>,
    /// The controller's rolling step latency p99, µs.
    pub step_p99_us: Option<u64>,
    /// The controller's deadline misses so far.
    pub deadline_misses: u64,
}

/// The jets the view has seen, by id.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FleetView {
    jets: BTreeMap<String, JetLine>,
    /// Payloads that did not decode.
    pub malformed: u64,
}

/// The jet of a key `appj/{jet}/…`.
fn jet_of(key: &str) -> Option<&str> {
    key.strip_prefix("appj/")?.split('/').next()
}

impl FleetView {
    /// The jets, by id.
    pub fn jets(&self) -> &BTreeMap<String, JetLine> {
        &self.jets
    }

    fn jet(&mut self, key: &str) -> Option<&mut JetLine> {
        let jet = jet_of(key)?;
        appj_msgs::JetId::new(jet).ok()?;
        Some(self.jets.entry(jet.to_owned()).or_default())
    }

    /// A measurement payload received on `key`.
    pub fn on_measurement(&mut self, key: &str, payload: &[u8]) {
        match decode::<Measurement>(payload) {
            Ok(m) if jet_of(key) == Some(m.jet.as_str()) => {
                if let Some(j) = self.jet(key) {
                    j.ts_c = Some(m.ts_c);
                }
            }
            _ => self.malformed += 1,
        }
    }

    /// A statistics payload received on `key`.
    pub fn on_stats(&mut self, key: &str, payload: &[u8]) {
        match ControllerStats::from_json(payload) {
            Ok(s) if jet_of(key) == Some(s.jet.as_str()) => {
                if let Some(j) = self.jet(key) {
                    j.ts_ref_c = Some(s.ts_ref_c);
                    j.status = Some(s.status);
                    j.step_p99_us = Some(s.step_p99_us);
                    j.deadline_misses = s.deadline_misses;
                }
            }
            _ => self.malformed += 1,
        }
    }

    /// A liveliness token `key` that appeared (`alive`) or went.
    pub fn on_alive(&mut self, key: &str, alive: bool) {
        let is_plant = key.ends_with("/alive/plant");
        let is_controller = key.contains("/alive/controller/");
        let Some(j) = self.jet(key) else { return };
        if is_plant {
            j.plant_alive = alive;
        } else if is_controller {
            j.controllers.observe(key, alive);
        }
    }

    /// The table: a header and one line per jet.
    pub fn table(&self) -> String {
        let mut out = format!(
            "{:<16} {:<6} {:<28} {:>7} {:>7} {:<15} {:>7} {:>6}\n",
            "jet",
            "plant",
            "controllers (active first)",
            "Ts °C",
            "ref °C",
            "status",
            "p99 ms",
            "misses"
        );
        for (jet, j) in &self.jets {
            let controllers = match j.controllers.active() {
                None => "none".to_owned(),
                Some(active) => {
                    let n = j.controllers.tickets().count();
                    format!("{:08x} (+{} standby)", active.id, n - 1)
                }
            };
            let num = |x: Option<f64>| x.map_or("-".to_owned(), |v| format!("{v:.2}"));
            out += &format!(
                "{:<16} {:<6} {:<28} {:>7} {:>7} {:<15} {:>7} {:>6}\n",
                jet,
                if j.plant_alive { "alive" } else { "absent" },
                controllers,
                num(j.ts_c),
                num(j.ts_ref_c),
                j.status.map_or("-", StepStatus::as_str),
                j.step_p99_us
                    .map_or("-".to_owned(), |us| format!("{:.2}", us as f64 / 1000.0)),
                j.deadline_misses
            );
        }
        out
    }
}

/// Runs the fleet view on `session`: the table written to `out` every `refresh` (after a
/// screen clear when `clear` is set, for a terminal), `refreshes` times or until `shutdown`.
/// Returns the view as it ended.
pub async fn run_fleet_monitor(
    session: &zenoh::Session,
    refresh: Duration,
    refreshes: Option<u64>,
    clear: bool,
    out: &mut (dyn Write + Send),
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<FleetView> {
    let zerr = super::zenoh_error;
    let measurements = session
        .declare_subscriber("appj/*/measurement")
        .await
        .map_err(zerr)?;
    let stats = session
        .declare_subscriber("appj/*/stats")
        .await
        .map_err(zerr)?;
    let alive = session
        .liveliness()
        .declare_subscriber("appj/*/alive/**")
        .history(true)
        .await
        .map_err(zerr)?;
    let mut view = FleetView::default();
    let mut ticker = tokio::time::interval(refresh);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    ticker.tick().await;
    let mut printed = 0u64;
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            s = measurements.recv_async() => {
                let Ok(s) = s else { break };
                view.on_measurement(s.key_expr().as_str(), &s.payload().to_bytes());
            }
            s = stats.recv_async() => {
                let Ok(s) = s else { break };
                view.on_stats(s.key_expr().as_str(), &s.payload().to_bytes());
            }
            s = alive.recv_async() => {
                let Ok(s) = s else { break };
                view.on_alive(s.key_expr().as_str(), s.kind() == zenoh::sample::SampleKind::Put);
            }
            _ = ticker.tick() => {
                let table = view.table();
                if clear {
                    write!(out, "\x1b[H\x1b[2J")?;
                }
                writeln!(out, "{table}")?;
                out.flush()?;
                printed += 1;
                if refreshes.is_some_and(|n| printed >= n) {
                    break;
                }
            }
        }
    }
    Ok(view)
}

#[cfg(test)]
mod tests {
    use super::*;
    use appj_msgs::{encode, ControllerTicket, JetId, STATS_SCHEMA_VERSION};

    fn stats(jet: &str, status: StepStatus) -> Vec<u8> {
        ControllerStats {
            version: STATS_SCHEMA_VERSION,
            jet: jet.to_string(),
            run_id: 1,
            seq: 3,
            latency_us: 1500,
            solve_us: 1200,
            ts_ref_c: 38.5,
            iterations: 3,
            status,
            fallbacks: 0,
            deadline_misses: 2,
            step_p50_us: 1400,
            step_p99_us: 4250,
            step_max_us: 5000,
        }
        .to_json()
        .into_bytes()
    }

    #[test]
    fn one_line_per_jet_with_its_nodes_last_values_and_the_active_controller() {
        let mut v = FleetView::default();
        let m = Measurement {
            jet: "lab-1".to_string(),
            run_id: 1,
            seq: 3,
            t_valid_ns: 0,
            ts_c: 37.25,
            tg_c: Some(50.0),
            distance_mm: 4.0,
        };
        v.on_measurement("appj/lab-1/measurement", &encode(&m));
        v.on_stats("appj/lab-1/stats", &stats("lab-1", StepStatus::Converged));
        v.on_alive("appj/lab-1/alive/plant", true);
        let jet = JetId::new("lab-1").unwrap();
        let old = ControllerTicket {
            started_ms: 1,
            id: 0xab,
        };
        let young = ControllerTicket {
            started_ms: 2,
            id: 0xcd,
        };
        v.on_alive(&young.key(&jet), true);
        v.on_alive(&old.key(&jet), true);
        v.on_alive("appj/lab-2/alive/plant", true);
        // A record whose jet is not its key's, and bytes that are no measurement: counted.
        v.on_stats("appj/lab-2/stats", &stats("lab-1", StepStatus::Converged));
        v.on_measurement("appj/lab-2/measurement", b"\x03\x01junk");
        assert_eq!(v.malformed, 2);
        let table = v.table();
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 3, "{table}");
        let lab1 = lines[1];
        for part in [
            "lab-1",
            "alive",
            "000000ab (+1 standby)",
            "37.25",
            "38.50",
            "converged",
            "4.25",
        ] {
            assert!(lab1.contains(part), "{part} missing: {lab1}");
        }
        assert!(lab1.trim_end().ends_with('2'), "deadline misses: {lab1}");
        assert!(
            lines[2].starts_with("lab-2") && lines[2].contains("none"),
            "{table}"
        );
        // The active controller goes: its standby is shown as active.
        v.on_alive(&old.key(&jet), false);
        v.on_alive("appj/lab-1/alive/plant", false);
        let table = v.table();
        assert!(table.contains("000000cd (+0 standby)"), "{table}");
        assert!(table.lines().nth(1).unwrap().contains("absent"), "{table}");
    }
}
