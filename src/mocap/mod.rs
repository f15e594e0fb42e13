//! Motion-capture input and output: the BVH format, the skeleton it describes, forward
//! kinematics, and which joints make up each hand.
pub mod bvh;
pub mod bvh_write;
pub mod fk;
pub mod skeleton;

pub use bvh::{parse_bvh, read_bvh, BvhError, BvhErrorKind, BvhReadError, MAX_DEPTH};
pub use bvh_write::{bvh_to_string, write_bvh, WriteOptions};
pub use fk::{global_pose, global_poses, local_transform, Transform};
pub use skeleton::{Bvh, Channel, InvalidBvh, Joint, Motion, Skeleton};
