//! The plant node: simulates the jet, publishes a [`Measurement`] every period and applies the
//! latest valid [`Setpoint`], clamped to the input bounds, with a watchdog that takes the jet to
//! a safe input when the controller goes silent.

use crate::limits::INPUT_BOUNDS;
use crate::plant::{DistanceProfile, Inputs, MeasurementNoise, Plant, SAMPLE_TIME_S};
use anyhow::Context;
use appj_msgs::{alive_key, decode, encode, topic_key, JetId, Measurement, Setpoint, Topic};
use serde::Serialize;
use std::future::Future;
use std::time::{Duration, Instant};

/// Settings of the plant node.
#[derive(Debug, Clone)]
pub struct PlantSettings {
    /// The jet this node simulates.
    pub jet: JetId,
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
}

impl Default for PlantSettings {
    fn default() -> Self {
        Self {
            jet: JetId::default(),
            period: Duration::from_millis(500),
            sample_time_s: SAMPLE_TIME_S,
            distance: DistanceProfile::Constant(4.0),
            noise_std_c: 0.0,
            noise_seed: 1,
            initial_input: crate::scenario::INITIAL_INPUT,
            watchdog: Duration::from_secs(2),
            max_samples: None,
            wait_for_subscriber: None,
        }
    }
}

/// The safe input the watchdog applies: minimum power, the flow left as it was.
pub fn safe_input(current: Inputs) -> Inputs {
    Inputs {
        power_w: INPUT_BOUNDS.power_w.min,
        flow_slm: current.flow_slm,
    }
}

/// What the plant node did, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PlantCounters {
    /// Measurements produced.
    pub measurements: u64,
    /// Setpoints accepted (possibly after clamping).
    pub setpoints_accepted: u64,
    /// Accepted setpoints that had to be clamped into the input bounds.
    pub setpoints_clamped: u64,
    /// Setpoints refused for a NaN or infinite value.
    pub setpoints_non_finite: u64,
    /// Payloads on the setpoint key that did not decode.
    pub setpoints_malformed: u64,
    /// Setpoints answering an older measurement than one already applied (late or duplicate).
    pub setpoints_stale: u64,
    /// Times the watchdog took the jet to the safe input.
    pub watchdog_trips: u64,
}

/// What happened to one setpoint payload.
#[derive(Debug, Clone, PartialEq)]
pub enum SetpointOutcome {
    /// Accepted as the input to apply; `clamped` if it was moved into the bounds.
    Accepted {
        /// The input that will be applied.
        input: Inputs,
        /// Whether clamping changed it.
        clamped: bool,
    },
    /// Refused: a NaN or infinite value.
    NonFinite,
    /// Refused: answers an older measurement than one already applied.
    Stale,
    /// Refused: the bytes are not a setpoint.
    Malformed(String),
}

/// The plant node's logic without the network: time is passed in, so tests are exact.
#[derive(Debug)]
pub struct PlantCore {
    settings: PlantSettings,
    plant: Plant,
    noise: MeasurementNoise,
    /// Samples published so far; the next measurement has this sequence number.
    next_seq: u64,
    /// The latest accepted setpoint's input (or the initial input).
    commanded: Inputs,
    /// What was applied over the last sample.
    applied: Inputs,
    last_answered_seq: Option<u64>,
    last_valid_setpoint: Instant,
    watchdog_tripped: bool,
    counters: PlantCounters,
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
        anyhow::ensure!(
            INPUT_BOUNDS.contains(settings.initial_input),
            "initial input {:?} is outside the input bounds",
            settings.initial_input
        );
        let noise = MeasurementNoise::new(settings.noise_std_c, settings.noise_seed)
            .with_context(|| format!("noise deviation {} °C", settings.noise_std_c))?;
        let plant = Plant::at_steady_state(settings.initial_input, settings.distance.at(0.0))?;
        Ok(Self {
            commanded: settings.initial_input,
            applied: settings.initial_input,
            settings,
            plant,
            noise,
            next_seq: 0,
            last_answered_seq: None,
            last_valid_setpoint: now,
            watchdog_tripped: false,
            counters: PlantCounters::default(),
        })
    }

    /// Handles a payload received on the setpoint key at `now`.
    pub fn on_setpoint(&mut self, payload: &[u8], now: Instant) -> SetpointOutcome {
        let sp = match decode::<Setpoint>(payload) {
            Ok(sp) => sp,
            Err(e) => {
                self.counters.setpoints_malformed += 1;
                return SetpointOutcome::Malformed(e.to_string());
            }
        };
        if !(sp.power_w.is_finite() && sp.flow_slm.is_finite()) {
            self.counters.setpoints_non_finite += 1;
            return SetpointOutcome::NonFinite;
        }
        if self
            .last_answered_seq
            .is_some_and(|last| sp.answers_seq < last)
        {
            self.counters.setpoints_stale += 1;
            return SetpointOutcome::Stale;
        }
        let wanted = Inputs {
            power_w: sp.power_w,
            flow_slm: sp.flow_slm,
        };
        let input = INPUT_BOUNDS.clamp(wanted);
        let clamped = input != wanted;
        self.counters.setpoints_accepted += 1;
        self.counters.setpoints_clamped += u64::from(clamped);
        self.last_answered_seq = Some(sp.answers_seq);
        self.last_valid_setpoint = now;
        self.watchdog_tripped = false;
        self.commanded = input;
        SetpointOutcome::Accepted { input, clamped }
    }

    /// Produces the next measurement at wall time `now`, stamped `t_valid_ns`.
    ///
    /// The first call measures the initial steady state; each later call first advances the model
    /// by one sample with the input in force (the latest setpoint, or the safe input once the
    /// watchdog has expired) at the distance of the start of the sample.
    pub fn tick(&mut self, now: Instant, t_valid_ns: u64) -> Measurement {
        if self.next_seq > 0 {
            let silent = now.saturating_duration_since(self.last_valid_setpoint);
            if silent > self.settings.watchdog {
                if !self.watchdog_tripped {
                    self.watchdog_tripped = true;
                    self.counters.watchdog_trips += 1;
                    tracing::warn!(
                        silent_ms = silent.as_millis() as u64,
                        "no valid setpoint within the watchdog time: applying the safe input"
                    );
                }
                self.commanded = safe_input(self.commanded);
            }
            let t_start = (self.next_seq - 1) as f64 * self.settings.sample_time_s;
            let d = self.settings.distance.at(t_start);
            self.applied = self.commanded;
            self.plant
                .advance(self.applied, d, self.settings.sample_time_s)
                .expect("inputs are clamped and the profile validated");
        }
        let t_now = self.next_seq as f64 * self.settings.sample_time_s;
        let y = self.noise.measure(self.plant.outputs());
        let m = Measurement {
            jet: self.settings.jet.to_string(),
            seq: self.next_seq,
            t_valid_ns,
            ts_c: y.ts_c,
            tg_c: y.tg_c,
            distance_mm: self.settings.distance.at(t_now),
        };
        self.next_seq += 1;
        self.counters.measurements += 1;
        m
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
        self.counters
    }

    /// Whether the settings' sample limit has been reached.
    pub fn finished(&self) -> bool {
        self.settings
            .max_samples
            .is_some_and(|n| self.counters.measurements >= n)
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
    let publisher = session
        .declare_publisher(topic_key(&jet, Topic::Measurement))
        .await
        .map_err(zerr)?;
    let setpoints = session
        .declare_subscriber(topic_key(&jet, Topic::Setpoint))
        .await
        .map_err(zerr)?;
    let token = session
        .liveliness()
        .declare_token(alive_key(&jet, "plant"))
        .await
        .map_err(zerr)?;
    if let Some(limit) = settings.wait_for_subscriber {
        wait_for_subscriber(&publisher, limit).await?;
    }
    let mut core = PlantCore::new(settings, Instant::now())?;
    tracing::info!(%jet, period_ms = period.as_millis() as u64, "plant node running");

    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = ticker.tick() => {
                let m = core.tick(Instant::now(), super::unix_now_ns());
                tracing::debug!(seq = m.seq, ts_c = m.ts_c, tg_c = m.tg_c, d_mm = m.distance_mm, "measurement");
                publisher.put(encode(&m)).await.map_err(zerr)?;
                if core.finished() {
                    break;
                }
            }
            sample = setpoints.recv_async() => {
                let Ok(sample) = sample else { break };
                match core.on_setpoint(&sample.payload().to_bytes(), Instant::now()) {
                    SetpointOutcome::Accepted { clamped: true, input } => {
                        tracing::warn!(?input, "setpoint outside the input bounds: clamped");
                    }
                    SetpointOutcome::Accepted { .. } => {}
                    SetpointOutcome::NonFinite => tracing::warn!("setpoint with NaN or infinity refused"),
                    SetpointOutcome::Stale => tracing::debug!("late or duplicate setpoint dropped"),
                    SetpointOutcome::Malformed(e) => tracing::warn!(error = %e, "malformed setpoint refused"),
                }
            }
        }
    }
    token.undeclare().await.map_err(zerr)?;
    let counters = core.counters();
    tracing::info!(?counters, "plant node stopped");
    Ok(counters)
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

    fn setpoint(answers_seq: u64, p: f64, q: f64) -> Vec<u8> {
        encode(&Setpoint {
            seq: answers_seq,
            answers_seq,
            power_w: p,
            flow_slm: q,
        })
    }

    fn core(watchdog_s: u64) -> (PlantCore, Instant) {
        let t0 = Instant::now();
        let settings = PlantSettings {
            watchdog: Duration::from_secs(watchdog_s),
            ..PlantSettings::default()
        };
        (PlantCore::new(settings, t0).unwrap(), t0)
    }

    #[test]
    fn first_measurement_is_the_initial_steady_state() {
        let (mut c, t0) = core(2);
        let m = c.tick(t0, 5);
        let y = steady_state(crate::scenario::INITIAL_INPUT, 4.0).unwrap();
        assert_eq!((m.seq, m.t_valid_ns, m.distance_mm), (0, 5, 4.0));
        assert!((m.ts_c - y.ts_c).abs() < 1e-9 && (m.tg_c - y.tg_c).abs() < 1e-9);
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
                input: clamped,
                clamped: true
            }
        );
        assert_eq!(
            c.on_setpoint(&setpoint(1, f64::NAN, 3.0), t0),
            SetpointOutcome::NonFinite
        );
        assert_eq!(
            c.on_setpoint(&setpoint(1, 3.0, f64::INFINITY), t0),
            SetpointOutcome::NonFinite
        );
        assert!(matches!(
            c.on_setpoint(b"\x01\x02garbage", t0),
            SetpointOutcome::Malformed(_)
        ));
        c.tick(t0 + Duration::from_millis(500), 0);
        assert_eq!(c.applied(), clamped, "refused setpoints changed the input");
        // A setpoint answering an older measurement than the applied one is dropped.
        c.on_setpoint(&setpoint(5, 4.0, 4.0), t0);
        assert_eq!(
            c.on_setpoint(&setpoint(4, 5.0, 5.0), t0),
            SetpointOutcome::Stale
        );
        let n = c.counters();
        assert_eq!(
            (
                n.setpoints_accepted,
                n.setpoints_clamped,
                n.setpoints_non_finite,
                n.setpoints_malformed,
                n.setpoints_stale
            ),
            (2, 1, 2, 1, 1)
        );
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
        assert_eq!(c.counters().watchdog_trips, 1);
        let t = t0 + Duration::from_millis(2000);
        c.on_setpoint(&setpoint(3, 5.0, 2.0), t);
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
