//! Bulk archives through the `fmgpu` binary (CPU backend): nothing lost, nothing destroyed.
//! Bad files mixed into an archive are skipped with their reason and the good ones are
//! indexed exactly as alone; folder loops and repeated inputs are walked once; `-o` never
//! replaces an input; labels that miss are errors; absurd frame rates and option values
//! are refused; closed or full stdout and interrupts (SIGTERM, kill -9) leave no panic and
//! no stray files; an interrupted index `--resume`s to the very library an uninterrupted
//! run writes; shards merge to the one-go library. Libraries are compared byte for byte.
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

mod cli_support;
use cli_support::{code, fmgpu, fmgpu_cmd, mini_path as mini, text};

fn temp_dir(name: &str) -> PathBuf {
    cli_support::temp_dir("archive", name)
}
use std::time::{Duration, Instant};

fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

/// The first `n` gesture clips of the mini dataset, copied into `dir`, and a labels CSV
/// for them (quoted fields, a header).
fn good_clips(dir: &Path, n: usize) -> Vec<PathBuf> {
    let mut names: Vec<PathBuf> = std::fs::read_dir(mini("gestures"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    names.sort();
    let mut csv = String::from("\"file\",\"label\"\n");
    let mut out = Vec::new();
    for src in names.iter().step_by(names.len() / n).take(n) {
        let name = src.file_name().unwrap().to_string_lossy().into_owned();
        let dst = dir.join(&name);
        std::fs::copy(src, &dst).unwrap();
        let label = name.rsplit_once('_').unwrap().0.to_string();
        csv.push_str(&format!("\"{name}\", \"{label}\"\n"));
        out.push(dst);
    }
    std::fs::write(dir.join("labels.csv"), csv).unwrap();
    out
}

/// Makes `path` unreadable: no permissions, or (as root, whom permissions do not stop) a
/// link to a file no one can read.
fn make_unreadable_file(path: &Path) {
    std::fs::write(path, "HIERARCHY").unwrap();
    set_mode(path, 0o000);
    if std::fs::read(path).is_ok() {
        std::fs::remove_file(path).unwrap();
        symlink("/proc/self/mem", path);
        assert!(
            std::fs::read(path).is_err(),
            "cannot make an unreadable file here"
        );
    }
}

/// Whether a folder can be opened and listed (some refuse only the listing).
fn listable(path: &Path) -> bool {
    std::fs::read_dir(path).is_ok_and(|mut d| d.all(|e| e.is_ok()))
}

fn make_unreadable_dir(path: &Path) {
    std::fs::create_dir_all(path).unwrap();
    std::fs::write(path.join("inside.bvh"), "HIERARCHY").unwrap();
    set_mode(path, 0o000);
    if listable(path) {
        set_mode(path, 0o755);
        std::fs::remove_dir_all(path).unwrap();
        symlink("/proc/1/map_files", path);
        assert!(!listable(path), "cannot make an unreadable folder here");
    }
}

#[cfg(unix)]
fn set_mode(p: &Path, mode: u32) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(p, std::fs::Permissions::from_mode(mode)).unwrap();
}

#[cfg(unix)]
fn symlink(target: &str, link: &Path) {
    std::os::unix::fs::symlink(target, link).unwrap();
}

/// Work files and temporaries `index`/`merge` may leave next to `out`.
fn leftovers(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.') && (n.ends_with(".tmp") || n.contains(".fmgpu-")))
        .collect()
}

const HANDLESS: &str = "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n\tJOINT Spine\n\t{\n\t\tOFFSET 0 10 0\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 10 0\n\t\t}\n\t}\n}\nMOTION\nFrames: 3\nFrame Time: 0.0083333\n0 0 0 0 0 0 0 0 0\n0 0 0 0 0 1 0 0 0\n0 0 0 0 0 2 0 0 0\n";

#[cfg(unix)]
#[test]
fn a_mixed_archive_indexes_every_good_file_and_reports_each_bad_one() {
    let dir = temp_dir("mixed");
    let good = temp_dir("mixed-good");
    let clips = good_clips(&good, 6);
    let archive = dir.join("archive");
    std::fs::create_dir_all(archive.join("sub")).unwrap();
    for c in &clips {
        std::fs::copy(c, archive.join("sub").join(c.file_name().unwrap())).unwrap();
    }
    std::fs::copy(good.join("labels.csv"), dir.join("labels.csv")).unwrap();
    let bytes = std::fs::read(&clips[0]).unwrap();
    std::fs::write(archive.join("corrupt.bvh"), b"\x00\x01 not a bvh at all").unwrap();
    std::fs::write(archive.join("truncated.bvh"), &bytes[..bytes.len() * 3 / 5]).unwrap();
    std::fs::write(archive.join("handless.bvh"), HANDLESS).unwrap();
    let tiny: String = String::from_utf8_lossy(&bytes)
        .lines()
        .map(|l| {
            if l.trim_start().starts_with("Frame Time") {
                "Frame Time: 1e-20".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert!(tiny.contains("Frame Time: 1e-20"), "no frame time line");
    std::fs::write(archive.join("tiny_frame_time.bvh"), tiny).unwrap();
    make_unreadable_file(&archive.join("unreadable.bvh"));
    make_unreadable_dir(&archive.join("locked"));

    // Only the good clips: the reference library.
    let want = dir.join("want.fmlib");
    let o = fmgpu(&[
        "index",
        &s(&good),
        "--labels",
        &s(&good.join("labels.csv")),
        "-o",
        &s(&want),
        "-q",
    ]);
    assert_eq!(code(&o), Some(0), "{}", text(&o));

    let lib = dir.join("lib.fmlib");
    let errors = dir.join("errors.json");
    let labels = s(&dir.join("labels.csv"));
    let t0 = Instant::now();
    let o = fmgpu(&[
        "index",
        &s(&archive),
        "--labels",
        &labels,
        "-o",
        &s(&lib),
        "--errors",
        &s(&errors),
        "-q",
    ]);
    assert!(
        t0.elapsed() < Duration::from_secs(120),
        "the absurd frame rate took long"
    );
    let out = text(&o);
    assert_eq!(code(&o), Some(3), "skips give exit 3: {out}");
    assert!(!out.contains("panicked"), "{out}");
    // The good files are indexed exactly as alone, under their archive paths.
    let a = fmgpu::library::Library::load(&lib).expect("the library was written");
    let b = fmgpu::library::Library::load(&want).unwrap();
    assert_eq!(a.segments.len(), b.segments.len());
    assert_eq!(a.labels, b.labels);
    for i in 0..a.len() {
        assert_eq!(a.orientations(i), b.orientations(i), "segment {i}");
        assert_eq!(a.fingers(i).unwrap(), b.fingers(i).unwrap(), "segment {i}");
        assert_eq!(
            a.segments[i].features, b.segments[i].features,
            "segment {i}"
        );
    }
    // Each bad one with its reason, on stderr and in --errors.
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&errors).unwrap()).unwrap();
    assert_eq!(v["used"], 6, "{v}");
    let reasons: Vec<(String, String)> = v["skipped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| {
            let p = k["path"].as_str().unwrap();
            let name = Path::new(p)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned();
            (name, k["reason"].as_str().unwrap().to_string())
        })
        .collect();
    for (name, reason) in [
        ("corrupt.bvh", "malformed"),
        ("truncated.bvh", "malformed"),
        ("handless.bvh", "no-hands"),
        ("tiny_frame_time.bvh", "bad-motion"),
        ("unreadable.bvh", "unreadable"),
        ("locked", "unreadable"),
    ] {
        assert!(
            reasons.contains(&(name.to_string(), reason.to_string())),
            "{name} ({reason}) missing from {reasons:?}"
        );
        assert!(out.contains(name), "stderr does not name {name}: {out}");
    }
    assert_eq!(reasons.len(), 6, "{reasons:?}");
    assert!(out.contains("frames per second"), "{out}");
    assert!(leftovers(&dir).is_empty(), "{:?}", leftovers(&dir));

    // --allow-skips: the same library, exit 0. --strict: nothing written, exit 1.
    let lib2 = dir.join("lib2.fmlib");
    let o = fmgpu(&[
        "index",
        &s(&archive),
        "--labels",
        &labels,
        "-o",
        &s(&lib2),
        "--allow-skips",
        "-q",
    ]);
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    assert_eq!(std::fs::read(&lib).unwrap(), std::fs::read(&lib2).unwrap());
    let lib3 = dir.join("lib3.fmlib");
    let o = fmgpu(&[
        "index",
        &s(&archive),
        "--labels",
        &labels,
        "-o",
        &s(&lib3),
        "--strict",
        "-q",
    ]);
    assert_eq!(code(&o), Some(1), "{}", text(&o));
    assert!(
        !lib3.exists() && leftovers(&dir).is_empty(),
        "{:?}",
        leftovers(&dir)
    );
    // (A link to a system folder cannot and need not be changed back.)
    if !std::fs::symlink_metadata(archive.join("locked"))
        .unwrap()
        .is_symlink()
    {
        set_mode(&archive.join("locked"), 0o755);
    }
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&good).unwrap();
}

#[cfg(unix)]
#[test]
fn folder_loops_and_repeated_inputs_are_walked_once() {
    let dir = temp_dir("loops");
    let clips = temp_dir("loops-clips");
    good_clips(&clips, 4);
    symlink(".", &clips.join("loop"));
    symlink(&s(&clips), &clips.join("again"));
    let once = dir.join("once.fmlib");
    let csv = s(&clips.join("labels.csv"));
    let o = fmgpu(&["index", &s(&clips), "--labels", &csv, "-o", &s(&once), "-q"]);
    let out = text(&o);
    assert_eq!(code(&o), Some(0), "{out}");
    assert!(out.contains("loop"), "the loop is mentioned: {out}");
    let lib = fmgpu::library::Library::load(&once).unwrap();
    assert_eq!(lib.sources.len(), 4, "{:?}", lib.sources);
    // The same folder twice, and one of its files on its own: still each file once.
    let twice = dir.join("twice.fmlib");
    let first = s(&clips.join(&lib.sources[0]).canonicalize().unwrap());
    let o = fmgpu(&[
        "index",
        &s(&clips),
        &s(&clips),
        &first,
        "--labels",
        &csv,
        "-o",
        &s(&twice),
        "-q",
    ]);
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    assert_eq!(
        std::fs::read(&once).unwrap(),
        std::fs::read(&twice).unwrap()
    );
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&clips).unwrap();
}

#[test]
fn an_output_onto_an_input_is_refused() {
    let dir = temp_dir("clobber");
    let clips = good_clips(&dir, 2);
    let before = std::fs::read(&clips[0]).unwrap();
    let csv = dir.join("labels.csv");
    let csv_before = std::fs::read(&csv).unwrap();
    for target in [&clips[0], &csv] {
        let o = fmgpu(&["index", &s(&dir), "--labels", &s(&csv), "-o", &s(target)]);
        assert_eq!(code(&o), Some(1), "{}", text(&o));
        assert!(text(&o).contains("refusing"), "{}", text(&o));
    }
    assert_eq!(std::fs::read(&clips[0]).unwrap(), before);
    assert_eq!(std::fs::read(&csv).unwrap(), csv_before);
    // merge -o onto one of the libraries it reads.
    let lib = dir.join("a.fmlib");
    let o = fmgpu(&[
        "index",
        &s(&dir),
        "--labels",
        &s(&csv),
        "-o",
        &s(&lib),
        "-q",
    ]);
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    let lib_before = std::fs::read(&lib).unwrap();
    let o = fmgpu(&["merge", &s(&lib), "-o", &s(&lib)]);
    assert_eq!(code(&o), Some(1), "{}", text(&o));
    assert_eq!(std::fs::read(&lib).unwrap(), lib_before);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn labels_that_miss_are_not_silent() {
    let dir = temp_dir("labels");
    let clips = good_clips(&dir, 3);
    let lib = dir.join("lib.fmlib");
    // Quoted fields are read: every clip labelled.
    let o = fmgpu(&[
        "index",
        &s(&dir),
        "--labels",
        &s(&dir.join("labels.csv")),
        "-o",
        &s(&lib),
        "-q",
    ]);
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    let l = fmgpu::library::Library::load(&lib).unwrap();
    assert!(
        l.segments.iter().all(|s| s.label.is_some()),
        "{:?}",
        l.labels
    );
    // A CSV naming none of the inputs, a regex matching no name: errors, nothing written.
    let other = dir.join("other.csv");
    std::fs::write(&other, "file,label\nelsewhere/x.bvh,ok\n").unwrap();
    let none = dir.join("none.fmlib");
    for labels in [["--labels", &s(&other)], ["--label-regex", "^zzz_(.*)$"]] {
        let o = fmgpu(&["index", &s(&dir), labels[0], labels[1], "-o", &s(&none)]);
        assert_eq!(code(&o), Some(1), "{}", text(&o));
        assert!(text(&o).contains("labels none of the 3"), "{}", text(&o));
        assert!(!none.exists());
    }
    // A row for a file that does not exist: indexed, reported, exit 3.
    let missing = dir.join("missing.csv");
    let mut rows = std::fs::read_to_string(dir.join("labels.csv")).unwrap();
    rows.push_str("gone_07.bvh,wipe\n");
    std::fs::write(&missing, rows).unwrap();
    let o = fmgpu(&[
        "index",
        &s(&dir),
        "--labels",
        &s(&missing),
        "-o",
        &s(&none),
        "-q",
    ]);
    assert_eq!(code(&o), Some(3), "{}", text(&o));
    assert!(text(&o).contains("line 5: gone_07.bvh"), "{}", text(&o));
    assert!(none.exists());
    let _ = clips;
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn option_values_are_range_checked() {
    let take = s(&mini("freeform/conversation_01.bvh"));
    for args in [
        vec!["segment", take.as_str(), "--smoothing", "-1"],
        vec!["segment", take.as_str(), "--smoothing", "1e9"],
        vec!["segment", take.as_str(), "--prominence", "2"],
        vec![
            "estimate",
            take.as_str(),
            "--library",
            "x.fmlib",
            "--blend",
            "0",
        ],
        vec![
            "estimate",
            take.as_str(),
            "--library",
            "x.fmlib",
            "--position-weight",
            "-1",
        ],
        vec!["eval", take.as_str(), "--blend", "0"],
        vec!["index", take.as_str(), "-o", "x.fmlib", "--shard", "4/3"],
    ] {
        let o = fmgpu(&args);
        assert_eq!(code(&o), Some(2), "{args:?}: {}", text(&o));
        assert!(!text(&o).contains("panicked"), "{args:?}");
    }
}

#[cfg(unix)]
#[test]
fn closed_or_full_stdout_is_no_panic_and_failures_are_not_success() {
    let gestures = s(&mini("gestures"));
    // `fmgpu segment … | head`: the reader is gone before fmgpu writes.
    let mut child = fmgpu_cmd(&["segment", &gestures])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    assert!(!text(&o).contains("panicked"), "{}", text(&o));
    // A full disk behind stdout: a one-line error, exit 1.
    if let Ok(full) = std::fs::File::create("/dev/full") {
        let o = fmgpu_cmd(&["segment", &gestures])
            .stdout(full)
            .output()
            .unwrap();
        assert_eq!(code(&o), Some(1), "{}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("cannot write to standard output") && !err.contains("panicked"),
            "{err}"
        );
    }
    // segment with every input bad, inspect with a bad hand map: failures.
    let dir = temp_dir("stdout");
    let bad = dir.join("bad.bvh");
    std::fs::write(&bad, "nonsense").unwrap();
    let o = fmgpu(&["segment", &s(&bad)]);
    assert_eq!(code(&o), Some(1), "{}", text(&o));
    let map = dir.join("map.json");
    std::fs::write(&map, "{\"left\": {\"wrist\": \"NoSuchJoint\"}}").unwrap();
    let o = fmgpu(&[
        "inspect",
        &s(&mini("freeform/conversation_01.bvh")),
        "--hand-map",
        &s(&map),
    ]);
    assert_eq!(code(&o), Some(1), "{}", text(&o));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn estimate_serves_the_hand_the_library_has() {
    let dir = temp_dir("onehand");
    let lib = dir.join("right.fmlib");
    let o = fmgpu(&[
        "index",
        &s(&mini("gestures")),
        "--labels",
        &s(&mini("labels.csv")),
        "-o",
        &s(&lib),
        "--hand",
        "right",
        "-q",
    ]);
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    let o = fmgpu(&[
        "estimate",
        &s(&mini("freeform/conversation_01.bvh")),
        "--library",
        &s(&lib),
        "--json",
    ]);
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let hands: Vec<&str> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|h| h["hand"].as_str().unwrap())
        .collect();
    assert_eq!(hands, ["right"]);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("skipped the left hand"),
        "{}",
        text(&o)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn shards_merge_to_the_library_of_one_run() {
    let dir = temp_dir("shards");
    let gestures = s(&mini("gestures"));
    let labels = s(&mini("labels.csv"));
    let whole = dir.join("whole.fmlib");
    let o = fmgpu(&[
        "index",
        &gestures,
        "--labels",
        &labels,
        "-o",
        &s(&whole),
        "-q",
    ]);
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    let parts: Vec<PathBuf> = (1..=3)
        .map(|k| dir.join(format!("part{k}.fmlib")))
        .collect();
    for (k, part) in parts.iter().enumerate() {
        let shard = format!("{}/3", k + 1);
        let o = fmgpu(&[
            "index",
            &gestures,
            "--labels",
            &labels,
            "-o",
            &s(part),
            "--shard",
            &shard,
            "-q",
        ]);
        assert_eq!(code(&o), Some(0), "{}", text(&o));
        let n = fmgpu::library::Library::load(part).unwrap().sources.len();
        assert!(n > 5 && n < 40, "shard {shard}: {n} of 64 files");
    }
    let merged = dir.join("merged.fmlib");
    let mut args = vec!["merge".to_string()];
    // Any order of the parts gives the same library.
    args.extend([2, 0, 1].iter().map(|&k| s(&parts[k])));
    args.extend(["-o".to_string(), s(&merged)]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = fmgpu(&args);
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    assert_eq!(
        std::fs::read(&merged).unwrap(),
        std::fs::read(&whole).unwrap()
    );
    // Overlapping parts are refused.
    let o = fmgpu(&[
        "merge",
        &s(&parts[0]),
        &s(&whole),
        "-o",
        &s(&dir.join("bad.fmlib")),
    ]);
    assert_eq!(code(&o), Some(1), "{}", text(&o));
    assert!(text(&o).contains("overlap"), "{}", text(&o));
    assert!(leftovers(&dir).is_empty(), "{:?}", leftovers(&dir));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Starts `index` on `archive` and stops it with `signal` once it has journaled a few
/// batches; returns its exit status.
#[cfg(unix)]
fn index_and_stop(archive: &Path, labels: &str, out: &Path, signal: i32) -> Option<i32> {
    let journal = out.with_file_name(format!(
        ".{}.fmgpu-journal",
        out.file_name().unwrap().to_string_lossy()
    ));
    let mut child = fmgpu_cmd(&[
        "index",
        &s(archive),
        "--labels",
        labels,
        "-o",
        &s(out),
        "--batch-mb",
        "1",
        "-q",
    ])
    .stdout(Stdio::null())
    .stderr(Stdio::null())
    .spawn()
    .unwrap();
    let t0 = Instant::now();
    // A few batches in: the journal holds their records.
    while std::fs::metadata(&journal).map_or(0, |m| m.len()) < 200_000 {
        if child.try_wait().unwrap().is_some() || t0.elapsed() > Duration::from_secs(300) {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    // SAFETY: signals a child this test started.
    unsafe { libc::kill(child.id() as libc::pid_t, signal) };
    let status = child.wait().unwrap();
    use std::os::unix::process::ExitStatusExt;
    status.code().or(status.signal().map(|s| 128 + s))
}

#[cfg(unix)]
#[test]
fn an_interrupted_index_resumes_to_the_library_of_an_uninterrupted_run() {
    let dir = temp_dir("resume");
    let archive = dir.join("archive");
    let o = Command::new(env!("CARGO_BIN_EXE_fmgpu"))
        .args([
            "gen-dataset",
            "--out",
            &s(&archive),
            "--seed",
            "9",
            "--reps",
            "25",
            "--freeform",
            "2",
            "--quiet",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let labels = s(&archive.join("labels.csv"));
    let whole = dir.join("whole.fmlib");
    let o = fmgpu(&[
        "index",
        &s(&archive),
        "--labels",
        &labels,
        "-o",
        &s(&whole),
        "-q",
    ]);
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    let want = std::fs::read(&whole).unwrap();
    for (signal, expect) in [
        (libc::SIGTERM, 143),
        (libc::SIGINT, 130),
        (libc::SIGKILL, 137),
    ] {
        let out = dir.join(format!("lib{signal}.fmlib"));
        let status = index_and_stop(&archive, &labels, &out, signal);
        assert_eq!(status, Some(expect), "signal {signal}: not stopped mid-run");
        assert!(!out.exists(), "signal {signal}: a library was written");
        // The work files are kept, and only they (no .PID.tmp).
        let left = leftovers(&dir);
        assert_eq!(left.len(), 2, "signal {signal}: {left:?}");
        assert!(left.iter().all(|n| n.contains(".fmgpu-")), "{left:?}");
        let o = fmgpu(&[
            "index",
            &s(&archive),
            "--labels",
            &labels,
            "-o",
            &s(&out),
            "--resume",
            "-q",
        ]);
        assert_eq!(code(&o), Some(0), "{}", text(&o));
        assert!(text(&o).contains("were done already"), "{}", text(&o));
        assert!(
            std::fs::read(&out).unwrap() == want,
            "signal {signal}: resumed library differs"
        );
        assert!(leftovers(&dir).is_empty(), "{:?}", leftovers(&dir));
    }
    // Without --resume the next run removes an interrupted one's work files.
    let out = dir.join("fresh.fmlib");
    assert_eq!(
        index_and_stop(&archive, &labels, &out, libc::SIGKILL),
        Some(137)
    );
    let o = fmgpu(&[
        "index",
        &s(&archive),
        "--labels",
        &labels,
        "-o",
        &s(&out),
        "-q",
    ]);
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    assert!(text(&o).contains("removed the work files"), "{}", text(&o));
    assert!(std::fs::read(&out).unwrap() == want);
    assert!(leftovers(&dir).is_empty(), "{:?}", leftovers(&dir));
    // Resuming with other settings is refused, and removes nothing.
    let out = dir.join("other.fmlib");
    assert_eq!(
        index_and_stop(&archive, &labels, &out, libc::SIGKILL),
        Some(137)
    );
    let o = fmgpu(&[
        "index",
        &s(&archive),
        "--labels",
        &labels,
        "-o",
        &s(&out),
        "--resume",
        "--hand",
        "left",
        "-q",
    ]);
    assert_eq!(code(&o), Some(1), "{}", text(&o));
    assert!(
        text(&o).contains("other inputs or settings"),
        "{}",
        text(&o)
    );
    assert_eq!(leftovers(&dir).len(), 2);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every file below `dir` (relative path → bytes), journals and temporaries included.
fn tree(dir: &Path) -> std::collections::BTreeMap<PathBuf, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_path_buf();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[cfg(unix)]
#[test]
fn an_interrupted_synth_resumes_to_the_outputs_of_an_uninterrupted_run() {
    let dir = temp_dir("synth-resume");
    let lib = dir.join("lib.fmlib");
    let labels = s(&mini("labels.csv"));
    let o = fmgpu(&[
        "index",
        &s(&mini("gestures")),
        "--labels",
        &labels,
        "-o",
        &s(&lib),
        "-q",
    ]);
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    let synth = |out: &Path, extra: &[&str]| {
        let report = out.with_extension("json");
        let mut args = vec![
            "synth".to_string(),
            s(&mini("gestures")),
            "--library".into(),
            s(&lib),
            "-o".into(),
            s(out),
            "--report".into(),
            s(&report),
        ];
        args.extend(extra.iter().map(|a| a.to_string()));
        args
    };
    let run = |args: &[String]| {
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        fmgpu(&refs)
    };
    let whole = dir.join("whole");
    let o = run(&synth(&whole, &[]));
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    let want = tree(&whole);
    assert_eq!(want.len(), 64, "{:?}", want.keys().collect::<Vec<_>>());
    let want_report = std::fs::read_to_string(whole.with_extension("json"))
        .unwrap()
        .replace(&s(&whole), "OUT");

    // Killed once the journal records a first batch of finished outputs.
    let kill_midway = |out: &Path| {
        let args = synth(out, &[]);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let mut child = fmgpu_cmd(&refs)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let journal = out.join(".fmgpu-synth.journal");
        let t0 = Instant::now();
        while std::fs::read_to_string(&journal).map_or(0, |t| t.lines().count()) < 2 {
            if child.try_wait().unwrap().is_some() || t0.elapsed() > Duration::from_secs(300) {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        // SAFETY: signals a child this test started.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGKILL) };
        use std::os::unix::process::ExitStatusExt;
        let status = child.wait().unwrap();
        assert_eq!(status.signal(), Some(libc::SIGKILL), "not stopped mid-run");
        let done = tree(out).len();
        assert!(done > 1 && done < 65, "{done} files after the kill");
    };
    let part = dir.join("part");
    kill_midway(&part);
    let o = run(&synth(&part, &["--resume"]));
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    assert!(text(&o).contains("were done already"), "{}", text(&o));
    assert!(tree(&part) == want, "resumed outputs differ");
    let report = std::fs::read_to_string(part.with_extension("json"))
        .unwrap()
        .replace(&s(&part), "OUT");
    assert_eq!(report, want_report, "resumed report differs");

    // Resuming with other settings is refused and keeps the journal; without --resume
    // the next run starts over and says so.
    let other = dir.join("other");
    kill_midway(&other);
    let o = run(&synth(&other, &["--resume", "--transitions", "global"]));
    assert_eq!(code(&o), Some(1), "{}", text(&o));
    assert!(
        text(&o).contains("other inputs, library or settings"),
        "{}",
        text(&o)
    );
    assert!(other.join(".fmgpu-synth.journal").exists());
    let o = run(&synth(&other, &[]));
    assert_eq!(code(&o), Some(0), "{}", text(&o));
    assert!(text(&o).contains("removed the journal"), "{}", text(&o));
    assert!(tree(&other) == want, "restarted outputs differ");
    std::fs::remove_dir_all(&dir).unwrap();
}
