//! `config/`: one training config per backbone × space × scene, written from the recipe the
//! table cells train with ([`Cell::config`]), so that a shipped config and a cell can never
//! disagree. `cargo xtask configs` rewrites the folder; `--check` (and this crate's tests) fail
//! where it differs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use et_train::{Space, TrainConfig};

use crate::cells::{Cell, Variant, space_name};
use crate::paper::{PIXEL_DATASETS, SCENES};
use crate::table2::TABLE2_BACKBONES;
use et_fs::write_file_atomic;

/// Options of `cargo xtask configs`.
#[derive(clap::Args)]
pub struct Args {
    /// Only compare the folder with what would be written; fail, naming the files, where it
    /// differs.
    #[arg(long)]
    check: bool,
    /// The folder.
    #[arg(long, default_value = "config")]
    dir: PathBuf,
}

/// The spaces a config can be written for, in file order.
const SPACES: [Space; 2] = [Space::Et, Space::Euclidean];

/// Every config, by file name (`<backbone>-<space>-<scene>.json`): each registered backbone on
/// each ETH/UCY scene of Tables 2 and 3, and each Table 2 backbone on SDD and GCS, in ET space and, where the trainer has that backbone's original
/// model (its config validates), in Euclidean space. Seed 0, no early stopping, the recipe's
/// epochs: the cell `<backbone>-<space>-<scene>-s0`'s config exactly (the `config` its
/// `cell.json` records).
pub fn generate() -> Result<BTreeMap<String, TrainConfig>> {
    let mut configs = BTreeMap::new();
    for entry in et_registry::BACKBONES {
        for space in SPACES {
            let pixels = if TABLE2_BACKBONES.contains(&entry.name) { &PIXEL_DATASETS[..] } else { &[] };
            for &scene in SCENES.iter().chain(pixels) {
                let cell = Cell {
                    backbone: entry.name.into(),
                    space,
                    dataset: scene.into(),
                    seed: 0,
                    patience: None,
                    variant: Variant::Model,
                };
                let config = match (cell.config(None), space) {
                    (Ok(config), _) => config,
                    // No Euclidean model of this backbone (the validator says so): no config.
                    (Err(_), Space::Euclidean) => continue,
                    (Err(e), Space::Et) => return Err(e),
                };
                configs.insert(format!("{}-{}-{scene}.json", entry.name, space_name(space)), config);
            }
        }
    }
    Ok(configs)
}

/// A config as its file holds it: pretty JSON of every key, ending in a newline.
pub fn file_text(config: &TrainConfig) -> Result<String> {
    Ok(serde_json::to_string_pretty(config)? + "\n")
}

/// The `*.json` files of `dir` (other files, such as its README, are not configs).
fn json_files(dir: &Path) -> Result<Vec<String>> {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let name = entry?.file_name().into_string().map_err(|n| anyhow::anyhow!("{n:?}: not UTF-8"))?;
        if name.ends_with(".json") {
            names.push(name);
        }
    }
    names.sort();
    Ok(names)
}

/// How `dir` differs from [`generate`]: one line per missing, stale or extra file.
pub fn differences(dir: &Path) -> Result<Vec<String>> {
    let configs = generate()?;
    let mut found = Vec::new();
    for (name, config) in &configs {
        match std::fs::read_to_string(dir.join(name)) {
            Ok(text) if text == file_text(config)? => {}
            Ok(_) => found.push(format!("{name}: differs from the cells' recipe")),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => found.push(format!("{name}: missing")),
            Err(e) => return Err(e).with_context(|| format!("{}", dir.join(name).display())),
        }
    }
    for name in json_files(dir)? {
        if !configs.contains_key(&name) {
            found.push(format!("{name}: no such backbone × space × scene (or not a generated config)"));
        }
    }
    Ok(found)
}

/// Writes (or with `--check`, compares) the folder.
pub fn run(args: &Args) -> Result<()> {
    if args.check {
        let found = differences(&args.dir)?;
        if !found.is_empty() {
            bail!("{} is not what `cargo xtask configs` writes:\n  {}", args.dir.display(), found.join("\n  "));
        }
        eprintln!("{}: every config matches the cells' recipe", args.dir.display());
        return Ok(());
    }
    let configs = generate()?;
    std::fs::create_dir_all(&args.dir).with_context(|| format!("cannot create {}", args.dir.display()))?;
    for name in json_files(&args.dir)? {
        if !configs.contains_key(&name) {
            let path = args.dir.join(&name);
            std::fs::remove_file(&path).with_context(|| format!("cannot remove {}", path.display()))?;
            eprintln!("removed {}", path.display());
        }
    }
    for (name, config) in &configs {
        write_file_atomic(&args.dir.join(name), file_text(config)?.as_bytes())?;
    }
    eprintln!("wrote {} configs to {}", configs.len(), args.dir.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The committed folder.
    fn committed() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config")
    }

    #[test]
    fn the_committed_configs_are_what_the_cells_train_with() {
        let found = differences(&committed()).expect("compares");
        assert!(found.is_empty(), "config/ is stale; run `cargo xtask configs`:\n  {}", found.join("\n  "));
    }

    #[test]
    fn every_committed_config_loads_as_its_cell_and_names_no_machine_path() {
        let dir = committed();
        let names = json_files(&dir).expect("lists");
        assert!(!names.is_empty(), "no configs in {}", dir.display());
        for name in names {
            let text = std::fs::read_to_string(dir.join(&name)).expect("reads");
            let config = TrainConfig::from_json(&text, &name).unwrap_or_else(|e| panic!("{e}"));
            let stem = name.strip_suffix(".json").expect("json");
            let cell = Cell::parse(&format!("{stem}-s0")).unwrap_or_else(|e| panic!("{name}: {e:#}"));
            assert_eq!(config, cell.config(None).expect("recipe"), "{name}");
            assert_eq!(config.data_dir, None, "{name}: data_dir is the reader's own (default: data/)");
            let value: serde_json::Value = serde_json::from_str(&text).expect("json");
            let mut strings = vec![&value];
            while let Some(v) = strings.pop() {
                match v {
                    serde_json::Value::String(s) => assert!(!Path::new(s).is_absolute(), "{name}: {s}"),
                    serde_json::Value::Array(a) => strings.extend(a),
                    serde_json::Value::Object(o) => strings.extend(o.values()),
                    _ => {}
                }
            }
        }
    }

    #[test]
    fn every_backbone_has_et_configs_and_a_stale_folder_is_named_file_by_file() {
        let configs = generate().expect("generates");
        for entry in et_registry::BACKBONES {
            let pixels = if TABLE2_BACKBONES.contains(&entry.name) { &PIXEL_DATASETS[..] } else { &[] };
            for &scene in SCENES.iter().chain(pixels) {
                assert!(configs.contains_key(&format!("{}-et-{scene}.json", entry.name)), "{} {scene}", entry.name);
            }
        }
        // The Euclidean Social-STGCNN of Table 2 (a validation error must not drop it unseen).
        for scene in SCENES {
            let config = &configs[&format!("stgcnn-euclidean-{scene}.json")];
            assert_eq!((config.space, config.num_epochs, config.lr), (Space::Euclidean, 250, 0.01), "{scene}");
        }
        // A stale folder is named file by file.
        let stale = tempfile::tempdir().expect("tempdir");
        let (name, config) = configs.iter().next().expect("one");
        let mut edited = config.clone();
        edited.num_epochs += 1;
        std::fs::write(stale.path().join(name), file_text(&edited).expect("text")).expect("writes");
        std::fs::write(stale.path().join("mine.json"), "{}").expect("writes");
        let found = differences(stale.path()).expect("compares");
        assert_eq!(found.len(), configs.len() + 1, "{found:?}");
        assert!(found.iter().any(|f| f.starts_with(&format!("{name}: differs"))), "{found:?}");
        assert!(found.iter().any(|f| f.starts_with("mine.json: no such")), "{found:?}");
    }
}
