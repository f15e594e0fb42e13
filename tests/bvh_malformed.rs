//! The malformed-input suite: each broken file must give one typed error of the right kind at
//! the right line (and column, counted by hand below), never a panic or a huge allocation.
use fmgpu::mocap::{
    parse_bvh, read_bvh, read_bvh_with, BvhError, BvhErrorKind, BvhReadError, FrameRate,
    FrameRateError, ReadOptions, MAX_DEPTH,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use BvhErrorKind::*;

/// Line numbers below refer to this file.
const BASE: &str = "HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.04
1 2 3 4 5 6 7 8 9
1 2 3 4 5 6 7 8 9
";

fn fail(text: &[u8]) -> BvhError {
    match parse_bvh(text) {
        Err(e) => e,
        Ok(b) => panic!(
            "parsed, expected an error: {} joints\n--- input ---\n{}",
            b.skeleton.joints.len(),
            String::from_utf8_lossy(text)
        ),
    }
}

/// `BASE` with `from` replaced by `to` (which must occur).
fn edit(from: &str, to: &str) -> String {
    assert!(BASE.contains(from), "{from:?} not in BASE");
    BASE.replacen(from, to, 1)
}

#[track_caller]
fn check(text: impl AsRef<[u8]>, kind: BvhErrorKind, line: usize, column: usize) -> BvhError {
    let e = fail(text.as_ref());
    assert_eq!(
        (e.kind, e.line, e.column),
        (kind, line, column),
        "error was: {e}"
    );
    e
}

#[test]
fn the_base_file_is_valid() {
    let b = parse_bvh(BASE.as_bytes()).unwrap();
    assert_eq!(b.motion.values.len(), 18);
}

#[test]
fn missing_brace_reads_like_the_example() {
    let e = check(
        edit("\t{\n\t\tOFFSET 0 10", "\t\tOFFSET 0 10"),
        UnexpectedToken,
        7,
        3,
    );
    assert_eq!(
        e.to_string(),
        "line 7, column 3: expected '{' after joint name, found 'OFFSET'"
    );
}

#[test]
fn crlf_and_lone_cr_count_lines_the_same() {
    let text = edit("\t{\n\t\tOFFSET 0 10", "\t\tOFFSET 0 10");
    check(text.replace('\n', "\r\n"), UnexpectedToken, 7, 3);
    check(text.replace('\n', "\r"), UnexpectedToken, 7, 3);
    check(
        format!("\u{FEFF}{}", text.replace('\n', "\r")),
        UnexpectedToken,
        7,
        3,
    );
}

#[test]
fn no_hierarchy() {
    check(b"", MissingHierarchy, 1, 1);
    check(b"  \n\n", MissingHierarchy, 3, 1);
    check(BASE.replacen("HIERARCHY\n", "", 1), MissingHierarchy, 1, 1);
    check(b"\xFF\xFEH\0I\0", MissingHierarchy, 1, 1);
    let e = check(b"HIERARCH Y", MissingHierarchy, 1, 1);
    assert_eq!(
        e.to_string(),
        "line 1, column 1: missing HIERARCHY: expected 'HIERARCHY', found 'HIERARCH'"
    );
}

#[test]
fn truncated_in_the_hierarchy() {
    let cut = BASE.find("\t\tEnd Site").unwrap();
    let e = check(&BASE.as_bytes()[..cut], UnexpectedEnd, 10, 1);
    assert_eq!(
        e.to_string(),
        "line 10, column 1: expected 'JOINT', 'End Site' or '}' in joint 'Spine', found end of file"
    );
    // Inside a number, a keyword, a name and the End Site.
    check(
        &BASE.as_bytes()[..BASE.find("10 0").unwrap() + 1],
        UnexpectedEnd,
        8,
        13,
    );
    check(
        &BASE.as_bytes()[..BASE.find("CHANN").unwrap() + 5],
        UnexpectedToken,
        5,
        2,
    );
    check(
        &BASE.as_bytes()[..BASE.find("Spine").unwrap() + 3],
        UnexpectedEnd,
        6,
        11,
    );
    check(
        &BASE.as_bytes()[..BASE.find("\t\t\tOFFSET").unwrap()],
        UnexpectedEnd,
        12,
        1,
    );
    check(b"HIERARCHY\n", UnexpectedEnd, 2, 1);
}

#[test]
fn joint_name_missing_or_not_utf8() {
    check(edit("JOINT Spine", "JOINT"), UnexpectedToken, 7, 2);
    check(edit("ROOT Hips", "ROOT"), UnexpectedToken, 3, 1);
    // "\tJOINT Sp" is 9 characters: the bad byte is column 10.
    let mut bytes = BASE.as_bytes().to_vec();
    let at = BASE.find("Spine").unwrap() + 2;
    bytes.insert(at, 0xFF);
    check(&bytes, InvalidUtf8, 6, 10);
}

#[test]
fn duplicate_joint_name() {
    let e = check(edit("JOINT Spine", "JOINT Hips"), DuplicateJointName, 6, 8);
    assert!(e.to_string().contains("line 2, column 6"), "{e}");
}

#[test]
fn bad_offsets() {
    // "\t\tOFFSET 0 " is 11 characters.
    check(edit("OFFSET 0 10 0", "OFFSET 0 1O 0"), BadNumber, 8, 12);
    check(edit("OFFSET 0 10 0", "OFFSET 0 nan 0"), NonFinite, 8, 12);
    check(edit("OFFSET 0 10 0", "OFFSET 0 -inf 0"), NonFinite, 8, 12);
    check(edit("OFFSET 0 10 0", "OFFSET 0 1e39 0"), NonFinite, 8, 12);
    // Two numbers, then CHANNELS is read as the third.
    check(edit("OFFSET 0 10 0", "OFFSET 0 10"), BadNumber, 9, 3);
    check(edit("\tOFFSET 0 0 0\n", ""), UnexpectedToken, 4, 2);
    check(
        edit(
            "\t\tOFFSET 0 10 0\n",
            "\t\tOFFSET 0 10 0\n\t\tOFFSET 1 1 1\n",
        ),
        UnexpectedToken,
        9,
        3,
    );
}

#[test]
fn bad_channels() {
    // "\t\tCHANNELS 3 Zrotation " is 23 characters.
    check(
        edit("3 Zrotation Xrotation", "3 Zrotation Xrot"),
        BadChannelName,
        9,
        24,
    );
    check(
        edit("3 Zrotation Xrotation", "3 Zrotation Zrotation"),
        DuplicateChannel,
        9,
        24,
    );
    // Too few names: End Site stands where the third should.
    check(
        edit(
            "Zrotation Xrotation Yrotation\n\t\tEnd",
            "Zrotation Xrotation\n\t\tEnd",
        ),
        ChannelCountMismatch,
        10,
        3,
    );
    // Too many: the fourth name is reported.
    check(
        edit("CHANNELS 3 Zrotation", "CHANNELS 2 Zrotation"),
        ChannelCountMismatch,
        9,
        34,
    );
    check(
        edit("CHANNELS 3", "CHANNELS 7"),
        ChannelCountMismatch,
        9,
        12,
    );
    check(edit("CHANNELS 3", "CHANNELS three"), BadNumber, 9, 12);
    check(edit("CHANNELS 3", "CHANNELS -3"), BadNumber, 9, 12);
    check(
        edit("CHANNELS 3", "CHANNELS 99999999999999999999999"),
        BadNumber,
        9,
        12,
    );
    // CHANNELS after a child joint: the data order would be ambiguous.
    let e = check(
        edit("\t}\n}\nMOTION", "\t}\n\tCHANNELS 1 Xrotation\n}\nMOTION"),
        UnexpectedToken,
        15,
        2,
    );
    assert!(e.to_string().contains("CHANNELS comes once"), "{e}");
}

#[test]
fn bad_end_sites_and_braces() {
    check(edit("End Site", "End Sight"), UnexpectedToken, 10, 7);
    check(
        edit(
            "\t\t}\n\t}",
            "\t\t}\n\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 1 1 1\n\t\t}\n\t}",
        ),
        UnexpectedToken,
        14,
        3,
    );
    // Without the End Site's '}', the joint's own closes it, and the root is still open at
    // MOTION (line 15 once a line is gone).
    check(
        edit("\t\t\tOFFSET 0 5 0\n\t\t}", "\t\t\tOFFSET 0 5 0"),
        UnexpectedToken,
        15,
        1,
    );
    check(edit("}\nMOTION", "}\n}\nMOTION"), UnexpectedToken, 16, 1);
    // A missing '}' leaves the root open when MOTION arrives.
    check(edit("}\nMOTION", "MOTION"), UnexpectedToken, 15, 1);
    check(
        b"HIERARCHY\nMOTION\nFrames: 0\nFrame Time: 1\n",
        UnexpectedToken,
        2,
        1,
    );
    check(edit("\tJOINT Spine", "\tJOIN Spine"), UnexpectedToken, 6, 2);
}

#[test]
fn missing_or_broken_motion_header() {
    let hierarchy_only = &BASE[..BASE.find("MOTION").unwrap()];
    let e = check(hierarchy_only, MissingMotion, 16, 1);
    assert!(e.to_string().contains("expected 'MOTION'"), "{e}");
    check(format!("{hierarchy_only}MOTION\n"), UnexpectedEnd, 17, 1);
    check(edit("Frames: 2\n", ""), UnexpectedToken, 17, 1);
    check(edit("Frames: 2", "Frames 2"), UnexpectedToken, 17, 8);
    check(edit("Frames: 2", "Frames: -2"), BadNumber, 17, 9);
    check(edit("Frames: 2", "Frames: 2.5"), BadNumber, 17, 9);
    check(edit("Frames: 2", "Frames:two"), BadNumber, 17, 8);
    check(
        edit("Frames: 2", "Frames: 99999999999999999999999"),
        BadNumber,
        17,
        9,
    );
    check(
        edit("Frame Time: 0.04", "Frame Time: nan"),
        NonFinite,
        18,
        13,
    );
    check(
        edit("Frame Time: 0.04", "Frame Time: 1e999"),
        NonFinite,
        18,
        13,
    );
    check(
        edit("Frame Time: 0.04", "Frame Time: -0.04"),
        BadFrameTime,
        18,
        13,
    );
    check(
        edit("Frame Time: 0.04", "Frame Time: fast"),
        BadNumber,
        18,
        13,
    );
    check(
        edit("Frame Time: 0.04", "FrameTime: 0.04"),
        UnexpectedToken,
        18,
        1,
    );
    check(&BASE[..BASE.find("0.04").unwrap()], UnexpectedEnd, 18, 13);
}

#[test]
fn bad_motion_values() {
    // Second data row "1 2 3 " is 6 characters.
    let row = "1 2 3 4 5 6 7 8 9\n";
    let second = |to: &str| {
        let at = BASE.rfind(row).unwrap();
        format!("{}{to}", &BASE[..at])
    };
    check(second("1 2 3 nan 5 6 7 8 9\n"), NonFinite, 20, 7);
    check(second("1 2 3 inf 5 6 7 8 9\n"), NonFinite, 20, 7);
    check(second("1 2 3 -Infinity 5 6 7 8 9\n"), NonFinite, 20, 7);
    check(second("1 2 3 1e39 5 6 7 8 9\n"), NonFinite, 20, 7);
    check(second("1 2 3 1.2.3 5 6 7 8 9\n"), BadNumber, 20, 7);
    check(second("1 2 3 4,5 6 7 8 9\n"), BadNumber, 20, 7);
    check(second("1 2 3 } 5 6 7 8 9\n"), BadNumber, 20, 7);
    let mut bytes = second("1 2 3 ").into_bytes();
    bytes.extend_from_slice(b"\xC3\x28 5 6 7 8 9\n");
    check(&bytes, BadNumber, 20, 7);
    let e = check(second("1 2 3 4 5 6 7 8 NaN\n"), NonFinite, 20, 17);
    assert!(e.to_string().contains("value 9 of frame 2"), "{e}");
}

#[test]
fn frame_count_disagrees_with_the_data() {
    // One row short: the error sits just after the last value ("1 2 … 9" is 17 characters).
    let e = check(edit("Frames: 2", "Frames: 3"), FrameCountMismatch, 20, 18);
    assert_eq!(
        e.to_string(),
        "line 20, column 18: frame count mismatch: expected 3 frames × 9 channels = 27 values \
         (declared on line 17), found 18 (2 whole frames and 0 values)"
    );
    // One row too many: the error is at the first extra value.
    let e = check(edit("Frames: 2", "Frames: 1"), FrameCountMismatch, 20, 1);
    assert!(e.to_string().contains("found 18 values"), "{e}");
    // One value short in the last row (wrapped data is fine, missing data is not).
    check(
        BASE.replacen("7 8 9\n", "7 8\n", 2)
            .replacen("7 8\n", "7 8 9\n", 1),
        FrameCountMismatch,
        20,
        16,
    );
    // No data at all: just after the frame time.
    check(
        &BASE[..BASE.find("1 2 3").unwrap()],
        FrameCountMismatch,
        18,
        17,
    );
    // A second file pasted after the first.
    check(format!("{BASE}{BASE}"), FrameCountMismatch, 21, 1);
    // Frames × channels beyond u64 must not overflow.
    check(
        edit("Frames: 2", "Frames: 18446744073709551615"),
        FrameCountMismatch,
        20,
        18,
    );
}

#[test]
fn nesting_deeper_than_the_limit_is_an_error_not_a_stack_overflow() {
    // Each level is three lines, root on lines 2–4: joint k (from 1) starts at line 3k − 1.
    let levels = 100_000;
    let mut text = String::from("HIERARCHY\nROOT j0\n{\nOFFSET 0 0 0\n");
    for k in 1..levels {
        text.push_str(&format!("JOINT j{k}\n{{\nOFFSET 0 0 1\n"));
    }
    let e = check(&text, TooDeep, 3 * (MAX_DEPTH + 1) - 1, 1);
    assert!(
        e.to_string().contains(&format!("at most {MAX_DEPTH}")),
        "{e}"
    );
    // Braces alone nest too: "{ { { …" opens no joints, it is simply wrong.
    check(
        format!("HIERARCHY\nROOT a\n{}", "{ ".repeat(levels)),
        UnexpectedToken,
        3,
        3,
    );
}

#[test]
fn errors_count_columns_in_characters() {
    // "ROOT Hüfte { OFFSET 1 2 " is 24 characters (26 bytes).
    check(
        "HIERARCHY\nROOT Hüfte { OFFSET 1 2 x\n".as_bytes(),
        BadNumber,
        2,
        25,
    );
}

#[test]
fn read_bvh_names_the_file() {
    let dir = std::env::temp_dir().join(format!("fmgpu-bvh-malformed-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("broken.bvh");
    std::fs::write(&path, edit("Frames: 2", "Frames: 3")).unwrap();
    let e = read_bvh(&path).unwrap_err();
    assert!(matches!(&e, BvhReadError::Parse { source, .. } if source.kind == FrameCountMismatch));
    assert!(
        e.to_string()
            .starts_with(&format!("{}: line 20, column 18:", path.display())),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn default_read_options_keep_the_strict_frame_count() {
    let dir = std::env::temp_dir().join(format!("fmgpu-bvh-strict-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("short.bvh");
    std::fs::write(&path, edit("Frames: 2", "Frames: 3")).unwrap();
    let e = read_bvh_with(&path, &ReadOptions::default()).unwrap_err();
    assert_eq!(
        e.parse_error().map(|p| (p.kind, p.line)),
        Some((FrameCountMismatch, 20))
    );
    assert_eq!(e.to_string(), read_bvh(&path).unwrap_err().to_string());
    assert!(
        e.to_string()
            .starts_with(&format!("{}: line 20, column 18:", path.display())),
        "{e}"
    );
    // The frame-rate override alone does not relax the count.
    let options = ReadOptions {
        fps: Some(FrameRate::new(15.0).unwrap()),
        ..ReadOptions::default()
    };
    assert!(read_bvh_with(&path, &options).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_frame_rate_overrides_are_refused_clearly() {
    for bad in [
        0.0,
        -15.0,
        10_000.5,
        1e9,
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ] {
        let e = FrameRate::new(bad).unwrap_err();
        assert!(matches!(e, FrameRateError::OutOfRange(_)), "{bad}: {e:?}");
        assert!(
            e.to_string().contains("above 0 and at most 10000 fps"),
            "{bad}: {e}"
        );
    }
    assert_eq!(
        FrameRate::new(0.0).unwrap_err().to_string(),
        "frame rate 0 fps is out of range: it must be finite, above 0 and at most 10000 fps"
    );
    for bad in ["", "fifteen", "15fps", "1/15"] {
        assert_eq!(
            bad.parse::<FrameRate>().unwrap_err(),
            FrameRateError::NotANumber(bad.into())
        );
    }
    assert!("NaN".parse::<FrameRate>().is_err());
    assert!("-1".parse::<FrameRate>().is_err());
    // The edges themselves are fine.
    assert_eq!(FrameRate::new(10_000.0).unwrap().fps(), 10_000.0);
    assert_eq!(
        " 15 ".parse::<FrameRate>().unwrap().frame_time(),
        1.0 / 15.0
    );
    assert_eq!(FrameRate::new(1e-3).unwrap().frame_time(), 1000.0);
}

// Per-thread live-byte accounting, so the test below sees only its own allocations while the
// other tests run on other threads.
struct PeakAlloc;

thread_local! {
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn note(delta: isize) {
    let _ = LIVE.try_with(|live| {
        let now = live.get() + delta;
        live.set(now);
        let _ = PEAK.try_with(|peak| peak.set(peak.get().max(now)));
    });
}

// SAFETY: every call is forwarded unchanged to the system allocator; the wrapper only counts.
unsafe impl GlobalAlloc for PeakAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            note(layout.size() as isize);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            note(layout.size() as isize);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        note(-(layout.size() as isize));
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            note(new_size as isize - layout.size() as isize);
        }
        p
    }
}

#[global_allocator]
static GLOBAL: PeakAlloc = PeakAlloc;

/// Peak bytes this thread held at once while `f` ran, above what it held before.
fn peak_bytes<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(before));
    let out = f();
    (out, (PEAK.with(Cell::get) - before).max(0) as usize)
}

#[test]
fn enormous_declared_frame_counts_allocate_by_the_input_size() {
    // The counter works: an honest 2,000-value file keeps its 8 KB of f32s.
    let big = format!(
        "HIERARCHY\nROOT A\n{{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}}\nMOTION\nFrames: 2000\n\
         Frame Time: 1\n{}",
        "1\n".repeat(2000)
    );
    let (parsed, peak) = peak_bytes(|| parse_bvh(big.as_bytes()));
    assert!(parsed.is_ok());
    assert!(peak >= 8000, "counted only {peak} bytes");

    // 10^15 frames × 9 channels would be 36 PB up front; a 350-byte file can hold at most
    // ~200 values.
    for frames in ["1000000000000000", "18446744073709551615"] {
        let text = edit("Frames: 2", &format!("Frames: {frames}"));
        let (result, peak) = peak_bytes(|| parse_bvh(text.as_bytes()));
        assert_eq!(result.map_err(|e| e.kind), Err(FrameCountMismatch));
        assert!(peak < 16 * 1024, "{frames} frames: peak {peak} bytes");
    }
}
