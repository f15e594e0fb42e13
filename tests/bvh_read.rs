//! The BVH reader on small hand-written files, one real-world quirk each, checking every
//! parsed number against the text (exact: each literal is parsed as Rust parses an f32).
use fmgpu::mocap::{parse_bvh, read_bvh, Bvh, BvhReadError, Channel, Joint};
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
