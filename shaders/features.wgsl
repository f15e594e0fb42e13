// Per-segment wrist features: one invocation walks one segment of a packed, ragged batch
// (positions xyz, unit quaternions xyzw) and writes its six features (see
// engine::SegmentFeatures for the definitions).
// CPU mirror: src/cpu/features.rs. Host side: src/gpu/features.rs.

override WG: u32 = 64u;

const SMALL_ANGLE: f32 = 1e-7;       // cpu::features::SMALL_ANGLE

// twin: gpu::features::FeatureParams
struct FeatureParams {
    n_segments: u32,
    fps: f32,
    _pad0: u32,
    _pad1: u32,
}

// twin: gpu::features::FeatureOut
struct FeatureOut {
    distance: f32,
    qx: f32,
    qy: f32,
    qz: f32,
    qw: f32,
    mean_speed: f32,
    mean_angular_speed: f32,
    mean_acceleration: f32,
    mean_angular_acceleration: f32,
    _pad0: f32,
    _pad1: f32,
    _pad2: f32,
}

@group(0) @binding(0) var<uniform> params: FeatureParams;
@group(0) @binding(1) var<storage, read> positions: array<f32>;
@group(0) @binding(2) var<storage, read> rotations: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> segments: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read_write> out: array<FeatureOut>;

fn pos(f: u32) -> vec3<f32> {
    return vec3<f32>(positions[3u * f], positions[3u * f + 1u], positions[3u * f + 2u]);
}

fn rot(f: u32) -> vec4<f32> {
    let q = rotations[f];
    let l = length(q);
    if l > 0.0 {
        return q * (1.0 / l);
    }
    return vec4<f32>(0.0, 0.0, 0.0, 1.0);
}

// Hamilton product a·b in xyzw order.
fn qmul(a: vec4<f32>, b: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(a.w * b.xyz + b.w * a.xyz + cross(a.xyz, b.xyz), a.w * b.w - dot(a.xyz, b.xyz));
}

// a · b⁻¹ for unit quaternions, flipped to w ≥ 0.
fn relative(a: vec4<f32>, b: vec4<f32>) -> vec4<f32> {
    let r = qmul(a, vec4<f32>(-b.xyz, b.w));
    if r.w < 0.0 {
        return -r;
    }
    return r;
}

// Axis · angle of a relative rotation with w ≥ 0 (per frame).
fn rotation_vector(r: vec4<f32>) -> vec3<f32> {
    let s = length(r.xyz);
    var scale = 2.0;
    if s > SMALL_ANGLE {
        scale = 2.0 * atan2(s, r.w) / s;
    }
    return r.xyz * scale;
}

@compute @workgroup_size(WG)
fn segment_features(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
) {
    let idx = (wid.y * nwg.x + wid.x) * WG + lane;
    if idx >= params.n_segments {
        return;
    }
    let seg = segments[idx];
    let s = seg.x;
    let n = seg.y;
    let fps = params.fps;
    var o = FeatureOut(0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    if n == 0u {
        out[idx] = o;
        return;
    }
    let q0 = rot(s);
    var qsum = q0;
    var dist = 0.0;
    var ang = 0.0;
    var acc = 0.0;
    var ang_acc = 0.0;
    var prev_q = q0;
    var prev_w = vec3<f32>(0.0);
    for (var t = 1u; t < n; t++) {
        let qt = rot(s + t);
        if dot(qt, q0) < 0.0 {
            qsum += -qt;
        } else {
            qsum += qt;
        }
        dist += length(pos(s + t) - pos(s + t - 1u));
        let r = relative(qt, prev_q);
        ang += 2.0 * atan2(length(r.xyz), r.w);
        let w = rotation_vector(r) * fps;
        if t >= 2u {
            acc += length(pos(s + t) - 2.0 * pos(s + t - 1u) + pos(s + t - 2u));
            ang_acc += length(w - prev_w);
        }
        prev_q = qt;
        prev_w = w;
    }
    o.distance = dist;
    let len = length(qsum);
    var mean_q = q0;
    if len > 1e-6 {
        mean_q = qsum * (1.0 / len);
    }
    o.qx = mean_q.x;
    o.qy = mean_q.y;
    o.qz = mean_q.z;
    o.qw = mean_q.w;
    if n >= 2u {
        let k = f32(n - 1u);
        o.mean_speed = dist * fps / k;
        o.mean_angular_speed = ang * fps / k;
    }
    if n >= 3u {
        let k = f32(n - 2u);
        o.mean_acceleration = acc * fps * fps / k;
        o.mean_angular_acceleration = ang_acc * fps / k;
    }
    out[idx] = o;
}
