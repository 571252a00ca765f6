//! The controller node: receives measurements, keeps the past window, runs a predictive
//! controller and publishes a setpoint answering each measurement, with one statistics record
//! per step on the timing topic.
//!
//! The window is only ever fed valid, consecutive samples of one plant run: a gap in the
//! sequence, a stale measurement or a NaN / implausible value resets it (and is counted);
//! duplicates, out-of-order samples and samples of an earlier run are dropped. A measurement of
//! a new run (a plant or bridge that restarted) starts the node afresh: a new window, the
//! reference schedule from its start, the controller's online state forgotten. While the window
//! fills (T_ini samples after a start or a reset) the node holds its last input, so that every
//! pair in the window has a known input.
//!
//! Several controller nodes may serve one jet (hot standby, see [`super::election`]): the
//! active one answers; a standby answers nothing but keeps its window warm from the
//! measurements and the active controller's setpoints, and takes over once the active
//! controller's ticket goes. In place of another controller it never answers a measurement it
//! read before taking over, nor one that arrives within a moment of it: the old
//! controller may have answered it (its answer can reach the plant and be lost on the way to
//! the standby when it dies between the two sends, or still be in flight), and the plant's gate
//! would apply a second answer to the same measurement. The plant holds its input meanwhile,
//! so the first answer of the new controller is one period later at most.

use crate::control::{Controller, Objective, PastWindow, StepRequest, StepStatus};
use crate::limits::INPUT_BOUNDS;
use crate::plant::{Inputs, Outputs, SAMPLE_TIME_S};
use crate::scenario;
use appj_msgs::{
    decode, encode, topic_key, ControllerStats, ControllerTicket, JetId, Measurement,
    ReferenceChange, RunId, Setpoint, Topic, STATS_SCHEMA_VERSION,
};
use hdrhistogram::Histogram;
use std::collections::VecDeque;
use std::future::Future;
use std::time::{Duration, Instant};

pub use crate::scenario::{check_reference_c, Reference, REFERENCE_RANGE_C};

/// Settings of the controller node.
#[derive(Debug, Clone)]
pub struct ControllerSettings {
    /// The jet.
    pub jet: JetId,
    /// The period of the measurements: a step that does not publish within it is a deadline
    /// miss.
    pub period: Duration,
    /// A measurement delivered later than this (beyond the fastest recent delivery, so that
    /// the publisher's clock need not agree with ours) is stale.
    pub max_age: Duration,
    /// The Ts reference until a live change.
    pub reference: Reference,
    /// The input held while the window fills.
    pub hold_input: Inputs,
    /// This controller's place among the jet's controllers, and the id in its setpoints.
    pub ticket: ControllerTicket,
}

impl Default for ControllerSettings {
    fn default() -> Self {
        Self {
            jet: JetId::default(),
            period: Duration::from_millis(500),
            max_age: Duration::from_millis(1000),
            reference: Reference::Tracking,
            hold_input: scenario::INITIAL_INPUT,
            ticket: super::election::new_ticket(),
        }
    }
}

/// What the node counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ControllerCounters {
    /// Measurements that reached the solver's window.
    pub accepted: u64,
    /// Window resets (gap, stale or invalid measurement).
    pub resets: u64,
    /// Gaps in the sequence numbers.
    pub gaps: u64,
    /// Stale measurements.
    pub stale: u64,
    /// Jumps of the publisher's clock (its time of validity moved unlike its arrival).
    pub clock_jumps: u64,
    /// NaN or implausible measurements.
    pub invalid: u64,
    /// Duplicates, out-of-order samples and samples of an earlier plant run, dropped.
    pub dropped: u64,
    /// Plant runs the node has followed: 1 after the first measurement, +1 for each restart of
    /// the plant node or bridge.
    pub plant_runs: u64,
    /// Payloads that did not decode.
    pub malformed: u64,
    /// Steps whose solve failed and used the fallback input.
    pub fallbacks: u64,
    /// Steps that did not publish within the period.
    pub deadline_misses: u64,
    /// Live reference changes applied.
    pub references_applied: u64,
    /// Live reference changes refused (malformed or out of range).
    pub references_refused: u64,
    /// Times this node became the jet's active controller.
    pub takeovers: u64,
}

/// The answer to one measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct StepReply {
    /// The setpoint to publish.
    pub setpoint: Setpoint,
    /// How the step ended (`Waiting` while the window fills).
    pub status: StepStatus,
    /// Solver iterations.
    pub iterations: u32,
    /// Time in the solver.
    pub solve_time: Duration,
    /// The Ts reference of the first predicted sample, °C.
    pub ts_ref_c: f64,
}

/// Plausible ranges of the measured signals: values outside are sensor faults.
const TS_PLAUSIBLE_C: (f64, f64) = (-20.0, 200.0);
const TG_PLAUSIBLE_C: (f64, f64) = (-20.0, 400.0);
const DISTANCE_PLAUSIBLE_MM: (f64, f64) = (0.1, 50.0);

fn plausible(m: &Measurement<&str>) -> bool {
    let within = |x: f64, (lo, hi): (f64, f64)| x.is_finite() && x >= lo && x <= hi;
    within(m.ts_c, TS_PLAUSIBLE_C)
        && within(m.tg_c, TG_PLAUSIBLE_C)
        && within(m.distance_mm, DISTANCE_PLAUSIBLE_MM)
}

/// How many earlier plant runs the node remembers, to drop their late samples rather than take
/// them for yet another restart.
const RETIRED_RUNS_KEPT: usize = 8;

/// The controller node's logic without the network.
pub struct ControllerCore {
    settings: ControllerSettings,
    controller: Box<dyn Controller>,
    /// The plant run being controlled.
    run_id: Option<RunId>,
    /// The age of the plant's samples on our clock.
    sample_age: super::clock::SampleAge,
    /// Earlier runs, newest last.
    retired_runs: VecDeque<RunId>,
    /// The controller's question, kept between steps so that a step allocates nothing: its
    /// `past` is the window of pairs `(u(j), y(j), d(j))` (input over interval j, output at its
    /// end, distance over it), its objective's references are rewritten at every step.
    request: StepRequest,
    last_seq: Option<u64>,
    /// The input sent in answer to `last_seq`, and that measurement's distance.
    last_sent: Option<(Inputs, f64)>,
    hold: Inputs,
    start_seq: Option<u64>,
    /// The measurement the last solved step answered (the window of the next step continues
    /// it only if it is the next sample).
    last_solved_seq: Option<u64>,
    /// A live reference change, which replaces the settings' schedule from its arrival on.
    live_reference: Option<f64>,
    next_setpoint_seq: u64,
    /// Whether this node drives the jet (else it is a standby).
    active: bool,
    /// As a standby: the measurement `(seq, distance)` whose answer from the active controller
    /// is awaited, the input of the window's next pair.
    awaited_answer: Option<(u64, f64)>,
    /// As a standby: the active controller's answer to a measurement this node has not read
    /// yet. The two topics arrive on separate links and are read in either order, so an
    /// answer may come first; it is the window's next input once its measurement arrives.
    early_answer: Option<Setpoint>,
    /// After a takeover: the measurement `(seq, distance)` read as a standby whose answer from
    /// the old controller was not seen, left unanswered. Its pair's input is taken as the held
    /// input (what the plant applies when nobody answers) until the old answer arrives late.
    left_unanswered: Option<(u64, f64)>,
    counters: ControllerCounters,
    histogram: Histogram<u64>,
}

impl std::fmt::Debug for ControllerCore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ControllerCore")
            .field("controller", &self.controller.name())
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

impl ControllerCore {
    /// A core around `controller`.
    pub fn new(settings: ControllerSettings, controller: Box<dyn Controller>) -> Self {
        let hold = INPUT_BOUNDS.clamp(settings.hold_input);
        let request = StepRequest {
            past: PastWindow::with_capacity(controller.t_ini()),
            objective: Objective::Tracking {
                ts_ref_c: Vec::with_capacity(controller.horizon()),
            },
            last_input: hold,
            distance_mm: 0.0,
            continues: false,
        };
        Self {
            hold,
            settings,
            controller,
            run_id: None,
            sample_age: super::clock::SampleAge::default(),
            retired_runs: VecDeque::with_capacity(RETIRED_RUNS_KEPT),
            request,
            last_seq: None,
            last_sent: None,
            start_seq: None,
            last_solved_seq: None,
            live_reference: None,
            next_setpoint_seq: 0,
            active: true,
            awaited_answer: None,
            early_answer: None,
            left_unanswered: None,
            counters: ControllerCounters::default(),
            histogram: Histogram::new_with_bounds(1, 60_000_000, 3).expect("valid bounds"),
        }
    }

    /// The counters so far.
    pub fn counters(&self) -> ControllerCounters {
        self.counters
    }

    /// This controller's ticket.
    pub fn ticket(&self) -> ControllerTicket {
        self.settings.ticket
    }

    /// Whether this node drives the jet.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// Makes this node the jet's active controller or a standby, when no other controller was
    /// active before it (at the start, or after a time with none alive): nobody else can have
    /// answered the newest measurement, so if it is unanswered the answer is returned, to
    /// publish now. A standby that becomes active answers with the window it kept and the last
    /// input it saw applied as its held input; the solver's online state (plan, estimates) is
    /// forgotten, since it was not made from this node's answers. In place of another active
    /// controller, use [`Self::take_over`].
    pub fn set_active(&mut self, active: bool) -> Option<StepReply> {
        let (seq, distance_mm) = self.become_active(active)?;
        (self.last_seq == Some(seq)).then(|| self.step(seq, distance_mm))
    }

    /// Makes this standby the jet's active controller in place of another one that went. It
    /// answers from the next measurement on: a measurement read before the takeover whose
    /// answer it has not seen is not answered, since the old controller may have answered it
    /// (see the module's documentation). The window takes the held input as that interval's
    /// input, which is what the plant applies when no answer comes, unless the old
    /// controller's answer arrives before the next measurement.
    pub fn take_over(&mut self) {
        let Some((seq, distance_mm)) = self.become_active(true) else {
            return;
        };
        if self.last_seq == Some(seq) {
            tracing::info!(
                seq,
                "the old controller's answer to the last measurement was not seen: left to it, answering from the next one"
            );
            self.last_sent = Some((self.hold, distance_mm));
            self.left_unanswered = Some((seq, distance_mm));
        }
    }

    /// Switches between active and standby; returns the measurement `(seq, distance)` whose
    /// answer a standby that becomes active was still awaiting.
    fn become_active(&mut self, active: bool) -> Option<(u64, f64)> {
        if active == self.active {
            return None;
        }
        self.active = active;
        self.early_answer = None;
        self.left_unanswered = None;
        let unanswered = self.awaited_answer.take();
        if !active {
            tracing::info!(ticket = %self.settings.ticket, "standby: not the active controller of the jet (another one is, or none is reachable)");
            return None;
        }
        self.counters.takeovers += 1;
        self.controller.reset();
        self.last_solved_seq = None;
        tracing::info!(ticket = %self.settings.ticket, "active controller of the jet: answering");
        unanswered
    }

    /// As a standby, reads a setpoint seen on the jet's setpoint topic: the active controller's
    /// answer to the last measurement is the input of the window's next pair, and its answer
    /// to a measurement not read yet is kept until that measurement arrives. Anything else
    /// (this node's own setpoints, another run, an older measurement, a payload that does not
    /// decode) is ignored.
    ///
    /// Once active, only the old controller's late answer to the measurement left unanswered at
    /// the takeover is read: it replaces the held input as that interval's input in the window.
    pub fn on_setpoint_seen(&mut self, payload: &[u8]) {
        let Ok(sp) = decode::<Setpoint>(payload) else {
            return;
        };
        if sp.controller == self.settings.ticket.id || Some(sp.run_id) != self.run_id {
            return;
        }
        if self.active {
            if let Some((seq, distance_mm)) = self.left_unanswered {
                if sp.answers_seq == seq && self.last_seq == Some(seq) {
                    let input = INPUT_BOUNDS.sanitize(setpoint_input(&sp), self.hold);
                    self.last_sent = Some((input, distance_mm));
                    self.left_unanswered = None;
                }
            }
            return;
        }
        match self.awaited_answer {
            Some((seq, distance_mm)) if sp.answers_seq == seq => {
                self.take_active_answer(&sp, distance_mm)
            }
            _ if self.last_seq.is_none_or(|last| sp.answers_seq > last) => {
                self.early_answer = Some(sp);
            }
            _ => {}
        }
    }

    /// As a standby: the active controller's answer `sp` to the last measurement (taken at
    /// `distance_mm`) becomes the held input and the input of the window's next pair.
    fn take_active_answer(&mut self, sp: &Setpoint, distance_mm: f64) {
        let input = INPUT_BOUNDS.sanitize(setpoint_input(sp), self.hold);
        self.hold = input;
        self.last_sent = Some((input, distance_mm));
        self.awaited_answer = None;
    }

    /// Handles a payload received on the reference key: a valid [`ReferenceChange`] replaces
    /// the reference from the next step on; anything else is refused and changes nothing.
    pub fn on_reference(&mut self, payload: &[u8]) -> Result<f64, String> {
        let applied = decode::<ReferenceChange>(payload)
            .map_err(|e| e.to_string())
            .and_then(|r| check_reference_c(r.ts_ref_c));
        match applied {
            Ok(r) => {
                self.live_reference = Some(r);
                self.counters.references_applied += 1;
            }
            Err(_) => self.counters.references_refused += 1,
        }
        applied
    }

    /// The Ts reference at model time `t_s`, °C.
    fn reference_at(&self, t_s: f64) -> f64 {
        reference_at(self.live_reference, &self.settings.reference, t_s)
    }

    /// Model time of the measurement `seq`, s from the first valid measurement.
    fn model_time(&self, seq: u64) -> f64 {
        self.start_seq.map_or(0.0, |start| {
            seq.saturating_sub(start) as f64 * SAMPLE_TIME_S
        })
    }

    fn reset(&mut self) {
        self.request.past.clear();
        self.last_sent = None;
        self.counters.resets += 1;
    }

    /// Follows the plant run `run_id` from now on: its sequence numbers start afresh, and so do
    /// the window, the reference schedule and the controller's online state.
    fn start_run(&mut self, run_id: RunId) {
        if let Some(old) = self.run_id.replace(run_id) {
            if self.retired_runs.len() == RETIRED_RUNS_KEPT {
                self.retired_runs.pop_front();
            }
            self.retired_runs.push_back(old);
            tracing::info!(old, new = run_id, "a new plant run: starting afresh");
            self.reset();
        }
        self.counters.plant_runs += 1;
        self.early_answer = None;
        self.last_seq = None;
        self.start_seq = None;
        self.last_solved_seq = None;
        self.sample_age.reset();
        self.controller.reset();
    }

    fn reply(&mut self, answers: u64, input: Inputs, status: StepStatus) -> StepReply {
        let fallback = Inputs {
            power_w: INPUT_BOUNDS.power_w.min,
            flow_slm: self.hold.flow_slm,
        };
        let input = INPUT_BOUNDS.sanitize(input, fallback);
        let setpoint = Setpoint {
            seq: self.next_setpoint_seq,
            run_id: self
                .run_id
                .expect("a reply answers a measurement of the current run"),
            answers_seq: answers,
            controller: self.settings.ticket.id,
            power_w: input.power_w,
            flow_slm: input.flow_slm,
        };
        self.next_setpoint_seq += 1;
        self.hold = input;
        StepReply {
            setpoint,
            status,
            iterations: 0,
            solve_time: Duration::ZERO,
            ts_ref_c: self.reference_at(self.model_time(answers) + SAMPLE_TIME_S),
        }
    }

    /// Handles one measurement payload received at `now_ns` (ns since the Unix epoch, the clock
    /// of the time of validity); returns the setpoint to publish, or `None` for a payload to
    /// drop.
    pub fn on_payload(&mut self, payload: &[u8], now_ns: u64) -> Option<StepReply> {
        // The jet id borrowed from the payload: a step allocates nothing.
        let m = match decode::<Measurement<&str>>(payload) {
            Ok(m) => m,
            Err(e) => {
                self.counters.malformed += 1;
                tracing::warn!(error = %e, "malformed measurement dropped");
                return None;
            }
        };
        if m.jet != self.settings.jet.as_str() {
            self.counters.malformed += 1;
            return None;
        }
        if self.run_id != Some(m.run_id) {
            if self.retired_runs.contains(&m.run_id) {
                self.counters.dropped += 1;
                return None;
            }
            self.start_run(m.run_id);
        }
        if self.last_seq.is_some_and(|last| m.seq <= last) {
            self.counters.dropped += 1;
            return None;
        }
        let consecutive = self.last_seq.is_some_and(|last| m.seq == last + 1);
        if self.last_seq.is_some() && !consecutive {
            self.counters.gaps += 1;
            self.reset();
        }
        self.last_seq = Some(m.seq);
        if !plausible(&m) {
            self.counters.invalid += 1;
            self.reset();
            return self.answer(m.seq, StepStatus::Invalid);
        }
        let age = self
            .sample_age
            .observe(m.t_valid_ns, now_ns, consecutive, self.settings.max_age);
        if age.clock_jumped {
            self.counters.clock_jumps += 1;
            tracing::warn!(
                seq = m.seq,
                "the plant's clock jumped: its sample ages start over"
            );
        }
        if age.age > self.settings.max_age {
            self.counters.stale += 1;
            self.reset();
            return self.answer(m.seq, StepStatus::Stale);
        }
        self.counters.accepted += 1;
        let y = Outputs {
            ts_c: m.ts_c,
            tg_c: m.tg_c,
        };
        let t_ini = self.controller.t_ini();
        match self.last_sent.take() {
            Some((u, d)) => self.request.past.push_keeping(t_ini, u, y, d),
            // The input over the last interval is not known (a standby that missed the active
            // controller's answer): the window would not be one run of pairs.
            None => self.request.past.clear(),
        }
        self.start_seq.get_or_insert(m.seq);
        if !self.active {
            match self.early_answer.take() {
                Some(sp) if sp.answers_seq == m.seq => self.take_active_answer(&sp, m.distance_mm),
                _ => self.awaited_answer = Some((m.seq, m.distance_mm)),
            }
            return None;
        }
        Some(self.step(m.seq, m.distance_mm))
    }

    /// Answers the newest measurement `seq` (distance `distance_mm`), whose pair is already in
    /// the window: the held input while the window fills, else the controller's step.
    fn step(&mut self, seq: u64, distance_mm: f64) -> StepReply {
        if self.request.past.len() < self.controller.t_ini() {
            let reply = self.reply(seq, self.hold, StepStatus::Waiting);
            self.last_sent = Some((reply_input(&reply), distance_mm));
            return reply;
        }
        let t = self.model_time(seq);
        let n = self.controller.horizon();
        // The fields apart, so that the references are written into the request held by `self`.
        let (live, schedule) = (self.live_reference, &self.settings.reference);
        self.request.objective.set_tracking(
            (1..=n).map(|i| reference_at(live, schedule, t + i as f64 * SAMPLE_TIME_S)),
        );
        self.request.last_input = self.hold;
        self.request.distance_mm = distance_mm;
        self.request.continues = self.last_solved_seq.is_some_and(|s| s + 1 == seq);
        self.last_solved_seq = Some(seq);
        let reply = match self.controller.step(&self.request) {
            Ok(out) if !INPUT_BOUNDS.contains(out.input) => {
                // A controller must not answer outside the bounds; if one does, its answer is
                // not used.
                tracing::warn!(input = ?out.input, "controller answered outside the input bounds: holding the input");
                self.counters.fallbacks += 1;
                self.reply(seq, self.hold, StepStatus::Fallback)
            }
            Ok(out) => {
                if out.status == StepStatus::Fallback {
                    self.counters.fallbacks += 1;
                }
                let mut r = self.reply(seq, out.input, out.status);
                r.iterations = out.iterations;
                r.solve_time = out.solve_time;
                r
            }
            Err(e) => {
                tracing::warn!(error = %e, "control step refused: holding the input");
                self.counters.fallbacks += 1;
                self.reply(seq, self.hold, StepStatus::Fallback)
            }
        };
        self.last_sent = Some((reply_input(&reply), distance_mm));
        reply
    }

    /// The held input as the answer to measurement `seq` when this node is active; a standby
    /// answers nothing and waits for the active controller's answer.
    fn answer(&mut self, seq: u64, status: StepStatus) -> Option<StepReply> {
        if self.active {
            Some(self.reply(seq, self.hold, status))
        } else {
            self.awaited_answer = None;
            None
        }
    }

    /// The statistics record of a step that took `latency` from receipt to publication.
    pub fn record(&mut self, reply: &StepReply, latency: Duration) -> ControllerStats<&str> {
        let us = latency.as_micros() as u64;
        if latency > self.settings.period {
            self.counters.deadline_misses += 1;
        }
        let _ = self.histogram.record(us.max(1));
        ControllerStats {
            version: STATS_SCHEMA_VERSION,
            jet: self.settings.jet.as_str(),
            run_id: reply.setpoint.run_id,
            seq: reply.setpoint.answers_seq,
            latency_us: us,
            solve_us: reply.solve_time.as_micros() as u64,
            ts_ref_c: reply.ts_ref_c,
            iterations: reply.iterations,
            status: reply.status,
            fallbacks: self.counters.fallbacks,
            deadline_misses: self.counters.deadline_misses,
            step_p50_us: self.histogram.value_at_quantile(0.5),
            step_p99_us: self.histogram.value_at_quantile(0.99),
            step_max_us: self.histogram.max(),
        }
    }
}

/// The Ts reference at model time `t_s`, °C: the live one once an operator has set it, else
/// the schedule's.
fn reference_at(live: Option<f64>, schedule: &Reference, t_s: f64) -> f64 {
    live.unwrap_or_else(|| schedule.at(t_s))
}

fn reply_input(r: &StepReply) -> Inputs {
    setpoint_input(&r.setpoint)
}

fn setpoint_input(sp: &Setpoint) -> Inputs {
    Inputs {
        power_w: sp.power_w,
        flow_slm: sp.flow_slm,
    }
}

/// How long a starting controller listens for the other controllers' tickets before it
/// declares its own.
const STARTUP_SETTLE: Duration = Duration::from_millis(300);

/// How long a standby that has become active waits before it answers, for the old
/// controller's last answers and the measurements still on their way to arrive: a tenth of the
/// period, at most 20 ms (the links deliver in well under that on one network; the plant holds
/// its input meanwhile).
fn takeover_grace(period: Duration) -> Duration {
    (period / 10).min(Duration::from_millis(20))
}

/// Runs the controller node on `session` until `shutdown` completes; returns its counters.
pub async fn run_controller(
    session: &zenoh::Session,
    mut core: ControllerCore,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<ControllerCounters> {
    let jet = core.settings.jet.clone();
    let zerr = super::zenoh_error;
    let (measurements, setpoints) = super::declare_driver(session, &jet).await?;
    let stats = session
        .declare_publisher(topic_key(&jet, Topic::Stats))
        .await
        .map_err(zerr)?;
    let references = session
        .declare_subscriber(topic_key(&jet, Topic::Reference))
        .await
        .map_err(zerr)?;
    // Standby until this node's own ticket is seen first in the queue.
    let _ = core.set_active(false);
    let seen_setpoints = session
        .declare_subscriber(topic_key(&jet, Topic::Setpoint))
        .await
        .map_err(zerr)?;
    let tickets = super::election::subscribe_tickets(session, &jet).await?;
    // Listen for the other controllers' tickets a moment before declaring this node's own: a
    // peer that has just joined meets the other controllers' peers a few ms after the plant's,
    // and a standby that declared its ticket first would see it alone and believe itself
    // active for that moment. What arrives meanwhile waits in the subscription, ahead of this
    // node's own ticket.
    let mut election = super::election::Election::default();
    tokio::time::sleep(STARTUP_SETTLE).await;
    let ticket = core.ticket();
    let token = super::election::declare_ticket(session, &jet, ticket).await?;
    tracing::info!(%jet, controller = core.controller.name(), %ticket, "controller node running");
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            sample = measurements.recv_async() => {
                let Ok(sample) = sample else { break };
                let received = Instant::now();
                let payload = sample.payload().to_bytes();
                let Some(reply) = core.on_payload(&payload, super::unix_now_ns()) else { continue };
                setpoints.put(encode(&reply.setpoint)).await.map_err(zerr)?;
                let record = core.record(&reply, received.elapsed());
                stats.put(record.to_json()).await.map_err(zerr)?;
            }
            sample = seen_setpoints.recv_async() => {
                let Ok(sample) = sample else { break };
                core.on_setpoint_seen(&sample.payload().to_bytes());
            }
            sample = tickets.recv_async() => {
                let Ok(sample) = sample else { break };
                let before = election.active();
                if !election.observe_sample(&sample) {
                    continue;
                }
                let became_active = Instant::now();
                let active = election.active() == Some(ticket);
                if active && !core.is_active() && before.is_some() {
                    // In place of another controller: what it sent before it went, and the
                    // measurements it may have answered, are read as a standby first (a moment
                    // for the links' receiving tasks to deliver them, then what waits in the
                    // subscriptions); a measurement whose answer is still not seen is left to
                    // it.
                    tokio::time::sleep(takeover_grace(core.settings.period)).await;
                    while let Ok(Some(sample)) = measurements.try_recv() {
                        let _ = core.on_payload(&sample.payload().to_bytes(), super::unix_now_ns());
                    }
                    while let Ok(Some(sample)) = seen_setpoints.try_recv() {
                        core.on_setpoint_seen(&sample.payload().to_bytes());
                    }
                    core.take_over();
                } else if let Some(reply) = core.set_active(active) {
                    setpoints.put(encode(&reply.setpoint)).await.map_err(zerr)?;
                    let record = core.record(&reply, became_active.elapsed());
                    stats.put(record.to_json()).await.map_err(zerr)?;
                }
            }
            sample = references.recv_async() => {
                let Ok(sample) = sample else { break };
                match core.on_reference(&sample.payload().to_bytes()) {
                    Ok(r) => tracing::info!(ts_ref_c = r, "reference changed"),
                    Err(e) => tracing::warn!(error = %e, "reference change refused"),
                }
            }
        }
    }
    token.undeclare().await.map_err(zerr)?;
    let counters = core.counters();
    tracing::info!(?counters, "controller node stopped");
    Ok(counters)
}
