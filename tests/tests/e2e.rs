//! End-to-end tests of the real `fractune` binary.

use fractune_e2e::{run, run_err, run_json, workspace_root};
use serde_json::Value;

#[path = "e2e/drives.rs"]
mod drives;
#[path = "e2e/live.rs"]
mod live;
#[path = "e2e/readme.rs"]
mod readme;

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number at {key} in {v}"))
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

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
fn design_zn_keys() {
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
    // Measured: refined Oustaloup order 8 (0.29 % / 0.133°, loop MSE 3.4e-8) wins the
    // closed-loop check among the three best band scores; NRTF N 8 is 0.32 % / 0.082°.
    assert_eq!(v["method"], "refined-oustaloup");
    let be = &v["band_error"];
    assert!(
        f(be, "max_rel_mag") < 0.0035 && f(be, "max_phase_deg") < 0.17,
        "{be}"
    );
    assert!(f(&v, "closed_loop_mse") < 1e-6);
    let nrtf = v["candidates"]
        .as_array()
        .and_then(|c| c.iter().find(|c| c["method"] == "nrtf" && c["order"] == 8))
        .expect("nrtf order 8 was tried");
    assert!((0.0..=1.0).contains(&f(nrtf, "alpha")));
    assert!(f(&nrtf["band_error"], "max_phase_deg") < 0.1, "{nrtf}");
    assert!(v["candidates"].as_array().is_some_and(|c| c.len() > 20));
    let svg = std::fs::read_to_string(&bode).expect("bode plot written");
    assert!(svg.contains("<svg") && svg.contains("exact C"));

    // FO-KC at Ts = 0.1 s, order 4 (the paper's setting): NRTF 2.6 % / 4.1°,
    // Oustaloup+Tustin 22.6 % / 8.2° (ωc is half the Nyquist frequency).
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
    assert!(nm < 0.03 && np < 4.5, "nrtf {nm} {np}");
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

/// A VTOL-like record (`wn` 2.346, `zeta` 0.17, K 4.27, 0.8 s dead time),
/// 6.3 V step, 5 ms sampling, 2 % noise, in the AFOPI `v,u` form.
fn vtol_record() -> String {
    let (k, wn, z, d) = (
        4.27f64,
        1.0 / 0.1817f64.sqrt(),
        0.1449 / (2.0 * 0.1817f64.sqrt()),
        0.8,
    );
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut uniform = move || {
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        ((state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let mut text = String::from("v,u\n");
    for i in 0..8001 {
        let t = f64::from(i) * 0.005;
        let s = t - d;
        let y = if s > 0.0 {
            let (sg, wd) = (z * wn, wn * (1.0 - z * z).sqrt());
            k * (1.0 - (-sg * s).exp() * ((wd * s).cos() + sg / wd * (wd * s).sin()))
        } else {
            0.0
        };
        let noise = (-2.0 * uniform().ln()).sqrt() * (std::f64::consts::TAU * uniform()).cos();
        text.push_str(&format!("{:.6},6.3\n", 6.3 * y + 0.02 * 6.3 * k * noise));
    }
    text
}

#[test]
fn identify_feeds_design() {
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

fn tempdir() -> std::path::PathBuf {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "fractune-e2e-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&d).expect("tempdir");
    d
}

// ---------------------------------------------------------------- autotune

fn c_mul(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    (a.0 * b.0 - a.1 * b.1, a.0 * b.1 + a.1 * b.0)
}
fn c_div(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    let d = b.0 * b.0 + b.1 * b.1;
    ((a.0 * b.0 + a.1 * b.1) / d, (a.1 * b.0 - a.0 * b.1) / d)
}
fn c_rel(a: (f64, f64), b: (f64, f64)) -> f64 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt() / (b.0 * b.0 + b.1 * b.1).sqrt()
}
fn pair(v: &Value) -> (f64, f64) {
    (v[0].as_f64().expect("re"), v[1].as_f64().expect("im"))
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

// ---------------------------------------------------------------- daemon loops

#[test]
fn run_on_the_simulator_holds_its_rates_and_tracks() {
    // configs/sim.toml under its own prefix and state dir (a developer's
    // daemon on the default ones must not be disturbed).
    let (cfg, _) = sim_config("run");
    let v = run_json(&["run", "--config", &cfg, "--duration", "6", "--json"]);
    let axes = v["axes"].as_array().expect("axes");
    assert_eq!(axes.len(), 2);
    for a in axes {
        let rate = f(a, "rate_hz");
        let ticks = f(a, "ticks");
        assert!((ticks - 6.0 * rate).abs() <= 1.0, "{a}");
        let t = &a["timing"];
        // Every deadline is either a tick or one skipped after an overrun.
        assert!(f(t, "periods") + f(t, "skipped") >= ticks - 1.0, "{t}");
        // Absolute deadlines: the median period error is small even on a busy CI box.
        assert!(f(t, "p50_us") < 500.0, "{t}");
    }
    let servo = &axes[0];
    assert_eq!(servo["name"], "servo");
    assert!((f(servo, "measurement") - 1.0).abs() < 0.3, "{servo}");
    let vtol = &axes[1];
    assert!(
        f(vtol, "measurement") > 5.0 && f(vtol, "measurement") < 12.0,
        "{vtol}"
    );
}

#[test]
fn the_realtime_example_runs_with_or_without_privileges() {
    let dir = tempdir();
    let cfg = dir.join("rt.toml");
    let text = std::fs::read_to_string(workspace_root().join("configs/sim-realtime.toml"))
        .expect("sim-realtime.toml")
        .replace(
            "ipc_prefix = \"fractune-rt\"",
            &format!("ipc_prefix = \"fractune-e2e-rt-{}\"", std::process::id()),
        )
        .replace(
            "state_dir = \"/tmp/fractune-state\"",
            &format!("state_dir = \"{}\"", dir.join("state").display()),
        );
    std::fs::write(&cfg, text).expect("write");
    let v = run_json(&[
        "run",
        "--config",
        cfg.to_str().expect("utf8"),
        "--duration",
        "1",
        "--json",
    ]);
    let axes = v["axes"].as_array().expect("axes");
    assert_eq!(axes.len(), 2);
    assert!((f(&axes[0], "ticks") - 1000.0).abs() <= 1.0);
}

#[test]
fn check_config_reports_every_error() {
    let dir = tempdir();
    let bad = dir.join("bad.toml");
    let text = std::fs::read_to_string(workspace_root().join("configs/sim.toml"))
        .expect("sim.toml")
        .replace("output_max = 10.0", "output_max = -20.0")
        .replace("comm_timeout_ms = 50.0", "comm_timeout_ms = 0.0");
    std::fs::write(&bad, &text).expect("write");
    let (code, err) = run_err(&["check-config", bad.to_str().expect("utf8")]);
    assert_eq!(code, 1);
    assert!(err.contains("2 error(s)"), "one error per cause: {err}");
    assert!(
        err.contains("axis[0].output_max") && err.contains("axis[1].comm_timeout_ms"),
        "{err}"
    );
    // One error per line (issue #14).
    assert_eq!(err.trim().lines().count(), 3, "{err}");
    // Names and prefixes that would only fail at `run`, and an empty state_dir.
    let text = std::fs::read_to_string(workspace_root().join("configs/sim.toml"))
        .expect("sim.toml")
        .replace("name = \"servo\"", "name = \"ser/vo\"")
        .replace("name = \"vtol\"", "name = \"\"")
        .replace("state_dir = \"/tmp/fractune-state\"", "state_dir = \"\"")
        .replace(
            "ipc_prefix = \"fractune\"",
            &format!("ipc_prefix = \"{}\"", "p".repeat(300)),
        );
    std::fs::write(&bad, &text).expect("write");
    let (code, err) = run_err(&["check-config", bad.to_str().expect("utf8")]);
    assert_eq!(code, 1);
    for needle in [
        "axis[0].name: `ser/vo` contains '/'",
        "axis[1].name: `` must not be empty",
        "daemon.state_dir: must not be empty",
        "daemon.ipc_prefix:",
        "300 bytes long; at most 64",
    ] {
        assert!(err.contains(needle), "{needle}: {err}");
    }
    // A prefix no daemon can have is refused at once, not waited for.
    let start = std::time::Instant::now();
    let (code, err) = run_err(&["ctl", "status", "--prefix", "a/b c"]);
    assert_eq!(code, 1);
    assert!(err.contains("--prefix `a/b c` contains '/'"), "{err}");
    assert!(start.elapsed().as_secs_f64() < 2.0);
    let out = run(&["check-config", "configs/sim.toml"]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("servo, vtol"));
}

#[test]
fn ctl_watch_receives_every_tick_over_iceoryx2() {
    let (cfg, _prefix) = sim_config("t1");
    let daemon = spawn_daemon(&cfg, &["--duration", "4", "--json"]);
    let out = run(&[
        "ctl", "watch", "servo", "--config", &cfg, "--count", "1000", "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let samples: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .collect();
    assert_eq!(samples.len(), 1000);
    // 1 kHz telemetry with the shared QoS: no sample lost between the first and the last.
    let seq: Vec<u64> = samples
        .iter()
        .map(|s| s["seq"].as_u64().expect("seq"))
        .collect();
    assert!(
        seq.windows(2).all(|w| w[1] == w[0] + 1),
        "gap in {:?}…",
        &seq[..10]
    );
    assert!(samples.iter().all(|s| s["setpoint"].as_f64() == Some(1.0)));
    let first = samples[0]["measurement"].as_f64().expect("y");
    assert!(first.is_finite());
    let report = daemon.wait_with_output().expect("daemon exits");
    assert!(report.status.success());
    // A wrong prefix is a clear error, not a hang.
    let (_, err) = run_err(&[
        "ctl",
        "watch",
        "servo",
        "--prefix",
        "nobody-here",
        "--timeout",
        "0.5",
    ]);
    assert!(
        err.contains("no telemetry") && err.contains("nobody-here"),
        "{err}"
    );
}

#[test]
fn sd_notify_ready_watchdog_and_a_clean_sigterm() {
    // SIGTERM, and SIGHUP / SIGQUIT (which killed the daemon with rc 129 /
    // 131 before): every one is the same orderly stop with safe outputs.
    for signal in ["-TERM", "-HUP", "-QUIT"] {
        clean_stop_on(signal);
    }
}

fn clean_stop_on(signal: &str) {
    use std::os::unix::net::UnixDatagram;
    let dir = tempdir();
    let socket_path = dir.join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).expect("bind notify socket");
    socket
        .set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .expect("timeout");
    let (cfg, _prefix) = sim_config("sd");
    let daemon = std::process::Command::new(fractune_e2e::fractune_bin())
        .args(["run", "--config", &cfg])
        .env("NOTIFY_SOCKET", &socket_path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start");
    let daemon = Daemon(Some(daemon), cfg.clone());
    let mut buf = [0u8; 256];
    let mut recv = || {
        let n = socket.recv(&mut buf).expect("a notify message");
        String::from_utf8_lossy(&buf[..n]).into_owned()
    };
    assert_eq!(recv(), "READY=1");
    assert_eq!(
        recv(),
        "WATCHDOG=1",
        "the loops tick, so the watchdog is fed"
    );
    let status = std::process::Command::new("kill")
        .args([signal, &daemon.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let mut last = recv();
    while last == "WATCHDOG=1" {
        last = recv();
    }
    assert_eq!(last, "STOPPING=1", "{signal}");
    let mut daemon = daemon;
    let out = daemon
        .0
        .take()
        .expect("running")
        .wait_with_output()
        .expect("exit");
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{signal} exits 0: {:?}\n{log}",
        out.status
    );
    let name = &signal[1..];
    assert!(
        log.contains(&format!("stopped on SIG{name} at its safe output 0")),
        "a shutdown line per axis: {log}"
    );
    let report: Value = serde_json::from_str(
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .last()
            .expect("a report line"),
    )
    .expect("JSON report");
    for axis in report["axes"].as_array().expect("axes") {
        assert_eq!(
            axis["output"].as_f64(),
            Some(0.0),
            "safe output on stop ({signal}): {axis}"
        );
    }
}

#[test]
fn ctl_status_and_setpoint_over_the_control_service() {
    let (cfg, prefix) = sim_config("t3");
    let daemon = spawn_daemon(&cfg, &["--duration", "6", "--json"]);
    let status = run_json(&["ctl", "status", "--prefix", &prefix, "--json"]);
    let axes = status["axes"].as_array().expect("axes");
    assert_eq!(axes.len(), 2);
    assert_eq!(axes[0]["axis"], "servo");
    assert_eq!(axes[1]["axis"], "vtol");
    assert!(f(&axes[0], "ticks") > 0.0 && f(&axes[0], "setpoint") == 1.0);
    // A bad request is the error, whether or not the axis has settled yet.
    let (_, err) = run_err(&["ctl", "tune", "servo", "--wc", "-2", "--prefix", &prefix]);
    assert!(err.contains("wc -2 rad/s must be positive"), "{err}");
    let set = run_json(&[
        "ctl", "setpoint", "servo", "-0.5", "--prefix", &prefix, "--json",
    ]);
    assert_eq!(f(&set, "setpoint"), -0.5);
    // A rejected request changes nothing.
    let (code, err) = run_err(&["ctl", "setpoint", "nosuch", "3", "--prefix", &prefix]);
    assert_eq!(code, 1);
    assert!(
        err.contains("unknown axis `nosuch`") && err.contains("servo, vtol"),
        "{err}"
    );
    let (code, _) = run_err(&["ctl", "setpoint", "servo", "nan", "--prefix", &prefix]);
    assert_eq!(code, 2, "refused at the command line");
    let after = run_json(&["ctl", "status", "servo", "--prefix", &prefix, "--json"]);
    assert_eq!(f(&after["axes"][0], "setpoint"), -0.5);
    // The loop follows the new setpoint.
    let report = daemon.wait_with_output().expect("daemon exits");
    let v: Value = serde_json::from_slice(&report.stdout).expect("report");
    let servo = &v["axes"][0];
    assert_eq!(f(servo, "setpoint"), -0.5);
    assert!(
        f(servo, "measurement") < 0.5,
        "moving towards −0.5: {servo}"
    );
}

/// A copy of `configs/sim.toml` under a unique IPC prefix, in a fresh temp dir.
fn sim_config(tag: &str) -> (String, String) {
    let dir = tempdir();
    let prefix = format!("fractune-e2e-{tag}-{}", std::process::id());
    let config = dir.join("sim.toml");
    let text = std::fs::read_to_string(workspace_root().join("configs/sim.toml"))
        .expect("sim.toml")
        .replace(
            "ipc_prefix = \"fractune\"",
            &format!("ipc_prefix = \"{prefix}\""),
        )
        .replace(
            "state_dir = \"/tmp/fractune-state\"",
            &format!("state_dir = \"{}\"", dir.join("state").display()),
        );
    std::fs::write(&config, text).expect("write");
    (config.to_str().expect("utf8").to_string(), prefix)
}

/// Starts `fractune run --config CFG ARGS…` in the background.
fn spawn_daemon(cfg: &str, args: &[&str]) -> std::process::Child {
    std::process::Command::new(fractune_e2e::fractune_bin())
        .args(["run", "--config", cfg])
        .args(args)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("start the daemon")
}

// ---------------------------------------------------------------- retunes

/// A daemon config for retunes that finish in seconds: `servo`, the relay
/// paper's servo ten times faster (0.55 e^{-0.005 s}/(s(0.06 s + 1)), its
/// relay search takes ~17 s), and `fast`, a first-order lag with dead time
/// (1/(0.05 s + 1) e^{-0.01 s}, a step test takes ~1.2 s). Returns
/// (config path, IPC prefix, state dir).
fn retune_config(tag: &str) -> (String, String, std::path::PathBuf) {
    let dir = tempdir();
    let prefix = format!("fractune-e2e-{tag}-{}", std::process::id());
    let state = dir.join("state");
    std::fs::write(
        dir.join("servo10.toml"),
        "kind = \"tf\"\nnum = [0.55]\nden = [0.06, 1.0, 0.0]\ndelay = 0.005\n",
    )
    .expect("plant");
    write_fopdt(&dir);
    let text = format!(
        r#"[daemon]
state_dir = "{state}"
ipc_prefix = "{prefix}"

[[axis]]
name = "servo"
rate_hz = 1000.0
output_min = -10.0
output_max = 10.0
setpoint = 1.0

[axis.drive]
kind = "sim"
plant = "{dir}/servo10.toml"

# The relay paper's servo design, time-scaled for the 10x faster plant.
[axis.controller]
kind = "pi-lambda-d-mu"
k_prime = 14.61
x = 0.0069646
lambda1 = 0.0434783
lambda = 1.1648
lambda2 = 0.3612145
mu = 1.192

[axis.discretization]
wc_rad_s = 23.0

[axis.safety]
comm_timeout_ms = 20.0
safe_output = 0.0
max_amplitude = 2.0
max_deviation = 1.0
max_duration_s = 60.0

[axis.tuning]
method = "relay"
wc_rad_s = 23.0
pm_deg = 72.0
amplitude = 1.0

[[axis]]
name = "fast"
rate_hz = 1000.0
output_min = -5.0
output_max = 5.0
setpoint = 1.0

[axis.drive]
kind = "sim"
plant = "{dir}/fopdt.toml"

[axis.controller]
kind = "fo-pi"
kp = 0.2
ki = 10.0
lambda = 0.9

[axis.safety]
comm_timeout_ms = 20.0
safe_output = 0.0
max_amplitude = 1.0
max_deviation = 2.0
max_duration_s = 10.0

[axis.tuning]
method = "step"
wc_rad_s = 20.0
pm_deg = 60.0
amplitude = 0.5
settle_window_s = 0.5

[axis.apply]
min_pm_deg = 45.0
min_gm_db = 6.0
validation_s = 2.0
max_error = 0.3
"#,
        state = state.display(),
        dir = dir.display(),
    );
    let config = dir.join("retune.toml");
    std::fs::write(&config, text).expect("write");
    (config.to_str().expect("utf8").to_string(), prefix, state)
}

/// `dir/fopdt.toml`: 1/(0.05 s + 1) e^{-0.01 s}.
fn write_fopdt(dir: &std::path::Path) {
    std::fs::write(
        dir.join("fopdt.toml"),
        "kind = \"tf\"\nnum = [1.0]\nden = [0.05, 1.0]\ndelay = 0.01\n",
    )
    .expect("plant");
}

/// `fractune run --config CFG` with stdout and stderr captured.
fn spawn_daemon_logged(cfg: &str) -> Daemon {
    Daemon(
        Some(
            std::process::Command::new(fractune_e2e::fractune_bin())
                .args(["run", "--config", cfg, "--json"])
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("start the daemon"),
        ),
        cfg.to_string(),
    )
}

/// A running daemon (and its config file), killed if the test fails before
/// it stops it (a failed test must not leave loops running on the machine).
struct Daemon(Option<std::process::Child>, String);

/// The string value of `key = "…"` in a config's text.
fn config_value(text: &str, key: &str) -> Option<String> {
    text.lines().find_map(|l| {
        let (k, v) = l.split_once('=')?;
        (k.trim() == key).then(|| v.trim().trim_matches('"').to_string())
    })
}

/// Every `failed.json` under `dir` (the stages of failed retunes), newest last.
fn failed_reports(dir: &std::path::Path) -> Vec<(std::path::PathBuf, String)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n == "failed.json") {
                out.push((p.clone(), std::fs::read_to_string(&p).unwrap_or_default()));
            }
        }
    }
    out.sort();
    out
}

impl Daemon {
    fn id(&self) -> u32 {
        self.0.as_ref().map_or(0, std::process::Child::id)
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            // A failing test shows the axes' status while the daemon still
            // runs, and every failed retune's reason (failed.json).
            if std::thread::panicking() && !self.1.is_empty() {
                let text = std::fs::read_to_string(&self.1).unwrap_or_default();
                if let Some(prefix) = config_value(&text, "ipc_prefix") {
                    let out = fractune_e2e::run(&["ctl", "status", "--prefix", &prefix, "--json"]);
                    eprintln!(
                        "---- ctl status ----\n{}{}",
                        String::from_utf8_lossy(&out.stdout),
                        String::from_utf8_lossy(&out.stderr)
                    );
                }
                if let Some(state) = config_value(&text, "state_dir") {
                    for (path, json) in failed_reports(std::path::Path::new(&state)) {
                        eprintln!("---- {} ----\n{json}", path.display());
                    }
                }
            }
            let _ = child.kill();
            if std::thread::panicking() {
                // A failing test shows what the daemon knew: its log (every
                // retune's failure reason, faults, refusals) and its report.
                let out = child.wait_with_output();
                if let Ok(out) = out {
                    let log = String::from_utf8_lossy(&out.stderr);
                    let lines: Vec<&str> = log.lines().collect();
                    let tail = &lines[lines.len().saturating_sub(60)..];
                    eprintln!(
                        "---- the daemon's log (last {} lines) ----\n{}\n---- its stdout ----\n{}",
                        tail.len(),
                        tail.join("\n"),
                        String::from_utf8_lossy(&out.stdout)
                    );
                }
            } else {
                let _ = child.wait();
            }
        }
    }
}

/// [`spawn_daemon_logged`], returning once the daemon told systemd READY
/// (its loops run; nothing else touched the IPC before its start-up cleanup).
fn spawn_daemon_ready(cfg: &str) -> Daemon {
    use std::os::unix::net::UnixDatagram;
    let socket_path = tempdir().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).expect("bind notify socket");
    socket
        .set_read_timeout(Some(std::time::Duration::from_secs(30)))
        .expect("timeout");
    let child = std::process::Command::new(fractune_e2e::fractune_bin())
        .args(["run", "--config", cfg, "--json"])
        .env("NOTIFY_SOCKET", &socket_path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start the daemon");
    let child = Daemon(Some(child), cfg.to_string());
    let mut buf = [0u8; 256];
    let n = socket.recv(&mut buf).expect("READY within 30 s");
    assert_eq!(&buf[..n], b"READY=1");
    child
}

fn axis_status(prefix: &str, axis: &str) -> Value {
    run_json(&["ctl", "status", axis, "--prefix", prefix, "--json"])["axes"][0].clone()
}

fn stop(mut daemon: Daemon, signal: &str) -> (std::process::ExitStatus, String) {
    let status = std::process::Command::new("kill")
        .args([signal, &daemon.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let out = daemon
        .0
        .take()
        .expect("running")
        .wait_with_output()
        .expect("exit");
    (
        out.status,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Waits (up to `secs`) until `cond` holds on the axis's status.
fn wait_status(prefix: &str, axis: &str, secs: f64, cond: impl Fn(&Value) -> bool) -> Value {
    let start = std::time::Instant::now();
    loop {
        // A daemon still starting (restoring and checking its stored state on
        // a loaded machine) does not answer yet: that is waited for too.
        let out = run(&["ctl", "status", axis, "--prefix", prefix, "--json"]);
        let s = if out.status.success() {
            serde_json::from_slice::<Value>(&out.stdout)
                .map_or(Value::Null, |v| v["axes"][0].clone())
        } else {
            Value::Null
        };
        if !s.is_null() && cond(&s) {
            return s;
        }
        assert!(
            start.elapsed().as_secs_f64() < secs,
            "condition not met within {secs} s: {s} {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// The daemon says the loop is settled (an experiment may start) and it sits
/// at its setpoint.
fn settled(s: &Value) -> bool {
    s["settled"] == true && (f(s, "setpoint") - f(s, "measurement")).abs() < 0.01
}

#[test]
fn retune_step_stage_apply_validate_rollback_restart() {
    let (cfg, prefix, state) = retune_config("step");
    let daemon = spawn_daemon_logged(&cfg);
    let before = wait_status(&prefix, "fast", 10.0, settled);
    assert_eq!(before["retune"], "idle");
    // A second daemon on the same state dir and prefix is refused.
    let out = run(&["run", "--config", &cfg, "--duration", "1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(err.contains("in use by another fractune daemon"), "{err}");
    // ... without printing the banner of a daemon that never ran (issue #14).
    assert!(
        out.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert_eq!(f(&before, "active_id"), 0.0);
    // Rejected requests get a clear error and change nothing.
    let (code, err) = run_err(&["ctl", "tune", "nosuch", "--prefix", &prefix]);
    assert_eq!(code, 1);
    assert!(err.contains("unknown axis `nosuch`"), "{err}");
    let (_, err) = run_err(&[
        "ctl",
        "tune",
        "fast",
        "--amplitude",
        "3",
        "--prefix",
        &prefix,
    ]);
    assert!(
        err.contains("amplitude 3 is above the envelope") && err.contains("max_amplitude 1"),
        "{err}"
    );
    let (_, err) = run_err(&["ctl", "apply", "fast", "--prefix", &prefix]);
    assert!(err.contains("nothing is staged"), "{err}");
    let same = axis_status(&prefix, "fast");
    assert_eq!(same["retune"], "idle");
    assert_eq!(f(&same, "stage_id"), 0.0);
    assert_eq!(f(&same, "setpoint"), 1.0);
    assert!(
        !state.join("axes/fast/stages").exists(),
        "no stage was made"
    );

    // Tune: a step test about the operating point, identified and designed.
    let staged = run_json(&[
        "ctl", "tune", "fast", "--method", "step", "--wait", "--json", "--prefix", &prefix,
    ]);
    assert_eq!(staged["retune"], "staged", "{staged}");
    assert_eq!(staged["gate_passed"], true, "{staged}");
    assert!((f(&staged, "staged_pm_deg") - 60.0).abs() < 1.0, "{staged}");
    let id = f(&staged, "stage_id");
    let dir = std::path::PathBuf::from(staged["report_dir"].as_str().expect("report dir"));
    for file in ["report.json", "experiment.csv", "experiment.svg"] {
        assert!(dir.join(file).exists(), "{file} in {}", dir.display());
    }
    let report = run_json(&["ctl", "report", "fast", "--json", "--prefix", &prefix]);
    assert_eq!(report["status"], "staged");
    assert_eq!(report["gate"]["passed"], true);
    assert_eq!(report["gate"]["basis"], "identified model");
    // The model identified from the live loop's record is the plant.
    let model = &report["experiment"]["estimates"]["model"];
    assert_eq!(model["kind"], "fopdt", "{model}");
    assert!(rel(f(model, "k"), 1.0) < 0.03, "{model}");
    assert!(rel(f(model, "tau"), 0.05) < 0.1, "{model}");
    assert!((f(model, "delay") - 0.01).abs() < 0.003, "{model}");
    let samples = std::fs::read_to_string(dir.join("experiment.csv")).expect("csv");
    assert!(samples.lines().count() > 1000);

    // Apply: bumpless, then the validation window passes.
    let watch = std::process::Command::new(fractune_e2e::fractune_bin())
        .args([
            "ctl", "watch", "fast", "--json", "--count", "3000", "--prefix", &prefix,
        ])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("watch");
    std::thread::sleep(std::time::Duration::from_millis(300));
    let applied = run_json(&["ctl", "apply", "fast", "--json", "--prefix", &prefix]);
    assert_eq!(f(&applied, "active_id"), id, "{applied}");
    let samples = watch.wait_with_output().expect("watch ends");
    let rows: Vec<Value> = String::from_utf8_lossy(&samples.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("sample"))
        .collect();
    let warm = rows
        .iter()
        .position(|r| f(r, "flags") as u32 & 4 != 0)
        .expect("the warm-up shows in the flags");
    let worst_step = rows[warm..]
        .windows(2)
        .map(|w| (f(&w[1], "output") - f(&w[0], "output")).abs())
        .fold(0.0, f64::max);
    assert!(
        worst_step < 0.05,
        "output jumped by {worst_step} around the swap"
    );
    let validated = wait_status(&prefix, "fast", 6.0, |s| s["validating"] == false);
    assert_eq!(f(&validated, "active_id"), id);
    assert_eq!(validated["can_roll_back"], true);
    let applied_file: Value = serde_json::from_str(
        &std::fs::read_to_string(state.join("axes/fast/applied.json")).expect("applied.json"),
    )
    .expect("json");
    assert_eq!(applied_file["id"].as_f64(), Some(id));
    assert_eq!(applied_file["event"], "apply");

    // A second design, applied, then upset during validation: rolled back.
    wait_status(&prefix, "fast", 5.0, settled);
    let second = run_json(&[
        "ctl", "tune", "fast", "--wait", "--json", "--prefix", &prefix,
    ]);
    assert_eq!(second["retune"], "staged", "{second}");
    let id2 = f(&second, "stage_id");
    run_json(&["ctl", "apply", "fast", "--json", "--prefix", &prefix]);
    run_json(&[
        "ctl", "setpoint", "fast", "2", "--json", "--prefix", &prefix,
    ]);
    let back = wait_status(&prefix, "fast", 5.0, |s| f(s, "active_id") == id);
    assert_eq!(back["can_roll_back"], false);
    assert!(id2 > id);
    let applied_file: Value = serde_json::from_str(
        &std::fs::read_to_string(state.join("axes/fast/applied.json")).expect("applied.json"),
    )
    .expect("json");
    assert_eq!(applied_file["event"], "validation-rollback");
    let (_, err) = run_err(&["ctl", "rollback", "fast", "--prefix", &prefix]);
    assert!(err.contains("no previous controller"), "{err}");
    // The sine test → FO-KC path in the daemon too (one point: the gate
    // completes it on the simulated drive's plant).
    run_json(&[
        "ctl", "setpoint", "fast", "1", "--json", "--prefix", &prefix,
    ]);
    let sine = run_json(&[
        "ctl",
        "tune",
        "fast",
        "--method",
        "sine",
        "--wc",
        "20",
        "--pm",
        "60",
        "--amplitude",
        "0.3",
        "--wait",
        "--json",
        "--prefix",
        &prefix,
    ]);
    assert_eq!(sine["retune"], "staged", "{sine}");
    assert!((f(&sine, "staged_pm_deg") - 60.0).abs() < 0.5, "{sine}");
    assert_eq!(sine["gate_passed"], true, "{sine}");

    // SIGTERM: a clean exit; the restart loads the applied controller.
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success(), "SIGTERM exits 0");
    let daemon = spawn_daemon_logged(&cfg);
    let restarted = wait_status(&prefix, "fast", 5.0, |s| f(s, "ticks") > 100.0);
    assert_eq!(f(&restarted, "active_id"), id, "{restarted}");
    // A corrupt applied.json: reported, kept aside, the last good one used.
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success());
    std::fs::write(state.join("axes/fast/applied.json"), "{\"id\": 9, trunc").expect("corrupt");
    let daemon = spawn_daemon_logged(&cfg);
    let again = wait_status(&prefix, "fast", 5.0, |s| f(s, "ticks") > 100.0);
    assert_eq!(f(&again, "active_id"), id, "{again}");
    let (status, log) = stop(daemon, "-TERM");
    assert!(status.success());
    assert!(
        log.contains("applied.json is corrupt") && log.contains("using the last good one"),
        "{log}"
    );
    let kept = std::fs::read_dir(state.join("axes/fast"))
        .expect("dir")
        .flatten()
        .any(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with("applied.json.corrupt-")
        });
    assert!(kept, "the corrupt file is kept");
}

#[test]
fn retune_relay_on_the_servo_abort_and_kill_9() {
    let (cfg, prefix, state) = retune_config("relay");
    let daemon = spawn_daemon_logged(&cfg);
    wait_status(&prefix, "servo", 10.0, settled);
    let staged = run_json(&[
        "ctl", "tune", "servo", "--method", "relay", "--wc", "23", "--pm", "72", "--wait",
        "--json", "--prefix", &prefix,
    ]);
    assert_eq!(staged["retune"], "staged", "{staged}");
    assert!((f(&staged, "staged_pm_deg") - 72.0).abs() < 0.5, "{staged}");
    assert!(f(&staged, "staged_gm_db") > 6.0, "{staged}");
    assert_eq!(staged["gate_passed"], true);
    let id = f(&staged, "stage_id");
    let report = run_json(&["ctl", "report", "servo", "--json", "--prefix", &prefix]);
    // On the simulated drive's plant the design meets its spec.
    let pm = f(&report["verified"], "phase_margin_deg");
    assert!((pm - 72.0).abs() < 3.0, "verified PM {pm}");
    // The relay delays by whole samples (a 273-sample cycle here): the search
    // ends within 0.5 % of ωc or, once its bracket is below a sample, at the
    // nearest test within 4 % (G(jωc) is then interpolated to ωc).
    let omega = f(&report["experiment"]["estimates"], "omega");
    assert!((omega - 23.0).abs() < 0.04 * 23.0, "relay hit ω = {omega}");
    let applied = run_json(&["ctl", "apply", "servo", "--json", "--prefix", &prefix]);
    assert_eq!(f(&applied, "active_id"), id);

    // Abort: the controller is back at once, the retune is failed and recorded.
    // The settled flag can drop between a status and the request (the loop
    // is still absorbing the apply): ask again until the daemon takes it.
    let started = {
        let start = std::time::Instant::now();
        loop {
            wait_status(&prefix, "servo", 10.0, settled);
            let out = fractune_e2e::run(&["ctl", "tune", "servo", "--json", "--prefix", &prefix]);
            let err = String::from_utf8_lossy(&out.stderr).into_owned();
            if out.status.success() {
                break serde_json::from_slice::<Value>(&out.stdout).expect("JSON");
            }
            assert!(
                err.contains("not settled") && start.elapsed().as_secs() < 20,
                "{err}"
            );
        }
    };
    assert_eq!(started["retune"], "running", "{started}");
    let id2 = f(&started, "stage_id");
    // Issue #13: the status shows where the experiment is: its stage, test
    // k of n, elapsed of planned.
    let running = wait_status(&prefix, "servo", 3.0, |s| {
        s["mode"] == "experiment" && s["experiment"].is_object()
    });
    let x = &running["experiment"];
    assert_eq!(x["stage"], "relay-search", "{running}");
    assert_eq!(x["total"], 12, "{running}");
    assert!(
        x["text"]
            .as_str()
            .is_some_and(|t| t.starts_with("relay search, test ")),
        "{running}"
    );
    assert!(
        f(&running, "planned_s") > f(&running, "elapsed_s"),
        "{running}"
    );
    let (_, err) = run_err(&["ctl", "setpoint", "servo", "0.5", "--prefix", &prefix]);
    assert!(err.contains("an experiment runs"), "{err}");
    run_json(&["ctl", "abort", "servo", "--json", "--prefix", &prefix]);
    let after = wait_status(&prefix, "servo", 2.0, |s| s["mode"] == "controller");
    assert_eq!(after["retune"], "failed");
    assert!(
        after["message"]
            .as_str()
            .expect("message")
            .contains("aborted on request"),
        "{after}"
    );
    assert_eq!(f(&after, "active_id"), id);
    assert!(
        state
            .join(format!("axes/servo/stages/{id2}/failed.json"))
            .exists()
    );

    // kill -9, twice: each restart finds the dead daemon's IPC gone (it
    // refuses to start while another server holds the prefix), serves control
    // and telemetry, and reloads the applied controller.
    let (status, _) = stop(daemon, "-KILL");
    assert!(!status.success());
    let daemon = spawn_daemon_ready(&cfg);
    let (status, _) = stop(daemon, "-KILL");
    assert!(!status.success());
    let daemon = spawn_daemon_ready(&cfg);
    let back = wait_status(&prefix, "servo", 5.0, |s| f(s, "ticks") > 100.0);
    assert_eq!(f(&back, "active_id"), id);
    let out = fractune_e2e::run(&[
        "ctl", "watch", "servo", "--json", "--count", "50", "--prefix", &prefix,
    ]);
    let (status, log) = stop(daemon, "-TERM");
    assert!(
        out.status.success(),
        "telemetry after kill -9: {}\ndaemon: {log}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(status.success());
}

/// Whether `python3` can import the iceoryx2 package; without it the Python
/// client test is skipped with a notice, unless `FRACTUNE_REQUIRE_PYTHON=1`
/// (set by `.ci/run`, which installs `iceoryx2==0.10.0`) makes it fail.
fn python_with_iceoryx2() -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import iceoryx2"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var("FRACTUNE_REQUIRE_PYTHON").as_deref() != Ok("1"),
            "python3 with iceoryx2 is required: pip install iceoryx2==0.10.0"
        );
        fractune_e2e::skip(
            "python3 cannot import iceoryx2",
            "pip install iceoryx2==0.10.0",
        );
    } else {
        fractune_e2e::ran();
    }
    ok
}

#[test]
fn python_client_reads_telemetry_and_requests_a_retune() {
    if !python_with_iceoryx2() {
        return;
    }
    let (cfg, prefix, _) = retune_config("py");
    let daemon = spawn_daemon_logged(&cfg);
    wait_status(&prefix, "fast", 10.0, settled);
    let client = workspace_root().join("tests/python/fractune_client.py");
    let out = std::process::Command::new("python3")
        .arg(&client)
        .args(["--prefix", &prefix, "--axis", "fast", "--samples", "2000"])
        .args(["--tune", "step", "--timeout", "60", "--json"])
        .output()
        .expect("python3");
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success());
    assert!(
        out.status.success(),
        "client failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let t = &v["telemetry"];
    assert_eq!(f(t, "samples"), 2000.0);
    assert_eq!(
        f(t, "lost"),
        0.0,
        "a 1 kHz Python reader loses nothing: {t}"
    );
    assert!(f(t, "mean_abs_error") < 0.05, "{t}");
    let tune = &v["tune"];
    assert_eq!(tune["retune"], "staged", "{tune}");
    assert_eq!(tune["gate_passed"], true, "{tune}");
    assert!((f(tune, "staged_pm_deg") - 60.0).abs() < 1.0, "{tune}");
    let woken: Vec<f64> = tune["events"]
        .as_array()
        .expect("events")
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    assert!(woken.contains(&1.0), "woken by the STAGED event: {tune}");
}

#[test]
fn safe_state_on_stale_feedback_and_drive_fault_then_rearm() {
    let dir = tempdir();
    let prefix = format!("fractune-e2e-safe-{}", std::process::id());
    write_fopdt(&dir);
    let axis = |name: &str, drive_extra: &str, rearm: bool| {
        format!(
            r#"
[[axis]]
name = "{name}"
rate_hz = 1000.0
output_min = -5.0
output_max = 5.0
setpoint = 1.0

[axis.drive]
kind = "sim"
plant = "{dir}/fopdt.toml"
{drive_extra}

[axis.controller]
kind = "fo-pi"
kp = 0.44
ki = 43.7
lambda = 0.906

[axis.safety]
comm_timeout_ms = 20.0
safe_output = 0.25
max_amplitude = 1.0
max_deviation = 2.0
max_duration_s = 10.0
auto_rearm = {rearm}
"#,
            dir = dir.display()
        )
    };
    let text = format!(
        "[daemon]\nstate_dir = \"{}\"\nipc_prefix = \"{prefix}\"\n{}{}",
        dir.join("state").display(),
        axis("drop", "dropout_s = [2.0, 0.5]", false),
        axis("flt", "fault_s = [4.5, 0.5]", true),
    );
    let cfg = dir.join("safe.toml");
    std::fs::write(&cfg, text).expect("config");
    let cfg = cfg.to_str().expect("utf8").to_string();
    let daemon = spawn_daemon_ready(&cfg);
    let watch = |axis: &str, count: u32| {
        std::process::Command::new(fractune_e2e::fractune_bin())
            .args(["ctl", "watch", axis, "--json", "--prefix", &prefix])
            .args(["--count", &count.to_string()])
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("watch")
    };
    // Both watchers from the start (a watcher started after the first ended
    // can begin past the fault on a loaded machine); each samples the whole
    // window it needs, and a sample lost to a busy watcher is only missing.
    let drop_watch = watch("drop", 3500);
    let flt_watch = watch("flt", 6000);
    let rows = |child: std::process::Child| -> Vec<Value> {
        let out = child.wait_with_output().expect("watch ends");
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).expect("sample"))
            .collect()
    };
    let drop_rows = rows(drop_watch);
    let flt_rows = rows(flt_watch);
    // Stale feedback from t = 2.0 s: the safe output within the 20 ms timeout.
    // Every sample seen (a busy watcher may miss some) agrees: controller up
    // to tick 2018, safe from tick 2025 on (the timeout ends at 2020-2021).
    let mode_of = |rows: &[Value], lo: f64, hi: f64| -> Vec<f64> {
        rows.iter()
            .filter(|r| (lo..=hi).contains(&f(r, "tick")))
            .map(|r| f(r, "mode"))
            .collect()
    };
    let before = mode_of(&drop_rows, 0.0, 2018.0);
    let during = mode_of(&drop_rows, 2025.0, 3500.0);
    assert!(
        !before.is_empty() && !during.is_empty(),
        "samples on both sides"
    );
    assert!(
        before.iter().all(|&m| m == 0.0),
        "controller before the timeout"
    );
    assert!(during.iter().all(|&m| m == 2.0), "safe from the timeout on");
    assert!(
        drop_rows
            .iter()
            .filter(|r| f(r, "mode") == 2.0)
            .all(|r| f(r, "output") == 0.25),
        "the safe output throughout"
    );
    // Without auto_rearm it stays safe after the dropout ends, until re-armed.
    let still = axis_status(&prefix, "drop");
    assert_eq!(still["mode"], "safe", "{still}");
    assert!(
        still["message"]
            .as_str()
            .expect("message")
            .contains("no fresh feedback"),
        "{still}"
    );
    let (_, err) = run_err(&["ctl", "tune", "drop", "--prefix", &prefix]);
    assert!(err.contains("not running its controller"), "{err}");
    run_json(&["ctl", "rearm", "drop", "--json", "--prefix", &prefix]);
    let back = wait_status(&prefix, "drop", 3.0, |s| s["mode"] == "controller");
    assert!(f(&back, "ticks") > 3500.0);
    let (_, err) = run_err(&["ctl", "rearm", "drop", "--prefix", &prefix]);
    assert!(err.contains("not in its safe state"), "{err}");
    // A drive fault from 4.5 s to 5.0 s with auto_rearm: safe at once, then back.
    let ahead = mode_of(&flt_rows, 0.0, 4499.0);
    let faulted = mode_of(&flt_rows, 4503.0, 4998.0);
    let after = mode_of(&flt_rows, 5004.0, 9000.0);
    assert!(
        !faulted.is_empty() && !after.is_empty(),
        "the fault is seen: {} rows, ticks {:?}..{:?}",
        flt_rows.len(),
        flt_rows.first().map(|r| f(r, "tick")),
        flt_rows.last().map(|r| f(r, "tick"))
    );
    assert!(
        ahead.iter().all(|&m| m == 0.0),
        "controller before the fault"
    );
    assert!(faulted.iter().all(|&m| m == 2.0), "safe during the fault");
    assert!(
        after.iter().all(|&m| m == 0.0),
        "re-armed by itself after it"
    );
    let (status, _) = stop(daemon, "-TERM");
    assert!(status.success());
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
            "misses the controller by 100 %",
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
