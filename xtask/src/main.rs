//! `cargo xtask`: makes sure the native libraries are there, then hands the command to the table
//! runner (`xtask-tables`).
//!
//! The table runner links libtorch, so it cannot be built before libtorch is installed. This
//! launcher depends on nothing native: it runs `scripts/setup` (idempotent, quick when everything
//! is present; it installs OpenBLAS and libtorch 2.13 on a fresh machine and prints the exact
//! command when it cannot), then `cargo run --release -p xtask-tables` with the same arguments.
//!
//! Table 1 uses no libtorch: for `reproduce table1` the launcher runs `scripts/setup --no-libtorch`
//! (OpenBLAS only) and builds the runner without its `torch` feature, in a target folder of its own
//! (`<target>/no-libtorch`), so that this Table-1-only binary never replaces the full one that
//! running cells were started from.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

use anyhow::{Context, Result, bail};

/// Whether the runner's command in `args` needs libtorch: everything but Table 1 does.
fn needs_libtorch(args: &[OsString]) -> bool {
    let words: Vec<_> = args.iter().take(2).map(|a| a.to_str()).collect();
    words != [Some("reproduce"), Some("table1")]
}

/// The target folder of the libtorch-free build: `no-libtorch/` in cargo's target folder.
fn no_libtorch_target(root: &Path) -> Result<PathBuf> {
    let target = match std::env::var_os("CARGO_TARGET_DIR") {
        Some(dir) => std::path::absolute(dir).context("CARGO_TARGET_DIR")?,
        None => root.join("target"),
    };
    Ok(target.join("no-libtorch"))
}

fn main() -> Result<ExitCode> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().context("xtask/ lies inside the workspace")?;
    let args: Vec<OsString> = std::env::args_os().skip(1).collect();
    let torch = needs_libtorch(&args);
    let setup = root.join("scripts/setup");
    // Its progress goes to stderr, so that a table printed on stdout can be piped.
    let status = Command::new(&setup)
        .args(if torch { &[][..] } else { &["--no-libtorch"][..] })
        .stdout(std::io::stderr())
        .status()
        .with_context(|| format!("cannot run {}", setup.display()))?;
    if !status.success() {
        let needs = if torch { "the tables need OpenBLAS and libtorch 2.13" } else { "Table 1 needs OpenBLAS" };
        bail!("{} failed (see its message above); {needs}", setup.display());
    }
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut command = Command::new(cargo);
    command.current_dir(root).args(["run", "--release", "--quiet", "--package", "xtask-tables"]);
    if !torch {
        command.arg("--no-default-features").arg("--target-dir").arg(no_libtorch_target(root)?);
    }
    let status = command.arg("--").args(&args).status().context("cannot run cargo")?;
    Ok(status.code().map_or(ExitCode::FAILURE, |code| ExitCode::from(code as u8)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_table1_goes_without_libtorch() {
        let needs = |args: &[&str]| needs_libtorch(&args.iter().map(OsString::from).collect::<Vec<_>>());
        assert!(!needs(&["reproduce", "table1"]));
        assert!(!needs(&["reproduce", "table1", "--help"]));
        assert!(!needs(&["reproduce", "table1", "--fit", "official"]));
        for torch in [
            &[][..],
            &["--help"],
            &["reproduce"],
            &["reproduce", "table2"],
            &["reproduce", "table3", "--list-cells"],
            &["configs", "--check"],
            &["cell", "sgcn-et-eth-s0"],
            &["table1"],
        ] {
            assert!(needs(torch), "{torch:?}");
        }
    }
}
