// The layout dtw.wgsl and dtw_bounds.wgsl share with each other and with their one host
// runner (gpu::dtw::run_tiles): the parameter block, the per-query and per-block records,
// the packed-tile format, the query block and the bindings (all but binding 8, which each
// kernel declares for itself). Written once, here, and put in front of both shaders by
// `concat!` (gpu::dtw::DTW_SHADER, gpu::dtw_bounds::BOUNDS_SHADER), so a diagnostic's line
// numbers count from the top of this file. The Rust twins are listed in gpu::layout and
// checked against naga's reflection of these structs by tests/shader_layout.rs.

const MAXD: u32 = 16u;               // longest frame; twin: engine::MAX_DIM
const QUAT_VALUES: u32 = 4u;         // values the QUAT cost compares up to sign; twin: engine::QUATERNION_VALUES
const QCAP: u32 = 4096u;             // vec4s in `qdata` (64 KiB, the WebGPU minimum)
const NO_BAND: i32 = 0x3fffffff;
const NONE: u32 = 0xffffffffu;       // an idle lane of a packed tile
const TILE_HEADER: u32 = 4u;         // packed tile: query, max_len, min_len, unused, then lanes
const EB: u32 = 4u;                  // frames per envelope block; twin: engine::ENVELOPE_BLOCK

// twin: gpu::dtw::DtwParams. The bounds kernel reads the fields up to `inf`; the others
// stay zero for it.
struct DtwParams {
    n_tiles: u32,        // tiles in this dispatch
    grid: u32,           // 1: tile t is query q0 + t / n_blocks against block t % n_blocks;
                         // 0: tile t is packed in `tiles` (a query and one reference per lane)
    q0: u32,
    n_blocks: u32,
    band: i32,           // band half-width in frames (used when BANDED)
    use_threshold: u32,  // 1: abandon a pair once a whole stripe row exceeds its threshold
    ref_stride: u32,     // lanes of the reference layout (= WG)
    scratch_cols: u32,   // columns per tile in `scratch` (ROW_IN_SCRATCH or RESUMABLE)
    inf: f32,            // +infinity (WGSL has no literal for it)
    budget: i32,         // loop steps per lane and dispatch (RESUMABLE)
    col_cost: i32,       // steps charged per column ...
    stripe_cost: i32,    // ... and per stripe entered (loading its rows)
    rows_at: u32,        // index of the first row value in `scratch`
    probe: u32,          // trip count of the probe loop (2)
    _pad0: u32,
    _pad1: u32,
}

// twin: gpu::dtw::QueryInfo
struct QueryInfo {
    base: u32,           // index of frame 0, value 0 in `qdata` (or `query_data`)
    len: u32,            // frames
    _pad: u32,
    threshold: f32,      // raw cost above which the pair may be abandoned
}

// twin: gpu::dtw::BlockInfo
struct BlockInfo {
    base: u32,           // index of (frame 0, value 0, lane 0) in `ref_data`
    first: u32,          // index of lane 0 in `ref_len`
    min_len: u32,        // shortest real reference of the block
    max_len: u32,        // frames stored per lane
    env_base: u32,       // index of lane 0's first envelope value (bounds kernel)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: DtwParams;
@group(0) @binding(1) var<storage, read> ref_data: array<f32>;
@group(0) @binding(2) var<storage, read> blocks: array<BlockInfo>;
@group(0) @binding(3) var<storage, read> ref_len: array<u32>;
@group(0) @binding(4) var<storage, read> query_data: array<f32>;
@group(0) @binding(5) var<storage, read> queries: array<QueryInfo>;
@group(0) @binding(6) var<storage, read> tiles: array<u32>;
@group(0) @binding(7) var<storage, read_write> out: array<f32>;
// binding 8: `scratch` (dtw.wgsl) or `env` (dtw_bounds.wgsl)
@group(0) @binding(9) var<uniform> qdata: array<vec4<f32>, QCAP>;
