//! `eigentraj data stats`.

use anyhow::Result;
use et_data::{Dataset, SequenceConfig, Split};
use et_descriptor::moving_mask;
use serde_json::{Map, json};

/// Options of `data stats`.
#[derive(clap::Args)]
pub struct Args {
    /// eth, hotel, univ, zara1, zara2, sdd or gcs.
    #[arg(long)]
    dataset: Dataset,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    data: crate::DataDir,
}

/// Counts every split of the dataset.
pub fn run(args: &Args) -> Result<()> {
    let root = args.data.path();
    let mut splits = Map::new();
    for split in Split::ALL {
        let data = args.dataset.load(&root, split, &SequenceConfig::default())?;
        let moving: usize = data
            .scenes
            .iter()
            .map(|s| moving_mask(s.obs.view(), args.dataset.static_dist()).into_iter().filter(|&m| m).count())
            .sum();
        splits.insert(
            split.name().into(),
            json!({
                "files": data.files.len(),
                "sequences": data.scenes.len(),
                "pedestrians": data.num_peds(),
                "nonlinear": data.num_nonlinear(),
                "moving": moving,
            }),
        );
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&json!({"dataset": args.dataset.name(), "splits": splits}))?);
        return Ok(());
    }
    let unit = args.dataset.unit();
    println!(
        "{} (coordinates in {unit}, moving = speed > {:.3} {unit}/step)",
        args.dataset,
        args.dataset.static_dist()
    );
    println!(
        "{:<6} {:>6} {:>10} {:>12} {:>10} {:>8}",
        "split", "files", "sequences", "pedestrians", "nonlinear", "moving"
    );
    for split in Split::ALL {
        let (name, v) = (split.name(), &splits[split.name()]);
        let n = |k: &str| v[k].as_u64().unwrap_or(0);
        println!(
            "{name:<6} {:>6} {:>10} {:>12} {:>10} {:>8}",
            n("files"),
            n("sequences"),
            n("pedestrians"),
            n("nonlinear"),
            n("moving")
        );
    }
    Ok(())
}
