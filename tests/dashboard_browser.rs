//! The dashboard in a real browser: Debian's Chromium, headless, driven through chromedriver
//! (WebDriver). The page loads, its plots grow as measurements arrive, a reference typed on the
//! page reaches the controller, a wrong one is shown and not sent; the screenshot is kept and
//! the latency from a measurement's publication to its point on the screen is printed.
//!
//! Needs `chromium` and `chromedriver` on the PATH: `launch-scripts/install-browser.sh`
//! installs them (Debian's packages, with apt; `.ci/run` calls it). Without them the test fails
//! in CI (`CI=true`) and elsewhere does not run and says so on stderr (`support::tools`).

use crate::dashboard::{spawn_controller, spawn_dashboard, wait_for_reference_in_stats};
use crate::support::process::free_port;
use crate::support::tools;
use crate::support::webdriver::Client;
use crate::support::{session, spawn_plant, subscriber_to, tempdir, wait_for_token};
use appj::node::dashboard::feed::Jets;
use appj::node::plant::PlantSettings;
use appj_msgs::{JetId, Topic};
use std::path::Path;
use std::time::Duration;

/// chromedriver as a child process, killed when dropped.
struct Driver(std::process::Child);

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Chromium and chromedriver from the PATH, in a WebDriver session.
async fn browser(chromium: &Path, chromedriver: &Path) -> (Client, Driver) {
    let port = free_port();
    let driver = Driver(
        std::process::Command::new(chromedriver)
            .arg(format!("--port={port}"))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("start chromedriver"),
    );
    let caps = serde_json::json!({
        "goog:chromeOptions": {
            "binary": chromium,
            // Root in CI: Chromium's sandbox needs an unprivileged user.
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1280,1100"],
        }
    });
    let url = format!("http://127.0.0.1:{port}");
    // chromedriver takes a moment to listen.
    for attempt in 0.. {
        match Client::connect(&url, caps.clone()).await {
            Ok(client) => return (client, driver),
            Err(e) if attempt < 50 => {
                tracing::debug!("chromedriver not ready: {e}");
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => panic!("no WebDriver session from chromedriver: {e}"),
        }
    }
    unreachable!()
}

async fn js(client: &Client, script: &str) -> serde_json::Value {
    client
        .execute(script)
        .await
        .unwrap_or_else(|e| panic!("{script}: {e}"))
}

/// Waits until `script` returns true in the page, failing with `what` after `timeout`.
async fn wait_until(client: &Client, script: &str, timeout: Duration, what: &str) {
    let end = tokio::time::Instant::now() + timeout;
    while tokio::time::Instant::now() < end {
        if js(client, script).await.as_bool() == Some(true) {
            return;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let state = js(
        client,
        "return JSON.stringify({ live: appj.live, selected: appj.selected, jets: Object.fromEntries(Object.entries(appj.jets).map(([k, j]) => [k, { meas: j.meas.length, drawn: j.drawn, undrawn: j.undrawn.length }])), problems: document.getElementById('problems').textContent })",
    )
    .await;
    panic!("no {what} within {timeout:?}; the page: {state}");
}

async fn text_of(client: &Client, css: &str) -> String {
    client.find(css).await.unwrap().text().await.unwrap()
}

async fn type_reference(client: &Client, value: &str) {
    let input = client.find("#ref-input").await.unwrap();
    input.clear().await.unwrap();
    input.send_keys(value).await.unwrap();
    client
        .find("#ref-set")
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_in_chromium_plots_the_loop_and_sets_the_reference() {
    // Before anything starts: without the browser the test does nothing else (or, in CI, fails).
    let Some(programs) = tools::require(
        "the dashboard's browser test",
        &["chromium", "chromedriver"],
        "sudo launch-scripts/install-browser.sh",
    ) else {
        return;
    };
    let s = session(None, None).await;
    let jet = JetId::new("dash-web").unwrap();
    let (addr, dash, stop_dash) =
        spawn_dashboard(&s, Jets::One(jet.clone()), tempdir("dashboard-web")).await;
    let period = Duration::from_millis(100);
    let (ctl, stop_ctl) = spawn_controller(&s, &jet, period);
    wait_for_token(&s, &jet, "controller", Duration::from_secs(10)).await;
    let references = subscriber_to(&s, &jet, Topic::Reference).await;
    let stats = subscriber_to(&s, &jet, Topic::Stats).await;
    let (plant, stop_plant) = spawn_plant(
        &s,
        PlantSettings {
            jet: jet.clone(),
            period,
            max_samples: Some(2000),
            ..PlantSettings::default()
        },
    );

    let (client, _driver) = browser(&programs[0], &programs[1]).await;
    client.goto(&format!("http://{addr}/")).await.unwrap();
    assert_eq!(text_of(&client, "#jet-name").await, "dash-web");
    wait_until(
        &client,
        "return window.appj.drawn('dash-web') >= 10",
        Duration::from_secs(20),
        "ten measurements drawn",
    )
    .await;
    let drawn = js(&client, "return window.appj.drawn('dash-web')")
        .await
        .as_u64()
        .unwrap();
    tokio::time::sleep(Duration::from_secs(1)).await;
    let later = js(&client, "return window.appj.drawn('dash-web')")
        .await
        .as_u64()
        .unwrap();
    assert!(
        later >= drawn + 5,
        "the plots did not grow: {drawn} then {later} points in 1 s at 0.1 s"
    );
    wait_until(
        &client,
        "return document.getElementById('alive-controller').textContent === 'controller alive'",
        Duration::from_secs(5),
        "the controller shown alive",
    )
    .await;

    // A wrong reference is shown on the page and not sent.
    type_reference(&client, "60").await;
    let msg = text_of(&client, "#ref-msg").await;
    assert!(msg.contains("outside") && msg.contains("not sent"), "{msg}");
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        references.drain().next().is_none(),
        "a refused reference was published"
    );

    // A good one reaches the controller: the next statistics records carry it.
    type_reference(&client, "39.5").await;
    wait_for_reference_in_stats(
        &stats,
        39.5,
        "the reference typed on the page never reached the controller",
    )
    .await;
    wait_until(&client, "return document.getElementById('ref-msg').textContent.includes('applied by the controller')", Duration::from_secs(5), "the page confirming the reference").await;

    // The dashboard's own latency: a measurement's time of validity to its point on the screen.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let latencies: Vec<f64> =
        serde_json::from_value(js(&client, "return window.appj.latencies").await).unwrap();
    assert!(latencies.len() >= 30, "{} latencies", latencies.len());
    assert!(
        latencies.iter().all(|l| l.is_finite() && *l > -50.0),
        "clocks disagree: {latencies:?}"
    );
    let mut sorted = latencies.clone();
    sorted.sort_by(f64::total_cmp);
    let pct = |p: f64| sorted[((sorted.len() - 1) as f64 * p).round() as usize];
    println!(
        "dashboard latency, measurement published to point drawn: n {} p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        sorted.len(), pct(0.5), pct(0.99), sorted[sorted.len() - 1]
    );

    let png = client.screenshot().await.unwrap();
    assert!(png.starts_with(b"\x89PNG"), "a PNG screenshot");
    let shot = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard.png");
    std::fs::write(&shot, &png).unwrap();
    println!("screenshot: {}", shot.display());

    client.close().await.unwrap();
    let _ = stop_plant.send(());
    plant.await.unwrap().unwrap();
    let _ = stop_ctl.send(());
    ctl.await.unwrap().unwrap();
    let _ = stop_dash.send(());
    dash.await.unwrap().unwrap();
    s.close().await.unwrap();
}
