//! A W3C WebDriver client for the browser test: the ten commands it sends to chromedriver, as
//! JSON over HTTP with ureq.
//!
//! Written here rather than taken from a WebDriver crate because the one available
//! (fantoccini, through webdriver and hyper's client) turns on features of crates the main
//! build shares with the tests (syn's `fold`, hyper's `client`, time's `macros`): `cargo test`
//! after `launch-scripts/run.sh` then compiled Zenoh, axum and every derive macro a second
//! time. ureq without TLS changes no shared crate (docs/results.md, "Build time").

use base64::Engine as _;
use serde_json::{json, Value};

/// The key under which WebDriver returns an element reference.
const ELEMENT_KEY: &str = "element-6066-11e4-a52e-4f735466cecf";

/// A WebDriver session on a driver at `base` (`http://127.0.0.1:PORT`).
#[derive(Clone)]
pub struct Client {
    agent: ureq::Agent,
    base: String,
    session: String,
}

/// A reference to an element of the page.
pub struct Element {
    client: Client,
    id: String,
}

/// What the driver answered when a command failed: the WebDriver error code and message, or
/// why no answer came.
#[derive(Debug)]
pub struct WebDriverError(pub String);

impl std::fmt::Display for WebDriverError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// A WebDriver request: its HTTP method, with the JSON body a POST carries.
enum Request {
    Get,
    Post(Value),
    Delete,
}

impl Request {
    fn method(&self) -> &'static str {
        match self {
            Request::Get => "GET",
            Request::Post(_) => "POST",
            Request::Delete => "DELETE",
        }
    }
}

/// One command, blocking: the answer's `value`.
fn command(agent: &ureq::Agent, request: Request, url: &str) -> Result<Value, WebDriverError> {
    let method = request.method();
    let sent = match request {
        Request::Post(body) => agent.post(url).send_json(body),
        Request::Get => agent.get(url).call(),
        Request::Delete => agent.delete(url).call(),
    };
    let mut answer = sent.map_err(|e| WebDriverError(format!("{method} {url}: {e}")))?;
    let status = answer.status().as_u16();
    let value: Value = answer
        .body_mut()
        .with_config()
        .limit(64 << 20)
        .read_json()
        .map_err(|e| WebDriverError(format!("{method} {url}: answer {status}: {e}")))?;
    let value = value.get("value").cloned().unwrap_or(Value::Null);
    if status == 200 {
        Ok(value)
    } else {
        Err(WebDriverError(format!(
            "{method} {url}: {status} {}: {}",
            value["error"].as_str().unwrap_or("?"),
            value["message"].as_str().unwrap_or("")
        )))
    }
}

/// Runs a blocking command off the async runtime's workers (the nodes run on them).
async fn off_runtime(
    agent: ureq::Agent,
    request: Request,
    url: String,
) -> Result<Value, WebDriverError> {
    let what = format!("{} {url}", request.method());
    tokio::task::spawn_blocking(move || command(&agent, request, &url))
        .await
        .map_err(|e| WebDriverError(format!("{what}: {e}")))?
}

impl Client {
    /// Opens a session with `capabilities` (always matched) on the driver at `base`.
    pub async fn connect(base: &str, capabilities: Value) -> Result<Client, WebDriverError> {
        // Non-2xx answers carry WebDriver's error object: read them rather than fail on them.
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .build()
            .into();
        let value = off_runtime(
            agent.clone(),
            Request::Post(json!({ "capabilities": { "alwaysMatch": capabilities } })),
            format!("{base}/session"),
        )
        .await?;
        let session = value["sessionId"]
            .as_str()
            .ok_or_else(|| WebDriverError(format!("no sessionId in {value}")))?
            .to_owned();
        Ok(Client {
            agent,
            base: base.to_owned(),
            session,
        })
    }

    async fn send(&self, request: Request, path: &str) -> Result<Value, WebDriverError> {
        let url = format!("{}/session/{}{path}", self.base, self.session);
        off_runtime(self.agent.clone(), request, url).await
    }

    /// Loads `url` and waits for the page to load.
    pub async fn goto(&self, url: &str) -> Result<(), WebDriverError> {
        self.send(Request::Post(json!({ "url": url })), "/url")
            .await
            .map(drop)
    }

    /// The first element matching the CSS selector `css`.
    pub async fn find(&self, css: &str) -> Result<Element, WebDriverError> {
        let value = self
            .send(
                Request::Post(json!({ "using": "css selector", "value": css })),
                "/element",
            )
            .await?;
        let id = value[ELEMENT_KEY]
            .as_str()
            .ok_or_else(|| WebDriverError(format!("{css}: no element reference in {value}")))?
            .to_owned();
        Ok(Element {
            client: self.clone(),
            id,
        })
    }

    /// Runs `script` (a function body) in the page; what it returns.
    pub async fn execute(&self, script: &str) -> Result<Value, WebDriverError> {
        self.send(
            Request::Post(json!({ "script": script, "args": [] })),
            "/execute/sync",
        )
        .await
    }

    /// A screenshot of the window, PNG.
    pub async fn screenshot(&self) -> Result<Vec<u8>, WebDriverError> {
        let value = self.send(Request::Get, "/screenshot").await?;
        let encoded = value
            .as_str()
            .ok_or_else(|| WebDriverError(format!("screenshot: not a string: {value}")))?;
        base64::engine::general_purpose::STANDARD
            .decode(encoded)
            .map_err(|e| WebDriverError(format!("screenshot: {e}")))
    }

    /// Ends the session (the browser closes).
    pub async fn close(self) -> Result<(), WebDriverError> {
        self.send(Request::Delete, "").await.map(drop)
    }
}

impl Element {
    async fn send(&self, request: Request, what: &str) -> Result<Value, WebDriverError> {
        let path = format!("/element/{}/{what}", self.id);
        self.client.send(request, &path).await
    }

    /// The element's rendered text.
    pub async fn text(&self) -> Result<String, WebDriverError> {
        let value = self.send(Request::Get, "text").await?;
        value
            .as_str()
            .map(str::to_owned)
            .ok_or_else(|| WebDriverError(format!("text: not a string: {value}")))
    }

    /// Empties an input.
    pub async fn clear(&self) -> Result<(), WebDriverError> {
        self.send(Request::Post(json!({})), "clear").await.map(drop)
    }

    /// Types `text` into the element.
    pub async fn send_keys(&self, text: &str) -> Result<(), WebDriverError> {
        self.send(Request::Post(json!({ "text": text })), "value")
            .await
            .map(drop)
    }

    /// Clicks the element.
    pub async fn click(&self) -> Result<(), WebDriverError> {
        self.send(Request::Post(json!({})), "click").await.map(drop)
    }
}
