//! `fmgpu strip-fingers`: a body-only copy of a take (its finger joints removed), to try
//! synthesis on a capture whose real fingers are known.
use super::common::read_input;
use super::Globals;
use anyhow::{bail, Context};
use clap::Args;
use fmgpu::mocap::{find_hands, remove_subtrees, write_bvh, WriteOptions};
use std::path::PathBuf;

#[derive(Args)]
#[command(
    about = "Write a copy of a take without its finger joints (a body-only capture)",
    after_help = "Example:\n  fmgpu strip-fingers datasets_mini/freeform/conversation_01.bvh -o body.bvh\n  \
        fmgpu synth body.bvh --library gestures.fmlib -o fingers.bvh \
        --truth datasets_mini/freeform/conversation_01.bvh"
)]
pub struct StripFingersArgs {
    /// The take whose finger joints to remove.
    input: PathBuf,
    /// Where to write the body-only take.
    #[arg(short, long, value_name = "OUT.bvh")]
    output: PathBuf,
    /// Joint mapping (JSON or TOML) instead of detection by joint names.
    #[arg(long, value_name = "FILE")]
    hand_map: Option<PathBuf>,
}

pub fn run(globals: &Globals, args: &StripFingersArgs) -> anyhow::Result<()> {
    let bvh = read_input(&args.input, &globals.read)?;
    let hands = find_hands(&bvh.skeleton, args.hand_map.as_deref())
        .with_context(|| format!("{}", args.input.display()))?;
    // The joints right below each wrist that belong to its hand; everything under them goes.
    let roots: Vec<usize> = hands
        .iter()
        .flat_map(|m| {
            m.finger_joints()
                .into_iter()
                .filter(|&j| bvh.skeleton.joints[j].parent == Some(m.wrist()))
        })
        .collect();
    if roots.is_empty() {
        bail!("{}: no finger joints to remove", args.input.display());
    }
    let stripped = remove_subtrees(&bvh, &roots)?;
    write_bvh(&args.output, &stripped, &WriteOptions::default())
        .with_context(|| format!("writing {}", args.output.display()))?;
    println!(
        "wrote {}: {} joints ({} finger joints removed), {} frames",
        args.output.display(),
        stripped.skeleton.joints.len(),
        bvh.skeleton.joints.len() - stripped.skeleton.joints.len(),
        stripped.motion.num_frames
    );
    Ok(())
}
