//! The labels manifest: the committed one loads and validates, survives a save/load round
//! trip, agrees with labels.csv, and broken manifests are rejected with a reason.
mod dataset_support;

use dataset_support::committed_dir;
use fmgpu::dataset::labels::{parse_labels_csv, LabelsError, Phase, TakeKind};
use fmgpu::dataset::{GestureType, Manifest};

fn committed() -> Manifest {
    Manifest::load(&committed_dir().join("labels.json")).expect("committed labels.json")
}

#[test]
fn committed_manifest_is_complete() {
    let m = committed();
    assert_eq!(m.files.len(), 67);
    for g in GestureType::ALL {
        let n = m.files.iter().filter(|f| f.label == g.name()).count();
        assert_eq!(n, 8, "{} clips of {}", n, g.name());
        // Every variant of every type is performed at least twice.
        for v in g.variants() {
            let k = m
                .files
                .iter()
                .filter(|f| f.label == g.name() && f.variant.as_deref() == Some(*v))
                .count();
            assert!(k >= 2, "{} {v}: {k} clips", g.name());
        }
    }
    for f in &m.files {
        assert_eq!(f.fps, 60.0);
        assert!(!f.check.is_empty(), "{} has no check points", f.file);
        let expected_kind = if f.file.starts_with("freeform/") {
            TakeKind::Freeform
        } else {
            TakeKind::Gesture
        };
        assert_eq!(f.kind, expected_kind, "{}", f.file);
        for h in &f.hands {
            // Every gesture carries the six phases in order (rests around it).
            for gi in 0..h.gestures.len() {
                let seq: Vec<Phase> = h
                    .phases
                    .iter()
                    .filter(|p| p.gesture == Some(gi))
                    .map(|p| p.phase)
                    .collect();
                assert_eq!(
                    seq,
                    [
                        Phase::Preparation,
                        Phase::PreStrokeHold,
                        Phase::Stroke,
                        Phase::PostStrokeHold,
                        Phase::Retraction
                    ],
                    "{} {:?} gesture {gi}",
                    f.file,
                    h.hand
                );
            }
        }
    }
}

#[test]
fn csv_lists_every_file_with_its_label() {
    let m = committed();
    let text = std::fs::read_to_string(committed_dir().join("labels.csv")).expect("labels.csv");
    assert_eq!(text, m.to_csv());
    let rows = parse_labels_csv(&text).expect("csv");
    assert_eq!(rows.len(), m.files.len());
    for ((file, label), f) in rows.iter().zip(&m.files) {
        assert_eq!((file, label), (&f.file, &f.label));
    }
    assert_eq!(
        rows[0],
        (
            "gestures/attention_01.bvh".to_string(),
            "attention".to_string()
        )
    );
    assert_eq!(rows[66].1, "directions");
}

#[test]
fn save_and_load_round_trip() {
    let m = committed();
    let path = std::env::temp_dir().join(format!("fmgpu-labels-{}.json", std::process::id()));
    m.save(&path).expect("save");
    let back = Manifest::load(&path).expect("load");
    assert_eq!(back, m);
    // The committed text is exactly what saving writes.
    let committed_text =
        std::fs::read_to_string(committed_dir().join("labels.json")).expect("read");
    assert_eq!(
        std::fs::read_to_string(&path).expect("read"),
        committed_text
    );
    std::fs::remove_file(&path).expect("clean up");
}

fn invalid(m: &Manifest) -> String {
    match m.validate() {
        Err(LabelsError::Invalid { context, message }) => format!("{context}: {message}"),
        other => panic!("expected a validation error, got {other:?}"),
    }
}

#[test]
fn broken_manifests_are_rejected() {
    let good = committed();

    let mut m = good.clone();
    m.version = 2;
    assert!(invalid(&m).contains("version 2"));

    let mut m = good.clone();
    m.files[0].hands[1].phases[2].start += 1;
    let e = invalid(&m);
    assert!(
        e.contains("gestures/attention_01.bvh") && e.contains("does not continue"),
        "{e}"
    );

    let mut m = good.clone();
    m.files[3].frames += 5;
    assert!(invalid(&m).contains("phases end at"));

    let mut m = good.clone();
    m.files[5].hands[1].segments[1].end -= 1;
    assert!(invalid(&m).contains("cut at its peaks"));

    let mut m = good.clone();
    let h = &mut m.files[7].hands[1];
    h.peaks.swap(0, 1);
    assert!(invalid(&m).contains("out of order"));

    let mut m = good;
    m.files[9].fps = 0.0;
    assert!(invalid(&m).contains("fps 0"));

    // Unreadable and malformed files name the file.
    let missing = committed_dir().join("no-such-labels.json");
    assert!(Manifest::load(&missing)
        .unwrap_err()
        .to_string()
        .contains("no-such-labels.json"));
    let path = std::env::temp_dir().join(format!("fmgpu-labels-bad-{}.json", std::process::id()));
    std::fs::write(&path, "{\"format\": \"fmgpu-labels\"").expect("write");
    let e = Manifest::load(&path).unwrap_err();
    assert!(matches!(e, LabelsError::Parse { .. }), "{e}");
    std::fs::remove_file(&path).expect("clean up");
}

#[test]
fn csv_parser_rejects_malformed_rows() {
    assert_eq!(
        parse_labels_csv("file,label\na.bvh,ok\n\nb.bvh, big \n").expect("csv"),
        vec![
            ("a.bvh".into(), "ok".into()),
            ("b.bvh".into(), "big".into())
        ]
    );
    assert!(matches!(
        parse_labels_csv("name,label\n"),
        Err(LabelsError::Csv { line: 1, .. })
    ));
    assert!(matches!(
        parse_labels_csv("file,label\na.bvh\n"),
        Err(LabelsError::Csv { line: 2, .. })
    ));
    assert!(matches!(
        parse_labels_csv("file,label\na.bvh,x,y\n"),
        Err(LabelsError::Csv { line: 2, .. })
    ));
    assert!(matches!(
        parse_labels_csv("file,label\n,x\n"),
        Err(LabelsError::Csv { line: 2, .. })
    ));
}
