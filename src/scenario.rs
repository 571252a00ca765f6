//! The experiments of `shared/docs/scenarios.md`, made exact: durations, distance profiles,
//! references and the initial input. Times are s from the start of control.

use crate::limits::OUTPUT_BOUNDS;
use crate::plant::{DistanceProfile, Inputs};

/// The input every experiment starts from: the plant rests at its steady state and it is applied
/// for T_ini samples so that every controller starts with a full past window.
pub const INITIAL_INPUT: Inputs = Inputs {
    power_w: 3.0,
    flow_slm: 3.0,
};

/// Duration of the `tracking` and `distance-sweep` experiments, s.
pub const TRACKING_DURATION_S: f64 = 120.0;

/// Duration of the `dose` experiment, s.
pub const DOSE_DURATION_S: f64 = 60.0;

/// The dose target CEM_T of the `dose` experiment, equivalent minutes at 43 °C.
pub const DOSE_TARGET_CEM_MIN: f64 = 0.25;

/// The fixed distances of the `distance-sweep` experiment, mm.
pub const SWEEP_DISTANCES_MM: [f64; 6] = [2.0, 3.0, 4.0, 5.0, 6.0, 7.0];

/// The measurement noise of the noisy variants, °C (σ on Ts and Tg).
pub const NOISE_STD_C: f64 = 0.2;

/// Corner points `(t_s, Ts °C)` of the `tracking` reference: holds joined by 0.5 °C/s ramps.
const TRACKING_REFERENCE: [(f64, f64); 8] = [
    (0.0, 38.0),
    (25.0, 38.0),
    (31.0, 41.0),
    (55.0, 41.0),
    (65.0, 36.0),
    (85.0, 36.0),
    (93.0, 40.0),
    (120.0, 40.0),
];

/// The `tracking` reference for Ts at time `t_s`, °C: piecewise linear through the corner points,
/// held constant outside them (the controller's preview may look past the end).
pub fn tracking_reference_c(t_s: f64) -> f64 {
    let pts = &TRACKING_REFERENCE;
    if t_s <= pts[0].0 {
        return pts[0].1;
    }
    for w in pts.windows(2) {
        let ((t0, r0), (t1, r1)) = (w[0], w[1]);
        if t_s <= t1 {
            return r0 + (r1 - r0) * (t_s - t0) / (t1 - t0);
        }
    }
    pts[pts.len() - 1].1
}

/// The distance profile of the `tracking` experiment.
pub fn tracking_distance() -> DistanceProfile {
    DistanceProfile::Piecewise(vec![
        (0.0, 4.0),
        (15.0, 2.5),
        (30.0, 5.0),
        (40.0, 6.5),
        (55.0, 3.0),
        (75.0, 5.5),
        (95.0, 4.0),
    ])
}

/// The distance profile of the `dose` experiment.
pub fn dose_distance() -> DistanceProfile {
    DistanceProfile::Piecewise(vec![(0.0, 4.0), (4.0, 6.0), (10.0, 3.0), (16.0, 4.0)])
}

/// The distance profile of a scenario by name (`tracking`, `dose`), for command lines.
pub fn named_distance_profile(name: &str) -> Option<DistanceProfile> {
    match name {
        "tracking" => Some(tracking_distance()),
        "dose" => Some(dose_distance()),
        _ => None,
    }
}

/// A Ts reference over time: what the controller node follows until a live change arrives on
/// `appj/{jet}/reference`, and what an experiment run tracks. Times are model time from the
/// start of control, s.
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// A constant Ts reference, °C.
    Constant(f64),
    /// Steps `(start_s, ts_c)`: each value holds until the next start.
    Steps(Vec<(f64, f64)>),
    /// The `tracking` experiment's reference.
    Tracking,
}

/// References the paper's jet accepts, °C: the soft Ts bounds of Table I, since a reference
/// outside them asks the controller to violate a constraint. Another jet's are its own Ts
/// bounds (`JetLimits::outputs.ts_c`).
pub const REFERENCE_RANGE_C: crate::limits::Interval = OUTPUT_BOUNDS.ts_c;

impl Reference {
    /// Checks every value the reference takes lies in `range` (the jet's Ts bounds), °C.
    pub fn check_within(&self, range: crate::limits::Interval) -> Result<(), String> {
        let values: Vec<f64> = match self {
            Self::Constant(r) => vec![*r],
            Self::Steps(steps) => steps.iter().map(|&(_, r)| r).collect(),
            Self::Tracking => TRACKING_REFERENCE.iter().map(|&(_, r)| r).collect(),
        };
        values
            .into_iter()
            .try_for_each(|r| check_reference_c(r, range).map(|_| ()))
    }

    /// The Ts reference at model time `t_s`, °C.
    pub fn at(&self, t_s: f64) -> f64 {
        match self {
            Self::Constant(r) => *r,
            Self::Steps(steps) => crate::schedule::value_at(steps, t_s),
            Self::Tracking => tracking_reference_c(t_s),
        }
    }
}

/// Checks that a reference value is one a jet of Ts bounds `range` may track, °C.
pub fn check_reference_c(ts_c: f64, range: crate::limits::Interval) -> Result<f64, String> {
    if range.contains(ts_c) {
        Ok(ts_c)
    } else {
        Err(format!(
            "reference {ts_c} °C is outside {}–{} °C (the jet's Ts bounds)",
            range.min, range.max
        ))
    }
}

impl std::str::FromStr for Reference {
    type Err = String;
    /// Reads `tracking`, a constant such as `39.5`, or steps `start_s:ts_c,…` such as
    /// `0:37,30:40`; each value within the range a Ts sensor can report (the jet's own bounds
    /// are checked by [`Reference::check_within`] once the jet is known).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim();
        if s == "tracking" {
            return Ok(Self::Tracking);
        }
        let context = |e: String| {
            format!(
                "reference {s:?}: {e} (expected `tracking`, a number in °C or `start_s:ts_c,…`)"
            )
        };
        if s.contains(':') {
            let steps = crate::schedule::parse_steps(s).map_err(context)?;
            if !crate::schedule::times_increase(&steps) {
                return Err(context("step times must be finite and increasing".into()));
            }
            for &(_, r) in &steps {
                check_reference_c(r, plausible_ts_c()).map_err(context)?;
            }
            return Ok(Self::Steps(steps));
        }
        let r = s
            .parse::<f64>()
            .map_err(|_| context(format!("{s:?} is not a number")))?;
        check_reference_c(r, plausible_ts_c())
            .map(Self::Constant)
            .map_err(context)
    }
}

/// The keys of a plant file that say how its experiments run on it, not its physics: a jet
/// whose reachable Ts lies away from the shared scenario's (the calibrated jets run at
/// 41–57 °C), or that was fitted at one distance, tracks its own reference there.
///
/// ```toml
/// tracking_reference = "0:52,25:48,55:50"   # as --reference takes it
/// tracking_distance = "4"                   # as --distance takes it, mm
/// ```
pub const SCENARIO_KEYS: [&str; 2] = ["tracking_reference", "tracking_distance"];

/// The `tracking` run of a plant file ([`SCENARIO_KEYS`]): the reference and the distance
/// profile its experiments take unless told otherwise; `None` for a key the file leaves out.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlantScenario {
    /// The Ts reference.
    pub reference: Option<Reference>,
    /// The distance profile.
    pub distance: Option<crate::plant::DistanceProfile>,
}

impl PlantScenario {
    /// Reads the scenario keys of a plant file (TOML text; `origin` names it in errors): a
    /// value that does not parse is refused with the key's name.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, String> {
        let table: toml::Table = toml::from_str(text).map_err(|e| format!("{origin}: {e}"))?;
        let text_of = |key: &str| -> Result<Option<String>, String> {
            match table.get(key) {
                None => Ok(None),
                Some(toml::Value::String(v)) => Ok(Some(v.clone())),
                Some(other) => Err(format!(
                    "{origin}: {key} must be a string such as \"0:52,25:48\", not {other}"
                )),
            }
        };
        let reference = text_of("tracking_reference")?
            .map(|v| {
                v.parse()
                    .map_err(|e| format!("{origin}: tracking_reference: {e}"))
            })
            .transpose()?;
        let distance = text_of("tracking_distance")?
            .map(|v| {
                v.parse()
                    .map_err(|e| format!("{origin}: tracking_distance: {e}"))
            })
            .transpose()?;
        Ok(Self {
            reference,
            distance,
        })
    }

    /// Reads the scenario keys of a plant file, its `base` resolved.
    pub fn load(path: &std::path::Path) -> Result<Self, String> {
        let text = crate::plant::read_plant_file(path).map_err(|e| e.to_string())?;
        Self::from_toml(&text, &path.display().to_string())
    }
}

/// What a Ts reference can be before the jet is known, °C: what a Ts sensor can report.
fn plausible_ts_c() -> crate::limits::Interval {
    let (min, max) = crate::signals::OutputSignal::Ts.plausible_range();
    crate::limits::Interval { min, max }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_has_holds_and_half_degree_per_second_ramps() {
        assert_eq!(tracking_reference_c(-1.0), 38.0);
        assert_eq!(tracking_reference_c(25.0), 38.0);
        assert!((tracking_reference_c(28.0) - 39.5).abs() < 1e-12);
        assert_eq!(tracking_reference_c(40.0), 41.0);
        assert!((tracking_reference_c(60.0) - 38.5).abs() < 1e-12);
        assert!((tracking_reference_c(89.0) - 38.0).abs() < 1e-12);
        assert_eq!(tracking_reference_c(200.0), 40.0);
        for w in TRACKING_REFERENCE.windows(2) {
            let slope = (w[1].1 - w[0].1) / (w[1].0 - w[0].0);
            assert!(slope == 0.0 || (slope.abs() - 0.5).abs() < 1e-12, "{w:?}");
        }
    }

    #[test]
    fn scenario_distances_follow_scenarios_md() {
        let d = tracking_distance();
        d.validate().unwrap();
        let expect = [
            (0.0, 4.0),
            (20.0, 2.5),
            (35.0, 5.0),
            (45.0, 6.5),
            (60.0, 3.0),
        ];
        for (t, want) in expect {
            assert_eq!(d.at(t), want, "t = {t}");
        }
        assert_eq!(d.at(80.0), 5.5);
        assert_eq!(d.at(119.5), 4.0);
        let dose = dose_distance();
        assert_eq!(
            (dose.at(3.5), dose.at(4.0), dose.at(12.0), dose.at(30.0)),
            (4.0, 6.0, 3.0, 4.0)
        );
    }

    /// A calibrated jet's file names its own tracking run; the shared jets' do not; a value
    /// that does not parse is refused with its key.
    #[test]
    fn a_plant_file_names_its_own_tracking_run() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let own =
            PlantScenario::load(&root.join("configs/plants/calibrated/mesbah-2022.toml")).unwrap();
        assert_eq!(
            own.reference,
            Some(Reference::Steps(vec![
                (0.0, 52.0),
                (25.0, 48.0),
                (55.0, 50.0)
            ]))
        );
        assert_eq!(own.distance, Some("4".parse().unwrap()));
        let shared = PlantScenario::load(&root.join("configs/plants/warm-lab.toml")).unwrap();
        assert_eq!(shared, PlantScenario::default());
        for (text, key) in [
            ("tracking_reference = \"0:52,10\"\n", "tracking_reference"),
            ("tracking_reference = 52.0\n", "tracking_reference"),
            ("tracking_distance = \"-1\"\n", "tracking_distance"),
        ] {
            let err = PlantScenario::from_toml(text, "jet.toml").unwrap_err();
            assert!(
                err.contains(key) && err.contains("jet.toml"),
                "{text}: {err}"
            );
        }
        // The plant's own reader leaves the keys to this one.
        crate::plant::PlantModel::from_toml("tracking_reference = \"40\"\n", "jet.toml").unwrap();
    }
}
