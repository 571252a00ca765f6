//! How old a measurement is when it arrives, judged on the receiver's clock even when the
//! publisher's clock (the time of validity it stamps) is offset from it or jumps: jets and
//! controllers on several machines rarely share a synchronised clock.
//!
//! The transit `arrival − t_valid` of a sample is its delivery delay plus the clock offset; the
//! smallest transit of the recent samples estimates the offset, and a sample's age is its
//! transit beyond that. A consecutive sample whose time of validity moved by a different amount
//! than its arrival time, while it arrived on time and its own transit left the estimate, is a
//! jump of the publisher's clock: the estimate starts over from it instead of taking every
//! later sample for stale.

use std::collections::VecDeque;
use std::time::Duration;

/// Recent transits kept for the offset estimate.
const WINDOW: usize = 32;

/// The receiver's estimate of a publisher's clock offset.
#[derive(Debug, Clone, Default)]
pub struct SampleAge {
    /// Transits of the recent samples, ns (negative when the publisher's clock is ahead).
    transits: VecDeque<i128>,
    /// The last sample's time of validity and arrival, ns.
    last: Option<(u64, u64)>,
}

/// The verdict on one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Age {
    /// Delivery delay beyond the fastest recent one.
    pub age: Duration,
    /// Whether the publisher's clock jumped at this sample.
    pub clock_jumped: bool,
}

impl SampleAge {
    /// Forgets the estimate (a new publisher, or a new run of it).
    pub fn reset(&mut self) {
        self.transits.clear();
        self.last = None;
    }

    /// The age of a sample stamped `t_valid_ns` that arrived at `arrival_ns` (both ns since the
    /// Unix epoch, on the publisher's and the receiver's clock); `consecutive` if it follows the
    /// last sample in the sequence. A jump is a disagreement of more than `tolerance` between
    /// the two clocks' steps, with the arrival step itself within `tolerance` and the sample's
    /// transit more than `tolerance` away from the estimate.
    pub fn observe(
        &mut self,
        t_valid_ns: u64,
        arrival_ns: u64,
        consecutive: bool,
        tolerance: Duration,
    ) -> Age {
        let tol = tolerance.as_nanos() as i128;
        let transit = arrival_ns as i128 - t_valid_ns as i128;
        let estimate = self.transits.iter().copied().min().unwrap_or(transit);
        // The steps disagree also when the previous sample was the late one (a stop of the
        // machine or the network): only a sample whose own transit left the estimate is a jump.
        let jumped = match self.last {
            Some((t_prev, a_prev)) if consecutive => {
                let d_valid = t_valid_ns as i128 - t_prev as i128;
                let d_arrival = arrival_ns as i128 - a_prev as i128;
                d_arrival <= tol
                    && (d_valid - d_arrival).abs() > tol
                    && (transit - estimate).abs() > tol
            }
            _ => false,
        };
        if jumped {
            self.transits.clear();
        }
        self.last = Some((t_valid_ns, arrival_ns));
        let baseline = if jumped { transit } else { estimate };
        if self.transits.len() == WINDOW {
            self.transits.pop_front();
        }
        self.transits.push_back(transit);
        let age_ns = (transit - baseline).max(0);
        Age {
            age: Duration::from_nanos(u64::try_from(age_ns).unwrap_or(u64::MAX)),
            clock_jumped: jumped,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const TOL: Duration = Duration::from_millis(1000);

    #[test]
    fn a_steady_offset_is_no_age_and_a_late_delivery_is() {
        let mut a = SampleAge::default();
        // The publisher's clock is 5 s behind; deliveries take 2 ms.
        let offset = 5_000 * MS;
        for k in 0..10 {
            let t = 1_000_000 * MS + k * 500 * MS;
            let age = a.observe(t - offset, t + 2 * MS, k > 0, TOL);
            assert_eq!(age.age, Duration::ZERO, "sample {k}");
        }
        // A sample held up for 1.5 s on the way.
        let t = 1_000_000 * MS + 10 * 500 * MS;
        let late = a.observe(t - offset, t + 1_502 * MS, true, TOL);
        assert_eq!(late.age, Duration::from_millis(1500));
        assert!(!late.clock_jumped);
    }

    #[test]
    fn a_clock_jump_either_way_starts_the_estimate_over() {
        for jump in [-3_600_000i64, 7_000, -2_000] {
            let mut a = SampleAge::default();
            let mut t_pub = 1_000_000 * MS;
            let mut t_rx = t_pub;
            for k in 0..20 {
                if k == 10 {
                    t_pub = (t_pub as i64 + jump * MS as i64) as u64;
                }
                let age = a.observe(t_pub, t_rx + MS, k > 0, TOL);
                assert_eq!(age.age, Duration::ZERO, "jump {jump} ms, sample {k}");
                assert_eq!(age.clock_jumped, k == 10, "jump {jump} ms, sample {k}");
                t_pub += 500 * MS;
                t_rx += 500 * MS;
            }
        }
    }

    #[test]
    fn the_sample_after_a_late_one_is_not_a_jump() {
        // The machine stops for 1.2 s (seen here: a virtual machine stopped 17–50 ms at a
        // 20 ms period): the sample published before the stop arrives after it, and the
        // plant's next sample is published and delivered when the machine runs again.
        let mut a = SampleAge::default();
        let mut t = 1_000_000 * MS;
        for k in 0..5 {
            a.observe(t, t + MS, k > 0, TOL);
            t += 500 * MS;
        }
        let late = a.observe(t, t + 1_201 * MS, true, TOL);
        assert_eq!(late.age, Duration::from_millis(1200));
        let next = a.observe(t + 1_200 * MS, t + 1_202 * MS, true, TOL);
        assert_eq!(next.age, Duration::from_millis(1));
        assert!(!next.clock_jumped, "{next:?}");
        // And the estimate is kept: a later sample on time is of age 0.
        let on_time = a.observe(t + 1_700 * MS, t + 1_701 * MS, true, TOL);
        assert_eq!(on_time.age, Duration::ZERO);
    }

    #[test]
    fn a_backlog_after_a_stall_is_stale_not_a_jump() {
        let mut a = SampleAge::default();
        let mut t = 1_000_000 * MS;
        for k in 0..5 {
            a.observe(t, t + MS, k > 0, TOL);
            t += 500 * MS;
        }
        // The network stalls 3 s; then three samples arrive at once.
        let arrival = t + 3_000 * MS;
        for k in 0..3 {
            let age = a.observe(t, arrival, true, TOL);
            assert!(age.age > Duration::from_millis(1900), "sample {k}: {age:?}");
            assert!(!age.clock_jumped);
            t += 500 * MS;
        }
    }
}
