//! Piecewise-constant schedules written `start_s:value,start_s:value,…`: the plant's distance
//! profiles and the controller node's reference schedules share this one syntax and meaning.

/// Reads `start_s:value` steps separated by commas (`0:4, 15:2.5`); checks nothing but the
/// syntax, so each user validates its own values. The error says which part is wrong.
pub fn parse_steps(text: &str) -> Result<Vec<(f64, f64)>, String> {
    text.trim()
        .split(',')
        .map(|step| {
            let (t, v) = step
                .split_once(':')
                .ok_or_else(|| format!("step {:?} is not `start_s:value`", step.trim()))?;
            let number = |s: &str| {
                s.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("{:?} is not a number", s.trim()))
            };
            Ok((number(t)?, number(v)?))
        })
        .collect()
}

/// Whether the step times are finite and strictly increasing (and there is at least one step).
pub fn times_increase(steps: &[(f64, f64)]) -> bool {
    !steps.is_empty()
        && steps.iter().all(|s| s.0.is_finite())
        && steps.windows(2).all(|w| w[0].0 < w[1].0)
}

/// The value in force at `t_s`: that of the last step started by then, or the first value
/// before the first step. `steps` must not be empty.
pub fn value_at(steps: &[(f64, f64)], t_s: f64) -> f64 {
    steps
        .iter()
        .take_while(|(start, _)| *start <= t_s)
        .last()
        .unwrap_or(&steps[0])
        .1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_parse_and_hold_until_the_next_start() {
        let s = parse_steps(" 0:4, 15:2.5 ,30:5").unwrap();
        assert_eq!(s, vec![(0.0, 4.0), (15.0, 2.5), (30.0, 5.0)]);
        assert!(times_increase(&s));
        assert_eq!(value_at(&s, -1.0), 4.0);
        assert_eq!(value_at(&s, 15.0), 2.5);
        assert_eq!(value_at(&s, 99.0), 5.0);
        assert!(!times_increase(&[(0.0, 1.0), (0.0, 2.0)]));
        assert!(!times_increase(&[]));
        for bad in ["0:4;5:2", "x:1", "0:", "4"] {
            assert!(parse_steps(bad).is_err(), "{bad:?} accepted");
        }
    }
}
