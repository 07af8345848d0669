//! Moments of inertia by the bifilar pendulum, Section 3.2.3: the body hangs
//! from two parallel strings, a small twist about one axis makes it oscillate,
//! and (3.18) turns the natural frequency of that oscillation into the moment
//! of inertia about the axis.
//!
//! The frequency comes from the FFT of the angle record (the thesis used
//! MATLAB's). Five significant digits (Table 3.2) need more than the raw bin
//! (1/T = 0.017 Hz for a 60 s record): the record is Hann-windowed and
//! zero-padded 8×, the highest bin is refined by a parabola through the log
//! magnitudes of it and its neighbours, and the result is polished by a
//! golden-section search of the windowed record's continuous spectrum
//! |Σ w x e^{−i2πft}| around it. For a decaying oscillation `e^{−σt}
//! cos(2πf t)` that maximum lies at f exactly: the window times the decay is
//! real and non-negative, so its spectrum peaks at zero offset.

use rustfft::{num_complex::Complex, FftPlanner};

use super::error::{positive, IdentificationError};

/// Records whose sample intervals all lie within this fraction of the mean
/// are used as they are; otherwise they are resampled (linear interpolation).
const UNIFORM_TOLERANCE: f64 = 1e-3;
/// An interval longer than this many mean intervals is a gap, not jitter.
const MAX_GAP_RATIO: f64 = 2.5;
/// Zero-padding factor of the coarse FFT.
const PAD: usize = 8;
/// Fewer samples than this cannot resolve anything.
const MIN_SAMPLES: usize = 32;
/// The peak must stand this far above the median spectrum (magnitude ratio).
const MIN_PEAK_TO_MEDIAN: f64 = 10.0;

/// (3.18): `I = d² m g / (16 π² l f_n²)`, kg·m².
///
/// `d` string spacing (m), `l` string length (m), `m` mass (kg), `g` gravity
/// (m/s²), `f_n` natural frequency (Hz). All must be finite and > 0.
pub fn bifilar_inertia(
    d_m: f64,
    l_m: f64,
    m_kg: f64,
    g_m_s2: f64,
    f_n_hz: f64,
) -> Result<f64, IdentificationError> {
    let d = positive("d", d_m)?;
    let l = positive("l", l_m)?;
    let m = positive("m", m_kg)?;
    let g = positive("g", g_m_s2)?;
    let f = positive("f_n", f_n_hz)?;
    let pi2 = core::f64::consts::PI * core::f64::consts::PI;
    Ok(d * d * m * g / (16.0 * pi2 * l * f * f))
}

/// The natural frequency found in a record and how it was found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrequencyEstimate {
    pub frequency_hz: f64,
    /// 1 / mean sample interval.
    pub sample_rate_hz: f64,
    pub duration_s: f64,
    pub samples: usize,
    /// The timestamps were not uniform: the record was resampled first.
    pub resampled: bool,
    /// Peak magnitude over the median magnitude of the searched band.
    pub peak_to_median: f64,
}

/// The dominant oscillation frequency of `angle(t_s)` (any angle unit).
///
/// `t_s` must be strictly increasing. Jittery timestamps are resampled onto
/// a uniform grid; a gap longer than 2.5 mean intervals is an error (split
/// the record there). The mean and frequencies below two cycles per record
/// (the window's main lobe around DC) are ignored.
pub fn natural_frequency_hz(
    t_s: &[f64],
    angle: &[f64],
) -> Result<FrequencyEstimate, IdentificationError> {
    let bad = |name, message: String| IdentificationError::BadRecord { name, message };
    if t_s.len() != angle.len() {
        return Err(bad(
            "angle",
            format!("{} values for {} times", angle.len(), t_s.len()),
        ));
    }
    let n = t_s.len();
    if n < MIN_SAMPLES {
        return Err(bad(
            "t_s",
            format!("{n} samples; at least {MIN_SAMPLES} are needed"),
        ));
    }
    if let Some(i) = t_s.iter().position(|t| !t.is_finite()) {
        return Err(bad("t_s", format!("sample {i} is not finite")));
    }
    if let Some(i) = angle.iter().position(|a| !a.is_finite()) {
        return Err(bad("angle", format!("sample {i} is not finite")));
    }
    let duration = t_s[n - 1] - t_s[0];
    let dt_mean = duration / (n - 1) as f64;
    let mut max_dev: f64 = 0.0;
    for (i, w) in t_s.windows(2).enumerate() {
        let dt = w[1] - w[0];
        if dt <= 0.0 {
            return Err(bad(
                "t_s",
                format!("not increasing at sample {} (t = {} s)", i + 1, w[1]),
            ));
        }
        if dt > MAX_GAP_RATIO * dt_mean {
            return Err(bad(
                "t_s",
                format!(
                    "gap of {dt:.6} s at t = {} s, more than {MAX_GAP_RATIO} mean intervals \
                     ({dt_mean:.6} s); split the record",
                    w[0]
                ),
            ));
        }
        max_dev = max_dev.max((dt - dt_mean).abs());
    }
    let resampled = max_dev > UNIFORM_TOLERANCE * dt_mean;
    let mut x: Vec<f64> = if resampled {
        resample_uniform(t_s, angle, dt_mean)
    } else {
        angle.to_vec()
    };

    // Remove the offset, then the Hann window.
    let mean = x.iter().sum::<f64>() / n as f64;
    let denom = (n - 1) as f64;
    for (k, v) in x.iter_mut().enumerate() {
        let w = 0.5 - 0.5 * (core::f64::consts::TAU * k as f64 / denom).cos();
        *v = (*v - mean) * w;
    }

    // Coarse peak: zero-padded FFT.
    let nfft = n.next_power_of_two() * PAD;
    let mut buf: Vec<Complex<f64>> = x.iter().map(|&v| Complex::new(v, 0.0)).collect();
    buf.resize(nfft, Complex::new(0.0, 0.0));
    FftPlanner::new().plan_fft_forward(nfft).process(&mut buf);
    let fs = 1.0 / dt_mean;
    let df = fs / nfft as f64;
    // Two cycles per record: the window's main lobe around DC.
    let k_lo = ((2.0 / (duration + dt_mean)) / df).ceil() as usize;
    let k_hi = nfft / 2 - 1;
    if k_lo + 2 >= k_hi {
        return Err(bad("t_s", "record too short to resolve a frequency".into()));
    }
    let mag: Vec<f64> = buf[..=k_hi].iter().map(|c| c.norm()).collect();
    let (k_peak, peak) = (k_lo..k_hi).fold((k_lo, 0.0), |(bk, bm), k| {
        if mag[k] > bm {
            (k, mag[k])
        } else {
            (bk, bm)
        }
    });
    let mut band: Vec<f64> = mag[k_lo..k_hi].to_vec();
    band.sort_by(f64::total_cmp);
    let median = band[band.len() / 2];
    let peak_to_median = if median > 0.0 {
        peak / median
    } else {
        f64::INFINITY
    };
    if !(peak > 0.0 && peak_to_median >= MIN_PEAK_TO_MEDIAN) {
        return Err(bad(
            "angle",
            format!("no clear oscillation (spectral peak only {peak_to_median:.1}× the median)"),
        ));
    }

    // Parabola through the log magnitudes (exact for a Gaussian-shaped lobe).
    let k_peak = k_peak.max(1);
    let (a, b, c) = (
        mag[k_peak - 1].max(1e-300).ln(),
        mag[k_peak].ln(),
        mag[k_peak + 1].max(1e-300).ln(),
    );
    let den = a - 2.0 * b + c;
    let delta = if den < 0.0 {
        (0.5 * (a - c) / den).clamp(-0.5, 0.5)
    } else {
        0.0
    };
    let f0 = (k_peak as f64 + delta) * df;

    // Polish: maximise the continuous spectrum of the windowed record.
    let power = |f: f64| {
        let w = -core::f64::consts::TAU * f * dt_mean;
        let (mut re, mut im) = (0.0, 0.0);
        for (k, v) in x.iter().enumerate() {
            let (s, c) = (w * k as f64).sin_cos();
            re += v * c;
            im += v * s;
        }
        re * re + im * im
    };
    let frequency_hz = golden_max(power, f0 - df, f0 + df, 1e-10 * fs);
    Ok(FrequencyEstimate {
        frequency_hz,
        sample_rate_hz: fs,
        duration_s: duration,
        samples: n,
        resampled,
        peak_to_median,
    })
}

/// Linear interpolation of `(t, y)` at `t[0] + k dt`, k = 0..len.
fn resample_uniform(t: &[f64], y: &[f64], dt: f64) -> Vec<f64> {
    let n = t.len();
    let mut out = Vec::with_capacity(n);
    let mut j = 0;
    for k in 0..n {
        let tk = if k + 1 == n {
            t[n - 1]
        } else {
            t[0] + k as f64 * dt
        };
        while j + 2 < n && t[j + 1] < tk {
            j += 1;
        }
        let s = ((tk - t[j]) / (t[j + 1] - t[j])).clamp(0.0, 1.0);
        out.push(y[j] + s * (y[j + 1] - y[j]));
    }
    out
}

/// Golden-section search for the maximum of a unimodal `f` on `[lo, hi]`.
fn golden_max(f: impl Fn(f64) -> f64, mut lo: f64, mut hi: f64, tol: f64) -> f64 {
    let r = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = hi - r * (hi - lo);
    let mut x2 = lo + r * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    while hi - lo > tol {
        if f1 < f2 {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + r * (hi - lo);
            f2 = f(x2);
        } else {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - r * (hi - lo);
            f1 = f(x1);
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    /// Table 3.2, three tests each (roll, pitch, yaw).
    const TABLE_3_2: [[f64; 3]; 3] = [
        [1.06673, 1.06732, 1.06589],
        [1.00344, 1.00102, 1.00339],
        [1.28866, 1.28874, 1.28623],
    ];
    /// m, l of Section 3.2.3 and d for roll, pitch, yaw.
    const M: f64 = 1.3913;
    const L: f64 = 0.540;
    const D: [f64; 3] = [0.285, 0.285, 0.430];

    fn round_to(x: f64, decimals: i32) -> f64 {
        let s = 10f64.powi(decimals);
        (x * s).round() / s
    }

    /// A pendulum log as a real one looks: `rate_hz` for `duration_s`, a
    /// decaying oscillation, a DC offset, sensor noise; optional time jitter.
    fn record(
        f_hz: f64,
        rate_hz: f64,
        duration_s: f64,
        jitter_s: f64,
        seed: u64,
    ) -> (Vec<f64>, Vec<f64>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let noise = Normal::new(0.0, 0.05).unwrap();
        let phase = rng.random_range(0.0..core::f64::consts::TAU);
        let n = (duration_s * rate_hz) as usize;
        let mut t = Vec::with_capacity(n);
        let mut y = Vec::with_capacity(n);
        for k in 0..n {
            let tk = k as f64 / rate_hz
                + if jitter_s > 0.0 {
                    rng.random_range(-jitter_s..jitter_s)
                } else {
                    0.0
                };
            // 5° initial swing, decay time 25 s, 2° offset, 0.05° noise
            let a = 5.0 * (-tk / 25.0).exp() * (core::f64::consts::TAU * f_hz * tk + phase).cos()
                + 2.0
                + noise.sample(&mut rng);
            t.push(tk);
            y.push(a);
        }
        (t, y)
    }

    #[test]
    fn table_3_2_averages_to_3_19_and_gives_3_20() {
        let expect_f = [1.06665, 1.00262, 1.28788];
        let expect_i = [0.0114, 0.0129, 0.0178];
        for axis in 0..3 {
            let f = TABLE_3_2[axis].iter().sum::<f64>() / 3.0;
            assert_eq!(round_to(f, 5), expect_f[axis], "axis {axis}: {f}");
            let i = bifilar_inertia(D[axis], L, M, 9.81, expect_f[axis]).unwrap();
            assert_eq!(round_to(i, 4), expect_i[axis], "axis {axis}: {i}");
        }
    }

    #[test]
    fn frequency_of_a_realistic_record_within_1e_4_hz() {
        // 100 Hz, 60 s: the raw FFT bin is 0.0167 Hz wide.
        for (k, &f) in [1.06665, 1.00262, 1.28788].iter().enumerate() {
            let (t, y) = record(f, 100.0, 60.0, 0.0, 7 + k as u64);
            let est = natural_frequency_hz(&t, &y).unwrap();
            assert!(!est.resampled);
            let err = (est.frequency_hz - f).abs();
            println!(
                "f = {f} Hz: estimate {:.7} Hz, error {err:.1e} Hz",
                est.frequency_hz
            );
            assert!(
                err < 1e-4,
                "f = {f}: got {} (err {err:.2e})",
                est.frequency_hz
            );
            assert!((est.sample_rate_hz - 100.0).abs() < 1e-9);
            // and the chain to (3.20)
            let i = bifilar_inertia(D[k], L, M, 9.81, est.frequency_hz).unwrap();
            assert_eq!(round_to(i, 4), [0.0114, 0.0129, 0.0178][k]);
        }
    }

    #[test]
    fn jittery_timestamps_are_resampled() {
        let f = 1.06665;
        let (t, y) = record(f, 100.0, 60.0, 0.002, 3);
        let est = natural_frequency_hz(&t, &y).unwrap();
        assert!(est.resampled);
        println!("jittered: estimate {:.7} Hz (true {f})", est.frequency_hz);
        assert!((est.frequency_hz - f).abs() < 1e-4, "{}", est.frequency_hz);
    }

    #[test]
    fn bad_records_are_named() {
        let (t, y) = record(1.0, 100.0, 20.0, 0.0, 1);
        // length mismatch
        let e = natural_frequency_hz(&t, &y[1..]).unwrap_err().to_string();
        assert!(e.starts_with("angle"), "{e}");
        // too short
        let e = natural_frequency_hz(&t[..10], &y[..10])
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("t_s") && e.contains("10 samples"), "{e}");
        // time going back
        let mut tb = t.clone();
        tb[100] = tb[99];
        let e = natural_frequency_hz(&tb, &y).unwrap_err().to_string();
        assert!(e.contains("not increasing at sample 100"), "{e}");
        // a gap
        let mut tg = t.clone();
        for v in &mut tg[500..] {
            *v += 1.0;
        }
        let e = natural_frequency_hz(&tg, &y).unwrap_err().to_string();
        assert!(e.contains("gap"), "{e}");
        // NaN
        let mut yn = y.clone();
        yn[5] = f64::NAN;
        let e = natural_frequency_hz(&t, &yn).unwrap_err().to_string();
        assert!(e.contains("sample 5"), "{e}");
        // noise only: no oscillation to find
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let noise = Normal::new(0.0, 1.0).unwrap();
        let yr: Vec<f64> = t.iter().map(|_| noise.sample(&mut rng)).collect();
        let e = natural_frequency_hz(&t, &yr).unwrap_err().to_string();
        assert!(e.contains("no clear oscillation"), "{e}");
    }

    #[test]
    fn bifilar_rejects_bad_values_by_name() {
        let e = bifilar_inertia(0.285, -0.54, M, 9.81, 1.0).unwrap_err();
        assert!(e.to_string().starts_with("l:"), "{e}");
        let e = bifilar_inertia(0.285, 0.54, M, 9.81, 0.0).unwrap_err();
        assert!(e.to_string().starts_with("f_n:"), "{e}");
    }
}
