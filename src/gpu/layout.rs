//! What the WGSL shaders share with the host, listed in one place so that a test can hold
//! both sides against naga's reflection without an adapter: every shader source the GPU
//! backend compiles, the `#[repr(C)]` twins of the shaders' structs (size, and each field's
//! offset, size and type) and the constants both sides define. Each host module lists its
//! own twins next to their definitions (with the crate's `struct_twin!` and `const_twin!`).
use super::context::ShaderSource;
use super::{class_stats, dtw, dtw_bounds, dtw_path, features, knn};

/// One field of a Rust struct twin and the WGSL members that hold it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FieldTwin {
    pub rust: &'static str,
    /// The WGSL members, in order: one of the same name as a rule; an array field may be
    /// spelled out member by member (`q: [f32; 4]` as `qx, qy, qz, qw`); none for padding
    /// (a Rust name starting with `_`), whose bytes the WGSL struct fills with padding
    /// members of its own (names starting with `_`).
    pub wgsl: Vec<&'static str>,
    pub offset: usize,
    pub size: usize,
    /// The Rust type as [`std::any::type_name`] writes it (`u32`, `[f32; 4]`).
    pub ty: &'static str,
}

/// A `#[repr(C)]` struct and the WGSL struct of the same name in one shader.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StructTwin {
    /// [`ShaderSource::name`] of the shader that declares the WGSL struct.
    pub shader: &'static str,
    pub name: &'static str,
    pub size: usize,
    /// Every field, in declaration order (padding included, so they cover `size` bytes:
    /// `bytemuck::Pod` rules out implicit padding).
    pub fields: Vec<FieldTwin>,
}

/// A WGSL `const` and the Rust constant (or expression) the host uses for it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstTwin {
    pub shader: &'static str,
    pub wgsl: &'static str,
    pub rust: &'static str,
    pub value: f64,
}

/// Describes a `#[repr(C)]` + `Pod` struct as a [`StructTwin`] of the WGSL struct of the
/// same name in `$shader`: `struct_twin!(SHADER, Name { a, b => ["b0", "b1"], _pad })`.
/// List every field, padding included.
macro_rules! struct_twin {
    ($shader:expr, $ty:ident { $($field:ident $(=> [$($wgsl:literal),* $(,)?])?),* $(,)? }) => {{
        let zero = <$ty as ::bytemuck::Zeroable>::zeroed();
        $crate::gpu::layout::StructTwin {
            shader: $shader.name,
            name: stringify!($ty),
            size: ::std::mem::size_of::<$ty>(),
            fields: vec![$({
                let explicit: Option<Vec<&'static str>> = None $(.or(Some(vec![$($wgsl),*])))?;
                $crate::gpu::layout::FieldTwin {
                    rust: stringify!($field),
                    wgsl: $crate::gpu::layout::members_of(stringify!($field), explicit),
                    offset: ::std::mem::offset_of!($ty, $field),
                    size: ::std::mem::size_of_val(&zero.$field),
                    ty: ::std::any::type_name_of_val(&zero.$field),
                }
            }),*],
        }
    }};
}
pub(crate) use struct_twin;

/// A [`ConstTwin`] of WGSL constant `$wgsl` in `$shader` and a Rust value.
macro_rules! const_twin {
    ($shader:expr, $wgsl:literal, $rust:expr) => {
        $crate::gpu::layout::ConstTwin {
            shader: $shader.name,
            wgsl: $wgsl,
            rust: stringify!($rust),
            value: ($rust) as f64,
        }
    };
}
pub(crate) use const_twin;

/// The WGSL members a Rust field stands for when the twin does not spell them out.
pub(crate) fn members_of(
    rust: &'static str,
    explicit: Option<Vec<&'static str>>,
) -> Vec<&'static str> {
    match explicit {
        Some(m) => m,
        None if rust.starts_with('_') => Vec::new(),
        None => vec![rust],
    }
}

/// Every shader the GPU backend compiles, as it compiles it (shared includes prepended).
pub fn shader_sources() -> Vec<ShaderSource> {
    vec![
        dtw::DTW_SHADER,
        dtw_bounds::BOUNDS_SHADER,
        dtw_path::PATH_SHADER,
        features::FEATURES_SHADER,
        class_stats::STATS_SHADER,
        knn::KNN_SHADER,
    ]
}

/// The Rust twin of every struct the shaders share with the host, per shader.
pub fn struct_twins() -> Vec<StructTwin> {
    [
        dtw::struct_twins(dtw::DTW_SHADER),
        dtw::struct_twins(dtw_bounds::BOUNDS_SHADER),
        dtw_path::struct_twins(),
        features::struct_twins(),
        class_stats::struct_twins(),
        knn::struct_twins(),
    ]
    .concat()
}

/// Every constant the shaders and the host both define, per shader.
pub fn constant_twins() -> Vec<ConstTwin> {
    [
        dtw::shared_constant_twins(dtw::DTW_SHADER),
        dtw::shared_constant_twins(dtw_bounds::BOUNDS_SHADER),
        dtw::constant_twins(),
        dtw_path::constant_twins(),
        features::constant_twins(),
        knn::constant_twins(),
    ]
    .concat()
}
