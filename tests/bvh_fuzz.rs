//! Seeded mutation fuzzing of the BVH reader: thousands of broken variants of valid files must
//! each give `Ok` or a typed error, never a panic or a hang, and whatever parses must satisfy
//! the data model's invariants and survive a write → read trip unchanged.
use fmgpu::bench_data::{random_motion, skeleton_51};
use fmgpu::mocap::{
    bvh_to_string, parse_bvh, parse_bvh_with, Bvh, BvhError, ReadOptions, WriteOptions, MAX_DEPTH,
};
use fmgpu::rng::Rng;
use std::collections::{BTreeMap, HashSet};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::{Duration, Instant};

const SEED: u64 = 0xF022_B0A7;

/// A hang detector, not a speed test: the largest input is ~100 KB, parsed in well under a
/// millisecond in release; only a loop that never ends (or goes quadratic) gets near this.
const PER_PARSE_LIMIT: Duration = Duration::from_secs(2);

const TEXTBOOK: &str = "HIERARCHY
ROOT Hips
{
\tOFFSET 0.00 0.00 0.00
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Chest
\t{
\t\tOFFSET 0.0 5.21 0.0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0.0 10.0 -1.5
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.033333
8.03 35.01 88.36 -3.41 14.78 -164.35 1 2 3
7.81 35.10 86.47 -3.78 12.94 -166.97 -1 -2 -3
7.5e0 3.5E1 +86 -.5 12. 0 -0 1e-3 9
";

/// Exporter quirks together: BOM, CRLF, tabs, Mixamo names, a 6-channel non-root joint,
/// "Frame Time:" without a space, wrapped motion lines, trailing blanks.
const MIXAMO: &str = "\u{FEFF}HIERARCHY\r\nROOT mixamorig:Hips\r\n{\r\n  OFFSET 0 98.5 0\r\n  \
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\r\n  \
    JOINT mixamorig:LeftHand\r\n  {\r\n    OFFSET 27 0 0\r\n    \
    CHANNELS 6 Yrotation Xposition Zrotation Yposition Xrotation Zposition\r\n    \
    JOINT mixamorig:LeftHandIndex1\r\n    {\r\n      OFFSET 9.1 0.2 2.4\r\n      \
    CHANNELS 3 Xrotation Zrotation Yrotation\r\n      End Site\r\n      {\r\n        \
    OFFSET 2 0 0\r\n      }\r\n    }\r\n  }\r\n}\r\nROOT Prop\r\n{\r\n\tOFFSET 1 2 3\r\n\t\
    CHANNELS 1 zrotation\r\n}\r\nMOTION\r\nFrames:2\r\nFrame Time:0.0083333\r\n\
    1 2 3 4 5 6 7 8 9\r\n10 11 12 13 14 15 16   \r\n1e1 2E-1\r\n\
    -1 -2 -3 -4 -5 -6 -7 -8 -9 -10 -11 -12 -13 -14\r\n\r\n\r\n";

/// No frames, so edits to the hierarchy (duplicated joints, dropped channels) can still parse
/// and have their result checked; three roots, joints without channels.
const ZERO_FRAMES: &str = "HIERARCHY
ROOT A
{
 OFFSET 0 0 0
 CHANNELS 3 Xposition Yposition Zposition
 JOINT B
 {
  OFFSET 1 0 0
  CHANNELS 0
  End Site
  {
   OFFSET 0 1 0
  }
 }
 JOINT C
 {
  OFFSET 0 0 1
  CHANNELS 2 Yrotation Xrotation
 }
}
ROOT D
{
 OFFSET 5 5 5
}
ROOT E
{
 OFFSET 6 6 6
 CHANNELS 1 Zrotation
}
MOTION
Frames: 0
Frame Time: 0.04
";

/// Junk that stands in for a number.
const BAD_NUMBERS: [&str; 22] = [
    "nan",
    "NaN",
    "inf",
    "-inf",
    "infinity",
    "1e39",
    "-3.5e38",
    "1e-50",
    "0x10",
    "1.2.3",
    "--1",
    "1e",
    ".",
    "+",
    "1,5",
    "١٢",
    "12abc",
    "-0",
    "99999999999999999999999",
    "{",
    "}",
    "\u{FEFF}",
];

/// Fragments to splice in: structure, numbers, line breaks, odd bytes.
const FRAGMENTS: [&str; 24] = [
    "{",
    "}",
    "JOINT X",
    "JOINT",
    "End Site",
    "End",
    "OFFSET",
    "OFFSET 1 2 3",
    "CHANNELS 3",
    "CHANNELS 6 Xposition",
    "Zrotation",
    "MOTION",
    "Frames:",
    "Frames: 1000000000000",
    "Frame Time:",
    "ROOT",
    "HIERARCHY",
    "nan",
    "1e39",
    "\r\n",
    "\r",
    "\n",
    "\t",
    ":",
];

struct Stats {
    inputs: usize,
    ok: usize,
    kinds: BTreeMap<String, usize>,
    slowest: Duration,
}

fn lines_in(input: &[u8]) -> usize {
    let mut lines = 1;
    for (i, &b) in input.iter().enumerate() {
        if b == b'\n' || (b == b'\r' && input.get(i + 1) != Some(&b'\n')) {
            lines += 1;
        }
    }
    lines
}

fn check_ok(b: &Bvh) -> Result<(), String> {
    let joints = &b.skeleton.joints;
    let mut next_channel = 0;
    let mut names = HashSet::new();
    let mut depth = vec![0usize; joints.len()];
    for (i, j) in joints.iter().enumerate() {
        if let Some(p) = j.parent {
            if p >= i {
                return Err(format!("joint {i} has parent {p}, not before it"));
            }
            depth[i] = depth[p] + 1;
        }
        if depth[i] >= MAX_DEPTH {
            return Err(format!("joint {i} nested {} deep", depth[i] + 1));
        }
        if j.first_channel != next_channel {
            return Err(format!(
                "{}: first_channel {} ≠ {next_channel}",
                j.name, j.first_channel
            ));
        }
        next_channel += j.channels.len();
        let unique: HashSet<_> = j.channels.iter().collect();
        if j.channels.len() > 6 || unique.len() != j.channels.len() {
            return Err(format!("{}: channels {:?}", j.name, j.channels));
        }
        if j.name.is_empty() || j.name.trim() != j.name || j.name.contains(['\n', '\r', '{', '}']) {
            return Err(format!("bad name {:?}", j.name));
        }
        if !names.insert(j.name.as_str()) {
            return Err(format!("duplicate name {:?}", j.name));
        }
        let offsets = j
            .offset
            .to_array()
            .into_iter()
            .chain(j.end_site.map_or([0.0; 3], |e| e.to_array()));
        if offsets.into_iter().any(|x| !x.is_finite()) {
            return Err(format!("{}: non-finite offset", j.name));
        }
    }
    let m = &b.motion;
    if m.channels_per_frame != next_channel {
        return Err(format!(
            "channels_per_frame {} ≠ {next_channel}",
            m.channels_per_frame
        ));
    }
    if m.values.len() != m.num_frames * m.channels_per_frame {
        return Err(format!(
            "{} values for {} frames × {} channels",
            m.values.len(),
            m.num_frames,
            m.channels_per_frame
        ));
    }
    if m.values.iter().any(|x| !x.is_finite()) || !(m.frame_time >= 0.0 && m.frame_time.is_finite())
    {
        return Err("non-finite motion value or bad frame time".into());
    }
    // Whatever the reader accepts, the writer can write and the reader read back unchanged.
    let text = bvh_to_string(b, &WriteOptions::default())
        .map_err(|e| format!("the reader accepted what the writer rejects: {e}"))?;
    match parse_bvh(text.as_bytes()) {
        Ok(again) if again == *b => Ok(()),
        Ok(_) => Err("write → read changed the capture".into()),
        Err(e) => Err(format!("written text does not parse: {e}")),
    }
}

fn check_err(e: &BvhError, input: &[u8]) -> Result<(), String> {
    let lines = lines_in(input);
    if e.line == 0 || e.line > lines || e.column == 0 || e.column > input.len() + 1 {
        return Err(format!(
            "position {}:{} outside the input ({lines} lines)",
            e.line, e.column
        ));
    }
    let message = e.to_string();
    if !message.starts_with(&format!("line {}, column {}: ", e.line, e.column)) {
        return Err(format!("message {message:?}"));
    }
    Ok(())
}

fn run_one(stats: &mut Stats, case: &str, input: &[u8]) {
    stats.inputs += 1;
    let started = Instant::now();
    let result = catch_unwind(AssertUnwindSafe(|| parse_bvh(input)));
    let took = started.elapsed();
    stats.slowest = stats.slowest.max(took);
    // The lenient reading keeps the same invariants, and reads what the strict one reads
    // exactly as it does.
    let lenient = ReadOptions {
        accept_frame_count: true,
        ..ReadOptions::default()
    };
    let lenient_result = catch_unwind(AssertUnwindSafe(|| parse_bvh_with(input, &lenient)));
    let verdict = match &result {
        Err(_) => Err("panicked".to_string()),
        Ok(Ok(b)) => check_ok(b),
        Ok(Err(e)) => check_err(e, input),
    }
    .and_then(|()| match (&result, &lenient_result) {
        (_, Err(_)) => Err("panicked when lenient".to_string()),
        (Ok(Ok(b)), Ok(Ok((l, w)))) if l == b && w.is_empty() => Ok(()),
        (Ok(Ok(_)), Ok(_)) => Err("lenient reading differs from the strict one".to_string()),
        (_, Ok(Ok((l, _)))) => check_ok(l).map_err(|e| format!("lenient: {e}")),
        (_, Ok(Err(e))) => check_err(e, input).map_err(|e| format!("lenient: {e}")),
    })
    .and_then(|()| {
        if took > PER_PARSE_LIMIT {
            Err(format!("took {took:?}"))
        } else {
            Ok(())
        }
    });
    if let Err(why) = verdict {
        let path =
            std::env::temp_dir().join(format!("fmgpu-fuzz-failure-{}.bvh", std::process::id()));
        let _ = std::fs::write(&path, input);
        panic!(
            "seed {SEED:#x}, input {} ({case}): {why}; input saved to {}",
            stats.inputs,
            path.display()
        );
    }
    match result {
        Ok(Ok(_)) => stats.ok += 1,
        Ok(Err(e)) => *stats.kinds.entry(format!("{:?}", e.kind)).or_default() += 1,
        Err(_) => {}
    }
}

/// Byte ranges of whitespace-separated tokens.
fn tokens(input: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = None;
    for (i, &b) in input.iter().enumerate() {
        let space = b.is_ascii_whitespace();
        match (start, space) {
            (None, false) => start = Some(i),
            (Some(s), true) => {
                out.push((s, i));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push((s, input.len()));
    }
    out
}

fn split_lines(input: &[u8]) -> Vec<Vec<u8>> {
    input
        .split_inclusive(|&b| b == b'\n')
        .map(<[u8]>::to_vec)
        .collect()
}

fn pick<'a>(rng: &mut Rng, items: &[&'a str]) -> &'a str {
    items[rng.below(items.len())]
}

/// One random edit of `input`; returns what it did, for the failure message.
fn mutate(rng: &mut Rng, input: &mut Vec<u8>) -> &'static str {
    let len = input.len();
    let at = rng.below(len + 1);
    match rng.below(13) {
        0 if len > 0 => {
            input[at.min(len - 1)] ^= 1 << rng.below(8);
            "bit flip"
        }
        1 if len > 0 => {
            let b = [
                b'{', b'}', b'\n', b'\r', b' ', b':', b'-', b'.', b'e', 0, 0xFF, 0xC3,
            ];
            input[at.min(len - 1)] = if rng.below(2) == 0 {
                b[rng.below(b.len())]
            } else {
                rng.next_u64() as u8
            };
            "byte set"
        }
        2 => {
            let f = pick(rng, &FRAGMENTS).as_bytes().to_vec();
            input.splice(at..at, f);
            "fragment inserted"
        }
        3 => {
            let n = 1 + rng.below(4);
            let bytes: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
            input.splice(at..at, bytes);
            "random bytes inserted"
        }
        4 if len > 0 => {
            let span = if rng.below(4) == 0 { 200 } else { 3 };
            let n = 1 + rng.below(span);
            let start = at.min(len - 1);
            input.drain(start..(start + n).min(len));
            "bytes deleted"
        }
        5 => {
            input.truncate(at);
            "truncated"
        }
        6..=8 => {
            // A number (or, rarely, any token) replaced by junk or by an extreme value.
            let toks = tokens(input);
            let numeric: Vec<_> = toks
                .iter()
                .filter(|(s, e)| {
                    std::str::from_utf8(&input[*s..*e]).is_ok_and(|t| t.parse::<f64>().is_ok())
                })
                .copied()
                .collect();
            let pool = if numeric.is_empty() || rng.below(5) == 0 {
                &toks
            } else {
                &numeric
            };
            if pool.is_empty() {
                return "nothing to replace";
            }
            let (s, e) = pool[rng.below(pool.len())];
            let junk = match rng.below(4) {
                0 => "1".repeat(1 + rng.below(400)),
                1 => format!("{}", rng.next_u64()),
                _ => pick(rng, &BAD_NUMBERS).to_string(),
            };
            input.splice(s..e, junk.into_bytes());
            "token replaced"
        }
        9 => {
            let mut lines = split_lines(input);
            if !lines.is_empty() {
                let i = rng.below(lines.len());
                let copy = lines[i].clone();
                lines.insert(rng.below(lines.len() + 1), copy);
            }
            *input = lines.concat();
            "line duplicated"
        }
        10 => {
            // A run of lines copied elsewhere: whole joints and End Sites get duplicated.
            let lines = split_lines(input);
            let from = rng.below(lines.len() + 1);
            let to = (from + 2 + rng.below(12)).min(lines.len());
            let run = lines[from..to].concat();
            let at = rng.below(lines.len() + 1);
            *input = [lines[..at].concat(), run, lines[at..].concat()].concat();
            "run of lines duplicated"
        }
        11 => {
            let mut lines = split_lines(input);
            if lines.len() > 1 {
                let (i, j) = (rng.below(lines.len()), rng.below(lines.len()));
                lines.swap(i, j);
            }
            *input = lines.concat();
            "lines swapped"
        }
        _ => {
            let mut lines = split_lines(input);
            if !lines.is_empty() {
                lines.remove(rng.below(lines.len()));
            }
            *input = lines.concat();
            "line deleted"
        }
    }
}

#[test]
fn mutated_bvh_gives_ok_or_a_typed_error_never_a_panic() {
    let started = Instant::now();
    let skeleton = skeleton_51();
    let big = Bvh {
        motion: random_motion(&skeleton, 4, SEED),
        skeleton: skeleton.clone(),
    };
    let longer = Bvh {
        motion: random_motion(&skeleton, 60, SEED ^ 1),
        skeleton,
    };
    let seeds: Vec<(&str, Vec<u8>)> = vec![
        ("textbook", TEXTBOOK.as_bytes().to_vec()),
        (
            "textbook, lone CR",
            TEXTBOOK.replace('\n', "\r").into_bytes(),
        ),
        ("mixamo quirks", MIXAMO.as_bytes().to_vec()),
        ("zero frames", ZERO_FRAMES.as_bytes().to_vec()),
        (
            "51 joints, 4 frames",
            bvh_to_string(&big, &WriteOptions::default())
                .unwrap()
                .into_bytes(),
        ),
        (
            "51 joints, 60 frames, 4 decimals",
            bvh_to_string(&longer, &WriteOptions { decimals: Some(4) })
                .unwrap()
                .into_bytes(),
        ),
    ];
    for (name, text) in &seeds {
        if let Err(e) = parse_bvh(text) {
            panic!("seed file {name} must be valid: {e}");
        }
    }
    let mut stats = Stats {
        inputs: 0,
        ok: 0,
        kinds: BTreeMap::new(),
        slowest: Duration::ZERO,
    };
    // Truncation at every byte of the small files (every 5th of the 51-joint one): every kind
    // of place a file can end, inside every keyword, name, number and line break.
    for (name, text) in &seeds[..5] {
        let step = if text.len() > 5000 { 5 } else { 1 };
        for cut in (0..text.len()).step_by(step) {
            run_one(
                &mut stats,
                &format!("{name} cut at byte {cut}"),
                &text[..cut],
            );
        }
    }
    // Random stacks of one to four edits.
    let mut rng = Rng::new(SEED);
    for round in 0..25_000 {
        let (name, text) = &seeds[rng.below(seeds.len())];
        let mut input = text.clone();
        let mut edits = Vec::new();
        for _ in 0..1 + rng.below(4) {
            edits.push(mutate(&mut rng, &mut input));
        }
        run_one(
            &mut stats,
            &format!("{name}, round {round}: {}", edits.join(", ")),
            &input,
        );
    }
    eprintln!(
        "bvh fuzz: seed {SEED:#x}, {} inputs in {:.2?} ({} Ok, errors {:?}), slowest parse {:.2?}",
        stats.inputs,
        started.elapsed(),
        stats.ok,
        stats.kinds,
        stats.slowest
    );
    assert!(stats.inputs >= 10_000);
    // The mutations must exercise both outcomes and many error kinds, or they test little.
    assert!(stats.ok > 100, "only {} inputs parsed", stats.ok);
    assert!(
        stats.kinds.len() >= 10,
        "error kinds seen: {:?}",
        stats.kinds
    );
}
