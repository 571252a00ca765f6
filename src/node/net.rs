//! The Zenoh side shared by every node: command-line network options, the loopback-only default
//! configuration, and opening a session.

use anyhow::Context;
use std::path::PathBuf;

/// The endpoint the plant node (or a bridge) listens on and everyone else connects to.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// What a node does on the network when no endpoints are given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Listens on [`DEFAULT_ENDPOINT`]: the plant node or a bridge.
    Listener,
    /// Connects to [`DEFAULT_ENDPOINT`] and listens on a free loopback port, so that peers can
    /// reach each other: the controller, the monitor.
    Connector,
}

/// Network options every node takes (flattened into each command line).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct NetArgs {
    /// A Zenoh configuration file (JSON5) to start from instead of the loopback-only default.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoint to listen on, such as tcp/127.0.0.1:7447 (repeatable; replaces the default).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Endpoint to connect to, such as tcp/127.0.0.1:7447 (repeatable; replaces the default).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
}

impl NetArgs {
    /// The Zenoh configuration for a node of `role`.
    ///
    /// Without a file: peer mode, multicast scouting off, and loopback endpoints only (see
    /// [`Role`]). With a file, only the endpoints given on the command line are overridden.
    pub fn to_config(&self, role: Role) -> anyhow::Result<zenoh::Config> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(super::zenoh_error)
                .with_context(|| format!("reading Zenoh configuration {}", path.display()))?,
            None => {
                let mut c = zenoh::Config::default();
                set(&mut c, "mode", "\"peer\"")?;
                set(&mut c, "scouting/multicast/enabled", "false")?;
                let (listen, connect): (&[&str], &[&str]) = match role {
                    Role::Listener => (&[DEFAULT_ENDPOINT], &[]),
                    Role::Connector => (&["tcp/127.0.0.1:0"], &[DEFAULT_ENDPOINT]),
                };
                set(&mut c, "listen/endpoints", &json_list(listen))?;
                set(&mut c, "connect/endpoints", &json_list(connect))?;
                // Reconnect quickly when the plant (or bridge) restarts.
                set(
                    &mut c,
                    "connect/retry",
                    "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}",
                )?;
                c
            }
        };
        if !self.listen.is_empty() {
            set(&mut config, "listen/endpoints", &json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set(&mut config, "connect/endpoints", &json_list(&self.connect))?;
        }
        Ok(config)
    }

    /// Opens a Zenoh session for a node of `role`.
    pub async fn open(&self, role: Role) -> anyhow::Result<zenoh::Session> {
        let config = self.to_config(role)?;
        zenoh::open(config)
            .await
            .map_err(super::zenoh_error)
            .context("opening the Zenoh session (is the endpoint already in use?)")
    }
}

/// A loopback-only peer configuration listening on `listen` and connecting to `connect`: the
/// building block of in-process tests.
pub fn loopback_config(listen: &[String], connect: &[String]) -> anyhow::Result<zenoh::Config> {
    NetArgs {
        zenoh_config: None,
        listen: listen.to_vec(),
        connect: connect.to_vec(),
    }
    .to_config(Role::Listener)
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> anyhow::Result<()> {
    config
        .insert_json5(key, value)
        .map_err(|e| anyhow::anyhow!("setting Zenoh option {key} = {value}: {e}"))
}

fn json_list<S: AsRef<str>>(items: &[S]) -> String {
    let quoted: Vec<String> = items
        .iter()
        .map(|s| serde_json::to_string(s.as_ref()).expect("strings serialise"))
        .collect();
    format!("[{}]", quoted.join(","))
}
