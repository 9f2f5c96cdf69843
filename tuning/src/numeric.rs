//! Small scalar solvers shared by the design and analysis code.

/// Root of `f` in `[a, b]` given `f(a)·f(b) ≤ 0`, by the Illinois variant of
/// regula falsi (superlinear, bracketing, never leaves the interval).
pub fn illinois(mut f: impl FnMut(f64) -> f64, mut a: f64, mut b: f64, tol: f64) -> f64 {
    let mut fa = f(a);
    let mut fb = f(b);
    if fa == 0.0 {
        return a;
    }
    if fb == 0.0 {
        return b;
    }
    let mut side = 0i8;
    let mut c = 0.5 * (a + b);
    for _ in 0..200 {
        c = (a * fb - b * fa) / (fb - fa);
        if !c.is_finite() || c <= a.min(b) || c >= a.max(b) {
            c = 0.5 * (a + b);
        }
        let fc = f(c);
        if fc == 0.0 || (b - a).abs() <= tol * (1.0 + c.abs()) {
            return c;
        }
        if fc.signum() == fb.signum() {
            b = c;
            fb = fc;
            if side == -1 {
                fa *= 0.5;
            }
            side = -1;
        } else {
            a = c;
            fa = fc;
            if side == 1 {
                fb *= 0.5;
            }
            side = 1;
        }
    }
    c
}

/// Minimiser of a unimodal `f` on `[a, b]` by golden-section search.
pub fn golden_min(mut f: impl FnMut(f64) -> f64, mut a: f64, mut b: f64, tol: f64) -> f64 {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let mut fc = f(c);
    let mut fd = f(d);
    while (b - a).abs() > tol {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    0.5 * (a + b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn illinois_finds_a_bracketed_root() {
        let r = illinois(|x| x * x - 2.0, 0.0, 2.0, 1e-15);
        assert!((r - 2f64.sqrt()).abs() < 1e-14);
        let r = illinois(|x| (x - 0.3).powi(3), -1.0, 1.0, 1e-15);
        assert!((r - 0.3).abs() < 1e-4);
    }

    #[test]
    fn the_golden_section_finds_a_unimodal_minimum() {
        let m = golden_min(|x| (x - 1.234).powi(2), 0.0, 3.0, 1e-10);
        assert!((m - 1.234).abs() < 1e-8);
    }
}
