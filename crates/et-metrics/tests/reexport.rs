//! A downstream crate uses the metrics through the re-exported `ndarray`, with none of its own.

use et_metrics::ndarray::{Array3, Array4};

#[test]
fn the_re_exported_ndarray_is_the_one_the_api_takes() {
    let gt = Array3::<f64>::zeros((1, 12, 2));
    let pred = Array4::<f64>::zeros((20, 1, 12, 2));
    let metrics = et_metrics::PedMetrics::of_scene(pred.view(), gt.view(), 0.2).expect("scores");
    assert_eq!(metrics.ade, vec![0.0]);
}
