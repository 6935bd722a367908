//! Writes the points the anchor k-means clusters for one dataset (train + val, y-mirrored, as the
//! trainer fits them) to `<dir>/moving.npy` and `<dir>/stationary.npy`, then fits 20 anchors on each
//! with both implementations and prints their time and inertia as JSON lines, so that
//! `scripts/kmeans-vs-sklearn` can time scikit-learn on the very same points.
//!
//! `cargo run --release -p et-anchors --example kmeans_points -- eth /tmp/points`
#![allow(missing_docs)]

use std::time::Instant;

use et_anchors::{AnchorParams, AnchorSpace, KMeansAlgorithm, space_points};
use et_data::{Dataset, SequenceConfig, Split, default_data_root};
use et_descriptor::{EtSpace, with_y_mirror};
use ndarray::{Array2, ArrayView2};

/// Sum over the points of the squared distance to the nearest centre (a column of `centers`).
fn inertia(points: ArrayView2<f64>, centers: ArrayView2<f64>) -> f64 {
    points
        .rows()
        .into_iter()
        .map(|p| centers.columns().into_iter().map(|c| (&p - &c).mapv(|v| v * v).sum()).fold(f64::INFINITY, f64::min))
        .sum()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [dataset, dir] = args.as_slice() else {
        return Err("usage: kmeans_points <dataset> <output dir>".into());
    };
    let dataset: Dataset = dataset.parse()?;
    let dir = std::path::PathBuf::from(dir);
    std::fs::create_dir_all(&dir)?;
    let (obs, fut) =
        dataset.load_stacked(&default_data_root(), &[Split::Train, Split::Val], &SequenceConfig::default())?;
    let (obs, fut) = with_y_mirror(obs.view(), fut.view());
    let space = EtSpace::fit(obs.view(), fut.view(), 6, dataset.static_dist())?;
    let (moving, stationary) = space_points(&space, obs.view(), fut.view(), AnchorSpace::Et)?;
    for (name, points) in [("moving", &moving), ("stationary", &stationary)] {
        ndarray_npy::write_npy(dir.join(format!("{name}.npy")), points)?;
        for algorithm in KMeansAlgorithm::ALL {
            let params = AnchorParams::new(20).algorithm(algorithm).check()?;
            let started = Instant::now();
            let anchors = et_anchors::Anchors::fit(points.t(), &params)?;
            let seconds = started.elapsed().as_secs_f64();
            let centers: Array2<f64> = anchors.centers().to_owned();
            println!(
                "{{\"group\":\"{name}\",\"points\":{},\"algorithm\":\"{}\",\"seconds\":{seconds:.4},\"inertia\":{:.6}}}",
                points.nrows(),
                match algorithm {
                    KMeansAlgorithm::Linfa => "linfa-clustering 0.8.1",
                    KMeansAlgorithm::Sklearn => "et-anchors, scikit-learn's algorithm",
                },
                inertia(points.view(), centers.view())
            );
        }
    }
    Ok(())
}
