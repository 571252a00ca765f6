//! `appj dashboard`: a live web page of one jet or of all of them, served by this process and
//! fed from the jets' Zenoh topics through Server-Sent Events.
//!
//! Routes:
//! - `GET /`: the page (one self-contained HTML file, works without internet);
//! - `GET /events`: the event stream (a `config` event, the recent history, a `live` event,
//!   then the live events; see [`hub`] and [`feed`]);
//! - `POST /api/reference` `{"jet": "jet0", "ts_ref_c": 39.5}`: a live reference change,
//!   checked against the Ts bounds and refused while the jet's controller is absent;
//! - `POST /api/recording` `{"jet": "jet0", "action": "start" | "stop"}`: a CSV recording in
//!   the format of `appj monitor --record`.
//!
//! Refusals answer with a status (400 invalid, 409 not possible now, 500 failed) and
//! `{"error": "…"}`, which the page shows.
//!
//! The bounds the page draws are those of the [`JetSpec`] the dashboard is given (its
//! `config` event: `outputs`, `ts_max_c`, `tg_max_c` — `null` for a jet without Tg —,
//! `power_w`, `flow_slm`); a measurement's `tg_c` is `null` when the jet does not measure Tg,
//! and the page draws Tg only for a jet whose measurements carry it.

pub mod feed;
pub mod hub;

use crate::jet::JetSpec;
use crate::signals::OutputSignal;
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use feed::{Dashboard, Jets, Refusal};
use futures_util::stream::{self, Stream, StreamExt};
use std::convert::Infallible;
use std::sync::Arc;
use tokio::sync::{broadcast, watch};

/// The page: HTML, CSS and a small canvas plotter in one file. Six line plots need no charting
/// library, and a vendored one would add a download step for every new checkout.
const PAGE: &str = include_str!("page.html");

/// The routes' shared state.
#[derive(Clone)]
struct AppState {
    dashboard: Arc<Dashboard>,
    /// Turns true at shutdown, which ends every event stream (graceful shutdown waits for them).
    stopping: watch::Receiver<bool>,
}

/// Serves the dashboard of `jets`, whose outputs and limits are `spec`'s (the bounds the page
/// draws), on `session` at `listener` until `shutdown` completes; recordings go to
/// `record_dir`.
pub async fn run_dashboard(
    session: &zenoh::Session,
    listener: tokio::net::TcpListener,
    jets: Jets,
    spec: JetSpec,
    record_dir: std::path::PathBuf,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let dashboard = Arc::new(Dashboard::new(session.clone(), jets, spec, record_dir));
    let (stop_tx, stopping) = watch::channel(false);
    let feed = tokio::spawn(feed::run_feed(dashboard.clone(), {
        let mut stopping = stopping.clone();
        async move {
            let _ = stopping.wait_for(|s| *s).await;
        }
    }));
    let app = Router::new()
        .route("/", get(page))
        .route("/events", get(events))
        .route("/api/reference", post(reference))
        .route("/api/recording", post(recording))
        .with_state(AppState {
            dashboard: dashboard.clone(),
            stopping,
        });
    let served = axum::serve(listener, app)
        .with_graceful_shutdown(async move {
            shutdown.await;
            let _ = stop_tx.send(true);
        })
        .await;
    // A recording still running is closed with its last rows.
    if dashboard.recording_state().active {
        let _ = dashboard.stop_recording();
    }
    let fed = feed.await?;
    served?;
    fed
}

async fn page() -> impl IntoResponse {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        PAGE,
    )
}

/// The first event of every stream: what the page needs to draw bounds and check its inputs.
fn config_event(d: &Dashboard) -> SseEvent {
    let jet = match &d.jets {
        Jets::One(jet) => Some(jet.to_string()),
        Jets::All => None,
    };
    let spec = d.spec();
    let limits = &spec.limits;
    // Tg's bound only for a jet that measures Tg.
    let tg_max_c = spec
        .outputs
        .has(OutputSignal::Tg)
        .then_some(limits.outputs.tg_c.max);
    let body = serde_json::json!({
        "jet": jet,
        "outputs": spec.outputs,
        "ts_max_c": limits.outputs.ts_c.max,
        "tg_max_c": tg_max_c,
        "ts_ref_min_c": limits.outputs.ts_c.min,
        "ts_ref_max_c": limits.outputs.ts_c.max,
        "power_w": [limits.inputs.power_w.min, limits.inputs.power_w.max],
        "flow_slm": [limits.inputs.flow_slm.min, limits.inputs.flow_slm.max],
        "recording": d.recording_state(),
    });
    SseEvent::default().event("config").data(body.to_string())
}

fn sse(e: hub::Event) -> SseEvent {
    SseEvent::default()
        .id(e.id.to_string())
        .event(e.name)
        .data(&*e.json)
}

async fn events(
    State(s): State<AppState>,
) -> Sse<impl Stream<Item = Result<SseEvent, Infallible>>> {
    let (history, live) = s.dashboard.hub.subscribe();
    let first = std::iter::once(config_event(&s.dashboard))
        .chain(history.into_iter().map(sse))
        .chain(std::iter::once(
            SseEvent::default().event("live").data("{}"),
        ));
    let live = stream::unfold((live, s.stopping), |(mut live, mut stopping)| async move {
        let received = tokio::select! {
            _ = stopping.wait_for(|s| *s) => return None,
            received = live.recv() => received,
        };
        let event = match received {
            Ok(e) => sse(e),
            Err(broadcast::error::RecvError::Lagged(n)) => {
                let body = serde_json::json!({
                    "jet": null,
                    "message": format!("this page fell behind: {n} events were not shown"),
                });
                SseEvent::default().event("problem").data(body.to_string())
            }
            Err(broadcast::error::RecvError::Closed) => return None,
        };
        Some((event, (live, stopping)))
    });
    Sse::new(stream::iter(first).chain(live).map(Ok)).keep_alive(KeepAlive::default())
}

fn refused(r: &Refusal) -> Response {
    let status = match r {
        Refusal::Invalid(_) => StatusCode::BAD_REQUEST,
        Refusal::Conflict(_) => StatusCode::CONFLICT,
        Refusal::Failed(_) => StatusCode::INTERNAL_SERVER_ERROR,
    };
    (
        status,
        axum::Json(serde_json::json!({ "error": r.to_string() })),
    )
        .into_response()
}

/// The body of a request as `T`, or a refusal that says what is wrong with it.
///
/// Only `Content-Type: application/json` is read: a browser sends that type to another site
/// only after a CORS preflight, which this server does not answer, so a page of another
/// origin open in the operator's browser cannot post a reference (a form's text types need no
/// preflight).
fn parse<T: serde::de::DeserializeOwned>(
    headers: &axum::http::HeaderMap,
    body: &[u8],
) -> Result<T, Refusal> {
    let json = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|v| v.trim().eq_ignore_ascii_case("application/json"));
    if !json {
        return Err(Refusal::Invalid(
            "requests must be sent as Content-Type: application/json".into(),
        ));
    }
    serde_json::from_slice(body).map_err(|e| Refusal::Invalid(format!("malformed request: {e}")))
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ReferenceRequest {
    jet: String,
    ts_ref_c: f64,
}

async fn reference(
    State(s): State<AppState>,
    headers: axum::http::HeaderMap,
    body: axum::body::Bytes,
) -> Response {
    let result = match parse::<ReferenceRequest>(&headers, &body) {
        Ok(r) => s.dashboard.set_reference(&r.jet, r.ts_ref_c).await,
        Err(e) => Err(e),
    };
    match result {
        Ok(ts_ref_c) => axum::Json(serde_json::json!({ "sent": ts_ref_c })).into_response(),
        Err(e) => refused(&e),
    }
}

#[derive(serde::Deserialize)]
#[serde(rename_all = "lowercase")]
enum RecordingAction {
    Start,
    Stop,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RecordingRequest {
    jet: String,
    action: RecordingAction,
}

async fn recording(
    State(s): State<AppState>,
    headers: axum::http::HeaderMap,
    body: axum::body::Bytes,
) -> Response {
    let result = parse::<RecordingRequest>(&headers, &body).and_then(|r| match r.action {
        RecordingAction::Start => s.dashboard.start_recording(&r.jet),
        RecordingAction::Stop => s.dashboard.stop_recording(),
    });
    match result {
        Ok(state) => axum::Json(state).into_response(),
        Err(e) => refused(&e),
    }
}
