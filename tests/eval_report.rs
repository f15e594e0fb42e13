//! `fmgpu eval --out DIR` end to end on the bundled dataset (CPU backend): the report's
//! figures are the ones `eval --json` prints for the same split, every figure is a PNG
//! that the page embeds byte for byte, and the viewer's data parses and is well formed.
use base64::Engine as _;
use serde_json::Value;
use std::path::{Path, PathBuf};

mod cli_support;
use cli_support::{fmgpu, mini, text};

fn temp_dir(name: &str) -> PathBuf {
    cli_support::temp_dir("report", name)
}

/// The default per-frame method (untuned, to be quick), the paper's method and a
/// baseline on the right hands: every figure kind.
const RUN: [&str; 9] = [
    "--hand",
    "right",
    "--cv",
    "file",
    "--frames-tune",
    "off",
    "--only",
    "frames,mousas/auto,flat",
    "--json",
];

/// The JSON without what differs between two runs of the same evaluation (wall time).
fn figures(mut v: Value) -> Value {
    v.as_object_mut()
        .expect("an object")
        .remove("stage_seconds");
    v
}

/// What `src="data:image/png;base64,..."` holds for the figure with `id`.
fn embedded_png(html: &str, id: &str) -> Vec<u8> {
    let at = html
        .find(&format!("<figure id=\"{id}\">"))
        .unwrap_or_else(|| panic!("figure {id} in the page"));
    let rest = &html[at..];
    let start = rest.find("base64,").expect("a data URI") + "base64,".len();
    let end = start + rest[start..].find('"').expect("the URI ends");
    base64::engine::general_purpose::STANDARD
        .decode(&rest[start..end])
        .expect("valid base64")
}

#[test]
fn report_holds_the_json_figures_every_plot_and_the_viewer() {
    let dir = temp_dir("mini");
    let out = dir.to_string_lossy().into_owned();
    let (gestures, labels) = (mini("gestures"), mini("labels.csv"));
    let mut with_report = vec!["eval", &gestures, "--labels", &labels];
    with_report.extend(RUN);
    with_report.extend(["--out", &out]);
    let o = fmgpu(&with_report);
    assert!(o.status.success(), "{}", text(&o));
    let printed: Value = serde_json::from_slice(&o.stdout).expect("--json prints JSON");

    // report.json is what --json printed.
    let json = std::fs::read_to_string(dir.join("report.json")).expect("report.json");
    let stored: Value = serde_json::from_str(&json).expect("report.json parses");
    assert_eq!(stored, printed);
    // And recording the report changes no figure: a plain --json run gives the same.
    let mut plain = vec!["eval", &gestures, "--labels", &labels];
    plain.extend(RUN);
    let o = fmgpu(&plain);
    assert!(o.status.success(), "{}", text(&o));
    let plain: Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(figures(stored.clone()), figures(plain));
    assert_eq!(stored["default_method"], "frames");
    let stages = stored["stage_seconds"].as_array().expect("stage timings");
    assert!(
        stages
            .iter()
            .any(|s| s[0].as_str() == Some("right hand: DTW of every pair")),
        "{stages:?}"
    );
    let fa = &stored["feature_accuracy"];
    assert_eq!(fa["alone"].as_array().map(Vec::len), Some(6));
    // With all six features the type stage alone is the default's type decision over the
    // same segments; it must be well above chance (1/8) on this easy set.
    assert!(fa["cumulative"][5].as_f64().unwrap() > 0.5, "{fa}");

    // Every figure: a PNG file, embedded byte for byte in the page.
    let html = std::fs::read_to_string(dir.join("report.html")).expect("report.html");
    for id in [
        "phase_accuracy",
        "type_features",
        "confusion",
        "methods",
        "transitions",
        "trace",
    ] {
        let png = std::fs::read(dir.join(format!("{id}.png"))).expect("the PNG file");
        assert!(
            png.starts_with(&[0x89, b'P', b'N', b'G']),
            "{id}.png is a PNG"
        );
        assert_eq!(embedded_png(&html, id), png, "{id} embedded as written");
    }
    // Self-contained: nothing is fetched.
    for external in ["http://", "https://", "src=\"//"] {
        assert!(!html.contains(external), "the page refers to {external}");
    }
    // The viewer's data: best, median and worst segments, each with true and estimated
    // points for every frame and edges within the points.
    let open = "<script type=\"application/json\" id=\"viewer-data\">";
    let start = html.find(open).expect("viewer data") + open.len();
    let end = start + html[start..].find("</script>").expect("closed");
    let viewer: Value = serde_json::from_str(&html[start..end]).expect("viewer JSON parses");
    let segments = viewer.as_array().expect("a list");
    let picks: Vec<&str> = segments
        .iter()
        .map(|s| s["pick"].as_str().unwrap())
        .collect();
    assert_eq!(
        picks,
        ["best", "best", "median", "median", "worst", "worst"],
        "two segments of each pick by default"
    );
    let errors: Vec<f64> = segments
        .iter()
        .map(|s| s["error_deg"].as_f64().unwrap())
        .collect();
    assert!(errors.windows(2).all(|w| w[0] <= w[1]), "{errors:?}");
    for s in segments {
        let truth = s["truth"].as_array().unwrap();
        let estimate = s["estimate"].as_array().unwrap();
        let frames = (s["end"].as_u64().unwrap() - s["start"].as_u64().unwrap() + 1) as usize;
        assert_eq!(truth.len(), frames);
        assert_eq!(estimate.len(), frames);
        let points = truth[0].as_array().unwrap().len();
        assert_eq!(estimate[0].as_array().unwrap().len(), points);
        // The wrist is the origin; joints lie within a few hand lengths of it.
        assert_eq!(truth[0][0], serde_json::json!([0.0, 0.0, 0.0]));
        for e in s["edges"].as_array().unwrap() {
            for i in e.as_array().unwrap() {
                assert!((i.as_u64().unwrap() as usize) < points);
            }
        }
        for frame in truth.iter().chain(estimate) {
            for p in frame.as_array().unwrap() {
                for c in p.as_array().unwrap() {
                    assert!(c.as_f64().unwrap().abs() < 3.0, "{p}");
                }
            }
        }
    }
    // The Markdown holds the tables and names every figure.
    let md = std::fs::read_to_string(dir.join("report.md")).expect("report.md");
    assert!(md.contains("| method | phase | type | finger error | gap closed | speed |"));
    assert!(md.contains("(methods.png)") && md.contains("(trace.png)"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_unknown_report_file_is_a_clear_error_and_writes_nothing() {
    let dir = temp_dir("unknown");
    let out = dir.to_string_lossy().into_owned();
    let (gestures, labels) = (mini("gestures"), mini("labels.csv"));
    let o = fmgpu(&[
        "eval",
        &gestures,
        "--labels",
        &labels,
        "--hand",
        "right",
        "--frames-tune",
        "off",
        "--only",
        "frames",
        "--no-oracle",
        "--out",
        &out,
        "--report-file",
        "no_such_take.bvh",
    ]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("--report-file no_such_take.bvh") && t.contains("attention_01.bvh"),
        "{t}"
    );
    assert!(!dir.join("report.html").exists());
}

/// The committed gesture clips as one library, right hands only.
fn right_hands() -> fmgpu::library::Library {
    use fmgpu::library::build::{build_library, BuildOptions, LabelSource};
    let dir = Path::new(&mini("gestures")).to_path_buf();
    let mut inputs: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("datasets_mini/gestures")
        .map(|e| e.expect("entry").path())
        .collect();
    inputs.sort();
    let labels = LabelSource::from_csv(Path::new(&mini("labels.csv"))).expect("labels.csv");
    let options = BuildOptions {
        sides: vec![fmgpu::mocap::HandSide::Right],
        ..Default::default()
    };
    let (lib, report) = build_library(
        &fmgpu::cpu::CpuBackend::new(),
        &inputs,
        &labels,
        &options,
        &|_, _| {},
    )
    .expect("build");
    assert!(report.failed.is_empty(), "{:?}", report.failed);
    lib
}

#[test]
fn the_pruned_oracle_picks_what_scoring_every_candidate_picks() {
    use fmgpu::eval::{cross_validate, CvMode, EvalOptions};
    let library = right_hands();
    let run = |exhaustive: bool| {
        cross_validate(
            &fmgpu::cpu::CpuBackend::new(),
            &library,
            &EvalOptions {
                cv: CvMode::File,
                only: vec!["flat".into()],
                details: true,
                oracle_exhaustive: exhaustive,
                ..EvalOptions::default()
            },
        )
        .expect("eval")
    };
    let (pruned, every) = (run(false), run(true));
    let oracle = |r: &fmgpu::eval::EvalReport| {
        r.methods
            .iter()
            .find(|m| m.method == "oracle")
            .cloned()
            .expect("an oracle row")
    };
    let (a, b) = (oracle(&pruned), oracle(&every));
    assert_eq!(a.segments, 197);
    // Bit for bit: the same pick for every held-out segment.
    assert_eq!(a.finger_error_deg, b.finger_error_deg);
    assert_eq!(a.speed_ratio, b.speed_ratio);
    let errors = |m: &fmgpu::eval::MethodReport| -> Vec<Option<f32>> {
        m.outcomes.iter().map(|o| o.finger_error_deg).collect()
    };
    assert_eq!(errors(&a), errors(&b));
}
