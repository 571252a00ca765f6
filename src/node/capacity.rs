//! `appj capacity`: how many jets one controller process on one core sustains.
//!
//! For each fleet size N the command starts one `controller-node` process for N jets
//! (`--also-jet`), pinned to one CPU with `taskset`, and plays N plants itself on another CPU:
//! their samples spread evenly over the period (independent jets are not in phase), each
//! answered setpoint applied. The latency of a step is measured where it matters, at the plant:
//! from the measurement's publication to the arrival of the setpoint that answers it, so that
//! the time a measurement waits while the process serves other jets counts. A sample not
//! answered within the period is a deadline miss.

use crate::node::plant::{PlantCore, PlantSettings};
use appj_msgs::{decode, encode, topic_key, JetId, Setpoint, Topic};
use hdrhistogram::Histogram;
use std::collections::HashMap;
use std::path::Path;
use std::time::{Duration, Instant};

/// One fleet size's figures.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CapacityRow {
    /// Jets served by the one controller process.
    pub jets: usize,
    /// Samples measured after the warm-up, all jets together.
    pub samples: u64,
    /// Of them, answered within the period.
    pub answered_in_time: u64,
    /// Measurement published → setpoint received, ms.
    pub latency_p50_ms: f64,
    /// See `latency_p50_ms`.
    pub latency_p99_ms: f64,
    /// See `latency_p50_ms`.
    pub latency_max_ms: f64,
    /// Samples answered late or not at all.
    pub deadline_misses: u64,
}

impl CapacityRow {
    /// Whether this size meets the targets: p99 < 10 ms and no deadline miss.
    pub fn sustained(&self) -> bool {
        self.latency_p99_ms < 10.0 && self.deadline_misses == 0
    }
}

/// The benchmark's settings.
#[derive(Debug, Clone)]
pub struct CapacitySettings {
    /// The controller-node binary.
    pub controller_node: std::path::PathBuf,
    /// The CPU the controller process is pinned to; the plants run on the others.
    pub cpu: usize,
    /// The period, s of wall time per sample.
    pub period: Duration,
    /// Samples per jet, the first `warm_up` of them not counted.
    pub samples: u64,
    /// Samples per jet not counted at the start (the window fills, the first plans).
    pub warm_up: u64,
    /// A free TCP port on loopback for the benchmark's session.
    pub port: u16,
}

/// The jets of a fleet of `n`.
fn jets(n: usize) -> Vec<JetId> {
    (0..n)
        .map(|i| JetId::new(&format!("cap-{i}")).expect("a valid jet id"))
        .collect()
}

/// Runs one fleet size: starts the controller process, plays the plants, stops it.
pub async fn measure(settings: &CapacitySettings, n: usize) -> anyhow::Result<CapacityRow> {
    use anyhow::Context;
    let ep = format!("tcp/127.0.0.1:{}", settings.port);
    let config = crate::node::net::loopback_config(std::slice::from_ref(&ep), &[])?;
    let session = zenoh::open(config).await.map_err(super::zenoh_error)?;
    let jets = jets(n);
    let mut command = tokio::process::Command::new("taskset");
    command
        .arg("-c")
        .arg(settings.cpu.to_string())
        .arg(&settings.controller_node)
        .args(["run", "--jet", jets[0].as_str()]);
    for jet in &jets[1..] {
        command.args(["--also-jet", jet.as_str()]);
    }
    command
        .args(["--period", &settings.period.as_secs_f64().to_string()])
        .args(["--connect", &ep, "--reference", "38"])
        .env("RUST_LOG", "warn")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .kill_on_drop(true);
    let mut child = command
        .spawn()
        .with_context(|| format!("starting {}", settings.controller_node.display()))?;

    // Ready when every jet's controller ticket is seen.
    let tickets = session
        .liveliness()
        .declare_subscriber("appj/*/alive/controller/*")
        .history(true)
        .await
        .map_err(super::zenoh_error)?;
    let mut active: HashMap<String, appj_msgs::ControllerId> = HashMap::new();
    let limit = tokio::time::Instant::now() + Duration::from_secs(120);
    while active.len() < n {
        let sample = tokio::time::timeout_at(limit, tickets.recv_async())
            .await
            .context("the controller process did not declare its jets within 120 s")?
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let key = sample.key_expr().as_str();
        if let (Some(ticket), Some(jet)) = (
            appj_msgs::ControllerTicket::from_key(key),
            key.strip_prefix("appj/").and_then(|k| k.split('/').next()),
        ) {
            active.insert(jet.to_owned(), ticket.id);
        }
    }

    let now = Instant::now();
    let mut plants = Vec::with_capacity(n);
    let mut publishers = Vec::with_capacity(n);
    for jet in &jets {
        let plant = PlantSettings {
            jet: jet.clone(),
            period: settings.period,
            watchdog: Duration::from_secs(3600),
            ..PlantSettings::default()
        };
        let mut core = PlantCore::new(plant, now)?;
        // The only controller of each jet is its active one.
        let _ = core.set_active_controller(active.get(jet.as_str()).copied(), now);
        plants.push(core);
        publishers.push(
            session
                .declare_publisher(topic_key(jet, Topic::Measurement))
                .await
                .map_err(super::zenoh_error)?,
        );
    }
    let index: HashMap<String, usize> = jets
        .iter()
        .enumerate()
        .map(|(i, j)| (topic_key(j, Topic::Setpoint), i))
        .collect();
    let setpoints = session
        .declare_subscriber("appj/*/setpoint")
        .await
        .map_err(super::zenoh_error)?;
    // The controllers answer the plants' sample k of jet i at (k n + i) period / n.
    let slot = settings.period / n as u32;
    let mut published: Vec<Vec<Option<Instant>>> = vec![vec![None; settings.samples as usize]; n];
    let mut answered: Vec<Vec<Option<Duration>>> = vec![vec![None; settings.samples as usize]; n];
    let mut ticker = tokio::time::interval(slot);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let total = settings.samples * n as u64;
    let mut tick = 0u64;
    let end_grace = tokio::time::sleep(Duration::from_secs(3600));
    tokio::pin!(end_grace);
    loop {
        tokio::select! {
            _ = ticker.tick(), if tick < total => {
                let i = (tick % n as u64) as usize;
                let m = plants[i].tick(Instant::now(), super::unix_now_ns());
                publishers[i].put(encode(&m)).await.map_err(super::zenoh_error)?;
                published[i][m.seq as usize] = Some(Instant::now());
                tick += 1;
                if tick == total {
                    end_grace.as_mut().reset(tokio::time::Instant::now() + settings.period);
                }
            }
            s = setpoints.recv_async() => {
                let Ok(s) = s else { break };
                let arrived = Instant::now();
                let Some(&i) = index.get(s.key_expr().as_str()) else { continue };
                let payload = s.payload().to_bytes();
                plants[i].on_setpoint(&payload, arrived);
                let Ok(sp) = decode::<Setpoint>(&payload) else { continue };
                let k = sp.answers_seq as usize;
                if let (Some(Some(sent)), Some(slot)) = (published[i].get(k), answered[i].get_mut(k)) {
                    slot.get_or_insert(arrived.duration_since(*sent));
                }
            }
            _ = &mut end_grace => break,
        }
    }
    child.start_kill().ok();
    let _ = child.wait().await;
    session.close().await.map_err(super::zenoh_error)?;

    let mut histogram = Histogram::<u64>::new_with_bounds(1, 60_000_000, 3)?;
    let (mut samples, mut in_time, mut misses) = (0, 0, 0);
    for jet in &answered {
        for latency in jet.iter().skip(settings.warm_up as usize) {
            samples += 1;
            match latency {
                Some(l) if *l <= settings.period => {
                    in_time += 1;
                    histogram.record((l.as_micros() as u64).max(1))?;
                }
                _ => misses += 1,
            }
        }
    }
    let ms = |us: u64| us as f64 / 1000.0;
    Ok(CapacityRow {
        jets: n,
        samples,
        answered_in_time: in_time,
        latency_p50_ms: ms(histogram.value_at_quantile(0.5)),
        latency_p99_ms: ms(histogram.value_at_quantile(0.99)),
        latency_max_ms: ms(histogram.max()),
        deadline_misses: misses,
    })
}

/// The markdown table of `rows`.
pub fn table(rows: &[CapacityRow]) -> String {
    let mut out = String::from(
        "| jets | samples | answered in time | latency p50 ms | p99 ms | max ms | deadline misses | sustained |\n|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out += &format!(
            "| {} | {} | {} | {:.2} | {:.2} | {:.2} | {} | {} |\n",
            r.jets,
            r.samples,
            r.answered_in_time,
            r.latency_p50_ms,
            r.latency_p99_ms,
            r.latency_max_ms,
            r.deadline_misses,
            if r.sustained() { "yes" } else { "no" }
        );
    }
    out
}

/// The controller-node binary next to the running executable (both are built into one target
/// directory).
pub fn controller_node_beside(exe: &Path) -> std::path::PathBuf {
    exe.with_file_name("controller-node")
}
