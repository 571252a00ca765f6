//! The CEM43 thermal dose of plant-model.md: cumulative equivalent minutes at 43 °C.

/// Temperature below which no dose accrues, °C.
pub const DOSE_THRESHOLD_C: f64 = 35.0;

/// Dose in equivalent minutes delivered by `dt_s` seconds at surface temperature `ts_c` (°C):
/// `0.5^(43 − Ts) · δt[min]` for Ts ≥ 35 °C, else nothing.
pub fn cem_increment_min(ts_c: f64, dt_s: f64) -> f64 {
    if ts_c >= DOSE_THRESHOLD_C {
        0.5f64.powf(43.0 - ts_c) * dt_s / 60.0
    } else {
        0.0
    }
}

/// A running CEM43 dose, in equivalent minutes at 43 °C.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ThermalDose {
    cem_min: f64,
}

impl ThermalDose {
    /// Adds the dose of one sample of `dt_s` seconds at `ts_c` (°C); returns the new total.
    pub fn accumulate(&mut self, ts_c: f64, dt_s: f64) -> f64 {
        self.cem_min += cem_increment_min(ts_c, dt_s);
        self.cem_min
    }

    /// The dose delivered so far, equivalent minutes at 43 °C.
    pub fn cem_min(&self) -> f64 {
        self.cem_min
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_minute_at_43_is_one_equivalent_minute() {
        let mut dose = ThermalDose::default();
        for _ in 0..120 {
            dose.accumulate(43.0, 0.5);
        }
        assert!((dose.cem_min() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn each_degree_halves_the_rate_and_nothing_below_35() {
        let r41 = cem_increment_min(41.0, 0.5);
        let r42 = cem_increment_min(42.0, 0.5);
        assert!((r42 / r41 - 2.0).abs() < 1e-12);
        assert!((cem_increment_min(35.0, 30.0) - 0.5f64.powi(8) * 0.5).abs() < 1e-15);
        assert_eq!(cem_increment_min(34.99, 0.5), 0.0);
    }
}
