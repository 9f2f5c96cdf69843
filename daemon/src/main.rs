//! The `fractune` binary: the daemon, its client and the offline tools.

use fractune_daemon::cli;

use clap::error::ErrorKind;
use clap::{CommandFactory, FromArgMatches};
use std::process::ExitCode;

/// Every (sub)command takes negative numbers as values (`--ts -1` is a
/// range error, not "unexpected argument '-1'").
fn negative_numbers(cmd: clap::Command) -> clap::Command {
    cmd.allow_negative_numbers(true)
        .mut_subcommands(negative_numbers)
}

/// The offline tools and the client end quietly on a closed pipe (`… | head`)
/// like any Unix filter, and a failed write to stdout (`> /dev/full`) is one
/// line of error, not a panic. The daemon (`run`, `sim-drive`) keeps SIGPIPE
/// ignored: a drive's socket closing must never kill it; so does `gateway`,
/// which stops its ctl when the client leaves.
fn quiet_output_errors(daemon: bool) {
    if !daemon {
        // SAFETY: called first thing in main, before any thread exists;
        // setting a signal's disposition to its default touches no Rust
        // memory, and SIG_DFL for SIGPIPE installs no handler that could run
        // code in signal context.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let text = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if let Some(reason) = text.strip_prefix("failed printing to stdout: ") {
            eprintln!("error: cannot write to standard output: {reason}");
            std::process::exit(1);
        }
        default(info);
    }));
}

fn main() -> ExitCode {
    let daemon = matches!(
        std::env::args().nth(1).as_deref(),
        None | Some("run" | "sim-drive" | "gateway")
    );
    quiet_output_errors(daemon);
    let parsed = negative_numbers(cli::Cli::command())
        .try_get_matches()
        .and_then(|m| cli::Cli::from_arg_matches(&m));
    let cli = match parsed {
        Ok(c) => c,
        Err(e) => {
            return match e.kind() {
                ErrorKind::DisplayHelp
                | ErrorKind::DisplayVersion
                | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
                    let _ = e.print();
                    if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
                        ExitCode::from(2)
                    } else {
                        ExitCode::SUCCESS
                    }
                }
                _ => {
                    eprintln!("{}", cli::one_line_clap_error(&e));
                    ExitCode::from(2)
                }
            };
        }
    };
    match cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
            ExitCode::from(1)
        }
    }
}
