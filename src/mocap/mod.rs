//! Motion-capture input and output: the BVH format, the skeleton it describes, forward
//! kinematics, and which joints make up each hand.
pub mod skeleton;

pub use skeleton::{Bvh, Channel, Joint, Motion, Skeleton};
