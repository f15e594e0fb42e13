//! Candidate sets: which library segments retrieval may search for a segment, given its
//! phase and type decisions and its place in the take — the gesture-type groups, the
//! passive groups by role and gesture, and the take-coherent passive rule. Estimation and
//! cross-validation both take their candidates from here.
use super::model::Decision;
use crate::library::{Library, LibrarySegment};
use crate::motion::{Phase, Role};
use serde::Serialize;

/// A set of library segments retrieval may search.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub enum Group {
    /// The active segments of one gesture type.
    Type(u32),
    /// The passive segments of one role whose take has this label (a preparation or
    /// retraction belongs to the gesture it surrounds).
    Passive(Role, Option<u32>),
    /// The passive segments of one role.
    PassiveRole(Role),
    AllPassive,
    All,
}

impl Group {
    /// Whether a library segment (with its role) belongs to the group.
    pub fn contains(self, segment: &LibrarySegment, role: Role) -> bool {
        match self {
            Group::Type(t) => segment.phase == Phase::Active && segment.label == Some(t),
            Group::Passive(r, l) => {
                segment.phase == Phase::Passive && role == r && segment.label == l
            }
            Group::PassiveRole(r) => segment.phase == Phase::Passive && role == r,
            Group::AllPassive => segment.phase == Phase::Passive,
            Group::All => true,
        }
    }

    /// The groups a segment belongs to.
    pub fn of(segment: &LibrarySegment, role: Role) -> Vec<Group> {
        match segment.phase {
            Phase::Active => segment
                .label
                .map(Group::Type)
                .into_iter()
                .chain([Group::All])
                .collect(),
            Phase::Passive => vec![
                Group::Passive(role, segment.label),
                Group::PassiveRole(role),
                Group::AllPassive,
                Group::All,
            ],
        }
    }
}

/// How a passive segment's retrieval uses the stroke it prepares or retracts from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PassiveContext {
    /// Search every passive segment (the paper).
    Off,
    /// Search the passive segments of the same role whose take has the stroke's type.
    Type,
    /// Take the library preparation (or retraction) that belongs to the stroke retrieved
    /// for the neighbouring segment: the same performance, continuous at the join; `Type`
    /// where there is none.
    Take,
}

impl PassiveContext {
    pub const ALL: [PassiveContext; 3] = [
        PassiveContext::Off,
        PassiveContext::Type,
        PassiveContext::Take,
    ];

    pub fn name(self) -> &'static str {
        match self {
            PassiveContext::Off => "off",
            PassiveContext::Type => "type",
            PassiveContext::Take => "take",
        }
    }

    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// What retrieval knows of a segment's place in its take: its role, and the gesture type
/// estimated for the active segment it prepares or retracts from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Context {
    pub role: Role,
    pub neighbour_type: Option<u32>,
    /// Index (in the take) of that active segment, and whether it comes before this one.
    pub neighbour: Option<usize>,
    pub neighbour_before: bool,
}

/// The contexts of a take's segments from their decisions, in take order: a preparation
/// looks at the segment after it, a retraction at the one before, a passive segment
/// between strokes at the one before (else after).
pub fn contexts(decisions: &[Decision]) -> Vec<Context> {
    let n = decisions.len();
    let active = |i: usize| -> Option<(usize, u32)> {
        let d = decisions.get(i)?;
        let t = d.shortlist.first().copied()?;
        (d.phase.phase == Phase::Active).then_some((i, t))
    };
    (0..n)
        .map(|i| {
            let role = Role::of(i, n);
            let neighbour = match role {
                Role::Only => None,
                Role::First => active(i + 1),
                Role::Last => i.checked_sub(1).and_then(active),
                Role::Middle => i.checked_sub(1).and_then(active).or_else(|| active(i + 1)),
            };
            Context {
                role,
                neighbour_type: neighbour.map(|n| n.1),
                neighbour: neighbour.map(|n| n.0),
                neighbour_before: neighbour.is_some_and(|n| n.0 < i),
            }
        })
        .collect()
}

/// The library passive segments that belong to the strokes retrieved for a passive
/// segment's neighbour: the one before each stroke for a preparation (or a passive
/// segment after its stroke), the one after it for a retraction. Only passive segments
/// `allowed` keeps, best stroke first.
pub fn adjacent_passives(
    library: &Library,
    strokes: &[u32],
    context: &Context,
    allowed: impl Fn(u32) -> bool,
) -> Vec<u32> {
    if context.neighbour.is_none() {
        return Vec::new();
    }
    // A passive segment after its stroke is that stroke's retraction, one before it its
    // preparation.
    let after = context.neighbour_before;
    let mut out = Vec::new();
    for &s in strokes {
        if let Some(p) = library.adjacent(s as usize, after) {
            let p = p as u32;
            if library.segments[p as usize].phase == Phase::Passive
                && allowed(p)
                && !out.contains(&p)
            {
                out.push(p);
            }
        }
    }
    out
}

/// The groups retrieval searches for a decision, the narrowest first that is not empty:
/// the shortlisted types for an active segment; for a passive one, the passive segments
/// of its role and its gesture's type, else of its role, else all passive segments (with
/// `use_context` off, all passive segments); every segment when nothing else has members.
pub fn groups_for(
    decision: &Decision,
    context: Option<&Context>,
    passive_context: PassiveContext,
    has_members: impl Fn(Group) -> bool,
) -> Vec<Group> {
    let use_context = passive_context != PassiveContext::Off;
    let chosen: Vec<Group> = match decision.phase.phase {
        Phase::Active => decision
            .shortlist
            .iter()
            .map(|&t| Group::Type(t))
            .filter(|&g| has_members(g))
            .collect(),
        Phase::Passive => {
            let mut tries = Vec::new();
            if let (true, Some(c)) = (use_context, context) {
                if c.role != Role::Middle {
                    if c.neighbour_type.is_some() {
                        tries.push(Group::Passive(c.role, c.neighbour_type));
                    }
                    tries.push(Group::PassiveRole(c.role));
                }
            }
            tries.push(Group::AllPassive);
            tries
                .into_iter()
                .find(|&g| has_members(g))
                .into_iter()
                .collect()
        }
    };
    if chosen.is_empty() {
        vec![Group::All]
    } else {
        chosen
    }
}
