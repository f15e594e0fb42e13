//! Self-tuning of the per-frame method on the library it will search: every candidate
//! setting (window, channel weights, k, smoothing) estimates held-out units of the library
//! (whole takes, or blocks of a take when the library has few takes) from the rest, and the
//! most accurate setting whose fingers stay lively (speed ratio in range) is chosen.
use super::frames::{FrameFit, FrameOptions, FrameRestrict, WindowOptions};
use super::pipeline::{EstimateError, HandIndex};
use super::stats::{finger_error, turning};
use crate::engine::Backend;
use crate::mocap::hand::HandSide;
use glam::Quat;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// How the tuning holds its units out and what it accepts.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TuneOptions {
    /// Held-out units scored (spread evenly over the library).
    pub units: usize,
    /// Frames scored per unit at most, in seconds (a span from the unit's middle).
    pub unit_s: f32,
    /// Libraries with fewer takes than this are held out in blocks of `block_s`.
    pub min_takes: usize,
    pub block_s: f32,
    /// Frames this close to a block's edge are not scored (their true neighbours lie just
    /// outside the block).
    pub guard_s: f32,
    /// Speed ratios (estimated over true finger speed) a choice must keep.
    pub speed_range: (f32, f32),
    /// The untuned setting stays unless a lively trial beats it by this fraction of its
    /// error (or it is not lively itself): the held-out units are a sample, and small
    /// differences between settings are noise there.
    pub margin: f32,
    /// Library frames the tuning searches at most (see [`tuning_sample`]): its cost grows
    /// with the library times the scored frames, and a sample of the takes chooses as
    /// well as all of them on a big library.
    pub max_frames: usize,
}

impl Default for TuneOptions {
    fn default() -> Self {
        TuneOptions {
            units: 32,
            unit_s: 10.0,
            min_takes: 6,
            block_s: 8.0,
            guard_s: 1.0,
            speed_range: (0.6, 1.5),
            margin: 0.03,
            max_frames: 20_000,
        }
    }
}

/// The unit the tuning held out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HeldOut {
    /// Whole source takes (leave one file out).
    Take,
    /// Blocks of `block_s` seconds of a take.
    Block,
}

/// One candidate setting and how it did on the held-out units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    pub window: WindowOptions,
    pub k: usize,
    pub smoothing_s: f32,
    /// [`FrameOptions::pull`].
    #[serde(default = "super::frames::full_pull")]
    pub pull: f32,
    /// Mean finger joint angle to the truth, degrees.
    pub error_deg: f32,
    pub speed_ratio: f32,
}

/// What the tuning chose for one hand, and what it measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameTuning {
    pub side: HandSide,
    pub chosen: FrameOptions,
    pub held_out: HeldOut,
    /// Units and frames scored.
    pub units: usize,
    pub frames: usize,
    /// Library frames searched (the kept ones, or a sample of their takes when they are
    /// more than [`TuneOptions::max_frames`]).
    #[serde(default)]
    pub library_frames: usize,
    /// The library's mean pose on the same frames (the static baseline), degrees.
    pub mean_pose_deg: f32,
    /// Every candidate, in the order tried.
    pub trials: Vec<Trial>,
}

impl FrameTuning {
    /// The chosen setting in a few words (see [`FrameOptions::describe`]).
    pub fn describe_choice(&self) -> String {
        self.chosen.describe()
    }

    /// The chosen setting's own trial.
    pub fn chosen_trial(&self) -> Option<&Trial> {
        self.trials.iter().find(|t| t.tries(&self.chosen))
    }
}

impl Trial {
    /// Whether this trial is `options`' tunable settings (window, k, smoothing, pull).
    pub fn tries(&self, options: &FrameOptions) -> bool {
        self.window == options.window
            && self.k == options.k
            && self.smoothing_s == options.smoothing_s
            && self.pull == options.pull
    }
}

/// The windows tried: half width × channel weights (position, orientation, velocity).
fn candidate_windows(base: &WindowOptions) -> Vec<WindowOptions> {
    let mut out = Vec::new();
    for half_width_s in [0.5, 0.25] {
        for (p, o, v) in [(1.0, 1.0, 0.5), (1.0, 0.5, 1.0)] {
            out.push(WindowOptions {
                half_width_s,
                position_weight: p,
                orientation_weight: o,
                velocity_weight: v,
                ..*base
            });
        }
    }
    out
}
const CANDIDATE_K: [usize; 3] = [4, 8, 16];
const CANDIDATE_SMOOTHING_S: [f32; 3] = [0.0, 0.05, 0.1];
/// Pulls tried ([`FrameOptions::pull`]; only while the confidence is on, since the pull
/// draws toward the fallback pose).
const CANDIDATE_PULL: [f32; 3] = [1.0, 0.75, 0.5];

/// Tunes the per-frame method on the segments of `index`'s hand that `keeps` keeps (a
/// cross-validation fold tunes on its own kept segments only, so its choice never sees
/// its held-out items). `base` gives what is not tuned (restriction, stride, samples).
/// With fewer than two units to hold out, `base` is returned untried.
pub fn tune_frames<B: Backend>(
    index: &HandIndex<'_, B>,
    base: FrameOptions,
    keeps: impl Fn(u32) -> bool,
    options: &TuneOptions,
) -> Result<FrameTuning, EstimateError> {
    let windows = candidate_windows(&base.window);
    let kept_segments: Vec<u32> = index
        .members()
        .iter()
        .copied()
        .filter(|&g| keeps(g))
        .collect();
    let sample = tuning_sample(index.library(), &kept_segments, options.max_frames);
    let keeps = |g: u32| sample.binary_search(&g).is_ok();
    let first = index.library_frames(&windows[0])?;
    let kept: Vec<bool> = first.segment.iter().map(|&g| keeps(g)).collect();
    let (held_out, unit_of_row) = held_out_units(&first, &kept, options);
    let units = unit_of_row.iter().filter(|&&u| u != NO_UNIT).max();
    let mut tuning = FrameTuning {
        side: index.side(),
        chosen: base,
        held_out,
        units: 0,
        frames: 0,
        library_frames: kept.iter().filter(|&&k| k).count(),
        mean_pose_deg: 0.0,
        trials: Vec::new(),
    };
    let joints = first.layout.joints.len();
    let Some(&last_unit) = units else {
        return Ok(tuning);
    };
    if last_unit < 1 || joints == 0 {
        return Ok(tuning);
    }
    // The scored spans: runs of consecutive rows of the chosen units, guarded and capped.
    let chosen_units = spread(last_unit as usize + 1, options.units);
    let mut spans: Vec<(u32, Vec<usize>)> = Vec::new();
    for &u in &chosen_units {
        let rows: Vec<usize> = (0..first.rows()).filter(|&r| unit_of_row[r] == u).collect();
        let fps = first
            .takes
            .get(&first.source[rows[0]])
            .map_or(30.0, |t| t.fps);
        let guard = if held_out == HeldOut::Block {
            (options.guard_s * fps).round() as usize
        } else {
            0
        };
        let cap = (options.unit_s * fps).round().max(1.0) as usize;
        let mut runs = consecutive_runs(&rows);
        runs.retain(|r| r.len() > 2 * guard + 2);
        let mut left = cap;
        for run in runs {
            let run = &run[guard..run.len() - guard];
            let take = run.len().min(left);
            let from = (run.len() - take) / 2;
            spans.push((u, run[from..from + take].to_vec()));
            left -= take;
            if left == 0 {
                break;
            }
        }
    }
    let scored: Vec<usize> = spans.iter().flat_map(|(_, r)| r.iter().copied()).collect();
    if spans.len() < 2 || scored.is_empty() {
        return Ok(tuning);
    }
    tuning.units = chosen_units.len();
    tuning.frames = scored.len();
    // The truth of every span, and how much it turns, the same for every trial.
    let truths: Vec<Vec<Quat>> = spans
        .iter()
        .map(|(_, rows)| rows.iter().flat_map(|&r| first.pose(r)).copied().collect())
        .collect();
    let true_turning: f64 = truths.iter().map(|t| turning(t, joints)).sum();

    let k_max = *CANDIDATE_K.iter().max().unwrap_or(&16);
    let exclude: Vec<u32> = spans
        .iter()
        .flat_map(|(u, r)| std::iter::repeat_n(*u, r.len()))
        .collect();
    let backend = index.backend();
    for window in windows {
        let frames = index.library_frames(&window)?;
        let fit_options = FrameOptions {
            window,
            restrict: FrameRestrict::None,
            ..base
        };
        let fit = FrameFit::new(backend, index.library(), frames, fit_options, keeps, |r| {
            unit_of_row[r]
        })?;
        if tuning.trials.is_empty() {
            // The static baseline: the kept frames' mean pose (every fit's is the same).
            let (sum, n) = truths
                .iter()
                .flat_map(|t| t.chunks(joints))
                .map(|pose| finger_error(&fit.mean_pose, pose))
                .fold((0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
            tuning.mean_pose_deg = (sum / n.max(1) as f64) as f32;
        }
        let found = fit.neighbours_of_rows(backend, &scored, &exclude, k_max)?;
        // The (k, σ, pull) trials read the same neighbours: score them in parallel, kept in
        // order.
        let pulls: &[f32] = if base.confidence.is_on() {
            &CANDIDATE_PULL
        } else {
            &CANDIDATE_PULL[..1]
        };
        let settings: Vec<(usize, f32, f32)> = CANDIDATE_K
            .iter()
            .flat_map(|&k| {
                CANDIDATE_SMOOTHING_S
                    .iter()
                    .flat_map(move |&s| pulls.iter().map(move |&p| (k, s, p)))
            })
            .collect();
        let trials: Vec<Trial> = settings
            .par_iter()
            .map(|&(k, smoothing_s, pull)| {
                let (mut sum, mut n, mut turned) = (0.0f64, 0usize, 0.0f64);
                let mut at = 0;
                for ((_, rows), truth) in spans.iter().zip(&truths) {
                    let part = found.slice(at, rows.len());
                    at += rows.len();
                    let predicted = fit.poses(&part, k, smoothing_s, pull);
                    let (s, c) = finger_error(&predicted, truth);
                    sum += s;
                    n += c;
                    turned += turning(&predicted, joints);
                }
                Trial {
                    window,
                    k,
                    smoothing_s,
                    pull,
                    error_deg: (sum / n.max(1) as f64) as f32,
                    speed_ratio: if true_turning > 0.0 {
                        (turned / true_turning) as f32
                    } else {
                        0.0
                    },
                }
            })
            .collect();
        tuning.trials.extend(trials);
    }
    let untuned = tuning.trials.iter().find(|t| t.tries(&base)).copied();
    if let Some(best) = choose(&tuning.trials, untuned, options) {
        let less: Vec<Trial> = tuning
            .trials
            .iter()
            .copied()
            .filter(|t| t.pull < 1.0)
            .collect();
        let pulled = most_accurate_lively(&less, options.speed_range);
        let best = choose_pull(best, pulled, options);
        tuning.chosen = FrameOptions {
            window: best.window,
            k: best.k,
            smoothing_s: best.smoothing_s,
            pull: best.pull,
            ..base
        };
    }
    Ok(tuning)
}

/// Tunes the per-frame method for every hand of `library` on all of it and stores the
/// choices in its build settings (what `fmgpu index` does; `estimate` and `synth` read them).
pub fn tune_library<B: Backend>(
    backend: &B,
    library: &mut crate::library::Library,
    base: FrameOptions,
) -> Result<Vec<FrameTuning>, EstimateError> {
    let whole: &crate::library::Library = library;
    // The hands are independent: tuned side by side, so that one's serial parts (reading
    // its sample, building its windows) overlap the other's search.
    let tunings: Vec<FrameTuning> = HandSide::ALL
        .par_iter()
        .filter(|&&side| whole.segments.iter().any(|s| s.side == side))
        .map(|&side| {
            // Only the sample is read: a big library's finger motion stays on disk.
            let options = TuneOptions::default();
            let members: Vec<u32> = (0..whole.len() as u32)
                .filter(|&g| whole.segments[g as usize].side == side)
                .collect();
            let sample = tuning_sample(whole, &members, options.max_frames);
            let index = HandIndex::of_segments(backend, whole, side, 0.0, sample)?;
            tune_frames(&index, base, |_| true, &options)
        })
        .collect::<Result<_, _>>()?;
    library.build.frame_tuning = tunings.clone();
    Ok(tunings)
}

/// [`tune_library`] on the library file at `path`, storing the choices in it in place:
/// for a library that is not in place yet (see
/// [`crate::library::writer::LibraryWriter::finish_with`]), so that the finger motion is
/// neither copied nor read beyond the tuning's sample.
pub fn tune_library_file<B: Backend>(
    backend: &B,
    path: &std::path::Path,
) -> Result<Vec<FrameTuning>, EstimateError> {
    let mut library = crate::library::Library::load(path)?;
    let tunings = tune_library(backend, &mut library, FrameOptions::default())?;
    library.store_meta_in_place()?;
    Ok(tunings)
}

/// Among the full-pull trials, the most accurate whose speed ratio is in range; when none
/// is, the one whose speed ratio is closest to the range (a frozen or jittering hand is not
/// a choice). The `untuned` trial, when lively, stays unless the best beats it by the
/// margin.
fn choose(trials: &[Trial], untuned: Option<Trial>, options: &TuneOptions) -> Option<Trial> {
    let full: Vec<Trial> = trials.iter().copied().filter(|t| t.pull >= 1.0).collect();
    let best = most_accurate_lively(&full, options.speed_range)?;
    match untuned {
        Some(u)
            if (options.speed_range.0..=options.speed_range.1).contains(&u.speed_ratio)
                && best.error_deg > u.error_deg * (1.0 - options.margin) =>
        {
            Some(u)
        }
        _ => Some(best),
    }
}

/// The chosen full-pull trial, or `pulled` (the most accurate lively trial with less pull)
/// where that is lively and beats it by the margin: a second, single comparison, so that
/// the pull adds no noise of its own to the choice among the other settings.
fn choose_pull(best: Trial, pulled: Option<Trial>, options: &TuneOptions) -> Trial {
    let (lo, hi) = options.speed_range;
    match pulled {
        Some(p)
            if (lo..=hi).contains(&p.speed_ratio)
                && p.error_deg < best.error_deg * (1.0 - options.margin) =>
        {
            p
        }
        _ => best,
    }
}

/// The most accurate trial whose speed ratio is in `range`, else the nearest to the range.
fn most_accurate_lively(trials: &[Trial], (lo, hi): (f32, f32)) -> Option<Trial> {
    let off_range = |t: &Trial| {
        if t.speed_ratio < lo {
            (lo / t.speed_ratio.max(1e-6)).ln()
        } else if t.speed_ratio > hi {
            (t.speed_ratio / hi).ln()
        } else {
            0.0
        }
    };
    trials.iter().copied().min_by(|a, b| {
        off_range(a)
            .total_cmp(&off_range(b))
            .then(a.error_deg.total_cmp(&b.error_deg))
    })
}

/// Marks rows that are not kept.
const NO_UNIT: u32 = u32::MAX;

/// Every kept row's held-out unit (`NO_UNIT` for the others): its source take when the
/// kept rows come from at least `min_takes` takes, else its block of `block_s` seconds.
fn held_out_units(
    frames: &super::frames::LibraryFrames,
    kept: &[bool],
    options: &TuneOptions,
) -> (HeldOut, Vec<u32>) {
    let mut sources: Vec<u32> = (0..frames.rows())
        .filter(|&r| kept[r])
        .map(|r| frames.source[r])
        .collect();
    sources.sort_unstable();
    sources.dedup();
    let held_out = if sources.len() >= options.min_takes.max(2) {
        HeldOut::Take
    } else {
        HeldOut::Block
    };
    let mut ids: BTreeMap<(u32, usize), u32> = BTreeMap::new();
    let unit_of_row = (0..frames.rows())
        .map(|r| {
            if !kept[r] {
                return NO_UNIT;
            }
            let source = frames.source[r];
            let block = match (held_out, frames.takes.get(&source)) {
                (HeldOut::Block, Some(t)) => {
                    let block_rows = (options.block_s * t.fps).round().max(1.0) as usize;
                    (r - t.first_row) / block_rows
                }
                _ => 0,
            };
            let next = ids.len() as u32;
            *ids.entry((source, block)).or_insert(next)
        })
        .collect();
    (held_out, unit_of_row)
}

/// Takes a sampled library keeps at least (when it has them), so that the tuning still
/// holds out whole takes.
const MIN_SAMPLE_TAKES: usize = 16;

/// The segments of `kept` (sorted library indices of one hand) the tuning searches: all
/// of them when they hold at most `max_frames` frames; else takes spread evenly over the
/// library (at least `MIN_SAMPLE_TAKES` of them where there are), each with its leading
/// segments up to an equal share of `max_frames`. The tuning's cost then stays bounded
/// however big the library grows.
pub fn tuning_sample(
    library: &crate::library::Library,
    kept: &[u32],
    max_frames: usize,
) -> Vec<u32> {
    let frames = |g: u32| library.segments[g as usize].frames();
    let total: usize = kept.iter().map(|&g| frames(g)).sum();
    if total <= max_frames {
        return kept.to_vec();
    }
    let mut by_take: BTreeMap<u32, Vec<u32>> = BTreeMap::new();
    for &g in kept {
        by_take
            .entry(library.segments[g as usize].source)
            .or_default()
            .push(g);
    }
    let takes: Vec<Vec<u32>> = by_take.into_values().collect();
    let n = takes.len();
    let wanted = (n * max_frames)
        .div_ceil(total)
        .clamp(n.min(MIN_SAMPLE_TAKES), n);
    let share = (max_frames / wanted).max(1);
    let mut out = Vec::new();
    for u in spread(n, wanted) {
        let mut take = takes[u as usize].clone();
        take.sort_by_key(|&g| library.segments[g as usize].start);
        let mut used = 0;
        for g in take {
            if used >= share {
                break;
            }
            used += frames(g);
            out.push(g);
        }
    }
    out.sort_unstable();
    out
}

/// `wanted` of `0..n`, spread evenly (all of them when `wanted >= n`).
fn spread(n: usize, wanted: usize) -> Vec<u32> {
    if wanted >= n {
        return (0..n as u32).collect();
    }
    (0..wanted).map(|i| (i * n / wanted) as u32).collect()
}

/// `rows` (ascending) cut where they stop being consecutive.
fn consecutive_runs(rows: &[usize]) -> Vec<Vec<usize>> {
    let mut runs: Vec<Vec<usize>> = Vec::new();
    for &r in rows {
        match runs.last_mut() {
            Some(run) if run.last().map(|&l| l + 1) == Some(r) => run.push(r),
            _ => runs.push(vec![r]),
        }
    }
    runs
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(error_deg: f32, speed_ratio: f32) -> Trial {
        Trial {
            window: WindowOptions::default(),
            k: 8,
            smoothing_s: 0.0,
            pull: 1.0,
            error_deg,
            speed_ratio,
        }
    }

    #[test]
    fn the_choice_is_the_most_accurate_lively_one() {
        let options = TuneOptions::default();
        let trials = [trial(5.0, 0.3), trial(6.0, 0.9), trial(6.5, 1.0)];
        assert_eq!(choose(&trials, None, &options), Some(trials[1]));
        // None in range: the nearest to it, not the most accurate.
        let frozen = [trial(5.0, 0.2), trial(7.0, 0.5)];
        assert_eq!(choose(&frozen, None, &options), Some(frozen[1]));
        // A lively untuned setting within the margin stays; beaten by more, it goes.
        let near = [trial(6.0, 0.9), trial(6.1, 1.0)];
        assert_eq!(choose(&near, Some(near[1]), &options), Some(near[1]));
        let far = [trial(5.0, 0.9), trial(6.1, 1.0)];
        assert_eq!(choose(&far, Some(far[1]), &options), Some(far[0]));
        // An untuned setting that freezes the hands goes whatever its error.
        let still = [trial(6.0, 0.9), trial(5.9, 0.4)];
        assert_eq!(choose(&still, Some(still[1]), &options), Some(still[0]));
    }

    #[test]
    fn less_pull_is_taken_only_when_lively_and_better_by_the_margin() {
        let options = TuneOptions::default();
        let pulled = |error_deg: f32, speed_ratio: f32| Trial {
            pull: 0.5,
            ..trial(error_deg, speed_ratio)
        };
        let first = trial(10.0, 1.0);
        // 4 % better: taken; 2 % better: not; better but frozen: not; none: the first.
        assert_eq!(
            choose_pull(first, Some(pulled(9.6, 0.8)), &options),
            pulled(9.6, 0.8)
        );
        assert_eq!(choose_pull(first, Some(pulled(9.8, 0.8)), &options), first);
        assert_eq!(choose_pull(first, Some(pulled(8.0, 0.5)), &options), first);
        assert_eq!(choose_pull(first, None, &options), first);
        // The first stage never picks a pulled trial, however accurate.
        let trials = [trial(6.0, 1.0), pulled(4.0, 1.0)];
        assert_eq!(choose(&trials, None, &options), Some(trials[0]));
    }

    #[test]
    fn spread_and_runs() {
        assert_eq!(spread(10, 4), vec![0, 2, 5, 7]);
        assert_eq!(spread(3, 8), vec![0, 1, 2]);
        assert_eq!(
            consecutive_runs(&[1, 2, 3, 7, 8, 10]),
            vec![vec![1, 2, 3], vec![7, 8], vec![10]]
        );
    }
}
