//! Testing a checkpoint runs on one libtorch thread, as its cell trained, whatever the process
//! had set before. libtorch's thread count is process-wide, hence a test binary of its own.

use et_train::{RunOptions, TrainConfig, load_trained, train};

#[test]
fn a_loaded_checkpoint_is_tested_on_one_thread_as_it_was_trained() {
    let config =
        TrainConfig { dataset: "zara1".into(), num_epochs: 1, seed: 5, batch_size: 16, ..TrainConfig::default() };
    let dir = tempfile::tempdir().expect("tempdir");
    train(&config, dir.path(), &RunOptions { scene_limit: Some(20), ..RunOptions::default() }).expect("trains");
    tch::set_num_threads(2);
    let trained = load_trained(&dir.path().join("best"), tch::Device::Cpu).expect("loads");
    assert_eq!(tch::get_num_threads(), 1, "testing runs on the training's single thread");
    assert!(trained.test(Some(3)).expect("tests").mean().ade.is_finite());
}
