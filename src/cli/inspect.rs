//! `fmgpu inspect`: what a BVH file holds — joints and channels, frames and rate, and the
//! hands fmgpu finds in it.
use super::common::read_input;
use super::Globals;
use clap::Args;
use fmgpu::mocap::{find_hands, Hands};
use serde::Serialize;
use std::path::PathBuf;

#[derive(Args)]
#[command(
    about = "Show a BVH file's joints, channels, frames, rate and detected hands",
    after_help = "Examples:\n  fmgpu inspect datasets_mini/gestures/ok_01.bvh\n  fmgpu inspect take.bvh --json\n  fmgpu inspect take.bvh --hand-map my_rig.toml"
)]
pub struct InspectArgs {
    file: PathBuf,
    /// Joint mapping (JSON or TOML) instead of detection by joint names.
    #[arg(long, value_name = "FILE")]
    hand_map: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct JointOut {
    name: String,
    parent: Option<String>,
    channels: Vec<&'static str>,
    offset: [f32; 3],
    end_site: bool,
}

#[derive(Serialize)]
struct InspectOut {
    file: String,
    joints: Vec<JointOut>,
    channels_per_frame: usize,
    frames: usize,
    frame_time: f64,
    fps: f64,
    duration_s: f64,
    hands: Option<Hands>,
    hand_error: Option<String>,
}

pub fn run(globals: &Globals, args: &InspectArgs) -> anyhow::Result<()> {
    let bvh = read_input(&args.file, &globals.read)?;
    let (hands, hand_error) = match find_hands(&bvh.skeleton, args.hand_map.as_deref()) {
        Ok(h) => (Some(h), None),
        // A hand map the user gave that does not load or fit is an error; detection that
        // finds nothing is part of what inspect reports.
        Err(e) if args.hand_map.is_some() => {
            anyhow::bail!("{}: {e}", args.file.display())
        }
        Err(e) => (None, Some(e.to_string())),
    };
    let joints = &bvh.skeleton.joints;
    let out = InspectOut {
        file: args.file.display().to_string(),
        joints: joints
            .iter()
            .map(|j| JointOut {
                name: j.name.clone(),
                parent: j.parent.map(|p| joints[p].name.clone()),
                channels: j.channels.iter().map(|c| c.bvh_name()).collect(),
                offset: j.offset.to_array(),
                end_site: j.end_site.is_some(),
            })
            .collect(),
        channels_per_frame: bvh.motion.channels_per_frame,
        frames: bvh.motion.num_frames,
        frame_time: bvh.motion.frame_time,
        fps: bvh.motion.fps(),
        duration_s: bvh.motion.duration(),
        hands,
        hand_error,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!("{}", out.file);
    println!(
        "  {} joints, {} channels per frame, {} frames at {:.3} fps ({:.2} s)",
        out.joints.len(),
        out.channels_per_frame,
        out.frames,
        out.fps,
        out.duration_s
    );
    println!("\njoints:");
    for (i, j) in out.joints.iter().enumerate() {
        let depth = std::iter::successors(joints[i].parent, |&p| joints[p].parent).count();
        println!(
            "  {}{} [{}]{}",
            "  ".repeat(depth),
            j.name,
            j.channels.join(" "),
            if j.end_site { " + End Site" } else { "" }
        );
    }
    println!();
    match (&out.hands, &out.hand_error) {
        (Some(h), _) => println!("{h}"),
        (None, Some(e)) => println!("hands: not found: {e}"),
        (None, None) => {}
    }
    Ok(())
}
