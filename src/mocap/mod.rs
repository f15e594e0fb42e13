//! Motion-capture input and output: the BVH format, the skeleton it describes, forward
//! kinematics, and which joints make up each hand.
pub mod bvh;
pub mod bvh_write;
pub mod edit;
pub mod fk;
pub mod hand;
pub mod skeleton;
pub mod units;

pub use bvh::{
    parse_bvh, parse_bvh_with, read_bvh, read_bvh_with, BvhError, BvhErrorKind, BvhReadError,
    BvhWarning, BvhWarningKind, FrameRate, FrameRateError, ReadOptions, ReadWarning,
};
pub use bvh_write::{bvh_to_string, write_bvh, WriteOptions};
pub use edit::{insert_subtree, remove_subtrees, NewJoint};
pub use fk::{
    euler_to_quat, global_pose, global_poses, local_transform, quat_to_euler, quat_to_euler_near,
    EulerOrder, FkError, FkOptions, FkPlan, Transform,
};
pub use hand::{
    detect_hands, find_hands, load_hand_map, Convention, HandMap, HandMapError, HandMapFile,
    HandPart, HandSide, HandSpec, Hands,
};
pub use skeleton::{Bvh, Channel, InvalidBvh, Joint, Motion, Skeleton, MAX_DEPTH};
pub use units::{convert_units, scale_lengths, LengthUnit, UnitError};
