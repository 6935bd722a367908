//! `cargo xtask study anchor-frames`: what Table 4's "Euclidean anchor" row could have measured.
//!
//! The reference code has no code for that row (reference §2.6), and the paper says only that the
//! anchors are clustered "in the Euclidean space". Clustered on the normalised futures and then
//! projected (our Table 4 row), they come out almost the same as the ET anchors, as the paper's own
//! isometry argument predicts. This study scores, beside the two Table 4 rows, anchors clustered in
//! other frames and used there without any ET basis, and one k-means restart instead of ten, each
//! fitted on train + val (y-mirrored) and scored best-of-20 on every test pedestrian: which choice,
//! if any, gives the paper's much worse row.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use et_anchors::{AnchorParams, AnchorSpace, CheckedAnchorParams, Frame, FrameAnchors, KMeansAlgorithm};
use et_data::{Split, SplitData};
use et_descriptor::{NormMode, moving_mask, with_y_mirror};
use et_model::EtState;
use et_train::{TrainConfig, load_split};
use ndarray::{Array4, ArrayView3, Axis, s};
use serde_json::{Value, json};

use crate::cells::{check_datasets, parse_kmeans};
use crate::paper::{SCENES, TABLE4};
use crate::provenance::provenance;
use crate::table5::finish;

/// One way of obtaining the 20 anchors.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AnchorVariant {
    /// ET coefficients clustered (the model's own anchors; Table 4's "ET anchor").
    Et,
    /// Normalised coordinates clustered, centres projected onto the rank-k basis (Table 4's
    /// "Euclidean anchor").
    Projected,
    /// As [`Projected`](Self::Projected) with one k-means++ restart instead of ten.
    ProjectedOneRun,
    /// Normalised coordinates clustered, the 24-D centres used as they are (no projection).
    Normalised,
    /// Rotated but not speed-scaled (metres), for both groups.
    Rotated,
    /// World-axis displacements from the last observed point, for both groups.
    Displacement,
    /// World-axis displacements, every pedestrian in one group.
    DisplacementPooled,
}

impl AnchorVariant {
    /// Every variant, in the report's order.
    pub const ALL: [Self; 7] = [
        Self::Et,
        Self::Projected,
        Self::ProjectedOneRun,
        Self::Normalised,
        Self::Rotated,
        Self::Displacement,
        Self::DisplacementPooled,
    ];

    /// The key in the JSON report.
    pub fn key(self) -> &'static str {
        match self {
            Self::Et => "et",
            Self::Projected => "projected",
            Self::ProjectedOneRun => "projected_one_run",
            Self::Normalised => "normalised",
            Self::Rotated => "rotated",
            Self::Displacement => "displacement",
            Self::DisplacementPooled => "displacement_pooled",
        }
    }

    /// What is clustered, and how the centres are used.
    pub fn description(self) -> &'static str {
        match self {
            Self::Et => "ET coefficients (k = 6) — Table 4's ET anchor",
            Self::Projected => "normalised coordinates (24-D), centres projected to k = 6 — Table 4's Euclidean anchor",
            Self::ProjectedOneRun => "as above, one k-means++ run instead of ten",
            Self::Normalised => "normalised coordinates (24-D), centres used unprojected",
            Self::Rotated => "rotated to the heading, not speed-scaled (m), both groups",
            Self::Displacement => "world-axis displacements from the last observed point (m), both groups",
            Self::DisplacementPooled => "world-axis displacements, moving and static pedestrians pooled",
        }
    }
}

/// Anchors of one variant, fitted.
enum Fitted {
    Et(Box<EtState>),
    Grouped { moving: FrameAnchors, stationary: FrameAnchors, static_dist: f64 },
    Pooled(FrameAnchors),
}

impl Fitted {
    /// Fits `variant` on the training trajectories (y-mirrored here, as every cell's ET state).
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)`, `fut`: `(N, T_pred, 2)`.
    fn fit(
        variant: AnchorVariant,
        obs: ArrayView3<f64>,
        fut: ArrayView3<f64>,
        config: &TrainConfig,
        params: &AnchorParams,
    ) -> Result<Self> {
        let et = |space, params: &AnchorParams| -> Result<Self> {
            let state = EtState::fit_in(obs, fut, config.k, config.static_dist(), params, space)?;
            Ok(Self::Et(Box::new(state)))
        };
        let grouped = |moving: Frame, stationary: Frame, params: &CheckedAnchorParams| -> Result<Self> {
            let (obs, fut) = with_y_mirror(obs, fut);
            let mask = moving_mask(obs.view(), config.static_dist());
            let fit = |want: bool, frame| {
                let rows: Vec<usize> = (0..mask.len()).filter(|&i| mask[i] == want).collect();
                FrameAnchors::fit(obs.select(Axis(0), &rows).view(), fut.select(Axis(0), &rows).view(), frame, params)
            };
            Ok(Self::Grouped {
                moving: fit(true, moving)?,
                stationary: fit(false, stationary)?,
                static_dist: config.static_dist(),
            })
        };
        let checked = params.clone().check()?;
        let rotated = Frame::Normalised(NormMode::STATIC);
        match variant {
            AnchorVariant::Et => et(AnchorSpace::Et, params),
            AnchorVariant::Projected => et(AnchorSpace::Euclidean, params),
            AnchorVariant::ProjectedOneRun => et(AnchorSpace::Euclidean, &params.clone().n_runs(1)),
            AnchorVariant::Normalised => grouped(Frame::Normalised(NormMode::MOVING), rotated, &checked),
            AnchorVariant::Rotated => grouped(rotated, rotated, &checked),
            AnchorVariant::Displacement => grouped(Frame::Displacement, Frame::Displacement, &checked),
            AnchorVariant::DisplacementPooled => {
                let (obs, fut) = with_y_mirror(obs, fut);
                Ok(Self::Pooled(FrameAnchors::fit(obs.view(), fut.view(), Frame::Displacement, &checked)?))
            }
        }
    }

    /// The S anchors of every pedestrian in world coordinates.
    ///
    /// # Shapes
    /// `obs`: `(N, T_obs, 2)` → `(S, N, T_pred, 2)`.
    fn futures(&self, obs: ArrayView3<f64>) -> Result<Array4<f64>> {
        Ok(match self {
            Self::Et(state) => state.anchor_futures(obs)?,
            Self::Pooled(anchors) => anchors.futures(obs)?,
            Self::Grouped { moving, stationary, static_dist } => {
                let mask = moving_mask(obs, *static_dist);
                let (_, t_pred, _) = moving.centers().dim();
                let mut out = Array4::zeros((moving.len(), mask.len(), t_pred, 2));
                for (want, anchors) in [(true, moving), (false, stationary)] {
                    let rows: Vec<usize> = (0..mask.len()).filter(|&i| mask[i] == want).collect();
                    let paths = anchors.futures(obs.select(Axis(0), &rows).view())?;
                    for (j, &i) in rows.iter().enumerate() {
                        out.slice_mut(s![.., i, .., ..]).assign(&paths.slice(s![.., j, .., ..]));
                    }
                }
                out
            }
        })
    }
}

/// Best-of-S ADE and FDE of each variant's anchors alone on a scene's test split, fitted on
/// train + val with the cells' seed and k-means, and the number of test pedestrians.
pub fn anchor_scores(
    dataset: &str,
    variants: &[AnchorVariant],
    seed: u64,
    kmeans: KMeansAlgorithm,
    limit: Option<usize>,
) -> Result<(Vec<[f64; 2]>, usize)> {
    let config = TrainConfig { dataset: dataset.into(), seed, ..TrainConfig::default() }.validated()?;
    let train = load_split(&config, Split::Train, None)?;
    let val = load_split(&config, Split::Val, None)?;
    let test = load_split(&config, Split::Test, limit)?;
    let (obs, fut) = et_data::stack_splits(&[&train, &val]);
    let params = AnchorParams::new(config.num_samples).seed(seed).algorithm(kmeans);
    let mut scores = Vec::new();
    let mut pedestrians = 0;
    for &variant in variants {
        let fitted = Fitted::fit(variant, obs.view(), fut.view(), &config, &params)
            .with_context(|| format!("{dataset}: fitting the {} anchors", variant.key()))?;
        let (score, scored) = best_of_s(&test, |obs| fitted.futures(obs))?;
        scores.push(score);
        pedestrians = scored;
    }
    Ok((scores, pedestrians))
}

/// Mean best-of-S ADE and FDE over every pedestrian of `test` of the S paths `futures` gives each
/// scene's observation, and the number of pedestrians.
///
/// # Shapes
/// `futures`: `(N, T_obs, 2)` → `(S, N, T_pred, 2)`.
pub fn best_of_s(
    test: &SplitData,
    futures: impl Fn(ArrayView3<f64>) -> Result<Array4<f64>>,
) -> Result<([f64; 2], usize)> {
    let (mut ade, mut fde) = (Vec::new(), Vec::new());
    for scene in &test.scenes {
        let pred = futures(scene.obs.view())?;
        ade.extend(et_metrics::ade(pred.view(), scene.fut.view())?);
        fde.extend(et_metrics::fde(pred.view(), scene.fut.view())?);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    Ok(([mean(&ade), mean(&fde)], ade.len()))
}

/// Options of `cargo xtask study anchor-frames`.
#[derive(clap::Args)]
pub struct Args {
    /// Scenes, comma-separated (AVG needs all five).
    #[arg(long, value_delimiter = ',', default_value = "eth,hotel,univ,zara1,zara2")]
    datasets: Vec<String>,
    /// The k-means seed (the cells' training seed).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The k-means implementation (`linfa`: the one Table 4's anchor rows and the cells use).
    #[arg(long, default_value = "linfa", value_parser = parse_kmeans)]
    kmeans: KMeansAlgorithm,
    /// Only print the report (results/ is left as it is).
    #[arg(long)]
    report_only: bool,
    /// Where the report goes (`<out_dir>/studies/anchor-frames.{md,json}`).
    #[arg(long, default_value = "results")]
    out_dir: PathBuf,
}

/// Scores every variant on every scene, then prints and (unless `--report-only`) writes the report.
pub fn run(args: &Args) -> Result<()> {
    check_datasets(&args.datasets)?;
    let started = Instant::now();
    let mut scores = Vec::new();
    let mut scenes_json = serde_json::Map::new();
    for dataset in &args.datasets {
        let (values, pedestrians) = anchor_scores(dataset, &AnchorVariant::ALL, args.seed, args.kmeans, None)?;
        let entry: serde_json::Map<String, Value> =
            AnchorVariant::ALL.iter().zip(&values).map(|(v, value)| (v.key().to_string(), json!(value))).collect();
        eprintln!("{dataset}: {entry:?} on {pedestrians} pedestrians");
        scenes_json.insert(dataset.clone(), json!({"scores": entry, "pedestrians": pedestrians}));
        scores.push(values);
    }
    let md = report(args, &scores);
    let value = json!({
        "variants": AnchorVariant::ALL.iter().map(|v| json!({"key": v.key(), "description": v.description()})).collect::<Vec<_>>(),
        "scenes": scenes_json,
        "kmeans": args.kmeans,
        "provenance": provenance(started.elapsed().as_secs_f64(), json!({"seed": args.seed})),
    });
    finish(&md, value, &args.out_dir.join("studies").join("anchor-frames"), !args.report_only)
}

/// The markdown table: one row per variant, then the paper's two anchor rows.
///
/// # Shapes
/// `scores`: one entry per scene of `args.datasets`, each with one `[ADE, FDE]` per variant.
fn report(args: &Args, scores: &[Vec<[f64; 2]>]) -> String {
    let columns: Vec<&str> = args.datasets.iter().map(String::as_str).collect();
    let all_scenes = SCENES.iter().all(|s| columns.contains(s));
    let heading: String = columns.iter().map(|c| format!(" {} |", c.to_uppercase())).collect();
    let mut md = format!(
        "# Anchors alone, clustered in different frames (ADE/FDE in m, best of 20)\n\n\
         Produced by `cargo xtask study anchor-frames` (docs/ablations.md, Table 4's Euclidean anchor). \
         Each variant's 20 anchors are fitted on train + val (y-mirrored, seed {}, {} k-means, 10 runs \
         unless said), moving and static pedestrians each with their own anchors unless pooled, and \
         scored with zero correction on every test pedestrian.\n\n\
         | anchors |{heading}{}\n|---|{}\n",
        args.seed,
        args.kmeans.name(),
        if all_scenes { " AVG |" } else { "" },
        "---|".repeat(columns.len() + usize::from(all_scenes)),
    );
    for (v, variant) in AnchorVariant::ALL.iter().enumerate() {
        let values: Vec<[f64; 2]> = scores.iter().map(|scene| scene[v]).collect();
        md += &format!("| {} |", variant.description());
        for [a, f] in &values {
            md += &format!(" {a:.3}/{f:.3} |");
        }
        if all_scenes {
            let mean = |m: usize| values.iter().map(|x| x[m]).sum::<f64>() / values.len() as f64;
            md += &format!(" {:.3}/{:.3} |", mean(0), mean(1));
        }
        md += "\n";
    }
    for label in ["Euclidean anchor", "ET anchor"] {
        let row = TABLE4.iter().find(|r| r.label == label).expect("Table 4 has the anchor rows");
        md += &format!("| paper: {label} |");
        for scene in columns.iter().copied().chain(all_scenes.then_some("avg")) {
            let (a, f) = row.values[SCENES.iter().position(|s| *s == scene).unwrap_or(SCENES.len())];
            md += &format!(" {a:.2}/{f:.2} |");
        }
        md += "\n";
    }
    md
}

#[cfg(test)]
mod tests {
    use et_descriptor::flatten;
    use ndarray::Array2;

    use super::*;

    /// Projected anchors are the unprojected ones pushed through each group's basis: the two
    /// variants cluster the very same points in the same frames, group by group.
    #[test]
    fn projected_anchors_are_the_normalised_centres_projected_group_by_group() {
        let config = TrainConfig { dataset: "zara1".into(), ..TrainConfig::default() }.validated().expect("valid");
        let train = load_split(&config, Split::Train, Some(40)).expect("zara1 loads");
        let (obs, fut) = et_data::stack_splits(&[&train]);
        let params = AnchorParams::new(config.num_samples).algorithm(KMeansAlgorithm::Sklearn);
        let fit = |variant| Fitted::fit(variant, obs.view(), fut.view(), &config, &params).expect("fits");
        let (Fitted::Et(state), Fitted::Grouped { moving, stationary, .. }) =
            (fit(AnchorVariant::Projected), fit(AnchorVariant::Normalised))
        else {
            panic!("unexpected fitted kinds");
        };
        for (unprojected, projected, descriptor) in [
            (&moving, &state.anchors.moving, &state.space.moving),
            (&stationary, &state.anchors.stationary, &state.space.stationary),
        ] {
            let centres: Array2<f64> =
                descriptor.pred.project(flatten(unprojected.centers()).view()).expect("projects");
            let worst = (&centres - &projected.centers()).iter().fold(0.0_f64, |m, d| m.max(d.abs()));
            assert!(worst < 1e-9, "projected and unprojected anchors differ by {worst}");
        }
        // The scene's futures come back per pedestrian, each from its own group's anchors.
        let scene = &train.scenes[0];
        let paths = fit(AnchorVariant::Normalised).futures(scene.obs.view()).expect("places");
        assert_eq!(paths.dim(), (config.num_samples, scene.obs.len_of(Axis(0)), 12, 2));
    }

    #[test]
    fn an_unknown_scene_is_refused_before_any_fitting() {
        let args = Args {
            datasets: vec!["zara3".into()],
            seed: 0,
            kmeans: KMeansAlgorithm::Sklearn,
            report_only: true,
            out_dir: std::env::temp_dir(),
        };
        let error = run(&args).expect_err("zara3 is no scene").to_string();
        assert!(error.contains("zara3"), "{error}");
    }
}
