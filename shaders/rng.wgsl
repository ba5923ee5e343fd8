// Counter-based random numbers, bit for bit the CPU's `src/sampling/rng.rs`: the `pcg4d` hash of
// Jarzynski & Olano, "Hash Functions for GPU Rendering", JCGT 9(3), 2020, applied once to the key
// (seed, frame, point, sample) and once more to the key's hash plus the dimension block. u32
// arithmetic wraps in WGSL, as `wrapping_*` does on the CPU.

fn pcg4d(v_in: vec4<u32>) -> vec4<u32> {
    var v = v_in * 1664525u + vec4<u32>(1013904223u);
    v.x += v.y * v.w;
    v.y += v.z * v.x;
    v.z += v.x * v.y;
    v.w += v.y * v.z;
    v ^= v >> vec4<u32>(16u);
    v.x += v.y * v.w;
    v.y += v.z * v.x;
    v.z += v.x * v.y;
    v.w += v.y * v.z;
    return v;
}

// 32 random bits to a float in [0, 1) with 24 bits of precision (exact: both steps are).
fn u32_to_unit_f32(x: u32) -> f32 {
    return f32(x >> 8u) * (1.0 / 16777216.0);
}

// The stream of one (seed, frame, point, sample) key; `dimension` is the next draw's.
struct SampleRng {
    key: vec4<u32>,
    dimension: u32,
}

fn sample_rng(seed: u32, frame: u32, point: u32, sample: u32) -> SampleRng {
    return SampleRng(pcg4d(vec4<u32>(seed, frame, point, sample)), 0u);
}

fn next_u32(s: ptr<function, SampleRng>) -> u32 {
    let block = (*s).dimension >> 2u;
    let lane = (*s).dimension & 3u;
    (*s).dimension += 1u;
    var h = pcg4d((*s).key + vec4<u32>(block, 0u, 0u, 0u));
    return h[lane];
}

fn next_f32(s: ptr<function, SampleRng>) -> f32 {
    return u32_to_unit_f32(next_u32(s));
}

fn next_vec2(s: ptr<function, SampleRng>) -> vec2<f32> {
    let x = next_f32(s);
    let y = next_f32(s);
    return vec2<f32>(x, y);
}
