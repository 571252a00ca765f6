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

/// What every node's command line takes: which jet, and how to reach the network.
#[derive(Debug, Clone, clap::Args)]
pub struct NodeArgs {
    /// Jet id: the topics are appj/{jet}/….
    #[arg(long, default_value = appj_msgs::DEFAULT_JET)]
    pub jet: appj_msgs::JetId,
    /// How to reach the network.
    #[command(flatten)]
    pub net: NetArgs,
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
    /// The user name this node authenticates with (with a configuration that requires it,
    /// such as configs/zenoh/secure-client.json5).
    #[arg(long, value_name = "USER", requires = "zenoh_password_file")]
    pub zenoh_user: Option<String>,
    /// A file holding the password: a line `USER:PASSWORD` for the --zenoh-user (the format
    /// of the peers' dictionary, configs/zenoh/users.txt), or just the password.
    #[arg(long, value_name = "FILE", requires = "zenoh_user")]
    pub zenoh_password_file: Option<PathBuf>,
}

impl NetArgs {
    /// The Zenoh configuration for a node of `role`.
    ///
    /// Without a file: peer mode, multicast scouting off, and loopback endpoints only (see
    /// [`Role`]). With a file, its settings hold (the shipped ones set their endpoints), except
    /// that endpoints given on the command line replace the file's. `--zenoh-user` and
    /// `--zenoh-password-file` set the user-password credentials.
    pub fn to_config(&self, role: Role) -> anyhow::Result<zenoh::Config> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(super::zenoh_error)
                .with_context(|| format!("reading Zenoh configuration {}", path.display()))?,
            None => {
                let mut c = zenoh::Config::default();
                set(&mut c, "mode", "\"peer\"")?;
                set(&mut c, "scouting/multicast/enabled", "false")?;
                // Reconnect within 0.1 s when the plant (or bridge) restarts: every 0.1 s, not
                // backing off, since each node retries on its own clock.
                set(
                    &mut c,
                    "connect/retry",
                    "{period_init_ms: 100, period_max_ms: 100, period_increase_factor: 1}",
                )?;
                let (listen, connect): (&[&str], &[&str]) = match role {
                    Role::Listener => (&[DEFAULT_ENDPOINT], &[]),
                    Role::Connector => (&["tcp/127.0.0.1:0"], &[DEFAULT_ENDPOINT]),
                };
                set(&mut c, "listen/endpoints", &json_list(listen))?;
                set(&mut c, "connect/endpoints", &json_list(connect))?;
                c
            }
        };
        if !self.listen.is_empty() {
            set(&mut config, "listen/endpoints", &json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set(&mut config, "connect/endpoints", &json_list(&self.connect))?;
        }
        if let (Some(user), Some(file)) = (&self.zenoh_user, &self.zenoh_password_file) {
            let password = password_for(user, file)?;
            set(
                &mut config,
                "transport/auth/usrpwd/user",
                &json_string(user),
            )?;
            set(
                &mut config,
                "transport/auth/usrpwd/password",
                &json_string(&password),
            )?;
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
        listen: listen.to_vec(),
        connect: connect.to_vec(),
        ..NetArgs::default()
    }
    .to_config(Role::Listener)
}

/// The password of `user` in `file`: its line `user:password`, or the file's only line.
fn password_for(user: &str, file: &std::path::Path) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("reading the password file {}", file.display()))?;
    let lines: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    let found = lines
        .iter()
        .find_map(|l| {
            l.split_once(':')
                .filter(|(u, _)| *u == user)
                .map(|(_, p)| p)
        })
        .or(match lines[..] {
            [only] if !only.contains(':') => Some(only),
            _ => None,
        });
    match found {
        Some(p) if !p.is_empty() => Ok(p.to_owned()),
        _ => anyhow::bail!("{} holds no password for user {user:?}", file.display()),
    }
}

fn json_string(s: &str) -> String {
    serde_json::to_string(s).expect("strings serialise")
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> anyhow::Result<()> {
    config
        .insert_json5(key, value)
        .map_err(|e| anyhow::anyhow!("setting Zenoh option {key} = {value}: {e}"))
}

fn json_list<S: AsRef<str>>(items: &[S]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| json_string(s.as_ref())).collect();
    format!("[{}]", quoted.join(","))
}
