//! Tip-to-surface distance profiles d(t), in mm over time in s from the start of control.

use serde::{Deserialize, Serialize};
use std::str::FromStr;

/// A distance schedule: constant, or piecewise constant with steps at given times.
///
/// Before the first step time (including negative times, when the plant settles before control
/// starts) the profile holds its first value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DistanceProfile {
    /// The same distance at all times, mm.
    Constant(f64),
    /// `(start_s, d_mm)` pairs in increasing start time; each value holds until the next start.
    Piecewise(Vec<(f64, f64)>),
}

/// Why a distance profile was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileError {
    /// A distance that is not a finite positive number of millimetres.
    #[error("distance {0} mm is not a finite value > 0")]
    BadDistance(f64),
    /// Step times that are not finite and strictly increasing.
    #[error("step times must be finite and strictly increasing (got {0:?})")]
    BadTimes(Vec<f64>),
    /// A piecewise profile with no steps.
    #[error("a piecewise profile needs at least one step")]
    Empty,
    /// Text that is neither a number, a scenario name nor `t:d,t:d,…`.
    #[error("cannot read distance profile {text:?}: {reason}")]
    Syntax {
        /// The text given.
        text: String,
        /// What was wrong with it.
        reason: String,
    },
}

impl DistanceProfile {
    /// A piecewise profile from `(start_s, d_mm)` steps, validated.
    pub fn piecewise(steps: Vec<(f64, f64)>) -> Result<Self, ProfileError> {
        let profile = Self::Piecewise(steps);
        profile.validate()?;
        Ok(profile)
    }

    /// A random profile like the open-loop experiment's (`appj gen-data`): levels uniform in
    /// 2–7 mm, each held 5–50 s, over `duration_s` seconds (the last level holds after it),
    /// drawn from `seed`. For identification runs of a simulated jet, which must see every
    /// distance.
    pub fn random(seed: u64, duration_s: f64) -> Self {
        use rand::SeedableRng;
        let gen = crate::data::GenerateSettings::default();
        let range = crate::limits::DISTANCE_RANGE_MM;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut level =
            crate::data::generate::HeldUniform::new(range.min, range.max, gen.distance_hold);
        let samples = (duration_s / super::SAMPLE_TIME_S).ceil().max(1.0) as usize;
        let mut steps: Vec<(f64, f64)> = Vec::new();
        for k in 0..samples {
            let d = level.next(&mut rng);
            if steps.last().is_none_or(|&(_, last)| last != d) {
                steps.push((k as f64 * super::SAMPLE_TIME_S, d));
            }
        }
        Self::Piecewise(steps)
    }

    /// Checks every distance is finite and positive and step times increase.
    pub fn validate(&self) -> Result<(), ProfileError> {
        let check = |d: f64| {
            if d.is_finite() && d > 0.0 {
                Ok(())
            } else {
                Err(ProfileError::BadDistance(d))
            }
        };
        match self {
            Self::Constant(d) => check(*d),
            Self::Piecewise(steps) => {
                if steps.is_empty() {
                    return Err(ProfileError::Empty);
                }
                steps.iter().try_for_each(|&(_, d)| check(d))?;
                if !crate::schedule::times_increase(steps) {
                    return Err(ProfileError::BadTimes(steps.iter().map(|s| s.0).collect()));
                }
                Ok(())
            }
        }
    }

    /// The distance at time `t_s`, mm.
    pub fn at(&self, t_s: f64) -> f64 {
        match self {
            Self::Constant(d) => *d,
            Self::Piecewise(steps) => crate::schedule::value_at(steps, t_s),
        }
    }
}

impl FromStr for DistanceProfile {
    type Err = ProfileError;

    /// Reads `4.5` (constant), `0:4,15:2.5,30:5` (steps as `start_s:d_mm`), the name of a
    /// scenario whose profile to use (`tracking`, `dose`), or `random:SEED` (see
    /// [`DistanceProfile::random`], over 48 hours).
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let syntax = |reason: String| ProfileError::Syntax {
            text: text.to_owned(),
            reason,
        };
        let trimmed = text.trim();
        if let Some(seed) = trimmed.strip_prefix("random:") {
            let seed = seed
                .trim()
                .parse::<u64>()
                .map_err(|_| syntax("`random:SEED` needs a whole number as its seed".into()))?;
            return Ok(Self::random(seed, 48.0 * 3600.0));
        }
        if let Some(profile) = crate::scenario::named_distance_profile(trimmed) {
            return Ok(profile);
        }
        if !trimmed.contains(':') {
            let d: f64 = trimmed
                .parse()
                .map_err(|_| syntax("expected a number, `t:d,…` or a scenario name".into()))?;
            let profile = Self::Constant(d);
            profile.validate()?;
            return Ok(profile);
        }
        let steps = crate::schedule::parse_steps(trimmed).map_err(syntax)?;
        Self::piecewise(steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn piecewise_holds_each_value_until_the_next_step() {
        let p: DistanceProfile = "0:4, 15:2.5, 30:5".parse().unwrap();
        assert_eq!(p.at(-3.0), 4.0);
        assert_eq!(p.at(0.0), 4.0);
        assert_eq!(p.at(14.99), 4.0);
        assert_eq!(p.at(15.0), 2.5);
        assert_eq!(p.at(100.0), 5.0);
        assert_eq!("6".parse::<DistanceProfile>().unwrap().at(3.0), 6.0);
    }

    #[test]
    fn a_random_profile_is_seeded_and_stays_in_the_operating_range() {
        let a: DistanceProfile = "random:5".parse().unwrap();
        let b = DistanceProfile::random(5, 48.0 * 3600.0);
        assert_eq!(a, b);
        assert_ne!(a, DistanceProfile::random(6, 48.0 * 3600.0));
        a.validate().unwrap();
        let DistanceProfile::Piecewise(steps) = &a else {
            panic!("{a:?}")
        };
        assert!(steps.iter().all(|&(_, d)| (2.0..=7.0).contains(&d)));
        // Holds of 5–50 s: a few thousand levels in two days.
        assert!((3000..40_000).contains(&steps.len()), "{}", steps.len());
        assert!(steps.windows(2).all(|w| w[1].0 - w[0].0 >= 5.0));
    }

    #[test]
    fn bad_profiles_are_refused() {
        for text in [
            "", "abc", "0:4,0:5", "0:4,3:-1", "0:4,x:1", "-2", "nan", "0:4;5:2", "random:x",
        ] {
            assert!(
                text.parse::<DistanceProfile>().is_err(),
                "{text:?} accepted"
            );
        }
    }
}
