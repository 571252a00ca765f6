//! The identification run's logic without the network: one measurement in, the setpoint to
//! publish and the recorded sample out.

use super::supervisor::{Intervention, Measured, Supervisor, SupervisorSettings};
use crate::data::generate::HeldUniform;
use crate::data::RecordedSample;
use crate::limits::JetLimits;
use crate::plant::Inputs;
use crate::signals::{OutputSet, OutputSignal};
use appj_msgs::{JetId, Measurement, RunId, Setpoint};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Settings of an identification run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IdentifySettings {
    /// The jet.
    #[serde(with = "jet_text")]
    pub jet: JetId,
    /// Samples to record.
    pub samples: usize,
    /// Seed of the excitation.
    pub seed: u64,
    /// Inclusive range of input hold lengths, samples (`gen-data`'s 1–20 by default).
    pub input_hold: (usize, usize),
    /// The safety supervisor.
    pub supervisor: SupervisorSettings,
    /// What the jet measures (the recording's outputs): Ts and Tg by default, Ts only for the
    /// lab's jets (a jet file's `outputs`).
    #[serde(default)]
    pub outputs: OutputSet,
    /// The jet's limits (a jet file's `[limits]`; Table I by default): the excitation's input
    /// ranges and the supervisor's bounds.
    #[serde(default)]
    pub limits: JetLimits,
    /// A plant model of the jet (its calibrated variant) for the supervisor to predict where
    /// Ts is heading on a slow jet ([`Supervisor::with_model`]); `None`: the two-sample
    /// estimate, made for the paper's jet, which settles within 1–2 s.
    #[serde(skip)]
    pub supervisor_model: Option<crate::plant::PlantModel>,
}

mod jet_text {
    use appj_msgs::JetId;
    use serde::{Deserialize, Deserializer, Serializer};
    pub fn serialize<S: Serializer>(jet: &JetId, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(jet.as_str())
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<JetId, D::Error> {
        let text = String::deserialize(d)?;
        JetId::new(&text).map_err(serde::de::Error::custom)
    }
}

impl Default for IdentifySettings {
    fn default() -> Self {
        Self {
            jet: JetId::default(),
            samples: 2000,
            seed: 1,
            input_hold: crate::data::GenerateSettings::default().input_hold,
            supervisor: SupervisorSettings::default(),
            outputs: OutputSet::ts_tg(),
            limits: JetLimits::paper(),
            supervisor_model: None,
        }
    }
}

/// What an identification run counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct IdentifyCounters {
    /// Samples recorded.
    pub recorded: u64,
    /// Gaps in the recording (a lost measurement, or a restart of the plant).
    pub gaps: u64,
    /// Measurements that were NaN or implausible, or lacked a Tg the jet measures (not
    /// recorded; the power was lowered).
    pub invalid: u64,
    /// Measurements that carried a Tg the jet (its jet file) does not measure: recorded
    /// without it.
    pub ignored_tg: u64,
    /// Duplicates and out-of-order measurements, ignored.
    pub dropped: u64,
    /// Times the supervisor lowered the power.
    pub lowered: u64,
    /// Times the supervisor shortened a heating move.
    pub limited: u64,
}

/// The answer to one measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentifyStep {
    /// The setpoint to publish.
    pub setpoint: Setpoint,
    /// The sample this measurement completed, to append to the recording.
    pub sample: Option<RecordedSample>,
    /// What the supervisor did to the new input.
    pub intervention: Option<Intervention>,
}

/// The previous measurement and what answered it.
#[derive(Debug, Clone, Copy)]
struct Previous {
    run_id: RunId,
    seq: u64,
    y: Measured,
    d_mm: f64,
    sent: Inputs,
    note: Option<Intervention>,
}

/// The run's state: the excitation, the supervisor, the last measurement.
#[derive(Debug)]
pub struct IdentifyCore {
    settings: IdentifySettings,
    supervisor: Supervisor,
    rng: ChaCha8Rng,
    power: HeldUniform,
    flow: HeldUniform,
    previous: Option<Previous>,
    /// The input in force before the first answer (the plant's initial input).
    initial: Inputs,
    next_setpoint_seq: u64,
    /// The run's place among the jet's controllers (it drives the jet), and the id in its
    /// setpoints.
    ticket: appj_msgs::ControllerTicket,
    counters: IdentifyCounters,
}

/// Measured values outside these are sensor faults, not temperatures of the jet, °C.
const PLAUSIBLE_C: (f64, f64) = (-20.0, 400.0);

impl IdentifyCore {
    /// A run with `settings`; the jet is assumed to be at `initial` until the first answer.
    pub fn new(settings: IdentifySettings, initial: Inputs) -> Result<Self, String> {
        let supervisor = Supervisor::new(settings.supervisor, settings.limits)?;
        let supervisor = match settings.supervisor_model {
            Some(model) => supervisor.with_model(model),
            None => supervisor,
        };
        let (lo, hi) = settings.input_hold;
        if lo == 0 || hi < lo {
            return Err(format!("input hold {lo}:{hi}: need 1 ≤ MIN ≤ MAX"));
        }
        if let Some(other) = settings
            .outputs
            .signals()
            .iter()
            .find(|s| !matches!(s, OutputSignal::Ts | OutputSignal::Tg))
        {
            return Err(format!(
                "the jet measures {}, which a measurement cannot carry (Ts and Tg only)",
                other.name()
            ));
        }
        let b = settings.limits.inputs;
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(settings.seed),
            power: HeldUniform::new(b.power_w.min, b.power_w.max, settings.input_hold),
            flow: HeldUniform::new(b.flow_slm.min, b.flow_slm.max, settings.input_hold),
            supervisor,
            settings,
            previous: None,
            initial: b.clamp(initial),
            next_setpoint_seq: 0,
            ticket: crate::node::election::new_ticket(),
            counters: IdentifyCounters::default(),
        })
    }

    /// The run's controller ticket.
    pub fn ticket(&self) -> appj_msgs::ControllerTicket {
        self.ticket
    }

    /// The settings.
    pub fn settings(&self) -> &IdentifySettings {
        &self.settings
    }

    /// The counters so far.
    pub fn counters(&self) -> IdentifyCounters {
        self.counters
    }

    /// Whether the requested number of samples has been recorded.
    pub fn finished(&self) -> bool {
        self.counters.recorded >= self.settings.samples as u64
    }

    /// Handles one measurement of the jet: completes the previous sample (if this measurement
    /// follows it) and answers with the next excitation input, after the supervisor. `None`
    /// for a duplicate or an out-of-order measurement, which changes nothing.
    pub fn on_measurement(&mut self, m: &Measurement) -> Option<IdentifyStep> {
        let same_run = self.previous.filter(|p| p.run_id == m.run_id);
        if same_run.is_some_and(|p| m.seq <= p.seq) {
            self.counters.dropped += 1;
            return None;
        }
        let follows = same_run.filter(|p| p.seq + 1 == m.seq);
        if self.previous.is_some() && follows.is_none() {
            self.counters.gaps += 1;
        }
        let in_force = self.previous.map_or(self.initial, |p| p.sent);
        let measures_tg = self.settings.outputs.has(OutputSignal::Tg);
        // Only what the jet measures: a Tg it does not measure is left out (never recorded,
        // never used); one it measures but that is missing makes the sample invalid.
        let tg_c = if measures_tg { m.tg_c } else { None };
        self.counters.ignored_tg += u64::from(!measures_tg && m.tg_c.is_some());
        let y = Measured { ts_c: m.ts_c, tg_c };
        let plausible = |x: f64| x.is_finite() && x >= PLAUSIBLE_C.0 && x <= PLAUSIBLE_C.1;
        let distance_ok = m.distance_mm.is_finite() && m.distance_mm > 0.0;
        let tg_ok = !measures_tg || tg_c.is_some_and(plausible);
        if !(plausible(m.ts_c) && tg_ok && distance_ok) {
            // Blind: nothing is recorded across this sample, and the jet gets the safe input.
            self.counters.invalid += 1;
            self.previous = None;
            let safe = Inputs {
                power_w: self.settings.limits.inputs.power_w.min,
                flow_slm: in_force.flow_slm,
            };
            let setpoint = self.setpoint(m, safe);
            self.initial = safe;
            return Some(IdentifyStep {
                setpoint,
                sample: None,
                intervention: None,
            });
        }
        let sample = follows.map(|p| RecordedSample {
            run_id: Some(p.run_id),
            seq: p.seq,
            u: [p.sent.power_w, p.sent.flow_slm],
            // In the order of the jet's outputs: Ts, then Tg where it is measured.
            y: std::iter::once(y.ts_c).chain(y.tg_c).collect(),
            d: p.d_mm,
            supervisor: p.note.map(|n| n.describe()),
        });
        if sample.is_some() {
            self.counters.recorded += 1;
        }
        let wish = Inputs {
            power_w: self.power.next(&mut self.rng),
            flow_slm: self.flow.next(&mut self.rng),
        };
        self.supervisor
            .observe(in_force, y, m.distance_mm, follows.is_some());
        let (sent, note) = self
            .supervisor
            .filter(wish, in_force, y, follows.map(|p| p.y));
        match note {
            Some(Intervention::Lowered { .. }) => self.counters.lowered += 1,
            Some(Intervention::Limited { .. }) => self.counters.limited += 1,
            None => {}
        }
        let setpoint = self.setpoint(m, sent);
        self.previous = Some(Previous {
            run_id: m.run_id,
            seq: m.seq,
            y,
            d_mm: m.distance_mm,
            sent,
            note,
        });
        Some(IdentifyStep {
            setpoint,
            sample,
            intervention: note,
        })
    }

    /// The safe input to leave the jet at when the run ends (minimum power, the flow as it
    /// is), answering the last measurement; `None` before any measurement.
    pub fn parking_setpoint(&mut self) -> Option<Setpoint> {
        let p = self.previous?;
        let safe = Inputs {
            power_w: self.settings.limits.inputs.power_w.min,
            flow_slm: p.sent.flow_slm,
        };
        let sp = Setpoint {
            seq: self.next_setpoint_seq,
            run_id: p.run_id,
            answers_seq: p.seq,
            controller: self.ticket.id,
            power_w: safe.power_w,
            flow_slm: safe.flow_slm,
        };
        self.next_setpoint_seq += 1;
        Some(sp)
    }

    fn setpoint(&mut self, m: &Measurement, u: Inputs) -> Setpoint {
        debug_assert!(self.settings.limits.inputs.contains(u));
        let sp = Setpoint {
            seq: self.next_setpoint_seq,
            run_id: m.run_id,
            answers_seq: m.seq,
            controller: self.ticket.id,
            power_w: u.power_w,
            flow_slm: u.flow_slm,
        };
        self.next_setpoint_seq += 1;
        sp
    }
}
