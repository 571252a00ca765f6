//! The controller node's window logic, with a stub controller that records what it was fed.

use super::controller::*;
use crate::control::{ControlError, Controller, StepOutcome, StepRequest, StepStatus};
use crate::plant::Inputs;
use appj_msgs::{decode, encode, Measurement, Setpoint};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Answers 5 W / 2 slm and records every past window it is given.
struct Recorder(Arc<Mutex<Vec<StepRequest>>>);

impl Controller for Recorder {
    fn name(&self) -> &'static str {
        "recorder"
    }
    fn t_ini(&self) -> usize {
        3
    }
    fn horizon(&self) -> usize {
        4
    }
    fn step(&mut self, request: &StepRequest) -> Result<StepOutcome, ControlError> {
        self.0.lock().unwrap().push(request.clone());
        Ok(StepOutcome {
            input: Inputs {
                power_w: 5.0,
                flow_slm: 2.0,
            },
            status: StepStatus::Converged,
            iterations: 2,
            solve_time: Duration::from_micros(10),
            fallbacks: 0,
        })
    }
    fn reset(&mut self) {}
}

const NOW: u64 = 1_000_000_000_000;

/// The plant run of [`m`]'s measurements.
const RUN: u32 = 41;

fn m(seq: u64, ts: f64) -> Vec<u8> {
    m_of_run(RUN, seq, ts)
}

fn m_of_run(run_id: u32, seq: u64, ts: f64) -> Vec<u8> {
    encode(&Measurement {
        jet: "jet0".to_string(),
        run_id,
        seq,
        t_valid_ns: NOW,
        ts_c: ts,
        tg_c: 50.0,
        distance_mm: 4.0,
    })
}

fn core() -> (ControllerCore, Arc<Mutex<Vec<StepRequest>>>) {
    let log = Arc::new(Mutex::new(Vec::new()));
    let settings = ControllerSettings {
        reference: Reference::Constant(38.0),
        ..ControllerSettings::default()
    };
    (
        ControllerCore::new(settings, Box::new(Recorder(log.clone()))),
        log,
    )
}

#[test]
fn waits_for_t_ini_pairs_then_solves_with_the_sent_inputs() {
    let (mut c, log) = core();
    let mut statuses = vec![];
    for seq in 0..6 {
        let r = c.on_payload(&m(seq, 30.0 + seq as f64), NOW).unwrap();
        assert_eq!(r.setpoint.answers_seq, seq);
        statuses.push(r.status);
    }
    // Pairs need the input sent for the previous measurement: solving starts at the 4th.
    assert_eq!(
        statuses,
        [
            StepStatus::Waiting,
            StepStatus::Waiting,
            StepStatus::Waiting,
            StepStatus::Converged,
            StepStatus::Converged,
            StepStatus::Converged
        ]
    );
    let log = log.lock().unwrap();
    let first = &log[0];
    assert_eq!(
        first.past.u,
        vec![
            Inputs {
                power_w: 3.0,
                flow_slm: 3.0
            };
            3
        ]
    );
    assert_eq!(
        first.past.y.iter().map(|y| y.ts_c).collect::<Vec<_>>(),
        [31.0, 32.0, 33.0]
    );
    // After the first solve the window carries the controller's own inputs.
    assert_eq!(log[2].past.u.last().unwrap().power_w, 5.0);
    assert_eq!(
        log[2].objective,
        crate::control::Objective::Tracking {
            ts_ref_c: vec![38.0; 4]
        }
    );
}

#[test]
fn faults_reset_the_window_and_never_reach_the_solver() {
    let (mut c, log) = core();
    for seq in 0..5 {
        c.on_payload(&m(seq, 35.0), NOW);
    }
    let solved = log.lock().unwrap().len();
    // NaN: held input, not solved, window reset.
    let r = c.on_payload(&m(5, f64::NAN), NOW).unwrap();
    assert_eq!(r.status, StepStatus::Invalid);
    // Implausible value.
    assert_eq!(
        c.on_payload(&m(6, 1e6), NOW).unwrap().status,
        StepStatus::Invalid
    );
    // Duplicate and out-of-order: dropped without a reply.
    assert!(c.on_payload(&m(6, 35.0), NOW).is_none());
    assert!(c.on_payload(&m(2, 35.0), NOW).is_none());
    // A gap, then a stale sample.
    assert_eq!(
        c.on_payload(&m(9, 35.0), NOW).unwrap().status,
        StepStatus::Waiting
    );
    assert_eq!(
        c.on_payload(&m(10, 35.0), NOW + 5_000_000_000)
            .unwrap()
            .status,
        StepStatus::Stale
    );
    // Garbage.
    assert!(c.on_payload(b"\x01\x01\xff", NOW).is_none());
    assert_eq!(
        log.lock().unwrap().len(),
        solved,
        "a faulty sample reached the solver"
    );
    let n = c.counters();
    assert_eq!(
        (n.invalid, n.dropped, n.gaps, n.stale, n.malformed),
        (2, 2, 1, 1, 1)
    );
    // The loop resumes after T_ini good samples.
    let statuses: Vec<StepStatus> = (11..16)
        .map(|s| c.on_payload(&m(s, 35.0), NOW).unwrap().status)
        .collect();
    assert_eq!(
        statuses,
        [
            StepStatus::Waiting,
            StepStatus::Waiting,
            StepStatus::Waiting,
            StepStatus::Converged,
            StepStatus::Converged
        ]
    );
    let log = log.lock().unwrap();
    for s in log.iter() {
        assert!(s.past.y.iter().all(|y| y.ts_c == 35.0));
    }
    // The first solve after the refill does not continue the window before the faults; the
    // next one continues it.
    let continues: Vec<bool> = log.iter().map(|r| r.continues).collect();
    assert_eq!(&continues[continues.len() - 2..], [false, true]);
    assert!(!continues[0] && continues[1], "{continues:?}");
}

#[test]
fn setpoints_stay_in_bounds_and_stats_count_deadline_misses() {
    let (mut c, _) = core();
    let r = c.on_payload(&m(0, 35.0), NOW).unwrap();
    let sp: Setpoint = decode(&encode(&r.setpoint)).unwrap();
    assert!(crate::limits::INPUT_BOUNDS.contains(Inputs {
        power_w: sp.power_w,
        flow_slm: sp.flow_slm
    }));
    let s = c.record(&r, Duration::from_millis(2));
    assert_eq!((s.deadline_misses, s.latency_us), (0, 2000));
    let s = c.record(&r, Duration::from_millis(700));
    assert_eq!(s.deadline_misses, 1);
    assert!(s.step_max_us >= 699_000 && s.step_p50_us >= 1900, "{s:?}");
}

fn tracked(log: &Arc<Mutex<Vec<StepRequest>>>) -> Vec<f64> {
    match &log.lock().unwrap().last().unwrap().objective {
        crate::control::Objective::Tracking { ts_ref_c } => ts_ref_c.clone(),
        other => panic!("{other:?}"),
    }
}

#[test]
fn reference_schedules_parse_and_refuse_what_cannot_be_tracked() {
    let r: Reference = "0:37, 30:40".parse().unwrap();
    assert_eq!((r.at(0.0), r.at(29.5), r.at(30.0)), (37.0, 37.0, 40.0));
    assert_eq!("39.5".parse::<Reference>(), Ok(Reference::Constant(39.5)));
    assert_eq!("tracking".parse::<Reference>(), Ok(Reference::Tracking));
    for bad in [
        "",
        "hot",
        "50",
        "nan",
        "0:37,0:38",
        "0:37,10:43",
        "0:37;5:38",
    ] {
        assert!(bad.parse::<Reference>().is_err(), "{bad:?} accepted");
    }
}

#[test]
fn a_live_reference_change_applies_from_the_next_step_and_bad_ones_change_nothing() {
    let (mut c, log) = core();
    for seq in 0..5 {
        c.on_payload(&m(seq, 35.0), NOW).unwrap();
    }
    assert_eq!(tracked(&log), vec![38.0; 4]);
    for bad in [
        encode(&appj_msgs::ReferenceChange { ts_ref_c: f64::NAN }),
        encode(&appj_msgs::ReferenceChange { ts_ref_c: 60.0 }),
        b"\x01\x03\x00".to_vec(),
    ] {
        assert!(c.on_reference(&bad).is_err());
    }
    let r = c.on_payload(&m(5, 35.0), NOW).unwrap();
    assert_eq!((tracked(&log), r.ts_ref_c), (vec![38.0; 4], 38.0));
    assert_eq!(
        c.on_reference(&encode(&appj_msgs::ReferenceChange { ts_ref_c: 40.5 })),
        Ok(40.5)
    );
    let r = c.on_payload(&m(6, 35.0), NOW).unwrap();
    assert_eq!((tracked(&log), r.ts_ref_c), (vec![40.5; 4], 40.5));
    let stats = c.record(&r, Duration::from_millis(1));
    assert_eq!(stats.ts_ref_c, 40.5);
    let n = c.counters();
    assert_eq!((n.references_applied, n.references_refused), (1, 3));
}

#[test]
fn a_schedule_runs_on_model_time_from_the_first_valid_measurement() {
    let log = Arc::new(Mutex::new(Vec::new()));
    let settings = ControllerSettings {
        reference: "0:37,3:39".parse().unwrap(),
        ..ControllerSettings::default()
    };
    let mut c = ControllerCore::new(settings, Box::new(Recorder(log.clone())));
    // Sequence numbers start at 100: time 0 is the first measurement, whatever its number.
    for seq in 100..104 {
        c.on_payload(&m(seq, 35.0), NOW).unwrap();
    }
    // Step at seq 103 (t = 1.5 s) predicts t = 2, 2.5, 3, 3.5 s.
    assert_eq!(tracked(&log), vec![37.0, 37.0, 39.0, 39.0]);
}

#[test]
fn a_restarted_plant_is_followed_from_its_first_sample_and_the_old_run_is_dropped() {
    let log = Arc::new(Mutex::new(Vec::new()));
    let settings = ControllerSettings {
        reference: "0:37,3:39".parse().unwrap(),
        ..ControllerSettings::default()
    };
    let mut c = ControllerCore::new(settings, Box::new(Recorder(log.clone())));
    for seq in 0..60 {
        let r = c.on_payload(&m(seq, 35.0), NOW).unwrap();
        assert_eq!(r.setpoint.run_id, RUN);
    }
    assert_eq!(c.counters().plant_runs, 1);
    let solved = log.lock().unwrap().len();
    // The plant restarts: its numbers begin again at 0, under a new run id.
    const NEW: u32 = RUN + 1;
    let statuses: Vec<StepStatus> = (0..5)
        .map(|seq| {
            let r = c.on_payload(&m_of_run(NEW, seq, 36.0), NOW).unwrap();
            assert_eq!((r.setpoint.run_id, r.setpoint.answers_seq), (NEW, seq));
            r.status
        })
        .collect();
    // In charge again after T_ini + 1 samples of the new run (T_ini = 3 here).
    assert_eq!(
        statuses,
        [
            StepStatus::Waiting,
            StepStatus::Waiting,
            StepStatus::Waiting,
            StepStatus::Converged,
            StepStatus::Converged
        ]
    );
    let log = log.lock().unwrap();
    let first_new = &log[solved];
    assert!(
        first_new.past.y.iter().all(|y| y.ts_c == 36.0),
        "the old run's samples reached the new window"
    );
    // The schedule starts again from the new run's first sample (t = 1.5 s at seq 3).
    assert_eq!(
        match &first_new.objective {
            crate::control::Objective::Tracking { ts_ref_c } => ts_ref_c.clone(),
            other => panic!("{other:?}"),
        },
        vec![37.0, 37.0, 39.0, 39.0]
    );
    drop(log);
    // A late sample of the old run is dropped, not taken for a third run.
    assert!(c.on_payload(&m(60, 35.0), NOW).is_none());
    let r = c.on_payload(&m_of_run(NEW, 5, 36.0), NOW).unwrap();
    assert_eq!(r.status, StepStatus::Converged);
    let stats = c.record(&r, Duration::from_millis(1));
    assert_eq!((stats.run_id, stats.seq), (NEW, 5));
    let n = c.counters();
    assert_eq!((n.plant_runs, n.dropped, n.gaps), (2, 1, 0));
}

fn m_at(seq: u64, t_valid_ns: u64) -> Vec<u8> {
    encode(&Measurement {
        jet: "jet0".to_string(),
        run_id: RUN,
        seq,
        t_valid_ns,
        ts_c: 35.0,
        tg_c: 50.0,
        distance_mm: 4.0,
    })
}

/// The plant's clock is an hour behind ours, then jumps forward by a day and back by two
/// hours, while the samples keep arriving every 0.5 s: none is taken for stale, each jump is
/// counted, and the loop keeps solving. A sample that is really late is still stale.
#[test]
fn clock_offsets_and_jumps_of_the_plant_are_not_staleness() {
    let (mut c, log) = core();
    const PERIOD: u64 = 500_000_000;
    const HOUR: u64 = 3_600_000_000_000;
    // Our clock reads NOW (1000 s after the epoch) plus a week; the plant's an hour behind.
    const OURS: u64 = NOW + 7 * 24 * HOUR;
    let mut plant_clock = OURS - HOUR;
    let mut statuses = Vec::new();
    for seq in 0..30u64 {
        match seq {
            10 => plant_clock += 24 * HOUR,
            20 => plant_clock -= 2 * HOUR,
            _ => {}
        }
        let arrival = OURS + seq * PERIOD;
        let r = c.on_payload(&m_at(seq, plant_clock), arrival).unwrap();
        statuses.push(r.status);
        plant_clock += PERIOD;
    }
    assert!(
        statuses[3..].iter().all(|s| *s == StepStatus::Converged),
        "{statuses:?}"
    );
    let n = c.counters();
    assert_eq!((n.stale, n.clock_jumps, n.resets), (0, 2, 0), "{n:?}");
    // A sample held up 3 s on the way (the clocks as they now are).
    let late = c
        .on_payload(&m_at(30, plant_clock), OURS + 30 * PERIOD + 3_000_000_000)
        .unwrap();
    assert_eq!(late.status, StepStatus::Stale);
    assert!(log.lock().unwrap().len() >= 27);
}

/// The active controller's answer (controller 7, not this node) to measurement `seq`.
fn answer_of_another(seq: u64, power_w: f64) -> Vec<u8> {
    encode(&Setpoint {
        seq,
        run_id: RUN,
        answers_seq: seq,
        controller: 7,
        power_w,
        flow_slm: 2.5,
    })
}

/// A standby that read measurements 0–6 and the other controller's answers (2 + seq W) to 0–5,
/// from measurement 2 on each answer before its measurement (the topics come over separate
/// links), and one answer to an old measurement and one of another run that change nothing.
fn standby_that_missed_the_answer_to_6() -> (ControllerCore, Arc<Mutex<Vec<StepRequest>>>) {
    let (mut c, log) = core();
    let _ = c.set_active(false);
    for seq in 0..6 {
        let answer = answer_of_another(seq, 2.0 + seq as f64);
        if seq >= 2 {
            c.on_setpoint_seen(&answer);
        }
        assert!(c.on_payload(&m(seq, 30.0 + seq as f64), NOW).is_none());
        if seq < 2 {
            c.on_setpoint_seen(&answer);
        }
    }
    c.on_setpoint_seen(&answer_of_another(3, 1.5));
    let mut other_run = decode::<Setpoint>(&answer_of_another(6, 1.5)).unwrap();
    other_run.run_id = RUN + 1;
    c.on_setpoint_seen(&encode(&other_run));
    assert!(c.on_payload(&m(6, 36.0), NOW).is_none());
    (c, log)
}

/// The powers and surface temperatures of the window of the last step `log` recorded.
fn last_window(log: &Mutex<Vec<StepRequest>>) -> (Vec<f64>, Vec<f64>) {
    let log = log.lock().unwrap();
    let past = &log.last().expect("a solved step").past;
    (
        past.u.iter().map(|u| u.power_w).collect(),
        past.y.iter().map(|y| y.ts_c).collect(),
    )
}

#[test]
fn a_standby_that_takes_over_leaves_the_measurement_it_read_unanswered_and_solves_the_next() {
    // The active controller goes with measurement 6 read but its answer not seen here: it may
    // have answered it (the plant would apply a second answer), so this node does not.
    let (mut c, log) = standby_that_missed_the_answer_to_6();
    c.take_over();
    assert!(c.is_active());
    assert_eq!(c.counters().takeovers, 1);
    // Its first answer is to measurement 7, a solve from the window it kept, not a wait; the
    // input over 6→7 is taken as the held one (the answer to 5), what the plant keeps applying
    // when nobody answers 6. Answers of others no longer count once the next one is read.
    let reply = c
        .on_payload(&m(7, 37.0), NOW)
        .expect("measurement 7 is answered");
    c.on_setpoint_seen(&answer_of_another(7, 1.5));
    assert_eq!(reply.setpoint.answers_seq, 7);
    assert_eq!(reply.status, StepStatus::Converged);
    assert_eq!(c.counters().resets, 0);
    assert_eq!(
        last_window(&log),
        (vec![6.0, 7.0, 7.0], vec![35.0, 36.0, 37.0])
    );
    // It answered nothing twice: one reply since the takeover, to 7.
    assert_eq!(log.lock().unwrap().len(), 1);
}

#[test]
fn the_old_controllers_late_answer_to_the_unanswered_measurement_enters_the_window() {
    let (mut c, log) = standby_that_missed_the_answer_to_6();
    c.take_over();
    // The old controller's answer to 6 arrives after the takeover, before measurement 7: the
    // plant applied it, so it is the input over 6→7; this node's own answers are not.
    let mut own = decode::<Setpoint>(&answer_of_another(6, 1.5)).unwrap();
    own.controller = c.ticket().id;
    c.on_setpoint_seen(&encode(&own));
    c.on_setpoint_seen(&answer_of_another(6, 8.0));
    let reply = c
        .on_payload(&m(7, 37.0), NOW)
        .expect("measurement 7 is answered");
    assert_eq!(reply.setpoint.answers_seq, 7);
    assert_eq!(
        last_window(&log),
        (vec![6.0, 7.0, 8.0], vec![35.0, 36.0, 37.0])
    );
    assert_eq!(reply.setpoint.power_w, 5.0);
}

#[test]
fn a_standby_that_becomes_active_with_no_controller_before_it_answers_the_newest_measurement() {
    // No controller was active when measurement 6 arrived (the one before it went earlier):
    // nobody else can have answered 6, so this node answers it at once, with a solve from the
    // window it kept.
    let (mut c, log) = standby_that_missed_the_answer_to_6();
    let reply = c
        .set_active(true)
        .expect("the unanswered measurement is answered");
    assert_eq!(reply.setpoint.answers_seq, 6);
    assert_eq!(reply.status, StepStatus::Converged);
    assert_eq!(c.counters().resets, 0);
    assert_eq!(
        last_window(&log),
        (vec![5.0, 6.0, 7.0], vec![34.0, 35.0, 36.0])
    );
    assert_eq!(reply.setpoint.power_w, 5.0);
}
