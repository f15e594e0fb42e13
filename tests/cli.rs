//! The `fmgpu` binary end to end on the bundled dataset (CPU backend): index → estimate →
//! eval, and clear, non-zero exits on bad input that leave no half-written file behind.
use serde_json::Value;
use std::path::{Path, PathBuf};

mod cli_support;
use cli_support::{fmgpu, mini, text};

fn temp_dir(name: &str) -> PathBuf {
    cli_support::temp_dir("cli", name)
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
    // The per-frame method was tuned on the library, both hands.
    assert_eq!(
        text(&o).matches("tuned the per-frame method").count(),
        2,
        "{}",
        text(&o)
    );

    // The default (per-frame) method reads the stored tuning: no tuning at estimate time.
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
    assert!(!text(&o).contains("tuning it now"), "{}", text(&o));
    let v: Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v[0]["method"], "frames");
    let segs = v[0]["segments"].as_array().expect("segments");
    assert!(segs.len() >= 5, "{} segments", segs.len());
    assert!(segs
        .iter()
        .all(|s| matches!(s["phase"].as_str(), Some("active" | "passive"))));

    let o = fmgpu(&[
        "estimate",
        &mini("freeform/conversation_01.bvh"),
        "--library",
        &lib_s,
        "--hand",
        "right",
        "--method",
        "mousas",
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

/// `strip-fingers` then `synth`: the body-only take comes back with both hands, the body
/// channels as they were, a report that scores the fingers against the original take; with
/// several inputs `-o` is a folder mirroring their names, a bad input is skipped with its
/// reason (on stderr and in `--errors`) and exit status 3 (0 with `--allow-skips`, 1 when
/// nothing could be done), and no half-written output is left.
#[test]
fn synth_gives_a_body_only_take_its_fingers_back() {
    let dir = temp_dir("synth");
    let s = |p: &Path| p.to_string_lossy().into_owned();
    let lib = dir.join("g.fmlib");
    let o = fmgpu(&[
        "index",
        &mini("gestures"),
        "--labels",
        &mini("labels.csv"),
        "-o",
        &s(&lib),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let original = mini("freeform/debate_01.bvh");
    let body = dir.join("body.bvh");
    let o = fmgpu(&["strip-fingers", &original, "-o", &s(&body)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("30 finger joints removed"),
        "{}",
        text(&o)
    );

    let out = dir.join("with_fingers.bvh");
    let report = dir.join("report.json");
    let o = fmgpu(&[
        "synth",
        &s(&body),
        "--library",
        &s(&lib),
        "-o",
        &s(&out),
        "--report",
        &s(&report),
        "--truth",
        &original,
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let written = fmgpu::mocap::read_bvh(&out).expect("the output reads back");
    let input = fmgpu::mocap::read_bvh(&body).expect("body");
    let hands = fmgpu::mocap::detect_hands(&written.skeleton).expect("hands");
    assert!(hands
        .get(fmgpu::mocap::HandSide::Left)
        .is_some_and(|h| h.has_fingers()));
    assert!(hands
        .get(fmgpu::mocap::HandSide::Right)
        .is_some_and(|h| h.has_fingers()));
    // Every body joint's channels carry the input's values exactly.
    for (j, joint) in input.skeleton.joints.iter().enumerate() {
        let w = written.skeleton.find(&joint.name).expect("body joint kept");
        let (a, b) = (&input.skeleton.joints[j], &written.skeleton.joints[w]);
        assert_eq!(a.channels, b.channels, "{}", joint.name);
        for f in 0..input.motion.num_frames {
            let x = &input.motion.frame(f)[a.first_channel..a.first_channel + a.channels.len()];
            let y = &written.motion.frame(f)[b.first_channel..b.first_channel + b.channels.len()];
            assert_eq!(x, y, "{} frame {f}", joint.name);
        }
    }
    let r: Value = serde_json::from_slice(&std::fs::read(&report).expect("report")).expect("json");
    let right = r["hands"]
        .as_array()
        .expect("hands")
        .iter()
        .find(|h| h["hand"] == "right")
        .expect("right hand");
    assert_eq!(right["fingers_added"], true);
    assert_eq!(right["method"], "frames");
    let c = &right["confidence"];
    let (mean, low) = (
        c["mean"].as_f64().expect("mean"),
        c["low_share"].as_f64().expect("low"),
    );
    assert!(
        (0.0..=1.0).contains(&mean) && (0.0..=1.0).contains(&low),
        "{c}"
    );
    let e = &right["error"];
    let (got, mean) = (
        e["synthesised_deg"].as_f64().expect("error"),
        e["library_mean_pose_deg"].as_f64().expect("mean pose"),
    );
    assert!(
        got < mean,
        "synthesised {got}° vs the library's mean pose {mean}°"
    );
    // The default per-frame method has no segment boundaries to blend across.
    assert!(right["transitions"]
        .as_array()
        .is_some_and(|t| t.is_empty()));

    // Several inputs to a folder; a broken file among them is skipped, the rest written.
    let inputs = dir.join("inputs");
    std::fs::create_dir_all(inputs.join("sub")).unwrap();
    std::fs::copy(&body, inputs.join("a.bvh")).unwrap();
    std::fs::copy(&original, inputs.join("sub/b.bvh")).unwrap();
    std::fs::write(inputs.join("broken.bvh"), "HIERARCHY\nROOT Hips\n{\n").unwrap();
    let outdir = dir.join("out");
    let errors = dir.join("errors.json");
    let o = fmgpu(&[
        "synth",
        &s(&inputs),
        "--library",
        &s(&lib),
        "-o",
        &s(&outdir),
        "--errors",
        &s(&errors),
    ]);
    assert_eq!(
        o.status.code(),
        Some(3),
        "a skipped input must fail the run with status 3: {}",
        text(&o)
    );
    assert!(text(&o).contains("broken.bvh"), "{}", text(&o));
    assert!(
        text(&o).contains("used 2 files; skipped 1 (1 malformed)"),
        "{}",
        text(&o)
    );
    assert!(outdir.join("a.bvh").is_file() && outdir.join("sub/b.bvh").is_file());
    assert!(!outdir.join("broken.bvh").exists());
    let e: Value =
        serde_json::from_slice(&std::fs::read(&errors).expect("--errors")).expect("json");
    assert_eq!(e["used"], 2);
    let skipped = e["skipped"].as_array().expect("skipped");
    assert_eq!(skipped.len(), 1, "{e}");
    assert_eq!(skipped[0]["reason"], "malformed");
    assert!(skipped[0]["path"]
        .as_str()
        .is_some_and(|p| p.ends_with("broken.bvh")));
    // --allow-skips: the same outputs, exit 0.
    let o = fmgpu(&[
        "synth",
        &s(&inputs),
        "--library",
        &s(&lib),
        "-o",
        &s(&outdir),
        "--allow-skips",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    // Nothing usable at all: status 1.
    let o = fmgpu(&[
        "synth",
        &s(&inputs.join("broken.bvh")),
        "--library",
        &s(&lib),
        "-o",
        &s(&dir.join("none.bvh")),
        "--allow-skips",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(!dir.join("none.bvh").exists());
    let leftovers: Vec<_> = walk(&outdir)
        .into_iter()
        .filter(|p| p.extension().is_none_or(|e| e != "bvh"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // An output that would replace its input is refused before anything is written.
    let o = fmgpu(&["synth", &s(&body), "--library", &s(&lib), "-o", &s(&body)]);
    assert!(
        !o.status.success() && text(&o).contains("replace its input"),
        "{}",
        text(&o)
    );
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).expect("dir") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn truncated_exports_read_with_accept_frame_count_and_fps() {
    let dir = temp_dir("truncated");
    // A generated clip as a truncated export writes it: the header still says 143 frames,
    // the data stops halfway through frame 101.
    let clip = std::fs::read_to_string(mini("gestures/ok_01.bvh")).unwrap();
    let rows: Vec<&str> = clip.lines().collect();
    let frames_line = rows.iter().position(|l| *l == "Frames: 143").unwrap();
    let first = frames_line + 2;
    let half: Vec<&str> = rows[first + 100].split(' ').collect();
    let cut = format!(
        "{}\n{}\n",
        rows[..first + 100].join("\n"),
        half[..half.len() / 2].join(" ")
    );
    let path = dir.join("cut.bvh");
    std::fs::write(&path, cut).unwrap();
    let p = path.to_string_lossy().into_owned();

    // Strict by default: an error naming the file, the line and the option.
    let o = fmgpu(&["inspect", &p]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("cut.bvh") && t.contains("frame count mismatch"),
        "{t}"
    );
    assert!(t.contains("--accept-frame-count"), "{t}");

    // Accepted: the 100 whole frames, at the rate given; one warning each, naming the lines.
    let o = fmgpu(&["inspect", "--accept-frame-count", "--fps", "15", &p]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("100 frames at 15.000 fps (6.67 s)"), "{out}");
    let err = String::from_utf8_lossy(&o.stderr);
    let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning:")).collect();
    assert_eq!(warnings.len(), 2, "{err}");
    let frames_at = format!("cut.bvh: line {}: 'Frames: 143'", frames_line + 1);
    assert!(warnings[0].contains(&frames_at), "{err}");
    assert!(warnings[0].contains("kept the 100 whole frames"), "{err}");
    assert!(
        warnings[1].contains(&format!("line {}: frame time", frames_line + 2))
            && warnings[1].contains("(15 fps, as asked)"),
        "{err}"
    );
    // The JSON says the same.
    let o = fmgpu(&[
        "inspect",
        &p,
        "--json",
        "--accept-frame-count",
        "--fps",
        "15",
    ]);
    let v: Value = serde_json::from_slice(&o.stdout).expect("inspect --json");
    assert_eq!(v["frames"], 100);
    assert_eq!(v["fps"], 15.0);

    // A bad rate is refused before any file is read.
    for bad in ["0", "-3", "20000", "NaN", "fast"] {
        let o = fmgpu(&["inspect", &format!("--fps={bad}"), &p]);
        assert!(!o.status.success(), "--fps {bad}");
        assert!(text(&o).contains("--fps"), "{}", text(&o));
    }
    // index and segment read it the same way.
    let o = fmgpu(&["--accept-frame-count", "segment", &p]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("cut.bvh right: 0-"));
    assert_eq!(
        String::from_utf8_lossy(&o.stderr)
            .matches("warning:")
            .count(),
        1
    );
    let lib = dir.join("cut.fmlib");
    let o = fmgpu(&[
        "index",
        &p,
        "--label-regex",
        "^([a-z]+)",
        "-o",
        &lib.to_string_lossy(),
        "--accept-frame-count",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        String::from_utf8_lossy(&o.stderr)
            .matches("warning:")
            .count(),
        1,
        "{}",
        text(&o)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
