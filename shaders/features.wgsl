// Per-segment wrist features: one invocation walks one segment of a packed, ragged batch
// (positions xyz, unit quaternions xyzw) and writes its six features (see
// engine::SegmentFeatures for the definitions).
// Resumable: a dispatch walks at most `params.budget` frames of each segment and keeps its
// sums in `state`; the host repeats the dispatch until every segment is done. lavapipe
// silently ends an invocation's loops after 65535 iterations, and a whole take of an idle
// hand is one segment (18 minutes at 60 fps reach that).
// CPU mirror: src/cpu/features.rs. Host side: src/gpu/features.rs.

override WG: u32 = 64u;

const SMALL_ANGLE: f32 = 1e-7;       // cpu::features::SMALL_ANGLE

// A segment's sums between dispatches, STATE_WORDS values: the next frame (0: not begun;
// the frame count: done), qsum xyzw, dist, ang, acc, ang_acc, prev_q xyzw, prev_w xyz.
// twin: gpu::features::STATE_WORDS
const STATE_WORDS: u32 = 16u;

// twin: gpu::features::FeatureParams
struct FeatureParams {
    n_segments: u32,
    fps: f32,
    budget: u32,         // frames per segment and dispatch
    _pad0: u32,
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
    done: f32,           // 1 once the segment's features are final
    _pad1: f32,
    _pad2: f32,
}

@group(0) @binding(0) var<uniform> params: FeatureParams;
@group(0) @binding(1) var<storage, read> positions: array<f32>;
@group(0) @binding(2) var<storage, read> rotations: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> segments: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read_write> out: array<FeatureOut>;
@group(0) @binding(5) var<storage, read_write> state: array<f32>;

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
    let st = idx * STATE_WORDS;
    var o = FeatureOut(0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
    if n == 0u {
        out[idx] = o;
        return;
    }
    var t = bitcast<u32>(state[st]);
    if t >= n {
        return;                      // finished by an earlier dispatch
    }
    let q0 = rot(s);
    var qsum = q0;
    var dist = 0.0;
    var ang = 0.0;
    var acc = 0.0;
    var ang_acc = 0.0;
    var prev_q = q0;
    var prev_w = vec3<f32>(0.0);
    if t == 0u {
        t = 1u;
    } else {
        qsum = vec4<f32>(state[st + 1u], state[st + 2u], state[st + 3u], state[st + 4u]);
        dist = state[st + 5u];
        ang = state[st + 6u];
        acc = state[st + 7u];
        ang_acc = state[st + 8u];
        prev_q = vec4<f32>(state[st + 9u], state[st + 10u], state[st + 11u], state[st + 12u]);
        prev_w = vec3<f32>(state[st + 13u], state[st + 14u], state[st + 15u]);
    }
    var stop = n;
    if n - t > params.budget {
        stop = t + params.budget;
    }
    loop {
        if t >= stop {
            break;
        }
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
        t += 1u;
    }
    state[st] = bitcast<f32>(t);
    if t < n {
        state[st + 1u] = qsum.x;
        state[st + 2u] = qsum.y;
        state[st + 3u] = qsum.z;
        state[st + 4u] = qsum.w;
        state[st + 5u] = dist;
        state[st + 6u] = ang;
        state[st + 7u] = acc;
        state[st + 8u] = ang_acc;
        state[st + 9u] = prev_q.x;
        state[st + 10u] = prev_q.y;
        state[st + 11u] = prev_q.z;
        state[st + 12u] = prev_q.w;
        state[st + 13u] = prev_w.x;
        state[st + 14u] = prev_w.y;
        state[st + 15u] = prev_w.z;
        return;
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
