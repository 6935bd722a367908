//! The original (Euclidean) PECNet: shapes, size, normalisation, the loss against a hand
//! computation, the time reversal, the §3.4 protocol, the scene mask, errors, determinism and
//! that it learns one real zara1 batch.

use et_data::{Dataset, SequenceConfig, Split, default_data_root};
use et_pecnet::{DATA_SCALE_ETH_UCY, EuclideanPecnet, PecnetConfig, PecnetInput, PecnetTrainOutput, time_reversed};
use tch::nn::{self, OptimizerConfig, VarStore};
use tch::{Device, Kind, Tensor};

const OPTIONS: (Kind, Device) = (Kind::Float, Device::Cpu);

/// Tests of this binary run on several threads and share libtorch's global generator (weights,
/// walks, draws): each holds this lock while it uses it, so that a seed gives the same numbers.
fn generator() -> std::sync::MutexGuard<'static, ()> {
    static GENERATOR: std::sync::Mutex<()> = std::sync::Mutex::new(());
    GENERATOR.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn pecnet(vs: &VarStore) -> EuclideanPecnet {
    EuclideanPecnet::new(&vs.root(), 8, 12, &PecnetConfig::default(), DATA_SCALE_ETH_UCY).expect("builds")
}

/// Random walks of `n` pedestrians in metres around (5, 3): `(N, 8, 2)` and `(N, 12, 2)`.
fn walks(n: i64) -> (Tensor, Tensor) {
    let steps = (Tensor::randn([n, 20, 2], OPTIONS) * 0.3).cumsum(1, Kind::Float) + Tensor::from_slice(&[5.0f32, 3.0]);
    (steps.narrow(1, 0, 8), steps.narrow(1, 8, 12))
}

fn values(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).expect("values")
}

fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

#[test]
fn every_path_has_the_originals_shapes() {
    let _generator = generator();
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let model = pecnet(&vs);
    assert_eq!((model.obs_len(), model.pred_len(), model.zdim(), model.data_scale()), (8, 12, 16, 170.0));
    for (n, sizes) in [(1, vec![1]), (7, vec![3, 4])] {
        let (obs, fut) = walks(n);
        let input = model.input(&obs, Some(&fut), &sizes).expect("input");
        assert_eq!(input.past.size(), [n, 16]);
        assert_eq!(
            (input.initial_pos.size(), input.origin.size(), input.mask.size()),
            (vec![n, 2], vec![n, 2], vec![n, n])
        );
        assert_eq!(input.dest.as_ref().map(Tensor::size), Some(vec![n, 2]));
        assert_eq!(input.future.as_ref().map(Tensor::size), Some(vec![n, 22]));
        let out = model.forward_train(&input, &Tensor::randn([n, 16], OPTIONS)).expect("training forward");
        assert_eq!((out.dest.size(), out.mu.size(), out.logvar.size()), (vec![n, 2], vec![n, 16], vec![n, 16]));
        assert_eq!(out.future.size(), [n, 22]);
        let loss = model.loss(&input, &out).expect("loss");
        for term in [&loss.total, &loss.rcl, &loss.kld, &loss.adl] {
            assert!(term.size().is_empty() && term.double_value(&[]).is_finite());
        }
        let destinations = model.destinations(&input, &Tensor::randn([20, n, 16], OPTIONS)).expect("destinations");
        assert_eq!(destinations.size(), [20, n, 2]);
        let paths = model.trajectories(&input, &destinations).expect("trajectories");
        assert_eq!(paths.size(), [20, n, 12, 2]);
        // Each future ends at its destination; `predict` is one of them.
        assert_eq!(max_diff(&paths.select(2, 11), &destinations), 0.0);
        assert!(paths.get(3).allclose(
            &model.predict(&input, &destinations.get(3)).expect("predict"),
            1e-6,
            1e-6,
            false
        ));
        assert_eq!(model.to_world(&input, &paths).size(), [20, n, 12, 2]);
        let errors = model.protocol(&input, &destinations).expect("protocol");
        assert_eq!((errors.ade.size(), errors.fde.size()), (vec![n], vec![n]));
        // Without the future there is no ground truth, and still predictions.
        let observed = model.input(&obs, None, &sizes).expect("observation alone");
        assert!(observed.dest.is_none() && observed.future.is_none());
        assert!(model.protocol(&observed, &destinations).is_err());
        assert!(model.forward_train(&observed, &Tensor::randn([n, 16], OPTIONS)).is_err());
        assert_eq!(model.trajectories(&observed, &destinations).expect("paths").size(), [20, n, 12, 2]);
    }
}

#[test]
fn it_has_2099692_parameters_under_the_official_names() {
    let _generator = generator();
    tch::manual_seed(1);
    let vs = VarStore::new(Device::Cpu);
    let model = pecnet(&vs);
    let vars = vs.variables();
    let count = |prefix: &str| -> i64 {
        vars.iter().filter(|(name, _)| name.starts_with(prefix)).map(|(_, v)| v.numel() as i64).sum()
    };
    assert_eq!(count(""), 2_099_692, "euclidean-baselines.md §3.6");
    // §3.6's break-down: decoder 1.086M, predictor 0.698M, E_p 0.144M, pooling 0.169M.
    assert_eq!((count("decoder."), count("predictor."), count("encoder_past.")), (1_085_954, 697_622, 144_144));
    assert_eq!(count("non_local_theta.") + count("non_local_phi.") + count("non_local_g."), 169_186);
    let shape = |name: &str| vars[name].size();
    assert_eq!(shape("encoder_past.layers.0.weight"), [512, 16]);
    assert_eq!(shape("encoder_dest.layers.0.weight"), [8, 2]);
    assert_eq!(shape("encoder_latent.layers.2.weight"), [32, 50]);
    assert_eq!(shape("decoder.layers.3.weight"), [2, 1024]);
    assert_eq!(shape("non_local_g.layers.3.weight"), [34, 64]);
    assert_eq!(shape("predictor.layers.3.weight"), [22, 256]);

    // The training loss reaches every parameter (the ET bridge leaves the CVAE unused).
    let (obs, fut) = walks(5);
    let input = model.input(&obs, Some(&fut), &[2, 3]).expect("input");
    let out = model.forward_train(&input, &Tensor::randn([5, 16], OPTIONS)).expect("forward");
    model.loss(&input, &out).expect("loss").total.backward();
    for (name, var) in &vars {
        assert!(var.grad().defined(), "{name} gets no gradient");
    }
}

/// Two pedestrians whose first observed points are (1, 2) and (−3, 0.5): every intermediate
/// future point lies (0.01, 0.02) m from the first observed point, the endpoints (0.1, 0) and
/// (0, 0.2) m away; the observations move by (0.05, 0) m per step.
fn tiny_batch() -> (Tensor, Tensor) {
    let first = [[1.0f32, 2.0], [-3.0, 0.5]];
    let mut obs = Vec::new();
    let mut fut = Vec::new();
    for (p, [x, y]) in first.iter().enumerate() {
        for t in 0..8 {
            obs.extend([x + 0.05 * t as f32, *y]);
        }
        for t in 0..12 {
            let offset = match (t, p) {
                (11, 0) => [0.1, 0.0],
                (11, _) => [0.0, 0.2],
                _ => [0.01, 0.02],
            };
            fut.extend([x + offset[0], y + offset[1]]);
        }
    }
    (Tensor::from_slice(&obs).view([2, 8, 2]), Tensor::from_slice(&fut).view([2, 12, 2]))
}

#[test]
fn normalisation_subtracts_the_first_point_and_scales_by_170() {
    let _generator = generator();
    let vs = VarStore::new(Device::Cpu);
    let model = pecnet(&vs);
    let (obs, fut) = tiny_batch();
    let input = model.input(&obs, Some(&fut), &[1, 1]).expect("input");
    // Interleaved [x₁, y₁, …, x₈, y₈]: the first pedestrian's x grows by 0.05 · 170 = 8.5 per step.
    let past = values(&input.past.get(0));
    let expected: Vec<f64> = (0..8).flat_map(|t| [8.5 * t as f64, 0.0]).collect();
    assert!(past.iter().zip(&expected).all(|(a, b)| (a - b).abs() < 1e-4), "{past:?}");
    assert!(values(&input.dest.expect("dest")).iter().zip([17.0, 0.0, 0.0, 34.0]).all(|(a, b)| (a - b).abs() < 1e-4));
    let future = values(&input.future.expect("future"));
    assert_eq!(future.len(), 44);
    assert!(future.chunks(2).all(|p| (p[0] - 1.7).abs() < 1e-4 && (p[1] - 3.4).abs() < 1e-4), "{future:?}");
    // initial_pos: the absolute last observed point / 1000, neither shifted nor scaled.
    let initial = values(&input.initial_pos);
    assert!(initial.iter().zip([1.35e-3, 2e-3, -2.65e-3, 5e-4]).all(|(a, b)| (a - b).abs() < 1e-7), "{initial:?}");
    assert_eq!(values(&input.origin), [1.0, 2.0, -3.0, 0.5]);
    assert_eq!(values(&input.mask), [1.0, 0.0, 0.0, 1.0], "one pedestrian per scene");
}

/// §3.3 by hand on the tiny batch, in ×170 units: with d̂ = 0 and the predicted points at 0, RCL
/// = (17² + 0 + 0 + 34²)/4 = 361.25 and ADL = (1.7² + 3.4²)/2 = 7.225 (means); with μ and
/// log σ² zero but μ₀₀ = 2 and log σ²₁₃ = ln 2, KLD = −½ ((1 − 4 − 1) + (1 + ln 2 − 2)) =
/// 2.5 − ½ ln 2 (a sum over the batch and the 16 dimensions).
#[test]
fn the_loss_is_mean_rcl_plus_summed_kld_plus_mean_adl() {
    let _generator = generator();
    let vs = VarStore::new(Device::Cpu);
    let model = pecnet(&vs);
    let (obs, fut) = tiny_batch();
    let input = model.input(&obs, Some(&fut), &[2]).expect("input");
    let (mu, logvar) = (Tensor::zeros([2, 16], OPTIONS), Tensor::zeros([2, 16], OPTIONS));
    let _ = mu.get(0).get(0).fill_(2.0);
    let _ = logvar.get(1).get(3).fill_(2f64.ln());
    let out =
        PecnetTrainOutput { dest: Tensor::zeros([2, 2], OPTIONS), mu, logvar, future: Tensor::zeros([2, 22], OPTIONS) };
    let loss = model.loss(&input, &out).expect("loss");
    let kld = 2.5 - 0.5 * 2f64.ln();
    for (name, got, want) in [
        ("rcl", &loss.rcl, 361.25),
        ("adl", &loss.adl, 7.225),
        ("kld", &loss.kld, kld),
        ("total", &loss.total, 361.25 + 7.225 + kld),
    ] {
        let got = got.double_value(&[]);
        assert!((got - want).abs() < 1e-4 * want, "{name}: {got} vs {want}");
    }
}

#[test]
fn time_reversal_reads_the_whole_window_backwards() {
    let _generator = generator();
    // Point t (0-based over the 20 frames) of pedestrian p is (t, 100 p).
    let window = Tensor::stack(
        &[0, 1].map(|p| {
            Tensor::stack(&(0..20).map(|t| Tensor::from_slice(&[t as f32, 100.0 * p as f32])).collect::<Vec<_>>(), 0)
        }),
        0,
    );
    let (obs, fut) = (window.narrow(1, 0, 8), window.narrow(1, 8, 12));
    let (rev_obs, rev_fut) = time_reversed(&obs, &fut);
    assert_eq!((rev_obs.size(), rev_fut.size()), (vec![2, 8, 2], vec![2, 12, 2]));
    // obs ← frames 20…13, future ← 12…1 (1-based).
    assert_eq!(values(&rev_obs.get(1).select(1, 0)), [19.0, 18.0, 17.0, 16.0, 15.0, 14.0, 13.0, 12.0]);
    assert_eq!(values(&rev_fut.get(0).select(1, 0)), [11.0, 10.0, 9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 2.0, 1.0, 0.0]);
    assert_eq!(values(&rev_obs.get(1).select(1, 1)), [100.0; 8], "pedestrians stay apart");
    let (back_obs, back_fut) = time_reversed(&rev_obs, &rev_fut);
    assert!(back_obs.equal(&obs) && back_fut.equal(&fut), "twice is the identity");
}

/// §3.4 on hand-made destinations: per pedestrian the one closest to the true endpoint, FDE its
/// distance / 170, ADE that of the single `predict` through the picked ones.
#[test]
fn the_protocol_picks_each_destination_by_the_true_endpoint() {
    let _generator = generator();
    tch::manual_seed(4);
    let vs = VarStore::new(Device::Cpu);
    let model = pecnet(&vs);
    let (obs, fut) = tiny_batch();
    let input = model.input(&obs, Some(&fut), &[2]).expect("input");
    // True endpoints (17, 0) and (0, 34); sample 1 is best for pedestrian 0 (off by 3), sample 2
    // for pedestrian 1 (off by 5: a 3-4-5 triangle).
    #[rustfmt::skip]
    let destinations = Tensor::from_slice(&[
        40.0f32, 0.0,   0.0, 0.0,
        17.0, 3.0,      50.0, 50.0,
        -20.0, 0.0,     3.0, 38.0,
    ])
    .view([3, 2, 2]);
    let errors = model.protocol(&input, &destinations).expect("protocol");
    let fde = values(&errors.fde);
    assert!((fde[0] - 3.0 / 170.0).abs() < 1e-7 && (fde[1] - 5.0 / 170.0).abs() < 1e-7, "{fde:?}");
    let picked = Tensor::from_slice(&[17.0f32, 3.0, 3.0, 38.0]).view([2, 2]);
    let path = model.predict(&input, &picked).expect("predict");
    let truth = Tensor::cat(
        &[input.future.as_ref().expect("future").view([2, 11, 2]), input.dest.as_ref().expect("dest").unsqueeze(1)],
        1,
    );
    let ade =
        values(&(path - truth).square().sum_dim_intlist(2, false, Kind::Float).sqrt().mean_dim(1, false, Kind::Float));
    let got = values(&errors.ade);
    for p in 0..2 {
        assert!((got[p] - ade[p] / 170.0).abs() < 1e-6, "pedestrian {p}: {} vs {}", got[p], ade[p] / 170.0);
    }
}

#[test]
fn pooling_stays_within_each_scene_of_a_batch() {
    let _generator = generator();
    tch::manual_seed(5);
    let vs = VarStore::new(Device::Cpu);
    let model = pecnet(&vs);
    let (obs, fut) = walks(8);
    let sizes = [3i64, 1, 4];
    let destinations = Tensor::randn([4, 8, 2], OPTIONS) * 50.0;
    let together =
        model.trajectories(&model.input(&obs, Some(&fut), &sizes).expect("input"), &destinations).expect("batch");
    let mut start = 0;
    for &n in &sizes {
        let part = |t: &Tensor| t.narrow(0, start, n);
        let alone = model.input(&part(&obs), Some(&part(&fut)), &[n]).expect("one scene");
        let paths = model.trajectories(&alone, &destinations.narrow(1, start, n)).expect("scene");
        assert!(paths.allclose(&together.narrow(1, start, n), 1e-4, 1e-4, false), "scene at {start} sees others");
        start += n;
    }
    let mixed = model.trajectories(&model.input(&obs, Some(&fut), &[8]).expect("one scene"), &destinations).expect("8");
    assert!(!mixed.allclose(&together, 1e-4, 1e-4, false), "pooling has no effect");
}

#[test]
fn wrong_inputs_are_errors_not_panics() {
    let _generator = generator();
    let vs = VarStore::new(Device::Cpu);
    let model = pecnet(&vs);
    let (obs, fut) = walks(4);
    let ok = model.input(&obs, Some(&fut), &[4]).expect("input");
    let bad_inputs: [(&str, Result<PecnetInput, et_pecnet::Error>); 6] = [
        ("7 steps", model.input(&obs.narrow(1, 0, 7), None, &[4])),
        ("float64", model.input(&obs.to_kind(Kind::Double), None, &[4])),
        ("no pedestrians", model.input(&obs.narrow(0, 0, 0), None, &[])),
        ("sizes that do not sum to N", model.input(&obs, None, &[2, 1])),
        ("a negative size", model.input(&obs, None, &[5, -1])),
        ("a future of another N", model.input(&obs, Some(&fut.narrow(0, 0, 3)), &[4])),
    ];
    for (what, result) in bad_inputs {
        assert!(result.is_err(), "{what}");
    }
    assert!(model.forward_train(&ok, &Tensor::zeros([4, 15], OPTIONS)).is_err(), "eps of the wrong width");
    assert!(model.destinations(&ok, &Tensor::zeros([20, 3, 16], OPTIONS)).is_err(), "z of another N");
    assert!(model.trajectories(&ok, &Tensor::zeros([20, 4, 3], OPTIONS)).is_err(), "3-D destinations");
    assert!(model.protocol(&ok, &Tensor::zeros([0, 4, 2], OPTIONS)).is_err(), "no samples");
    for (obs_len, pred_len, scale) in [(0, 12, 170.0), (8, 1, 170.0), (8, 12, 0.0), (8, 12, f64::NAN)] {
        let vs = VarStore::new(Device::Cpu);
        assert!(EuclideanPecnet::new(&vs.root(), obs_len, pred_len, &PecnetConfig::default(), scale).is_err());
    }
    let zero_width = PecnetConfig { dec_size: vec![1024, 0], ..PecnetConfig::default() };
    let error = EuclideanPecnet::new(&(vs.root() / "other"), 8, 12, &zero_width, 170.0).expect_err("zero width");
    assert!(error.to_string().contains("dec_size"), "{error}");
}

#[test]
fn the_same_seed_gives_the_same_model_and_output() {
    let _generator = generator();
    let run = |seed: i64| {
        tch::manual_seed(seed);
        let vs = VarStore::new(Device::Cpu);
        let model = pecnet(&vs);
        let (obs, fut) = walks(5);
        let input = model.input(&obs, Some(&fut), &[5]).expect("input");
        let out = model.forward_train(&input, &Tensor::randn([5, 16], OPTIONS)).expect("forward");
        model.loss(&input, &out).expect("loss").total.double_value(&[])
    };
    assert_eq!(run(7), run(7));
    assert_ne!(run(7), run(8));
}

/// The first zara1 training scenes, whole, up to at least 24 pedestrians: `(N, 8, 2)`,
/// `(N, 12, 2)` in metres and the scene sizes.
fn zara1_batch() -> (Tensor, Tensor, Vec<i64>) {
    let data = Dataset::Zara1.load(&default_data_root(), Split::Train, &SequenceConfig::default()).expect("zara1");
    let positions = |a: &et_data::ndarray::Array3<f64>| {
        let (n, t, _) = a.dim();
        Tensor::from_slice(&a.iter().map(|&v| v as f32).collect::<Vec<_>>()).view([n as i64, t as i64, 2])
    };
    let (mut obs, mut fut, mut sizes) = (Vec::new(), Vec::new(), Vec::new());
    for scene in data.scenes.iter().step_by(50) {
        obs.push(positions(&scene.obs));
        fut.push(positions(&scene.fut));
        sizes.push(scene.num_peds() as i64);
        if sizes.iter().sum::<i64>() >= 24 {
            break;
        }
    }
    (Tensor::cat(&obs, 0), Tensor::cat(&fut, 0), sizes)
}

#[test]
fn it_overfits_one_real_zara1_batch_with_the_originals_optimizer() {
    let _generator = generator();
    let (obs, fut, sizes) = zara1_batch();
    let n = sizes.iter().sum::<i64>();
    assert!(sizes.len() >= 2, "several scenes: {sizes:?}");
    tch::set_num_threads(1);
    tch::manual_seed(20);
    let vs = VarStore::new(Device::Cpu);
    let model = pecnet(&vs);
    let input = model.input(&obs, Some(&fut), &sizes).expect("input");
    // §3.3: Adam(lr 3e-4), no decay, no clipping; a fresh ε every step, as in training.
    let mut optimizer = nn::Adam::default().build(&vs, 3e-4).expect("Adam");
    let mut losses = Vec::with_capacity(100);
    for _ in 0..100 {
        let out = model.forward_train(&input, &Tensor::randn([n, 16], OPTIONS)).expect("forward");
        let loss = model.loss(&input, &out).expect("loss");
        losses.push([&loss.total, &loss.rcl, &loss.adl].map(|t| t.double_value(&[])));
        optimizer.zero_grad();
        loss.total.backward();
        optimizer.step();
    }
    let mean = |range: std::ops::Range<usize>, i: usize| {
        losses[range.clone()].iter().map(|l| l[i]).sum::<f64>() / range.len() as f64
    };
    let (start, end) = (losses[0][0], mean(90..100, 0));
    println!(
        "zara1 batch of {} scenes, N = {n}: loss {start:.1} → {end:.1} (RCL {:.1} → {:.1}, ADL {:.1} → {:.1})",
        sizes.len(),
        losses[0][1],
        mean(90..100, 1),
        losses[0][2],
        mean(90..100, 2)
    );
    assert!(end < start / 10.0, "loss {start:.1} → {end:.1}: {losses:?}");
    assert!(mean(90..100, 1) < losses[0][1] / 5.0 && mean(90..100, 2) < losses[0][2] / 5.0, "both RCL and ADL fall");
}
