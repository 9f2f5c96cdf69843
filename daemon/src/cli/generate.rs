//! `fractune generate`: the man pages and shell completions, generated from
//! the clap definitions (the Debian package ships them; configs/debian/build).

use anyhow::{Context, Result, bail};
use clap::{Args, CommandFactory};
use std::path::{Path, PathBuf};

/// `fractune generate`.
#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// Directory to write into: `man/fractune.1`, `man/fractune-SUB.1` (one
    /// page per subcommand), `completions/fractune.bash`, `_fractune` (zsh)
    /// and `fractune.fish`. Created if missing; an existing file is replaced.
    #[arg(long)]
    pub out: PathBuf,
}

/// The whole command tree as `main` parses it.
fn command() -> clap::Command {
    let mut cmd = super::Cli::command();
    cmd.build();
    cmd
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

fn man_page(cmd: &clap::Command, name: &str, dir: &Path) -> Result<()> {
    let mut page = Vec::new();
    // After `build`, a subcommand's display name is `fractune-SUB`: the
    // page's NAME and title.
    clap_mangen::Man::new(cmd.clone())
        .title(name.to_uppercase())
        .render(&mut page)
        .with_context(|| format!("man page {name}"))?;
    write(&dir.join(format!("{name}.1")), &page)
}

/// Writes every page and completion and says how many.
pub fn run(a: GenerateArgs) -> Result<()> {
    if a.out.exists() && !a.out.is_dir() {
        bail!("--out {}: not a directory", a.out.display());
    }
    let man = a.out.join("man");
    let completions = a.out.join("completions");
    for d in [&man, &completions] {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let cmd = command();
    man_page(&cmd, "fractune", &man)?;
    let mut pages = 1;
    for sub in cmd
        .get_subcommands()
        .filter(|s| !s.is_hide_set() && s.get_name() != "help")
    {
        man_page(sub, &format!("fractune-{}", sub.get_name()), &man)?;
        pages += 1;
    }
    use clap_complete::Shell;
    for (shell, file) in [
        (Shell::Bash, "fractune.bash"),
        (Shell::Zsh, "_fractune"),
        (Shell::Fish, "fractune.fish"),
    ] {
        let mut text = Vec::new();
        clap_complete::generate(shell, &mut command(), "fractune", &mut text);
        write(&completions.join(file), &text)?;
    }
    println!(
        "{pages} man pages in {}, completions for bash, zsh and fish in {}",
        man.display(),
        completions.display()
    );
    Ok(())
}
