//! Synthesis measured on datasets_mini: a library of the 64 gesture clips, the three
//! free-form takes (not in the library) estimated with the default `Estimator`, and their
//! fingers assembled with no, global and local transitions. Prints, per setting, the mean
//! angular error of the synthesised fingers against the takes' true ones, the finger speed
//! ratio, the Eq. 12 cost per phase pair (local vs global) and assembly throughput.
//!
//! ```sh
//! cargo run --release --example synth_mini            # the defaults
//! cargo run --release --example synth_mini -- sweep   # search and blend lengths swept
//! ```
use fmgpu::cpu::CpuBackend;
use fmgpu::estimate::pipeline::{EstimateOptions, Estimator, SegmentEstimate};
use fmgpu::estimate::stats::angle_between;
use fmgpu::library::build::{analyse_file, build_library, BuildOptions, LabelSource};
use fmgpu::library::Library;
use fmgpu::mocap::HandSide;
use fmgpu::motion::analysis::{take_features, HandTake};
use fmgpu::synth::{assemble, working_layout, Piece, SynthOptions, TimeMap, Transitions};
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
    speed: (f64, f64),
    costs: BTreeMap<String, (f64, f64, usize)>,
    frames: usize,
    seconds: f64,
}

fn run(library: &Library, cases: &[Case], options: &SynthOptions) -> Result<Tally, Error> {
    let mut tally = Tally::default();
    for case in cases {
        let layout = working_layout(library, case.take.side).ok_or("no layout")?;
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
        for t in &a.transitions {
            let e = tally.costs.entry(t.phase_pair()).or_default();
            e.0 += t.global_cost as f64;
            e.1 += t.local_cost as f64;
            e.2 += 1;
        }
    }
    Ok(tally)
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
            let estimates = estimator.estimate(&hand, &features)?;
            cases.push(Case {
                take: hand,
                estimates,
            });
        }
    }
    let sweep = std::env::args().any(|a| a == "sweep");
    let mut settings = vec![SynthOptions::default()];
    if sweep {
        for search_s in [0.1, 0.25, 0.5] {
            for blend_s in [0.1, 0.2, 0.3, 0.5, 0.8] {
                settings.push(SynthOptions {
                    search_s,
                    blend_s,
                    ..SynthOptions::default()
                });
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
                    "{:?} {:>6} search {:.2} s blend {:.2} s: error {:.3}°, speed ratio {:.3}, {:.0} frames/s",
                    time_map,
                    transitions.name(),
                    options.search_s,
                    options.blend_s,
                    t.error.0 / t.error.1 as f64,
                    t.speed.0 / t.speed.1,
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
