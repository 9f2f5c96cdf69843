//! Integer-order baselines: Ziegler–Nichols, Åström–Hägglund, SIMC.

use crate::controller::Controller;
use crate::error::{Result, TuningError, finite, frequency, in_open, non_negative, positive};
use crate::plant::{Plant, PlantSpec};
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::PI;

/// Which terms an integer design uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PidType {
    /// Proportional only.
    P,
    /// PI.
    Pi,
    /// PID.
    Pid,
}

/// Parallel PID from the ideal form `K(1 + 1/(Ti s) + Td s)`, with the
/// derivative filtered by `tf = Td/N` (`N = 0`: no filter).
fn ideal_to_parallel(k: f64, ti: Option<f64>, td: f64, filter_n: f64) -> Controller {
    Controller::Pid {
        kp: k,
        ki: ti.map_or(0.0, |ti| k / ti),
        kd: k * td,
        tf: if filter_n > 0.0 && td > 0.0 {
            td / filter_n
        } else {
            0.0
        },
    }
}

/// Ziegler–Nichols ultimate-cycle rules from `(Ku, Tu)`:
/// P `0.5Ku`; PI `0.45Ku, Ti = Tu/1.2`; PID `0.6Ku, Ti = Tu/2, Td = Tu/8`.
pub fn ziegler_nichols(ku: f64, tu: f64, kind: PidType, filter_n: f64) -> Result<Controller> {
    positive("ku", ku)?;
    positive("tu", tu)?;
    non_negative("filter_n", filter_n)?;
    Ok(match kind {
        PidType::P => ideal_to_parallel(0.5 * ku, None, 0.0, 0.0),
        PidType::Pi => ideal_to_parallel(0.45 * ku, Some(tu / 1.2), 0.0, 0.0),
        PidType::Pid => ideal_to_parallel(0.6 * ku, Some(tu / 2.0), tu / 8.0, filter_n),
    })
}

/// Åström–Hägglund (1984) phase-margin PID from the ultimate point: moves
/// `−1/Ku` to `e^{j(−π+φm)}` with `K = Ku cos φm`, `Ti = α·Td`,
/// `Td = Tu (tan φm + sqrt(4/α + tan² φm))/(4π)`.
pub fn astrom_hagglund_pid(
    ku: f64,
    tu: f64,
    pm_deg: f64,
    alpha: f64,
    filter_n: f64,
) -> Result<Controller> {
    positive("ku", ku)?;
    positive("tu", tu)?;
    in_open("pm", pm_deg, 0.0, 90.0, "0 < pm < 90 degrees")?;
    positive("alpha", alpha)?;
    non_negative("filter_n", filter_n)?;
    let t = pm_deg.to_radians().tan();
    let td = tu * (t + (4.0 / alpha + t * t).sqrt()) / (4.0 * PI);
    Ok(ideal_to_parallel(
        ku * pm_deg.to_radians().cos(),
        Some(alpha * td),
        td,
        filter_n,
    ))
}

/// Åström–Hägglund point placement with a PI: from a measured plant point
/// `G(jω)` (a relay test, with artificial delay when the point is not the
/// ultimate one), choose `K`, `Ti` so that `L(jω) = e^{j(−π+φm)}`. A PI only
/// lags, so this needs `arg G(jω) > −π + φm` (never true at the ultimate point).
pub fn astrom_hagglund_pi(plant_point: Complex64, w: f64, pm_deg: f64) -> Result<Controller> {
    finite("plant_response.re", plant_point.re)?;
    finite("plant_response.im", plant_point.im)?;
    frequency("wc", w)?;
    in_open("pm", pm_deg, 0.0, 180.0, "0 < pm < 180 degrees")?;
    let phi_c = crate::frequency::wrap_pi(-PI + pm_deg.to_radians() - plant_point.arg());
    if !(phi_c < 0.0 && phi_c > -PI / 2.0) {
        return Err(TuningError::Infeasible {
            method: "astrom-hagglund pi",
            reason: format!(
                "the PI must shift the phase by {:.2}° at ω = {w}; a PI gives a lag in (−90°, 0°): measure a point with less phase lag (relay with artificial delay)",
                phi_c.to_degrees()
            ),
        });
    }
    let ti = 1.0 / (w * (-phi_c).tan());
    let k = phi_c.cos() / plant_point.norm();
    Ok(ideal_to_parallel(k, Some(ti), 0.0, 0.0))
}

/// SIMC (Skogestad 2003) from a FOPDT or overdamped SOPDT model:
/// `Kc = τ1/(k(τc + θ))`, `τI = min(τ1, 4(τc + θ))`, and for SOPDT a series
/// derivative `τD = τ2`, converted to the parallel form. `τc` defaults to θ.
pub fn simc(plant: &Plant, tau_c: Option<f64>, filter_n: f64) -> Result<Controller> {
    non_negative("filter_n", filter_n)?;
    let (k, t1, t2, theta) = match *plant.spec() {
        PlantSpec::Fopdt { k, tau, delay } => (k, tau, 0.0, delay),
        PlantSpec::Sopdt {
            k,
            tau1: Some(a),
            tau2: Some(b),
            delay,
            ..
        } => (k, a.max(b), a.min(b), delay),
        PlantSpec::Sopdt {
            k,
            wn: Some(wn),
            zeta: Some(z),
            delay,
            ..
        } if z >= 1.0 => {
            let r = (z * z - 1.0).sqrt();
            (k, 1.0 / (wn * (z - r)), 1.0 / (wn * (z + r)), delay)
        }
        _ => {
            return Err(TuningError::NotApplicable {
                test: "SIMC",
                reason: "needs a FOPDT or an overdamped SOPDT model (identify one first)".into(),
            });
        }
    };
    let tc = match tau_c {
        Some(t) => positive("tau_c", t)?,
        None if theta > 0.0 => theta,
        None => {
            return Err(TuningError::Invalid {
                what: "SIMC",
                reason: "the model has no dead time: give tau_c explicitly".into(),
            });
        }
    };
    let kc = t1 / (k * (tc + theta));
    let ti = t1.min(4.0 * (tc + theta));
    if t2 > 0.0 {
        // Series K(1 + 1/(τI s))(1 + τD s) → ideal K' = K(1 + τD/τI), Ti' = τI + τD, Td' = τI τD/(τI + τD)
        let kp = kc * (1.0 + t2 / ti);
        let ti_p = ti + t2;
        let td_p = ti * t2 / (ti + t2);
        Ok(ideal_to_parallel(kp, Some(ti_p), td_p, filter_n))
    } else {
        Ok(ideal_to_parallel(kc, Some(ti), 0.0, 0.0))
    }
}
