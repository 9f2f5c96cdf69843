//! The detection steps of afopi section 2: gain, oscillation period (5 %
//! noise margin), settling time (2 % band), maximum dead time, and a noise
//! estimate. Detection runs on a lightly smoothed copy under noise; the areas
//! use the raw samples (errata).

use serde::Serialize;

/// What the detection steps found on the unit-step record.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Features {
    /// Gain: mean of the last `max(10, N/20)` samples (eq. 3 read as a mean).
    pub gain: f64,
    /// Oscillation period `Tp` (s); 0 for an overdamped response.
    pub tp: f64,
    /// Settling time `Tm` into the 2 % band (s, from the step).
    pub tm: f64,
    /// Upper bound of the dead-time search `τd,max` (s).
    pub dead_time_max: f64,
    /// Output noise standard deviation, relative to the output step `|K·Δu|`.
    pub noise_relative: f64,
    /// Half-width (samples) of the moving average used for detection.
    pub smoothing: usize,
    /// The output first moves against its final direction (inverse response).
    pub inverse_response: bool,
    /// The last 15 % of the record lies inside the settling band.
    pub settled: bool,
    /// Leading samples before the output leaves its noise band (the stretch
    /// a record without pre-step samples takes its baseline from).
    #[serde(skip)]
    pub(crate) quiet: usize,
}

/// Robust noise σ from second differences (`Var(Δ²n) = 6σ²` for white
/// noise; the median ignores the smooth transient).
pub(crate) fn noise_sigma(y: &[f64]) -> f64 {
    let mut d2: Vec<f64> = y
        .windows(3)
        .map(|w| (w[2] - 2.0 * w[1] + w[0]).abs())
        .collect();
    if d2.is_empty() {
        return 0.0;
    }
    let mid = d2.len() / 2;
    let (_, median, _) = d2.select_nth_unstable_by(mid, f64::total_cmp);
    1.4826 * *median / 6f64.sqrt()
}

/// The level that white noise of standard deviation `sigma` exceeds with a
/// probability well below 1 % anywhere in `n` samples: the expected maximum
/// of `n` normal variates, `σ·√(2 ln n)`, plus 1.5 σ.
pub(crate) fn noise_level(sigma: f64, n: usize) -> f64 {
    sigma * ((2.0 * (n.max(2) as f64).ln()).sqrt() + 1.5)
}

fn moving_average(y: &[f64], half: usize) -> Vec<f64> {
    if half == 0 {
        return y.to_vec();
    }
    let n = y.len();
    let mut prefix = Vec::with_capacity(n + 1);
    prefix.push(0.0);
    for &v in y {
        prefix.push(prefix.last().copied().unwrap_or(0.0) + v);
    }
    (0..n)
        .map(|i| {
            let lo = i.saturating_sub(half);
            let hi = (i + half + 1).min(n);
            (prefix[hi] - prefix[lo]) / (hi - lo) as f64
        })
        .collect()
}

/// Runs the detection steps on a unit-step record whose gain is positive
/// (the caller flips the sign of a negative-gain record).
pub(crate) fn detect(t: &[f64], y: &[f64], sigma: f64) -> Features {
    let n = y.len();
    let gain = mean(&y[n - (n / 20).max(10).min(n)..]);
    let relative = sigma / gain.abs().max(f64::MIN_POSITIVE);
    let smoothing = if relative > 0.002 {
        (n / 200).clamp(1, 25)
    } else {
        0
    };
    let ys = moving_average(y, smoothing);
    let sigma_s = sigma / ((2 * smoothing + 1) as f64).sqrt();

    // Oscillation period: the first two maxima (5 % margin against fake oscillation).
    let peak = argmax(&ys, 0, n);
    let mut tp = 0.0;
    if ys[peak] > 1.05 * gain + 2.0 * sigma_s && peak + 2 < n {
        let trough = argmin(&ys, peak, n);
        let second = argmax(&ys, trough, n);
        tp = if second > trough && ys[second] - ys[trough] > 3.0 * sigma_s && ys[second] > gain {
            t[second] - t[peak]
        } else {
            2.0 * (t[trough] - t[peak])
        };
    }

    // Settling time: from here on the response stays in the 2 % band.
    let band = (0.02 * gain).max(4.0 * sigma_s);
    let tm = match ys.iter().rposition(|v| (v - gain).abs() > band) {
        Some(i) if i + 1 < n => t[i + 1],
        Some(_) => t[n - 1],
        None => t[0],
    };
    let settled = tm <= t[0] + 0.85 * (t[n - 1] - t[0]);

    // Maximum dead time (afopi: the first sample at 2 % of K), past any
    // inverse response. Under noise both levels are raised to what the noise
    // alone cannot reach on this record (`noise_level`), so that a noise spike
    // neither raises an inverse-response flag nor ends the dead-time search
    // before the true dead time; the smoothing half-width is added because a
    // centred average can only cross early.
    // A crossing counts when the output stays beyond the level for a full
    // averaging window and a few samples more (a step response, once risen,
    // does not fall back within that time).
    let hold = 2 * smoothing + 3;
    let rise_index = |level: f64, from: usize| {
        let mut run = 0;
        ys[from..]
            .iter()
            .position(|&v| {
                run = if v >= level { run + 1 } else { 0 };
                run >= hold
            })
            .map_or(peak, |i| from + i + 1 - hold)
    };
    let low = (0.02 * gain).max(noise_level(sigma_s, n));
    let first_rise = rise_index(low, 0);
    // A wrong-way move is one that goes beyond the noise before the output
    // leaves its noise band upwards.
    let negative = ys[..first_rise.max(1)].iter().rposition(|&v| v < -low);
    let start = negative.map_or(0, |i| i + 1);
    let rise = rise_index(low, start);
    // The quiet stretch is measured from the first full averaging window,
    // not from the baseline, which may be off on a record without pre-step
    // samples.
    let reference = ys[smoothing.min(n - 1)];
    let quiet = ys[..first_rise]
        .iter()
        .position(|v| (v - reference).abs() >= low)
        .unwrap_or(first_rise)
        .saturating_sub(smoothing);
    let dead_time_max = t[(rise + smoothing).min(n - 1)];

    Features {
        gain,
        tp,
        tm,
        dead_time_max,
        noise_relative: relative,
        smoothing,
        inverse_response: negative.is_some(),
        settled,
        quiet,
    }
}

fn argmax(v: &[f64], from: usize, to: usize) -> usize {
    (from..to)
        .max_by(|&a, &b| v[a].total_cmp(&v[b]))
        .unwrap_or(from)
}

fn argmin(v: &[f64], from: usize, to: usize) -> usize {
    (from..to)
        .min_by(|&a, &b| v[a].total_cmp(&v[b]))
        .unwrap_or(from)
}

/// The mean of `v`.
pub(crate) fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::identify::model::StepModel;

    #[test]
    fn detects_period_settling_and_dead_time() {
        let m = StepModel::Sopdt {
            k: 1.0,
            wn: 2.0,
            zeta: 0.2,
            delay: 0.5,
        };
        let t: Vec<f64> = (0..4000).map(|i| f64::from(i) * 0.01).collect();
        let y: Vec<f64> = t.iter().map(|&v| m.response(v)).collect();
        let f = detect(&t, &y, noise_sigma(&y));
        let tp = 2.0 * std::f64::consts::PI / (2.0 * (1.0f64 - 0.04).sqrt());
        assert!((f.tp - tp).abs() < 0.02, "{}", f.tp);
        // 2 % settling of an envelope e^{-ζωn t}: about ln(50)/(ζωn) after the delay.
        assert!(f.tm > 0.5 + 7.0 && f.tm < 0.5 + 10.5, "{}", f.tm);
        assert!(
            f.dead_time_max >= 0.5 && f.dead_time_max < 0.7,
            "{}",
            f.dead_time_max
        );
        assert!(f.settled && !f.inverse_response);
        assert!(f.noise_relative < 1e-3);
    }
}
