//! `cargo xtask study official-state`: our fitted ET state beside the official code's.
//!
//! Every cell fits its descriptor bases and anchors itself (train + val, y-mirrored, seed 0). The
//! parity fixtures hold the official trainer's state for the same split, fitted by its own SVD and
//! scikit-learn's k-means. This study reads that state, fits ours with both of our k-means
//! implementations, and reports how far apart they are — the bases after aligning each column's
//! sign, the anchor sets, and the anchors alone scored on the test split — so that a cell's gap
//! to the paper can be checked against the one input it does not share with the official run.
//! Training on the official state is `study retrain --set '{"et_state_file": …}'`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use et_anchors::{AnchorParams, Anchors, KMeansAlgorithm};
use et_data::Split;
use et_descriptor::TruncatedBasis;
use et_model::EtState;
use et_parity::Fixture;
use et_train::{TrainConfig, load_split};
use ndarray::{Array2, ArrayView2, Axis};
use serde_json::json;

use crate::anchor_frames::best_of_s;
use crate::provenance::provenance;
use crate::table5::finish;

/// Options of `cargo xtask study official-state`.
#[derive(clap::Args)]
pub struct Args {
    /// The parity fixtures whose official states to read (backbone names, comma-separated; each
    /// is the official trainer of that backbone on the fixtures' dataset).
    #[arg(long, value_delimiter = ',', required = true)]
    backbones: Vec<String>,
    /// The fixtures root (default: `$ET_PARITY_FIXTURES`, else `tests/fixtures/parity`).
    #[arg(long)]
    fixtures: Option<PathBuf>,
    /// The seed of our fits (the cells' training seed).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write our linfa state with every basis column's sign (and the anchors' coefficients
    /// with them) aligned to the official state, in the official tensors' names: a state that
    /// differs from the official one in its anchors only, for `et_state_file`.
    #[arg(long)]
    export_aligned: Option<PathBuf>,
    /// Only print the report (results/ is left as it is).
    #[arg(long)]
    report_only: bool,
    /// Where the report goes (`<out_dir>/studies/official-state.{md,json}`).
    #[arg(long, default_value = "results")]
    out_dir: PathBuf,
}

/// How far one state lies from a reference state, group by group (moving, then static).
#[derive(Debug, Clone, PartialEq)]
pub struct StateGap {
    /// Largest entry difference of the four bases after each column's sign is aligned.
    pub basis_max: f64,
    /// Largest distance of a reference basis vector from the other state's subspace (0: the
    /// same subspaces, whatever the signs or rotations within them).
    pub subspace_max: f64,
    /// Future-basis columns whose sign is flipped, per group.
    pub flipped: [Vec<usize>; 2],
    /// Per group: the mean and largest distance from each reference anchor to the nearest anchor
    /// of the other state (coefficients, sign-aligned; normalised units).
    pub anchor_nearest: [[f64; 2]; 2],
}

/// The gap from `reference` to `state` ([`StateGap`]).
pub fn state_gap(state: &EtState, reference: &EtState) -> StateGap {
    let groups = [
        (&state.space.moving, &state.anchors.moving, &reference.space.moving, &reference.anchors.moving),
        (
            &state.space.stationary,
            &state.anchors.stationary,
            &reference.space.stationary,
            &reference.anchors.stationary,
        ),
    ];
    let (mut basis_max, mut subspace_max) = (0.0_f64, 0.0_f64);
    let mut flipped: [Vec<usize>; 2] = Default::default();
    let mut anchor_nearest = [[0.0; 2]; 2];
    for (g, (ours, our_anchors, theirs, their_anchors)) in groups.into_iter().enumerate() {
        for (basis, reference_basis) in [(&ours.obs, &theirs.obs), (&ours.pred, &theirs.pred)] {
            let (_, difference) = sign_aligned(basis.vectors(), reference_basis.vectors());
            basis_max = basis_max.max(difference);
            subspace_max = subspace_max.max(subspace_residual(basis.vectors(), reference_basis.vectors()));
        }
        let (signs, _) = sign_aligned(ours.pred.vectors(), theirs.pred.vectors());
        flipped[g] = signs.iter().enumerate().filter(|(_, s)| **s < 0.0).map(|(j, _)| j).collect();
        let mut aligned = our_anchors.centers().to_owned();
        for (mut row, sign) in aligned.axis_iter_mut(Axis(0)).zip(&signs) {
            row *= *sign;
        }
        anchor_nearest[g] = nearest_distances(aligned.view(), their_anchors.centers());
    }
    StateGap { basis_max, subspace_max, flipped, anchor_nearest }
}

/// `state` with each basis column's sign flipped where that aligns it with `reference`'s, and
/// each anchor coefficient with its future-basis column: the same model, in `reference`'s signs.
pub fn sign_aligned_state(state: &EtState, reference: &EtState) -> EtState {
    let mut aligned = state.clone();
    let flip = |basis: &mut TruncatedBasis, signs: &[f64]| {
        let mut u = basis.vectors().to_owned();
        for (mut column, sign) in u.columns_mut().into_iter().zip(signs) {
            column *= *sign;
        }
        *basis = TruncatedBasis::from_vectors(u);
    };
    let groups = [
        (&mut aligned.space.moving, &mut aligned.anchors.moving, &reference.space.moving),
        (&mut aligned.space.stationary, &mut aligned.anchors.stationary, &reference.space.stationary),
    ];
    for (descriptor, anchors, theirs) in groups {
        let (obs_signs, _) = sign_aligned(descriptor.obs.vectors(), theirs.obs.vectors());
        let (pred_signs, _) = sign_aligned(descriptor.pred.vectors(), theirs.pred.vectors());
        flip(&mut descriptor.obs, &obs_signs);
        flip(&mut descriptor.pred, &pred_signs);
        let mut centres = anchors.centers().to_owned();
        for (mut row, sign) in centres.axis_iter_mut(Axis(0)).zip(&pred_signs) {
            row *= *sign;
        }
        *anchors = Anchors::from_centers(centres);
    }
    aligned
}

/// Each column's sign (±1) that best aligns `ours` with `reference` (the sign of their dot
/// product), and the largest entry difference once aligned.
///
/// # Shapes
/// `ours`, `reference`: `(D, k)`.
fn sign_aligned(ours: ArrayView2<f64>, reference: ArrayView2<f64>) -> (Vec<f64>, f64) {
    let mut worst = 0.0_f64;
    let signs = ours
        .columns()
        .into_iter()
        .zip(reference.columns())
        .map(|(a, b)| {
            let sign = if a.dot(&b) < 0.0 { -1.0 } else { 1.0 };
            worst = a.iter().zip(b.iter()).fold(worst, |m, (x, y)| m.max((sign * x - y).abs()));
            sign
        })
        .collect();
    (signs, worst)
}

/// The largest norm of a `reference` column's part outside the span of `ours` (orthonormal
/// columns): `‖(I − U Uᵀ) r‖`.
///
/// # Shapes
/// `ours`, `reference`: `(D, k)`.
fn subspace_residual(ours: ArrayView2<f64>, reference: ArrayView2<f64>) -> f64 {
    let projected: Array2<f64> = ours.dot(&ours.t().dot(&reference));
    (&reference - &projected).columns().into_iter().map(|c| c.dot(&c).sqrt()).fold(0.0, f64::max)
}

/// The mean and largest distance from each column of `reference` to its nearest column of `ours`.
///
/// # Shapes
/// `ours`: `(k, S₁)`, `reference`: `(k, S₂)`.
fn nearest_distances(ours: ArrayView2<f64>, reference: ArrayView2<f64>) -> [f64; 2] {
    let distances: Vec<f64> = reference
        .columns()
        .into_iter()
        .map(|r| {
            ours.columns()
                .into_iter()
                .map(|o| o.iter().zip(r.iter()).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt())
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let mean = distances.iter().sum::<f64>() / distances.len().max(1) as f64;
    [mean, distances.iter().copied().fold(0.0, f64::max)]
}

/// Reads the fixtures' states, fits ours, compares and scores them, then prints and (unless
/// `--report-only`) writes the report.
pub fn run(args: &Args) -> Result<()> {
    for name in &args.backbones {
        et_registry::entry(name).map_err(|e| anyhow::anyhow!("--backbones: {e}"))?;
    }
    let started = Instant::now();
    let root = args.fixtures.clone().unwrap_or_else(et_parity::root);
    let mut official = Vec::new();
    for name in &args.backbones {
        let fixture = Fixture::load_dir(&root.join(name)).with_context(|| format!("the {name} parity fixture"))?;
        let state = fixture.et_state().with_context(|| format!("the {name} fixture's ET state"))?;
        official.push((name.clone(), fixture.dataset, state));
    }
    let dataset = official[0].1;
    if let Some((name, other, _)) = official.iter().find(|(_, d, _)| *d != dataset) {
        bail!("the fixtures are for different datasets: {} is {other}, {} is {dataset}", name, official[0].0);
    }
    let reference = &official[0].2;
    let agreement: Vec<(String, StateGap)> =
        official[1..].iter().map(|(name, _, state)| (name.clone(), state_gap(state, reference))).collect();

    let config = TrainConfig { dataset: dataset.to_string(), seed: args.seed, ..TrainConfig::default() }.validated()?;
    let train = load_split(&config, Split::Train, None)?;
    let val = load_split(&config, Split::Val, None)?;
    let test = load_split(&config, Split::Test, None)?;
    let (obs, fut) = et_data::stack_splits(&[&train, &val]);
    let mut rows = Vec::new();
    let (official_score, pedestrians) = best_of_s(&test, |o| Ok(reference.anchor_futures(o)?))?;
    for kmeans in [KMeansAlgorithm::Linfa, KMeansAlgorithm::Sklearn] {
        let params = AnchorParams::new(config.num_samples).seed(args.seed).algorithm(kmeans);
        let ours = EtState::fit(obs.view(), fut.view(), config.k, config.static_dist(), &params)?;
        if let (KMeansAlgorithm::Linfa, Some(path)) = (kmeans, &args.export_aligned)
            && !args.report_only
        {
            sign_aligned_state(&ours, reference).write_official(path)?;
            eprintln!("wrote {} (ours, linfa, in the official signs)", path.display());
        }
        let (score, _) = best_of_s(&test, |o| Ok(ours.anchor_futures(o)?))?;
        let gap = state_gap(&ours, reference);
        eprintln!("ours ({}): {gap:?}, anchors alone {score:?}", kmeans.name());
        rows.push((kmeans, gap, score));
    }
    let md = report(args, dataset, &agreement, official_score, &rows, pedestrians);
    let gap_json = |g: &StateGap| {
        json!({"basis_max": g.basis_max, "subspace_max": g.subspace_max, "flipped_pred_columns": {"moving": g.flipped[0], "static": g.flipped[1]},
               "anchor_nearest_mean_max": {"moving": g.anchor_nearest[0], "static": g.anchor_nearest[1]}})
    };
    let value = json!({
        "dataset": dataset.to_string(),
        "reference_fixture": official[0].0,
        "fixtures_against_reference": agreement.iter().map(|(n, g)| json!({"fixture": n, "gap": gap_json(g)})).collect::<Vec<_>>(),
        "anchors_alone_official": official_score,
        "ours": rows.iter().map(|(k, g, s)| json!({"kmeans": k.name(), "gap": gap_json(g), "anchors_alone": s})).collect::<Vec<_>>(),
        "test_pedestrians": pedestrians,
        "exported_aligned": args.export_aligned,
        "provenance": provenance(started.elapsed().as_secs_f64(), json!({"seed": args.seed, "fixtures": root})),
    });
    finish(&md, value, &args.out_dir.join("studies").join("official-state"), !args.report_only)
}

/// The markdown report.
fn report(
    args: &Args,
    dataset: et_data::Dataset,
    agreement: &[(String, StateGap)],
    official_score: [f64; 2],
    rows: &[(KMeansAlgorithm, StateGap, [f64; 2])],
    pedestrians: usize,
) -> String {
    let reference = &args.backbones[0];
    let mut md = format!(
        "# Our fitted ET state beside the official code's ({dataset})\n\n\
         Produced by `cargo xtask study official-state` (docs/table3.md). The official state is the \
         `{reference}` parity fixture's (`weights.safetensors`: the official trainer right after \
         `init_descriptor()`, reference §2.7). Ours is fitted as every cell's: train + val, y-mirrored, \
         seed {}, 10 k-means runs. Basis Δ: the largest entry difference of the four bases once each \
         column's sign is aligned; subspace: the largest distance of an official basis vector from our \
         span; anchors: the distance from each official anchor to the nearest of ours (ET coefficients, \
         signs aligned, normalised units), mean / max, moving and static groups; anchors alone: \
         best-of-20 ADE/FDE (m) with zero correction on all {pedestrians} test pedestrians.\n\n",
        args.seed
    );
    for (name, gap) in agreement {
        md += &format!(
            "The `{name}` fixture's state against `{reference}`'s: basis Δ {:.1e}, largest anchor distance \
             {:.1e} (moving) and {:.1e} (static).\n\n",
            gap.basis_max, gap.anchor_nearest[0][1], gap.anchor_nearest[1][1],
        );
    }
    md += "| state | basis Δ | subspace | flipped columns (moving; static) | anchors, moving | anchors, static | anchors alone ADE/FDE |\n\
           |---|---|---|---|---|---|---|\n";
    md += &format!(
        "| official (`{reference}` fixture) | — | — | — | — | — | {:.3}/{:.3} |\n",
        official_score[0], official_score[1]
    );
    for (kmeans, gap, [ade, fde]) in rows {
        md += &format!(
            "| ours, {} k-means | {:.1e} | {:.1e} | {:?}; {:?} | {:.3} / {:.3} | {:.3} / {:.3} | {ade:.3}/{fde:.3} |\n",
            kmeans.name(),
            gap.basis_max,
            gap.subspace_max,
            gap.flipped[0],
            gap.flipped[1],
            gap.anchor_nearest[0][0],
            gap.anchor_nearest[0][1],
            gap.anchor_nearest[1][0],
            gap.anchor_nearest[1][1],
        );
    }
    md
}

#[cfg(test)]
mod tests {
    use ndarray::array;

    use super::*;

    /// A state compared with itself with signs flipped and anchors permuted has no gap, and
    /// names the flipped columns; a moved anchor shows, at most by how far it moved.
    #[test]
    fn the_gap_ignores_signs_and_anchor_order_but_not_moved_anchors() {
        let fixture = Fixture::load("sgcn").expect("the sgcn parity fixture");
        let official = fixture.et_state().expect("its state");
        let mut ours = official.clone();
        let flip = |basis: &mut TruncatedBasis, column: usize| {
            let mut u = basis.vectors().to_owned();
            u.column_mut(column).mapv_inplace(|v| -v);
            *basis = TruncatedBasis::from_vectors(u);
        };
        flip(&mut ours.space.moving.pred, 3);
        flip(&mut ours.space.moving.obs, 1);
        let mut anchors = ours.anchors.moving.centers().to_owned();
        anchors.row_mut(3).mapv_inplace(|v| -v);
        let reversed: Vec<usize> = (0..anchors.ncols()).rev().collect();
        ours.anchors.moving = Anchors::from_centers(anchors.select(Axis(1), &reversed));
        let gap = state_gap(&ours, &official);
        assert!(gap.basis_max < 1e-12 && gap.subspace_max < 1e-6, "{gap:?}");
        assert_eq!(gap.flipped, [vec![3], vec![]]);
        assert!(gap.anchor_nearest.iter().flatten().all(|d| *d < 1e-12), "{gap:?}");

        let mut moved = official.anchors.stationary.centers().to_owned();
        moved[[0, 5]] += 0.5;
        ours.anchors.stationary = Anchors::from_centers(moved);
        let gap = state_gap(&ours, &official);
        let moved_by = gap.anchor_nearest[1][1];
        assert!(moved_by > 1e-3 && moved_by <= 0.5 + 1e-12, "{gap:?}");
    }

    /// Aligned, a state with flipped signs has no flipped column left and the same anchors in
    /// the reference's signs; its futures are unchanged (a sign flip of a column and its
    /// coefficient is the same model).
    #[test]
    fn a_sign_aligned_state_is_the_same_model_in_the_reference_signs() {
        let official = Fixture::load("sgcn").expect("the sgcn parity fixture").et_state().expect("its state");
        let mut flipped = official.clone();
        let mut u = flipped.space.stationary.pred.vectors().to_owned();
        u.column_mut(2).mapv_inplace(|v| -v);
        flipped.space.stationary.pred = TruncatedBasis::from_vectors(u);
        let mut centres = flipped.anchors.stationary.centers().to_owned();
        centres.row_mut(2).mapv_inplace(|v| -v);
        flipped.anchors.stationary = Anchors::from_centers(centres);
        assert_eq!(state_gap(&flipped, &official).flipped, [vec![], vec![2]]);
        let aligned = sign_aligned_state(&flipped, &official);
        // (States compare matrix by matrix: a read basis has NaN singular values.)
        assert_eq!(aligned.anchors, official.anchors, "aligning undoes the anchors' flip exactly");
        for (ours, theirs) in
            [(&aligned.space.moving, &official.space.moving), (&aligned.space.stationary, &official.space.stationary)]
        {
            assert_eq!((ours.obs.vectors(), ours.pred.vectors()), (theirs.obs.vectors(), theirs.pred.vectors()));
        }
        let obs = Fixture::load("sgcn").expect("fixture").batch().expect("its batch").0;
        let worst = (&flipped.anchor_futures(obs.view()).expect("futures")
            - &official.anchor_futures(obs.view()).expect("futures"))
            .iter()
            .fold(0.0_f64, |m, d| m.max(d.abs()));
        assert!(worst < 1e-9, "a flipped column with its coefficients is the same model: {worst}");
    }

    /// A vector outside the span counts with its orthogonal part only.
    #[test]
    fn the_subspace_residual_is_the_orthogonal_part() {
        let ours = array![[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]];
        let reference = array![[0.6, 0.0], [0.0, 0.0], [0.8, 1.0]];
        assert!((subspace_residual(ours.view(), reference.view()) - 1.0).abs() < 1e-12);
        assert!((subspace_residual(ours.view(), ours.view())).abs() < 1e-12);
    }

    #[test]
    fn an_unknown_backbone_is_refused_before_any_reading() {
        let args = Args {
            backbones: vec!["sgcnn".into()],
            fixtures: None,
            seed: 0,
            export_aligned: None,
            report_only: true,
            out_dir: std::env::temp_dir(),
        };
        let error = run(&args).expect_err("sgcnn is no backbone").to_string();
        assert!(error.contains("sgcnn"), "{error}");
    }
}
