//! From `C(s)` to second-order sections: Oustaloup on each fractional
//! remainder, Tustin with pre-warping, terms summed in `w = z − 1`.

use super::oustaloup::{Zpk, oustaloup, refined_oustaloup};
use super::sos::Section;
use crate::controller::Controller;
use crate::error::{Result, TuningError};
use crate::poly::{Polynomial, convolve};
use num_complex::Complex64;

/// A discrete term `G·Π(z − zᵢ)/Π(z − pⱼ)` with roots stored as `δ = root − 1`
/// (accurate for roots crowding z = 1, where `z` itself would round).
#[derive(Debug, Clone)]
pub(super) struct DTerm {
    pub gain: f64,
    pub zeros: Vec<Complex64>,
    pub poles: Vec<Complex64>,
}

/// `c·s^α` → continuous ZPK: `s^⌊α⌋` exactly (zeros/poles at 0), the
/// remainder `s^{α − ⌊α⌋}` by Oustaloup on `[wb, wh]`.
fn power_term(c: f64, alpha: f64, wb: f64, wh: f64, n: usize, refined: bool) -> Result<Zpk> {
    let mut int = alpha.floor();
    let mut frac = alpha - int;
    // An integration order above 1 (s^-1.056 of a PI^λ with λ > 1) split as
    // s^-2 · s^0.944 puts a double pole at z = 1 against a near-differentiator:
    // the pair nearly cancels and the sum of terms loses it to rounding (the
    // loop diverges). Split it as s^-1 · s^-0.056 instead; the refined filter
    // needs a positive fraction and keeps the floor split.
    if alpha < -1.0 && frac > 1e-12 && !refined {
        int += 1.0;
        frac -= 1.0;
    }
    let mut z = if frac.abs() < 1e-12 {
        Zpk {
            zeros: vec![],
            poles: vec![],
            gain: 1.0,
        }
    } else if refined {
        refined_oustaloup(frac, wb, wh, n)?
    } else {
        oustaloup(frac, wb, wh, n)?
    };
    let origin = Complex64::new(0.0, 0.0);
    for _ in 0..(int.abs() as usize) {
        if int > 0.0 {
            z.zeros.push(origin);
        } else {
            z.poles.push(origin);
        }
    }
    // The refined filter has a zero at s = 0; against an integrator it cancels
    // exactly (left in, the pair would sit on z = 1 and spoil the sum).
    while let (Some(i), Some(j)) = (
        z.zeros.iter().position(|r| *r == origin),
        z.poles.iter().position(|r| *r == origin),
    ) {
        z.zeros.swap_remove(i);
        z.poles.swap_remove(j);
    }
    z.gain *= c;
    Ok(z)
}

/// Tustin with pre-warping at `wp`: `s = k(z − 1)/(z + 1)`, `k = wp/tan(wp Ts/2)`.
/// A root `r` maps to `δ = z − 1 = 2r/(k − r)`; missing zeros or poles go to z = −1 (δ = −2).
fn tustin(z: &Zpk, ts: f64, wp: f64) -> DTerm {
    let k = wp / (wp * ts / 2.0).tan();
    let map = |r: &Complex64| 2.0 * r / (k - r);
    // Conjugate pairs make the product real.
    let num: Complex64 = z.zeros.iter().map(|r| k - r).product();
    let den: Complex64 = z.poles.iter().map(|r| k - r).product();
    let gain = z.gain * (num / den).re;
    let mut zeros: Vec<Complex64> = z.zeros.iter().map(map).collect();
    let mut poles: Vec<Complex64> = z.poles.iter().map(map).collect();
    let minus_one = Complex64::new(-2.0, 0.0);
    while zeros.len() < poles.len() {
        zeros.push(minus_one);
    }
    while poles.len() < zeros.len() {
        poles.push(minus_one);
    }
    DTerm { gain, zeros, poles }
}

/// Monic polynomial in `w` with the given roots (complex roots in conjugate pairs).
fn monic(roots: &[Complex64]) -> Vec<f64> {
    let mut p = vec![Complex64::new(1.0, 0.0)];
    for r in roots {
        let mut next = vec![Complex64::new(0.0, 0.0); p.len() + 1];
        for (i, c) in p.iter().enumerate() {
            next[i + 1] += c; // ascending: multiply by (w − r)
            next[i] -= c * r;
        }
        p = next;
    }
    p.iter().map(|c| c.re).collect()
}

fn add_scaled(acc: &mut Vec<f64>, p: &[f64], g: f64) {
    if acc.len() < p.len() {
        acc.resize(p.len(), 0.0);
    }
    for (a, b) in acc.iter_mut().zip(p) {
        *a += g * b;
    }
}

/// Sums terms. Poles are the union, kept exact. The zeros are those of
/// `f(w) = d + Σ rᵢ/(w − δᵢ)` (partial fractions in `w = z − 1`): with real,
/// simple poles one root lies between consecutive poles wherever `f` changes
/// sign, found by bisection to full relative precision. Expanding into a
/// polynomial instead loses the roots near z = 1 (errata: poles within 1e-5
/// of z = 1); that route is only the fallback for complex or repeated poles.
pub(super) fn sum_terms(terms: &[DTerm]) -> Result<DTerm> {
    let poles: Vec<Complex64> = terms.iter().flat_map(|t| t.poles.iter().copied()).collect();
    if let Some(zeros) = secular_zeros(terms) {
        let d: f64 = terms.iter().map(|t| t.gain).sum();
        return Ok(DTerm {
            gain: d,
            zeros,
            poles,
        });
    }
    let dens: Vec<Vec<f64>> = terms.iter().map(|t| monic(&t.poles)).collect();
    let mut num = vec![0.0];
    for (k, t) in terms.iter().enumerate() {
        let mut p = monic(&t.zeros);
        for (j, d) in dens.iter().enumerate() {
            if j != k {
                p = convolve(&p, d);
            }
        }
        add_scaled(&mut num, &p, t.gain);
    }
    let poly = Polynomial::from_ascending(num);
    let gain = poly.leading();
    if gain == 0.0 || !gain.is_finite() {
        return Err(TuningError::Numerical {
            what: "discretisation",
            reason: "the summed numerator vanished".into(),
        });
    }
    Ok(DTerm {
        gain,
        zeros: poly.roots()?,
        poles,
    })
}

/// Zeros of `Σ Tₖ` by the secular equation, or `None` if the structure does
/// not allow it (complex or repeated poles, or a root count that does not add up).
fn secular_zeros(terms: &[DTerm]) -> Option<Vec<Complex64>> {
    let mut residues: Vec<(f64, f64)> = Vec::new(); // (pole δ, residue)
    let mut d = 0.0;
    for t in terms {
        d += t.gain;
        for (i, p) in t.poles.iter().enumerate() {
            if p.im != 0.0 {
                return None;
            }
            let mut r = t.gain;
            for z in &t.zeros {
                if z.im != 0.0 {
                    return None;
                }
                r *= p.re - z.re;
            }
            for (j, q) in t.poles.iter().enumerate() {
                if j != i {
                    r /= p.re - q.re;
                }
            }
            residues.push((p.re, r));
        }
    }
    let n = residues.len();
    if n == 0 {
        return Some(vec![]);
    }
    residues.sort_by(|a, b| a.0.total_cmp(&b.0));
    if residues.windows(2).any(|w| w[0].0 == w[1].0) || !residues.iter().all(|r| r.1.is_finite()) {
        return None;
    }
    let f = |w: f64| d + residues.iter().map(|(p, r)| r / (w - p)).sum::<f64>();
    let bisect = |mut a: f64, mut b: f64| {
        let fa = f(a);
        for _ in 0..200 {
            let m = 0.5 * (a + b);
            if m == a || m == b {
                break;
            }
            if (f(m) > 0.0) == (fa > 0.0) {
                a = m;
            } else {
                b = m;
            }
        }
        0.5 * (a + b)
    };
    // Just inside each pole: f ≈ r/(w − p) dominates there.
    let inside = |p: f64, towards: f64| {
        let gap = (towards - p).abs();
        p + (towards - p).signum() * gap * 1e-12
    };
    let mut zeros = Vec::with_capacity(n);
    for w in residues.windows(2) {
        let (a, b) = (inside(w[0].0, w[1].0), inside(w[1].0, w[0].0));
        if (f(a) > 0.0) != (f(b) > 0.0) {
            zeros.push(Complex64::new(bisect(a, b), 0.0));
        }
    }
    // Outer intervals: towards ±∞ f → d.
    let span =
        residues[n - 1].0 - residues[0].0 + residues.iter().map(|r| r.0.abs()).fold(1.0, f64::max);
    for (p, dir) in [(residues[0].0, -1.0), (residues[n - 1].0, 1.0)] {
        let near = p + dir * span * 1e-12;
        let mut far = p + dir * span;
        for _ in 0..60 {
            if (f(far) > 0.0) != (f(near) > 0.0) {
                break;
            }
            far = p + (far - p) * 4.0;
        }
        if (f(far) > 0.0) != (f(near) > 0.0) {
            zeros.push(Complex64::new(bisect(near.min(far), near.max(far)), 0.0));
        }
    }
    if zeros.len() < n && d != 0.0 {
        complete_zeros(&residues, d, &mut zeros);
    }
    (zeros.len() == n).then_some(zeros)
}

/// Finds the zeros of `f(w) = d + Σ r/(w − p)` that the bracketing missed
/// (complex pairs, or two zeros in one gap) by Aberth's iteration on `f`
/// deflated by the zeros already found. Everything is evaluated in the
/// partial-fraction form, so zeros crowding `δ = 0` stay accurate.
fn complete_zeros(residues: &[(f64, f64)], d: f64, zeros: &mut Vec<Complex64>) {
    let n = residues.len();
    let missing = n - zeros.len();
    // Start in the pole gaps that hold no zero, above and below the axis.
    let mut guesses = Vec::with_capacity(missing);
    for w in residues.windows(2) {
        let (a, b) = (w[0].0, w[1].0);
        if zeros.iter().any(|z| z.re > a && z.re < b) {
            continue;
        }
        let mid = 0.5 * (a + b);
        let half = 0.5 * (b - a);
        for sign in [1.0, -1.0] {
            if guesses.len() < missing {
                guesses.push(Complex64::new(mid, sign * half));
            }
        }
    }
    let span = residues[n - 1].0 - residues[0].0 + 1.0;
    let mut k = 0.0;
    while guesses.len() < missing {
        k += 1.0;
        guesses.push(Complex64::new(residues[0].0 - k * span, 0.5 * span * k));
    }
    let log_derivative = |w: Complex64, found: &[Complex64]| {
        let mut f = Complex64::new(d, 0.0);
        let mut df = Complex64::new(0.0, 0.0);
        let mut poles = Complex64::new(0.0, 0.0);
        for &(p, r) in residues {
            let inv = (w - p).inv();
            f += r * inv;
            df -= r * inv * inv;
            poles += inv;
        }
        let known: Complex64 = found.iter().map(|z| (w - z).inv()).sum();
        df / f + poles - known
    };
    let found = zeros.clone();
    let mut w = guesses;
    for _ in 0..500 {
        let mut worst: f64 = 0.0;
        for i in 0..w.len() {
            let others: Complex64 = (0..w.len())
                .filter(|&j| j != i)
                .map(|j| (w[i] - w[j]).inv())
                .sum();
            let step = (log_derivative(w[i], &found) - others).inv();
            if step.re.is_finite() && step.im.is_finite() {
                w[i] -= step;
                worst = worst.max(step.norm() / (1e-300 + w[i].norm()));
            }
        }
        if worst < 1e-15 {
            break;
        }
    }
    // Real or exact conjugate pairs, as the section builder expects.
    let mut done = vec![false; w.len()];
    for i in 0..w.len() {
        if done[i] {
            continue;
        }
        done[i] = true;
        let scale = 1e-9 * (1.0 + w[i].norm());
        if w[i].im.abs() <= scale {
            zeros.push(Complex64::new(w[i].re, 0.0));
            continue;
        }
        let partner = (0..w.len()).filter(|&j| !done[j]).min_by(|&a, &b| {
            (w[a] - w[i].conj())
                .norm()
                .total_cmp(&(w[b] - w[i].conj()).norm())
        });
        let Some(j) = partner else { return };
        done[j] = true;
        let avg = 0.5 * (w[i] + w[j].conj());
        zeros.push(avg);
        zeros.push(avg.conj());
    }
}

/// The terms `c·s^α` whose sum is the controller (parallel forms only).
pub(super) fn power_terms(c: &Controller) -> Result<Vec<(f64, f64)>> {
    Ok(match *c {
        Controller::FoPi { kp, ki, lambda } => vec![(kp, 0.0), (kp * ki, -lambda)],
        Controller::FoPid {
            kp,
            ki,
            lambda,
            kd,
            mu,
        } => {
            let mut t = vec![(kp, 0.0), (kp * ki, -lambda)];
            if kd != 0.0 {
                t.push((kp * kd, mu));
            }
            t
        }
        Controller::Pid { .. } | Controller::PiLambdaDMu { .. } => {
            return Err(TuningError::NotApplicable {
                test: "discretisation by powers of s",
                reason: format!(
                    "`{}` is not a sum of powers of s; use --method nrtf (a fit of its exact response) or auto",
                    c.kind()
                ),
            });
        }
    })
}

/// Pairs roots into second-order factors `1 + c1 z⁻¹ + c2 z⁻²` (δ-form input).
fn quadratic_factors(roots: &[Complex64]) -> Result<Vec<[f64; 2]>> {
    let mut real: Vec<f64> = Vec::new();
    let mut complex: Vec<Complex64> = Vec::new();
    for r in roots {
        if r.im.abs() <= 1e-9 * (1.0 + r.norm()) {
            real.push(r.re);
        } else if r.im > 0.0 {
            complex.push(*r);
        }
    }
    let mut out = Vec::new();
    for d in complex {
        let z = d + 1.0;
        out.push([-2.0 * z.re, z.norm_sqr()]);
    }
    // Pair the smallest δ with the largest: two roots crowding z = 1 in one
    // section would be ill-determined by (c1, c2); spread apart they are not.
    real.sort_by(f64::total_cmp);
    let (mut i, mut j) = (0usize, real.len());
    while i < j {
        let z1 = 1.0 + real[i];
        if j - i == 1 {
            out.push([-z1, 0.0]);
            break;
        }
        let z2 = 1.0 + real[j - 1];
        out.push([-(z1 + z2), z1 * z2]);
        i += 1;
        j -= 1;
    }
    Ok(out)
}

/// Band and order of the continuous approximation.
#[derive(Debug, Clone, Copy)]
pub struct Band {
    /// Lower edge (rad/s).
    pub wb: f64,
    /// Upper edge (rad/s).
    pub wh: f64,
    /// Oustaloup order.
    pub n: usize,
    /// Use the refined (Xue) filter.
    pub refined: bool,
}

/// Discretises `C` by (refined) Oustaloup on `band` and Tustin pre-warped
/// at `wp`, returning second-order sections.
pub fn oustaloup_tustin(c: &Controller, ts: f64, band: Band, wp: f64) -> Result<Vec<Section>> {
    let terms = power_terms(c)?
        .into_iter()
        .map(|(coef, alpha)| {
            power_term(coef, alpha, band.wb, band.wh, band.n, band.refined)
                .map(|z| tustin(&z, ts, wp))
        })
        .collect::<Result<Vec<_>>>()?;
    sections(&sum_terms(&terms)?)
}

/// Second-order sections of a discrete term (roots in δ-form).
pub(super) fn sections(total: &DTerm) -> Result<Vec<Section>> {
    let num = quadratic_factors(&total.zeros)?;
    let den = quadratic_factors(&total.poles)?;
    let count = num.len().max(den.len());
    let mut sections = Vec::with_capacity(count);
    for i in 0..count {
        let nb = num.get(i).copied().unwrap_or([0.0, 0.0]);
        let da = den.get(i).copied().unwrap_or([0.0, 0.0]);
        let g = if i == 0 { total.gain } else { 1.0 };
        sections.push(Section {
            b: [g, g * nb[0], g * nb[1]],
            a: da,
        });
    }
    Ok(sections)
}
