//! Seeded, reproducible Gaussian measurement noise (σ in °C on Ts and Tg).

use super::Outputs;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Zero-mean Gaussian noise added to the measured outputs; the same seed gives the same
/// sequence on every machine (ChaCha8 is portable, unlike `StdRng`).
#[derive(Debug, Clone)]
pub struct MeasurementNoise {
    rng: ChaCha8Rng,
    normal: Option<Normal<f64>>,
}

impl MeasurementNoise {
    /// Noise of standard deviation `std_c` (°C) from `seed`; `std_c = 0` gives exact
    /// measurements. Returns `None` for a negative or non-finite deviation.
    pub fn new(std_c: f64, seed: u64) -> Option<Self> {
        if !(std_c.is_finite() && std_c >= 0.0) {
            return None;
        }
        let normal = (std_c > 0.0).then(|| Normal::new(0.0, std_c).expect("σ checked above"));
        Some(Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            normal,
        })
    }

    /// No noise at all.
    pub fn none() -> Self {
        Self::new(0.0, 0).expect("zero deviation is valid")
    }

    /// The measured outputs for true outputs `y`.
    pub fn measure(&mut self, y: Outputs) -> Outputs {
        match &self.normal {
            None => y,
            Some(n) => Outputs {
                ts_c: y.ts_c + n.sample(&mut self.rng),
                tg_c: y.tg_c + n.sample(&mut self.rng),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_noise_and_right_spread() {
        let y = Outputs {
            ts_c: 40.0,
            tg_c: 50.0,
        };
        let mut a = MeasurementNoise::new(0.2, 7).unwrap();
        let mut b = MeasurementNoise::new(0.2, 7).unwrap();
        let samples: Vec<f64> = (0..20_000).map(|_| a.measure(y).ts_c - 40.0).collect();
        let again: Vec<f64> = (0..20_000).map(|_| b.measure(y).ts_c - 40.0).collect();
        assert_eq!(samples, again);
        let mean = samples.iter().sum::<f64>() / samples.len() as f64;
        let var = samples.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / samples.len() as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var.sqrt() - 0.2).abs() < 0.01, "std {}", var.sqrt());
        assert!(MeasurementNoise::new(-0.1, 0).is_none());
        assert_eq!(MeasurementNoise::none().measure(y), y);
    }
}
