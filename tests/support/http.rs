//! A minimal HTTP/1.0 client over a TCP stream, for the dashboard's routes: HTTP/1.0 keeps
//! the responses unchunked (the body ends with the connection), so no client library is
//! needed to read a JSON answer or a stream of Server-Sent Events.

use std::net::SocketAddr;
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

/// POSTs `body` (JSON) to `path`; returns the status code and the body of the answer.
pub async fn post_json(addr: SocketAddr, path: &str, body: &str) -> (u16, String) {
    post(addr, path, "application/json", body).await
}

/// POSTs `body` to `path` as `content_type`; returns the status code and the body of the
/// answer.
pub async fn post(addr: SocketAddr, path: &str, content_type: &str, body: &str) -> (u16, String) {
    let request = format!(
        "POST {path} HTTP/1.0\r\nHost: {addr}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    let (status, _, body) = exchange(addr, &request).await;
    (status, body)
}

/// GETs `path`; returns the status code, the headers and the body.
pub async fn get(addr: SocketAddr, path: &str) -> (u16, String, String) {
    exchange(
        addr,
        &format!("GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n"),
    )
    .await
}

/// Sends `request` and reads the whole answer: its status code, head and body.
async fn exchange(addr: SocketAddr, request: &str) -> (u16, String, String) {
    let mut stream = TcpStream::connect(addr)
        .await
        .expect("connect to the dashboard");
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut answer = String::new();
    tokio::time::timeout(Duration::from_secs(10), stream.read_to_string(&mut answer))
        .await
        .expect("an answer within 10 s")
        .unwrap();
    let (head, body) = answer.split_once("\r\n\r\n").expect("an HTTP answer");
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .expect("a status code");
    (status, head.to_owned(), body.to_owned())
}

/// An open stream of Server-Sent Events.
pub struct EventStream {
    lines: tokio::io::Lines<BufReader<TcpStream>>,
}

/// One Server-Sent Event: its name and data.
#[derive(Debug, Clone)]
pub struct SseEvent {
    /// The `event:` field.
    pub name: String,
    /// The `data:` field.
    pub data: String,
}

impl EventStream {
    /// Opens `GET path` as an event stream.
    pub async fn open(addr: SocketAddr, path: &str) -> Self {
        let mut stream = TcpStream::connect(addr)
            .await
            .expect("connect to the dashboard");
        let request =
            format!("GET {path} HTTP/1.0\r\nHost: {addr}\r\nAccept: text/event-stream\r\n\r\n");
        stream.write_all(request.as_bytes()).await.unwrap();
        let mut lines = BufReader::new(stream).lines();
        // The head, up to its blank line.
        let status = lines.next_line().await.unwrap().expect("a status line");
        assert!(status.contains(" 200 "), "{status}");
        while let Some(line) = lines.next_line().await.unwrap() {
            if line.is_empty() {
                break;
            }
        }
        Self { lines }
    }

    /// The next event, failing the test if none comes within `timeout`.
    pub async fn next(&mut self, timeout: Duration) -> SseEvent {
        tokio::time::timeout(timeout, async {
            let (mut name, mut data) = (String::new(), String::new());
            loop {
                let line = self
                    .lines
                    .next_line()
                    .await
                    .unwrap()
                    .expect("the stream ended");
                if line.is_empty() {
                    if !name.is_empty() || !data.is_empty() {
                        return SseEvent { name, data };
                    }
                } else if let Some(v) = line.strip_prefix("event:") {
                    name = v.trim().to_owned();
                } else if let Some(v) = line.strip_prefix("data:") {
                    data.push_str(v.trim_start());
                }
            }
        })
        .await
        .expect("an event within the timeout")
    }

    /// The next event called `name`, skipping others, within `timeout`.
    pub async fn next_named(&mut self, name: &str, timeout: Duration) -> SseEvent {
        let end = tokio::time::Instant::now() + timeout;
        loop {
            let left = end.saturating_duration_since(tokio::time::Instant::now());
            let e = self.next(left).await;
            if e.name == name {
                return e;
            }
        }
    }
}
