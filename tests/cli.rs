//! The `fmgpu` binary end to end on the bundled dataset (CPU backend): index → estimate →
//! eval, and clear, non-zero exits on bad input that leave no half-written file behind.
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn fmgpu(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fmgpu"))
        .args(["--backend", "cpu"])
        .args(args)
        .output()
        .expect("run fmgpu")
}

fn mini(rel: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("datasets_mini")
        .join(rel)
        .to_string_lossy()
        .into_owned()
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fmgpu-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn index_then_estimate_a_free_form_take() {
    let dir = temp_dir("flow");
    let lib = dir.join("g.fmlib");
    let lib_s = lib.to_string_lossy().into_owned();
    let o = fmgpu(&[
        "index",
        &mini("gestures"),
        "--labels",
        &mini("labels.csv"),
        "-o",
        &lib_s,
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("297 segments") && text(&o).contains("8 labels"),
        "{}",
        text(&o)
    );

    let o = fmgpu(&[
        "estimate",
        &mini("freeform/conversation_01.bvh"),
        "--library",
        &lib_s,
        "--hand",
        "right",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let v: Value = serde_json::from_slice(&o.stdout).expect("json");
    let segs = v[0]["segments"].as_array().expect("segments");
    assert!(segs.len() >= 5, "{} segments", segs.len());
    let labels = [
        "attention",
        "big",
        "small",
        "turn",
        "wipe",
        "doubt_shrug",
        "palm_presentation",
        "ok",
    ];
    for s in segs {
        assert!(s["library_source"]
            .as_str()
            .is_some_and(|p| p.ends_with(".bvh")));
        assert!(s["dtw_distance"].as_f64().is_some_and(|d| d >= 0.0));
        match s["phase"].as_str() {
            Some("active") => {
                let g = s["gesture"].as_str().expect("an active segment has a type");
                assert!(labels.contains(&g), "{g}");
            }
            Some("passive") => assert!(s["gesture"].is_null()),
            other => panic!("phase {other:?}"),
        }
    }
    // The first and last segments of a take that starts and ends at rest are passive.
    assert_eq!(segs[0]["phase"], "passive");
    assert_eq!(segs[segs.len() - 1]["phase"], "passive");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_inputs_fail_clearly_and_write_nothing() {
    let dir = temp_dir("bad");
    let broken = dir.join("broken.bvh");
    std::fs::write(&broken, "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n").unwrap();
    let out = dir.join("lib.fmlib");
    let out_s = out.to_string_lossy().into_owned();

    // Only a broken file: nothing to index, nothing written.
    let o = fmgpu(&["index", &broken.to_string_lossy(), "-o", &out_s]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(t.contains("broken.bvh") && t.contains("line 5"), "{t}");
    assert!(!out.exists());

    // A good file and a bad one: the good one is indexed, the bad one named.
    let good = mini("gestures/ok_01.bvh");
    let o = fmgpu(&[
        "index",
        &good,
        &broken.to_string_lossy(),
        "--label-regex",
        "^([a-z_]+)_[0-9]+",
        "-o",
        &out_s,
    ]);
    // Exit status 3: written, but an input was skipped (--allow-skips makes that 0).
    assert_eq!(o.status.code(), Some(3), "{}", text(&o));
    assert!(text(&o).contains("skipped") && text(&o).contains("broken.bvh"));
    assert!(out.exists());
    // --strict refuses instead, and leaves the earlier library as it was.
    let before = std::fs::read(&out).unwrap();
    let o = fmgpu(&[
        "index",
        &good,
        &broken.to_string_lossy(),
        "--strict",
        "-o",
        &out_s,
    ]);
    assert!(!o.status.success());
    assert_eq!(std::fs::read(&out).unwrap(), before);

    // A library that is not one.
    let fake = dir.join("fake.fmlib");
    std::fs::write(&fake, b"not a library at all").unwrap();
    let o = fmgpu(&["estimate", &good, "--library", &fake.to_string_lossy()]);
    assert!(!o.status.success());
    assert!(text(&o).contains("fake.fmlib") && text(&o).contains("not an fmgpu library"));

    // A missing input.
    let o = fmgpu(&["inspect", &dir.join("missing.bvh").to_string_lossy()]);
    assert!(!o.status.success());
    assert!(text(&o).contains("missing.bvh"), "{}", text(&o));
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn eval_reports_every_method_as_json() {
    let o = fmgpu(&[
        "eval",
        &mini("gestures"),
        "--labels",
        &mini("labels.csv"),
        "--hand",
        "right",
        "--no-oracle",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let v: Value = serde_json::from_slice(&o.stdout).expect("json");
    let methods: Vec<&str> = v["methods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["method"].as_str().unwrap())
        .collect();
    for m in [
        "mousas/printed",
        "mousas/auto",
        "flat",
        "joerg2012",
        "mean-pose",
    ] {
        assert!(methods.contains(&m), "{methods:?}");
    }
    assert_eq!(v["segments"], 197);
    let phase_names: Vec<&str> = v["phase_choices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c[0].as_str().unwrap())
        .collect();
    assert_eq!(
        phase_names,
        ["or", "and", "sum", "printed", "gaussian", "pooled", "knn"]
    );
}
