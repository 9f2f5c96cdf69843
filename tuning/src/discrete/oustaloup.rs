//! Oustaloup's recursive approximation of `s^α` on a band.

use crate::error::{Result, TuningError, in_open, positive};
use num_complex::Complex64;

/// A continuous zero-pole-gain model `g·Π(s − zᵢ)/Π(s − pⱼ)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Zpk {
    /// Zeros.
    pub zeros: Vec<Complex64>,
    /// Poles.
    pub poles: Vec<Complex64>,
    /// Gain.
    pub gain: f64,
}

impl Zpk {
    /// `Z(jω)`.
    pub fn response(&self, w: f64) -> Complex64 {
        let s = Complex64::new(0.0, w);
        let num: Complex64 = self.zeros.iter().map(|z| s - z).product();
        let den: Complex64 = self.poles.iter().map(|p| s - p).product();
        num / den * self.gain
    }
}

/// `0 < wb < wh`.
fn check_band(wb: f64, wh: f64) -> Result<()> {
    positive("wb", wb)?;
    positive("wh", wh)?;
    if wh <= wb {
        return Err(TuningError::OutOfRange {
            name: "wh",
            value: wh,
            expected: "> wb",
        });
    }
    Ok(())
}

/// Oustaloup approximation of `s^α`, `|α| < 1`, order `n` (2n+1 zero/pole pairs)
/// on `[wb, wh]`: zeros `−ω'ₖ`, poles `−ωₖ`,
/// `ω'ₖ = wb (wh/wb)^{(k + n + (1 − α)/2)/(2n + 1)}`,
/// `ωₖ = wb (wh/wb)^{(k + n + (1 + α)/2)/(2n + 1)}`, gain `wh^α`.
pub fn oustaloup(alpha: f64, wb: f64, wh: f64, n: usize) -> Result<Zpk> {
    in_open(
        "alpha",
        alpha,
        -1.0,
        1.0,
        "|alpha| < 1 (split off the integer power first)",
    )?;
    check_band(wb, wh)?;
    let r = wh / wb;
    let m = (2 * n + 1) as f64;
    let mut zeros = Vec::with_capacity(2 * n + 1);
    let mut poles = Vec::with_capacity(2 * n + 1);
    for k in 0..(2 * n + 1) {
        let k = k as f64;
        zeros.push(Complex64::new(
            -wb * r.powf((k + (1.0 - alpha) / 2.0) / m),
            0.0,
        ));
        poles.push(Complex64::new(
            -wb * r.powf((k + (1.0 + alpha) / 2.0) / m),
            0.0,
        ));
    }
    Ok(Zpk {
        zeros,
        poles,
        gain: wh.powf(alpha),
    })
}

/// Refined (modified) Oustaloup approximation of `s^α`, `0 < α < 1`
/// (Xue, Zhao & Chen 2006, `b = 10`, `d = 9`):
/// `s'^α ≈ (b ω'h/d)^α · (d s'² + b ω'h s')/(d(1 − α)s'² + b ω'h s' + dα) · Π (s' + ω'ₖ)/(s' + ωₖ)`
/// with `ω'ₖ = (d ω'b/b)^{(α − 2k)/(2n+1)}`, `ωₖ = (b ω'h/d)^{(α + 2k)/(2n+1)}`, `k = −n..n`.
///
/// The formula holds on a band symmetric about 1 rad/s, so it is applied to
/// `s' = s/ω0`, `ω0 = √(wb·wh)`, `ω'h = 1/ω'b = √(wh/wb)`, and scaled back by `ω0^α`.
/// The gain is `(b ω'h/d)^α`: the often-quoted `(d ω'h/b)^α` is off by `(d/b)^{2α}`
/// (checked in the tests against `(jω)^α`).
pub fn refined_oustaloup(alpha: f64, wb: f64, wh: f64, n: usize) -> Result<Zpk> {
    in_open(
        "alpha",
        alpha,
        0.0,
        1.0,
        "0 < alpha < 1 (the fractional remainder)",
    )?;
    check_band(wb, wh)?;
    let (b, d) = (10.0, 9.0);
    let w0 = (wb * wh).sqrt();
    let whp = (wh / wb).sqrt();
    let wbp = 1.0 / whp;
    let m = (2 * n + 1) as f64;
    let mut zeros = Vec::with_capacity(2 * n + 3);
    let mut poles = Vec::with_capacity(2 * n + 3);
    for k in -(n as i64)..=(n as i64) {
        let k = k as f64;
        zeros.push(Complex64::new(
            -w0 * (d * wbp / b).powf((alpha - 2.0 * k) / m),
            0.0,
        ));
        poles.push(Complex64::new(
            -w0 * (b * whp / d).powf((alpha + 2.0 * k) / m),
            0.0,
        ));
    }
    // Quadratic factor in s: zeros 0 and −b ω'h ω0/d; poles of
    // s² + (b ω'h ω0/(d(1 − α))) s + α ω0²/(1 − α).
    zeros.push(Complex64::new(0.0, 0.0));
    zeros.push(Complex64::new(-b * whp * w0 / d, 0.0));
    let c1 = b * whp * w0 / (d * (1.0 - alpha));
    let c0 = alpha * w0 * w0 / (1.0 - alpha);
    let disc = Complex64::new(c1 * c1 - 4.0 * c0, 0.0).sqrt();
    // Stable root formula (no cancellation for the small root).
    let q = -0.5 * (c1 + disc);
    poles.push(q);
    poles.push(Complex64::new(c0, 0.0) / q);
    Ok(Zpk {
        zeros,
        poles,
        gain: w0.powf(alpha) * (b * whp / d).powf(alpha) / (1.0 - alpha),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frequency::jw_pow;

    #[test]
    fn oustaloup_is_accurate_inside_the_band() {
        for &alpha in &[-0.7, -0.3, 0.4, 0.9] {
            let z = oustaloup(alpha, 1e-3, 1e3, 5).expect("ok");
            for &w in &[0.1, 1.0, 10.0] {
                let exact = jw_pow(w, alpha);
                let e = (z.response(w) - exact).norm() / exact.norm();
                assert!(e < 0.02, "alpha {alpha} w {w}: {e}");
            }
        }
    }

    #[test]
    fn refined_oustaloup_is_more_accurate_near_the_band_edges() {
        for &(alpha, wb, wh) in &[(0.5, 1e-3, 1e3), (0.068, 4e-5, 400.0), (0.3, 0.1, 1e3)] {
            let r = refined_oustaloup(alpha, wb, wh, 5).expect("ok");
            let o = oustaloup(alpha, wb, wh, 5).expect("ok");
            let err = |z: &Zpk, w: f64| {
                let exact = jw_pow(w, alpha);
                (z.response(w) - exact).norm() / exact.norm()
            };
            let w0 = (wb * wh).sqrt();
            assert!(err(&r, w0) < 1e-3, "centre: {}", err(&r, w0));
            // Within a decade of the top edge the refined filter wins.
            let top = wh / 3.0;
            assert!(
                err(&r, top) < err(&o, top),
                "{alpha}: {} vs {}",
                err(&r, top),
                err(&o, top)
            );
            assert!(err(&r, top) < 0.03, "{alpha}: {}", err(&r, top));
        }
    }
}
