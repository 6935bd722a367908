//! Embeds the commit this binary is built from (`ET_BUILD_COMMIT`, with `-dirty` when tracked
//! source files differ from it), so that results name the code that produced them even when the
//! checkout moves on while a long run is going.

use std::path::Path;
use std::process::Command;

fn git(root: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git").arg("-C").arg(root).args(args).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    // What decides the commit and its dirtiness: the sources and git's own record of HEAD.
    for watched in ["crates", "xtask", "Cargo.toml", "Cargo.lock"] {
        println!("cargo::rerun-if-changed={}", root.join(watched).display());
    }
    if let Some(git_dir) = git(&root, &["rev-parse", "--absolute-git-dir"]) {
        for file in ["HEAD", "index", "logs/HEAD"] {
            println!("cargo::rerun-if-changed={git_dir}/{file}");
        }
    }
    let commit = match git(&root, &["rev-parse", "HEAD"]) {
        Some(head) => {
            // Result files written by running jobs do not make the code dirty.
            let dirty = git(&root, &["status", "--porcelain", "--untracked-files=no", "--", ".", ":!results"])
                .is_none_or(|s| !s.is_empty());
            if dirty { format!("{head}-dirty") } else { head }
        }
        None => {
            // Said at build time: a result naming no commit is worth noticing before a long run.
            println!(
                "cargo::warning=git could not name the commit of {}; results will record `unknown`",
                root.display()
            );
            "unknown".to_string()
        }
    };
    println!("cargo::rustc-env=ET_BUILD_COMMIT={commit}");
}
