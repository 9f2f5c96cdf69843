//! The design core's edges (#25): numbers at the edge of their meaningful
//! range are refused by name (never a panic, never a "perfect" answer), a
//! diverging loop is called so, relaxations are named, and the relay
//! paper's PI^λD^μ runs offline.

use super::*;

/// Every flag value outside its meaningful range is one line naming the
/// flag, exit 1 or 2, no panic, within seconds.
#[test]
fn numbers_outside_their_range_are_refused_by_name() {
    let dir = tempdir();
    let c = dir.join("v.toml");
    std::fs::write(
        &c,
        "kind = \"fo-pi\"\nkp = 0.0025225\nki = 38.3949\nlambda = 0.932\n",
    )
    .expect("write");
    let cs = c.to_str().expect("utf8");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "autotune", "--plant", "servo", "--method", "relay", "--wc", "2.3", "--pm", "72",
                "--ts", "1e-308",
            ],
            "--ts",
        ),
        (
            vec![
                "autotune", "--plant", "servo", "--method", "relay", "--wc", "2.3", "--pm", "72",
                "--ts", "1e308",
            ],
            "--ts",
        ),
        (
            vec![
                "autotune",
                "--plant",
                "ur10-joint",
                "--method",
                "sine",
                "--wc",
                "15.7",
                "--pm",
                "60",
                "--sine-periods",
                "1000000000000",
            ],
            "--sine-periods",
        ),
        (
            vec![
                "sim-drive",
                "--plant",
                "servo",
                "--modbus-tcp",
                "127.0.0.1:0",
                "--duration=-1",
            ],
            "--duration",
        ),
        (
            vec![
                "sim-drive",
                "--plant",
                "servo",
                "--modbus-tcp",
                "127.0.0.1:0",
                "--delay-ms",
                "1e308",
            ],
            "--delay-ms",
        ),
        (
            vec![
                "discretize",
                "--controller",
                cs,
                "--ts",
                "1e-308",
                "--wc",
                "0.4",
            ],
            "--ts",
        ),
        (
            vec![
                "discretize",
                "--controller",
                cs,
                "--ts",
                "0.0065",
                "--wc",
                "1e-308",
            ],
            "--wc",
        ),
        (
            vec![
                "simulate",
                "--plant",
                "vtol",
                "--controller",
                cs,
                "--ts",
                "1e-308",
            ],
            "--ts",
        ),
        (
            vec![
                "design",
                "afopi",
                "--plant",
                "vtol",
                "--wc",
                "0.4",
                "--pm",
                "75",
                "--band-decades",
                "1e-308",
            ],
            "band_decades",
        ),
    ];
    let more: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "design",
                "fo-kc",
                "--wc",
                "15.7",
                "--pm",
                "60",
                "--plant-response=-0.001143,-0.02714",
                "--plant-slope=-0.0006172,-0.001826",
                "--lambda-step",
                "1e-300",
            ],
            "lambda_step",
        ),
        (
            vec![
                "design",
                "relay-fopid",
                "--plant",
                "servo",
                "--wc",
                "2.3",
                "--pm",
                "72",
                "--mu-step",
                "1e-300",
            ],
            "mu_step",
        ),
        (
            vec![
                "autotune",
                "--plant",
                "servo",
                "--method",
                "relay",
                "--wc",
                "2.3",
                "--pm",
                "72",
                "--amplitude",
                "1e300",
            ],
            "--amplitude",
        ),
        (
            vec![
                "simulate",
                "--plant",
                "vtol",
                "--controller",
                cs,
                "--ts",
                "0.0065",
                "--step",
                "1e300",
            ],
            "--step",
        ),
    ];
    for (args, flag) in cases.into_iter().chain(more) {
        let started = std::time::Instant::now();
        let (rc, err) = run_err(&args);
        assert!(
            started.elapsed() < std::time::Duration::from_secs(20),
            "{args:?}"
        );
        assert!(rc == 1 || rc == 2, "{args:?}: rc {rc}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(err.contains(flag), "{args:?} must name {flag}: {err}");
        assert_eq!(
            err.trim_end().lines().count(),
            1,
            "{args:?}: one line: {err}"
        );
    }
}

/// An unstable loop (the VTOL with a negated FO-PI) is called diverged, with
/// the time and the peak, in text and JSON; a stable one is not.
#[test]
fn simulate_says_diverged_for_an_unstable_loop() {
    let dir = tempdir();
    let neg = dir.join("neg.toml");
    std::fs::write(
        &neg,
        "kind = \"fo-pi\"\nkp = -0.0025225\nki = 38.3949\nlambda = 0.932\n",
    )
    .expect("write");
    let v = run_json(&[
        "simulate",
        "--plant",
        "vtol",
        "--controller",
        neg.to_str().expect("utf8"),
        "--ts",
        "0.0065",
        "--duration",
        "40",
        "--json",
    ]);
    let d = &v["diverged"];
    assert!(f(d, "at_s") > 0.0 && f(d, "at_s") < 40.0, "{v}");
    assert!(f(d, "peak") > 100.0, "{v}");
    let out = run(&[
        "simulate",
        "--plant",
        "vtol",
        "--controller",
        neg.to_str().expect("utf8"),
        "--ts",
        "0.0065",
        "--duration",
        "40",
    ]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("DIVERGED"));
    let good = dir.join("good.toml");
    std::fs::write(
        &good,
        "kind = \"fo-pi\"\nkp = 0.0025225\nki = 38.3949\nlambda = 0.932\n",
    )
    .expect("write");
    let v = run_json(&[
        "simulate",
        "--plant",
        "vtol",
        "--controller",
        good.to_str().expect("utf8"),
        "--ts",
        "0.0065",
        "--duration",
        "40",
        "--json",
    ]);
    assert!(v["diverged"].is_null(), "{v}");
}

/// Case 4: the relay paper's PI^λD^μ, as `design relay-fopid --save` writes
/// it, is simulated and discretised offline (auto, nrtf; the methods on powers of s say which apply), and its
/// discrete loop tracks the continuous one.
#[test]
fn the_relay_pi_lambda_d_mu_runs_offline() {
    let dir = tempdir();
    let r = dir.join("r.toml");
    let rs = r.to_str().expect("utf8");
    let out = run(&[
        "design",
        "relay-fopid",
        "--plant",
        "servo",
        "--wc",
        "2.3",
        "--pm",
        "72",
        "--save",
        rs,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = run_json(&[
        "simulate",
        "--plant",
        "servo",
        "--controller",
        rs,
        "--ts",
        "0.001",
        "--duration",
        "20",
        "--json",
    ]);
    assert!(v["diverged"].is_null(), "{v}");
    assert!(f(&v, "closed_loop_mse") < 1e-3, "{v}");
    let overshoot = f(&v["metrics"], "overshoot_pct");
    assert!((0.0..40.0).contains(&overshoot), "{v}");
    // Both keep the integral action (NRTF fits C·w and divides by w); NRTF
    // of order 6 fits this PI^λD^μ within 3.5 % (order 5: 14 %).
    for args in [
        &["--method", "auto"][..],
        &["--method", "nrtf", "--order", "6"],
    ] {
        let mut all = vec![
            "discretize",
            "--controller",
            rs,
            "--ts",
            "0.001",
            "--wc",
            "2.3",
            "--plant",
            "servo",
            "--json",
        ];
        all.extend_from_slice(args);
        let d = run_json(&all);
        assert!(f(&d["band_error"], "max_rel_mag") < 0.1, "{args:?}: {d}");
        let sections = d["sos"].as_array().expect("sos");
        let integrates = sections.iter().any(|s| {
            let a = |i: usize| s[i].as_f64().expect("coefficient");
            (1.0 + a(3) + a(4)).abs() < 1e-9
        });
        assert!(integrates, "{args:?}: a pole at z = 1: {d}");
    }
    for method in ["oustaloup", "cfe"] {
        let (rc, err) = run_err(&[
            "discretize",
            "--controller",
            rs,
            "--ts",
            "0.001",
            "--wc",
            "2.3",
            "--method",
            method,
        ]);
        assert_eq!(rc, 1);
        assert!(
            err.contains("use --method nrtf (a fit of its exact response) or auto"),
            "{err}"
        );
    }
}

/// Case 5: what relay-fopid relaxes is named in text and JSON; a rising
/// phase (λ < 0 needed) is refused with the figure.
#[test]
fn relay_fopid_names_its_relaxations_and_refuses_a_rising_phase() {
    let dir = tempdir();
    let lag = dir.join("lag3.toml");
    std::fs::write(
        &lag,
        "kind = \"tf\"\nnum = [1.0]\nden = [1.0, 3.0, 3.0, 1.0]\n",
    )
    .expect("write");
    let ls = lag.to_str().expect("utf8");
    let v = run_json(&[
        "design",
        "relay-fopid",
        "--plant",
        ls,
        "--wc",
        "0.8",
        "--pm",
        "60",
        "--json",
    ]);
    let relaxed = v["relaxed"].as_array().expect("relaxed");
    assert!(relaxed.iter().any(|r| r["what"] == "phase_slope"), "{v}");
    assert!((f(&v["controller"], "lambda") - 1.95).abs() < 1e-9, "{v}");
    let out = run(&[
        "design",
        "relay-fopid",
        "--plant",
        ls,
        "--wc",
        "0.8",
        "--pm",
        "60",
    ]);
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("relaxed phase_slope: phase slope cancelled")
    );
    let (rc, err) = run_err(&[
        "design",
        "relay-fopid",
        "--wc",
        "1",
        "--pm",
        "60",
        "--plant-response=-0.2,-0.3",
        "--phase-slope",
        "0.5",
    ]);
    assert_eq!(rc, 1);
    assert!(
        err.contains("the plant phase rises") && err.contains("+0.5000"),
        "{err}"
    );
    // The paper's example relaxes nothing.
    let v = run_json(&[
        "design",
        "relay-fopid",
        "--plant",
        "servo",
        "--wc",
        "2.3",
        "--pm",
        "72",
        "--json",
    ]);
    assert_eq!(v["relaxed"], serde_json::json!([]), "{v}");
}

/// AFOPI's sweep on the VTOL at 1/100 of its gain and negated: the paper's
/// λ* and GM with kp × 100 and −kp (the loop is the same loop).
#[test]
fn afopi_on_the_scaled_and_negated_vtol_gives_the_papers_design() {
    let dir = tempdir();
    for (num, kp) in [("0.0427", 0.252_25), ("-4.27", -0.002_522_5)] {
        let p = dir.join(format!("v{num}.toml"));
        std::fs::write(
            &p,
            format!("kind = \"tf\"\nnum = [{num}]\nden = [0.1817, 0.1449, 1.0]\ndelay = 0.8\n"),
        )
        .expect("write");
        let v = run_json(&[
            "design",
            "afopi",
            "--plant",
            p.to_str().expect("utf8"),
            "--wc",
            "0.4",
            "--pm",
            "75",
            "--json",
        ]);
        assert!((f(&v["controller"], "lambda") - 0.932).abs() < 1e-9, "{v}");
        assert!((f(&v, "gain_margin_db") - 6.70).abs() < 0.005, "{v}");
        assert!((f(&v["controller"], "kp") / kp - 1.0).abs() < 1e-3, "{v}");
    }
}

/// Case 6: an ideal PID (tf = 0) on a FOPDT is a neutral loop: decided when
/// |L(j∞)| = kd·K/τ < 1, refused with that figure otherwise.
#[test]
fn analyze_decides_a_neutral_loop_and_refuses_one_with_a_high_frequency_gain_of_one() {
    let dir = tempdir();
    let p = dir.join("p.toml");
    std::fs::write(&p, "kind = \"fopdt\"\nk = 1.0\ntau = 1.0\ndelay = 0.1\n").expect("write");
    let ps = p.to_str().expect("utf8");
    for (kp, kd, stable) in [(2.0, 0.5, true), (-2.0, 0.5, false)] {
        let c = dir.join("c.toml");
        std::fs::write(
            &c,
            format!("kind = \"pid\"\nkp = {kp}\nki = 1.0\nkd = {kd}\ntf = 0.0\n"),
        )
        .expect("write");
        let v = run_json(&[
            "analyze",
            "--plant",
            ps,
            "--controller",
            c.to_str().expect("utf8"),
            "--json",
        ]);
        assert_eq!(v["stable"], stable, "{v}");
    }
    let c = dir.join("c.toml");
    std::fs::write(
        &c,
        "kind = \"pid\"\nkp = 2.0\nki = 1.0\nkd = 1.5\ntf = 0.0\n",
    )
    .expect("write");
    let (rc, err) = run_err(&[
        "analyze",
        "--plant",
        ps,
        "--controller",
        c.to_str().expect("utf8"),
    ]);
    assert_eq!(rc, 1);
    assert!(err.contains("|L(j∞)| = 1.5000 ≥ 1"), "{err}");
}

/// Case 3: a phase crossover above ωc·10^band is a finite gain margin (117 dB
/// here), not "infinite"; the in-band figure the sweep maximised is kept
/// beside it.
#[test]
fn afopi_reports_a_phase_crossover_above_its_band() {
    let dir = tempdir();
    let p = dir.join("p.toml");
    std::fs::write(&p, "kind = \"fopdt\"\nk = 1.0\ntau = 1.0\ndelay = 0.001\n").expect("write");
    let v = run_json(&[
        "design",
        "afopi",
        "--plant",
        p.to_str().expect("utf8"),
        "--wc",
        "0.5",
        "--pm",
        "60",
        "--json",
    ]);
    assert_eq!(v["gain_margin_in_band_db"], "infinite", "{v}");
    let gm = f(&v, "gain_margin_db");
    assert!((gm - 117.0).abs() < 1.0, "{v}");
    assert!(f(&v, "phase_crossover") > 0.5 * 100.0, "{v}");
}
