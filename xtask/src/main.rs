//! `cargo xtask`: makes sure the native libraries are there, then hands the command to the table
//! runner (`xtask-tables`).
//!
//! The table runner links libtorch, so it cannot be built before libtorch is installed. This
//! launcher depends on nothing native: it runs `scripts/setup` (idempotent, quick when everything
//! is present; it installs OpenBLAS and libtorch 2.13 on a fresh machine and prints the exact
//! command when it cannot), then `cargo run --release -p xtask-tables` with the same arguments.

use std::path::Path;
use std::process::{Command, ExitCode};

use anyhow::{Context, Result, bail};

fn main() -> Result<ExitCode> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().context("xtask/ lies inside the workspace")?;
    let setup = root.join("scripts/setup");
    // Its progress goes to stderr, so that a table printed on stdout can be piped.
    let status = Command::new(&setup)
        .stdout(std::io::stderr())
        .status()
        .with_context(|| format!("cannot run {}", setup.display()))?;
    if !status.success() {
        bail!("{} failed (see its message above); the tables need OpenBLAS and libtorch 2.13", setup.display());
    }
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let status = Command::new(cargo)
        .current_dir(root)
        .args(["run", "--release", "--quiet", "--package", "xtask-tables", "--"])
        .args(std::env::args_os().skip(1))
        .status()
        .context("cannot run cargo")?;
    Ok(status.code().map_or(ExitCode::FAILURE, |code| ExitCode::from(code as u8)))
}
