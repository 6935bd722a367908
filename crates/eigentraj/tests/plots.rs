//! `eigentraj plot`: every figure renders as a PNG of the expected size and an SVG whose text
//! names every series, and bad inputs are errors that say what is wrong.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn eigentraj(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_eigentraj")).args(args).output().expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A committed path of the workspace.
fn workspace(path: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(path).to_string_lossy().into_owned()
}

/// The committed ET STGCNN run on zara1 and its best checkpoint.
fn et_run() -> String {
    workspace("results/cells/stgcnn-et-zara1-s0/run")
}

fn utf8(p: &Path) -> &str {
    p.to_str().expect("utf8 path")
}

/// The width and height of a PNG, after checking its signature and header chunk.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bytes.len() > 10_000, "{} is only {} bytes", path.display(), bytes.len());
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}: not a PNG", path.display());
    assert_eq!(&bytes[12..16], b"IHDR", "{}: no header chunk", path.display());
    let word = |at: usize| u32::from_be_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
    (word(16), word(20))
}

/// An SVG document as text, after checking that it is one.
fn svg(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(text.starts_with("<svg") && text.trim_end().ends_with("</svg>"), "{}: not an SVG", path.display());
    text
}

/// The text of every `<text>` element, in order.
fn texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|t| {
            let body = &t[t.find('>')? + 1..];
            Some(body[..body.find("</text>")?].trim().to_string())
        })
        .collect()
}

fn assert_has(texts: &[String], wanted: &[&str]) {
    for w in wanted {
        assert!(texts.iter().any(|t| t == w), "no text {w:?} in {texts:?}");
    }
}

/// Strokes of the data lines (polylines at least 2 px wide) in document order.
fn wide_strokes(svg: &str) -> Vec<String> {
    svg.split("<polyline")
        .skip(1)
        .filter_map(|p| {
            let tag = &p[..p.find('>')?];
            let attr = |name: &str| {
                let at = tag.find(&format!("{name}=\""))? + name.len() + 2;
                Some(tag[at..at + tag[at..].find('"')?].to_string())
            };
            let width: f64 = attr("stroke-width")?.parse().ok()?;
            (width >= 2.0).then(|| attr("stroke")).flatten()
        })
        .collect()
}

/// Whether, in every panel (the part of `svg` after each caption that starts with `caption`, up
/// to the legend frame), the black ground truth is drawn after every coloured line.
fn truth_on_top(svg: &str, caption: &str, panels: usize) -> bool {
    let legend = svg.rfind("<rect").expect("a legend frame");
    let sections: Vec<&str> = svg[..legend].split(caption).skip(1).collect();
    assert_eq!(sections.len(), panels, "panels captioned {caption:?}");
    sections.iter().all(|s| {
        let strokes = wide_strokes(s);
        let first_black = strokes.iter().position(|c| c == "#000000");
        first_black.is_some_and(|b| strokes[b..].iter().all(|c| c == "#000000"))
    })
}

#[test]
fn predictions_render_with_samples_best_of_20_and_ground_truth_on_top() {
    let dir = tempfile::tempdir().expect("tempdir");
    let checkpoint = format!("{}/best", et_run());
    let o = eigentraj(&[
        "plot",
        "predictions",
        "--checkpoint",
        &checkpoint,
        "--scenes",
        "70,160",
        "--out-dir",
        utf8(dir.path()),
        "--name",
        "fig5",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Two panels of 560 x 600 side by side under the title, above the legend.
    assert_eq!(png_size(&dir.path().join("fig5.png")), (1120, 739));
    let doc = svg(&dir.path().join("fig5.svg"));
    let t = texts(&doc);
    assert_has(
        &t,
        &["observed (8 steps)", "ground truth (12 steps)", "20 samples", "best of 20 (lowest ADE)", "x (m)", "y (m)"],
    );
    assert!(t.iter().any(|s| s.starts_with("test scene 70 (crowds_zara01, frame 700)")), "{t:?}");
    assert!(t.iter().any(|s| s.starts_with("5 pedestrians; best of 20: ADE")), "{t:?}");
    // Scene 70 has 5 pedestrians and scene 160 has 4: 20 translucent samples each.
    assert_eq!(doc.matches("opacity=\"0.3\"").count(), 20 * 9);
    assert!(truth_on_top(&doc, "test scene ", 2));
}

#[test]
fn predictions_of_one_scene_pick_the_best_by_fde_when_asked() {
    let dir = tempfile::tempdir().expect("tempdir");
    let checkpoint = format!("{}/best", et_run());
    let o = eigentraj(&[
        "plot",
        "predictions",
        "--checkpoint",
        &checkpoint,
        "--scenes",
        "240",
        "--best-by",
        "fde",
        "--out",
        utf8(dir.path()),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // The default name; one panel, the legend wrapped into a taller strip.
    assert_eq!(png_size(&dir.path().join("predictions-zara1.png")), (560, 769));
    let t = texts(&svg(&dir.path().join("predictions-zara1.svg")));
    assert_has(&t, &["best of 20 (lowest FDE)"]);
}

#[test]
fn predictions_refuse_a_scene_outside_the_test_split_and_write_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let checkpoint = format!("{}/best", et_run());
    let o = eigentraj(&[
        "plot",
        "predictions",
        "--checkpoint",
        &checkpoint,
        "--scenes",
        "3,602",
        "--out",
        utf8(dir.path()),
    ]);
    assert!(!o.status.success());
    let message = stderr(&o);
    assert!(message.contains("test scene 602 is out of range: the zara1 test split has 602 scenes"), "{message}");
    assert_eq!(std::fs::read_dir(dir.path()).expect("dir").count(), 0);
}

#[test]
fn predictions_name_a_missing_checkpoint() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("no-such-run");
    let o = eigentraj(&["plot", "predictions", "--checkpoint", utf8(&missing), "--scenes", "0"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains(utf8(&missing)), "{}", stderr(&o));
}

#[test]
fn history_shows_both_curves_the_best_epoch_and_integer_epochs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let o = eigentraj(&["plot", "history", "--run", &et_run(), "--out", utf8(dir.path())]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(png_size(&dir.path().join("history-stgcnn-et-zara1.png")), (1500, 600));
    let t = texts(&svg(&dir.path().join("history-stgcnn-et-zara1.svg")));
    assert_has(
        &t,
        &[
            "epoch",
            "validation min-FDE (m)",
            "validation min-FDE, best of 20 (m)",
            "best epoch 16",
            "best validation 0.367 m",
            "learning rate × 0.5",
        ],
    );
    assert!(t.iter().any(|s| s.starts_with("training loss (")), "{t:?}");
    // 256 epochs: ticks every 50, integers.
    assert_has(&t, &["0", "50", "100", "150", "200", "250"]);
    assert!(!t.iter().any(|s| s == "12.5" || s == "0.0"), "{t:?}");
}

#[test]
fn history_draws_the_loss_terms_when_the_record_has_them() {
    let dir = tempfile::tempdir().expect("tempdir");
    // The committed record predates term logging: give every epoch terms that sum to its loss.
    let text = std::fs::read_to_string(Path::new(&et_run()).join("latest/state.json")).expect("record");
    let mut record: serde_json::Value = serde_json::from_str(&text).expect("json");
    for epoch in record["history"].as_array_mut().expect("history") {
        let loss = epoch["train_loss"].as_f64().expect("loss");
        epoch["train_terms"] = serde_json::json!({"coeff": 0.2 * loss, "ade": 0.3 * loss, "fde": 0.5 * loss});
    }
    let state = dir.path().join("state.json");
    std::fs::write(&state, record.to_string()).expect("write");
    let o = eigentraj(&["plot", "history", "--run", utf8(&state), "--out", utf8(dir.path()), "--name", "h"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let t = texts(&svg(&dir.path().join("h.svg")));
    assert_has(&t, &["training loss terms per epoch", "term ade", "term coeff", "term fde"]);
}

#[test]
fn history_of_a_euclidean_run_names_its_nll() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = workspace("results/cells/stgcnn-euclidean-zara1-s0/run");
    let o = eigentraj(&["plot", "history", "--run", &run, "--out", utf8(dir.path()), "--name", "h"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(png_size(&dir.path().join("h.png")), (1500, 600));
    let t = texts(&svg(&dir.path().join("h.svg")));
    assert_has(&t, &["validation NLL (bivariate Gaussian)", "training loss (bivariate Gaussian NLL)"]);
}

#[test]
fn history_refuses_bad_run_folders_naming_them() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fails = |run: &Path| {
        let o = eigentraj(&["plot", "history", "--run", utf8(run), "--out", utf8(&dir.path().join("out"))]);
        assert!(!o.status.success(), "{} accepted", run.display());
        stderr(&o)
    };
    let missing = dir.path().join("missing");
    let message = fails(&missing);
    assert!(message.contains("no such run folder") && message.contains(utf8(&missing)), "{message}");

    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).expect("mkdir");
    let message = fails(&empty);
    assert!(message.contains("no run record here") && message.contains("latest/state.json"), "{message}");

    let broken: PathBuf = dir.path().join("broken");
    std::fs::create_dir_all(broken.join("latest")).expect("mkdir");
    std::fs::write(broken.join("latest/state.json"), "{\"epochs_done\": ").expect("write");
    let message = fails(&broken);
    assert!(message.contains("broken/latest/state.json"), "{message}");

    let fresh = dir.path().join("fresh/state.json");
    std::fs::create_dir_all(dir.path().join("fresh")).expect("mkdir");
    let record = r#"{"version": 2, "epochs_done": 0, "best_val": null, "best_epoch": null, "history": [],
        "init_seconds": 0.0, "val_metric": "min_fde"}"#;
    std::fs::write(&fresh, record).expect("write");
    let message = fails(&fresh);
    assert!(message.contains("fresh/state.json") && message.contains("no epochs"), "{message}");
    assert!(!dir.path().join("out").exists());
}

#[test]
fn descriptor_figures_have_axis_titles_integer_time_ticks_and_complete_legends() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = utf8(dir.path());
    let o = eigentraj(&["plot", "eigenvectors", "--dataset", "zara1", "--out", out]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(png_size(&dir.path().join("eigenvectors-zara1.png")), (1620, 920));
    let t = texts(&svg(&dir.path().join("eigenvectors-zara1.svg")));
    assert_has(
        &t,
        &["future time step (0.4 s)", "x (normalised)", "y (normalised)", "first future step (t = 1)", "u1", "u6"],
    );
    // Time ticks 2, 4, …, 12 on each of the 12 time panels, and no fractional step.
    for tick in ["2", "4", "6", "8", "10", "12"] {
        assert_eq!(t.iter().filter(|s| *s == tick).count(), 12, "tick {tick}: {t:?}");
    }
    assert!(!t.iter().any(|s| s == "-0.0" || s == "1.5" || s == "2.5"), "{t:?}");

    let o = eigentraj(&["plot", "rank-k", "--dataset", "zara1", "--out", out]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(png_size(&dir.path().join("rank-k-zara1.png")), (1500, 540));
    let doc = svg(&dir.path().join("rank-k-zara1.svg"));
    let t = texts(&doc);
    assert_has(
        &t,
        &[
            "x (m)",
            "y (m)",
            "observed (8 steps)",
            "ground truth (12 steps)",
            "rank k = 1",
            "rank k = 2",
            "rank k = 4",
            "rank k = 6",
        ],
    );
    assert!(truth_on_top(&doc, "(test window ", 4));
}
