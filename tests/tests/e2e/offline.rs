//! The offline tools: design, analyze, identify, discretize, simulate,
//! autotune, optimize, and what bad input gets.

use super::*;

#[test]
fn design_fo_kc_ur10_numeric_reproduces_paper() {
    let v = run_json(&[
        "design",
        "fo-kc",
        "--wc",
        "15.7",
        "--pm",
        "60",
        "--plant-response=-0.001143,-0.02714",
        "--plant-slope=-0.0006172,-0.001826",
        "--numeric-derivative",
        "--json",
    ]);
    let c = &v["controller"];
    assert_eq!(c["kind"], "fo-pi");
    assert!(rel(f(c, "kp"), 28.71) < 1e-3);
    assert!(rel(f(c, "ki"), 6.44) < 1e-3);
    assert!((f(c, "lambda") - 0.856).abs() < 1e-3);
    assert!((f(&v, "phase_margin_deg") - 60.0).abs() < 1e-9);
    assert!((f(&v, "gain_crossover") - 15.7).abs() < 1e-12);
}

#[test]
fn design_afopi_vtol_file() {
    let v = run_json(&[
        "design",
        "afopi",
        "--plant",
        "configs/plants/vtol.toml",
        "--wc",
        "0.4",
        "--pm",
        "75",
        "--json",
    ]);
    let c = &v["controller"];
    assert!((f(c, "lambda") - 0.932).abs() < 1e-9);
    assert!(rel(f(c, "kp"), 0.0025225) < 1e-3);
    assert!(rel(f(c, "ki"), 38.3771) < 1e-3);
    assert!((f(&v, "gain_margin_db") - 6.70).abs() < 0.01);
    assert!((f(&v, "phase_margin_deg") - 75.0).abs() < 1e-6);
    assert_eq!(v["stable"], true);
}

#[test]
fn design_relay_fopid_from_relay_data_and_from_model() {
    let v = run_json(&[
        "design",
        "relay-fopid",
        "--wc",
        "2.3",
        "--pm",
        "72",
        "--plant-response=-0.122264,-0.068832",
        "--phase-slope",
        "-0.2566",
        "--json",
    ]);
    let c = &v["controller"];
    assert_eq!(c["kind"], "pi-lambda-d-mu");
    assert!((f(c, "lambda1") - 0.4348).abs() < 1e-3);
    assert!((f(c, "lambda") - 1.1803).abs() < 1e-3);
    for k in ["kp", "ti", "td", "n"] {
        assert!(c["standard"][k].is_number(), "standard.{k}");
    }
    let v = run_json(&[
        "design",
        "relay-fopid",
        "--wc",
        "2.3",
        "--pm",
        "72",
        "--plant",
        "servo",
        "--json",
    ]);
    assert!((f(&v, "phase_margin_deg") - 72.0).abs() < 0.2);
    assert!(rel(f(&v, "gain_crossover"), 2.3) < 5e-3);
    assert_eq!(v["stable"], true);
    // Issue #13, one gain-margin convention: this loop is conditionally
    // stable (the PI^1.18 turns the phase below −180° at low frequency), so
    // it has two margins; `gain_margin_db` is how far the gain may rise
    // (it printed −46.5 dB, the min of −20 log|L|, before).
    let up = f(&v, "gain_margin_db");
    let down = f(&v, "gain_decrease_margin_db");
    assert!(up > 15.0 && up < 30.0, "gain margin {up}");
    assert!(down > 40.0 && down < 55.0, "decrease margin {down}");
    // The same names and the same numbers from `analyze` on the same loop.
    let dir = tempdir();
    let ctrl = dir.join("c.toml");
    let c = &v["controller"];
    let toml: String = ["k_prime", "x", "lambda1", "lambda", "lambda2", "mu"]
        .iter()
        .map(|k| format!("{k} = {}\n", c[*k]))
        .collect();
    std::fs::write(&ctrl, format!("kind = \"pi-lambda-d-mu\"\n{toml}")).expect("controller");
    let a = run_json(&[
        "analyze",
        "--plant",
        "servo",
        "--controller",
        ctrl.to_str().expect("utf-8"),
        "--w-min",
        "0.0023",
        "--w-max",
        "2300",
        "--json",
    ]);
    assert!((f(&a, "gain_margin_db") - up).abs() < 1e-6, "{a}");
    assert!(
        (f(&a, "gain_decrease_margin_db") - down).abs() < 1e-6,
        "{a}"
    );
    // A loop without a phase crossover: the margin is infinite, not null.
    std::fs::write(
        dir.join("p.toml"),
        "kind = \"fopdt\"\nk = 1.0\ntau = 1.0\ndelay = 0.0\n",
    )
    .expect("plant");
    std::fs::write(
        dir.join("pi.toml"),
        "kind = \"fo-pi\"\nkp = 1.0\nki = 1.0\nlambda = 0.5\n",
    )
    .expect("controller");
    let a = run_json(&[
        "analyze",
        "--plant",
        dir.join("p.toml").to_str().expect("utf-8"),
        "--controller",
        dir.join("pi.toml").to_str().expect("utf-8"),
        "--json",
    ]);
    assert_eq!(a["gain_margin_db"], "infinite", "{a}");
    assert_eq!(a["gain_decrease_margin_db"], "infinite", "{a}");
}

#[test]
fn design_ziegler_nichols_prints_its_keys() {
    let v = run_json(&[
        "design",
        "zn",
        "--ku",
        "36.835",
        "--tu",
        "1.1",
        "--filter-n",
        "0",
        "--json",
    ]);
    let c = &v["controller"];
    assert_eq!(c["kind"], "pid");
    assert!(rel(f(c, "kp"), 22.101) < 1e-4);
    assert!(rel(f(c, "kp") / f(c, "ki"), 0.55) < 1e-9);
    assert!(rel(f(c, "kd") / f(c, "kp"), 0.1375) < 1e-9);
    assert_eq!(f(c, "tf"), 0.0);
}

#[test]
fn analyze_round_trips_a_designed_controller() {
    let v = run_json(&[
        "design", "afopi", "--plant", "vtol", "--wc", "0.4", "--pm", "75", "--json",
    ]);
    let dir = tempdir();
    let ctrl = dir.join("c.toml");
    let c = &v["controller"];
    std::fs::write(
        &ctrl,
        format!(
            "kind = \"fo-pi\"\nkp = {}\nki = {}\nlambda = {}\n",
            c["kp"], c["ki"], c["lambda"]
        ),
    )
    .expect("write");
    let a = run_json(&[
        "analyze",
        "--plant",
        "vtol",
        "--controller",
        ctrl.to_str().expect("utf8"),
        "--w-min",
        "0.004",
        "--w-max",
        "40",
        "--json",
    ]);
    assert!((f(&a, "gain_margin_db") - f(&v, "gain_margin_db")).abs() < 1e-9);
    assert!((f(&a, "phase_margin_deg") - 75.0).abs() < 1e-6);
    assert_eq!(a["stable"], true);
    assert_eq!(a["argument_principle"]["stable"], true);
    assert_eq!(a["matignon"]["applicable"], false);
    assert!(a["phase_crossovers"].as_array().expect("array").len() >= 5);
}

#[test]
fn discretize_json_keys_and_accuracy() {
    let dir = tempdir();
    let c = dir.join("afopi.toml");
    std::fs::write(
        &c,
        "kind = \"fo-pi\"\nkp = 0.0025\nki = 38.3771\nlambda = 0.932\n",
    )
    .expect("write");
    let v = run_json(&[
        "discretize",
        "--controller",
        c.to_str().expect("utf8"),
        "--ts",
        "0.0065",
        "--wc",
        "0.4",
        "--order",
        "5",
        "--method",
        "oustaloup",
        "--json",
    ]);
    assert_eq!(v["method"], "oustaloup");
    assert_eq!(v["order"], 5);
    assert!((f(&v, "ts") - 0.0065).abs() < 1e-15);
    let sos = v["sos"].as_array().expect("sos");
    assert!(
        !sos.is_empty()
            && sos
                .iter()
                .all(|r| r.as_array().is_some_and(|r| r.len() == 5))
    );
    // Issue #14: expanded into one polynomial this cascade's recurrence is
    // unstable in f64 (it grew to 3e3 within 357 samples): withheld, with why.
    assert!(v["recurrence"].is_null(), "{v}");
    assert!(
        v["recurrence_withheld"]
            .as_str()
            .is_some_and(|w| w.contains("unstable in f64") && w.contains("run the sections")),
        "{v}"
    );
    // A CFE of the same controller keeps its recurrence (it runs as the sections do).
    let cfe = run_json(&[
        "discretize",
        "--controller",
        c.to_str().expect("utf8"),
        "--ts",
        "0.0065",
        "--wc",
        "0.4",
        "--order",
        "5",
        "--method",
        "cfe",
        "--json",
    ]);
    // --order with the default auto: that order, the method still chosen
    // (it silently returned order 8).
    let auto = run_json(&[
        "discretize",
        "--controller",
        c.to_str().expect("utf8"),
        "--ts",
        "0.0065",
        "--wc",
        "0.4",
        "--order",
        "4",
        "--json",
    ]);
    assert_eq!(auto["order"], 4, "{auto}");
    let a = cfe["recurrence"]["a"].as_array().expect("a");
    let b = cfe["recurrence"]["b"].as_array().expect("b");
    assert_eq!(a.len(), b.len() + 1);
    assert!(cfe.get("recurrence_withheld").is_none(), "{cfe}");
    let be = &v["band_error"];
    // Measured: 0.59 % / 0.146° over [0.004, 40] rad/s.
    assert!(
        f(be, "max_rel_mag") < 0.0065 && f(be, "max_phase_deg") < 0.16,
        "{be}"
    );
    assert_eq!(be["band"][0].as_f64(), Some(0.004));
}

#[test]
fn discretize_auto_beats_oustaloup_and_checks_the_loop() {
    let dir = tempdir();
    let c = dir.join("afopi.toml");
    std::fs::write(
        &c,
        "kind = \"fo-pi\"\nkp = 0.0025\nki = 38.3771\nlambda = 0.932\n",
    )
    .expect("write");
    let bode = dir.join("bode.svg");
    let v = run_json(&[
        "discretize",
        "--controller",
        c.to_str().expect("utf8"),
        "--ts",
        "0.0065",
        "--wc",
        "0.4",
        "--plant",
        "vtol",
        "--plot",
        bode.to_str().expect("utf8"),
        "--json",
    ]);
    // Measured: NRTF order 8, fitted to C·w and divided by w exactly (0.33 % /
    // 0.100°, loop MSE 4.0e-8), wins the closed-loop check among the three
    // best band scores of those that keep the integral action; refined
    // Oustaloup (0.29 % / 0.133°, MSE 3.4e-8) does not keep it (its zero at
    // s = 0 cancels the integrator) and is ranked after them all.
    assert_eq!(v["method"], "nrtf");
    let be = &v["band_error"];
    assert!(
        f(be, "max_rel_mag") < 0.0035 && f(be, "max_phase_deg") < 0.17,
        "{be}"
    );
    assert!(f(&v, "closed_loop_mse") < 1e-6);
    let candidates = v["candidates"].as_array().expect("candidates");
    let losing = candidates
        .iter()
        .position(|c| c["loses_integral_action"] == true)
        .expect("some lose it");
    assert!(
        candidates[losing..]
            .iter()
            .all(|c| c["loses_integral_action"] == true),
        "ranked after every one that integrates"
    );
    assert!(
        candidates[losing..]
            .iter()
            .any(|c| c["method"] == "refined-oustaloup"),
        "{candidates:?}"
    );
    let nrtf = v["candidates"]
        .as_array()
        .and_then(|c| c.iter().find(|c| c["method"] == "nrtf" && c["order"] == 8))
        .expect("nrtf order 8 was tried");
    assert!((0.0..=1.0).contains(&f(nrtf, "alpha")));
    assert!(f(&nrtf["band_error"], "max_phase_deg") < 0.11, "{nrtf}");
    assert!(v["candidates"].as_array().is_some_and(|c| c.len() > 20));
    let svg = std::fs::read_to_string(&bode).expect("bode plot written");
    assert!(svg.contains("<svg") && svg.contains("exact C"));

    // FO-KC at Ts = 0.1 s, order 4 (the paper's setting): NRTF 3.3 % / 5.6°
    // with the integrator kept (a fit of C itself, with a finite DC gain, was
    // 2.6 % / 4.1°), Oustaloup+Tustin 22.6 % / 8.2° (ωc is half the Nyquist
    // frequency).
    let k = dir.join("fokc.toml");
    std::fs::write(
        &k,
        "kind = \"fo-pi\"\nkp = 28.71\nki = 6.44\nlambda = 0.85\n",
    )
    .expect("write");
    let band = |method: &str| {
        let v = run_json(&[
            "discretize",
            "--controller",
            k.to_str().expect("utf8"),
            "--ts",
            "0.1",
            "--wc",
            "15.7",
            "--order",
            "4",
            "--method",
            method,
            "--json",
        ]);
        (
            f(&v["band_error"], "max_rel_mag"),
            f(&v["band_error"], "max_phase_deg"),
        )
    };
    let (nm, np) = band("nrtf");
    let (om, op) = band("oustaloup");
    assert!(nm < 0.04 && np < 6.5, "nrtf {nm} {np}");
    assert!(om < 0.25 && op < 9.0, "oustaloup {om} {op}");
    let (gm, _) = band("gl");
    assert!(
        gm > nm,
        "GL with a finite memory is the least accurate here"
    );
}

#[test]
fn simulate_reports_metrics_against_the_continuous_loop() {
    let dir = tempdir();
    let c = dir.join("afopi.toml");
    std::fs::write(
        &c,
        "kind = \"fo-pi\"\nkp = 0.0025\nki = 38.3771\nlambda = 0.932\n",
    )
    .expect("write");
    let plot = dir.join("step.svg");
    let csv = dir.join("step.csv");
    let v = run_json(&[
        "simulate",
        "--plant",
        "vtol",
        "--controller",
        c.to_str().expect("utf8"),
        "--ts",
        "0.0065",
        "--duration",
        "40",
        "--plot",
        plot.to_str().expect("utf8"),
        "--csv",
        csv.to_str().expect("utf8"),
        "--json",
    ]);
    let m = &v["metrics"];
    let cm = &v["continuous"];
    // Measured: no overshoot, 2 % settling 15.26 s in both loops.
    assert!(f(m, "overshoot_pct") < 0.5);
    assert!((f(m, "settling_time") - f(cm, "settling_time")).abs() < 0.1);
    assert!((f(m, "settling_time") - 15.26).abs() < 0.3, "{m}");
    assert!((f(m, "final_output") - 1.0).abs() < 0.01);
    assert!(f(&v, "closed_loop_mse") < 1e-6);
    for key in [
        "iae",
        "ise",
        "itae",
        "control_tv",
        "peak_control",
        "rise_time",
    ] {
        assert!(m[key].is_number(), "{key} missing in {m}");
    }
    assert_eq!(v["samples"].as_u64(), Some(6155));
    let text = std::fs::read_to_string(&csv).expect("csv");
    assert!(text.starts_with("t,r,y,u,y_continuous\n"));
    assert_eq!(text.lines().count(), 6156);
    assert!(
        std::fs::read_to_string(&plot)
            .expect("plot")
            .contains("<svg")
    );
    // Issue #14: every row has its continuous sample, at durations between
    // grid points too (the last was NaN in 3 of 6 runs).
    for duration in ["40", "40.003", "39.9971", "12.34567"] {
        let csv2 = dir.join(format!("step-{duration}.csv"));
        run_json(&[
            "simulate",
            "--plant",
            "vtol",
            "--controller",
            c.to_str().expect("utf8"),
            "--ts",
            "0.0065",
            "--duration",
            duration,
            "--csv",
            csv2.to_str().expect("utf8"),
            "--json",
        ]);
        let text = std::fs::read_to_string(&csv2).expect("csv");
        assert!(!text.contains("NaN"), "duration {duration}: a NaN row");
    }
    // A PID (with or without its derivative filter) simulates too (it was
    // "not a sum of powers of s").
    for tf in ["0.05", "0.0"] {
        let pid = dir.join(format!("pid-{tf}.toml"));
        std::fs::write(
            &pid,
            format!("kind = \"pid\"\nkp = 2.0\nki = 0.2\nkd = 0.5\ntf = {tf}\n"),
        )
        .expect("pid");
        let v = run_json(&[
            "simulate",
            "--plant",
            "servo",
            "--controller",
            pid.to_str().expect("utf8"),
            "--ts",
            "0.005",
            "--json",
        ]);
        assert!(
            (f(&v["continuous"], "final_output") - 1.0).abs() < 0.02,
            "{v}"
        );
        assert!(f(&v, "closed_loop_mse") < 1e-6, "{v}");
        assert!(
            (f(&v["metrics"], "overshoot_pct") - f(&v["continuous"], "overshoot_pct")).abs() < 1.0,
            "{v}"
        );
    }
}

#[test]
fn an_identified_model_feeds_design() {
    let dir = tempdir();
    let csv = dir.join("vtol.csv");
    std::fs::write(&csv, vtol_record()).expect("write");
    let model = dir.join("model.toml");
    let fit = dir.join("fit.svg");
    let v = run_json(&[
        "identify",
        csv.to_str().expect("utf8"),
        "--ts",
        "0.005",
        "--save",
        model.to_str().expect("utf8"),
        "--plot",
        fit.to_str().expect("utf8"),
        "--json",
    ]);
    let p = &v["plant"];
    assert_eq!(p["kind"], "sopdt");
    assert!(rel(f(p, "k"), 4.27) < 0.02, "{p}");
    assert!(rel(f(p, "wn"), 2.346) < 0.03, "{p}");
    assert!(rel(f(p, "zeta"), 0.17) < 0.05, "{p}");
    assert!((f(p, "delay") - 0.8).abs() < 0.02, "{p}");
    assert_eq!(v["quality"]["order"], "sopdt");
    assert_eq!(v["quality"]["settled"], true);
    assert!(rel(f(&v["quality"], "noise_relative"), 0.02) < 0.2);
    assert!((f(&v["step"], "amplitude") - 6.3).abs() < 1e-9);
    assert!(f(&v, "r2") > 0.98);
    assert!(
        ["paper", "areas-to-end", "least-squares"].contains(&v["method"].as_str().unwrap_or(""))
    );
    assert!(
        std::fs::read_to_string(&fit)
            .expect("plot")
            .contains("<svg")
    );
    // The saved model is a plant file `design` accepts.
    let d = run_json(&[
        "design",
        "afopi",
        "--plant",
        model.to_str().expect("utf8"),
        "--wc",
        "0.4",
        "--pm",
        "75",
        "--json",
    ]);
    assert!((f(&d["controller"], "lambda") - 0.932).abs() < 0.02, "{d}");
    assert_eq!(d["stable"], true);
}

#[test]
fn identify_errors_name_file_line_and_column() {
    let dir = tempdir();
    let csv = dir.join("bad.csv");
    std::fs::write(&csv, "t,u,y\n0,0,0\n0.1,1,oops\n").expect("write");
    let (code, err) = run_err(&["identify", csv.to_str().expect("utf8")]);
    assert_eq!(code, 1);
    assert!(err.contains("bad.csv:3:7:") && err.contains("`y`"), "{err}");
    assert_eq!(err.trim().lines().count(), 1);
    // Non-increasing time is reported at its line.
    let mut text = String::from("t,u,y\n");
    for i in 0..40 {
        let t = if i == 25 {
            24.0 * 0.1
        } else {
            f64::from(i) * 0.1
        };
        text.push_str(&format!("{t},1,{}\n", f64::from(i)));
    }
    std::fs::write(&csv, text).expect("write");
    let (_, err) = run_err(&["identify", csv.to_str().expect("utf8")]);
    assert!(
        err.contains("bad.csv:27:") && err.contains("increase"),
        "{err}"
    );
    // A record without a step.
    std::fs::write(
        &csv,
        "t,u,y\n".to_string() + &(0..40).map(|i| format!("{i},0,1\n")).collect::<String>(),
    )
    .expect("write");
    let (_, err) = run_err(&["identify", csv.to_str().expect("utf8")]);
    assert!(err.contains("no step"), "{err}");
    // Issue #14: a spreadsheet's byte-order mark is not part of the header,
    // and --ts may confirm a `t` column (and is refused only when it disagrees).
    let record: String = "t,u,y\n".to_string()
        + &(0..400)
            .map(|i| {
                let t = f64::from(i) * 0.05;
                let y = if t >= 1.0 {
                    1.0 - (-(t - 1.0) / 2.0).exp()
                } else {
                    0.0
                };
                format!("{t},{},{y}\n", if t >= 1.0 { 1 } else { 0 })
            })
            .collect::<String>();
    std::fs::write(&csv, format!("\u{feff}{record}")).expect("write");
    let v = run_json(&["identify", csv.to_str().expect("utf8"), "--json"]);
    assert!((f(&v["model"], "k") - 1.0).abs() < 1e-3, "{v}");
    let v = run_json(&[
        "identify",
        csv.to_str().expect("utf8"),
        "--ts",
        "0.05",
        "--json",
    ]);
    assert!((f(&v["model"], "k") - 1.0).abs() < 1e-3, "{v}");
    let (_, err) = run_err(&["identify", csv.to_str().expect("utf8"), "--ts", "0.01"]);
    assert!(
        err.contains("--ts 0.01 disagrees with the `t` column"),
        "{err}"
    );
}

#[test]
fn bad_input_is_one_line_naming_the_culprit() {
    let (code, err) = run_err(&["design", "zn", "--ku", "3"]);
    assert_eq!(code, 2);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("--tu"), "{err}");

    let (code, err) = run_err(&[
        "design", "afopi", "--plant", "servo", "--wc", "NaN", "--pm", "60",
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("--wc"), "{err}");

    let dir = tempdir();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "kind = \"fopdt\"\nk = 1.0\ntau = 2.0\ndelya = 0.3\n").expect("write");
    let (code, err) = run_err(&[
        "design",
        "afopi",
        "--plant",
        bad.to_str().expect("utf8"),
        "--wc",
        "0.4",
        "--pm",
        "60",
    ]);
    assert_eq!(code, 1);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("bad.toml:4:1") && err.contains("delya"),
        "{err}"
    );

    std::fs::write(&bad, "kind = \"fo-pi\"\nkp = 1.0\nki = 1.0\nlambda = 3\n").expect("write");
    let (_, err) = run_err(&[
        "analyze",
        "--plant",
        "servo",
        "--controller",
        bad.to_str().expect("utf8"),
    ]);
    assert!(err.contains("bad.toml:") && err.contains("lambda"), "{err}");

    let (_, err) = run_err(&[
        "analyze",
        "--plant",
        "servo",
        "--controller",
        "/nonexistent/c.toml",
    ]);
    assert!(err.contains("/nonexistent/c.toml"), "{err}");

    // Infeasible: the lead this point needs is beyond an FO-PI: typed, no NaN.
    let out = run(&[
        "design",
        "fo-kc",
        "--wc",
        "1",
        "--pm",
        "60",
        "--plant-response=-0.5,-0.05",
        "--plant-slope=0,-0.1",
        "--json",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("infeasible"), "{err}");
    assert!(out.stdout.is_empty());
}

#[test]
fn every_shipped_plant_file_loads() {
    let dir = workspace_root().join("configs/plants");
    let mut n = 0;
    for e in std::fs::read_dir(dir).expect("configs/plants") {
        let p = e.expect("entry").path();
        if p.extension().is_some_and(|x| x == "toml") {
            let v = run_json(&[
                "design",
                "zn",
                "--ku",
                "2",
                "--tu",
                "3",
                "--plant",
                p.to_str().expect("utf8"),
                "--json",
            ]);
            assert!(v["stable"].is_boolean(), "{}", p.display());
            n += 1;
        }
    }
    assert!(n >= 3);
}

/// `fractune-tuning` must stay pure: no async runtime, bus or IPC crate in
/// its dependency tree (ARCHITECTURE.md invariant).
#[test]
fn tuning_crate_has_no_io_dependencies() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .current_dir(workspace_root())
        .args([
            "tree",
            "-p",
            "fractune-tuning",
            "-e",
            "normal,build",
            "--prefix",
            "none",
            "--offline",
        ])
        .output()
        .expect("cargo tree");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tree = String::from_utf8_lossy(&out.stdout);
    assert!(
        tree.contains("nalgebra"),
        "cargo tree output looks wrong: {tree}"
    );
    for forbidden in [
        "tokio",
        "socketcan",
        "tokio-modbus",
        "iceoryx2",
        "tracing",
        "mio",
    ] {
        assert!(
            !tree
                .lines()
                .any(|l| l.split_whitespace().next() == Some(forbidden)),
            "fractune-tuning depends on {forbidden}"
        );
    }
}

#[test]
fn autotune_relay_on_the_servo_meets_the_spec_with_and_without_noise() {
    // Noise σ = 0.0004 is 1 % of the relay's output oscillation (a ≈ 0.039 at θ = 0);
    // 0.004 (10 %) still works.
    for noise in ["0", "0.0004", "0.004"] {
        let started = std::time::Instant::now();
        let v = run_json(&[
            "autotune", "--plant", "servo", "--method", "relay", "--wc", "2.3", "--pm", "72",
            "--ts", "0.001", "--noise", noise, "--seed", "1", "--json",
        ]);
        assert!(
            started.elapsed().as_secs_f64() < 2.0,
            "took {:?}",
            started.elapsed()
        );
        let est = &v["experiment"]["estimates"];
        assert!(
            rel(f(est, "omega"), 2.3) < 0.01,
            "noise {noise}: ω {}",
            f(est, "omega")
        );
        let ver = &v["verified"];
        assert!(
            (f(ver, "phase_margin_deg") - 72.0).abs() < 2.0,
            "noise {noise}: {ver}"
        );
        assert!(
            rel(f(ver, "gain_crossover"), 2.3) < 0.02,
            "noise {noise}: {ver}"
        );
        assert_eq!(ver["stable"], true);
        assert_eq!(v["controller"]["kind"], "pi-lambda-d-mu");
        assert_eq!(v["experiment"]["kind"], "relay");
        assert!(
            v["experiment"]["samples"]
                .as_u64()
                .is_some_and(|n| n > 1000)
        );
        assert!((f(&v["predicted"], "phase_margin_deg") - 72.0).abs() < 1e-6);
        assert!(
            v["discrete"]["sos"]
                .as_array()
                .is_some_and(|s| !s.is_empty())
        );
        assert!(f(&v["discrete"]["band_error"], "max_phase_deg") < 1.0);
    }
}

#[test]
fn autotune_iso_damping_beats_ziegler_nichols() {
    let v = run_json(&[
        "autotune",
        "--plant",
        "servo",
        "--method",
        "relay",
        "--wc",
        "2.3",
        "--pm",
        "72",
        "--gain-sweep",
        "--json",
    ]);
    let iso = &v["iso_damping"];
    let fo: Vec<f64> = iso["overshoot_pct"]
        .as_array()
        .expect("fo")
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    let zn: Vec<f64> = iso["baseline_overshoot_pct"]
        .as_array()
        .expect("zn")
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    assert_eq!((fo.len(), zn.len()), (7, 7));
    eprintln!(
        "gain ×0.7..×1.3: FO {fo:.2?} (spread {:.2}), ZN {zn:.2?} (spread {:.2})",
        f(iso, "spread_pct"),
        f(iso, "baseline_spread_pct")
    );
    // Measured: FO 10.2–14.0 % (spread 3.8), ZN 60.2–68.1 % (spread 7.9).
    assert!(f(iso, "spread_pct") <= 0.6 * f(iso, "baseline_spread_pct"));
    assert!(fo.iter().all(|&o| o < 20.0));
    assert_eq!(v["baseline"]["controller"]["kind"], "pid");
}

#[test]
fn autotune_sine_on_the_ur10_joint() {
    let v = run_json(&[
        "autotune",
        "--plant",
        "ur10-joint",
        "--method",
        "sine",
        "--wc",
        "15.7",
        "--pm",
        "60",
        "--json",
    ]);
    // The model K/(s(τs+1)): P(jω) and dP/dω = −P (1/ω + jτ/(1 + jωτ)).
    let (k, tau, w) = (0.42685, 0.0026825, 15.7);
    let p = c_div((k, 0.0), c_mul((0.0, w), (1.0, w * tau)));
    let inner = {
        let q = c_div((0.0, tau), (1.0, w * tau));
        (1.0 / w + q.0, q.1)
    };
    let dp = c_mul((-p.0, -p.1), inner);
    let est = &v["experiment"]["estimates"];
    assert!(c_rel(pair(&est["plant_response"]), p) < 0.01, "{est}");
    assert!(c_rel(pair(&est["plant_slope"]), dp) < 0.02, "{est}");
    assert_eq!(est["mode"]["loop"], "closed");
    assert_eq!(v["controller"]["kind"], "fo-pi");
    assert!((f(&v["verified"], "phase_margin_deg") - 60.0).abs() < 1.0);
}

#[test]
fn autotune_step_on_the_vtol_and_its_report() {
    let dir = tempdir();
    let report = dir.join("report");
    let v = run_json(&[
        "autotune",
        "--plant",
        "vtol",
        "--method",
        "step",
        "--wc",
        "0.4",
        "--pm",
        "75",
        "--ts",
        "0.005",
        "--noise",
        "0.05",
        "--report",
        report.to_str().expect("utf8"),
        "--json",
    ]);
    assert!(
        (f(&v["controller"], "lambda") - 0.932).abs() < 0.02,
        "{}",
        v["controller"]
    );
    assert_eq!(v["experiment"]["estimates"]["model"]["kind"], "sopdt");
    assert!((f(&v["predicted"], "phase_margin_deg") - 75.0).abs() < 1e-6);
    assert!((f(&v["verified"], "phase_margin_deg") - 75.0).abs() < 2.0);
    for name in [
        "report.json",
        "experiment.csv",
        "experiment.svg",
        "nyquist.svg",
        "bode.svg",
        "step.svg",
    ] {
        let text =
            std::fs::read_to_string(report.join(name)).unwrap_or_else(|_| panic!("{name} written"));
        assert!(text.len() > 100, "{name}");
    }
    let saved: Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("report.json")).expect("json"))
            .expect("valid");
    assert_eq!(saved["controller"], v["controller"]);
}

/// Plants nobody wrote a paper about, with `autotune`'s default flags (no
/// hand-set --max-duration): a sine test on 1/(2s+1) e^{-0.5s} at 0.5 rad/s
/// (it needs 1257 s: the plan makes room; it used to time out at 600 s) and
/// relay tests on (s+1)^-3 e^{-0.2s} at 0.4-1.0 rad/s (the published method
/// has no solution there; the relaxed design says so). Each ends with a
/// controller meeting PM ± 2° at ωc ± 5 % on the true plant, within its plan.
#[test]
fn autotune_with_default_flags_on_plants_without_a_paper() {
    let dir = tempdir();
    std::fs::write(
        dir.join("lag.toml"),
        "kind = \"tf\"\nnum = [1.0]\nden = [2.0, 1.0]\ndelay = 0.5\n",
    )
    .expect("plant");
    std::fs::write(
        dir.join("lag3.toml"),
        "kind = \"tf\"\nnum = [1.0]\nden = [1.0, 3.0, 3.0, 1.0]\ndelay = 0.2\n",
    )
    .expect("plant");
    std::fs::write(
        dir.join("fo.toml"),
        "kind = \"fopdt\"\nk = 1.0\ntau = 1.0\ndelay = 0.1\n",
    )
    .expect("plant");
    let lag = dir.join("lag.toml").display().to_string();
    let lag3 = dir.join("lag3.toml").display().to_string();
    let fo = dir.join("fo.toml").display().to_string();
    // (plant, method, ωc, PM, the method the design fell back from)
    let mut cases = vec![(lag.as_str(), "sine", "0.5", 60.0, None)];
    for wc in ["0.4", "0.7", "1.0"] {
        cases.push((lag3.as_str(), "relay", wc, 60.0, None));
    }
    // Issue #13, a controller for every plant: where the method's own
    // design does not exist, another on the same experiment data, named.
    // FO-KC has no FO-PI for a point that needs lead: PI^λD^μ.
    cases.push((lag.as_str(), "sine", "2", 60.0, Some("FO-KC")));
    // AFOPI has no FO-PI at 1 rad/s on the identified model: PI^λD^μ.
    cases.push((lag3.as_str(), "step", "1.0", 60.0, Some("AFOPI")));
    // The relay point admits no PI^λD^μ (its PI^λ lags too much): an FO-PI.
    // The first θ guess is long here (the search never ended before).
    cases.push((fo.as_str(), "relay", "0.5", 60.0, Some("relay method")));
    cases.push((fo.as_str(), "relay", "1.0", 60.0, Some("relay method")));
    for (plant, method, wc, pm, fallback) in cases {
        let v = run_json(&[
            "autotune", "--plant", plant, "--method", method, "--wc", wc, "--pm", "60", "--json",
        ]);
        let w: f64 = wc.parse().expect("wc");
        let ver = &v["verified"];
        let periods = f(&v["plan"], "periods_of_wc");
        eprintln!(
            "{method} at {wc}: PM {:.2}° at {:.4} rad/s, {periods:.1} periods of ωc (plan {:.0} s), relaxed {}",
            f(ver, "phase_margin_deg"),
            f(ver, "gain_crossover"),
            f(&v["plan"], "duration_s"),
            v["relaxed"]
        );
        assert!(
            (f(ver, "phase_margin_deg") - pm).abs() <= 2.0,
            "{method} at {wc}: {ver}"
        );
        assert!(
            rel(f(ver, "gain_crossover"), w) <= 0.05,
            "{method} at {wc}: {ver}"
        );
        assert!(
            f(&v["experiment"], "duration_s") <= f(&v["plan"], "duration_s") * 1.0001,
            "{method} at {wc}: beyond its plan: {}",
            v["plan"]
        );
        // Issue #13: ≤ 20 periods of ωc for the relay search and the sine test.
        assert!(
            periods <= 20.0 + 1e-3,
            "{method} at {wc}: {periods} periods"
        );
        let relaxed = v["relaxed"].as_array().cloned().unwrap_or_default();
        if method == "relay" {
            assert!(!relaxed.is_empty(), "the relaxation is named: {v}");
        }
        if let Some(from) = fallback {
            assert!(
                relaxed.iter().any(|r| r["what"] == "method"
                    && r["detail"].as_str().is_some_and(|d| d.contains(from))),
                "{method} at {wc}: the fallback from {from} is named: {}",
                v["relaxed"]
            );
        }
    }
    // No design meets the spec at all: the error names the highest ωc.
    let (code, err) = run_err(&[
        "autotune", "--plant", &lag3, "--method", "step", "--wc", "3", "--pm", "60",
    ]);
    assert_eq!(code, 1);
    assert!(
        err.contains("no controller meets PM 60° at ωc = 3 rad/s")
            && err.contains("the highest ωc with a stabilising FO-PI at this PM is"),
        "{err}"
    );
}

/// Issue #13: the sine test on the UR10 joint in its default 20 periods
/// (it took 100), under noise σ = 1 % and 10 % of the output oscillation
/// (|T(jωc)| = 0.027 at unit amplitude): PM on the true plant within 1° of
/// the spec at ωc ± 1 %.
#[test]
fn sine_autotune_in_twenty_periods_under_noise() {
    for (noise, seed) in [
        ("0", "1"),
        ("0.00027", "1"),
        ("0.00027", "2"),
        ("0.0027", "1"),
        ("0.0027", "2"),
    ] {
        let v = run_json(&[
            "autotune",
            "--plant",
            "ur10-joint",
            "--method",
            "sine",
            "--wc",
            "15.7",
            "--pm",
            "60",
            "--noise",
            noise,
            "--seed",
            seed,
            "--json",
        ]);
        let ver = &v["verified"];
        let periods = f(&v["plan"], "periods_of_wc");
        eprintln!(
            "sine, noise {noise}, seed {seed}: PM {:.3}° at {:.4} rad/s in {periods:.1} periods",
            f(ver, "phase_margin_deg"),
            f(ver, "gain_crossover")
        );
        assert!(periods <= 20.01, "{periods} periods");
        assert!(
            (f(ver, "phase_margin_deg") - 60.0).abs() <= 1.0,
            "noise {noise} seed {seed}: {ver}"
        );
        assert!(rel(f(ver, "gain_crossover"), 15.7) <= 0.01, "{ver}");
    }
}

#[test]
fn autotune_aborts_on_an_envelope_violation() {
    let (code, err) = run_err(&[
        "autotune",
        "--plant",
        "servo",
        "--method",
        "relay",
        "--wc",
        "2.3",
        "--pm",
        "72",
        "--max-deviation",
        "0.01",
    ]);
    assert_eq!(code, 1);
    assert!(
        err.contains("aborted") && err.contains("deviation"),
        "{err}"
    );
    let (_, err) = run_err(&[
        "autotune",
        "--plant",
        "servo",
        "--method",
        "relay",
        "--wc",
        "2.3",
        "--pm",
        "72",
        "--max-duration",
        "20",
    ]);
    // Refused up front: the plan does not fit (it used to run and time out).
    assert!(
        err.contains("the relay experiment needs ≈ 55 s at ωc = 2.3 rad/s")
            && err.contains("--max-duration is 20"),
        "{err}"
    );
}

#[test]
fn optimize_robot2link_is_seeded_and_reports_table_5() {
    let args = [
        "optimize",
        "robot2link",
        "--seed",
        "3",
        "--population",
        "8",
        "--generations",
        "4",
        "--json",
    ];
    let v = run_json(&args);
    for key in ["fopid_two_zone", "fopid_three_zone", "pid"] {
        let d = &v[key];
        assert_eq!(d["stable"], true, "{key}: {d}");
        assert!(f(d, "matignon_margin_rad") > 0.0);
        assert!(f(d, "mse_x") < 1e-3 && f(d, "mse_y") < 1e-3, "{key}: {d}");
        assert!(d["joints"].as_array().is_some_and(|j| j.len() == 2));
    }
    assert_eq!(f(&v["pid"], "lambda"), 1.0);
    let lambda = f(&v["fopid_two_zone"], "lambda");
    assert!(lambda > 0.0 && lambda < 1.0 && ((lambda * 10.0).round() - lambda * 10.0).abs() < 1e-9);
    assert_eq!(v["arm"]["l1"].as_f64(), Some(0.425));
    // Same seed, same answer.
    assert_eq!(run_json(&args), v);
}

#[test]
fn bench_loop_axes_runs_n_axes_beside_one_alone_and_the_bare_loop() {
    let v = run_json(&["bench", "loop", "--axes", "4", "--seconds", "1", "--json"]);
    assert_eq!(v["axes"], 4, "{v}");
    let per_axis = v["per_axis"].as_array().expect("per_axis");
    assert_eq!(per_axis.len(), 4, "{v}");
    for a in per_axis {
        // Every deadline of the second is a period measured or skipped.
        assert!(f(a, "periods") + f(a, "skipped") >= 999.0, "{a}");
        assert!(
            f(a, "p50_us") <= f(a, "p99_us") && f(a, "p99_us") <= f(a, "max_us") + 1.0,
            "{a}"
        );
    }
    let worst = per_axis.iter().map(|a| f(a, "p99_us")).fold(0.0, f64::max);
    assert_eq!(f(&v, "worst_p99_us"), worst, "{v}");
    assert!(
        f(&v, "single_axis_p99_us") > 0.0 && f(&v, "reference_p99_us") > 0.0,
        "{v}"
    );
    assert!(
        (f(&v, "worst_over_single_p99") - worst / f(&v, "single_axis_p99_us")).abs() < 1e-9,
        "{v}"
    );
    // Four axes for a second: CPU spent, and per axis-second what the total says.
    let cpu = f(&v, "cpu_s");
    assert!(cpu > 0.0 && cpu < 8.0, "{v}");
    assert!(
        (f(&v, "cpu_ms_per_axis_s") - 1e3 * cpu / 4.0).abs() < 1e-6,
        "{v}"
    );
    let (code, err) = run_err(&["bench", "loop", "--axes", "0"]);
    assert_eq!(code, 2, "{err}");
}

/// `--threads per-core`: the axes on one thread per CPU (`[daemon]
/// loop_threads = "per-core"`), every axis still ticking every deadline of
/// the second with its own figures, and the design named.
#[test]
fn bench_loop_axes_per_core_ticks_every_axis_on_one_thread_per_cpu() {
    let v = run_json(&[
        "bench",
        "loop",
        "--axes",
        "6",
        "--seconds",
        "1",
        "--threads",
        "per-core",
        "--json",
    ]);
    assert_eq!(v["axes"], 6, "{v}");
    assert!(
        v["design"].as_str().is_some_and(|d| d.contains("per CPU")),
        "{v}"
    );
    let per_axis = v["per_axis"].as_array().expect("per_axis");
    assert_eq!(per_axis.len(), 6, "{v}");
    for a in per_axis {
        assert!(f(a, "periods") + f(a, "skipped") >= 998.0, "{a}");
        assert!(f(a, "p50_us") <= f(a, "p99_us"), "{a}");
    }
    let (code, err) = run_err(&["bench", "loop", "--threads", "per-core"]);
    assert_eq!(code, 2, "--threads needs --axes: {err}");
}

#[test]
fn bench_loop_reports_both_loops() {
    let v = run_json(&[
        "bench",
        "loop",
        "--rate",
        "1000",
        "--seconds",
        "1",
        "--json",
    ]);
    let d = &v["daemon_loop"];
    let t = &v["tokio_interval"];
    assert!(
        f(d, "periods") + f(d, "skipped") >= 999.0 && f(t, "periods") >= 999.0,
        "{v}"
    );
    // The bare SCHED_FIFO reference loop ran beside them.
    assert!(f(&v["bare_loop"], "periods") >= 999.0, "{v}");
    // The absolute-deadline thread beats tokio's 1 ms timer at the median
    // even on a busy machine (typically 3-5 µs against 80-100 µs).
    assert!(f(d, "p50_us") < f(t, "p50_us"), "{v}");
    assert!(f(&v["tokio_over_daemon"], "p50") > 1.0, "{v}");
    let (code, err) = run_err(&["bench", "loop", "--rate", "0"]);
    assert_eq!(code, 1);
    assert!(err.contains("--rate 0 must be in (0, 20000]"), "{err}");
}

/// Issue #14: absurd input is refused at once, naming the input, never
/// hangs or aborts; negative values need no `=`; a closed pipe ends quietly
/// and a full disk is one line of error.
#[test]
fn absurd_input_answers_within_seconds_and_output_errors_are_one_line() {
    let dir = tempdir();
    let huge = dir.join("huge-delay.toml");
    std::fs::write(
        &huge,
        "kind = \"fopdt\"\nk = 1.0\ntau = 1.0\ndelay = 1e300\n",
    )
    .expect("plant");
    let slow = dir.join("slow-delay.toml");
    std::fs::write(&slow, "kind = \"fopdt\"\nk = 1.0\ntau = 1.0\ndelay = 1e5\n").expect("plant");
    let ctrl = dir.join("c.toml");
    std::fs::write(
        &ctrl,
        "kind = \"fo-pi\"\nkp = 0.0025\nki = 38.3771\nlambda = 0.932\n",
    )
    .expect("controller");
    let (huge, slow, ctrl) = (
        huge.display().to_string(),
        slow.display().to_string(),
        ctrl.display().to_string(),
    );
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "design", "afopi", "--plant", &huge, "--wc", "0.4", "--pm", "60",
            ],
            "`delay` = 1e300",
        ),
        (
            vec![
                "design", "afopi", "--plant", &slow, "--wc", "0.4", "--pm", "60",
            ],
            "`delay` = 100000",
        ),
        (
            vec!["analyze", "--plant", &slow, "--controller", &ctrl],
            "`delay`",
        ),
        (
            vec![
                "analyze",
                "--plant",
                "vtol",
                "--controller",
                &ctrl,
                "--w-max",
                "1e300",
            ],
            "`w_max` = 1e300 is out of range",
        ),
        (
            vec![
                "analyze",
                "--plant",
                "vtol",
                "--controller",
                &ctrl,
                "--w-max",
                "1e12",
            ],
            "5e6 frequency points",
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
                "--lambda-step",
                "1e-12",
            ],
            "`lambda_step` = 1e-12",
        ),
        // A negative value without `=`: the range error, not a parse error.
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
                "--lambda-step",
                "-1",
            ],
            "`lambda_step` = -1",
        ),
        (
            vec![
                "discretize",
                "--controller",
                &ctrl,
                "--ts",
                "0.0065",
                "--wc",
                "0.4",
                "--u-min",
                "5",
                "--u-max",
                "-5",
            ],
            "--u-min (5) must be below --u-max (-5)",
        ),
        (
            vec![
                "discretize",
                "--controller",
                &ctrl,
                "--ts",
                "1e-12",
                "--wc",
                "0.4",
            ],
            // Refused by its range before any fit (it used to be the fit's
            // 100 % miss, after the work).
            "--ts 1e-12 s is outside [1e-6, 10] s",
        ),
        // autotune names its flags, not the experiment's parameters.
        (
            vec![
                "autotune", "--plant", "servo", "--method", "relay", "--pm", "72", "--wc", "-2",
            ],
            "--wc -2 must be positive",
        ),
        (
            vec![
                "autotune", "--plant", "servo", "--method", "relay", "--pm", "72", "--wc", "1e300",
            ],
            "ωc = 1e300 below half the Nyquist frequency",
        ),
        (
            vec![
                "autotune",
                "--plant",
                "servo",
                "--method",
                "relay",
                "--pm",
                "72",
                "--wc",
                "2.3",
                "--hysteresis",
                "-1",
            ],
            "--hysteresis -1 must not be negative",
        ),
    ];
    // Counts and durations that mean nothing are refused by the parser (rc 2).
    for args in [
        vec!["optimize", "robot2link", "--population", "0"],
        vec!["optimize", "robot2link", "--generations", "0"],
        vec!["run", "--duration", "-1"],
        vec!["ctl", "watch", "servo", "--count", "0"],
    ] {
        let (code, err) = run_err(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    }
    // The binary is built before anything is timed.
    let _ = fractune_e2e::fractune_bin();
    for (args, needle) in cases {
        let start = std::time::Instant::now();
        let (code, err) = run_err(&args);
        let took = start.elapsed().as_secs_f64();
        assert_eq!(code, 1, "{args:?}: {err}");
        assert!(
            err.contains(needle) && !err.contains("panicked"),
            "{args:?}: {err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(took < 5.0, "{args:?} took {took:.1} s");
    }
    // A full disk: one line, rc 1.
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .expect("/dev/full");
    let out = std::process::Command::new(fractune_e2e::fractune_bin())
        .args([
            "design", "afopi", "--plant", "vtol", "--wc", "0.4", "--pm", "75", "--sweep", "--json",
        ])
        .stdout(full)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.starts_with("error: cannot write to standard output") && !err.contains("panicked"),
        "{err}"
    );
    // A reader that goes away (`| head -1`): the writer ends quietly.
    let mut child = std::process::Command::new(fractune_e2e::fractune_bin())
        .args([
            "design", "afopi", "--plant", "vtol", "--wc", "0.4", "--pm", "75", "--sweep",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("wait");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !err.contains("panicked") && !err.contains("Broken pipe"),
        "{err}"
    );
}

/// The daemon crate's layers, by folder: what a file under `from` must not
/// name (`crate::X` or `crate::{…, X, …}`).
const LAYERS: &[(&str, &[&str])] = &[
    // Nothing below the CLI reaches up into it.
    ("config/", &["cli"]),
    ("gate/", &["cli"]),
    ("ipc/", &["cli", "rt", "supervisor", "config"]),
    ("metrics/", &["cli"]),
    ("report/", &["cli"]),
    ("rt/", &["cli", "supervisor"]),
    ("supervisor/", &["cli"]),
    (
        "present.rs",
        &["cli", "report", "supervisor", "rt", "ipc", "config"],
    ),
    ("files.rs", &["cli", "supervisor", "rt"]),
    ("inputs.rs", &["cli", "supervisor", "rt", "config"]),
];

/// Every upward import under `src` (a file, the module it names, the line).
fn upward_imports(src: &std::path::Path) -> Vec<String> {
    fn walk(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).expect("read_dir").flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let mut files = Vec::new();
    walk(src, &mut files);
    files.sort();
    let mut found = Vec::new();
    for file in files {
        let rel = file
            .strip_prefix(src)
            .expect("under src")
            .to_string_lossy()
            .into_owned();
        let Some((_, banned)) = LAYERS.iter().find(|(from, _)| rel.starts_with(from)) else {
            continue;
        };
        let text = std::fs::read_to_string(&file).expect("source");
        for (n, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for module in *banned {
                let direct = code.contains(&format!("crate::{module}::"))
                    || code.contains(&format!("crate::{module};"));
                let listed = code.split("crate::{").skip(1).any(|rest| {
                    rest.split('}').next().unwrap_or("").split(',').any(|item| {
                        let item = item.trim();
                        item == *module || item.starts_with(&format!("{module}::"))
                    })
                });
                if direct || listed {
                    found.push(format!(
                        "{rel}:{}: names crate::{module}: {}",
                        n + 1,
                        line.trim()
                    ));
                }
            }
        }
    }
    found
}

#[test]
fn the_daemon_layers_import_only_downwards() {
    let src = workspace_root().join("daemon/src");
    let found = upward_imports(&src);
    assert!(found.is_empty(), "upward imports:\n{}", found.join("\n"));
    // The rule catches a planted one (the test can fail): a report module
    // reaching up into the CLI, in both spellings, and ipc naming rt.
    let planted = tempdir().join("src");
    for (file, line) in [
        ("report/planted.rs", "use crate::cli::output::significant;"),
        ("supervisor/planted.rs", "use crate::{gate, cli::ctl};"),
        (
            "ipc/planted.rs",
            "const X: u32 = crate::rt::TickFlag::Validating.wire();",
        ),
    ] {
        let p = planted.join(file);
        std::fs::create_dir_all(p.parent().expect("dir")).expect("mkdir");
        std::fs::write(
            &p,
            format!("// a comment naming crate::cli:: is fine\n{line}\n"),
        )
        .expect("write");
    }
    let caught = upward_imports(&planted);
    assert_eq!(caught.len(), 3, "{caught:?}");
    assert!(
        caught[0].starts_with("ipc/planted.rs:2: names crate::rt"),
        "{caught:?}"
    );
    assert!(
        caught[1].starts_with("report/planted.rs:2: names crate::cli"),
        "{caught:?}"
    );
    assert!(
        caught[2].starts_with("supervisor/planted.rs:2: names crate::cli"),
        "{caught:?}"
    );
}

/// The import cycles between sibling files of one folder under `src`
/// (`super::X` or `crate::FOLDER::X`, X a sibling file's module; `mod.rs`
/// and `lib.rs` are the folder itself, not a sibling), each as `a → b → a`.
fn sibling_cycles(src: &std::path::Path) -> Vec<String> {
    fn dirs(d: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        out.push(d.to_path_buf());
        for e in std::fs::read_dir(d).expect("read_dir").flatten() {
            if e.path().is_dir() {
                dirs(&e.path(), out);
            }
        }
    }
    let mut all = Vec::new();
    dirs(src, &mut all);
    let mut cycles = Vec::new();
    for dir in all {
        let folder = dir
            .strip_prefix(src)
            .expect("under src")
            .to_string_lossy()
            .replace('/', "::");
        let mut names: Vec<String> = std::fs::read_dir(&dir)
            .expect("read_dir")
            .flatten()
            .filter_map(|e| {
                let n = e.file_name().to_string_lossy().into_owned();
                n.strip_suffix(".rs").map(str::to_string)
            })
            .filter(|n| n != "mod" && n != "lib" && n != "main")
            .collect();
        names.sort();
        let prefixes = |to: &str| {
            let mut p = vec![
                format!("super::{to}::"),
                format!("super::{to}::{{"),
                format!("super::{to};"),
            ];
            if !folder.is_empty() {
                p.push(format!("crate::{folder}::{to}::"));
            }
            p
        };
        let edges: Vec<(String, String)> = names
            .iter()
            .flat_map(|from| {
                let text = std::fs::read_to_string(dir.join(format!("{from}.rs"))).expect("source");
                let code: String = text
                    .lines()
                    .map(|l| l.split("//").next().unwrap_or(""))
                    .collect::<Vec<_>>()
                    .join("\n");
                names
                    .iter()
                    .filter(|to| {
                        *to != from && prefixes(to).iter().any(|p| code.contains(p.as_str()))
                    })
                    .map(|to| (from.clone(), to.clone()))
                    .collect::<Vec<_>>()
            })
            .collect();
        for (a, b) in &edges {
            if a < b && edges.contains(&(b.clone(), a.clone())) {
                let at = if folder.is_empty() {
                    String::new()
                } else {
                    format!("{folder}::")
                };
                cycles.push(format!("{at}{a} → {at}{b} → {at}{a}"));
            }
        }
    }
    cycles
}

#[test]
fn no_two_files_of_one_folder_import_each_other() {
    for krate in ["daemon/src", "tuning/src", "drivers/src"] {
        let cycles = sibling_cycles(&workspace_root().join(krate));
        assert!(cycles.is_empty(), "{krate}: import cycles: {cycles:?}");
    }
    // A planted pair is found.
    let planted = tempdir().join("src");
    std::fs::create_dir_all(planted.join("autotune")).expect("mkdir");
    std::fs::write(
        planted.join("autotune/design.rs"),
        "use super::verify::Outcome;\n",
    )
    .expect("write");
    std::fs::write(
        planted.join("autotune/verify.rs"),
        "use crate::autotune::design::Design;\n",
    )
    .expect("write");
    assert_eq!(
        sibling_cycles(&planted),
        ["autotune::design → autotune::verify → autotune::design"]
    );
}

/// The `.rs` paths a document names in backticks (`retune/mod.rs`,
/// `supervisor/mod.rs::answer`, `cli/ctl/`): each as the path without a
/// `::item` suffix.
fn named_paths(doc: &str) -> Vec<String> {
    doc.split('`')
        .skip(1)
        .step_by(2)
        .filter_map(|t| {
            let path = t.split("::").next()?;
            (path.ends_with(".rs") && !path.contains(' ')).then(|| path.to_string())
        })
        .collect()
}

/// ARCHITECTURE.md's codemap matches the tree: every source file of the
/// three crates is named (by its file name; a `mod.rs` by its folder), and
/// every `.rs` path it names exists (no file renamed or removed under it).
#[test]
fn the_architecture_codemap_names_every_source_file_and_no_missing_one() {
    let root = workspace_root();
    let doc = std::fs::read_to_string(root.join("ARCHITECTURE.md")).expect("ARCHITECTURE.md");
    fn files(d: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(d).expect("read_dir").flatten() {
            let p = e.path();
            if p.is_dir() && !p.ends_with("target") {
                files(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let mut sources = Vec::new();
    for krate in ["daemon/src", "drivers/src", "tuning/src"] {
        files(&root.join(krate), &mut sources);
    }
    let rel: Vec<String> = sources
        .iter()
        .map(|p| {
            p.strip_prefix(&root)
                .expect("under root")
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    let unnamed: Vec<&String> = rel
        .iter()
        .filter(|r| {
            let p = std::path::Path::new(r.as_str());
            let name = p.file_name().expect("name").to_string_lossy();
            let folder = p
                .parent()
                .and_then(|f| f.file_name())
                .expect("folder")
                .to_string_lossy();
            let named = if name == "mod.rs" {
                // A folder's own module: the folder is named (`rt/`, `cli/ctl/`).
                doc.contains(&format!("`{folder}/")) || doc.contains(&format!("/{folder}/"))
            } else {
                doc.contains(&format!("`{name}")) || doc.contains(&format!("/{name}"))
            };
            !named
        })
        .collect();
    assert!(
        unnamed.is_empty(),
        "source files ARCHITECTURE.md does not name: {unnamed:?}"
    );
    // Named paths may be any file of the repository (tests, fuzz targets).
    let mut everything = Vec::new();
    for dir in ["daemon", "drivers", "tuning", "tests"] {
        files(&root.join(dir), &mut everything);
    }
    let everything: Vec<String> = everything
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let missing: Vec<String> = named_paths(&doc)
        .into_iter()
        .filter(|n| !n.contains('*'))
        .filter(|n| !everything.iter().any(|r| r.ends_with(&format!("/{n}"))))
        .collect();
    assert!(
        missing.is_empty(),
        "ARCHITECTURE.md names files that do not exist: {missing:?}"
    );
    // The check can fail: a stale name is caught.
    let stale = named_paths("`supervisor/events.rs` and `retune/mod.rs::Retune::start`");
    assert_eq!(stale, ["supervisor/events.rs", "retune/mod.rs"]);
    assert!(!rel.iter().any(|r| r.ends_with("supervisor/events.rs")));
}
