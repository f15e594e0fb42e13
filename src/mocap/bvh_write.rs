//! BVH output: the hierarchy with each joint's channels in its own order, then the frames.
//! Files are written atomically (see `fsutil::atomic_write`).
use super::skeleton::{Bvh, InvalidBvh, Skeleton};
use crate::fsutil::{atomic_write, WriteError};
use glam::Vec3;
use std::fmt::Write as _;
use std::io::{self, Write};
use std::path::Path;

/// How numbers are written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WriteOptions {
    /// `None`: the shortest text that reads back to exactly the same `f32` (lossless).
    /// `Some(n)`: at most `n` decimals, trailing zeros trimmed (smaller files).
    pub decimals: Option<usize>,
}

/// Writes `bvh` to `path` atomically; invalid data (see [`Bvh::validate`]) writes nothing.
pub fn write_bvh(path: &Path, bvh: &Bvh, options: &WriteOptions) -> Result<(), WriteError> {
    atomic_write(path, |w| write_bvh_to(w, bvh, options))
}

/// The BVH text of `bvh`.
pub fn bvh_to_string(bvh: &Bvh, options: &WriteOptions) -> Result<String, InvalidBvh> {
    bvh.validate()?;
    let mut out = String::new();
    write_hierarchy(&mut out, &bvh.skeleton, options);
    write_motion_header(&mut out, bvh);
    let n = bvh.motion.channels_per_frame;
    for f in 0..bvh.motion.num_frames {
        write_frame(&mut out, &bvh.motion.values[f * n..(f + 1) * n], options);
    }
    Ok(out)
}

/// Streams the BVH text of `bvh` into `w`, one frame at a time.
pub fn write_bvh_to(w: &mut impl Write, bvh: &Bvh, options: &WriteOptions) -> io::Result<()> {
    bvh.validate()
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
    let mut text = String::new();
    write_hierarchy(&mut text, &bvh.skeleton, options);
    write_motion_header(&mut text, bvh);
    w.write_all(text.as_bytes())?;
    let n = bvh.motion.channels_per_frame;
    for f in 0..bvh.motion.num_frames {
        text.clear();
        write_frame(&mut text, &bvh.motion.values[f * n..(f + 1) * n], options);
        w.write_all(text.as_bytes())?;
    }
    Ok(())
}

fn write_hierarchy(out: &mut String, skeleton: &Skeleton, options: &WriteOptions) {
    out.push_str("HIERARCHY\n");
    // Children lists once, so writing stays linear in the number of joints.
    let mut children = vec![Vec::new(); skeleton.joints.len()];
    for (i, j) in skeleton.joints.iter().enumerate() {
        if let Some(p) = j.parent {
            children[p].push(i);
        }
    }
    for (i, j) in skeleton.joints.iter().enumerate() {
        if j.parent.is_none() {
            write_joint(out, skeleton, &children, i, 0, options);
        }
    }
}

fn write_joint(
    out: &mut String,
    skeleton: &Skeleton,
    children: &[Vec<usize>],
    joint: usize,
    depth: usize,
    options: &WriteOptions,
) {
    let j = &skeleton.joints[joint];
    let indent = "\t".repeat(depth);
    let keyword = if j.parent.is_none() { "ROOT" } else { "JOINT" };
    let _ = writeln!(out, "{indent}{keyword} {}", j.name);
    let _ = writeln!(out, "{indent}{{");
    write_offset(out, &indent, j.offset, options);
    let _ = write!(out, "{indent}\tCHANNELS {}", j.channels.len());
    for c in &j.channels {
        out.push(' ');
        out.push_str(c.bvh_name());
    }
    out.push('\n');
    for &c in &children[joint] {
        write_joint(out, skeleton, children, c, depth + 1, options);
    }
    if let Some(end) = j.end_site {
        let _ = writeln!(out, "{indent}\tEnd Site");
        let _ = writeln!(out, "{indent}\t{{");
        write_offset(out, &format!("{indent}\t"), end, options);
        let _ = writeln!(out, "{indent}\t}}");
    }
    let _ = writeln!(out, "{indent}}}");
}

fn write_offset(out: &mut String, indent: &str, v: Vec3, options: &WriteOptions) {
    let _ = write!(out, "{indent}\tOFFSET");
    for x in v.to_array() {
        out.push(' ');
        push_number(out, x, options);
    }
    out.push('\n');
}

fn write_motion_header(out: &mut String, bvh: &Bvh) {
    let _ = writeln!(out, "MOTION");
    let _ = writeln!(out, "Frames: {}", bvh.motion.num_frames);
    let _ = writeln!(out, "Frame Time: {}", bvh.motion.frame_time);
}

fn write_frame(out: &mut String, values: &[f32], options: &WriteOptions) {
    for (i, &x) in values.iter().enumerate() {
        if i > 0 {
            out.push(' ');
        }
        push_number(out, x, options);
    }
    out.push('\n');
}

fn push_number(out: &mut String, x: f32, options: &WriteOptions) {
    match options.decimals {
        None => {
            let _ = write!(out, "{x}");
        }
        Some(d) => {
            let start = out.len();
            let _ = write!(out, "{x:.d$}");
            if out[start..].contains('.') {
                let trimmed = out[start..]
                    .trim_end_matches('0')
                    .trim_end_matches('.')
                    .len();
                out.truncate(start + trimmed);
            }
            if &out[start..] == "-0" {
                out.truncate(start);
                out.push('0');
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mocap::{Channel, Joint, Motion};

    fn one_joint(values: Vec<f32>, frames: usize) -> Bvh {
        Bvh {
            skeleton: Skeleton {
                joints: vec![Joint {
                    name: "Hips".into(),
                    parent: None,
                    offset: Vec3::ZERO,
                    channels: vec![Channel::Xposition, Channel::Zrotation],
                    first_channel: 0,
                    end_site: None,
                }],
            },
            motion: Motion {
                frame_time: 1.0 / 30.0,
                num_frames: frames,
                channels_per_frame: 2,
                values,
            },
        }
    }

    #[test]
    fn invalid_data_is_refused_and_writes_no_file() {
        let short = one_joint(vec![1.0, 2.0, 3.0], 2);
        let err = bvh_to_string(&short, &WriteOptions::default()).unwrap_err();
        assert!(err.to_string().contains("3 values for 2 frames"), "{err}");
        let nan = one_joint(vec![1.0, f32::NAN], 1);
        assert!(bvh_to_string(&nan, &WriteOptions::default()).is_err());
        let mut bad_name = one_joint(vec![1.0, 2.0], 1);
        bad_name.skeleton.joints[0].name = "Hips {".into();
        assert!(bvh_to_string(&bad_name, &WriteOptions::default()).is_err());

        let dir = std::env::temp_dir().join(format!("fmgpu-bvhw-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.bvh");
        assert!(write_bvh(&path, &short, &WriteOptions::default()).is_err());
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
        let ok = one_joint(vec![1.0, 2.0], 1);
        write_bvh(&path, &ok, &WriteOptions::default()).unwrap();
        assert!(std::fs::read_to_string(&path)
            .unwrap()
            .contains("CHANNELS 2 Xposition Zrotation"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn decimals_trim_zeros_and_negative_zero() {
        let opts = WriteOptions { decimals: Some(3) };
        let mut s = String::new();
        for x in [1.5f32, -0.0001, 2.0, -12.34567, 100.0] {
            push_number(&mut s, x, &opts);
            s.push(' ');
        }
        assert_eq!(s, "1.5 0 2 -12.346 100 ");
    }
}
