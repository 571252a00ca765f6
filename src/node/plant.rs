//! The plant node: simulates the jet, publishes a [`Measurement`] every period and applies the
//! latest valid [`appj_msgs::Setpoint`], clamped to the jet's input bounds, with a watchdog that
//! takes the jet to a safe input when the controller goes silent.
//!
//! The jet is described by its [`JetSpec`] (the plant file's `outputs` and `[limits]`; the
//! paper's jet by default): a jet that does not measure Tg publishes `tg_c: None`, never the
//! model's simulated Tg.

use super::gate::{log_outcome, SetpointCounters, SetpointGate, SetpointOutcome};
use crate::jet::JetSpec;
use crate::plant::{DistanceProfile, Inputs, MeasurementNoise, Plant, PlantModel, SAMPLE_TIME_S};
use crate::signals::OutputSignal;
use anyhow::Context;
use appj_msgs::{encode, topic_key, JetId, Measurement, RunId, Topic};
use serde::Serialize;
use std::future::Future;
use std::time::{Duration, Instant};

/// Settings of the plant node.
#[derive(Debug, Clone)]
pub struct PlantSettings {
    /// The jet this node simulates.
    pub jet: JetId,
    /// Its model (the built-in one, or a plant variant).
    pub model: PlantModel,
    /// What the jet measures and its limits (the plant file's jet keys; the paper's jet by
    /// default): the outputs published, the bounds the setpoints are clamped into and the
    /// safe input's power.
    pub jet_spec: JetSpec,
    /// The run id its measurements carry; `None` (the normal case) draws a fresh one at start,
    /// so that a restarted plant is told from the one before.
    pub run_id: Option<RunId>,
    /// Wall-clock time between measurements. The model always advances by
    /// [`PlantSettings::sample_time_s`] per measurement, so a shorter period plays a scenario
    /// faster than real time.
    pub period: Duration,
    /// Model time between measurements, s (the paper's 0.5 s).
    pub sample_time_s: f64,
    /// Tip-to-surface distance over model time.
    pub distance: DistanceProfile,
    /// Standard deviation of the measurement noise on Ts and Tg, °C (0 for none).
    pub noise_std_c: f64,
    /// Seed of the measurement noise.
    pub noise_seed: u64,
    /// Input applied from the start until the first valid setpoint; the plant starts at its
    /// steady state.
    pub initial_input: Inputs,
    /// With no valid setpoint for this long, the plant applies the safe input.
    pub watchdog: Duration,
    /// Stop after publishing this many measurements (run until shut down if `None`).
    pub max_samples: Option<u64>,
    /// Before the first measurement, wait up to this long for a subscriber to the measurement
    /// key, so that a recording starts at sequence number 0 (no wait if `None`).
    pub wait_for_subscriber: Option<Duration>,
    /// Before the first measurement, wait up to this long for the controller's liveliness
    /// token, so that the controller acts from the first sample (no wait if `None`).
    pub wait_for_controller: Option<Duration>,
}

impl Default for PlantSettings {
    fn default() -> Self {
        Self {
            jet: JetId::default(),
            model: PlantModel::default(),
            jet_spec: JetSpec::paper(),
            run_id: None,
            period: Duration::from_millis(500),
            sample_time_s: SAMPLE_TIME_S,
            distance: DistanceProfile::Constant(4.0),
            noise_std_c: 0.0,
            noise_seed: 1,
            initial_input: crate::scenario::INITIAL_INPUT,
            watchdog: Duration::from_secs(2),
            max_samples: None,
            wait_for_subscriber: None,
            wait_for_controller: None,
        }
    }
}

/// What the plant node did, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PlantCounters {
    /// Measurements produced.
    pub measurements: u64,
    /// What happened to the setpoints.
    #[serde(flatten)]
    pub setpoints: SetpointCounters,
}

/// The plant node's logic without the network: time is passed in, so tests are exact.
#[derive(Debug)]
pub struct PlantCore {
    settings: PlantSettings,
    plant: Plant,
    noise: MeasurementNoise,
    /// Samples published so far; the next measurement has this sequence number.
    next_seq: u64,
    gate: SetpointGate,
    /// What was applied over the last sample.
    applied: Inputs,
}

impl PlantCore {
    /// A plant at the steady state of the initial input, at the distance of model time 0.
    pub fn new(settings: PlantSettings, now: Instant) -> anyhow::Result<Self> {
        settings.distance.validate()?;
        anyhow::ensure!(
            settings.sample_time_s.is_finite() && settings.sample_time_s > 0.0,
            "sample time must be a positive number of seconds, got {}",
            settings.sample_time_s
        );
        let spec = &settings.jet_spec;
        super::check_jet_for_the_wire(spec)?;
        anyhow::ensure!(
            spec.limits.inputs.contains(settings.initial_input),
            "initial input {} W, {} slm is outside the jet's input bounds ({})",
            settings.initial_input.power_w,
            settings.initial_input.flow_slm,
            spec.describe()
        );
        let noise = MeasurementNoise::new(settings.noise_std_c, settings.noise_seed)
            .with_context(|| format!("noise deviation {} °C", settings.noise_std_c))?;
        let plant = Plant::new(
            &settings.model,
            settings.initial_input,
            settings.distance.at(0.0),
        )?;
        let run_id = settings.run_id.unwrap_or_else(super::new_run_id);
        Ok(Self {
            gate: SetpointGate::new(
                run_id,
                &settings.jet_spec.limits,
                settings.initial_input,
                settings.watchdog,
                now,
            ),
            applied: settings.initial_input,
            settings,
            plant,
            noise,
            next_seq: 0,
        })
    }

    /// Handles a payload received on the setpoint key at `now`.
    pub fn on_setpoint(&mut self, payload: &[u8], now: Instant) -> SetpointOutcome {
        self.gate.on_setpoint(payload, now)
    }

    /// Produces the next measurement at wall time `now`, stamped `t_valid_ns`.
    ///
    /// The first call measures the initial steady state; each later call first advances the model
    /// by one sample with the input in force (the latest setpoint, or the safe input once the
    /// watchdog has expired) at the distance of the start of the sample.
    pub fn tick(&mut self, now: Instant, t_valid_ns: u64) -> Measurement {
        if self.next_seq > 0 {
            self.gate.expire(now);
            let t_start = (self.next_seq - 1) as f64 * self.settings.sample_time_s;
            let d = self.settings.distance.at(t_start);
            self.applied = self.gate.commanded();
            self.plant
                .advance(self.applied, d, self.settings.sample_time_s)
                .expect("inputs are clamped and the profile validated");
        }
        let t_now = self.next_seq as f64 * self.settings.sample_time_s;
        let y = self.noise.measure(self.plant.outputs());
        let m = Measurement {
            jet: self.settings.jet.to_string(),
            run_id: self.gate.run_id(),
            seq: self.next_seq,
            t_valid_ns,
            ts_c: y.ts_c,
            // Only what the jet measures: a Ts-only jet's simulated Tg stays in the model.
            tg_c: self
                .settings
                .jet_spec
                .outputs
                .has(OutputSignal::Tg)
                .then_some(y.tg_c),
            distance_mm: self.settings.distance.at(t_now),
        };
        self.gate.published(m.seq);
        self.next_seq += 1;
        m
    }

    /// Applies from now on only the setpoints of `controller` (see
    /// [`SetpointGate::set_active_controller`]).
    pub fn set_active_controller(
        &mut self,
        controller: Option<appj_msgs::ControllerId>,
        now: Instant,
    ) -> Option<SetpointOutcome> {
        if controller != self.gate.active_controller() {
            tracing::info!(?controller, "active controller");
        }
        self.gate.set_active_controller(controller, now)
    }

    /// The run id of this plant's measurements.
    pub fn run_id(&self) -> RunId {
        self.gate.run_id()
    }

    /// The input applied over the last sample.
    pub fn applied(&self) -> Inputs {
        self.applied
    }

    /// The true (noise-free) plant, for recording and tests.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The counters so far.
    pub fn counters(&self) -> PlantCounters {
        PlantCounters {
            measurements: self.next_seq,
            setpoints: self.gate.counters(),
        }
    }

    /// Whether the settings' sample limit has been reached.
    pub fn finished(&self) -> bool {
        self.settings
            .max_samples
            .is_some_and(|n| self.next_seq >= n)
    }
}

/// Runs the plant node on `session` until `shutdown` completes or the sample limit is reached,
/// and returns its counters. The caller owns (and closes) the session.
pub async fn run_plant(
    session: &zenoh::Session,
    settings: PlantSettings,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<PlantCounters> {
    let jet = settings.jet.clone();
    let period = settings.period;
    let zerr = super::zenoh_error;
    let PlantSide {
        publisher,
        setpoints,
        controllers,
        token,
    } = PlantSide::declare(session, &jet).await?;
    let mut election = super::election::Election::default();
    if let Some(limit) = settings.wait_for_subscriber {
        wait_for_subscriber(&publisher, limit).await?;
    }
    if let Some(limit) = settings.wait_for_controller {
        wait_for_controller(session, &jet, limit).await?;
    }
    let describe = settings.jet_spec.describe();
    let mut core = PlantCore::new(settings, Instant::now())?;
    tracing::info!(%jet, run_id = core.run_id(), period_ms = period.as_millis() as u64, jet_spec = %describe, "plant node running");

    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = ticker.tick() => {
                let m = core.tick(Instant::now(), super::unix_now_ns());
                tracing::debug!(seq = m.seq, ts_c = m.ts_c, tg_c = ?m.tg_c, d_mm = m.distance_mm, "measurement");
                publisher.put(encode(&m)).await.map_err(zerr)?;
                if core.finished() {
                    break;
                }
            }
            sample = setpoints.recv_async() => {
                let Ok(sample) = sample else { break };
                log_outcome(&core.on_setpoint(&sample.payload().to_bytes(), Instant::now()));
            }
            sample = controllers.recv_async() => {
                let Ok(sample) = sample else { break };
                if election.observe_sample(&sample) {
                    if let Some(outcome) = core.set_active_controller(election.active_id(), Instant::now()) {
                        log_outcome(&outcome);
                    }
                }
            }
        }
    }
    if core.finished() {
        // Stay on the network one more period, so that the answer to the last measurement
        // still reaches everyone routed through this node (and is counted).
        let linger = tokio::time::sleep(period.min(Duration::from_secs(1)));
        tokio::pin!(linger);
        loop {
            tokio::select! {
                _ = &mut linger => break,
                sample = setpoints.recv_async() => {
                    let Ok(sample) = sample else { break };
                    log_outcome(&core.on_setpoint(&sample.payload().to_bytes(), Instant::now()));
                }
            }
        }
    }
    token.undeclare().await.map_err(zerr)?;
    let counters = core.counters();
    tracing::info!(?counters, "plant node stopped");
    Ok(counters)
}

/// What the plant's place on the network holds, for the plant node and the bridge alike: the
/// measurement publisher, the setpoint subscriber and the `plant` liveliness token.
pub(super) struct PlantSide<'a> {
    pub(super) publisher: zenoh::pubsub::Publisher<'a>,
    pub(super) setpoints:
        zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    /// The controllers' tickets, for the plant's view of which one is active.
    pub(super) controllers:
        zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    pub(super) token: zenoh::liveliness::LivelinessToken,
}

impl PlantSide<'_> {
    pub(super) async fn declare(session: &zenoh::Session, jet: &JetId) -> anyhow::Result<Self> {
        let zerr = super::zenoh_error;
        let publisher = session
            .declare_publisher(topic_key(jet, Topic::Measurement))
            .await
            .map_err(zerr)?;
        let setpoints = session
            .declare_subscriber(topic_key(jet, Topic::Setpoint))
            .await
            .map_err(zerr)?;
        let controllers = super::election::subscribe_tickets(session, jet).await?;
        let token = super::declare_alive(session, jet, "plant").await?;
        Ok(Self {
            publisher,
            setpoints,
            controllers,
            token,
        })
    }
}

/// Waits for a controller's ticket of `jet`, or until `limit` passes.
async fn wait_for_controller(
    session: &zenoh::Session,
    jet: &JetId,
    limit: Duration,
) -> anyhow::Result<()> {
    let tokens = super::election::subscribe_tickets(session, jet).await?;
    match tokio::time::timeout(limit, tokens.recv_async()).await {
        Ok(_) => tracing::info!("controller is alive: starting"),
        Err(_) => tracing::warn!(
            waited_ms = limit.as_millis() as u64,
            "no controller yet: starting anyway"
        ),
    }
    tokens.undeclare().await.map_err(super::zenoh_error)
}

/// Polls the publisher's matching status until someone subscribes or `limit` passes.
async fn wait_for_subscriber(
    publisher: &zenoh::pubsub::Publisher<'_>,
    limit: Duration,
) -> anyhow::Result<()> {
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        let status = publisher
            .matching_status()
            .await
            .map_err(super::zenoh_error)?;
        if status.matching() {
            return Ok(());
        }
        if tokio::time::Instant::now() >= deadline {
            tracing::warn!(
                waited_ms = limit.as_millis() as u64,
                "no subscriber to the measurements yet: starting anyway"
            );
            return Ok(());
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::steady_state;
    use appj_msgs::Setpoint;

    const RUN: RunId = 7;
    const CONTROLLER: appj_msgs::ControllerId = 11;

    fn setpoint(answers_seq: u64, p: f64, q: f64) -> Vec<u8> {
        setpoint_of_run(RUN, answers_seq, p, q)
    }

    fn setpoint_of_run(run_id: RunId, answers_seq: u64, p: f64, q: f64) -> Vec<u8> {
        setpoint_of(CONTROLLER, run_id, answers_seq, p, q)
    }

    fn setpoint_of(
        controller: appj_msgs::ControllerId,
        run_id: RunId,
        answers_seq: u64,
        p: f64,
        q: f64,
    ) -> Vec<u8> {
        encode(&Setpoint {
            seq: answers_seq,
            run_id,
            answers_seq,
            controller,
            power_w: p,
            flow_slm: q,
        })
    }

    fn core(watchdog_s: u64) -> (PlantCore, Instant) {
        let t0 = Instant::now();
        let settings = PlantSettings {
            run_id: Some(RUN),
            watchdog: Duration::from_secs(watchdog_s),
            ..PlantSettings::default()
        };
        let mut core = PlantCore::new(settings, t0).unwrap();
        core.set_active_controller(Some(CONTROLLER), t0);
        (core, t0)
    }

    #[test]
    fn first_measurement_is_the_initial_steady_state() {
        let (mut c, t0) = core(2);
        let m = c.tick(t0, 5);
        let y = steady_state(crate::scenario::INITIAL_INPUT, 4.0).unwrap();
        assert_eq!((m.seq, m.t_valid_ns, m.distance_mm), (0, 5, 4.0));
        assert!((m.ts_c - y.ts_c).abs() < 1e-9 && (m.tg_c.unwrap() - y.tg_c).abs() < 1e-9);
    }

    /// The lab jet of a calibrated variant: Ts only, 1.5–5 W.
    fn lab_spec() -> JetSpec {
        JetSpec::from_toml(
            "outputs = [\"ts_c\"]\n[limits]\npower_w = [1.5, 5.0]\nflow_slm = [1.5, 7.5]\n",
            "lab.toml",
        )
        .unwrap()
    }

    /// A Ts-only jet publishes no Tg, whatever its model simulates, and its gate clamps into
    /// its own bounds (5 W, not Table I's 8 W) and takes its own minimum power when silent.
    #[test]
    fn a_ts_only_jet_publishes_no_tg_and_is_gated_by_its_own_limits() {
        let t0 = Instant::now();
        let settings = PlantSettings {
            run_id: Some(RUN),
            watchdog: Duration::from_secs(1),
            jet_spec: lab_spec(),
            ..PlantSettings::default()
        };
        let mut c = PlantCore::new(settings, t0).unwrap();
        c.set_active_controller(Some(CONTROLLER), t0);
        let first = c.tick(t0, 0);
        assert_eq!(first.tg_c, None);
        assert!(first.ts_c.is_finite());
        // The encoded measurement carries the tag byte 0 and no Tg on the wire.
        let bytes = encode(&first);
        let back: Measurement = appj_msgs::decode(&bytes).unwrap();
        assert_eq!(back.tg_c, None);
        assert_eq!(bytes.len(), 40 + first.jet.len());
        assert_eq!(
            c.on_setpoint(&setpoint(0, 7.0, 8.0), t0),
            SetpointOutcome::Accepted {
                answers_seq: 0,
                input: Inputs {
                    power_w: 5.0,
                    flow_slm: 7.5
                },
                clamped: true
            }
        );
        for k in 1..=3 {
            let m = c.tick(t0 + Duration::from_millis(100 * k), 0);
            assert_eq!(m.tg_c, None, "sample {k} carried a Tg");
        }
        assert_eq!(c.applied().power_w, 5.0);
        c.tick(t0 + Duration::from_millis(1500), 0);
        assert_eq!(
            c.applied(),
            Inputs {
                power_w: 1.5,
                flow_slm: 7.5
            },
            "the watchdog's safe input"
        );
        // An initial input inside Table I but outside the jet's bounds is refused.
        let hot = PlantSettings {
            initial_input: Inputs {
                power_w: 6.0,
                flow_slm: 3.0,
            },
            jet_spec: lab_spec(),
            ..PlantSettings::default()
        };
        let err = PlantCore::new(hot, t0).unwrap_err().to_string();
        assert!(err.contains("outside the jet's input bounds"), "{err}");
        // A jet that measures something the measurement cannot carry is refused.
        let intensity = PlantSettings {
            jet_spec: JetSpec::from_toml("outputs = [\"ts_c\", \"intensity_au\"]\n", "i.toml")
                .unwrap(),
            ..PlantSettings::default()
        };
        let err = PlantCore::new(intensity, t0).unwrap_err().to_string();
        assert!(err.contains("intensity_au"), "{err}");
    }

    #[test]
    fn setpoints_are_clamped_and_bad_ones_refused_without_effect() {
        let (mut c, t0) = core(2);
        c.tick(t0, 0);
        let out = c.on_setpoint(&setpoint(0, 20.0, 0.2), t0);
        let clamped = Inputs {
            power_w: 8.0,
            flow_slm: 1.0,
        };
        assert_eq!(
            out,
            SetpointOutcome::Accepted {
                answers_seq: 0,
                input: clamped,
                clamped: true
            }
        );
        assert_eq!(
            c.on_setpoint(&setpoint(0, f64::NAN, 3.0), t0),
            SetpointOutcome::NonFinite
        );
        assert_eq!(
            c.on_setpoint(&setpoint(0, 3.0, f64::INFINITY), t0),
            SetpointOutcome::NonFinite
        );
        assert!(matches!(
            c.on_setpoint(b"\x01\x02garbage", t0),
            SetpointOutcome::Malformed(_)
        ));
        // Setpoints of an earlier run of this plant, or answering a measurement it has not
        // published, are refused too.
        assert_eq!(
            c.on_setpoint(&setpoint_of_run(RUN + 1, 0, 4.0, 4.0), t0),
            SetpointOutcome::OtherRun { found: RUN + 1 }
        );
        assert_eq!(
            c.on_setpoint(&setpoint(1, 4.0, 4.0), t0),
            SetpointOutcome::Unpublished { answers_seq: 1 }
        );
        // So are those of a controller that is not the active one, and every one while no
        // controller is alive.
        assert_eq!(
            c.on_setpoint(&setpoint_of(CONTROLLER + 1, RUN, 0, 4.0, 4.0), t0),
            SetpointOutcome::NotActive {
                found: CONTROLLER + 1
            }
        );
        c.set_active_controller(None, t0);
        assert_eq!(
            c.on_setpoint(&setpoint(0, 4.0, 4.0), t0),
            SetpointOutcome::NotActive { found: CONTROLLER }
        );
        // Another controller becoming active does not revive it.
        assert_eq!(c.set_active_controller(Some(CONTROLLER + 5), t0), None);
        assert_eq!(c.set_active_controller(Some(CONTROLLER), t0), None);
        c.tick(t0 + Duration::from_millis(500), 0);
        assert_eq!(c.applied(), clamped, "refused setpoints changed the input");
        // A setpoint answering an older measurement than the applied one is dropped.
        for k in 2..=5 {
            c.tick(t0 + Duration::from_millis(500 * k), 0);
        }
        c.on_setpoint(&setpoint(5, 4.0, 4.0), t0);
        assert_eq!(
            c.on_setpoint(&setpoint(4, 5.0, 5.0), t0),
            SetpointOutcome::Stale
        );
        let n = c.counters().setpoints;
        assert_eq!(
            (n.accepted, n.clamped, n.non_finite, n.malformed, n.stale),
            (2, 1, 2, 1, 1)
        );
        assert_eq!((n.other_run, n.unpublished, n.not_active), (1, 1, 2));
    }

    /// A standby that takes over answers before the plant has seen the old controller go: its
    /// answer is held back and applied once its controller is the active one.
    #[test]
    fn a_takeover_answer_that_arrives_first_is_applied_when_its_controller_becomes_active() {
        let (mut c, t0) = core(2);
        c.tick(t0, 0);
        let standby = CONTROLLER + 1;
        assert_eq!(
            c.on_setpoint(&setpoint_of(standby, RUN, 0, 5.0, 2.0), t0),
            SetpointOutcome::NotActive { found: standby }
        );
        assert_eq!(c.applied(), crate::scenario::INITIAL_INPUT);
        let input = Inputs {
            power_w: 5.0,
            flow_slm: 2.0,
        };
        assert_eq!(
            c.set_active_controller(Some(standby), t0),
            Some(SetpointOutcome::Accepted {
                answers_seq: 0,
                input,
                clamped: false
            })
        );
        c.tick(t0 + Duration::from_millis(500), 0);
        assert_eq!(c.applied(), input);
        // Held back once only.
        assert_eq!(c.set_active_controller(Some(standby), t0), None);
    }

    #[test]
    fn measurements_respond_to_setpoints() {
        let (mut c, t0) = core(100);
        let first = c.tick(t0, 0);
        c.on_setpoint(&setpoint(0, 8.0, 3.0), t0);
        let mut last = first.clone();
        for k in 1..=10 {
            last = c.tick(t0 + Duration::from_millis(500 * k), 0);
        }
        assert!(
            last.ts_c > first.ts_c + 3.0,
            "Ts {} → {}",
            first.ts_c,
            last.ts_c
        );
        assert_eq!(last.seq, 10);
    }

    #[test]
    fn watchdog_applies_minimum_power_and_recovers() {
        let (mut c, t0) = core(1);
        c.tick(t0, 0);
        c.on_setpoint(&setpoint(0, 6.0, 4.0), t0);
        c.tick(t0 + Duration::from_millis(500), 0);
        assert_eq!(c.applied().power_w, 6.0);
        c.tick(t0 + Duration::from_millis(1600), 0);
        assert_eq!(
            c.applied(),
            Inputs {
                power_w: 1.5,
                flow_slm: 4.0
            }
        );
        assert_eq!(c.counters().setpoints.watchdog_trips, 1);
        let t = t0 + Duration::from_millis(2000);
        c.on_setpoint(&setpoint(2, 5.0, 2.0), t);
        c.tick(t + Duration::from_millis(100), 0);
        assert_eq!(c.applied().power_w, 5.0);
    }

    #[test]
    fn bad_settings_are_refused() {
        let t0 = Instant::now();
        let bad = [
            PlantSettings {
                distance: DistanceProfile::Constant(-1.0),
                ..PlantSettings::default()
            },
            PlantSettings {
                noise_std_c: -0.2,
                ..PlantSettings::default()
            },
            PlantSettings {
                initial_input: Inputs {
                    power_w: 10.0,
                    flow_slm: 3.0,
                },
                ..PlantSettings::default()
            },
        ];
        for s in bad {
            assert!(PlantCore::new(s.clone(), t0).is_err(), "{s:?} accepted");
        }
    }
}
