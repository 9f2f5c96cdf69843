//! The Debian package as built (configs/debian/build): its files, its
//! conffile, its units' exposure, its man pages. Installing and running it
//! under systemd is tests/systemd/run (in .ci/run).

use super::*;

fn have(tool: &str) -> bool {
    std::process::Command::new("sh")
        .args(["-c", &format!("command -v {tool}")])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// `systemd-analyze security --offline` of one unit file: its exposure.
fn exposure(unit: &std::path::Path) -> f64 {
    let out = std::process::Command::new("systemd-analyze")
        .args(["security", "--offline=true"])
        .arg(unit)
        .output()
        .expect("systemd-analyze");
    let text = String::from_utf8_lossy(&out.stdout);
    text.lines()
        .find_map(|l| l.split("Overall exposure level for ").nth(1))
        .and_then(|rest| rest.split(": ").nth(1))
        .and_then(|n| n.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no exposure for {}: {text}", unit.display()))
}

#[test]
fn the_package_holds_what_a_cell_controller_needs_and_its_units_are_locked_down() {
    if !have("dpkg-deb") || !have("systemd-analyze") {
        skip(
            "needs dpkg-deb and systemd-analyze",
            "apt-get install -y --no-install-recommends dpkg systemd",
        );
        return;
    }
    ran();
    let dir = tempdir();
    let out = std::process::Command::new(workspace_root().join("configs/debian/build"))
        .args(["--binary", fractune_bin().to_str().expect("utf8")])
        .args(["--version", "9.8.7", "--out"])
        .arg(&dir)
        .output()
        .expect("build");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let deb = String::from_utf8_lossy(&out.stdout).trim().to_string();
    assert!(
        deb.ends_with("fractune_9.8.7_amd64.deb") || deb.contains("fractune_9.8.7_"),
        "{deb}"
    );
    let field = |name: &str| {
        let o = std::process::Command::new("dpkg-deb")
            .args(["-f", &deb, name])
            .output()
            .expect("dpkg-deb");
        String::from_utf8_lossy(&o.stdout).trim().to_string()
    };
    assert_eq!(field("Package"), "fractune");
    assert_eq!(field("Version"), "9.8.7");
    assert!(
        field("Depends").contains("libc6 (>= 2."),
        "{}",
        field("Depends")
    );
    let root = dir.join("root");
    let x = std::process::Command::new("dpkg-deb")
        .arg("-R")
        .arg(&deb)
        .arg(&root)
        .status()
        .expect("dpkg-deb -R");
    assert!(x.success());
    for path in [
        "usr/bin/fractune",
        "lib/systemd/system/fractune.service",
        "lib/systemd/system/fractune-ctl.socket",
        "lib/systemd/system/fractune-ctl@.service",
        "usr/lib/sysusers.d/fractune.conf",
        "etc/fractune/fractune.toml",
        "usr/share/fractune/prometheus/prometheus.yml",
        "usr/share/fractune/prometheus/rules.yml",
        "usr/share/fractune/modbus-rtu.conf",
        "usr/share/man/man1/fractune.1.gz",
        "usr/share/man/man1/fractune-ctl.1.gz",
        "usr/share/bash-completion/completions/fractune",
        "usr/share/zsh/vendor-completions/_fractune",
        "usr/share/fish/vendor_completions.d/fractune.fish",
        "DEBIAN/postinst",
        "DEBIAN/prerm",
        "DEBIAN/postrm",
    ] {
        assert!(root.join(path).exists(), "{path} missing from the package");
    }
    let conffiles = std::fs::read_to_string(root.join("DEBIAN/conffiles")).expect("conffiles");
    assert_eq!(conffiles.trim(), "/etc/fractune/fractune.toml");
    // The conffile is the simulator config, where the unit keeps its state.
    let conf = root.join("etc/fractune/fractune.toml");
    let text = std::fs::read_to_string(&conf).expect("conffile");
    assert!(text.contains("state_dir = \"/var/lib/fractune\""), "{text}");
    assert!(
        text.contains("\nmetrics_listen = \"127.0.0.1:9464\""),
        "{text}"
    );
    let check = run(&["check-config", conf.to_str().expect("utf8")]);
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    // One man page per subcommand `fractune --help` lists, named as man finds them.
    let help = String::from_utf8_lossy(&run(&["--help"]).stdout).into_owned();
    let commands: Vec<&str> = help
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .collect();
    assert!(commands.len() > 10, "{help}");
    let man1 = root.join("usr/share/man/man1");
    for c in &commands {
        assert!(
            man1.join(format!("fractune-{c}.1.gz")).exists(),
            "no page for {c}"
        );
    }
    let pages = std::fs::read_dir(&man1).expect("man1").count();
    assert_eq!(
        pages,
        commands.len() + 1,
        "fractune.1 and one page per subcommand"
    );
    let bash = std::fs::read_to_string(root.join("usr/share/bash-completion/completions/fractune"))
        .expect("bash completion");
    for word in ["check-config", "ctl", "rollback", "--socket"] {
        assert!(bash.contains(word), "the bash completion knows {word}");
    }
    // The units as installed: unprivileged and locked down (≤ 2.0, asserted
    // again on the installed unit under systemd by tests/systemd/check).
    let unit =
        std::fs::read_to_string(root.join("lib/systemd/system/fractune.service")).expect("unit");
    for line in [
        "User=fractune",
        "NoNewPrivileges=yes",
        "CapabilityBoundingSet=\n",
        "ExecStart=/usr/bin/fractune run",
    ] {
        assert!(unit.contains(line), "the unit has {line:?}");
    }
    let daemon = exposure(&root.join("lib/systemd/system/fractune.service"));
    assert!(daemon <= 2.0, "fractune.service exposure {daemon}");
    let instance = dir.join("fractune-ctl@1.service");
    std::fs::copy(
        root.join("lib/systemd/system/fractune-ctl@.service"),
        &instance,
    )
    .expect("copy");
    let gateway = exposure(&instance);
    assert!(gateway <= 2.0, "fractune-ctl@.service exposure {gateway}");
    let socket = std::fs::read_to_string(root.join("lib/systemd/system/fractune-ctl.socket"))
        .expect("socket");
    for line in ["SocketGroup=fractune", "SocketMode=0660", "Accept=yes"] {
        assert!(socket.contains(line), "the socket has {line}");
    }
}
