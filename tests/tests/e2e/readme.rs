//! The README's command blocks run as written, and every figure a comment
//! quotes is in the output of the commands it describes.

use fractune_e2e::{fractune_bin, workspace_root};
use std::path::Path;
use std::process::Command;

/// A ```sh block of the README: its first line number and its commands,
/// each with the comment lines right above it (empty when it continues a
/// group).
struct Block {
    line: usize,
    groups: Vec<Group>,
}

/// Commands under one comment.
struct Group {
    comment: String,
    commands: Vec<String>,
}

fn blocks(readme: &str) -> Vec<Block> {
    let mut out = Vec::new();
    let mut lines = readme.lines().enumerate();
    while let Some((i, l)) = lines.next() {
        if l.trim() != "```sh" {
            continue;
        }
        let mut block = Block {
            line: i + 1,
            groups: Vec::new(),
        };
        let mut comment = String::new();
        let mut pending = String::new();
        for (_, l) in lines.by_ref() {
            let t = l.trim();
            if t == "```" {
                break;
            }
            if let Some(c) = t.strip_prefix('#') {
                comment.push_str(c);
                comment.push(' ');
                continue;
            }
            if t.is_empty() {
                continue;
            }
            if let Some(part) = t.strip_suffix('\\') {
                pending.push_str(part);
                continue;
            }
            pending.push_str(t);
            let command = std::mem::take(&mut pending);
            if !comment.is_empty() || block.groups.is_empty() {
                block.groups.push(Group {
                    comment: std::mem::take(&mut comment),
                    commands: Vec::new(),
                });
            }
            block
                .groups
                .last_mut()
                .expect("a group")
                .commands
                .push(command);
        }
        out.push(block);
    }
    out
}

/// Numbers in text: `28.71`, `-0.8562`, `3.9643e-4`.
fn numbers(text: &str) -> Vec<(String, f64)> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let start = i;
        if b[i] == b'-' && i + 1 < b.len() && b[i + 1].is_ascii_digit() {
            i += 1;
        }
        if i < b.len()
            && b[i].is_ascii_digit()
            && (start == 0 || !b[start - 1].is_ascii_alphanumeric())
        {
            while i < b.len() && (b[i].is_ascii_digit() || b[i] == b'.') {
                i += 1;
            }
            if i + 1 < b.len() && (b[i] == b'e' || b[i] == b'E') {
                let mut j = i + 1;
                if b[j] == b'-' || b[j] == b'+' {
                    j += 1;
                }
                if j < b.len() && b[j].is_ascii_digit() {
                    while j < b.len() && b[j].is_ascii_digit() {
                        j += 1;
                    }
                    i = j;
                }
            }
            let s = text[start..i].trim_end_matches('.').to_string();
            if let Ok(v) = s.parse::<f64>() {
                out.push((s, v));
            }
        } else {
            i = start + 1;
        }
    }
    out
}

/// The figures a comment quotes: its numbers with a decimal point.
fn figures(comment: &str) -> Vec<(String, usize)> {
    numbers(comment)
        .into_iter()
        .filter_map(|(s, _)| {
            let (_, decimals) = s.split_once('.')?;
            (!s.contains(['e', 'E'])).then(|| (s.clone(), decimals.len()))
        })
        .collect()
}

fn quoted_in(figure: &str, decimals: usize, output: &str) -> bool {
    numbers(output)
        .iter()
        .any(|(_, v)| format!("{v:.decimals$}") == figure || format!("{:.decimals$}", -v) == figure)
}

/// Runs one README command in `dir` with `fractune` meaning the binary
/// under test (the README's alias builds the same binary in release).
fn run_command(command: &str, dir: &Path) -> (bool, String) {
    let script = format!("fractune() {{ \"$FRACTUNE\" \"$@\"; }}\n{command}\n");
    let out = Command::new("sh")
        .arg("-c")
        .arg(script)
        .env("FRACTUNE", fractune_bin())
        .current_dir(dir)
        .output()
        .expect("spawn sh");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// Blocks that need a running daemon (or the toolchain itself): each names
/// the end-to-end tests that run the same commands.
const NOT_OFFLINE: &[(&str, &str)] = &[
    (
        "cargo run --release",
        "the set-up block: .ci/run runs its test command; sd_notify_ready_watchdog_and_a_clean_sigterm runs the daemon on the default config",
    ),
    (
        "configs/debian/build",
        "tests/systemd/run (in .ci/run): the package built, installed and run under systemd as PID 1",
    ),
    (
        "fractune ctl status",
        "ctl_status_and_setpoint_over_the_control_service, ctl_watch_receives_every_tick_over_iceoryx2",
    ),
    (
        "fractune sim-drive --plant servo --modbus-tcp",
        "drives::modbus_tcp_drive_relay_tune_and_drive_loss (configs/modbus-tcp.toml against sim-drive)",
    ),
    (
        "fractune sim-drive --plant arm2",
        "arm::the_arm_over_modbus_tcp_as_two_units_holds_and_retunes_joint_1_while_joint_2_sways, arm::vcan_the_arm_as_two_cia402_nodes_holds_and_retunes_joint_1_while_joint_2_sways",
    ),
    (
        "fractune run --config configs/arm.toml",
        "arm::both_joints_of_the_live_arm_track_the_papers_move_under_load_and_the_pid_run_matches_offline, arm::a_client_that_drops_delays_and_garbles_samples_is_counted_by_rule_and_the_stopped_stream_holds, arm::a_retune_of_joint_1_while_joint_2_follows_a_trajectory_completes_and_the_apply_validates",
    ),
    (
        "fractune ctl tune servo",
        "live::live_retunes_on_both_axes_under_load_are_bumpless_and_validated",
    ),
    (
        "curl -s 127.0.0.1:9464/metrics",
        "fleet::prometheus_scrapes_both_axes_under_load_and_agrees_with_ctl_status, fleet::the_shipped_prometheus_config_and_rules_pass_promtool, fleet::under_systemd_the_logs_are_journal_entries_with_axis_and_event_fields, fleet::a_retune_leaves_one_page_that_chromium_shows_with_the_measured_step",
    ),
];

#[test]
fn readme_commands_run_as_written_and_print_the_figures_they_quote() {
    let root = workspace_root();
    let readme = std::fs::read_to_string(root.join("README.md")).expect("README.md");
    let dir = std::env::temp_dir().join(format!("fractune-readme-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    std::os::unix::fs::symlink(root.join("configs"), dir.join("configs")).expect("symlink");
    let mut failures = Vec::new();
    let mut ran = 0;
    for block in blocks(&readme) {
        let first = block
            .groups
            .iter()
            .flat_map(|g| &g.commands)
            .find(|c| !c.starts_with("alias "))
            .cloned()
            .unwrap_or_default();
        if let Some((_, covered)) = NOT_OFFLINE.iter().find(|(p, _)| first.starts_with(p)) {
            eprintln!(
                "README.md:{}: `{first}` needs a daemon: {covered}",
                block.line
            );
            continue;
        }
        for group in &block.groups {
            let mut output = String::new();
            for command in &group.commands {
                if command.starts_with("alias fractune=") {
                    continue;
                }
                assert!(
                    command.starts_with("fractune "),
                    "README.md:{}: `{command}` is neither a fractune command nor a known daemon block",
                    block.line
                );
                let (ok, text) = run_command(command, &dir);
                ran += 1;
                if !ok {
                    failures.push(format!(
                        "README.md:{}: `{command}` failed: {text}",
                        block.line
                    ));
                }
                output.push_str(&text);
            }
            for (figure, decimals) in figures(&group.comment) {
                if !quoted_in(&figure, decimals, &output) {
                    failures.push(format!(
                        "README.md:{}: the comment quotes {figure}, not in the output of {:?}",
                        block.line, group.commands
                    ));
                }
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    assert!(ran >= 19, "only {ran} README commands ran");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn the_optimize_table_is_what_the_binary_prints() {
    let readme = std::fs::read_to_string(workspace_root().join("README.md")).expect("README.md");
    let start = readme
        .find("| mean squared tracking error (m²) |")
        .expect("the optimize table");
    let rows: Vec<Vec<String>> = readme[start..]
        .lines()
        .take_while(|l| l.starts_with('|'))
        .skip(2)
        .map(|l| l.split('|').map(|c| c.trim().to_string()).collect())
        .collect();
    let cell = |row: &str, col: usize| -> String {
        rows.iter()
            .find(|r| r[1] == row)
            .unwrap_or_else(|| panic!("row {row}"))[col]
            .clone()
    };
    let v = fractune_e2e::run_json(&["optimize", "robot2link", "--seed", "1", "--json"]);
    for (col, key) in [(2, "pid"), (3, "fopid_two_zone"), (4, "fopid_three_zone")] {
        let r = &v[key];
        for (row, field) in [("x", "mse_x"), ("y", "mse_y")] {
            let quoted: f64 = cell(row, col).parse().expect("a number");
            let printed = r[field]
                .as_f64()
                .unwrap_or_else(|| panic!("{key}.{field} in {r}"));
            assert!(
                ((quoted - printed) / printed).abs() < 0.006,
                "README {row} of {key}: {quoted}, the binary prints {printed}"
            );
        }
    }
}

#[test]
fn a_quoted_figure_must_be_in_the_output_at_its_precision() {
    let quoted = figures(" AFOPI on the VTOL model (eq. 36): λ* = 0.932, GM = 6.70 dB");
    assert_eq!(quoted, [("0.932".to_string(), 3), ("6.70".to_string(), 2)]);
    assert!(quoted_in("6.70", 2, "  gain_margin_db = 6.69848"));
    assert!(!quoted_in("6.71", 2, "  gain_margin_db = 6.69848"));
    assert!(quoted_in(
        "-0.856",
        3,
        "C(s) = 28.709939 (1 + 6.438379 s^-0.8562)"
    ));
    assert!(quoted_in("0.0004", 4, "MSE 3.9643e-4"));
}
