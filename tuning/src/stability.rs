//! Closed-loop stability of `P·C` in unity feedback.
//!
//! Two independent checks of the characteristic function
//! `Δ(s) = D(s)·Cd(s) + N(s)·Cn(s)·e^{−τs}` (afopi eq. 29-30 generalised),
//! where `P = N/D·e^{−τs}` and `C = Cn/Cd`:
//!
//! * [`argument_principle`]: counts the zeros of `Δ` in `Re s > 0` from the
//!   change of `arg Δ(jω)` along the imaginary axis. Works with dead time and
//!   any real orders (retarded case: the delay term must not dominate as `|s| → ∞`).
//! * [`matignon`]: for rational orders and no dead time, `Δ` is a polynomial
//!   in `v = s^q` (`q` the commensurate order); the loop is stable iff every
//!   root has `|arg v| > qπ/2` (Matignon 1998; multilink paper eq. 25 with the
//!   bound read as in the errata).

use crate::controller::Controller;
use crate::error::{Result, TuningError};
use crate::frequency::FrequencyResponse;
use crate::margins::{OpenLoop, base_grid};
use crate::numeric::golden_min;
use crate::plant::Plant;
use crate::poly::Polynomial;
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::{FRAC_PI_2, PI};

/// Verdict of the argument-principle check.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ArgumentPrinciple {
    /// No closed-loop pole in `Re s ≥ 0`.
    pub stable: bool,
    /// Number of closed-loop poles in `Re s > 0`.
    pub unstable_poles: usize,
    /// Modulus margin `min_ω |1 + L(jω)|` (1/peak sensitivity); distance of
    /// the Nyquist curve to −1.
    pub modulus_margin: f64,
}

/// Verdict of Matignon's test.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Matignon {
    /// Every root satisfies `|arg v| > qπ/2`.
    pub stable: bool,
    /// Commensurate order `q = 1/m`.
    pub commensurate_order: f64,
    /// Degree of the polynomial in `v = s^q`.
    pub degree: usize,
    /// Roots with `|arg v| < qπ/2` (closed-loop poles in the right half plane).
    pub unstable_poles: usize,
    /// `min |arg v| − qπ/2` over the roots (rad); > 0 iff stable.
    pub margin_rad: f64,
}

/// Options of Matignon's test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatignonOptions {
    /// Largest denominator `m` of the commensurate order `q = 1/m`.
    pub max_denominator: u32,
    /// How far an order may be from its rational approximation.
    pub tolerance: f64,
}

impl Default for MatignonOptions {
    fn default() -> Self {
        Self {
            max_denominator: 100,
            tolerance: 1e-9,
        }
    }
}

/// The argument-principle check (works with dead time).
pub fn argument_principle(plant: &Plant, controller: &Controller) -> Result<ArgumentPrinciple> {
    let n = plant.numerator();
    let d = plant.denominator();
    let tau = plant.delay();
    let (ord_cn, ord_cd) = controller.factor_orders();
    let top_d = d.degree() as f64 + ord_cd;
    let top_n = n.degree() as f64 + ord_cn;
    if top_n > top_d + 1e-12 && tau > 0.0 {
        return Err(TuningError::NotApplicable {
            test: "argument principle",
            reason: format!(
                "the delayed term grows like s^{top_n} against s^{top_d}: an improper loop with dead time"
            ),
        });
    }
    // A biproper loop with dead time is neutral: its high-frequency roots
    // sit where |L(j∞) e^{−sτ}| = 1. With |L(j∞)| < 1 they are all in the
    // left half-plane and the count below decides (on the large arc the
    // delayed term stays inside a disk of radius < 1 about 1, so the
    // correction at w_hi accounts for it exactly); with |L(j∞)| ≥ 1 infinitely
    // many roots lie on or right of the imaginary axis.
    let neutral = top_n >= top_d - 1e-12 && tau > 0.0;
    let n_eff = top_d.max(top_n);

    let delta = |w: f64| -> (Complex64, f64) {
        let f = controller.factors(w);
        let (dv, _) = d.eval_jw(w);
        let (nv, _) = n.eval_jw(w);
        let dc = dv * f.den;
        let nc = nv * f.num * Complex64::from_polar(1.0, -w * tau);
        (dc + nc, (nc / dc).norm())
    };
    // Δ(0) is real; a zero there is a closed-loop pole on the boundary.
    let delta0 = {
        let f = controller.factors(0.0);
        d.ascending()[0] * f.den + n.ascending()[0] * f.num
    };
    let scale = delta0.norm().max(1e-300);
    if delta0.norm() < 1e-13 * (d.ascending()[0].abs() + n.ascending()[0].abs()).max(1e-300) {
        // Δ(0) = 0: a closed-loop pole at the origin, not asymptotically stable.
        return Ok(ArgumentPrinciple {
            stable: false,
            unstable_poles: 0,
            modulus_margin: 0.0,
        });
    }

    // Frequencies where things happen: poles, zeros, controller corners.
    let mut w_top: f64 = 1.0;
    for r in plant.poles().iter().chain(plant.zeros()) {
        w_top = w_top.max(r.norm());
    }
    w_top = w_top.max(controller_corner(controller));
    let w_lo = 1e-9 * w_top.min(1.0);
    let mut w_hi = 10.0 * w_top;
    let mut guard = 0;
    let mut ratio = delta(w_hi).1;
    // A biproper loop (no dead time: the neutral case was refused above) has
    // a finite high-frequency gain: the contour's large arc maps to the point
    // 1 + L(∞), and the count ends where L has settled on it.
    let biproper = top_n >= top_d - 1e-12;
    let l_of = |w: f64| {
        let f = controller.factors(w);
        let (dv, _) = d.eval_jw(w);
        let (nv, _) = n.eval_jw(w);
        nv * f.num / (dv * f.den)
    };
    loop {
        let next = delta(2.0 * w_hi).1;
        if ratio <= 1e-3 && ratio >= next {
            break;
        }
        if biproper {
            let (a, b) = (l_of(w_hi), l_of(2.0 * w_hi));
            if (b - a).norm() <= 1e-9 * (1.0 + a.norm()) {
                if (b + 1.0).norm() < 1e-9 {
                    return Err(TuningError::NotApplicable {
                        test: "argument principle",
                        reason: "1 + L(∞) = 0: the closed loop is improper".into(),
                    });
                }
                break;
            }
        }
        w_hi *= 2.0;
        ratio = next;
        guard += 1;
        if guard > 200 {
            return Err(TuningError::Numerical {
                what: "argument principle",
                reason: "the loop gain does not roll off at high frequency".into(),
            });
        }
    }

    let rho_inf = if neutral { l_of(w_hi).norm() } else { 0.0 };
    if rho_inf >= 1.0 - 1e-9 {
        return Err(TuningError::NotApplicable {
            test: "argument principle",
            reason: format!(
                "neutral loop (biproper with dead time) with |L(j∞)| = {rho_inf:.4} ≥ 1: infinitely many closed-loop roots lie on or right of the imaginary axis; filter the derivative (tf > 0) or lower its gain"
            ),
        });
    }
    // The dead time's phase needs resolving only where the delayed term can
    // wind Δ around the origin. Above `w_cut` the delay-free ratio
    // |N·Cn/(D·Cd)| stays below (1 + |L(j∞)|)/2 < 1 (8 samples an octave,
    // and beyond every plant pole and zero, where a resonance could peak
    // between samples): there `Δ = D·Cd·(1 + r e^{−jωτ})` with the second
    // factor inside a disk of radius < 1 about 1, so its phase changes by
    // the difference of its end values, and a log grid follows arg(D·Cd).
    // A controller corner far above the band (a large ki^(1/λ)) and a
    // neutral loop's high frequencies no longer ask for the delay's phase
    // resolved up to w_hi.
    let below = 0.5 * (1.0 + rho_inf);
    let plant_top = plant
        .poles()
        .iter()
        .chain(plant.zeros())
        .map(|r| r.norm())
        .fold(0.0, f64::max);
    let w_cut = {
        let steps = ((w_hi / w_lo).log2() * 8.0).ceil().max(1.0) as usize;
        let at = |k: usize| w_lo * (w_hi / w_lo).powf(k as f64 / steps as f64);
        (0..=steps)
            .rev()
            .find(|&k| delta(at(k)).1 >= below)
            .map_or(w_lo, |k| at((k + 2).min(steps)))
            .max(2.0 * plant_top)
            .min(w_hi)
    };
    let grid = base_grid(w_lo, w_cut.max(w_lo * (1.0 + 1e-9)), 40, tau, 0.2)?;
    let (d_lo, _) = delta(w_lo);
    let mut arg_prev = d_lo.arg();
    let start = crate::frequency::nearest_branch(if delta0.re < 0.0 { PI } else { 0.0 }, arg_prev);
    let mut unwrapped = arg_prev;
    let mut min_distance = f64::INFINITY;
    let lp = OpenLoop::new(plant, controller);
    let distance = |w: f64| (lp.response(w) + 1.0).norm();
    // The sample nearest −1 and its neighbours, for the refinement.
    let (mut before, mut at_min, mut after) = (w_lo, w_lo, w_lo);
    let mut prev_w = w_lo;
    let mut last_w = w_lo;
    for &w in &grid[1..] {
        // Subdivide until each step turns arg Δ by less than 0.5 rad.
        let mut stack = vec![w];
        while let Some(wr) = stack.pop() {
            let (dv, _) = delta(wr);
            if dv.norm() < 1e-13 * scale {
                return Ok(ArgumentPrinciple {
                    stable: false,
                    unstable_poles: 0,
                    modulus_margin: 0.0,
                });
            }
            let step = crate::frequency::wrap_pi(dv.arg() - arg_prev);
            if step.abs() > 0.5 && wr / last_w > 1.0 + 1e-12 {
                stack.push(wr);
                stack.push(0.5 * (last_w + wr));
                continue;
            }
            unwrapped += step;
            arg_prev = dv.arg();
            last_w = wr;
            let d = distance(wr);
            if d < min_distance {
                (min_distance, before, at_min) = (d, prev_w, wr);
                after = wr;
            } else if at_min == prev_w {
                after = wr;
            }
            prev_w = wr;
        }
    }
    // Above w_cut: arg(D·Cd) on a log grid, the bounded factor by its ends;
    // the distance to −1 is at least |1 − |L|| there (the delay only turns L).
    if w_cut < w_hi {
        let dcd = |w: f64| {
            let f = controller.factors(w);
            d.eval_jw(w).0 * f.den
        };
        let factor_start = (delta(last_w).0 / dcd(last_w)).arg();
        let mut dcd_prev = dcd(last_w).arg();
        let mut w_prev = last_w;
        for &w in &base_grid(w_cut, w_hi, 40, 0.0, 0.2)?[1..] {
            let mut stack = vec![w];
            while let Some(wr) = stack.pop() {
                let step = crate::frequency::wrap_pi(dcd(wr).arg() - dcd_prev);
                if step.abs() > 0.5 && wr / w_prev > 1.0 + 1e-12 {
                    stack.push(wr);
                    stack.push(0.5 * (w_prev + wr));
                    continue;
                }
                unwrapped += step;
                dcd_prev = dcd(wr).arg();
                w_prev = wr;
                min_distance = min_distance.min((1.0 - l_of(wr).norm()).abs());
            }
        }
        let factor_end = (delta(w_hi).0 / dcd(w_hi)).arg();
        unwrapped += crate::frequency::wrap_pi(factor_end - factor_start);
    }
    // The grid minimum is within a step of the true one: refine it (a sharp
    // minimum read off the grid was 0.3-1.6 % high) to 1e-10 in ln ω.
    if before < after {
        let u = golden_min(|u: f64| distance(u.exp()), before.ln(), after.ln(), 1e-10);
        min_distance = min_distance.min(distance(u.exp()));
    }
    // Beyond w_hi: arg Δ = arg(D·Cd) + arg(1 + ratio), ratio → 0.
    let dcd_phase = |w: f64| plant_den_phase(plant, w) + controller_den_phase(controller, w);
    let (dv_hi, _) = delta(w_hi);
    let f = controller.factors(w_hi);
    let (dd, _) = d.eval_jw(w_hi);
    let correction = (dv_hi / (dd * f.den)).arg();
    let tail = dcd_phase(f64::INFINITY) - (dcd_phase(w_hi) + correction);
    let total = unwrapped - start + tail;
    let z = n_eff / 2.0 - total / PI;
    let zr = z.round();
    if (z - zr).abs() > 0.2 || zr < -0.5 {
        return Err(TuningError::Numerical {
            what: "argument principle",
            reason: format!(
                "non-integer zero count {z:.3} (the loop may sit on the stability boundary)"
            ),
        });
    }
    let unstable = zr as usize;
    Ok(ArgumentPrinciple {
        stable: unstable == 0,
        unstable_poles: unstable,
        modulus_margin: min_distance,
    })
}

fn controller_corner(c: &Controller) -> f64 {
    match *c {
        Controller::PiLambdaDMu {
            x,
            lambda1,
            lambda2,
            ..
        } => (1.0 / lambda1).max(1.0 / (x * lambda2)),
        Controller::Pid { tf, .. } if tf > 0.0 => 1.0 / tf,
        Controller::FoPi { ki, lambda, .. } | Controller::FoPid { ki, lambda, .. } => {
            ki.abs().powf(1.0 / lambda).max(1.0)
        }
        _ => 1.0,
    }
}

/// Continuous `arg D(jω)` from the plant poles; valid at `ω = ∞` too.
fn plant_den_phase(plant: &Plant, w: f64) -> f64 {
    let lead = if plant.denominator().leading() < 0.0 {
        PI
    } else {
        0.0
    };
    lead + plant
        .poles()
        .iter()
        .map(|r| {
            let re = -r.re;
            let a = if w.is_infinite() {
                FRAC_PI_2
            } else {
                (w - r.im).atan2(re)
            };
            if re < 0.0 && a < 0.0 { a + 2.0 * PI } else { a }
        })
        .sum::<f64>()
}

/// Continuous `arg Cd(jω)`; valid at `ω = ∞` too.
fn controller_den_phase(c: &Controller, w: f64) -> f64 {
    match *c {
        Controller::FoPi { lambda, .. } | Controller::FoPid { lambda, .. } => lambda * FRAC_PI_2,
        Controller::PiLambdaDMu {
            x,
            lambda,
            lambda2,
            mu,
            ..
        } => lambda * FRAC_PI_2 + mu * (x * lambda2 * w).atan(),
        Controller::Pid { ki, tf, .. } => {
            (if ki == 0.0 { 0.0 } else { FRAC_PI_2 }) + if tf > 0.0 { (tf * w).atan() } else { 0.0 }
        }
    }
}

/// Best rational approximation `p/q` with `q ≤ max_den` (continued fractions).
pub fn rational_approximation(x: f64, max_den: u32) -> (i64, u32) {
    let (mut h0, mut h1) = (0i64, 1i64);
    let (mut k0, mut k1) = (1i64, 0i64);
    let mut r = x;
    for _ in 0..64 {
        let a = r.floor();
        let ai = a as i64;
        let h2 = ai * h1 + h0;
        let k2 = ai * k1 + k0;
        if k2 > max_den as i64 {
            break;
        }
        (h0, h1, k0, k1) = (h1, h2, k1, k2);
        let frac = r - a;
        if frac.abs() < 1e-15 {
            break;
        }
        r = 1.0 / frac;
    }
    (h1, k1.max(1) as u32)
}

fn gcd(a: u32, b: u32) -> u32 {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// Matignon's commensurate-order test (no dead time, rational orders).
pub fn matignon(
    plant: &Plant,
    controller: &Controller,
    opts: &MatignonOptions,
) -> Result<Matignon> {
    if plant.delay() > 0.0 {
        return Err(TuningError::NotApplicable {
            test: "Matignon's test",
            reason: "the loop has dead time; use the argument principle".into(),
        });
    }
    // Terms of Δ(s) as (exponent = integer + fraction, coefficient).
    let mut orders = Vec::new();
    let (lambda, mu, kp, ki, kd) = match *controller {
        Controller::FoPi { kp, ki, lambda } => (lambda, 0.0, kp, ki, 0.0),
        Controller::FoPid {
            kp,
            ki,
            lambda,
            kd,
            mu,
        } => (lambda, mu, kp, ki, kd),
        Controller::Pid { .. } => (1.0, 0.0, 0.0, 0.0, 0.0),
        Controller::PiLambdaDMu { .. } => {
            return Err(TuningError::NotApplicable {
                test: "Matignon's test",
                reason: "the PI^λD^μ form is not a pseudo-polynomial in a commensurate order"
                    .into(),
            });
        }
    };
    let mut rat = |name: &'static str, v: f64| -> Result<(i64, u32)> {
        let (p, q) = rational_approximation(v, opts.max_denominator);
        if (v - p as f64 / q as f64).abs() > opts.tolerance {
            return Err(TuningError::NotApplicable {
                test: "Matignon's test",
                reason: format!(
                    "`{name}` = {v} is not a rational number with denominator <= {} (nearest {p}/{q})",
                    opts.max_denominator
                ),
            });
        }
        orders.push(q);
        Ok((p, q))
    };
    let l = rat("lambda", lambda)?;
    let m_ = rat("mu", mu)?;
    let mut m = 1u32;
    for q in orders {
        m = m / gcd(m, q) * q;
    }
    if m > opts.max_denominator {
        return Err(TuningError::NotApplicable {
            test: "Matignon's test",
            reason: format!(
                "commensurate order 1/{m} exceeds 1/{}",
                opts.max_denominator
            ),
        });
    }
    let m_i = m as i64;
    let lam_units = l.0 * (m_i / l.1 as i64);
    let mu_units = m_.0 * (m_i / m_.1 as i64);

    let d = plant.denominator().ascending();
    let n = plant.numerator().ascending();
    let mut terms: Vec<(i64, f64)> = Vec::new();
    match *controller {
        Controller::Pid { kp, ki, kd, tf } => {
            // Δ = D·s(tf s + 1) + N·((kd + kp tf)s² + (kp + ki tf)s + ki),
            // without the factor s when there is no integral action.
            let (cd, cn): (Vec<f64>, Vec<f64>) = if ki == 0.0 {
                (vec![1.0, tf], vec![kp, kd + kp * tf])
            } else {
                (vec![0.0, 1.0, tf], vec![ki, kp + ki * tf, kd + kp * tf])
            };
            for (i, &dc) in d.iter().enumerate() {
                for (j, &c) in cd.iter().enumerate() {
                    terms.push(((i + j) as i64, dc * c));
                }
            }
            for (i, &nc) in n.iter().enumerate() {
                for (j, &c) in cn.iter().enumerate() {
                    terms.push(((i + j) as i64, nc * c));
                }
            }
        }
        _ => {
            for (i, &dc) in d.iter().enumerate() {
                terms.push((i as i64 * m_i + lam_units, dc));
            }
            for (i, &nc) in n.iter().enumerate() {
                let base = i as i64 * m_i;
                terms.push((base + lam_units, nc * kp));
                terms.push((base, nc * kp * ki));
                if kd != 0.0 {
                    terms.push((base + lam_units + mu_units, nc * kp * kd));
                }
            }
        }
    }
    let top = terms.iter().map(|t| t.0).max().unwrap_or(0) as usize;
    let mut coeffs = vec![0.0; top + 1];
    for (e, c) in terms {
        coeffs[e as usize] += c;
    }
    let poly = Polynomial::from_ascending(coeffs);
    let q = 1.0 / m as f64;
    let bound = q * FRAC_PI_2;
    let roots = poly.roots()?;
    let mut margin = f64::INFINITY;
    let mut unstable = 0;
    for r in &roots {
        let a = if r.norm() == 0.0 { 0.0 } else { r.arg().abs() };
        margin = margin.min(a - bound);
        if a <= bound {
            unstable += 1;
        }
    }
    Ok(Matignon {
        stable: margin > 0.0,
        commensurate_order: q,
        degree: poly.degree(),
        unstable_poles: unstable,
        margin_rad: margin,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(k: f64) -> Controller {
        Controller::Pid {
            kp: k,
            ki: 0.0,
            kd: 0.0,
            tf: 0.0,
        }
    }

    #[test]
    fn third_order_ultimate_gain_is_8() {
        let plant = Plant::tf(&[1.0], &[1.0, 3.0, 3.0, 1.0], 0.0).expect("plant");
        for (k, stable) in [(7.0, true), (9.0, false)] {
            let a = argument_principle(&plant, &p(k)).expect("ap");
            assert_eq!(a.stable, stable, "k={k}");
            let m = matignon(&plant, &p(k), &MatignonOptions::default()).expect("matignon");
            assert_eq!(m.stable, stable, "k={k}");
            if !stable {
                assert_eq!(a.unstable_poles, 2);
                assert_eq!(m.unstable_poles, 2);
            }
        }
    }

    #[test]
    fn dead_time_ultimate_gain() {
        // e^{-s}/(s+1): Ku = sqrt(1 + w²) with w + atan w = π → w = 2.0288, Ku = 2.2621
        let plant = Plant::fopdt(1.0, 1.0, 1.0).expect("plant");
        assert!(argument_principle(&plant, &p(2.2)).expect("ap").stable);
        let a = argument_principle(&plant, &p(2.33)).expect("ap");
        assert!(!a.stable);
        assert_eq!(a.unstable_poles, 2);
    }

    #[test]
    fn an_unstable_plant_is_stabilised_and_its_rhp_poles_counted() {
        // 1/(s-1) with P gain 2: closed loop s+1 → stable; gain 0.5 → unstable.
        let plant = Plant::tf(&[1.0], &[1.0, -1.0], 0.0).expect("plant");
        assert!(argument_principle(&plant, &p(2.0)).expect("ap").stable);
        assert!(!argument_principle(&plant, &p(0.5)).expect("ap").stable);
        assert!(
            matignon(&plant, &p(2.0), &MatignonOptions::default())
                .expect("m")
                .stable
        );
        assert!(
            !matignon(&plant, &p(0.5), &MatignonOptions::default())
                .expect("m")
                .stable
        );
    }

    #[test]
    fn the_rational_approximation_follows_s_to_the_alpha_on_its_band() {
        assert_eq!(rational_approximation(0.75, 100), (3, 4));
        assert_eq!(rational_approximation(1.2, 100), (6, 5));
        let (p, q) = rational_approximation(std::f64::consts::PI, 1000);
        assert_eq!((p, q), (355, 113));
    }

    #[test]
    fn fractional_matignon_agrees_with_argument_principle() {
        let plant = Plant::tf(&[1.0], &[1.0, 1.0, 0.0], 0.0).expect("plant");
        // L = kp(1 + 2 s^-0.5)/(s(s+1)): kp = 0.3 crosses over near 0.6 rad/s
        // with ~40° of phase margin; kp = 30 crosses near 5.5 rad/s where the
        // loop phase is below −180° (two RHP poles).
        for (kp, stable, rhp) in [(0.3, true, 0), (30.0, false, 2)] {
            let c = Controller::FoPi {
                kp,
                ki: 2.0,
                lambda: 0.5,
            };
            let a = argument_principle(&plant, &c).expect("ap");
            let m = matignon(&plant, &c, &MatignonOptions::default()).expect("m");
            assert_eq!(a.stable, stable, "kp={kp}: {a:?}");
            assert_eq!(m.stable, stable, "kp={kp}: {m:?}");
            assert_eq!(a.unstable_poles, rhp);
            assert_eq!(m.unstable_poles, rhp);
        }
    }
}
