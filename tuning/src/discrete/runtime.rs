//! The controller the loop runs: immutable coefficients, a small mutable
//! state, output clamp with anti-windup, bumpless initialisation.
//!
//! The structure is a cascade of second-order sections (what every IIR
//! method produces) in parallel with an optional FIR (the Grünwald–Letnikov
//! method's short-memory sum): `u = SOS(e) + Σ h_j e[k − j]`.

use super::sos::Section;
use crate::error::{Result, TuningError, finite};
use serde::Serialize;

/// Validated coefficients: sections and/or FIR taps, sampling period, output limits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DiscreteCoefficients {
    sections: Vec<Section>,
    fir: Vec<f64>,
    ts: f64,
    u_min: f64,
    u_max: f64,
    /// Sign of the instantaneous gain: the direction `e` drives `u`.
    gain_sign: f64,
    /// The direct (instantaneous) gain `∂u/∂e`: product of the sections' b0
    /// plus the FIR's h0.
    direct: f64,
    /// The section that holds the output (integrates): the first pure
    /// integrator, else the one with the largest DC gain.
    holder: Option<usize>,
}

/// Transposed direct form II states (two per section) and the FIR's past inputs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DiscreteState {
    s: Vec<[f64; 2]>,
    /// Ring buffer of `e[k−1], e[k−2], …` (FIR only).
    past: Vec<f64>,
    /// Index of `e[k−1]` in `past`.
    head: usize,
}

impl DiscreteCoefficients {
    /// Checks that every coefficient is finite and the limits are ordered.
    pub fn new(sections: Vec<Section>, ts: f64, u_min: f64, u_max: f64) -> Result<Self> {
        Self::with_fir(sections, Vec::new(), ts, u_min, u_max)
    }

    /// Sections in parallel with FIR taps `h_0, h_1, …` (either may be empty, not both).
    pub fn with_fir(
        sections: Vec<Section>,
        fir: Vec<f64>,
        ts: f64,
        u_min: f64,
        u_max: f64,
    ) -> Result<Self> {
        for sec in &sections {
            for &c in sec.b.iter().chain(sec.a.iter()) {
                finite("sos", c)?;
            }
        }
        for &c in &fir {
            finite("fir", c)?;
        }
        crate::error::positive("ts", ts)?;
        if u_min.is_nan() || u_max.is_nan() || u_min >= u_max {
            return Err(TuningError::Invalid {
                what: "output limits",
                reason: format!("need u_min < u_max, got [{u_min}, {u_max}]"),
            });
        }
        if sections.is_empty() && fir.is_empty() {
            return Err(TuningError::Invalid {
                what: "discrete controller",
                reason: "no sections and no FIR taps".into(),
            });
        }
        let b0: f64 = if sections.is_empty() {
            0.0
        } else {
            sections.iter().map(|s| s.b[0]).product()
        };
        let direct = b0 + fir.first().copied().unwrap_or(0.0);
        let holder = sections
            .iter()
            .position(|sec| !sec.dc_gain().is_finite())
            .or_else(|| {
                (0..sections.len()).max_by(|&a, &b| {
                    let g = |i: usize| sections[i].dc_gain().abs();
                    g(a).total_cmp(&g(b))
                })
            });
        Ok(Self {
            holder,
            direct: if direct.is_finite() { direct } else { 0.0 },
            gain_sign: if direct < 0.0 { -1.0 } else { 1.0 },
            sections,
            fir,
            ts,
            u_min,
            u_max,
        })
    }

    /// The sections.
    pub fn sections(&self) -> &[Section] {
        &self.sections
    }
    /// The FIR taps (empty for a pure IIR).
    pub fn fir(&self) -> &[f64] {
        &self.fir
    }
    /// Sampling period (s).
    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// A zero state of the right size.
    pub fn zero_state(&self) -> DiscreteState {
        DiscreteState {
            s: vec![[0.0; 2]; self.sections.len()],
            past: vec![0.0; self.fir.len().saturating_sub(1)],
            head: 0,
        }
    }

    /// Output for error `e`, updating `state`. No allocation, no scratch.
    ///
    /// Anti-windup by conditioning (Hanus): when the output saturates, the
    /// states are updated with the error that would have produced exactly
    /// the limit, `e' = e + (u_sat − u)/g0` (`g0` the direct gain), so every
    /// section stays consistent with what the drive really received: no
    /// windup of the integrating part, and no lead memory frozen by a short
    /// derivative kick into the limits (which would distort the step after
    /// it). A strictly proper controller (`g0 = 0`) holds its states instead.
    #[inline]
    pub fn process(&self, state: &mut DiscreteState, e: f64) -> f64 {
        let y = self.output(state, e);
        let u = y.clamp(self.u_min, self.u_max);
        if u == y {
            self.process_linear(state, e);
        } else if self.direct != 0.0 {
            self.process_linear(state, e + (u - y) / self.direct);
        } else {
            let push = e * self.gain_sign;
            let winding = (y > self.u_max && push > 0.0) || (y < self.u_min && push < 0.0);
            if !winding {
                self.process_linear(state, e);
            }
        }
        u
    }

    /// Output for error `e` with no clamp and no anti-windup, updating
    /// `state`: a controller tracking a loop it does not drive (the warm-up of
    /// a bumpless transfer) must not freeze on limits it does not meet.
    #[inline]
    pub fn process_linear(&self, state: &mut DiscreteState, e: f64) -> f64 {
        let y = self.output(state, e);
        let mut x = e;
        for (sec, st) in self.sections.iter().zip(state.s.iter_mut()) {
            let y = sec.b[0] * x + st[0];
            *st = [
                sec.b[1] * x - sec.a[0] * y + st[1],
                sec.b[2] * x - sec.a[1] * y,
            ];
            x = y;
        }
        if !state.past.is_empty() {
            state.head = state.head.checked_sub(1).unwrap_or(state.past.len() - 1);
            state.past[state.head] = e;
        }
        y
    }

    /// Unclamped output for input `e` from `state`, without touching it
    /// (TDF-II: `y = b0·x + s1` per section; FIR over the ring buffer).
    fn output(&self, state: &DiscreteState, e: f64) -> f64 {
        let iir = if self.sections.is_empty() {
            0.0
        } else {
            self.sections
                .iter()
                .zip(&state.s)
                .fold(e, |x, (sec, st)| sec.b[0] * x + st[0])
        };
        iir + self.fir_output(state, e)
    }

    fn fir_output(&self, state: &DiscreteState, e: f64) -> f64 {
        let Some((&h0, taps)) = self.fir.split_first() else {
            return 0.0;
        };
        let (wrapped, from_head) = state.past.split_at(state.head);
        // past[head..] holds e[k−1], e[k−2], …; wrapping to past[..head].
        let mut acc = h0 * e;
        let mut hs = taps.iter();
        for (h, x) in hs.by_ref().zip(from_head) {
            acc += h * x;
        }
        for (h, x) in hs.zip(wrapped) {
            acc += h * x;
        }
        acc
    }

    /// Initialises `state` so that the first output for error `e0` is `u0`
    /// (bumpless transfer): every section starts at its DC steady state for
    /// the input that the new controller would see in steady state, and the
    /// last section's first state absorbs the remaining difference. A pure
    /// FIR starts from the constant past error that gives `u0`.
    pub fn bumpless_state(&self, u0: f64, e0: f64) -> DiscreteState {
        let mut st = self.zero_state();
        self.bumpless_into(&mut st, u0, e0);
        st
    }

    /// Shifts `state` so that the output for error `e` becomes `u0`, without
    /// a transient: the holder section (the first pure integrator, else the
    /// slowest section) moves its output by `Δz`, and every section after it
    /// moves along its DC steady state, so the shifted trajectory is the old
    /// one plus a constant `G·Δz` (exactly, for an integrating holder). The
    /// dynamics the state carries (its error history) are kept. This is the
    /// switch of a bumpless transfer after the controller tracked the loop's
    /// real error; no allocation.
    pub fn shift_to(&self, st: &mut DiscreteState, u0: f64, e: f64) {
        if !self.fits(st) {
            self.bumpless_into(st, u0, e);
            return;
        }
        let Some(k) = self.holder() else {
            // FIR only: move the whole past by the offset that gives u0.
            let tail: f64 = self.fir.iter().skip(1).sum();
            if tail != 0.0 && tail.is_finite() {
                let d = (u0 - self.output(st, e)) / tail;
                st.past.iter_mut().for_each(|x| *x += d);
            }
            return;
        };
        let below: f64 = self.sections[k + 1..]
            .iter()
            .map(Section::dc_gain)
            .product();
        let dz = if below.is_finite() && below != 0.0 {
            (u0 - self.output(st, e)) / below
        } else {
            0.0
        };
        let mut dx = 0.0;
        for (i, (sec, s)) in self
            .sections
            .iter()
            .zip(st.s.iter_mut())
            .enumerate()
            .skip(k)
        {
            if i == k {
                // Excite only the holder's slowest mode p: with no input the
                // output then follows Δz·pᵏ (a constant for an integrator),
                // leaving any fast or ringing mode untouched.
                let p = slowest_real_pole(sec);
                s[0] += dz;
                s[1] += dz * (p + sec.a[0]);
                dx = dz;
                continue;
            }
            let dy = sec.dc_gain() * dx;
            s[0] += dy - sec.b[0] * dx;
            s[1] += sec.b[2] * dx - sec.a[1] * dy;
            dx = dy;
        }
        let y = self.output(st, e);
        if let Some(last) = st.s.last_mut() {
            last[0] += u0 - y;
        }
    }

    /// The section that holds the output: the first pure integrator, else
    /// the one with the largest DC gain.
    fn holder(&self) -> Option<usize> {
        self.holder
    }

    /// Whether `state` has the shape these coefficients need.
    pub fn fits(&self, state: &DiscreteState) -> bool {
        state.s.len() == self.sections.len() && state.past.len() == self.fir.len().saturating_sub(1)
    }

    /// [`bumpless_state`](Self::bumpless_state) into an existing state, without
    /// allocating (for a swap inside a real-time tick). `state` must
    /// [`fit`](Self::fits) (one from [`zero_state`](Self::zero_state)); a state
    /// of another shape is reshaped first, which allocates.
    pub fn bumpless_into(&self, st: &mut DiscreteState, u0: f64, e0: f64) {
        if !self.fits(st) {
            *st = self.zero_state();
        }
        st.head = 0;
        if self.sections.is_empty() {
            let tail: f64 = self.fir.iter().skip(1).sum();
            let x = if tail != 0.0 && tail.is_finite() {
                (u0 - self.fir[0] * e0) / tail
            } else {
                0.0
            };
            st.past.fill(x);
            return;
        }
        // Every section sits at its DC steady state for the input it sees
        // when `e0` has been constant (no derivative kick; a pure integrator
        // starts at 0), then the holder moves the output to `u0`.
        st.past.fill(e0);
        let mut x = e0;
        for (sec, s) in self.sections.iter().zip(st.s.iter_mut()) {
            let g = sec.dc_gain();
            let y = if g.is_finite() { g * x } else { 0.0 };
            *s = [y - sec.b[0] * x, sec.b[2] * x - sec.a[1] * y];
            x = y;
        }
        self.shift_to(st, u0, e0);
    }
}

impl DiscreteCoefficients {
    /// The recurrence's frequency response `C(e^{jωTs})` at ω (rad/s).
    pub fn response(&self, w: f64) -> num_complex::Complex64 {
        super::structure_response(&self.sections, &self.fir, w, self.ts)
    }

    /// The DC gain of the whole controller (infinite with an integrator).
    pub fn dc_gain(&self) -> f64 {
        let iir: f64 = if self.sections.is_empty() {
            0.0
        } else {
            self.sections.iter().map(Section::dc_gain).product()
        };
        iir + self.fir.iter().sum::<f64>()
    }

    /// Initialises `state` at the operating point of a bumpless handover:
    /// the output for error `e0` is `u0`, with the controller at rest.
    ///
    /// The controller's own equilibrium for output `u0` is the error
    /// `e_ss = u0 / C(1)` (0 with an integrator; tiny for the finite but huge
    /// DC gain of an approximated fractional integrator): every section is put
    /// at its DC steady state for `e_ss`, which is a fixed point — the
    /// integrating and slow modes carry `u0`, nothing drifts. The difference
    /// of the current error from `e_ss` is then absorbed by
    /// [`shift_to`](Self::shift_to), so the first output is exactly `u0` and
    /// the fast modes respond only to how the error changes from here on.
    ///
    /// Unlike [`bumpless_into`](Self::bumpless_into) with `e0` ≠ `e_ss`, this
    /// never loads a near-integrator with `C(1)·e0` (whose release would be a
    /// transient of that size), nor leaves a slow mode decaying away from
    /// `u0` (a drift the slow integral action then takes minutes to undo).
    /// No allocation when `state` [fits](Self::fits).
    pub fn settle_into(&self, st: &mut DiscreteState, u0: f64, e0: f64) {
        let k = self.dc_gain();
        let e_ss = if k.is_finite() && k != 0.0 {
            u0 / k
        } else {
            0.0
        };
        let e_ss = if e_ss.is_finite() { e_ss } else { 0.0 };
        self.bumpless_into(st, u0, e_ss);
        self.shift_to(st, u0, e0);
    }
}

/// The real pole of a section closest to z = 1 (1 when its poles are complex:
/// the integrator-like increment is then the best available).
fn slowest_real_pole(sec: &Section) -> f64 {
    let [a1, a2] = sec.a;
    let disc = a1 * a1 - 4.0 * a2;
    if disc < 0.0 {
        return 1.0;
    }
    let r = disc.sqrt();
    let (p, q) = ((-a1 + r) / 2.0, (-a1 - r) / 2.0);
    if (1.0 - p).abs() <= (1.0 - q).abs() {
        p
    } else {
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn integrator(ts: f64) -> DiscreteCoefficients {
        // Tustin integrator ts/2 (1 + z⁻¹)/(1 − z⁻¹)
        DiscreteCoefficients::new(
            vec![Section {
                b: [ts / 2.0, ts / 2.0, 0.0],
                a: [-1.0, 0.0],
            }],
            ts,
            -1.0,
            1.0,
        )
        .expect("valid")
    }

    #[test]
    fn integrates_and_clamps_without_windup() {
        let c = integrator(0.1);
        let mut s = c.zero_state();
        let mut u = 0.0;
        for _ in 0..100 {
            u = c.process(&mut s, 1.0);
        }
        assert_eq!(u, 1.0);
        // Reversing the error leaves saturation at once (no wound-up state).
        let u_back = c.process(&mut s, -1.0);
        assert!(u_back < 1.0, "{u_back}");
    }

    #[test]
    fn bumpless_start_hits_the_given_output() {
        let c = integrator(0.01);
        let st = c.bumpless_state(0.37, 0.2);
        let mut s2 = st.clone();
        assert!((c.process(&mut s2, 0.2) - 0.37).abs() < 1e-12);
    }

    #[test]
    fn fir_part_convolves_past_errors() {
        let c = DiscreteCoefficients::with_fir(vec![], vec![1.0, 0.5, 0.25], 0.1, -10.0, 10.0)
            .expect("valid");
        let mut s = c.zero_state();
        let out: Vec<f64> = [1.0, 0.0, 0.0, 0.0, 2.0, 0.0]
            .iter()
            .map(|&e| c.process(&mut s, e))
            .collect();
        assert_eq!(out, vec![1.0, 0.5, 0.25, 0.0, 2.0, 1.0]);
        let st = c.bumpless_state(3.0, 1.0);
        let mut s2 = st.clone();
        assert!((c.process(&mut s2, 1.0) - 3.0).abs() < 1e-12);
    }

    /// The VTOL's FO-PI (afopi eq. 37) at 6.5 ms: handed over at u0 = 2.28
    /// with e = −0.57 its output starts at u0 and then moves only by what
    /// the controller's own dynamics give for that error (no transient of
    /// the fractional integrator's DC gain × e).
    #[test]
    fn settle_into_hands_over_a_fractional_pi_without_a_transient() {
        use crate::controller::Controller;
        let c = Controller::FoPi {
            kp: 0.0025225,
            ki: 38.3949,
            lambda: 0.932,
        };
        let ts = 0.0065;
        // A realisation with a finite but huge DC gain (Xue's refined filter
        // cancels the integrator), the kind that made the VTOL jump.
        let spec = crate::discrete::DiscretizeSpec {
            method: crate::discrete::Method::RefinedOustaloup,
            ..crate::discrete::DiscretizeSpec::oustaloup(ts, 0.4, 5)
        };
        let d = crate::discrete::discretize(&c, &spec).expect("discretise");
        let k = DiscreteCoefficients::with_fir(d.sections, d.fir, ts, 0.0, 12.0).expect("valid");
        let (u0, e0) = (2.28, -0.57);
        let mut st = k.zero_state();
        k.settle_into(&mut st, u0, e0);
        let first = k.process(&mut st, e0);
        assert!((first - u0).abs() < 1e-9, "{first}");
        // Over the next second the output changes at about the integral
        // action's rate for e0 (kp·ki·e0 per s ≈ −0.055 /s), never by more
        // than a few times that.
        let mut worst: f64 = 0.0;
        for _ in 0..154 {
            let u = k.process(&mut st, e0);
            worst = worst.max((u - u0).abs());
        }
        assert!(worst < 0.3, "moved {worst} in one second");
        // The DC-steady-state initialisation is what made the VTOL jump.
        let mut old = k.bumpless_state(u0, e0);
        let old_worst = (0..154)
            .map(|_| (k.process(&mut old, e0) - u0).abs())
            .fold(0.0, f64::max);
        assert!(old_worst > 1.0, "bumpless_into moved {old_worst}");
        let mut st2 = k.zero_state();
        k.settle_into(&mut st2, u0, 0.0);
        assert!((k.process(&mut st2, 0.0) - u0).abs() < 1e-9);
    }

    #[test]
    fn bad_coefficients_are_refused_naming_what_is_wrong() {
        assert!(matches!(
            DiscreteCoefficients::new(vec![], 0.1, -1.0, 1.0),
            Err(TuningError::Invalid {
                what: "discrete controller",
                ..
            })
        ));
        assert!(
            DiscreteCoefficients::new(
                vec![Section {
                    b: [f64::NAN, 0.0, 0.0],
                    a: [0.0, 0.0]
                }],
                0.1,
                -1.0,
                1.0
            )
            .is_err()
        );
    }
}
