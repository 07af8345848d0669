//! Random processes of the simulator: the seeded streams, white Gaussian
//! vectors and the first-order Gauss–Markov process used for wind gusts.
//!
//! Each consumer owns its own `StdRng` derived from `[sim] seed` and a fixed
//! stream number, so switching one noise source on or off leaves the others'
//! draws unchanged.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

use flight_core::math::Vec3;

/// Stream numbers, one per consumer.
pub(crate) mod stream {
    pub const GYRO: u64 = 1;
    pub const ACCEL: u64 = 2;
    pub const MAG: u64 = 3;
    pub const WIND: u64 = 4;
    pub const FAULTS: u64 = 5;
    pub const VIBRATION: u64 = 6;
}

/// An independent, reproducible stream for `stream` under `seed`.
pub fn rng_for(seed: u64, stream: u64) -> StdRng {
    // splitmix-style mixing so seeds 1, 2, … do not give related streams
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    StdRng::seed_from_u64(z ^ (z >> 31))
}

#[inline]
pub fn normal(rng: &mut StdRng) -> f64 {
    rng.sample(StandardNormal)
}

/// Three independent N(0, σ²) draws (no draw when σ = 0, which keeps the
/// stream aligned only per configuration; a run is still reproducible).
#[inline]
pub fn normal3(rng: &mut StdRng, sigma: f64) -> Vec3 {
    if sigma == 0.0 {
        return Vec3::zeros();
    }
    Vec3::new(normal(rng), normal(rng), normal(rng)) * sigma
}

/// First-order Gauss–Markov vector process `ẋ = −x/τ + w`, stationary
/// standard deviation σ per axis, discretized exactly:
/// `x_{k+1} = a x_k + σ √(1 − a²) n_k`, `a = e^{−Δt/τ}`.
#[derive(Debug, Clone)]
pub struct GaussMarkov {
    a: f64,
    drive: f64,
    pub x: Vec3,
}

impl GaussMarkov {
    pub fn new(sigma: f64, tau_s: f64, dt_s: f64) -> Self {
        let a = (-dt_s / tau_s).exp();
        Self {
            a,
            drive: sigma * (1.0 - a * a).sqrt(),
            x: Vec3::zeros(),
        }
    }

    #[inline]
    pub fn step(&mut self, rng: &mut StdRng) -> Vec3 {
        if self.drive != 0.0 {
            self.x = self.x * self.a + normal3(rng, self.drive);
        }
        self.x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_markov_has_its_variance_and_correlation() {
        let (sigma, tau, dt) = (2.0, 0.5, 0.01);
        let mut g = GaussMarkov::new(sigma, tau, dt);
        let mut rng = rng_for(7, stream::WIND);
        let n = 200_000;
        let (mut s2, mut lag) = (0.0, 0.0);
        let lag_steps = 50; // one τ
        let mut hist = vec![0.0; lag_steps];
        for k in 0..n {
            let x = g.step(&mut rng).x;
            s2 += x * x;
            let old = hist[k % lag_steps];
            if k >= lag_steps {
                lag += x * old;
            }
            hist[k % lag_steps] = x;
        }
        let var = s2 / n as f64;
        let rho = lag / (n - lag_steps) as f64 / var;
        assert!(
            (var.sqrt() / sigma - 1.0).abs() < 0.05,
            "σ = {}",
            var.sqrt()
        );
        assert!((rho - (-1.0f64).exp()).abs() < 0.05, "ρ(τ) = {rho}");
    }

    #[test]
    fn streams_differ_and_repeat() {
        let a: f64 = normal(&mut rng_for(1, 1));
        let b: f64 = normal(&mut rng_for(1, 2));
        let c: f64 = normal(&mut rng_for(2, 1));
        assert_ne!(a, b);
        assert_ne!(a, c);
        assert_eq!(a, normal(&mut rng_for(1, 1)));
    }
}
