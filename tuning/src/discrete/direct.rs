//! Direct discrete approximations through the generalised operator of afopi
//! eq. 25, `w(x) = (1 + α)/Ts · (1 − x)/(1 + α x)`, `x = z⁻¹`
//! (`α = 0`: backward Euler, `α = 1/7`: Al-Alaoui, `α = 1`: Tustin).
//!
//! `C(w(x))` has an exact power series in `x` (binomial series of
//! `(1 − x)^a` and `(1 + αx)^{−a}` for each power `s^a`), its impulse
//! response. Two ways of making it rational:
//! * **CFE** ([`cfe`]): the continued-fraction expansion of `w^f` for the
//!   fractional remainder `f` of each power, truncated at order N. The CFE
//!   convergents are the `[N/N]` Padé approximants of the series, which is
//!   how they are computed here; the integer part of each power is exact.
//! * **NRTF** ([`nrtf`]): `N(w)/D(w)` of degree N in the operator itself,
//!   least-squares fitted to the *exact* `C(jω)` over the evaluation band by
//!   Sanathanan–Koerner iterations (the frequency-domain form of the
//!   Steiglitz–McBride iteration of the errata reconstruction). Fitting the
//!   exact response rather than the impulse response of `C(w(x))` avoids
//!   inheriting the operator's frequency warping near Nyquist; roots map to
//!   `δ = z − 1` without cancellation, so poles crowding `z = 1` stay exact.

use super::sos::Section;
use super::tustin::{DTerm, power_terms, sections, sum_terms};
use crate::controller::Controller;
use crate::error::{Result, TuningError};
use crate::frequency::FrequencyResponse;
use crate::poly::Polynomial;
use nalgebra::{DMatrix, DVector};
use num_complex::Complex64;

/// Coefficients `x⁰..x^{n−1}` of `(1 + a x)^β`.
fn binomial_series(a: f64, beta: f64, n: usize) -> Vec<f64> {
    let mut c = Vec::with_capacity(n);
    let mut term = 1.0;
    for j in 0..n {
        c.push(term);
        term *= a * (beta - j as f64) / (j + 1) as f64;
    }
    c
}

fn truncated_product(p: &[f64], q: &[f64], n: usize) -> Vec<f64> {
    (0..n)
        .map(|k| (0..=k).map(|j| p[j] * q[k - j]).sum())
        .collect()
}

/// Series of `((1 − x)/(1 + αx))^β` to `n` terms.
fn operator_power_series(alpha: f64, beta: f64, n: usize) -> Vec<f64> {
    truncated_product(
        &binomial_series(-1.0, beta, n),
        &binomial_series(alpha, -beta, n),
        n,
    )
}

/// `[n/n]` Padé approximant `p(x)/q(x)` (ascending, `q0 = 1`) of series `c`.
fn pade(c: &[f64], n: usize) -> Result<(Vec<f64>, Vec<f64>)> {
    let at = |k: isize| if k < 0 { 0.0 } else { c[k as usize] };
    let m = DMatrix::from_fn(n, n, |i, j| at(n as isize + i as isize - j as isize));
    let rhs = DVector::from_fn(n, |i, _| -at(n as isize + 1 + i as isize));
    let sol = m.lu().solve(&rhs).ok_or_else(|| TuningError::Numerical {
        what: "CFE discretisation",
        reason: "singular Padé system".into(),
    })?;
    let mut q = vec![1.0];
    q.extend(sol.iter());
    let p = (0..=n)
        .map(|i| (0..=i).map(|j| q[j] * c[i - j]).sum())
        .collect();
    Ok((p, q))
}

/// The discrete term of a rational `p(x)/q(x)` in `x = z⁻¹` (δ-form roots,
/// as many zeros as poles: the missing ones sit at `z = 0`).
fn term_of_x_rational(p: &[f64], q: &[f64]) -> Result<DTerm> {
    let roots = |c: &[f64]| -> Result<Vec<Complex64>> {
        let poly = Polynomial::from_ascending(c.to_vec());
        if poly.degree() == 0 {
            return Ok(vec![]);
        }
        poly.roots()
    };
    let (xp, xq) = (roots(p)?, roots(q)?);
    if p[0] == 0.0 || q[0] == 0.0 {
        return Err(TuningError::Numerical {
            what: "direct discretisation",
            reason: "the rational approximation has a root at x = 0".into(),
        });
    }
    // x root r ↔ z root 1/r ↔ δ = (1 − r)/r.
    let delta = |r: &Complex64| (1.0 - r) / r;
    let mut zeros: Vec<Complex64> = xp.iter().map(delta).collect();
    let mut poles: Vec<Complex64> = xq.iter().map(delta).collect();
    let origin = Complex64::new(-1.0, 0.0);
    while zeros.len() < poles.len() {
        zeros.push(origin);
    }
    while poles.len() < zeros.len() {
        poles.push(origin);
    }
    Ok(DTerm {
        gain: p[0] / q[0],
        zeros,
        poles,
    })
}

/// Grünwald–Letnikov taps of `C = Σ c·s^a` with memory `l`:
/// `s^a ≈ Ts^{−a} Σ_{j=0}^{l} w_j z^{−j}`, `w_0 = 1`, `w_j = w_{j−1}(1 − (a + 1)/j)`.
pub(super) fn grunwald_letnikov(c: &Controller, ts: f64, l: usize) -> Result<Vec<f64>> {
    let mut h = vec![0.0; l + 1];
    for (coef, a) in power_terms(c)? {
        let g = coef * ts.powf(-a);
        let mut w = 1.0;
        for (j, hj) in h.iter_mut().enumerate() {
            if j > 0 {
                w *= 1.0 - (a + 1.0) / j as f64;
            }
            *hj += g * w;
        }
    }
    Ok(h)
}

/// Operator gain `(1 + α)/Ts`.
fn operator_gain(alpha: f64, ts: f64) -> f64 {
    (1.0 + alpha) / ts
}

/// CFE of each power `c·s^a` through the operator with parameter `alpha`, order `n`.
pub(super) fn cfe(c: &Controller, ts: f64, n: usize, alpha: f64) -> Result<Vec<Section>> {
    let k = operator_gain(alpha, ts);
    let mut terms = Vec::new();
    for (coef, a) in power_terms(c)? {
        // (Split at the nearest integer: the expansion of a remainder near
        // ±1, s^0.9 for an integral s^-1 · s^0.9, is poor over the band, so
        // an integral of order below 0.5 keeps a finite DC gain here and
        // `auto` ranks it after the ones that integrate.)
        let int = a.round();
        let frac = a - int;
        let mut term = if frac.abs() < 1e-12 {
            DTerm {
                gain: 1.0,
                zeros: vec![],
                poles: vec![],
            }
        } else {
            let series = operator_power_series(alpha, frac, 2 * n + 1);
            let (p, q) = pade(&series, n)?;
            term_of_x_rational(&p, &q)?
        };
        // Exact integer part ((z − 1)/(z + α))^int.
        let one = Complex64::new(0.0, 0.0);
        let minus_alpha = Complex64::new(-alpha - 1.0, 0.0);
        for _ in 0..(int.abs() as usize) {
            let (up, down) = if int > 0.0 {
                (&mut term.zeros, &mut term.poles)
            } else {
                (&mut term.poles, &mut term.zeros)
            };
            up.push(one);
            down.push(minus_alpha);
        }
        term.gain *= coef * k.powf(a);
        terms.push(term);
    }
    sections(&sum_terms(&terms)?)
}

/// NRTF: `N(w)/D(w)`, both of degree `n` in the eq. 25 operator `w`
/// (parameter `alpha`), fitted to the exact `C(jω)` on a log grid of
/// `[w_lo, w_hi]` with `w` evaluated at `z = e^{jωTs}`: Levy's linearised fit,
/// then Sanathanan–Koerner iterations (the frequency-domain Steiglitz–McBride),
/// relative error weighting. Unstable fits are rejected.
///
/// A controller with integral action ([`Controller::integrates`]) keeps it:
/// the fit is of `C·w`, and the result is divided by the operator `w`
/// exactly (a pole at `z = 1`), so that its DC gain is infinite as `C`'s is
/// (a fit of `C` itself over a band has a finite one: a loop under a
/// constant load would rest off its setpoint by `load / C(1)`).
pub(super) fn nrtf(
    c: &Controller,
    ts: f64,
    n: usize,
    alpha: f64,
    band: [f64; 2],
) -> Result<Vec<Section>> {
    let k = operator_gain(alpha, ts);
    // Scale w by the band's geometric centre for conditioning.
    let scale = (band[0] * band[1]).sqrt();
    let points = 24 * n + 48;
    let integrates = c.integrates();
    let grid: Vec<(Complex64, Complex64)> = crate::frequency::logspace(band[0], band[1], points)
        .into_iter()
        .map(|om| {
            let z = Complex64::from_polar(1.0, om * ts);
            let w = k * (z - 1.0) / (z + alpha);
            let target = if integrates {
                c.response(om) * w
            } else {
                c.response(om)
            };
            (w / scale, target)
        })
        .collect();
    // Unknowns: b_0..b_n, a_0..a_{n-1}; a_n = 1.
    let unknowns = 2 * n + 1;
    let mut weights = vec![1.0; grid.len()];
    let mut sol = DVector::zeros(unknowns);
    for _ in 0..12 {
        let mut m = DMatrix::zeros(2 * grid.len(), unknowns);
        let mut rhs = DVector::zeros(2 * grid.len());
        for (row, ((w, target), wt)) in grid.iter().zip(&weights).enumerate() {
            // (N(w) − C·D(w)) / (C·D_prev(w)) = 0, linear in the unknowns.
            let scale_row = 1.0 / (target.norm() * wt);
            let mut wp = Complex64::new(1.0, 0.0);
            for i in 0..=n {
                let bcol = wp * scale_row;
                m[(2 * row, i)] = bcol.re;
                m[(2 * row + 1, i)] = bcol.im;
                if i < n {
                    let acol = -target * wp * scale_row;
                    m[(2 * row, n + 1 + i)] = acol.re;
                    m[(2 * row + 1, n + 1 + i)] = acol.im;
                } else {
                    let r = target * wp * scale_row;
                    rhs[2 * row] = r.re;
                    rhs[2 * row + 1] = r.im;
                }
                wp *= w;
            }
        }
        let normal = m.transpose() * &m;
        let Some(next) = normal
            .cholesky()
            .map(|ch| ch.solve(&(m.transpose() * &rhs)))
        else {
            break;
        };
        if next.iter().any(|v| !v.is_finite()) {
            break;
        }
        sol = next;
        // New weights |D(w_k)|.
        for ((w, _), wt) in grid.iter().zip(weights.iter_mut()) {
            let mut d = Complex64::new(1.0, 0.0);
            for i in (0..n).rev() {
                d = d * w + sol[n + 1 + i];
            }
            *wt = d.norm().max(1e-300);
        }
    }
    let mut b: Vec<f64> = (0..=n).map(|i| sol[i]).collect();
    let mut a: Vec<f64> = (0..n)
        .map(|i| sol[n + 1 + i])
        .chain(std::iter::once(1.0))
        .collect();
    let kw = k / scale;
    // Poles outside the unit circle are reflected (z → 1/z̄, same |H| shape)
    // and the numerator refitted for the fixed denominator.
    let poles = Polynomial::from_ascending(a.clone()).roots()?;
    let to_z = |r: Complex64| (kw + alpha * r) / (kw - r);
    let to_w = |z: Complex64| kw * (z - 1.0) / (z + alpha);
    if poles.iter().any(|&r| to_z(r).norm() >= 1.0) {
        let reflected: Vec<Complex64> = poles
            .iter()
            .map(|&r| {
                let z = to_z(r);
                if z.norm() >= 1.0 {
                    to_w(1.0 / z.conj())
                } else {
                    r
                }
            })
            .collect();
        a = real_monic(&reflected);
        b = refit_numerator(&grid, &a, n)?;
    }
    let mut t = term_of_w_rational(&b, &a, kw, alpha)?;
    if t.poles.iter().any(|d| (d + 1.0).norm() >= 1.0 - 1e-12) {
        return Err(TuningError::Numerical {
            what: "NRTF fit",
            reason: format!("order {n}, alpha {alpha}: a pole stays on the unit circle"),
        });
    }
    if integrates {
        // ÷ w = (z + α)/(k (z − 1)): a zero at z = −α, the pole at z = 1.
        t.zeros.push(Complex64::new(-alpha - 1.0, 0.0));
        t.poles.push(Complex64::new(0.0, 0.0));
        t.gain /= k;
    }
    sections(&t)
}

/// Real ascending coefficients of `Π (w − r)` for a conjugate-closed root set.
fn real_monic(roots: &[Complex64]) -> Vec<f64> {
    let mut p = vec![Complex64::new(1.0, 0.0)];
    for r in roots {
        let mut next = vec![Complex64::new(0.0, 0.0); p.len() + 1];
        for (i, c) in p.iter().enumerate() {
            next[i + 1] += c;
            next[i] -= c * r;
        }
        p = next;
    }
    p.iter().map(|c| c.re).collect()
}

/// Least-squares numerator for a fixed denominator, relative error.
fn refit_numerator(grid: &[(Complex64, Complex64)], a: &[f64], n: usize) -> Result<Vec<f64>> {
    let mut m = DMatrix::zeros(2 * grid.len(), n + 1);
    let mut rhs = DVector::zeros(2 * grid.len());
    for (row, (w, target)) in grid.iter().enumerate() {
        let d = a
            .iter()
            .rev()
            .fold(Complex64::new(0.0, 0.0), |acc, &c| acc * w + c);
        let scale = 1.0 / (target.norm() * d.norm().max(1e-300));
        let mut wp = Complex64::new(1.0, 0.0);
        for i in 0..=n {
            let v = wp * scale;
            m[(2 * row, i)] = v.re;
            m[(2 * row + 1, i)] = v.im;
            wp *= w;
        }
        let r = target * d * scale;
        rhs[2 * row] = r.re;
        rhs[2 * row + 1] = r.im;
    }
    let normal = m.transpose() * &m;
    let sol = normal
        .cholesky()
        .map(|ch| ch.solve(&(m.transpose() * &rhs)))
        .ok_or_else(|| TuningError::Numerical {
            what: "NRTF fit",
            reason: "singular numerator refit".into(),
        })?;
    Ok(sol.iter().copied().collect())
}

/// The discrete term of `N(w̃)/D(w̃)` (ascending, equal degree) with
/// `w̃ = kw (z − 1)/(z + α)`: each root `r` maps to `δ = r(1 + α)/(kw − r)`
/// (no cancellation for roots crowding `z = 1`).
fn term_of_w_rational(b: &[f64], a: &[f64], kw: f64, alpha: f64) -> Result<DTerm> {
    let roots = |c: &[f64]| Polynomial::from_ascending(c.to_vec()).roots();
    let (rz, rp) = (roots(b)?, roots(a)?);
    if rz.len() != rp.len() {
        return Err(TuningError::Numerical {
            what: "NRTF fit",
            reason: "the fitted numerator lost degree".into(),
        });
    }
    let delta = |r: &Complex64| r * (1.0 + alpha) / (kw - r);
    let lead = b[b.len() - 1] / a[a.len() - 1];
    let ratio: Complex64 = rz.iter().map(|r| kw - r).product::<Complex64>()
        / rp.iter().map(|r| kw - r).product::<Complex64>();
    Ok(DTerm {
        gain: lead * ratio.re,
        zeros: rz.iter().map(delta).collect(),
        poles: rp.iter().map(delta).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operator_series_of_integer_powers_are_exact() {
        // (1 − x)/(1 + x) = 1 − 2x + 2x² − 2x³ …
        let s = operator_power_series(1.0, 1.0, 5);
        assert_eq!(s, vec![1.0, -2.0, 2.0, -2.0, 2.0]);
        // (1 − x)^{-1} = 1 + x + x² …  (α = 0)
        let s = operator_power_series(0.0, -1.0, 4);
        assert_eq!(s, vec![1.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn pade_of_a_rational_series_is_exact() {
        // 1/(1 − 0.5x): series 0.5^k; [1/1] Padé recovers it.
        let c: Vec<f64> = (0..3).map(|k| 0.5f64.powi(k)).collect();
        let (p, q) = pade(&c, 1).expect("pade");
        assert!((p[0] - 1.0).abs() < 1e-14 && p[1].abs() < 1e-14);
        assert!((q[1] + 0.5).abs() < 1e-14);
    }
}
