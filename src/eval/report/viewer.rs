//! The before/after hand viewer's data: a few held-out segments (the default method's best,
//! median and worst by finger error), their true and synthesised finger rotations posed on
//! the segment's own hand skeleton ([`HandLayout::posed_positions`]), wrist-relative, in a
//! frame fitted to the hand so the page can show it from the palm and from the side.
use crate::eval::cv::RecordedSegment;
use crate::library::Library;
use crate::mocap::hand::HandPart;
use crate::motion::fingers::HandLayout;
use glam::{Mat3, Quat, Vec3};
use serde::Serialize;

/// One segment as the page animates it.
#[derive(Clone, Debug, Serialize)]
pub struct ViewerSegment {
    /// Why it was chosen: "best", "median" or "worst".
    pub pick: String,
    pub segment: u32,
    pub source: String,
    pub side: String,
    /// First and last frame in the source take.
    pub start: u32,
    pub end: u32,
    pub fps: f32,
    pub phase: String,
    pub label: Option<String>,
    pub estimated_label: Option<String>,
    pub error_deg: f32,
    /// Drawn lines, as index pairs into each frame's points.
    pub edges: Vec<[u16; 2]>,
    /// Per frame, the points (wrist first, then every joint, then every bone end) as
    /// `[x, y, z]` in hand lengths: x across the knuckles, y along the hand, z out of the palm.
    pub truth: Vec<Vec<[f32; 3]>>,
    pub estimate: Vec<Vec<[f32; 3]>>,
}

/// At most `per_pick` segments each of the lowest, median and highest finger error.
pub fn pick_segments(recorded: &[RecordedSegment], per_pick: usize) -> Vec<(&'static str, usize)> {
    let mut order: Vec<usize> = (0..recorded.len()).collect();
    order.sort_by(|&a, &b| {
        recorded[a]
            .error_deg
            .total_cmp(&recorded[b].error_deg)
            .then(recorded[a].segment.cmp(&recorded[b].segment))
    });
    let n = order.len();
    let mut out: Vec<(&'static str, usize)> = Vec::new();
    let mid = n / 2;
    let median_from = mid.saturating_sub(per_pick / 2);
    let picks = [
        ("best", 0..per_pick.min(n)),
        ("median", median_from..(median_from + per_pick).min(n)),
        ("worst", n.saturating_sub(per_pick)..n),
    ];
    for (name, range) in picks {
        for i in range {
            if !out.iter().any(|&(_, j)| j == order[i]) {
                out.push((name, order[i]));
            }
        }
    }
    out
}

/// The hand's own axes at rest: across the knuckles (index towards little finger), along
/// the hand, and their normal. Falls back to the wrist's frame for hands without the joints
/// to tell.
fn hand_frame(layout: &HandLayout) -> Mat3 {
    let rest = layout.rest_positions();
    let base = |part: HandPart| {
        layout
            .joints
            .iter()
            .zip(&rest)
            .filter(|(j, _)| j.part == part)
            .min_by_key(|(j, _)| j.rank)
            .map(|(_, p)| *p)
    };
    let along = rest
        .iter()
        .fold(Vec3::ZERO, |a, p| a + *p)
        .try_normalize()
        .unwrap_or(Vec3::Y);
    let across = match (base(HandPart::Index), base(HandPart::Little)) {
        (Some(i), Some(l)) => (l - i).reject_from(along).try_normalize(),
        _ => None,
    }
    .unwrap_or_else(|| along.any_orthonormal_vector());
    let normal = across.cross(along);
    // Rows: a world vector's coordinates in the hand frame.
    Mat3::from_cols(across, along, normal).transpose()
}

/// The points of every frame of `rotations` (`frames × joints`), in the hand frame and
/// hand lengths.
fn frames(layout: &HandLayout, rotations: &[Quat], frame: Mat3, scale: f32) -> Vec<Vec<[f32; 3]>> {
    let j = layout.joints.len().max(1);
    rotations
        .chunks(j)
        .map(|r| {
            let (pos, ends) = layout.posed_positions(r);
            std::iter::once(Vec3::ZERO)
                .chain(pos)
                .chain(ends)
                .map(|p| {
                    let v = frame * p / scale;
                    // Millimetre-of-a-hand precision keeps the page small.
                    [v.x, v.y, v.z].map(|c| (c * 1000.0).round() / 1000.0)
                })
                .collect()
        })
        .collect()
}

/// The viewer's segments: up to `per_pick` each of the best, median and worst.
pub fn viewer_segments(
    library: &Library,
    recorded: &[RecordedSegment],
    per_pick: usize,
) -> Vec<ViewerSegment> {
    pick_segments(recorded, per_pick)
        .into_iter()
        .filter_map(|(pick, i)| {
            let r = &recorded[i];
            let s = library.segments.get(r.segment as usize)?;
            let layout = library.layouts.get(s.layout as usize)?;
            let n = layout.joints.len();
            let parents = layout.parents();
            // Point 0 is the wrist, 1..=n the joints, n+1..=2n the bone ends.
            let mut edges: Vec<[u16; 2]> = (0..n)
                .map(|j| [parents[j].map_or(0, |p| p + 1) as u16, (j + 1) as u16])
                .collect();
            edges.extend(
                (0..n)
                    .filter(|&j| !parents.contains(&Some(j)))
                    .map(|j| [(j + 1) as u16, (n + 1 + j) as u16]),
            );
            let frame = hand_frame(layout);
            let scale = layout.hand_length().max(1e-6);
            Some(ViewerSegment {
                pick: pick.to_string(),
                segment: r.segment,
                source: library
                    .sources
                    .get(s.source as usize)
                    .cloned()
                    .unwrap_or_default(),
                side: s.side.to_string(),
                start: s.start,
                end: s.end,
                fps: s.fps,
                phase: s.phase.name().to_string(),
                label: library.label_of(r.segment as usize).map(str::to_string),
                estimated_label: r
                    .estimated_label
                    .and_then(|l| library.labels.get(l as usize).cloned()),
                error_deg: r.error_deg,
                edges,
                truth: frames(layout, &r.truth, frame, scale),
                estimate: frames(layout, &r.predicted, frame, scale),
            })
        })
        .collect()
}
