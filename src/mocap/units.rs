//! Length units of a capture. BVH stores no unit, so the user states the file's unit
//! (centimetres unless told otherwise) and forward kinematics or a rescale converts from it.
use super::skeleton::Bvh;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A unit of length for offsets and position channels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum LengthUnit {
    /// The default: most BVH exporters (MotionBuilder, Mixamo, OptiTrack, Rokoko) write cm.
    #[default]
    #[serde(rename = "cm")]
    Centimetre,
    #[serde(rename = "m")]
    Metre,
    #[serde(rename = "mm")]
    Millimetre,
    #[serde(rename = "in")]
    Inch,
}

/// A unit name that [`LengthUnit::from_str`] does not know.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown length unit {given:?}: expected cm, m, mm or in (inch)")]
pub struct UnitError {
    pub given: String,
}

impl LengthUnit {
    pub const ALL: [LengthUnit; 4] = [
        LengthUnit::Centimetre,
        LengthUnit::Metre,
        LengthUnit::Millimetre,
        LengthUnit::Inch,
    ];

    /// The length of one unit in metres (exact by definition: 1 in = 0.0254 m).
    pub fn metres(self) -> f64 {
        match self {
            LengthUnit::Centimetre => 0.01,
            LengthUnit::Metre => 1.0,
            LengthUnit::Millimetre => 0.001,
            LengthUnit::Inch => 0.0254,
        }
    }

    /// The factor that turns a length in `self` into a length in `to`.
    pub fn factor_to(self, to: LengthUnit) -> f32 {
        if self == to {
            // Exactly 1, so "no conversion" leaves every value bit-identical.
            return 1.0;
        }
        (self.metres() / to.metres()) as f32
    }

    /// The short name used on the command line and in JSON: `cm`, `m`, `mm`, `in`.
    pub fn symbol(self) -> &'static str {
        match self {
            LengthUnit::Centimetre => "cm",
            LengthUnit::Metre => "m",
            LengthUnit::Millimetre => "mm",
            LengthUnit::Inch => "in",
        }
    }
}

impl fmt::Display for LengthUnit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.symbol())
    }
}

impl FromStr for LengthUnit {
    type Err = UnitError;

    /// Accepts the symbols and the spelled-out names (British or American, singular or plural).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let unit = match s.trim().to_ascii_lowercase().as_str() {
            "cm" | "centimetre" | "centimetres" | "centimeter" | "centimeters" => {
                LengthUnit::Centimetre
            }
            "m" | "metre" | "metres" | "meter" | "meters" => LengthUnit::Metre,
            "mm" | "millimetre" | "millimetres" | "millimeter" | "millimeters" => {
                LengthUnit::Millimetre
            }
            "in" | "inch" | "inches" => LengthUnit::Inch,
            _ => {
                return Err(UnitError {
                    given: s.to_string(),
                })
            }
        };
        Ok(unit)
    }
}

/// Multiplies every length of `bvh` by `factor`: joint offsets, End Site offsets and the
/// position channels of every frame. Rotations are untouched. Channels that the motion does not
/// hold (a skeleton and motion that disagree) are skipped rather than indexed out of bounds.
pub fn scale_lengths(bvh: &mut Bvh, factor: f32) {
    let mut position_columns = Vec::new();
    for joint in &mut bvh.skeleton.joints {
        joint.offset *= factor;
        if let Some(end) = joint.end_site.as_mut() {
            *end *= factor;
        }
        for (k, c) in joint.channels.iter().enumerate() {
            if !c.is_rotation() {
                position_columns.push(joint.first_channel + k);
            }
        }
    }
    let width = bvh.motion.channels_per_frame;
    if width == 0 || position_columns.is_empty() {
        return;
    }
    for row in bvh.motion.values.chunks_mut(width) {
        for &c in &position_columns {
            if let Some(v) = row.get_mut(c) {
                *v *= factor;
            }
        }
    }
}

/// Rewrites `bvh` from unit `from` into unit `to` (see [`scale_lengths`]).
pub fn convert_units(bvh: &mut Bvh, from: LengthUnit, to: LengthUnit) {
    if from != to {
        scale_lengths(bvh, from.factor_to(to));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factors_are_the_defined_ratios() {
        // 1 in = 2.54 cm exactly; 1 m = 100 cm; 1 cm = 10 mm.
        assert!((LengthUnit::Inch.factor_to(LengthUnit::Centimetre) - 2.54).abs() < 1e-6);
        assert!((LengthUnit::Centimetre.factor_to(LengthUnit::Metre) - 0.01).abs() < 1e-9);
        assert!((LengthUnit::Metre.factor_to(LengthUnit::Millimetre) - 1000.0).abs() < 1e-3);
        assert!((LengthUnit::Millimetre.factor_to(LengthUnit::Inch) - 1.0 / 25.4).abs() < 1e-7);
        for u in LengthUnit::ALL {
            assert_eq!(u.factor_to(u), 1.0);
        }
    }

    #[test]
    fn names_parse_and_print() {
        for u in LengthUnit::ALL {
            assert_eq!(u.symbol().parse::<LengthUnit>(), Ok(u));
        }
        assert_eq!("Meters".parse::<LengthUnit>(), Ok(LengthUnit::Metre));
        assert_eq!(" inch ".parse::<LengthUnit>(), Ok(LengthUnit::Inch));
        assert_eq!(
            "centimetres".parse::<LengthUnit>(),
            Ok(LengthUnit::Centimetre)
        );
        let err = "furlong".parse::<LengthUnit>().unwrap_err();
        assert!(err.to_string().contains("furlong"), "{err}");
        assert_eq!(LengthUnit::default(), LengthUnit::Centimetre);
        assert_eq!(
            serde_json::to_string(&LengthUnit::Millimetre).unwrap(),
            "\"mm\""
        );
    }
}
