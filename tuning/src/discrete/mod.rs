//! From a continuous FO controller to an IIR the loop runs (afopi section 3,
//! eq. 25-28): approximation, discretisation, band-error report, runtime.

mod direct;
pub mod oustaloup;
pub mod runtime;
pub mod sos;
mod tustin;

pub use runtime::{DiscreteCoefficients, DiscreteState};
pub use sos::{Recurrence, Section, recurrence};

use crate::controller::Controller;
use crate::error::{Result, TuningError, frequency, in_open, in_unit_interval, positive};
use crate::frequency::{FrequencyResponse, logspace, wrap_pi};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Discretisation method. Read also under its Rust name (`RefinedOustaloup`),
/// the form stored controllers of earlier releases carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Oustaloup on the fractional remainder, then Tustin pre-warped at ωc.
    #[serde(alias = "Oustaloup")]
    Oustaloup,
    /// Refined (Xue) Oustaloup on the fractional remainder, then pre-warped Tustin.
    #[serde(alias = "RefinedOustaloup")]
    RefinedOustaloup,
    /// Continued-fraction expansion of the eq. 25 operator's power (default
    /// operator Al-Alaoui, `alpha = 1/7`; `alpha = 1` is Tustin).
    #[serde(alias = "Cfe")]
    Cfe,
    /// Direct discrete fit through the eq. 25 operator (NRTF; `alpha`
    /// searched over [0, 1] unless given).
    #[serde(alias = "Nrtf")]
    Nrtf,
    /// Grünwald–Letnikov sum with a finite memory (an FIR of `memory + 1` taps).
    #[serde(alias = "Gl")]
    Gl,
}

/// Al-Alaoui's operator parameter in eq. 25 form.
pub const AL_ALAOUI: f64 = 1.0 / 7.0;

/// Discretisation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscretizeSpec {
    /// Sampling period (s).
    pub ts: f64,
    /// Reference (crossover) frequency ωc: pre-warping point and band centre.
    pub wc: f64,
    /// Oustaloup order N (2N + 1 zero/pole pairs per fractional term).
    pub order: usize,
    /// Method.
    pub method: Method,
    /// Operator parameter `α ∈ [0, 1]` of eq. 25 (CFE and NRTF only).
    pub alpha: Option<f64>,
    /// Grünwald–Letnikov memory length `L` in samples (default: the period of
    /// `0.1 ωc`, at most 4096).
    pub memory: Option<usize>,
}

impl DiscretizeSpec {
    /// Oustaloup + Tustin at `ts`, pre-warped at `wc`, order `order`.
    pub fn oustaloup(ts: f64, wc: f64, order: usize) -> Self {
        DiscretizeSpec {
            ts,
            wc,
            order,
            method: Method::Oustaloup,
            alpha: None,
            memory: None,
        }
    }
}

/// In-band accuracy of a discrete controller against the exact `C(jω)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BandError {
    /// `max |(|H| − |C|)/|C||` over the band.
    pub max_rel_mag: f64,
    /// `max |arg H − arg C|` in degrees over the band.
    pub max_phase_deg: f64,
    /// `[lo, hi]` = `[0.01 ωc, min(100 ωc, 0.8 π/Ts)]` (rad/s).
    pub band: [f64; 2],
}

/// A discretised controller and how good it is.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Discretization {
    /// Method used.
    pub method: Method,
    /// Approximation order.
    pub order: usize,
    /// Sampling period (s).
    pub ts: f64,
    /// Operator parameter of eq. 25 used (CFE and NRTF).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha: Option<f64>,
    /// Second-order sections (what the loop runs).
    pub sections: Vec<Section>,
    /// FIR taps in parallel with the sections (Grünwald–Letnikov only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub fir: Vec<f64>,
    /// Eq. 28 recurrence coefficients, when the expanded polynomial runs as
    /// the sections do in f64 (see [`sos::recurrence_defect`]); the
    /// sections are what to run either way.
    pub recurrence: Option<Recurrence>,
    /// Why `recurrence` is withheld (`None`: it is published).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recurrence_withheld: Option<String>,
    /// In-band error.
    pub band_error: BandError,
}

/// The evaluation band `[0.01 ωc, min(100 ωc, 0.8 π/Ts)]`.
pub fn band(wc: f64, ts: f64) -> [f64; 2] {
    [0.01 * wc, (100.0 * wc).min(0.8 * PI / ts)]
}

/// Frequency response of FIR taps at ω.
pub fn fir_response(taps: &[f64], w: f64, ts: f64) -> num_complex::Complex64 {
    let step = num_complex::Complex64::from_polar(1.0, -w * ts);
    let mut zk = num_complex::Complex64::new(1.0, 0.0);
    let mut acc = num_complex::Complex64::new(0.0, 0.0);
    for &h in taps {
        acc += h * zk;
        zk *= step;
    }
    acc
}

/// Frequency response of sections in parallel with FIR taps at ω.
pub fn structure_response(
    sections: &[Section],
    fir: &[f64],
    w: f64,
    ts: f64,
) -> num_complex::Complex64 {
    let iir = if sections.is_empty() {
        num_complex::Complex64::new(0.0, 0.0)
    } else {
        cascade_response(sections, w, ts)
    };
    iir + fir_response(fir, w, ts)
}

/// Frequency response of a cascade at ω.
pub fn cascade_response(sections: &[Section], w: f64, ts: f64) -> num_complex::Complex64 {
    sections
        .iter()
        .map(|s| s.response(w * ts))
        .product::<num_complex::Complex64>()
}

/// Band error of `sections` (in parallel with `fir`) against `c`.
pub fn band_error(
    c: &Controller,
    sections: &[Section],
    fir: &[f64],
    ts: f64,
    wc: f64,
) -> BandError {
    let [lo, hi] = band(wc, ts);
    let mut e_mag: f64 = 0.0;
    let mut e_ph: f64 = 0.0;
    for w in logspace(lo, hi, 400) {
        let exact = c.response(w);
        let h = structure_response(sections, fir, w, ts);
        e_mag = e_mag.max(((h.norm() - exact.norm()) / exact.norm()).abs());
        e_ph = e_ph.max(wrap_pi(h.arg() - exact.arg()).abs().to_degrees());
    }
    BandError {
        max_rel_mag: e_mag,
        max_phase_deg: e_ph,
        band: [lo, hi],
    }
}

/// Discretises `c` and reports its band error.
pub fn discretize(c: &Controller, spec: &DiscretizeSpec) -> Result<Discretization> {
    positive("ts", spec.ts)?;
    frequency("wc", spec.wc)?;
    in_open("order", spec.order as f64, 0.5, 12.5, "1 <= order <= 12")?;
    let nyquist = PI / spec.ts;
    in_open(
        "wc",
        spec.wc,
        0.0,
        nyquist,
        "below the Nyquist frequency π/ts",
    )?;
    let [lo, hi] = band(spec.wc, spec.ts);
    let assemble = |sections: Vec<Section>, alpha: Option<f64>| {
        let expanded = recurrence(&sections);
        let withheld = sos::recurrence_defect(&expanded, &sections);
        Discretization {
            method: spec.method,
            order: spec.order,
            ts: spec.ts,
            alpha,
            recurrence: withheld.is_none().then_some(expanded),
            recurrence_withheld: withheld,
            band_error: band_error(c, &sections, &[], spec.ts, spec.wc),
            sections,
            fir: Vec::new(),
        }
    };
    let alpha = match spec.alpha {
        Some(a) => Some(in_unit_interval("alpha", a)?),
        None => None,
    };
    match spec.method {
        Method::Oustaloup | Method::RefinedOustaloup => {
            // Approximate over a slightly wider band than the one we are judged on.
            let band = tustin::Band {
                wb: lo / 100.0,
                wh: (hi * 10.0).min(nyquist * 0.95),
                n: spec.order,
                refined: spec.method == Method::RefinedOustaloup,
            };
            let sections = tustin::oustaloup_tustin(c, spec.ts, band, spec.wc)?;
            Ok(assemble(sections, None))
        }
        Method::Cfe => {
            let a = alpha.unwrap_or(AL_ALAOUI);
            Ok(assemble(direct::cfe(c, spec.ts, spec.order, a)?, Some(a)))
        }
        Method::Nrtf => {
            let candidates: Vec<f64> = match alpha {
                Some(a) => vec![a],
                None => (0..=10).map(|i| f64::from(i) / 10.0).collect(),
            };
            let mut best: Option<Discretization> = None;
            let mut last_err = None;
            for a in candidates {
                match direct::nrtf(c, spec.ts, spec.order, a, [lo, hi]) {
                    Ok(sections) => {
                        let d = assemble(sections, Some(a));
                        if best
                            .as_ref()
                            .is_none_or(|b| d.band_error.score() < b.band_error.score())
                        {
                            best = Some(d);
                        }
                    }
                    Err(e) => last_err = Some(e),
                }
            }
            best.ok_or_else(|| {
                last_err.unwrap_or(TuningError::Numerical {
                    what: "NRTF",
                    reason: "no fit".into(),
                })
            })
        }
        Method::Gl => {
            let default = (2.0 * PI / (0.1 * spec.wc * spec.ts)).ceil().min(4096.0) as usize;
            let memory = spec.memory.unwrap_or(default);
            in_open(
                "memory",
                memory as f64,
                0.5,
                100_000.5,
                "1 <= memory <= 100000",
            )?;
            let fir = direct::grunwald_letnikov(c, spec.ts, memory)?;
            Ok(Discretization {
                method: Method::Gl,
                order: memory,
                ts: spec.ts,
                alpha: None,
                recurrence: Some(Recurrence {
                    a: fir.clone(),
                    b: Vec::new(),
                }),
                recurrence_withheld: None,
                band_error: band_error(c, &[], &fir, spec.ts, spec.wc),
                sections: Vec::new(),
                fir,
            })
        }
    }
}

impl BandError {
    /// One number to rank approximations: the larger of the relative
    /// magnitude error and the phase error in radians.
    pub fn score(&self) -> f64 {
        self.max_rel_mag.max(self.max_phase_deg.to_radians())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(ts: f64, wc: f64, order: usize) -> DiscretizeSpec {
        DiscretizeSpec::oustaloup(ts, wc, order)
    }

    #[test]
    fn fo_kc_controller_at_0_1_s_order_4() {
        let c = Controller::FoPi {
            kp: 28.71,
            ki: 6.44,
            lambda: 0.85,
        };
        // Band [0.157, 25.1] rad/s: its top is 0.8 of the Nyquist frequency.
        let d = discretize(&c, &spec(0.1, 15.7, 4)).expect("discretize");
        // Measured: 22.6 % / 8.2° (Tustin this close to Nyquist; the NRTF
        // fit reaches 2.6 % / 4.1° here, see the e2e tests).
        assert!(d.band_error.max_rel_mag < 0.25, "{:?}", d.band_error);
        assert!(d.band_error.max_phase_deg < 9.0, "{:?}", d.band_error);
        // The runtime reproduces the sections' frequency response: a sine in, steady state out.
        let coeffs = DiscreteCoefficients::new(d.sections.clone(), 0.1, -1e9, 1e9).expect("coeffs");
        let mut st = coeffs.zero_state();
        let w = 2.0;
        let (mut re, mut im) = (0.0, 0.0);
        let n0 = 20_000;
        let periods = 200.0;
        let n1 = n0 + (periods * 2.0 * std::f64::consts::PI / (w * 0.1)).round() as usize;
        for k in 0..n1 {
            let t = k as f64 * 0.1;
            let u = coeffs.process(&mut st, (w * t).sin());
            if k >= n0 {
                re += u * (w * t).sin();
                im += u * (w * t).cos();
            }
        }
        let m = (n1 - n0) as f64 / 2.0;
        let measured = num_complex::Complex64::new(re / m, im / m);
        let h = cascade_response(&d.sections, w, 0.1);
        assert!((measured - h).norm() / h.norm() < 1e-2, "{measured} vs {h}");
    }

    #[test]
    fn three_term_fopid_sum_finds_its_complex_zeros() {
        // Regression: the bracketing of the secular equation missed complex
        // zeros of the summed FOPID and the polynomial fallback returned
        // garbage (band error 1.6e24); Aberth completion fixes it.
        let c = Controller::FoPid {
            kp: 3000.0,
            ki: 1.0,
            lambda: 0.9,
            kd: 100.0 / 3000.0,
            mu: 0.9,
        };
        let d = discretize(&c, &spec(0.001, 20.0, 4)).expect("discretize");
        assert!(d.band_error.max_rel_mag < 0.15, "{:?}", d.band_error);
        // Below the top decade (away from Tustin's warping of s^μ): 1.3 % / 3.1°.
        let low = band_error(&c, &d.sections, &[], 0.001, 2.0);
        assert!(low.max_rel_mag < 0.02 && low.max_phase_deg < 4.0, "{low:?}");
    }

    #[test]
    fn afopi_controller_at_6_5_ms() {
        let c = Controller::FoPi {
            kp: 0.0025,
            ki: 38.3771,
            lambda: 0.932,
        };
        let d = discretize(&c, &spec(0.0065, 0.4, 5)).expect("discretize");
        // Measured: 0.59 % / 0.15° over [0.004, 40] rad/s.
        assert!(d.band_error.max_rel_mag < 0.01, "{:?}", d.band_error);
        assert!(d.band_error.max_phase_deg < 0.3, "{:?}", d.band_error);
        // Poles inside the unit circle (or on it for an exact integrator).
        for s in &d.sections {
            let disc = s.a[0] * s.a[0] - 4.0 * s.a[1];
            let r = if disc >= 0.0 {
                ((-s.a[0]).abs() + disc.sqrt()) / 2.0
            } else {
                s.a[1].sqrt()
            };
            assert!(r <= 1.0 + 1e-13, "pole radius {r}");
        }
    }
}
