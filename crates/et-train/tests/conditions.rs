//! The test-time conditions of the paper's ablations: the non-linear subset (Table 5) and
//! Gaussian noise on the observation (Table 6), on tiny models of both spaces.

use std::path::PathBuf;
use std::sync::OnceLock;

use et_train::{NoiseTarget, ObsNoise, RunOptions, ScenePrediction, Space, TrainConfig, Trained, load_trained, train};

const TEST_SCENES: usize = 40;

/// A one-epoch model of each space on a few zara1 scenes, trained once for the whole file.
fn checkpoint(space: Space) -> PathBuf {
    static ROOT: OnceLock<tempfile::TempDir> = OnceLock::new();
    let root = ROOT.get_or_init(|| {
        let root = tempfile::tempdir().expect("tempdir");
        let options = RunOptions { scene_limit: Some(24), ..RunOptions::default() };
        let et =
            TrainConfig { dataset: "zara1".into(), num_epochs: 1, seed: 5, batch_size: 8, ..TrainConfig::default() };
        train(&et, &root.path().join("et"), &options).expect("ET trains");
        let euclidean = TrainConfig { num_epochs: 1, seed: 5, batch_size: 8, ..TrainConfig::euclidean_stgcnn("zara1") };
        train(&euclidean, &root.path().join("euclidean"), &options).expect("Euclidean trains");
        root
    });
    root.path().join(if space == Space::Et { "et" } else { "euclidean" }).join("best")
}

fn trained(space: Space) -> Trained {
    load_trained(&checkpoint(space), tch::Device::Cpu).expect("loads")
}

/// Least-squares residual sum of squares of a degree-2 polynomial in t = 0, 1, … through `y`,
/// by the normal equations (what `numpy.polyfit(t, y, 2, full=True)` returns as its residual).
fn quadratic_sse(y: &[f64]) -> f64 {
    let t: Vec<f64> = (0..y.len()).map(|i| i as f64).collect();
    let mut a = [[0.0; 4]; 3];
    for (ti, yi) in t.iter().zip(y) {
        let basis = [1.0, *ti, ti * ti];
        for r in 0..3 {
            for c in 0..3 {
                a[r][c] += basis[r] * basis[c];
            }
            a[r][3] += basis[r] * yi;
        }
    }
    for col in 0..3 {
        let pivot = (col..3).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs())).expect("rows");
        a.swap(col, pivot);
        for r in 0..3 {
            if r != col {
                let (f, pivot_row) = (a[r][col] / a[col][col], a[col]);
                for (value, pivot) in a[r].iter_mut().zip(pivot_row).skip(col) {
                    *value -= f * pivot;
                }
            }
        }
    }
    let coef: Vec<f64> = (0..3).map(|r| a[r][3] / a[r][r]).collect();
    t.iter().zip(y).map(|(ti, yi)| (yi - (coef[0] + coef[1] * ti + coef[2] * ti * ti)).powi(2)).sum()
}

/// Best-of-S ADE and FDE of one pedestrian, from the points themselves.
fn by_hand(scene: &ScenePrediction, p: usize) -> (f64, f64) {
    let (s_count, _, t_count, _) = scene.pred.dim();
    let error = |s: usize, t: usize| {
        (scene.pred[[s, p, t, 0]] - scene.fut[[p, t, 0]]).hypot(scene.pred[[s, p, t, 1]] - scene.fut[[p, t, 1]])
    };
    let ade = (0..s_count)
        .map(|s| (0..t_count).map(|t| error(s, t)).sum::<f64>() / t_count as f64)
        .fold(f64::INFINITY, f64::min);
    let fde = (0..s_count).map(|s| error(s, t_count - 1)).fold(f64::INFINITY, f64::min);
    (ade, fde)
}

#[test]
fn the_nonlinear_subset_is_exactly_the_flagged_pedestrians_metrics() {
    for space in [Space::Et, Space::Euclidean] {
        let model = trained(space);
        let scenes = model.test_predictions(Some(TEST_SCENES), model.config.seed).expect("tests");
        let (mut flagged, mut total) = (0, 0);
        let (mut ade, mut fde) = (Vec::new(), Vec::new());
        let mut subset = et_metrics::PedMetrics::default();
        for scene in &scenes {
            let n = scene.ped_ids.len();
            assert_eq!(scene.nonlinear.len(), n);
            for p in 0..n {
                // The flag is the official rule: quadratic fits to the 12 future x and y, summed SSE ≥ 0.02.
                let sse = (0..2)
                    .map(|d| {
                        quadratic_sse(&(0..scene.fut.shape()[1]).map(|t| scene.fut[[p, t, d]]).collect::<Vec<_>>())
                    })
                    .sum::<f64>();
                if (sse - 0.02).abs() > 1e-9 {
                    assert_eq!(scene.nonlinear[p], sse >= 0.02, "pedestrian {p} of a scene: SSE {sse}");
                }
                if scene.nonlinear[p] {
                    let (a, f) = by_hand(scene, p);
                    ade.push(a);
                    fde.push(f);
                }
            }
            flagged += scene.nonlinear.iter().filter(|&&f| f).count();
            total += n;
            let nl = scene.nonlinear_metrics().expect("metrics");
            let all = scene.metrics().expect("metrics");
            // Kept from the whole scene's metrics: collisions count every pedestrian of the scene.
            let kept: Vec<f64> = all.col.iter().zip(&scene.nonlinear).filter(|(_, k)| **k).map(|(c, _)| *c).collect();
            assert_eq!(nl.col, kept);
            subset.extend(nl);
        }
        assert!(flagged > 0 && flagged < total, "a subset to test: {flagged} of {total}");
        assert_eq!(subset.len(), flagged);
        for (ours, hand) in [(&subset.ade, &ade), (&subset.fde, &fde)] {
            assert_eq!(ours.len(), hand.len());
            for (a, b) in ours.iter().zip(hand.iter()) {
                assert!((a - b).abs() < 1e-9, "{space:?}: {a} vs by hand {b}");
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert!((subset.mean().ade - mean(&ade)).abs() < 1e-12);
        assert_ne!(subset.mean().ade, model.test(Some(TEST_SCENES)).expect("tests").mean().ade, "NL is not All");
    }
}

fn preds(scenes: &[ScenePrediction]) -> Vec<&ndarray::Array4<f64>> {
    scenes.iter().map(|s| &s.pred).collect()
}

#[test]
fn zero_noise_is_the_clean_test_exactly() {
    for space in [Space::Et, Space::Euclidean] {
        let model = trained(space);
        let test = model.test_split(Some(TEST_SCENES)).expect("loads");
        let seed = model.config.seed;
        let clean = model.test_predictions(Some(TEST_SCENES), seed).expect("tests");
        let zero = model
            .predictions_on(&test, seed, Some(ObsNoise { sigma: 0.0, seed: 11, target: NoiseTarget::Positions }))
            .expect("tests");
        assert_eq!(preds(&zero), preds(&clean), "{space:?}");
        for (z, c) in zero.iter().zip(&clean) {
            assert_eq!(z.noisy_obs.as_ref(), Some(&c.obs));
            assert!(c.noisy_obs.is_none());
        }
    }
}

#[test]
fn displacement_noise_moves_each_observed_step_by_sigma_and_keeps_the_last_position() {
    let model = trained(Space::Euclidean);
    let test = model.test_split(Some(TEST_SCENES)).expect("loads");
    let seed = model.config.seed;
    let sigma = 0.05;
    let noise = |target| Some(ObsNoise { sigma, seed: 4, target });
    let moved = model.predictions_on(&test, seed, noise(NoiseTarget::Displacements)).expect("tests");
    let (mut step_noise, mut position_offsets) = (Vec::new(), Vec::new());
    for scene in &moved {
        let input = scene.noisy_obs.as_ref().expect("perturbed");
        let offset = input - &scene.obs;
        let t = offset.shape()[1];
        // The last observed position, where the futures start, is the true one.
        assert!(offset.slice(ndarray::s![.., t - 1, ..]).iter().all(|&d| d == 0.0));
        // Each displacement moves by one draw: the offsets' successive differences.
        for s in 1..t {
            let step = &offset.slice(ndarray::s![.., s, ..]) - &offset.slice(ndarray::s![.., s - 1, ..]);
            step_noise.extend(step.iter().copied());
        }
        position_offsets.extend(offset.slice(ndarray::s![.., 0, ..]).iter().copied());
    }
    let std = |v: &[f64]| {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        (mean, (v.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
    };
    let (mean, step_std) = std(&step_noise);
    let n = step_noise.len() as f64;
    assert!(
        n > 1000.0 && mean.abs() < 4.0 * sigma / n.sqrt() && (step_std / sigma - 1.0).abs() < 0.1,
        "{n} {mean} {step_std}"
    );
    // The first position carries all 7 draws: σ√7.
    let (_, first_std) = std(&position_offsets);
    assert!((first_std / (sigma * 7f64.sqrt()) - 1.0).abs() < 0.2, "{first_std}");
    // Not the default target's draw, and each target repeats with its seed.
    let positions = model.predictions_on(&test, seed, noise(NoiseTarget::Positions)).expect("tests");
    assert_ne!(moved[0].noisy_obs, positions[0].noisy_obs);
    let again = model.predictions_on(&test, seed, noise(NoiseTarget::Displacements)).expect("tests");
    assert_eq!(preds(&again), preds(&moved));
}

#[test]
fn the_noise_is_gaussian_on_the_observation_only_and_its_seed_repeats_it() {
    for space in [Space::Et, Space::Euclidean] {
        let model = trained(space);
        let test = model.test_split(Some(TEST_SCENES)).expect("loads");
        let seed = model.config.seed;
        let clean = model.predictions_on(&test, seed, None).expect("tests");
        let run = |sigma: f64, noise_seed: u64| {
            model
                .predictions_on(&test, seed, Some(ObsNoise { sigma, seed: noise_seed, target: NoiseTarget::Positions }))
                .expect("tests")
        };
        let (a, again, other) = (run(0.05, 1), run(0.05, 1), run(0.05, 2));
        // The same seed repeats the draw and the predictions; another seed differs.
        assert_eq!(preds(&a), preds(&again));
        assert_eq!(
            a.iter().map(|s| &s.noisy_obs).collect::<Vec<_>>(),
            again.iter().map(|s| &s.noisy_obs).collect::<Vec<_>>()
        );
        assert_ne!(preds(&a), preds(&other));
        let mut offsets = Vec::new();
        for ((noisy, clean), other) in a.iter().zip(&clean).zip(&other) {
            // Recorded observation and ground truth stay as they are; only the input moves.
            assert_eq!(noisy.obs, clean.obs);
            assert_eq!(noisy.fut, clean.fut);
            assert_eq!(noisy.nonlinear, clean.nonlinear);
            let input = noisy.noisy_obs.as_ref().expect("perturbed");
            assert_ne!(input, other.noisy_obs.as_ref().expect("perturbed"));
            offsets.extend((input - &noisy.obs).iter().copied());
        }
        // Every observed coordinate (x and y, all 8 steps) moves, i.i.d. N(0, 0.05²).
        assert!(offsets.iter().all(|&d| d != 0.0));
        let n = offsets.len() as f64;
        let mean = offsets.iter().sum::<f64>() / n;
        let std = (offsets.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        assert!(n > 1000.0 && mean.abs() < 4.0 * 0.05 / n.sqrt() && (std / 0.05 - 1.0).abs() < 0.1, "{n} {mean} {std}");
        // The ET model is deterministic: the prediction is the model's on the perturbed input.
        if space == Space::Et {
            for scene in &a {
                assert_eq!(
                    scene.pred,
                    model.predict(scene.noisy_obs.as_ref().expect("perturbed").view()).expect("predicts")
                );
            }
        }
        // The same seed draws the same standard normals for every σ.
        let double = run(0.10, 1);
        for (d, s) in double.iter().zip(&a) {
            let (d, s) = (d.noisy_obs.as_ref().expect("noisy") - &d.obs, s.noisy_obs.as_ref().expect("noisy") - &s.obs);
            assert!(d.iter().zip(s.iter()).all(|(d, s)| (d - 2.0 * s).abs() < 1e-12));
        }
        // Noise degrades the test metrics.
        let ade = |scenes: &[ScenePrediction]| {
            let mut all = et_metrics::PedMetrics::default();
            scenes.iter().for_each(|s| all.extend(s.metrics().expect("metrics")));
            all.mean().ade
        };
        assert!(ade(&run(0.5, 3)) > ade(&clean), "{space:?}");
    }
}
