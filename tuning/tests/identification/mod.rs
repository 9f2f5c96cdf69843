//! Step identification on synthetic records (issue #3 accuracy targets):
//! several plants, noise levels and seeds; the table prints with `--nocapture`.

use fractune_tuning::identify::{IdentifyOptions, Order, StepModel, identify};
use fractune_tuning::rng::Rng;

/// A sampled step experiment on `truth`: input `u0 → u0 + du` at `t_step`,
/// output around `y0`, white noise σ = `noise · |K du|`.
pub struct Experiment {
    pub truth: StepModel,
    pub ts: f64,
    pub duration: f64,
    pub t_step: f64,
    pub u0: f64,
    pub du: f64,
    pub y0: f64,
}

impl Experiment {
    pub fn record(&self, noise: f64, seed: u64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let mut rng = Rng::new(seed);
        let n = (self.duration / self.ts).round() as usize + 1;
        let sigma = noise * (self.truth.gain() * self.du).abs();
        let t: Vec<f64> = (0..n).map(|i| i as f64 * self.ts).collect();
        let u = t
            .iter()
            .map(|&v| {
                if v >= self.t_step - 1e-12 {
                    self.u0 + self.du
                } else {
                    self.u0
                }
            })
            .collect();
        let y = t
            .iter()
            .map(|&v| {
                self.y0 + self.du * self.truth.response(v - self.t_step) + sigma * rng.normal()
            })
            .collect();
        (t, u, y)
    }
}

fn params(m: &StepModel) -> (f64, f64, f64, f64) {
    match *m {
        StepModel::Fopdt { k, tau, delay } => (k, delay, tau, f64::NAN),
        StepModel::Sopdt { k, wn, zeta, delay } => (k, delay, wn, zeta),
    }
}

fn rel(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

pub fn cases() -> Vec<(&'static str, Experiment)> {
    vec![
        (
            "fopdt k2 tau3 d1",
            Experiment {
                truth: StepModel::Fopdt {
                    k: 2.0,
                    tau: 3.0,
                    delay: 1.0,
                },
                ts: 0.05,
                duration: 40.0,
                t_step: 2.0,
                u0: 1.0,
                du: 2.0,
                y0: 5.0,
            },
        ),
        (
            "sopdt over, k<0, step down",
            Experiment {
                truth: StepModel::Sopdt {
                    k: -1.5,
                    wn: 0.5,
                    zeta: 1.25,
                    delay: 0.5,
                },
                ts: 0.05,
                duration: 60.0,
                t_step: 5.0,
                u0: 10.0,
                du: -4.0,
                y0: -3.0,
            },
        ),
        (
            "sopdt zeta 0.6",
            Experiment {
                truth: StepModel::Sopdt {
                    k: 0.8,
                    wn: 1.2,
                    zeta: 0.6,
                    delay: 0.25,
                },
                ts: 0.02,
                duration: 20.0,
                t_step: 1.0,
                u0: 0.0,
                du: 1.0,
                y0: 0.0,
            },
        ),
        (
            "VTOL-like 5 ms, 6.3 step",
            Experiment {
                truth: StepModel::Sopdt {
                    k: 4.27,
                    wn: 1.0 / 0.1817f64.sqrt(),
                    zeta: 0.1449 / (2.0 * 0.1817f64.sqrt()),
                    delay: 0.8,
                },
                ts: 0.005,
                duration: 40.0,
                t_step: 0.0,
                u0: 0.0,
                du: 6.3,
                y0: 0.0,
            },
        ),
    ]
}

#[test]
fn identification_meets_accuracy_targets() {
    eprintln!(
        "{:<28} {:>5} {:>4} {:>5} {:>9} {:>10} {:>9} {:>9} {:>13}",
        "case", "noise", "seed", "order", "K err %", "delay err", "τ/ωn %", "ζ %", "method"
    );
    let mut failures = Vec::new();
    for (name, exp) in cases() {
        let (k0, d0, a0, z0) = params(&exp.truth);
        for (noise, seeds) in [(0.0, 1..2u64), (0.02, 1..6u64)] {
            for seed in seeds {
                let (t, u, y) = exp.record(noise, seed);
                let id = identify(&t, &u, &y, &IdentifyOptions::default()).expect(name);
                let (k, d, a, z) = params(&id.model);
                let ek = rel(k, k0);
                let ed = (d - d0).abs() / exp.ts;
                let ea = rel(a, a0);
                let ez = if z0.is_nan() { 0.0 } else { rel(z, z0) };
                eprintln!(
                    "{name:<28} {:>5.2} {seed:>4} {:>5?} {:>9.4} {:>7.2} smp {:>9.3} {:>9.3} {:>13?}",
                    noise,
                    id.quality.order,
                    100.0 * ek,
                    ed,
                    100.0 * ea,
                    100.0 * ez,
                    id.method
                );
                let order_ok = id.quality.order == exp.truth.order();
                let ok = if noise == 0.0 {
                    order_ok && ek < 0.005 && ed <= 2.0 && ea < 0.03 && ez < 0.03
                } else {
                    order_ok && ek < 0.02 && ea < 0.10
                };
                if !ok {
                    failures.push(format!("{name} noise {noise} seed {seed}: {:?}", id.model));
                }
                assert!(id.r2 > 0.95, "{name}: R² {}", id.r2);
                assert!(id.quality.settled, "{name}");
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn flags_unsettled_records_and_the_dead_time_bound() {
    let exp = Experiment {
        truth: StepModel::Fopdt {
            k: 1.0,
            tau: 10.0,
            delay: 0.5,
        },
        ts: 0.1,
        duration: 12.0,
        t_step: 0.0,
        u0: 0.0,
        du: 1.0,
        y0: 0.0,
    };
    let (t, u, y) = exp.record(0.0, 1);
    let id = identify(&t, &u, &y, &IdentifyOptions::default()).expect("flagged, not refused");
    assert!(!id.quality.settled);
    assert!(
        id.quality
            .warnings
            .iter()
            .any(|w| w.contains("not settled"))
    );
    // Even unsettled, the least-squares fit recovers the clean FOPDT.
    let StepModel::Fopdt { k, tau, delay } = id.model else {
        panic!("{:?}", id.model)
    };
    assert!(rel(k, 1.0) < 1e-6 && rel(tau, 10.0) < 1e-6 && (delay - 0.5).abs() < 1e-6);

    let (_, settled) = cases().swap_remove(0);
    let (t, u, y) = settled.record(0.0, 1);
    let capped = IdentifyOptions {
        dead_time_max: Some(0.6),
        ..IdentifyOptions::default()
    };
    let id = identify(&t, &u, &y, &capped).expect("flagged");
    assert!(id.quality.dead_time_at_bound, "{:?}", id.model);
    assert!(id.model.delay() <= 0.6 + 1e-12);
    assert!(
        id.quality
            .warnings
            .iter()
            .any(|w| w.contains("search bound"))
    );
}

#[test]
fn order_is_sopdt_for_a_lag_chain_and_fopdt_for_a_single_lag() {
    let (_, e) = cases().swap_remove(1);
    let (t, u, y) = e.record(0.0, 1);
    let id = identify(&t, &u, &y, &IdentifyOptions::default()).expect("sopdt");
    assert_eq!(id.quality.order, Order::Sopdt);
    // The plant file form of an overdamped SOPDT uses time constants.
    let spec = id.plant_spec();
    let text = format!("{spec:?}");
    assert!(
        text.contains("tau1: Some") && text.contains("tau2: Some"),
        "{text}"
    );
}

#[test]
fn area_methods_alone_on_clean_data() {
    // Without the least-squares polish: the paper's method and the variant
    // integrating to the end of the record, noise-free.
    let area_only = IdentifyOptions {
        least_squares: false,
        ..IdentifyOptions::default()
    };
    for (name, exp) in cases() {
        let (t, u, y) = exp.record(0.0, 1);
        let id = identify(&t, &u, &y, &area_only).expect(name);
        let (k0, d0, a0, z0) = params(&exp.truth);
        for c in id
            .candidates
            .iter()
            .filter(|c| c.model.order() == exp.truth.order())
        {
            let (k, d, a, z) = params(&c.model);
            let ez = if z0.is_nan() { 0.0 } else { rel(z, z0) };
            eprintln!(
                "{name:<28} {:>12?} K {:>7.4} % delay {:>6.2} smp τ/ωn {:>7.3} % ζ {:>7.3} %",
                c.method,
                100.0 * rel(k, k0),
                (d - d0).abs() / exp.ts,
                100.0 * rel(a, a0),
                100.0 * ez
            );
        }
        let (k, d, a, z) = params(&id.model);
        assert!(rel(k, k0) < 0.005, "{name}: K {k}");
        assert!((d - d0).abs() <= 2.0 * exp.ts, "{name}: delay {d}");
        assert!(rel(a, a0) < 0.03, "{name}: {a}");
        assert!(z0.is_nan() || rel(z, z0) < 0.03, "{name}: ζ {z}");
    }
}

#[test]
fn non_uniform_sampling_and_inverse_response() {
    // Jittered sample times (±30 % of the period).
    let truth = StepModel::Fopdt {
        k: 1.3,
        tau: 2.0,
        delay: 0.7,
    };
    let mut rng = Rng::new(7);
    let mut t = vec![0.0];
    while *t.last().expect("non-empty") < 25.0 {
        let last = *t.last().expect("non-empty");
        t.push(last + 0.05 * (1.0 + 0.6 * (rng.normal() * 0.5).clamp(-1.0, 1.0)));
    }
    let u: Vec<f64> = t
        .iter()
        .map(|&v| if v >= 1.0 { 1.0 } else { 0.0 })
        .collect();
    let step = t.iter().position(|&v| v >= 1.0).expect("step");
    let y: Vec<f64> = t.iter().map(|&v| truth.response(v - t[step])).collect();
    let id = identify(&t, &u, &y, &IdentifyOptions::default()).expect("non-uniform");
    let (k, d, a, _) = params(&id.model);
    assert!(
        rel(k, 1.3) < 1e-4 && rel(a, 2.0) < 1e-3 && (d - 0.7).abs() < 1e-3,
        "{:?}",
        id.model
    );

    // Inverse response: (1 - 2s)/((2s+1)(s+1)) has a wrong-way dip.
    let inv = |s: f64| {
        if s <= 0.0 {
            0.0
        } else {
            // Residues of (1-2s)/(s(2s+1)(s+1)) at 0, -1/2, -1.
            1.0 - 4.0 * (-s / 2.0).exp() + 3.0 * (-s).exp()
        }
    };
    let t: Vec<f64> = (0..1500).map(|i| f64::from(i) * 0.02).collect();
    let u = vec![1.0; t.len()];
    let y: Vec<f64> = t.iter().map(|&v| inv(v)).collect();
    let id = identify(&t, &u, &y, &IdentifyOptions::default()).expect("inverse response");
    assert!(id.quality.inverse_response);
    assert!(rel(id.model.gain(), 1.0) < 0.005);
    assert!(
        id.model.delay() > 0.5,
        "the dip is folded into the dead time: {:?}",
        id.model
    );
    assert!(id.r2 > 0.95, "{}", id.r2);
}

/// Issue #13: 2 % noise on plants of other time scales, with and without
/// pre-step samples. Targets: K within 2 %, τ / ωn within 10 %, the order
/// right, no spurious inverse-response flag, and the automatic dead-time
/// bound never below the true dead time.
#[test]
fn noise_neither_fakes_an_inverse_response_nor_shifts_the_baseline() {
    let third = 1.0 / 3f64.sqrt();
    let plants = [
        (
            "fopdt K1 τ3 θ2, 0.1 s",
            StepModel::Fopdt {
                k: 1.0,
                tau: 3.0,
                delay: 2.0,
            },
            0.1,
            40.0,
        ),
        (
            "fopdt K1 τ1 θ2, 50 ms",
            StepModel::Fopdt {
                k: 1.0,
                tau: 1.0,
                delay: 2.0,
            },
            0.05,
            20.0,
        ),
        (
            "sopdt (3s+1)(s+1) θ1, 20 ms",
            StepModel::Sopdt {
                k: 1.0,
                wn: third,
                zeta: 2.0 * third,
                delay: 1.0,
            },
            0.02,
            50.0,
        ),
        (
            "sopdt ωn .577 ζ .5 θ2, 0.1 s",
            StepModel::Sopdt {
                k: 1.0,
                wn: third,
                zeta: 0.5,
                delay: 2.0,
            },
            0.1,
            60.0,
        ),
        (
            "fast fopdt τ .2 θ .05, 5 ms",
            StepModel::Fopdt {
                k: 1.0,
                tau: 0.2,
                delay: 0.05,
            },
            0.005,
            2.0,
        ),
        (
            "fast sopdt ωn 20 θ .02, 2 ms",
            StepModel::Sopdt {
                k: 2.0,
                wn: 20.0,
                zeta: 0.7,
                delay: 0.02,
            },
            0.002,
            1.0,
        ),
    ];
    let mut failures = Vec::new();
    eprintln!(
        "{:<30} {:>9} {:>8} {:>8} {:>7} {:>5} {:>6}",
        "case (2 % noise, 25 seeds)", "pre-step", "K err %", "τ/ωn %", "order", "inv", "bound"
    );
    for (name, truth, ts, duration) in plants {
        for t_step in [0.0, 0.1 * duration] {
            let exp = Experiment {
                truth,
                ts,
                duration: duration + t_step,
                t_step,
                u0: if t_step > 0.0 { 0.5 } else { 0.0 },
                du: 1.0,
                y0: 1.0,
            };
            let (k0, d0, a0, _) = params(&truth);
            let (mut ek, mut ea, mut wrong_order, mut inverse, mut below) = (0f64, 0f64, 0, 0, 0);
            for seed in 1..=25u64 {
                let (t, u, y) = exp.record(0.02, seed);
                let id = identify(&t, &u, &y, &IdentifyOptions::default()).expect(name);
                let (k, _, a, _) = params(&id.model);
                ek = ek.max(rel(k, k0));
                if id.quality.order == truth.order() {
                    ea = ea.max(rel(a, a0));
                } else {
                    wrong_order += 1;
                }
                inverse += usize::from(id.quality.inverse_response);
                below += usize::from(id.features.dead_time_max < d0);
                // The fitted operating point of a record without pre-step
                // samples, within one noise σ (2 % of the output step).
                if t_step == 0.0 && (id.step.y0 - 1.0).abs() > 0.02 * (k0 * exp.du).abs() {
                    failures.push(format!("{name} seed {seed}: y0 {}", id.step.y0));
                }
            }
            eprintln!(
                "{name:<30} {:>9} {:>8.2} {:>8.2} {:>7} {:>5} {:>6}",
                if t_step > 0.0 { "yes" } else { "no" },
                100.0 * ek,
                100.0 * ea,
                format!("{}/25", 25 - wrong_order),
                inverse,
                below
            );
            if ek > 0.02 || ea > 0.10 || wrong_order > 0 || inverse > 0 || below > 0 {
                failures.push(format!(
                    "{name} (step at {t_step}): K {ek:.4}, τ/ωn {ea:.4}, wrong order {wrong_order}, inverse {inverse}, bound below θ {below}"
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
