//! What each axis starts with: the persisted controller and its rollback
//! target, each checked against its own controller, or the configured one.

use super::*;

/// The stored form of the configured controller (id 0).
pub(super) fn configured(axis: &ReadyAxis) -> AppliedController {
    AppliedController {
        id: 0,
        applied_unix_s: 0.0,
        event: "config".into(),
        controller: axis.config.controller.clone(),
        wc_rad_s: axis.wc_rad_s,
        ts: axis.discrete.ts,
        method: format!("{:?}", axis.discrete.method),
        sections: axis.discrete.sections.clone(),
        fir: axis.discrete.fir.clone(),
    }
}

/// Runtime coefficients of a stored controller at the axis's rate and limits;
/// re-discretised if the rate changed since it was stored.
pub(super) fn coefficients_of(
    a: &AppliedController,
    axis: &ReadyAxis,
) -> Result<(DiscreteCoefficients, Option<String>), String> {
    let ts = 1.0 / axis.config.rate_hz;
    let limits = (axis.config.output_min, axis.config.output_max);
    if (a.ts - ts).abs() <= 1e-9 * ts {
        return DiscreteCoefficients::with_fir(
            a.sections.clone(),
            a.fir.clone(),
            ts,
            limits.0,
            limits.1,
        )
        .map(|c| (c, None))
        .map_err(|e| e.to_string());
    }
    let d = auto::select(&a.controller, ts, a.wc_rad_s, None)
        .map_err(|e| format!("cannot re-discretise at {} Hz: {e}", axis.config.rate_hz))?
        .chosen;
    let c = DiscreteCoefficients::with_fir(d.sections, d.fir, ts, limits.0, limits.1)
        .map_err(|e| e.to_string())?;
    Ok((
        c,
        Some(format!(
            "stored at Ts = {} s, re-discretised for {} Hz",
            a.ts, axis.config.rate_hz
        )),
    ))
}

/// The structural checks of a stored controller, before its response is
/// compared: a valid controller, a positive `ts` and `wc_rad_s` below the
/// Nyquist frequency, finite coefficients, at most 64 sections and 4096 FIR
/// taps (a discretisation has far fewer; a file with more is not ours).
pub fn check_stored_shape(a: &AppliedController) -> Result<(), String> {
    if !(a.ts.is_finite() && a.ts > 0.0 && a.wc_rad_s.is_finite() && a.wc_rad_s > 0.0) {
        return Err(format!(
            "ts {} s and wc_rad_s {} must be positive",
            a.ts, a.wc_rad_s
        ));
    }
    if a.wc_rad_s >= std::f64::consts::PI / a.ts {
        return Err(format!(
            "wc_rad_s {} is not below the Nyquist frequency π/ts",
            a.wc_rad_s
        ));
    }
    a.controller
        .validate()
        .map_err(|e| format!("its controller: {e}"))?;
    if a.sections.is_empty() && a.fir.is_empty() {
        return Err("no sections and no FIR taps".into());
    }
    if a.sections.len() > 64 || a.fir.len() > 4096 {
        return Err(format!(
            "{} sections and {} FIR taps: more than a discretisation has (64 / 4096)",
            a.sections.len(),
            a.fir.len()
        ));
    }
    let coefficients = a.sections.iter().flat_map(|s| s.b.iter().chain(&s.a));
    if !coefficients.chain(&a.fir).all(|c| c.is_finite()) {
        return Err("a coefficient is not finite".into());
    }
    Ok(())
}

/// Checks a stored controller: its sections must be what its controller
/// discretises to. Their in-band response against the exact `C(jω)` must be
/// within the error of a fresh discretisation at the same `Ts` and ωc
/// (1.5 × its error + 2 % in magnitude, + 2° in phase): a file whose
/// sections were edited, or belong to another controller, is refused.
pub fn verify_stored(a: &AppliedController) -> Result<(), String> {
    check_stored_shape(a)?;
    let fresh = auto::select(&a.controller, a.ts, a.wc_rad_s, None)
        .map_err(|e| format!("its controller cannot be discretised: {e}"))?
        .chosen
        .band_error;
    let stored =
        fractune_tuning::discrete::band_error(&a.controller, &a.sections, &a.fir, a.ts, a.wc_rad_s);
    let (mag_tol, ph_tol) = (
        1.5 * fresh.max_rel_mag + 0.02,
        1.5 * fresh.max_phase_deg + 2.0,
    );
    if !(stored.max_rel_mag <= mag_tol && stored.max_phase_deg <= ph_tol) {
        return Err(format!(
            "its sections do not discretise its controller: in-band error {:.1} % / {:.1}° (a fresh discretisation: {:.1} % / {:.1}°)",
            100.0 * stored.max_rel_mag,
            stored.max_phase_deg,
            100.0 * fresh.max_rel_mag,
            fresh.max_phase_deg
        ));
    }
    Ok(())
}

/// The controller a restart runs, and the one before it (the rollback target).
pub(super) fn restore(
    axis: &ReadyAxis,
    store: &Store,
) -> (AppliedController, Option<AppliedController>) {
    let name = &axis.config.name;
    let restored = store.restore(&verify_stored);
    for w in &restored.warnings {
        tracing::warn!("axis {name}: {w}");
    }
    let Some(current) = restored.applied else {
        return (configured(axis), None);
    };
    match coefficients_of(&current, axis) {
        Ok((_, note)) => {
            if let Some(n) = note {
                tracing::warn!("axis {name}: {n}");
            }
            tracing::info!(
                "axis {name}: running the applied controller #{} ({})",
                current.id,
                current.event
            );
            let previous = store
                .rollback_target()
                .map(|p| p.unwrap_or_else(|| configured(axis)))
                .filter(|p| p.id == 0 || verify_stored(p).is_ok())
                .filter(|p| coefficients_of(p, axis).is_ok());
            (current, previous)
        }
        Err(e) => {
            tracing::warn!(
                "axis {name}: the applied controller #{} is unusable ({e}); running the configured one",
                current.id
            );
            (configured(axis), None)
        }
    }
}

pub(super) fn active_of(a: &AppliedController, axis: &ReadyAxis) -> Option<Box<Active>> {
    coefficients_of(a, axis)
        .ok()
        .map(|(c, _)| Active::new(a.id, c))
}
