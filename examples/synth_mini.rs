//! Synthesis measured on datasets_mini: a library of the 64 gesture clips, the three
//! free-form takes (not in the library) estimated with the default `Estimator`, and their
//! fingers assembled with no, global and local transitions. Prints, per setting, the mean
//! angular error of the synthesised fingers against the takes' true ones, the finger speed
//! ratio, the Eq. 12 cost per phase pair (local vs global) and assembly throughput.
//!
//! ```sh
//! cargo run --release --example synth_mini            # the defaults
//! cargo run --release --example synth_mini -- sweep   # search and blend lengths swept
//! cargo run --release --example synth_mini -- zeggs /work/real/067_Speech_2_x_1_0.bvh
//! ```
//! `zeggs FILE` synthesises both hands of another rig's take (its own fingers are the truth)
//! and writes the result to /tmp/fmgpu-synth-zeggs.bvh; every run also writes the stripped
//! and re-synthesised conversation take to /tmp/fmgpu-synth-conversation.bvh.
use fmgpu::cpu::CpuBackend;
use fmgpu::estimate::pipeline::{EstimateOptions, Estimator, SegmentEstimate};
use fmgpu::estimate::stats::angle_between;
use fmgpu::library::build::{analyse_file, build_library, BuildOptions, LabelSource};
use fmgpu::library::Library;
use fmgpu::mocap::HandSide;
use fmgpu::motion::analysis::{take_features, HandTake};
use fmgpu::synth::{assemble, Piece, SynthOptions, TimeMap, Transitions};
use glam::Quat;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

type Error = Box<dyn std::error::Error>;

fn library(mini: &Path) -> Result<Library, Error> {
    let mut inputs: Vec<PathBuf> = std::fs::read_dir(mini.join("gestures"))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    inputs.sort();
    let labels = LabelSource::from_csv(&mini.join("labels.csv"))?;
    let (lib, _) = build_library(
        &CpuBackend::new(),
        &inputs,
        &labels,
        &BuildOptions::default(),
        &|_, _| {},
    )?;
    Ok(lib)
}

/// One hand of one take, estimated.
struct Case {
    take: HandTake,
    estimates: Vec<SegmentEstimate>,
}

fn pieces<'a>(estimates: &'a [SegmentEstimate], library: &Library) -> Vec<Piece<'a>> {
    estimates
        .iter()
        .map(|e| Piece {
            start: e.start,
            end: e.end,
            phase: e.decision.as_ref().map_or_else(
                || library.segments[e.retrieved[0].segment as usize].phase,
                |d| d.phase.phase,
            ),
            retrieved: &e.retrieved,
        })
        .collect()
}

/// Mean angular speed (rad/frame) of `frames × joints` rotations.
fn speed(r: &[Quat], joints: usize) -> f64 {
    let frames = r.len() / joints;
    let mut sum = 0.0;
    for t in 1..frames {
        for j in 0..joints {
            sum += angle_between(r[(t - 1) * joints + j], r[t * joints + j]) as f64;
        }
    }
    sum / ((frames - 1) * joints) as f64
}

#[derive(Default)]
struct Tally {
    error: (f64, usize),
    /// Largest per-frame joint turn near each transition (synthesised, true), degrees.
    steps: (f64, f64, usize),
    speed: (f64, f64),
    costs: BTreeMap<String, (f64, f64, usize)>,
    frames: usize,
    seconds: f64,
}

fn run(library: &Library, cases: &[Case], options: &SynthOptions) -> Result<Tally, Error> {
    let mut tally = Tally::default();
    for case in cases {
        let layout = library.working_layout(case.take.side).ok_or("no layout")?;
        let (truth_layout, truth) = case.take.fingers.as_ref().ok_or("no true fingers")?;
        assert_eq!(truth_layout.joints.len(), layout.joints.len());
        let pieces = pieces(&case.estimates, library);
        let frames = case.take.wrist.positions.len();
        let started = Instant::now();
        let a = assemble(
            library,
            &pieces,
            frames,
            case.take.wrist.fps,
            layout,
            options,
        )?;
        tally.seconds += started.elapsed().as_secs_f64();
        tally.frames += frames;
        for (p, t) in a.rotations.iter().zip(truth) {
            tally.error.0 += angle_between(*p, *t).to_degrees() as f64;
            tally.error.1 += 1;
        }
        let j = layout.joints.len();
        tally.speed.0 += speed(&a.rotations, j) * frames as f64;
        tally.speed.1 += speed(truth, j) * frames as f64;
        let reach = (options.search_s.max(options.blend_s) * case.take.wrist.fps) as usize * 2;
        for t in &a.transitions {
            let (lo, hi) = (
                t.boundary.saturating_sub(reach),
                (t.boundary + reach).min(frames - 1),
            );
            let max_step = |r: &[Quat]| {
                (lo..hi)
                    .flat_map(|f| (0..j).map(move |k| (f, k)))
                    .map(|(f, k)| {
                        angle_between(r[f * j + k], r[(f + 1) * j + k]).to_degrees() as f64
                    })
                    .fold(0.0, f64::max)
            };
            tally.steps.0 += max_step(&a.rotations);
            tally.steps.1 += max_step(truth);
            tally.steps.2 += 1;
            let e = tally.costs.entry(t.phase_pair()).or_default();
            e.0 += t.global_cost as f64;
            e.1 += t.local_cost as f64;
            e.2 += 1;
        }
    }
    Ok(tally)
}

/// Both hands of `bvh` synthesised with the default options (the hands found in `hands`,
/// estimated from `bvh`'s own wrists); also the assemblies, and the seconds spent in
/// assembly and in retargeting plus writing.
fn synthesise(
    lib: &Library,
    estimators: &[Estimator<'_, CpuBackend>],
    backend: &CpuBackend,
    bvh: &fmgpu::mocap::Bvh,
    hands: &fmgpu::mocap::Hands,
) -> Result<
    (
        fmgpu::synth::Synthesized,
        Vec<fmgpu::synth::Assembly>,
        f64,
        f64,
    ),
    Error,
> {
    let mut fingers = Vec::new();
    let mut assemblies = Vec::new();
    let mut assembling = 0.0;
    for est in estimators {
        let Some(map) = hands.get(est.side()) else {
            continue;
        };
        let take = fmgpu::motion::analysis::analyze_hand(bvh, map, &Default::default())?;
        let features = take_features(backend, &[&take])?.remove(0);
        let estimates = est.estimate(&take, &features)?.segments;
        let layout = lib.working_layout(est.side()).ok_or("no layout")?;
        let started = Instant::now();
        let a = assemble(
            lib,
            &pieces(&estimates, lib),
            bvh.motion.num_frames,
            take.wrist.fps,
            layout,
            &SynthOptions::default(),
        )?;
        assembling += started.elapsed().as_secs_f64();
        fingers.push(fmgpu::synth::HandFingers {
            side: est.side(),
            layout: a.layout.clone(),
            rotations: a.rotations.clone(),
        });
        assemblies.push(a);
    }
    let started = Instant::now();
    let out = fmgpu::synth::write_fingers(bvh, hands, &fingers)?;
    Ok((out, assemblies, assembling, started.elapsed().as_secs_f64()))
}

/// Mean angle (degrees) between two `frames × joints` rotation lists.
fn mean_error(a: &[Quat], b: &[Quat]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| angle_between(*p, *q).to_degrees() as f64)
        .sum::<f64>()
        / a.len() as f64
}

/// Each finger chain of `map` at `frame` as a polyline from the wrist through its joints to
/// its End Site, in the wrist's own frame (for plotting: scripts/plot_hands.py).
fn hand_chains(
    bvh: &fmgpu::mocap::Bvh,
    map: &fmgpu::mocap::HandMap,
    frame: usize,
) -> Vec<Vec<[f32; 3]>> {
    let mut pose = Vec::new();
    fmgpu::mocap::global_pose(&bvh.skeleton, bvh.motion.frame(frame), &mut pose);
    let w = pose[map.wrist()];
    let local = |p: glam::Vec3| (w.rotation.inverse() * (p - w.translation)).to_array();
    map.parts()
        .iter()
        .filter(|p| !p.is_empty())
        .map(|part| {
            let mut line = vec![[0.0; 3]];
            line.extend(part.iter().map(|&j| local(pose[j].translation)));
            let last = *part.last().unwrap_or(&map.wrist());
            if let Some(e) = bvh.skeleton.joints[last].end_site {
                line.push(local(pose[last].transform_point(e)));
            }
            line
        })
        .collect()
}

/// Appends the right hand of `truth` and `synth` at `frames` to the plot data.
fn plot_rows(
    rows: &mut Vec<serde_json::Value>,
    name: &str,
    truth: (&fmgpu::mocap::Bvh, &fmgpu::mocap::Hands),
    synth: (&fmgpu::mocap::Bvh, &fmgpu::mocap::Hands),
    frames: &[usize],
) -> Result<(), Error> {
    for (label, (bvh, hands)) in [("true", truth), ("synthesised", synth)] {
        let map = hands.get(HandSide::Right).ok_or("right hand")?;
        let poses: Vec<_> = frames.iter().map(|&f| hand_chains(bvh, map, f)).collect();
        rows.push(serde_json::json!({"title": format!("{name}, {label} fingers"), "frames": frames, "poses": poses, "fps": bvh.motion.fps()}));
    }
    Ok(())
}

/// The conversation take with its fingers stripped and re-synthesised: written to /tmp,
/// and timed over repeated runs.
fn conversation(
    lib: &Library,
    estimators: &[Estimator<'_, CpuBackend>],
    backend: &CpuBackend,
    mini: &Path,
) -> Result<(), Error> {
    use fmgpu::mocap::{detect_hands, read_bvh, remove_subtrees, write_bvh, WriteOptions};
    let original = read_bvh(&mini.join("freeform/conversation_01.bvh"))?;
    let hands = detect_hands(&original.skeleton)?;
    let roots: Vec<usize> = hands
        .iter()
        .flat_map(|m| {
            m.finger_joints()
                .into_iter()
                .filter(|&j| original.skeleton.joints[j].parent == Some(m.wrist()))
        })
        .collect();
    let input = remove_subtrees(&original, &roots)?;
    let input_hands = detect_hands(&input.skeleton)?;
    let (out, _, _, _) = synthesise(lib, estimators, backend, &input, &input_hands)?;
    let path = Path::new("/tmp/fmgpu-synth-conversation.bvh");
    write_bvh(path, &out.bvh, &WriteOptions::default())?;
    let mut rows = Vec::new();
    plot_rows(
        &mut rows,
        "conversation_01",
        (&original, &hands),
        (&out.bvh, &out.hands),
        &[150, 420, 700, 1000],
    )?;
    std::fs::write(
        "/tmp/fmgpu-synth-hands-conversation.json",
        serde_json::Value::Array(rows).to_string(),
    )?;
    println!(
        "wrote {} ({} frames, hands added: {:?})",
        path.display(),
        input.motion.num_frames,
        out.added
    );
    // A 10-minute body-only take: the conversation's frames tiled to 36,000 (the joins jump,
    // which only adds segments).
    let mut long = input.clone();
    let reps = (36_000 / input.motion.num_frames).max(1);
    long.motion.values = input.motion.values.repeat(reps);
    long.motion.num_frames = input.motion.num_frames * reps;
    let started = Instant::now();
    let (_, assemblies, t_assemble, t_write) =
        synthesise(lib, estimators, backend, &long, &input_hands)?;
    let total = started.elapsed().as_secs_f64();
    let frames = long.motion.num_frames as f64;
    println!(
        "a {:.1}-minute take, both hands, {} segments: assembly {:.0} frames/s, retargeting + writing \
         {:.0} frames/s, synthesis together {:.0} frames/s; with analysis and estimation (CPU \
         backend) {:.0} frames/s",
        long.motion.duration() / 60.0,
        assemblies.iter().map(|a| a.tracks.len()).sum::<usize>(),
        frames / t_assemble,
        frames / t_write,
        frames / (t_assemble + t_write),
        frames / total
    );
    Ok(())
}

/// Another rig's take: both hands synthesised onto its own finger joints, compared with
/// its true fingers, next to its rest pose and to its fingers sent through the library's
/// rig and back (what retargeting alone loses).
fn zeggs(
    lib: &Library,
    estimators: &[Estimator<'_, CpuBackend>],
    backend: &CpuBackend,
    file: &Path,
) -> Result<(), Error> {
    use fmgpu::mocap::{detect_hands, read_bvh, write_bvh, WriteOptions};
    use fmgpu::motion::fingers::{finger_rotations, HandLayout};
    let bvh = read_bvh(file)?;
    let hands = detect_hands(&bvh.skeleton)?;
    let (out, assemblies, _, _) = synthesise(lib, estimators, backend, &bvh, &hands)?;
    let path = Path::new("/tmp/fmgpu-synth-zeggs.bvh");
    write_bvh(path, &out.bvh, &WriteOptions::default())?;
    let mut rows = Vec::new();
    let n = bvh.motion.num_frames;
    plot_rows(
        &mut rows,
        "ZEGGS 067",
        (&bvh, &hands),
        (&out.bvh, &out.hands),
        &[0, n / 4, n / 2, 3 * n / 4],
    )?;
    std::fs::write(
        "/tmp/fmgpu-synth-hands-zeggs.json",
        serde_json::Value::Array(rows).to_string(),
    )?;
    println!(
        "wrote {} ({} frames at {:.0} fps)",
        path.display(),
        bvh.motion.num_frames,
        bvh.motion.fps()
    );
    for a in &assemblies {
        let side = a.layout.side;
        let map = hands.get(side).ok_or("hand")?;
        let own = HandLayout::of(&bvh.skeleton, map);
        let truth = finger_rotations(&bvh.skeleton, &bvh.motion, map);
        let got = finger_rotations(
            &out.bvh.skeleton,
            &out.bvh.motion,
            out.hands.get(side).ok_or("hand")?,
        );
        let rest = vec![Quat::IDENTITY; truth.len()];
        let there = fmgpu::synth::Retarget::new(&own, &a.layout).apply_frames(&truth);
        let back = fmgpu::synth::Retarget::new(&a.layout, &own).apply_frames(&there);
        let j = own.joints.len();
        let sp = |r: &[Quat]| speed(r, j);
        // The joints the library's rig has too (the fourth, tip joints have no bone length).
        let mapped: Vec<bool> = own
            .correspondence(&a.layout)
            .iter()
            .map(Option::is_some)
            .collect();
        let only = |r: &[Quat]| -> Vec<Quat> {
            r.iter()
                .enumerate()
                .filter(|(k, _)| mapped[k % j])
                .map(|(_, q)| *q)
                .collect()
        };
        let e = |r: &[Quat]| (mean_error(r, &truth), mean_error(&only(r), &only(&truth)));
        let (g, r, b) = (e(&got), e(&rest), e(&back));
        println!(
            "  {side} hand ({j} joints, {} shared with the library's {}): synthesised {:.2}° ({:.2}° on the shared), \
             rest pose {:.2}° ({:.2}°), own fingers via the library rig and back {:.2}° ({:.2}°); speed ratio {:.2}",
            mapped.iter().filter(|m| **m).count(),
            a.layout.joints.len(),
            g.0, g.1, r.0, r.1, b.0, b.1,
            sp(&got) / sp(&truth)
        );
    }
    Ok(())
}

fn main() -> Result<(), Error> {
    let mini = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets_mini");
    let lib = library(&mini)?;
    let backend = CpuBackend::new();
    let mut cases = Vec::new();
    for side in HandSide::ALL {
        let estimator = Estimator::new(&backend, &lib, side, EstimateOptions::default())?;
        for take in ["conversation_01", "debate_01", "directions_01"] {
            let path = mini.join(format!("freeform/{take}.bvh"));
            let hand = analyse_file(&path, &BuildOptions::default())?
                .into_iter()
                .find(|h| h.side == side)
                .ok_or("hand")?;
            let features = take_features(&backend, &[&hand])?.remove(0);
            let estimates = estimator.estimate(&hand, &features)?.segments;
            cases.push(Case {
                take: hand,
                estimates,
            });
        }
    }
    let estimators: Vec<Estimator<'_, CpuBackend>> = HandSide::ALL
        .iter()
        .map(|&side| Estimator::new(&backend, &lib, side, EstimateOptions::default()))
        .collect::<Result<_, _>>()?;
    let args: Vec<String> = std::env::args().collect();
    if let Some(k) = args.iter().position(|a| a == "zeggs") {
        let file = args.get(k + 1).ok_or("zeggs needs a BVH file")?;
        return zeggs(&lib, &estimators, &backend, Path::new(file));
    }
    conversation(&lib, &estimators, &backend, &mini)?;
    let sweep = args.iter().any(|a| a == "sweep");
    let mut settings = vec![SynthOptions::default()];
    if sweep {
        for map_smoothing_s in [0.0, 0.03, 0.05, 0.1] {
            for search_s in [0.1, 0.25, 0.5] {
                for blend_s in [0.1, 0.2, 0.3, 0.5] {
                    settings.push(SynthOptions {
                        search_s,
                        blend_s,
                        map_smoothing_s,
                        ..SynthOptions::default()
                    });
                }
            }
        }
    }
    println!(
        "{} hand takes, {} segments",
        cases.len(),
        cases.iter().map(|c| c.estimates.len()).sum::<usize>()
    );
    for base in settings {
        for time_map in [TimeMap::Dtw, TimeMap::Uniform] {
            if sweep && time_map == TimeMap::Uniform {
                continue;
            }
            for transitions in Transitions::ALL {
                let options = SynthOptions {
                    time_map,
                    transitions,
                    ..base
                };
                let t = run(&lib, &cases, &options)?;
                println!(
                    "{:?} {:>6} search {:.2} s blend {:.2} s map smoothing {:.2} s: error {:.3}°, \
                     speed ratio {:.3}, largest turn near a boundary {:.2}°/frame (truth {:.2}), \
                     {:.0} frames/s",
                    time_map,
                    transitions.name(),
                    options.search_s,
                    options.blend_s,
                    options.map_smoothing_s,
                    t.error.0 / t.error.1 as f64,
                    t.speed.0 / t.speed.1,
                    t.steps.0 / t.steps.2 as f64,
                    t.steps.1 / t.steps.2 as f64,
                    t.frames as f64 / t.seconds
                );
                if transitions == Transitions::Local && !sweep {
                    let mut all = (0.0, 0.0, 0);
                    for (pair, (g, l, n)) in &t.costs {
                        println!(
                            "    {pair:>17}: {n:>3} transitions, Eq. 12 global {:.5}, local {:.5} ({:+.1} %)",
                            g / *n as f64,
                            l / *n as f64,
                            100.0 * (l - g) / g
                        );
                        all = (all.0 + g, all.1 + l, all.2 + n);
                    }
                    println!(
                        "    {:>17}: {:>3} transitions, Eq. 12 global {:.5}, local {:.5} ({:+.1} %)",
                        "all",
                        all.2,
                        all.0 / all.2 as f64,
                        all.1 / all.2 as f64,
                        100.0 * (all.1 - all.0) / all.0
                    );
                }
            }
        }
    }
    Ok(())
}
