//! Parser edge cases and errors, and the cutter's rules on small hand-made recordings.

use std::path::Path;

use et_data::{Dataset, Error, SequenceConfig, Split, cut_sequences, parse_rows, quadratic_fit_sse, read_rows};

fn parse(text: &str) -> Result<Vec<et_data::Row>, Error> {
    parse_rows(text, Path::new("scene.txt"))
}

#[test]
fn tabs_spaces_crlf_blank_lines_and_missing_final_newline_are_accepted() {
    let rows = parse("0\t1\t1.5\t2.5\r\n\r\n10 1  2.5 3.5\n20\t1 3.5\t4.5").expect("valid");
    assert_eq!(rows.len(), 3);
    assert_eq!((rows[2].frame, rows[2].ped, rows[2].x, rows[2].y), (20.0, 1.0, 3.5, 4.5));
    assert_eq!(rows.iter().map(|r| r.line).collect::<Vec<_>>(), [1, 3, 4]);
}

fn malformed(text: &str) -> (usize, String) {
    match parse(text) {
        Err(Error::Malformed { path, line, expected, .. }) => {
            assert_eq!(path, Path::new("scene.txt"));
            (line, expected)
        }
        other => panic!("expected a malformed-line error, got {other:?}"),
    }
}

#[test]
fn wrong_column_count_names_the_line() {
    let (line, expected) = malformed("0 1 1.0 2.0\n10 1 2.0\n");
    assert_eq!(line, 2);
    assert!(expected.contains("4 columns"), "{expected}");
    assert_eq!(malformed("0 1 1.0 2.0 7\n").0, 1);
}

#[test]
fn non_numbers_nan_and_infinity_are_rejected_with_the_column() {
    for (text, column) in [
        ("0 a 1 2", "pedestrian id"),
        ("0 1 nan 2", "x coordinate"),
        ("x 1 1 2", "frame id"),
        ("0 1 1 inf", "y coordinate"),
    ] {
        let (line, expected) = malformed(&format!("0 9 0 0\n{text}"));
        assert_eq!(line, 2, "{text}");
        assert!(expected.contains(column), "{text}: {expected}");
    }
}

#[test]
fn error_message_names_file_line_and_expectation() {
    let message = parse("0 1 1 2\n1 2 3\n").expect_err("malformed").to_string();
    assert!(message.starts_with("scene.txt:2: expected 4 columns"), "{message}");
}

#[test]
fn unreadable_file_is_an_io_error_naming_it() {
    let message = read_rows(Path::new("/nonexistent/eigentraj.txt")).expect_err("missing").to_string();
    assert!(message.contains("/nonexistent/eigentraj.txt"), "{message}");
}

#[test]
fn empty_split_folder_is_an_error_naming_it() {
    let root = tempfile::tempdir().expect("tempdir");
    std::fs::create_dir_all(root.path().join("eth/test")).expect("mkdir");
    let err = Dataset::Eth.load(root.path(), Split::Test, &SequenceConfig::default()).expect_err("empty");
    assert!(matches!(err, Error::EmptySplit { .. }), "{err}");
    assert!(err.to_string().contains("eth/test"), "{err}");
}

#[test]
fn split_without_any_qualifying_window_is_an_error() {
    let root = tempfile::tempdir().expect("tempdir");
    let dir = root.path().join("eth/test");
    std::fs::create_dir_all(&dir).expect("mkdir");
    // One pedestrian only: no window has two.
    let text: String = (0..25).map(|t| format!("{} 1 {t} 0\n", t * 10)).collect();
    std::fs::write(dir.join("a.txt"), text).expect("write");
    let err = Dataset::Eth.load(root.path(), Split::Test, &SequenceConfig::default()).expect_err("empty");
    assert!(matches!(err, Error::EmptySplit { .. }), "{err}");
}

/// Pedestrian `ped` walking in x at `speed` per frame, over frames `from..to` (step 10).
fn walker(ped: u32, from: u32, to: u32, speed: f64) -> String {
    (from..to).map(|t| format!("{}\t{ped}\t{}\t{}\n", t * 10, f64::from(t) * speed, f64::from(ped))).collect()
}

#[test]
fn cutter_keeps_windows_with_two_pedestrians_present_throughout() {
    // Ped 1 is present in frames 0..22, ped 2 in 0..20, ped 3 in 5..22: windows start at 0, 1, 2, 3.
    let text = walker(1, 0, 22, 0.3) + &walker(2, 0, 20, 0.2) + &walker(3, 5, 22, 0.1);
    let rows = parse(&text).expect("valid");
    let scenes = cut_sequences(&rows, Path::new("scene.txt"), 0, &SequenceConfig::default()).expect("cut");
    // start 0: peds 1, 2 qualify; starts 1, 2: only ped 1 (ped 3 starts at 5) → dropped.
    assert_eq!(scenes.len(), 1);
    assert_eq!(scenes[0].ped_ids, [1.0, 2.0]);
    assert_eq!(scenes[0].obs.dim(), (2, 8, 2));
    assert_eq!(scenes[0].fut.dim(), (2, 12, 2));
    assert_eq!(scenes[0].fut[[0, 11, 0]], 19.0 * 0.3);
    assert_eq!(scenes[0].frames, (0..20).map(|t| f64::from(t * 10)).collect::<Vec<_>>());
}

#[test]
fn consecutive_unique_frames_are_time_steps_even_across_gaps() {
    // Frames 0..10 and 20..30 (a gap of 100 frame ids): still 20 consecutive unique frames.
    let text: String =
        [1, 2].iter().flat_map(|&p| (0..10).chain(20..30).map(move |t| format!("{} {p} {t} {p}\n", t * 10))).collect();
    let scenes =
        cut_sequences(&parse(&text).expect("valid"), Path::new("s"), 0, &SequenceConfig::default()).expect("cut");
    assert_eq!(scenes.len(), 1);
    let expected: Vec<f64> = (0..10).chain(20..30).map(|t| f64::from(t * 10)).collect();
    assert_eq!(scenes[0].frames, expected);
}

#[test]
fn max_step_leaves_out_the_pedestrians_that_jump_and_keeps_the_rest() {
    // Over frames 0..31 (12 windows), peds 1 and 2 walk 0.3 per step; ped 3 too, but jumps by 5
    // between steps 10 and 11; ped 4 walks 0.3 per step but is missing from steps 5..=7, so its
    // step across them is 1.2, over 4 steps.
    let mut text = walker(1, 0, 31, 0.3) + &walker(2, 0, 31, 0.3);
    for t in 0..31 {
        text += &format!("{} 3 {} 3\n", t * 10, f64::from(t) * 0.3 + if t > 10 { 5.0 } else { 0.0 });
        if !(5..=7).contains(&t) {
            text += &format!("{} 4 {} 4\n", t * 10, f64::from(t) * 0.3);
        }
    }
    let rows = parse(&text).expect("valid");
    let cut = |max_step| {
        let config = SequenceConfig { max_step, ..SequenceConfig::default() };
        cut_sequences(&rows, Path::new("s"), 0, &config).expect("cut")
    };
    assert_eq!(cut(None)[0].ped_ids, [1.0, 2.0, 3.0], "without a limit, ped 3 jumps and stays");
    for limit in [1.0, 0.31] {
        let limited = cut(Some(limit));
        assert_eq!(limited.len(), 12, "limit {limit}: every window keeps peds 1 and 2");
        assert!(limited.iter().all(|s| !s.ped_ids.contains(&3.0)), "limit {limit}: ped 3 is left out");
        let with_4: Vec<f64> = limited.iter().filter(|s| s.ped_ids.contains(&4.0)).map(|s| s.frames[0]).collect();
        assert_eq!(with_4, [80.0, 90.0, 100.0, 110.0], "limit {limit}: ped 4 stays, in the windows after its gap");
    }
    assert!(cut(Some(0.29)).is_empty(), "every pedestrian steps 0.3, so nobody is left at 0.29");
}

#[test]
fn values_are_rounded_to_four_decimals_half_to_even() {
    let text = walker(1, 0, 20, 0.123_456_78) + &walker(2, 0, 20, 0.0);
    let scenes =
        cut_sequences(&parse(&text).expect("valid"), Path::new("s"), 0, &SequenceConfig::default()).expect("cut");
    assert_eq!(scenes[0].obs[[0, 1, 0]], 0.1235);
    assert_eq!(scenes[0].obs[[0, 2, 0]], 0.2469);
}

#[test]
fn duplicate_pedestrian_in_a_frame_is_an_error_with_both_lines() {
    let text = "0 1 0 0\n0 2 0 0\n0 1 5 5\n";
    match cut_sequences(&parse(text).expect("valid"), Path::new("s.txt"), 0, &SequenceConfig::default()) {
        Err(Error::DuplicateRow { line: 3, first_line: 1, .. }) => {}
        other => panic!("expected a duplicate-row error, got {other:?}"),
    }
}

#[test]
fn nonlinear_flag_uses_quadratic_residuals() {
    // A parabola has zero quadratic residual however curved it is.
    let xs: Vec<f64> = (0..12).map(f64::from).collect();
    let ys: Vec<f64> = (0..12).map(|t| 0.3 * f64::from(t * t)).collect();
    assert!(quadratic_fit_sse(&xs, &ys) < 1e-9);
    // A zig-zag of ±0.05 has residual ≈ 12 · 0.05² = 0.03 ≥ 0.02.
    let zig: Vec<f64> = (0..12).map(|t| if t % 2 == 0 { 0.05 } else { -0.05 }).collect();
    let sse = quadratic_fit_sse(&xs, &zig);
    assert!(sse > 0.02 && sse < 0.03, "{sse}");
}

#[test]
fn dataset_and_split_names_parse_and_reject_unknown_ones() {
    assert_eq!("ZARA1".parse::<Dataset>().expect("known"), Dataset::Zara1);
    assert_eq!("val".parse::<Split>().expect("known"), Split::Val);
    let message = "zara3".parse::<Dataset>().expect_err("unknown").to_string();
    assert!(message.contains("eth, hotel, univ, zara1, zara2, sdd, gcs"), "{message}");
}

#[test]
fn an_absurd_gcs_frame_id_is_an_error_naming_the_line_not_an_endless_interpolation() {
    let root = tempfile::tempdir().expect("tempdir");
    let raw = root.path().join("gcs/raw");
    std::fs::create_dir_all(&raw).expect("dir");
    // ped_id frame x y; the third row's frame is −1e17.
    std::fs::write(raw.join("annotations.tsv"), "# ped frame x y\n1 0 10 20\n1 20 12 22\n2 -1e17 5 5\n")
        .expect("write");
    let config = SequenceConfig::default();
    let error = Dataset::Gcs.load(root.path(), Split::Train, &config).expect_err("absurd frame");
    let message = error.to_string();
    assert!(message.contains("annotations.tsv:4") && message.contains("frame id"), "{message}");
}

#[test]
fn stacking_no_scenes_gives_no_trajectories_instead_of_a_panic() {
    let (obs, fut) = et_data::stack_splits(&[]);
    assert_eq!((obs.shape()[0], fut.shape()[0]), (0, 0));
    let config = SequenceConfig::default();
    let mut split = Dataset::Zara1.load(&et_data::default_data_root(), Split::Val, &config).expect("loads");
    let full = split.num_peds();
    let empty = et_data::SplitData { scenes: Vec::new(), ..split.clone() };
    let (obs, fut) = et_data::stack_splits(&[&empty, &split, &empty]);
    assert_eq!((obs.dim(), fut.dim()), ((full, 8, 2), (full, 12, 2)));
    split.scenes.clear();
    assert_eq!(split.stacked().0.shape()[0], 0);
}

#[test]
fn every_recording_advances_by_its_datasets_frame_step() {
    // AgentFormer's loader finds an agent's next position by exact frame id, one step later.
    let root = et_data::default_data_root();
    for dataset in Dataset::ALL {
        let step = dataset.frame_step();
        for split in Split::ALL {
            let recordings = dataset.recordings(&root, split).expect("the committed data load");
            assert!(!recordings.is_empty(), "{dataset} {split}: no recording");
            let mut last_frame: std::collections::HashMap<u64, f64> = std::collections::HashMap::new();
            let mut steps = 0usize;
            for recording in &recordings {
                last_frame.clear();
                for row in &recording.rows {
                    assert_eq!(
                        row.frame % step,
                        0.0,
                        "{dataset} {split} {}: frame {}",
                        recording.path.display(),
                        row.frame
                    );
                    if let Some(previous) = last_frame.insert(row.ped.to_bits(), row.frame) {
                        steps += usize::from(row.frame - previous == step);
                    }
                }
            }
            assert!(steps > 0, "{dataset} {split}: no pedestrian is ever seen one step of {step} frames later");
        }
    }
}
