//! The BVH reader on small hand-written files, one real-world quirk each, checking every
//! parsed number against the text (exact: each literal is parsed as Rust parses an f32).
use fmgpu::mocap::{
    parse_bvh, parse_bvh_with, read_bvh, read_bvh_with, Bvh, BvhReadError, BvhWarning,
    BvhWarningKind, Channel, FrameRate, Joint, ReadOptions,
};
use glam::Vec3;

use Channel::{Xposition, Xrotation, Yposition, Yrotation, Zposition, Zrotation};

fn parse(text: &str) -> Bvh {
    match parse_bvh(text.as_bytes()) {
        Ok(b) => b,
        Err(e) => panic!("{e}\n--- input ---\n{text}"),
    }
}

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
\tJOINT LeftUpLeg
\t{
\t\tOFFSET 3.91 0.0 0.0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0.0 -8.0 0.0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.033333
8.03 35.01 88.36 -3.41 14.78 -164.35 1 2 3 4 5 6
7.81 35.10 86.47 -3.78 12.94 -166.97 -1 -2 -3 -4 -5 -6
";

const TEXTBOOK_VALUES: [f32; 24] = [
    8.03, 35.01, 88.36, -3.41, 14.78, -164.35, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, //
    7.81, 35.10, 86.47, -3.78, 12.94, -166.97, -1.0, -2.0, -3.0, -4.0, -5.0, -6.0,
];

fn assert_textbook(b: &Bvh) {
    let j = &b.skeleton.joints;
    assert_eq!(j.len(), 3);
    let names: Vec<_> = j.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, ["Hips", "Chest", "LeftUpLeg"]);
    assert_eq!(
        j.iter().map(|j| j.parent).collect::<Vec<_>>(),
        [None, Some(0), Some(0)]
    );
    assert_eq!(j[0].offset, Vec3::ZERO);
    assert_eq!(j[1].offset, Vec3::new(0.0, 5.21, 0.0));
    assert_eq!(j[2].offset, Vec3::new(3.91, 0.0, 0.0));
    assert_eq!(
        j[0].channels,
        [Xposition, Yposition, Zposition, Zrotation, Xrotation, Yrotation]
    );
    assert_eq!(j[1].channels, [Zrotation, Xrotation, Yrotation]);
    assert_eq!(
        j.iter().map(|j| j.first_channel).collect::<Vec<_>>(),
        [0, 6, 9]
    );
    assert_eq!(j[0].end_site, None);
    assert_eq!(j[1].end_site, Some(Vec3::new(0.0, 10.0, -1.5)));
    assert_eq!(j[2].end_site, Some(Vec3::new(0.0, -8.0, 0.0)));
    let m = &b.motion;
    assert_eq!(m.frame_time, 0.033333);
    assert_eq!(m.num_frames, 2);
    assert_eq!(m.channels_per_frame, 12);
    assert_eq!(m.values, TEXTBOOK_VALUES);
}

#[test]
fn textbook_file() {
    assert_textbook(&parse(TEXTBOOK));
}

#[test]
fn lf_crlf_lone_cr_and_mixed_line_breaks_read_the_same() {
    let crlf = TEXTBOOK.replace('\n', "\r\n");
    let cr = TEXTBOOK.replace('\n', "\r");
    // Alternate the three styles line by line.
    let mut mixed = String::new();
    for (i, line) in TEXTBOOK.lines().enumerate() {
        mixed.push_str(line);
        mixed.push_str(["\n", "\r\n", "\r"][i % 3]);
    }
    for text in [crlf, cr, mixed] {
        assert_textbook(&parse(&text));
    }
}

#[test]
fn utf8_bom_trailing_blank_lines_and_trailing_spaces() {
    let mut text = String::from("\u{FEFF}");
    for line in TEXTBOOK.lines() {
        text.push_str(line);
        text.push_str("  \t \n");
    }
    text.push_str("\n\n   \n\t\n");
    assert_textbook(&parse(&text));
}

#[test]
fn tabs_runs_of_spaces_and_blank_lines_anywhere() {
    let text = "  HIERARCHY\n\n\
        ROOT \t  Hips\n\
        {\n\
        \t \t OFFSET\t1.5    -2   \t3\n\
        CHANNELS   3\t\tXrotation  Yrotation    Zrotation\n\
        \n\
        End    \t Site\n\
        {   OFFSET 0   0\t0   }\n\
        }\n\n\
        MOTION   \n\
        Frames:\t\t1\n\
        Frame     Time:    \t 0.5\n\
        \t10    20\t\t30   \n";
    let b = parse(text);
    let j = &b.skeleton.joints[0];
    assert_eq!(j.name, "Hips");
    assert_eq!(j.offset, Vec3::new(1.5, -2.0, 3.0));
    assert_eq!(j.channels, [Xrotation, Yrotation, Zrotation]);
    assert_eq!(j.end_site, Some(Vec3::ZERO));
    assert_eq!(b.motion.frame_time, 0.5);
    assert_eq!(b.motion.values, [10.0, 20.0, 30.0]);
}

/// One frame of `channels` values 1, 2, 3, …, so each joint's slice is easy to predict.
fn counting_file(joints: &str, channels: usize) -> String {
    let values: Vec<String> = (1..=channels).map(|v| v.to_string()).collect();
    format!(
        "HIERARCHY\n{joints}MOTION\nFrames: 1\nFrame Time: 0.01\n{}\n",
        values.join(" ")
    )
}

#[test]
fn any_channel_order_any_subset_any_case_and_6_channels_off_the_root() {
    let joints = "ROOT Root
{
  OFFSET 0 0 0
  CHANNELS 3 Yrotation Xrotation Zrotation
  JOINT SixChannelsRotationsFirst
  {
    OFFSET 1 0 0
    CHANNELS 6 Zrotation Xrotation Yrotation Xposition Yposition Zposition
    JOINT OnlyZ
    {
      OFFSET 0 1 0
      CHANNELS 1 zrotation
      End Site
      {
        OFFSET 0 0 1
      }
    }
  }
  JOINT NoChannels
  {
    OFFSET 0 0 2
    CHANNELS 0
    JOINT ShoutingPositionAndRotation
    {
      OFFSET 0 0 3
      CHANNELS 2 XPOSITION yRoTaTiOn
    }
  }
  JOINT NoChannelsLine
  {
    OFFSET 0 0 4
    JOINT Last
    {
      OFFSET 0 0 5
      CHANNELS 3 Xrotation Zrotation Yrotation
    }
  }
}
";
    let b = parse(&counting_file(joints, 15));
    let expect: [(&str, &[Channel], usize, Option<usize>); 7] = [
        ("Root", &[Yrotation, Xrotation, Zrotation], 0, None),
        (
            "SixChannelsRotationsFirst",
            &[
                Zrotation, Xrotation, Yrotation, Xposition, Yposition, Zposition,
            ],
            3,
            Some(0),
        ),
        ("OnlyZ", &[Zrotation], 9, Some(1)),
        ("NoChannels", &[], 10, Some(0)),
        (
            "ShoutingPositionAndRotation",
            &[Xposition, Yrotation],
            10,
            Some(3),
        ),
        ("NoChannelsLine", &[], 12, Some(0)),
        ("Last", &[Xrotation, Zrotation, Yrotation], 12, Some(5)),
    ];
    assert_eq!(b.skeleton.joints.len(), expect.len());
    for (j, (name, channels, first, parent)) in b.skeleton.joints.iter().zip(expect) {
        assert_eq!(j.name, name);
        assert_eq!(j.channels, channels, "{name}");
        assert_eq!(j.first_channel, first, "{name}");
        assert_eq!(j.parent, parent, "{name}");
        // Values were written 1..=15 in file order.
        let got = &b.motion.values[j.first_channel..j.first_channel + j.channels.len()];
        let want: Vec<f32> = (first + 1..=first + channels.len())
            .map(|v| v as f32)
            .collect();
        assert_eq!(got, want, "{name}");
    }
    assert_eq!(
        b.skeleton.joints[2].end_site,
        Some(Vec3::new(0.0, 0.0, 1.0))
    );
    assert_eq!(b.motion.channels_per_frame, 15);
}

#[test]
fn mixamo_and_other_names_with_punctuation_spaces_and_unicode() {
    let joints = "ROOT mixamorig:Hips
{
  OFFSET 0 0 0
  CHANNELS 1 Xrotation
  JOINT mixamorig:LeftHandIndex1
  {
    OFFSET 1 0 0
    CHANNELS 1 Xrotation
  }
  JOINT Bip01 L Hand
  {
    OFFSET 2 0 0
    CHANNELS 1 Xrotation
  }
  JOINT Schulter_ü-1.002|x
  {
    OFFSET 3 0 0
    CHANNELS 1 Xrotation
  }
}
";
    let b = parse(&counting_file(joints, 4));
    let names: Vec<_> = b.skeleton.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "mixamorig:Hips",
            "mixamorig:LeftHandIndex1",
            "Bip01 L Hand",
            "Schulter_ü-1.002|x"
        ]
    );
    assert_eq!(b.skeleton.find("mixamorig:LeftHandIndex1"), Some(1));
    assert_eq!(b.motion.values, [1.0, 2.0, 3.0, 4.0]);
}

#[test]
fn scientific_notation_signs_and_bare_dots() {
    let text = "HIERARCHY
ROOT Hips
{
  OFFSET 1e-3 -2.5E+2 3.0e0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  End Site
  {
    OFFSET +4 .5 5.
  }
}
MOTION
Frames: 2
Frame Time: 8.333333e-3
-0 1E2 -7.25e-1 +0.5 123456789 1.5e-7
1.17549435e-38 3.4028235e38 -1e-45 0.000001 -.25 6E0
";
    let b = parse(text);
    let j = &b.skeleton.joints[0];
    assert_eq!(j.offset, Vec3::new(0.001, -250.0, 3.0));
    assert_eq!(j.end_site, Some(Vec3::new(4.0, 0.5, 5.0)));
    assert_eq!(b.motion.frame_time, 0.008333333);
    let want: [f32; 12] = [
        -0.0,
        100.0,
        -0.725,
        0.5,
        123456790.0, // the nearest f32 to 123456789
        1.5e-7,
        f32::MIN_POSITIVE,
        f32::MAX,
        -1e-45, // the smallest subnormal, negated
        1e-6,
        -0.25,
        6.0,
    ];
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&b.motion.values), bits(&want));
}

#[test]
fn frames_and_frame_time_spaced_any_way() {
    let head = "HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}\nMOTION\n";
    for header in [
        "Frames: 2\nFrame Time: 0.0333\n",
        "Frames:2\nFrame Time:0.0333\n",
        "Frames:     2\nFrame Time:      0.0333\n",
        "Frames:\t2\nFrame Time:\t\t0.0333\n",
        "Frames :2\nFrame   Time : 0.0333\n",
        "FRAMES: 2\nframe time: 0.0333\n",
        "Frames:\n2\nFrame Time:\n0.0333\n",
    ] {
        let b = parse(&format!("{head}{header}7\n8\n"));
        assert_eq!(b.motion.num_frames, 2, "{header:?}");
        assert_eq!(b.motion.frame_time, 0.0333, "{header:?}");
        assert_eq!(b.motion.values, [7.0, 8.0], "{header:?}");
    }
}

#[test]
fn motion_is_a_stream_of_numbers_whatever_the_line_breaks() {
    let as_rows = parse(TEXTBOOK);
    let flat: Vec<String> = TEXTBOOK_VALUES.iter().map(|v| v.to_string()).collect();
    let header = TEXTBOOK.split("8.03").next().unwrap_or_default();
    // One frame wrapped over three lines; both frames on one line; one value per line.
    let wrapped = format!(
        "{header}{}\n{}\n  {}   \n{}\n",
        flat[..5].join(" "),
        flat[5..9].join("\t"),
        flat[9..12].join(" "),
        flat[12..].join(" ")
    );
    let one_line = format!("{header}{}\n", flat.join(" "));
    let one_per_line = format!("{header}{}", flat.join("\r\n"));
    for text in [wrapped, one_line, one_per_line] {
        let b = parse(&text);
        assert_eq!(b, as_rows);
    }
}

#[test]
fn zero_frames_and_zero_channels_are_valid() {
    let head = "HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n}\n";
    let b = parse(&format!("{head}MOTION\nFrames: 0\nFrame Time: 0.04\n"));
    assert_eq!(b.motion.num_frames, 0);
    assert_eq!(b.motion.channels_per_frame, 3);
    assert!(b.motion.values.is_empty());
    assert_eq!(b.motion.frame_time, 0.04);
    // No trailing newline at all after the header.
    let b = parse(&format!("{head}MOTION\nFrames: 0\nFrame Time: 0.04"));
    assert_eq!(b.motion.num_frames, 0);

    let still = "HIERARCHY\nROOT A\n{\nOFFSET 1 2 3\nCHANNELS 0\n}\n\
                 MOTION\nFrames: 3\nFrame Time: 0.1\n";
    let b = parse(still);
    assert_eq!((b.motion.num_frames, b.motion.channels_per_frame), (3, 0));
    assert!(b.motion.values.is_empty());
}

#[test]
fn several_roots_continue_the_channel_numbering() {
    let joints = "ROOT Body\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n \
                  JOINT Arm\n {\n  OFFSET 1 0 0\n  CHANNELS 1 Zrotation\n }\n}\n\
                  ROOT Prop\n{\n OFFSET 5 5 5\n CHANNELS 2 Yrotation Xrotation\n}\n";
    let b = parse(&counting_file(joints, 6));
    let j = &b.skeleton.joints;
    assert_eq!(
        j.iter()
            .map(|j| (j.name.as_str(), j.parent, j.first_channel))
            .collect::<Vec<_>>(),
        [("Body", None, 0), ("Arm", Some(0), 3), ("Prop", None, 4)]
    );
    assert_eq!(j[2].offset, Vec3::splat(5.0));
    assert_eq!(&b.motion.values[4..], [5.0, 6.0]);
}

#[test]
fn braces_on_the_name_line_compact_blocks_and_keywords_in_any_case() {
    let text = "hierarchy\nroot Hips {\n offset 0 1 2\n channels 1 Yrotation\n \
                joint Head{offset 0 3 0 channels 1 Xrotation end site {offset 0 1 0}}\n}\n\
                motion\nframes: 1\nframe time: 0.25\n10 20\n";
    let b = parse(text);
    let j = &b.skeleton.joints;
    assert_eq!(j.len(), 2);
    assert_eq!((j[0].name.as_str(), j[1].name.as_str()), ("Hips", "Head"));
    assert_eq!(j[0].offset, Vec3::new(0.0, 1.0, 2.0));
    assert_eq!(j[1].offset, Vec3::new(0.0, 3.0, 0.0));
    assert_eq!(j[1].end_site, Some(Vec3::new(0.0, 1.0, 0.0)));
    assert_eq!(b.motion.values, [10.0, 20.0]);
}

#[test]
fn end_site_may_come_before_or_after_the_children() {
    // Our writer puts a joint's End Site after its children; other tools put it first.
    let joints = "ROOT A\n{\nOFFSET 0 0 0\nEnd Site\n{\nOFFSET 0 0 9\n}\n\
                  JOINT B\n{\nOFFSET 1 0 0\n}\n}\n";
    let b = parse(&counting_file(joints, 0));
    let expected = vec![
        Joint {
            name: "A".into(),
            parent: None,
            offset: Vec3::ZERO,
            channels: vec![],
            first_channel: 0,
            end_site: Some(Vec3::new(0.0, 0.0, 9.0)),
        },
        Joint {
            name: "B".into(),
            parent: Some(0),
            offset: Vec3::X,
            channels: vec![],
            first_channel: 0,
            end_site: None,
        },
    ];
    assert_eq!(b.skeleton.joints, expected);
}

#[test]
fn read_bvh_reads_a_file_and_names_it_in_errors() {
    let dir = std::env::temp_dir().join(format!("fmgpu-bvh-read-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = dir.join("good.bvh");
    std::fs::write(&good, TEXTBOOK.replace('\n', "\r\n")).unwrap();
    assert_textbook(&read_bvh(&good).unwrap());

    let bad = dir.join("bad.bvh");
    std::fs::write(&bad, TEXTBOOK.replace("5.21", "5.2.1")).unwrap();
    let e = read_bvh(&bad).unwrap_err();
    let message = e.to_string();
    assert!(message.contains("bad.bvh"), "{message}");
    assert!(message.contains("line 8, column 14"), "{message}");
    assert_eq!(e.parse_error().map(|p| p.line), Some(8));

    let missing = dir.join("missing.bvh");
    let e = read_bvh(&missing).unwrap_err();
    assert!(matches!(e, BvhReadError::Io { .. }));
    assert_eq!(e.path(), missing.as_path());
    assert!(e.to_string().contains("missing.bvh"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn lenient() -> ReadOptions {
    ReadOptions {
        accept_frame_count: true,
        ..ReadOptions::default()
    }
}

fn parse_with(text: &str, options: &ReadOptions) -> (Bvh, Vec<BvhWarning>) {
    match parse_bvh_with(text.as_bytes(), options) {
        Ok(r) => r,
        Err(e) => panic!("{e}\n--- input ---\n{text}"),
    }
}

#[test]
fn lenient_frame_count_keeps_exactly_the_whole_frames_present() {
    // Declares 5 frames; holds the 2 of TEXTBOOK and 7 values of a third (12 channels).
    let text = TEXTBOOK.replace("Frames: 2", "Frames: 5") + "9 8 7 6 5 4 3\n";
    assert!(parse_bvh(text.as_bytes()).is_err(), "strict stays an error");
    let (b, warnings) = parse_with(&text, &lenient());
    assert_eq!(b.motion.num_frames, 2);
    assert_eq!(b.motion.values, TEXTBOOK_VALUES.to_vec());
    assert_eq!(b.motion.frame_time, 0.033333, "the frame time is untouched");
    assert_eq!(
        warnings,
        vec![BvhWarning {
            line: 26,
            kind: BvhWarningKind::FrameCount {
                declared: 5,
                values: 31,
                channels_per_frame: 12,
                kept: 2
            }
        }]
    );
    assert_eq!(
        warnings[0].to_string(),
        "line 26: 'Frames: 5' declares 5 frames, but the MOTION data holds 31 values at 12 \
         channels per frame; kept the 2 whole frames and dropped the 7 values of a partial \
         last frame"
    );
    // Whole frames only, fewer than declared: nothing dropped, and the message says so.
    let (b, warnings) = parse_with(&TEXTBOOK.replace("Frames: 2", "Frames: 7669"), &lenient());
    assert_eq!(b.motion.values, TEXTBOOK_VALUES.to_vec());
    assert!(
        warnings[0].to_string().ends_with("kept the 2 whole frames"),
        "{}",
        warnings[0]
    );
    // Less than one frame: a take of no frames, still with its skeleton.
    let cut = TEXTBOOK.replace("Frames: 2", "Frames: 1");
    let cut = &cut[..cut.find("1 2 3").unwrap()];
    let (b, warnings) = parse_with(cut, &lenient());
    assert_eq!((b.motion.num_frames, b.motion.values.len()), (0, 0));
    assert_eq!(b.skeleton.joints.len(), 3);
    assert!(matches!(
        warnings[0].kind,
        BvhWarningKind::FrameCount {
            values: 6,
            kept: 0,
            ..
        }
    ));
}

#[test]
fn lenient_frame_count_keeps_frames_beyond_the_declared_count() {
    // Declares 1 frame and holds 2 whole frames and 5 values of a third.
    let text = TEXTBOOK.replace("Frames: 2", "Frames: 1") + "1 1 1 1 1\n";
    assert!(parse_bvh(text.as_bytes()).is_err(), "strict stays an error");
    let (b, warnings) = parse_with(&text, &lenient());
    assert_eq!(b.motion.num_frames, 2);
    assert_eq!(b.motion.values, TEXTBOOK_VALUES.to_vec());
    assert_eq!(
        warnings[0].kind,
        BvhWarningKind::FrameCount {
            declared: 1,
            values: 29,
            channels_per_frame: 12,
            kept: 2
        }
    );
    // Exactly one whole frame more: kept, nothing dropped.
    let extra = "0.5 -0.5 1 2 3 4 5 6 7 8 9 10\n";
    let (b, _) = parse_with(&(TEXTBOOK.to_string() + extra), &lenient());
    assert_eq!(b.motion.num_frames, 3);
    let mut expected = TEXTBOOK_VALUES.to_vec();
    expected.extend([0.5, -0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0]);
    assert_eq!(b.motion.values, expected);
    b.validate().expect("a consistent capture");
}

#[test]
fn lenient_reading_of_a_well_formed_file_is_the_strict_one_without_warnings() {
    let (b, warnings) = parse_with(TEXTBOOK, &lenient());
    assert_eq!(b, parse(TEXTBOOK));
    assert!(warnings.is_empty(), "{warnings:?}");
    // Bad numbers stay errors: the option is about the count, not the contents.
    let text = TEXTBOOK.replace("-164.35", "-164.3.5");
    assert!(parse_bvh_with(text.as_bytes(), &lenient()).is_err());
    // Without channels there are no frames to keep: values are an error still.
    let still = "HIERARCHY\nROOT A\n{\nOFFSET 1 2 3\nCHANNELS 0\n}\n\
                 MOTION\nFrames: 3\nFrame Time: 0.1\n";
    let (b, warnings) = parse_with(still, &lenient());
    assert_eq!((b.motion.num_frames, warnings.len()), (3, 0));
    assert!(parse_bvh_with(format!("{still}1\n").as_bytes(), &lenient()).is_err());
}

#[test]
fn frame_rate_override_replaces_the_frame_time_and_says_so() {
    let options = ReadOptions {
        fps: Some(FrameRate::new(15.0).unwrap()),
        ..ReadOptions::default()
    };
    let (b, warnings) = parse_with(TEXTBOOK, &options);
    assert_eq!(b.motion.frame_time, 1.0 / 15.0);
    assert_eq!(b.motion.fps(), 15.0);
    assert_eq!(b.motion.values, TEXTBOOK_VALUES.to_vec());
    assert_eq!(
        warnings,
        vec![BvhWarning {
            line: 27,
            kind: BvhWarningKind::FrameTime {
                declared: 0.033333,
                used: 1.0 / 15.0
            }
        }]
    );
    assert_eq!(
        warnings[0].to_string(),
        "line 27: frame time 0.033333 s (30.0003 fps) replaced by 0.0666667 s (15 fps, as asked)"
    );
    // The rate the header already gives (to its printed digits): no warning.
    let options = ReadOptions {
        fps: Some(FrameRate::new(30.0).unwrap()),
        ..ReadOptions::default()
    };
    let (b, warnings) = parse_with(TEXTBOOK, &options);
    assert_eq!(b.motion.frame_time, 1.0 / 30.0);
    assert!(warnings.is_empty(), "{warnings:?}");
    // Both options at once, as the BEAT exports need.
    let options = ReadOptions {
        accept_frame_count: true,
        fps: Some("15".parse().unwrap()),
    };
    let text = TEXTBOOK.replace("Frames: 2", "Frames: 9");
    let (b, warnings) = parse_with(&text, &options);
    assert_eq!((b.motion.num_frames, b.motion.fps()), (2, 15.0));
    assert_eq!(
        warnings.iter().map(|w| w.line).collect::<Vec<_>>(),
        [26, 27]
    );
}

#[test]
fn read_bvh_with_names_the_file_in_warnings() {
    let dir = std::env::temp_dir().join(format!("fmgpu-bvh-read-with-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("cut.bvh");
    std::fs::write(&path, TEXTBOOK.replace("Frames: 2", "Frames: 3")).unwrap();
    assert!(read_bvh(&path).is_err());
    let (b, warnings) = read_bvh_with(&path, &lenient()).unwrap();
    assert_eq!(b.motion.values, TEXTBOOK_VALUES.to_vec());
    assert_eq!(warnings.len(), 1);
    assert_eq!(warnings[0].path, path);
    let message = warnings[0].to_string();
    assert!(
        message.starts_with(&format!("{}: line 26: ", path.display())),
        "{message}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
