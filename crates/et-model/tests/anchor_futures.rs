//! `EtState::anchor_futures` (float64, no libtorch) against the model's own reconstruction with
//! a backbone whose corrections are zero.

use et_anchors::{AnchorParams, AnchorSpace, KMeansAlgorithm};
use et_backbone::{Backbone, EtInput};
use et_data::{Dataset, SequenceConfig, Split, default_data_root};
use et_model::{EigenTrajectory, EtState, to_array4};
use tch::{Device, Kind, Tensor};

/// Corrections of zero: the model then predicts its anchors.
struct Zero {
    k: i64,
    samples: i64,
}

impl Backbone for Zero {
    fn name(&self) -> &'static str {
        "zero"
    }
    fn forward(&self, input: &EtInput, _train: bool) -> et_backbone::Result<Tensor> {
        Ok(Tensor::zeros([self.k, input.x.size()[1], self.samples], (Kind::Float, Device::Cpu)))
    }
}

#[test]
fn anchor_futures_equal_the_model_with_zero_corrections_in_both_anchor_spaces() {
    let config = SequenceConfig::default();
    let root = default_data_root();
    let (obs, fut) = Dataset::Zara1.load_stacked(&root, &[Split::Train, Split::Val], &config).expect("loads");
    let test = Dataset::Zara1.load(&root, Split::Test, &config).expect("loads");
    let params = AnchorParams::new(20).algorithm(KMeansAlgorithm::Sklearn);
    let static_dist = Dataset::Zara1.static_dist();
    let fit = |space| EtState::fit_in(obs.view(), fut.view(), 6, static_dist, &params, space).expect("fits");
    let (et, euclidean) = (fit(AnchorSpace::Et), fit(AnchorSpace::Euclidean));
    assert_ne!(et.anchors, euclidean.anchors);
    assert_eq!(et.space, euclidean.space);
    for state in [et, euclidean] {
        let model = EigenTrajectory {
            state: state.clone(),
            backbone: Box::new(Zero { k: 6, samples: 20 }),
            device: Device::Cpu,
        };
        let mut moving_seen = [false, false];
        for scene in test.scenes.iter().take(40) {
            let batch = model.prepare(scene.obs.view(), None, vec![scene.num_peds() as i64]).expect("prepares");
            let expected = to_array4(&model.forward(&batch, false).expect("forward").futures);
            let got = state.anchor_futures(scene.obs.view()).expect("anchor futures");
            assert_eq!(got.dim(), expected.dim());
            let worst = (&got - &expected).mapv(f64::abs).fold(0.0_f64, |a, &b| a.max(b));
            assert!(worst < 1e-4, "scene differs by {worst} m");
            for moving in state.space.moving_mask(scene.obs.view()) {
                moving_seen[usize::from(moving)] = true;
            }
        }
        assert_eq!(moving_seen, [true, true], "both groups must be exercised");
    }
}
