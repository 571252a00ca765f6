//! `appj router`: a Zenoh router of the project's own, for a fleet of jets on several hosts.
//!
//! It is Zenoh's own router (a session in `router` mode, the engine `zenohd` runs), started
//! from a configuration file, so that authentication and the access-control rules live on it
//! and every plant, controller and monitor node is its client. Nothing here relays a message:
//! the session routes. A small command rather than `zenohd` because `zenohd` (its plugins, its
//! REST and admin space) is a build of its own on these machines, and this one is already built.

use std::future::Future;

/// Why a router configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum RouterError {
    /// The configuration is not for a router.
    #[error("the configuration's mode is {0}, not \"router\": a client or peer configuration would not route for the fleet")]
    NotARouter(String),
    /// The configuration listens nowhere, so no node could reach the router.
    #[error("the configuration listens on no endpoint: give listen/endpoints (or --listen)")]
    ListensNowhere,
}

/// Checks that `config` makes a router that can be reached.
pub fn check_router_config(config: &zenoh::Config) -> Result<(), RouterError> {
    let mode = config
        .get_json("mode")
        .unwrap_or_else(|_| "\"peer\"".into());
    if mode.trim_matches('"') != "router" {
        return Err(RouterError::NotARouter(mode));
    }
    let listen = config
        .get_json("listen/endpoints")
        .unwrap_or_else(|_| "[]".into());
    if listen.contains("router") {
        // Per-mode endpoints: `{ router: [...], peer: [...] }`.
        if listen.contains("\"router\":[]") {
            return Err(RouterError::ListensNowhere);
        }
    } else if serde_json::from_str::<Vec<String>>(&listen).is_ok_and(|v| v.is_empty()) {
        return Err(RouterError::ListensNowhere);
    }
    Ok(())
}

/// Runs a router from `config` until `shutdown` completes; logs where it listens.
pub async fn run_router(
    config: zenoh::Config,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    check_router_config(&config)?;
    let listen = config.get_json("listen/endpoints").unwrap_or_default();
    let session = zenoh::open(config)
        .await
        .map_err(super::zenoh_error)
        .map_err(|e| e.context("opening the router (is the endpoint already in use?)"))?;
    tracing::info!(zid = %session.zid(), %listen, "router running");
    shutdown.await;
    session.close().await.map_err(super::zenoh_error)?;
    tracing::info!("router stopped");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(json5: &str) -> zenoh::Config {
        zenoh::Config::from_json5(json5).unwrap()
    }

    #[test]
    fn only_a_reachable_router_configuration_is_accepted() {
        let router = config(r#"{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:0"] } }"#);
        assert!(check_router_config(&router).is_ok());
        let client = config(r#"{ mode: "client", listen: { endpoints: ["tcp/127.0.0.1:0"] } }"#);
        assert!(matches!(
            check_router_config(&client),
            Err(RouterError::NotARouter(_))
        ));
        let deaf = config(r#"{ mode: "router", listen: { endpoints: [] } }"#);
        assert!(matches!(
            check_router_config(&deaf),
            Err(RouterError::ListensNowhere)
        ));
    }
}
