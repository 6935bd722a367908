//! Property-based fuzzing of the raw-format readers: the `frame ped x y` reader and the cutter on
//! top of it, the `H_SDD.txt` ratio table, and the SDD and GCS loaders (through `Dataset::load` on
//! a temporary data folder).
//!
//! Every input must give `Ok` or a clean `Err`: no panic, no hang, no unbounded memory. Inputs are
//! both arbitrary text and near-valid files (valid rows with mutated numbers: huge, negative, NaN,
//! infinite, `-0`, 1e17 frame ids, duplicate (frame, ped) pairs, unsorted frames, few rows).
//!
//! Deterministic: a fixed seed and case count per target, no failure persistence. For a long run,
//! `EIGENTRAJ_FUZZ_CASES=100000` (cases per target) and `EIGENTRAJ_FUZZ_SEED=<u64>`.
//! The regression tests at the end keep the minimal input of every crash found.

use std::path::Path;
use std::time::Duration;

use et_data::{Dataset, Error, Row, SequenceConfig, Split, cut_sequences, parse_rows, read_rows, read_sdd_ratios};
use et_fuzz::thread_cpu_time;
use proptest::prelude::*;

/// A single case using more CPU time than this is a failure (a hang, or work out of proportion to
/// the input).
const CASE_LIMIT: Duration = Duration::from_secs(10);

/// This file's seed and shrink budget (`et_fuzz::config`).
fn fuzz_config(ci_cases: u32) -> ProptestConfig {
    et_fuzz::config(ci_cases, 0x5eed_e7da, 4096)
}

/// A number as text: mostly plausible values, often an edge case.
fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (0i64..60).prop_map(|v| v.to_string()),
        2 => (-1e4f64..1e4).prop_map(|v| format!("{v}")),
        2 => any::<f64>().prop_map(|v| format!("{v}")),
        1 => any::<f64>().prop_map(|v| format!("{v:e}")),
        1 => any::<i64>().prop_map(|v| v.to_string()),
        3 => prop::sample::select(vec![
            "NaN", "nan", "-nan", "inf", "-inf", "Infinity", "infinity", "1e17", "-1e17", "1e308", "-1e308", "1e309",
            "-0", "-0.0", "+0", "0.0", "1e-400", "4.9e-324", "9007199254740993", "18446744073709551616", "1e-7",
            "0x10", "1_000", "", "+5", ".5", "5.", "-.5", "1e", "e5", "--1", "1,5", "١", "5\u{a0}",
        ])
        .prop_map(str::to_string),
        1 => "[0-9eE+.\\-a-z]{0,8}",
    ]
}

/// A column separator: tabs and spaces of the real files, and some that are not separators.
fn separator() -> impl Strategy<Value = &'static str> {
    prop::sample::select(vec!["\t", " ", "  ", " \t", "\t\t", ",", "\u{a0}", "\u{3000}", "\u{b}", ""])
}

/// One recording as rows of tokens: pedestrians on contiguous frame ranges of a regular grid
/// (so that windows exist), then mutated, duplicated, dropped and shuffled.
fn near_valid_rows(max_frames: usize, step: i64) -> impl Strategy<Value = Vec<[String; 4]>> {
    let peds = prop::collection::vec((0..max_frames, 1..max_frames, any::<bool>()), 1..7);
    (peds, 0i64..3, prop::collection::vec((any::<prop::sample::Index>(), 0usize..4, number()), 0..5))
        .prop_map(move |(peds, origin, mutations)| {
            let mut rows: Vec<[String; 4]> = Vec::new();
            for (p, &(start, len, float_ids)) in peds.iter().enumerate() {
                for f in start..(start + len).min(max_frames) {
                    let frame = (origin + f as i64) * step;
                    let (x, y) = (1.5 + 0.4 * f as f64 + p as f64, 2.0 - 0.3 * f as f64 * (p as f64 - 2.0));
                    let (frame, ped) = if float_ids {
                        (format!("{frame}.0"), format!("{p}.0"))
                    } else {
                        (frame.to_string(), p.to_string())
                    };
                    rows.push([frame, ped, format!("{x:.4}"), format!("{y:.4}")]);
                }
            }
            for (index, column, value) in mutations {
                let row = index.index(rows.len());
                rows[row][column] = value;
            }
            rows
        })
        .prop_flat_map(|rows| {
            let n = rows.len();
            (Just(rows), prop::collection::vec((any::<prop::sample::Index>(), any::<bool>()), 0..4), 0..=n.min(3))
        })
        .prop_map(|(mut rows, edits, drop)| {
            for (index, duplicate) in edits {
                let i = index.index(rows.len());
                if duplicate {
                    // The same (frame, ped) again, with other coordinates.
                    let mut copy = rows[i].clone();
                    copy[2] = "9.25".into();
                    rows.push(copy);
                } else if rows.len() > 1 {
                    rows.remove(i);
                }
            }
            rows.truncate(rows.len() - drop.min(rows.len()));
            rows
        })
        .prop_shuffle()
}

/// Rows joined into a file's text.
fn render(rows: &[[String; 4]], sep: &str, crlf: bool, blank_lines: bool, final_newline: bool) -> String {
    let end = if crlf { "\r\n" } else { "\n" };
    let mut text = String::new();
    for (i, row) in rows.iter().enumerate() {
        if blank_lines && i % 5 == 2 {
            text.push_str("  ");
            text.push_str(end);
        }
        text.push_str(&row.join(sep));
        if final_newline || i + 1 < rows.len() {
            text.push_str(end);
        }
    }
    text
}

fn near_valid_text(max_frames: usize, step: i64) -> impl Strategy<Value = String> {
    (near_valid_rows(max_frames, step), separator(), any::<bool>(), any::<bool>(), any::<bool>())
        .prop_map(|(rows, sep, crlf, blank, last)| render(&rows, sep, crlf, blank, last))
}

/// Window lengths and filters, usually small, sometimes absurd.
fn sequence_config() -> impl Strategy<Value = SequenceConfig> {
    let len = prop_oneof![8 => 0usize..10, 1 => Just(usize::MAX), 1 => Just(usize::MAX / 2 + 1), 1 => 10usize..1000];
    let threshold = prop_oneof![Just(0.02), any::<f64>()];
    let max_step = prop_oneof![3 => Just(None), 1 => any::<f64>().prop_map(Some)];
    (len.clone(), len, 0usize..4, threshold, max_step).prop_map(
        |(obs_len, pred_len, min_peds, nonlinear_threshold, max_step)| SequenceConfig {
            obs_len,
            pred_len,
            min_peds,
            nonlinear_threshold,
            max_step,
        },
    )
}

/// Whether two rows share a (frame, ped) pair (numerically: `-0` is `0`).
fn has_duplicate(rows: &[Row]) -> bool {
    let mut keys: Vec<(f64, f64)> = rows.iter().map(|r| (r.frame + 0.0, r.ped + 0.0)).collect();
    keys.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    keys.windows(2).any(|w| w[0] == w[1])
}

/// Parses and cuts, checking the invariants of what comes back.
fn parse_and_cut(text: &str, config: &SequenceConfig) -> Result<(), TestCaseError> {
    let path = Path::new("fuzz.txt");
    let started = thread_cpu_time();
    let rows = match parse_rows(text, path) {
        Ok(rows) => rows,
        Err(Error::Malformed { path: p, line, .. }) => {
            et_fuzz::note("parse", "malformed");
            prop_assert_eq!(p, path);
            prop_assert!(line >= 1 && line <= text.lines().count(), "line {} of {}", line, text.lines().count());
            return Ok(());
        }
        Err(other) => return Err(TestCaseError::fail(format!("unexpected error {other}"))),
    };
    prop_assert!(rows.iter().all(|r| [r.frame, r.ped, r.x, r.y].iter().all(|v| v.is_finite())));
    prop_assert!(rows.len() <= text.lines().count());
    let result = cut_sequences(&rows, path, 3, config);
    let used = thread_cpu_time() - started;
    prop_assert!(used < CASE_LIMIT, "took {:?}", used);
    match result {
        Err(Error::DuplicateRow { line, first_line, .. }) => {
            et_fuzz::note("cut", "duplicate");
            prop_assert!(has_duplicate(&rows), "a duplicate reported where there is none");
            prop_assert!(first_line < line, "first at {}, again at {}", first_line, line);
        }
        Err(other) => return Err(TestCaseError::fail(format!("unexpected error {other}"))),
        Ok(scenes) => {
            et_fuzz::note("cut", if scenes.is_empty() { "ok-no-scene" } else { "ok-scenes" });
            prop_assert!(!has_duplicate(&rows), "a duplicate (frame, ped) pair was accepted");
            let frames: Vec<f64> = rows.iter().map(|r| r.frame).collect();
            for scene in &scenes {
                let n = scene.num_peds();
                prop_assert!(n >= config.min_peds);
                prop_assert_eq!(scene.source, 3);
                prop_assert_eq!(scene.obs.dim(), (n, config.obs_len, 2));
                prop_assert_eq!(scene.fut.dim(), (n, config.pred_len, 2));
                prop_assert_eq!(scene.nonlinear.len(), n);
                prop_assert!(scene.ped_ids.windows(2).all(|w| w[0] < w[1]), "ped ids {:?}", scene.ped_ids);
                prop_assert_eq!(scene.frames.len(), config.seq_len());
                prop_assert!(scene.frames.iter().all(|f| frames.contains(f)));
                prop_assert!(scene.frames.windows(2).all(|w| w[0] < w[1]), "frames {:?}", scene.frames);
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(fuzz_config(4000))]

    #[test]
    fn arbitrary_text_is_parsed_or_refused(text in prop_oneof![
        ".{0,300}",
        "[0-9 \t\r\n.eE+\\-naif]{0,300}",
        prop::collection::vec(any::<u8>(), 0..300).prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
    ], config in sequence_config()) {
        parse_and_cut(&text, &config)?;
    }

    #[test]
    fn near_valid_recordings_are_cut_or_refused(text in near_valid_text(30, 10), config in sequence_config()) {
        parse_and_cut(&text, &config)?;
    }

    #[test]
    fn near_valid_recordings_with_long_windows(text in near_valid_text(40, 1)) {
        parse_and_cut(&text, &SequenceConfig::default())?;
        parse_and_cut(&text, &SequenceConfig { obs_len: 3, pred_len: 2, min_peds: 1, ..SequenceConfig::default() })?;
    }
}

proptest! {
    #![proptest_config(fuzz_config(500))]

    #[test]
    fn arbitrary_bytes_in_a_file_are_read_or_refused(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("scene.txt");
        std::fs::write(&path, &bytes).expect("writes");
        match read_rows(&path) {
            Ok(rows) => prop_assert!(std::str::from_utf8(&bytes).is_ok() && rows.len() <= bytes.len()),
            Err(Error::Io { path: p, .. }) => prop_assert!(p == path && std::str::from_utf8(&bytes).is_err()),
            Err(Error::Malformed { path: p, .. }) => prop_assert_eq!(p, path),
            Err(other) => return Err(TestCaseError::fail(format!("unexpected error {other}"))),
        }
    }
}

/// A `H_SDD.txt` line: 13 tab-separated columns, some mutated.
fn sdd_ratio_line() -> impl Strategy<Value = String> {
    let scene = prop::sample::select(vec!["a_0.jpg", "a_1.jpg", "b_0", "", ".jpg", "a_0.jpg.jpg"]);
    let version = prop::sample::select(vec!["A", "B", "a", "", "A "]);
    let ratio = prop_oneof![4 => (1e-3f64..1.0).prop_map(|r| format!("{r}")), 1 => number()];
    (scene, version, ratio, prop::collection::vec(number(), 8), 0usize..8).prop_map(
        |(scene, version, ratio, middle, shape)| {
            let mut fields: Vec<String> = vec![scene.into(), "Scene".into(), "0".into(), version.into()];
            fields.extend(middle);
            fields.push(ratio);
            match shape {
                0 => fields.truncate(12),
                1 => fields.push("extra".into()),
                _ => {}
            }
            fields.join("\t")
        },
    )
}

fn check_ratios(text: &str) -> Result<(), TestCaseError> {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("H_SDD.txt");
    std::fs::write(&path, text).expect("writes");
    match read_sdd_ratios(&path) {
        Ok(ratios) => {
            et_fuzz::note("sdd-ratios", if ratios.is_empty() { "ok-empty" } else { "ok" });
            prop_assert!(ratios.values().all(|r| r.is_finite() && *r > 0.0));
        }
        Err(Error::Malformed { path: p, line, .. }) => {
            et_fuzz::note("sdd-ratios", "malformed");
            prop_assert!(p == path && line >= 2);
        }
        Err(other) => return Err(TestCaseError::fail(format!("unexpected error {other}"))),
    }
    Ok(())
}

proptest! {
    #![proptest_config(fuzz_config(1000))]

    #[test]
    fn sdd_ratio_tables_are_read_or_refused(
        lines in prop::collection::vec(prop_oneof![20 => sdd_ratio_line(), 1 => ".{0,80}"], 0..8),
        crlf in any::<bool>(),
    ) {
        let header = "File\tDataset\tNr\tVersion\tFeet\tInch\tMeters\tPixel X\tPixel Y\tPixel Dist\tAverage\tDiff\tRatio";
        let end = if crlf { "\r\n" } else { "\n" };
        check_ratios(&std::iter::once(header.to_string()).chain(lines).collect::<Vec<_>>().join(end))?;
    }
}

/// Loads every split of `dataset` from `root`: each must be `Ok` with consistent scenes or a
/// clean `Err`.
fn load_all(dataset: Dataset, root: &Path) -> Result<(), TestCaseError> {
    let config = SequenceConfig { obs_len: 3, pred_len: 2, min_peds: 1, ..SequenceConfig::default() };
    for split in Split::ALL {
        let started = thread_cpu_time();
        let result = dataset.load(root, split, &config);
        let used = thread_cpu_time() - started;
        prop_assert!(used < CASE_LIMIT, "{} {}: took {:?}", dataset, split, used);
        et_fuzz::note(
            &format!("load-{dataset}"),
            match &result {
                Ok(_) => "ok",
                Err(Error::Malformed { .. }) => "malformed",
                Err(Error::DuplicateRow { .. }) => "duplicate",
                Err(Error::EmptySplit { .. }) => "empty",
                Err(_) => "other-error",
            },
        );
        match result {
            Ok(data) => {
                prop_assert!(!data.scenes.is_empty());
                let (obs, fut) = data.stacked();
                prop_assert_eq!(obs.dim(), (data.num_peds(), 3, 2));
                prop_assert_eq!(fut.dim(), (data.num_peds(), 2, 2));
                prop_assert!(data.scenes.iter().all(|s| s.source < data.files.len()));
            }
            Err(Error::Malformed { .. } | Error::DuplicateRow { .. } | Error::EmptySplit { .. } | Error::Io { .. }) => {
            }
            Err(other) => return Err(TestCaseError::fail(format!("{dataset} {split}: unexpected error {other}"))),
        }
    }
    Ok(())
}

/// GCS annotations (`ped_id frame x_px y_px`, '#' comments): near-valid tracks over the whole
/// labelled range, so that the interpolation and the 6:2:2 split are reached.
fn gcs_annotations() -> impl Strategy<Value = String> {
    let track = (0i64..10_001, 1usize..6, prop::collection::vec(1i64..400, 1..6), 0i64..4);
    (
        prop::collection::vec(track, 1..5),
        prop::collection::vec((any::<prop::sample::Index>(), 0usize..4, number()), 0..4),
    )
        .prop_map(|(tracks, mutations)| {
            let mut rows: Vec<[String; 4]> = Vec::new();
            for (ped, (start, _, gaps, kind)) in tracks.iter().enumerate() {
                let mut frame = start * 10;
                for (i, gap) in gaps.iter().enumerate() {
                    let ped_id = if *kind == 3 { format!("{ped}.5") } else { (ped + 1).to_string() };
                    rows.push([ped_id, frame.to_string(), format!("{}", 500 + 7 * i), format!("{}", 120 + 5 * i)]);
                    frame += gap * if *kind == 2 { 1 } else { 10 };
                }
            }
            for (index, column, value) in mutations {
                let row = index.index(rows.len());
                rows[row][column] = value;
            }
            rows
        })
        .prop_shuffle()
        .prop_map(|rows| {
            let mut text = String::from("# ped_id\tframe\tx_px\ty_px\n");
            text.push_str(&render(&rows, "\t", false, false, true));
            text
        })
}

proptest! {
    #![proptest_config(fuzz_config(300))]

    #[test]
    fn gcs_annotations_load_or_are_refused(text in prop_oneof![4 => gcs_annotations(), 1 => near_valid_text(20, 10)]) {
        let root = tempfile::tempdir().expect("tempdir");
        std::fs::create_dir_all(root.path().join("gcs/raw")).expect("mkdir");
        std::fs::write(root.path().join("gcs/raw/annotations.tsv"), &text).expect("writes");
        load_all(Dataset::Gcs, root.path())?;
    }

    #[test]
    fn sdd_folders_load_or_are_refused(
        train in prop::collection::vec(near_valid_text(16, 12), 1..3),
        test in prop::collection::vec(near_valid_text(16, 12), 0..3),
        ratios in prop::collection::vec(sdd_ratio_line(), 0..4),
    ) {
        let root = tempfile::tempdir().expect("tempdir");
        let sdd = root.path().join("sdd");
        for (folder, texts) in [("pixel/train", &train), ("meter/test", &test)] {
            std::fs::create_dir_all(sdd.join(folder)).expect("mkdir");
            for (i, text) in texts.iter().enumerate() {
                std::fs::write(sdd.join(folder).join(format!("a_{i}.txt")), text).expect("writes");
            }
        }
        let header = "File\tDataset\tNr\tVersion\tFeet\tInch\tMeters\tPixel X\tPixel Y\tPixel Dist\tAverage\tDiff\tRatio";
        std::fs::write(sdd.join("H_SDD.txt"), std::iter::once(header.to_string()).chain(ratios).collect::<Vec<_>>().join("\n"))
            .expect("writes");
        load_all(Dataset::Sdd, root.path())?;
    }
}

// Regression tests: the minimal input of every crash the fuzzing found.

fn rows(text: &str) -> Vec<Row> {
    parse_rows(text, Path::new("regression.txt")).expect("valid rows")
}

/// `obs_len + pred_len` wrapped around (`usize::MAX + 7` became 6), so six-frame windows were cut
/// and `Array3::zeros((n, usize::MAX, 2))` panicked ("Shape too large"). The sum now saturates: no
/// recording is that long.
#[test]
fn regression_window_lengths_whose_sum_overflows_cut_no_window() {
    let text: String = (1..=8).map(|f| format!("{} 0 1.5 2.0\n", f * 10)).collect();
    for (obs_len, pred_len) in [(usize::MAX, 7), (7, usize::MAX), (usize::MAX / 2 + 1, usize::MAX / 2 + 1)] {
        let config = SequenceConfig { obs_len, pred_len, min_peds: 1, ..SequenceConfig::default() };
        assert_eq!(config.seq_len(), usize::MAX);
        assert!(cut_sequences(&rows(&text), Path::new("r.txt"), 0, &config).expect("no error").is_empty());
    }
}

/// Frames `-0` and `0` compare equal, so deduplication kept one (`-0`) while the total-order search
/// for `0` landed one past it: index out of bounds in `by_frame`. They are now one frame.
#[test]
fn regression_frames_minus_zero_and_zero_are_one_frame() {
    let config = SequenceConfig { obs_len: 1, pred_len: 0, min_peds: 2, ..SequenceConfig::default() };
    let scenes = cut_sequences(&rows("-0 1 1 1\n0 2 2 2\n"), Path::new("r.txt"), 0, &config).expect("cuts");
    assert_eq!(scenes.len(), 1);
    assert_eq!((scenes[0].frames.as_slice(), scenes[0].ped_ids.as_slice()), ([0.0].as_slice(), [1.0, 2.0].as_slice()));
}

/// Pedestrians `-0` and `0` in one frame were two rows for the duplicate check but one pedestrian
/// for the window (`==`): a scene mixing both was accepted. They are now a duplicate row.
#[test]
fn regression_pedestrians_minus_zero_and_zero_are_one_pedestrian() {
    let error = cut_sequences(&rows("40 0 1 1\n40 -0.0 2 2\n"), Path::new("r.txt"), 0, &SequenceConfig::default())
        .expect_err("one pedestrian twice in a frame");
    assert!(matches!(error, Error::DuplicateRow { line: 2, first_line: 1, .. }), "{error}");
}

/// Absurd frame ids are rejected or dropped, never iterated: the cutter only walks the distinct
/// frames present, and GCS refuses negative or fractional frames and drops those past
/// `GCS_LAST_FRAME` before interpolating (a frame of −1e17 once grew the process past 4.5 GB).
#[test]
fn absurd_frame_ids_are_not_iterated() {
    let started = thread_cpu_time();
    let text = "0 1 1 1\n1e17 1 2 2\n1e300 1 3 3\n-1e17 1 0 0\n";
    let config = SequenceConfig { obs_len: 2, pred_len: 2, min_peds: 1, ..SequenceConfig::default() };
    let scenes = cut_sequences(&rows(text), Path::new("r.txt"), 0, &config).expect("cuts");
    assert_eq!(scenes.len(), 1);
    assert_eq!(scenes[0].frames, [-1e17, 0.0, 1e17, 1e300]);
    let root = tempfile::tempdir().expect("tempdir");
    std::fs::create_dir_all(root.path().join("gcs/raw")).expect("mkdir");
    for (frames, refused) in [("0 1e17", false), ("-1e17 0", true), ("0 0.5", true), ("0 1e300", false)] {
        let (a, b) = frames.split_once(' ').expect("two frames");
        let annotations = format!("# ped_id\tframe\tx_px\ty_px\n1\t{a}\t1\t1\n1\t{b}\t2\t2\n");
        std::fs::write(root.path().join("gcs/raw/annotations.tsv"), annotations).expect("writes");
        let result = Dataset::Gcs.load(root.path(), Split::Train, &config);
        assert_eq!(matches!(result, Err(Error::Malformed { .. })), refused, "{frames}: {result:?}");
    }
    let used = thread_cpu_time() - started;
    assert!(used < Duration::from_secs(5), "took {:?}", used);
}
