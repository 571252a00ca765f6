//! What the dashboard hears and does on Zenoh: the jets' topics and liveliness tokens turned
//! into page events, the reference changes an operator makes on the page, and the CSV
//! recordings started and stopped there.

use super::hub::Hub;
use crate::jet::JetSpec;
use crate::node::monitor::{StepJoiner, StepRow, CSV_HEADER};
use crate::scenario::check_reference_c;
use appj_msgs::{
    decode, encode, topic_key, ControllerStats, JetId, Measurement, ReferenceChange, RunId,
    Setpoint, Topic,
};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// Which jets a dashboard shows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Jets {
    /// One jet: `appj/{jet}/…`.
    One(JetId),
    /// Every jet that publishes: `appj/*/…`.
    All,
}

impl Jets {
    /// The key expression of `topic` for these jets.
    fn key(&self, topic: Topic) -> String {
        match self {
            Self::One(jet) => topic_key(jet, topic),
            Self::All => format!("appj/*/{}", topic.suffix()),
        }
    }

    /// The key expression of the liveliness tokens of these jets' nodes.
    fn alive_key(&self) -> String {
        match self {
            Self::One(jet) => format!("appj/{jet}/alive/**"),
            Self::All => "appj/*/alive/**".into(),
        }
    }

    /// Whether `jet` is one of these.
    fn includes(&self, jet: &JetId) -> bool {
        match self {
            Self::One(j) => j == jet,
            Self::All => true,
        }
    }
}

/// The jet of a key expression `appj/{jet}/…`, if it names a valid one.
fn jet_of_key(key: &str) -> Option<JetId> {
    key.split('/').nth(1).and_then(|j| JetId::new(j).ok())
}

/// A measurement as the page receives it.
#[derive(Debug, Serialize)]
struct MeasurementEvent<'a> {
    jet: &'a str,
    run_id: RunId,
    seq: u64,
    /// Time of validity, ms since the Unix epoch (a float: JavaScript numbers cannot hold the
    /// nanoseconds exactly). The page's latency is its drawing time minus this.
    t_valid_ms: f64,
    ts_c: f64,
    /// `null` for a jet that does not measure Tg.
    tg_c: Option<f64>,
    distance_mm: f64,
}

/// A setpoint as the page receives it.
#[derive(Debug, Serialize)]
struct SetpointEvent<'a> {
    jet: &'a str,
    run_id: RunId,
    answers_seq: u64,
    power_w: f64,
    flow_slm: f64,
}

/// A statistics record as the page receives it, in ms.
#[derive(Debug, Serialize)]
struct StatsEvent<'a> {
    jet: &'a str,
    run_id: RunId,
    seq: u64,
    ts_ref_c: f64,
    latency_ms: f64,
    solve_ms: f64,
    iterations: u32,
    status: &'static str,
    fallbacks: u64,
    deadline_misses: u64,
    step_p99_ms: f64,
}

/// A node's liveliness token appeared or went.
#[derive(Debug, Serialize)]
struct AliveEvent<'a> {
    jet: &'a str,
    node: &'a str,
    alive: bool,
}

/// Something the dashboard refused or could not do, shown on the page.
#[derive(Debug, Serialize)]
struct ProblemEvent<'a> {
    jet: Option<&'a str>,
    message: String,
}

/// The state of the CSV recording, sent at every change and every 20 rows.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RecordingState {
    /// Whether a recording is being written.
    pub active: bool,
    /// The recorded jet.
    pub jet: Option<String>,
    /// The file.
    pub path: Option<String>,
    /// Rows written so far.
    pub rows: u64,
}

/// A CSV recording of one jet in the format of `appj monitor --record` (which `appj plot` and
/// `appj summary` read), written row by row and flushed, so a crash loses nothing written.
struct Recording {
    jet: JetId,
    path: PathBuf,
    file: std::io::BufWriter<std::fs::File>,
    joiner: StepJoiner,
    rows: u64,
}

impl Recording {
    fn write(&mut self, rows: Vec<StepRow>) -> std::io::Result<()> {
        for row in rows {
            writeln!(self.file, "{}", row.csv_line())?;
            self.rows += 1;
        }
        self.file.flush()
    }
}

/// Why a request of the page was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// The request is malformed or out of range: the page's fault (HTTP 400).
    #[error("{0}")]
    Invalid(String),
    /// The request cannot be acted on now, such as a reference with no controller alive
    /// (HTTP 409).
    #[error("{0}")]
    Conflict(String),
    /// The dashboard failed (HTTP 500).
    #[error("{0}")]
    Failed(String),
}

/// The dashboard's view of the jets and what it acts on.
pub struct Dashboard {
    /// The events for the pages.
    pub hub: Hub,
    /// The jets shown.
    pub jets: Jets,
    session: zenoh::Session,
    /// Liveliness of each (jet, node).
    /// The liveliness keys alive per `(jet, node)`: a node is alive while one is (several
    /// controllers of one jet hold a ticket each).
    alive: Mutex<BTreeMap<(String, String), BTreeSet<String>>>,
    recording: Mutex<Option<Recording>>,
    /// Where recordings are written.
    record_dir: PathBuf,
    /// The jets' outputs and limits: the bounds the page draws.
    spec: JetSpec,
}

impl Dashboard {
    /// A dashboard of `jets` on `session`, whose outputs and limits are `spec`'s (the page
    /// draws its bounds, and Tg's only if it measures Tg), writing its recordings into
    /// `record_dir` (created at the first recording).
    pub fn new(session: zenoh::Session, jets: Jets, spec: JetSpec, record_dir: PathBuf) -> Self {
        Self {
            hub: Hub::default(),
            jets,
            spec,
            session,
            alive: Mutex::default(),
            recording: Mutex::default(),
            record_dir,
        }
    }

    /// The jets' outputs and limits.
    pub fn spec(&self) -> &JetSpec {
        &self.spec
    }

    fn problem(&self, jet: Option<&JetId>, message: String) {
        tracing::warn!(jet = jet.map(JetId::as_str), "{message}");
        self.hub.publish(
            "problem",
            &ProblemEvent {
                jet: jet.map(JetId::as_str),
                message,
            },
        );
    }

    /// Whether the controller of `jet` holds its liveliness token.
    pub fn controller_alive(&self, jet: &JetId) -> bool {
        let alive = self.alive.lock().expect("alive lock");
        alive
            .get(&(jet.to_string(), "controller".into()))
            .is_some_and(|keys| !keys.is_empty())
    }

    /// Publishes a reference change for `jet` on its reference topic, after checking it
    /// against the Ts bounds, that the jet is one of the dashboard's and that its controller
    /// is alive (a change nobody receives would be lost without a word).
    pub async fn set_reference(&self, jet: &str, ts_ref_c: f64) -> Result<f64, Refusal> {
        let jet = JetId::new(jet).map_err(|e| Refusal::Invalid(e.to_string()))?;
        if !self.jets.includes(&jet) {
            return Err(Refusal::Invalid(format!(
                "jet {jet} is not shown by this dashboard"
            )));
        }
        let ts_ref_c =
            check_reference_c(ts_ref_c, self.spec.limits.outputs.ts_c).map_err(Refusal::Invalid)?;
        if !self.controller_alive(&jet) {
            return Err(Refusal::Conflict(format!(
                "no controller of jet {jet} is alive: nothing would apply the reference"
            )));
        }
        self.session
            .put(
                topic_key(&jet, Topic::Reference),
                encode(&ReferenceChange { ts_ref_c }),
            )
            .await
            .map_err(|e| Refusal::Failed(format!("publishing the reference: {e}")))?;
        tracing::info!(%jet, ts_ref_c, "reference sent");
        self.hub.publish(
            "reference",
            &serde_json::json!({ "jet": jet.as_str(), "ts_ref_c": ts_ref_c }),
        );
        Ok(ts_ref_c)
    }

    /// Starts a CSV recording of `jet` in the recording directory; refused while one runs.
    pub fn start_recording(&self, jet: &str) -> Result<RecordingState, Refusal> {
        let jet = JetId::new(jet).map_err(|e| Refusal::Invalid(e.to_string()))?;
        if !self.jets.includes(&jet) {
            return Err(Refusal::Invalid(format!(
                "jet {jet} is not shown by this dashboard"
            )));
        }
        let mut slot = self.recording.lock().expect("recording lock");
        if let Some(r) = slot.as_ref() {
            return Err(Refusal::Conflict(format!(
                "a recording of {} is already running ({})",
                r.jet,
                r.path.display()
            )));
        }
        let failed = |what: &str, e: std::io::Error| Refusal::Failed(format!("{what}: {e}"));
        std::fs::create_dir_all(&self.record_dir)
            .map_err(|e| failed(&format!("creating {}", self.record_dir.display()), e))?;
        let stamp = crate::node::unix_now_ns() / 1_000_000;
        let path = self.record_dir.join(format!("{jet}-{stamp}.csv"));
        let file = std::fs::File::create_new(&path)
            .map_err(|e| failed(&format!("creating {}", path.display()), e))?;
        let mut file = std::io::BufWriter::new(file);
        writeln!(file, "{CSV_HEADER}")
            .and_then(|()| file.flush())
            .map_err(|e| failed(&format!("writing {}", path.display()), e))?;
        tracing::info!(%jet, path = %path.display(), "recording started");
        *slot = Some(Recording {
            jet,
            path,
            file,
            joiner: StepJoiner::default(),
            rows: 0,
        });
        let state = recording_state(slot.as_ref());
        drop(slot);
        self.hub.publish("recording", &state);
        Ok(state)
    }

    /// Stops the recording, writing the rows still waiting for their answers; refused when
    /// none runs.
    pub fn stop_recording(&self) -> Result<RecordingState, Refusal> {
        let mut slot = self.recording.lock().expect("recording lock");
        let mut r = slot
            .take()
            .ok_or_else(|| Refusal::Conflict("no recording is running".into()))?;
        let rest = r.joiner.drain();
        r.write(rest)
            .map_err(|e| Refusal::Failed(format!("writing {}: {e}", r.path.display())))?;
        tracing::info!(path = %r.path.display(), rows = r.rows, "recording stopped");
        let state = RecordingState {
            active: false,
            jet: Some(r.jet.to_string()),
            path: Some(r.path.display().to_string()),
            rows: r.rows,
        };
        drop(slot);
        self.hub.publish("recording", &state);
        Ok(state)
    }

    /// The state of the recording now.
    pub fn recording_state(&self) -> RecordingState {
        recording_state(self.recording.lock().expect("recording lock").as_ref())
    }

    /// Hands a joiner's output to the running recording of `jet`, if there is one; a write
    /// error stops the recording and is shown.
    fn record(&self, jet: &JetId, add: impl FnOnce(&mut StepJoiner) -> Vec<StepRow>) {
        let mut slot = self.recording.lock().expect("recording lock");
        let Some(r) = slot.as_mut().filter(|r| &r.jet == jet) else {
            return;
        };
        let rows = add(&mut r.joiner);
        let before = r.rows;
        match r.write(rows) {
            Ok(()) if r.rows / 20 != before / 20 => {
                let state = recording_state(Some(r));
                drop(slot);
                self.hub.publish("recording", &state);
            }
            Ok(()) => {}
            Err(e) => {
                let message = format!("recording stopped: writing {}: {e}", r.path.display());
                *slot = None;
                drop(slot);
                self.problem(Some(jet), message);
                self.hub.publish("recording", &recording_state(None));
            }
        }
    }

    fn on_measurement(&self, jet: &JetId, payload: &[u8]) {
        let m = match decode::<Measurement>(payload) {
            Ok(m) => m,
            Err(e) => return self.problem(Some(jet), format!("malformed measurement: {e}")),
        };
        self.hub.publish(
            "measurement",
            &MeasurementEvent {
                jet: jet.as_str(),
                run_id: m.run_id,
                seq: m.seq,
                t_valid_ms: m.t_valid_ns as f64 * 1e-6,
                ts_c: m.ts_c,
                tg_c: m.tg_c,
                distance_mm: m.distance_mm,
            },
        );
        self.record(jet, |j| j.measurement(m));
    }

    fn on_setpoint(&self, jet: &JetId, payload: &[u8]) {
        let s = match decode::<Setpoint>(payload) {
            Ok(s) => s,
            Err(e) => return self.problem(Some(jet), format!("malformed setpoint: {e}")),
        };
        self.hub.publish(
            "setpoint",
            &SetpointEvent {
                jet: jet.as_str(),
                run_id: s.run_id,
                answers_seq: s.answers_seq,
                power_w: s.power_w,
                flow_slm: s.flow_slm,
            },
        );
        self.record(jet, |j| j.setpoint(s));
    }

    fn on_stats(&self, jet: &JetId, payload: &[u8]) {
        let s = match ControllerStats::from_json(payload) {
            Ok(s) => s,
            Err(e) => return self.problem(Some(jet), format!("malformed statistics record: {e}")),
        };
        let ms = |us: u64| us as f64 * 1e-3;
        self.hub.publish(
            "stats",
            &StatsEvent {
                jet: jet.as_str(),
                run_id: s.run_id,
                seq: s.seq,
                ts_ref_c: s.ts_ref_c,
                latency_ms: ms(s.latency_us),
                solve_ms: ms(s.solve_us),
                iterations: s.iterations,
                status: s.status.as_str(),
                fallbacks: s.fallbacks,
                deadline_misses: s.deadline_misses,
                step_p99_ms: ms(s.step_p99_us),
            },
        );
        self.record(jet, |j| j.stats(s));
    }

    fn on_alive(&self, key: &str, alive: bool) {
        let mut parts = key.split('/');
        let (Some(jet), Some(node)) = (parts.nth(1), parts.nth(1)) else {
            return;
        };
        let alive = {
            let mut all = self.alive.lock().expect("alive lock");
            let keys = all.entry((jet.to_owned(), node.to_owned())).or_default();
            if alive {
                keys.insert(key.to_owned());
            } else {
                keys.remove(key);
            }
            !keys.is_empty()
        };
        self.hub.publish("alive", &AliveEvent { jet, node, alive });
    }
}

fn recording_state(r: Option<&Recording>) -> RecordingState {
    RecordingState {
        active: r.is_some(),
        jet: r.map(|r| r.jet.to_string()),
        path: r.map(|r| r.path.display().to_string()),
        rows: r.map_or(0, |r| r.rows),
    }
}

/// Feeds the dashboard from the jets' topics until `shutdown` completes.
pub async fn run_feed(
    dashboard: Arc<Dashboard>,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let zerr = crate::node::zenoh_error;
    let session = dashboard.session.clone();
    let jets = &dashboard.jets;
    let subscribe = |topic| session.declare_subscriber(jets.key(topic));
    let setpoints = subscribe(Topic::Setpoint).await.map_err(zerr)?;
    let stats = subscribe(Topic::Stats).await.map_err(zerr)?;
    let measurements = subscribe(Topic::Measurement).await.map_err(zerr)?;
    let tokens = session
        .liveliness()
        .declare_subscriber(jets.alive_key())
        .history(true)
        .await
        .map_err(zerr)?;
    tokio::pin!(shutdown);
    loop {
        let (sample, topic) = tokio::select! {
            _ = &mut shutdown => break,
            Ok(s) = setpoints.recv_async() => (s, Topic::Setpoint),
            Ok(s) = stats.recv_async() => (s, Topic::Stats),
            Ok(s) = measurements.recv_async() => (s, Topic::Measurement),
            Ok(s) = tokens.recv_async() => {
                let alive = s.kind() == zenoh::sample::SampleKind::Put;
                dashboard.on_alive(s.key_expr().as_str(), alive);
                continue;
            }
            else => break,
        };
        let Some(jet) = jet_of_key(sample.key_expr().as_str()) else {
            continue;
        };
        let payload = sample.payload().to_bytes();
        match topic {
            Topic::Measurement => dashboard.on_measurement(&jet, &payload),
            Topic::Setpoint => dashboard.on_setpoint(&jet, &payload),
            Topic::Stats => dashboard.on_stats(&jet, &payload),
            Topic::Reference | Topic::Board => {}
        }
    }
    Ok(())
}
