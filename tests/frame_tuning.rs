//! The per-frame method's self-tuning: a cross-validation fold's choice is exactly the
//! choice made on a library that never had the fold's held-out file (so it cannot have seen
//! it), a fold never reads the library's stored choice, and the stored choice survives the
//! library file and is what a user's estimator runs with.
//! A big library is tuned on a sample of its takes.
use fmgpu::cpu::CpuBackend;
use fmgpu::estimate::frames::FrameOptions;
use fmgpu::estimate::pipeline::{EstimateOptions, Estimator, FrameTune, HandIndex, Method};
use fmgpu::estimate::tune::{tune_frames, tune_library, tuning_sample, TuneOptions};
use fmgpu::library::build::{build_library, BuildOptions, LabelSource};
use fmgpu::library::Library;
use fmgpu::mocap::HandSide;
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn mini() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets_mini")
}

/// Every third committed clip (21 files of all 8 types), in name order.
fn inputs() -> Vec<PathBuf> {
    let mut inputs: Vec<PathBuf> = std::fs::read_dir(mini().join("gestures"))
        .expect("datasets_mini/gestures")
        .map(|e| e.expect("entry").path())
        .collect();
    inputs.sort();
    inputs.into_iter().step_by(3).collect()
}

fn build(inputs: &[PathBuf]) -> Library {
    let labels = LabelSource::from_csv(&mini().join("labels.csv")).expect("labels.csv");
    let (lib, report) = build_library(
        &CpuBackend::new(),
        inputs,
        &labels,
        &BuildOptions::default(),
        &|_, _| {},
    )
    .expect("build");
    assert!(report.failed.is_empty(), "{:?}", report.failed);
    lib
}

#[test]
fn a_folds_tuning_is_the_tuning_of_a_library_without_its_held_out_file() {
    let backend = CpuBackend::new();
    let all = inputs();
    let held_out = 4;
    let full = build(&all);
    let mut rest_inputs = all.clone();
    let removed = rest_inputs.remove(held_out);
    let rest = build(&rest_inputs);
    let source = full
        .sources
        .iter()
        .position(|s| Path::new(s).file_name() == removed.file_name())
        .expect("held-out source") as u32;

    let side = HandSide::Right;
    let base = FrameOptions::default();
    let options = TuneOptions::default();
    let full_index = HandIndex::new(&backend, &full, side, 0.0).expect("index");
    let fold = tune_frames(
        &full_index,
        base,
        |g| full.segments[g as usize].source != source,
        &options,
    )
    .expect("fold tuning");
    let rest_index = HandIndex::new(&backend, &rest, side, 0.0).expect("index");
    let reference = tune_frames(&rest_index, base, |_| true, &options).expect("tuning");

    // 4 windows × 3 k × 3 smoothings × 3 pulls, each scored on held-out takes.
    assert_eq!(fold.trials.len(), 108);
    assert!(fold.units >= 2 && fold.frames > 100, "{fold:?}");
    assert_eq!(
        fold, reference,
        "the fold's tuning saw something of its held-out file"
    );
    // And holding the file out changes what is measured (the test can fail).
    let with_it = tune_frames(&full_index, base, |_| true, &options).expect("tuning");
    assert_ne!(with_it.trials, fold.trials);

    // The choice is the most accurate full-pull trial whose speed ratio is in range, unless
    // the untuned setting is lively and within the margin of it; then the most accurate
    // lively trial with less pull where that beats it by the margin.
    let (lo, hi) = options.speed_range;
    let chosen = fold.chosen_trial().expect("chosen trial");
    let lively = |t: &&fmgpu::estimate::tune::Trial| (lo..=hi).contains(&t.speed_ratio);
    let most_accurate = |full: bool| {
        fold.trials
            .iter()
            .filter(|t| (t.pull == 1.0) == full)
            .filter(lively)
            .min_by(|a, b| a.error_deg.total_cmp(&b.error_deg))
    };
    let untuned = fold
        .trials
        .iter()
        .find(|t| t.tries(&base))
        .expect("the untuned setting is a trial");
    assert!(fold.trials.iter().any(|t| t.pull < 1.0), "no pull tried");
    if let Some(best) = most_accurate(true) {
        let keeps_untuned =
            lively(&untuned) && best.error_deg > untuned.error_deg * (1.0 - options.margin);
        let first = if keeps_untuned { untuned } else { best };
        let expected = match most_accurate(false) {
            Some(p) if p.error_deg < first.error_deg * (1.0 - options.margin) => p,
            _ => first,
        };
        assert_eq!(chosen, expected);
    }
    assert!(
        chosen.error_deg < fold.mean_pose_deg,
        "{chosen:?} vs {fold:?}"
    );
}

#[test]
fn the_stored_choice_round_trips_and_only_a_whole_library_fit_reads_it() {
    let backend = CpuBackend::new();
    let mut lib = build(&inputs());
    let tunings = tune_library(&backend, &mut lib, FrameOptions::default()).expect("tune");
    assert_eq!(tunings.len(), 2, "both hands have fingers");
    // A stored choice no tuning would make, so reading it is visible.
    let mut stored = lib.build.frame_tuning.clone();
    for t in &mut stored {
        t.chosen.k = 3;
        t.chosen.smoothing_s = 0.2;
    }
    lib.build.frame_tuning = stored.clone();
    let dir = std::env::temp_dir().join(format!("fmgpu-tuning-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("lib.fmlib");
    lib.save(&path).expect("save");
    let loaded = Library::load(&path).expect("load");
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(loaded.build.frame_tuning, stored);

    let options = EstimateOptions {
        method: Method::Frames,
        frames_tune: FrameTune::Stored,
        ..EstimateOptions::default()
    };
    let side = HandSide::Right;
    let user = Estimator::new(&backend, &loaded, side, options).expect("fit");
    let fit = user.frames.as_ref().expect("frame fit");
    assert_eq!((fit.options.k, fit.options.smoothing_s), (3, 0.2));

    // A fold (something held out) tunes on what it keeps instead.
    let index = Arc::new(HandIndex::new(&backend, &loaded, side, 0.0).expect("index"));
    let fold = Estimator::with_index(Arc::clone(&index), options, |g| {
        loaded.segments[g as usize].source != 0
    })
    .expect("fold fit");
    let tuned = fold.tuning.as_ref().expect("the fold tuned");
    let reference = tune_frames(
        &index,
        FrameOptions::default(),
        |g| loaded.segments[g as usize].source != 0,
        &TuneOptions::default(),
    )
    .expect("tuning");
    assert_eq!(tuned, &reference);
    assert_eq!(fold.frames.as_ref().expect("fit").options, reference.chosen);
}

#[test]
fn a_big_library_is_tuned_on_a_sample_of_its_takes_and_reads_only_that() {
    let backend = CpuBackend::new();
    let lib = build(&inputs());
    let side = HandSide::Right;
    let members: Vec<u32> = (0..lib.len() as u32)
        .filter(|&g| lib.segments[g as usize].side == side)
        .collect();
    let frames =
        |gs: &[u32]| -> usize { gs.iter().map(|&g| lib.segments[g as usize].frames()).sum() };
    let total = frames(&members);
    let options = TuneOptions {
        max_frames: total / 3,
        ..TuneOptions::default()
    };
    // Under the cap: everything.
    assert_eq!(tuning_sample(&lib, &members, total), members);
    let sample = tuning_sample(&lib, &members, options.max_frames);
    let mut takes: Vec<u32> = sample
        .iter()
        .map(|&g| lib.segments[g as usize].source)
        .collect();
    takes.dedup();
    let all_takes = inputs().len();
    assert_eq!(takes.len(), all_takes.min(16), "{takes:?}");
    // Each sampled take gives its leading segments, overshooting its share by at most one.
    let share = options.max_frames / takes.len();
    for &t in &takes {
        let whole = lib.take_segments(t, side);
        let used: Vec<u32> = whole
            .iter()
            .copied()
            .filter(|g| sample.contains(g))
            .collect();
        assert_eq!(used, whole[..used.len()], "take {t}: not a leading run");
        let last = lib.segments[*used.last().unwrap() as usize].frames();
        assert!(
            frames(&used) < share + last,
            "take {t}: {} frames",
            frames(&used)
        );
    }
    assert!(
        frames(&sample) < total * 2 / 3,
        "{} of {total}",
        frames(&sample)
    );

    // Tuning the whole index under the cap searches the sample only; an index of the
    // sample alone (what `index` builds, so that the rest is never read) holds out the
    // same takes and differs only where a sampled take was cut (its last frame, and the
    // windows near it).
    let base = FrameOptions::default();
    let whole_index = HandIndex::new(&backend, &lib, side, 0.0).expect("index");
    let capped = tune_frames(&whole_index, base, |_| true, &options).expect("tuning");
    let sample_index =
        HandIndex::of_segments(&backend, &lib, side, 0.0, sample.clone()).expect("index");
    let alone = tune_frames(&sample_index, base, |_| true, &options).expect("tuning");
    assert!(capped.library_frames <= frames(&sample));
    assert!(alone.library_frames <= capped.library_frames + takes.len());
    assert_eq!(
        (capped.units, capped.held_out),
        (alone.units, alone.held_out)
    );
    for t in [&capped, &alone] {
        let chosen = t.chosen_trial().expect("chosen");
        assert!(chosen.error_deg < t.mean_pose_deg, "{chosen:?}");
    }
    // And the cap changes what is searched (the test can fail).
    let uncapped =
        tune_frames(&whole_index, base, |_| true, &TuneOptions::default()).expect("tuning");
    let rows = whole_index
        .library_frames(&base.window)
        .expect("frames")
        .rows();
    assert_eq!(uncapped.library_frames, rows);
    assert_ne!(uncapped.trials, capped.trials);
}
