// Known-answer kernel for rng.wgsl: query k asks for draw `dimension` of the stream of key
// (seed, frame, point, sample); the answer is the 32 bits and the float drawn there.

struct RngQuery {
    key: vec4<u32>,
    dimension: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

struct RngAnswer {
    bits: u32,
    unit: f32,
}

@group(0) @binding(0) var<storage, read> queries: array<RngQuery>;
@group(0) @binding(1) var<storage, read_write> answers: array<RngAnswer>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let k = gid.x;
    if k >= arrayLength(&queries) {
        return;
    }
    let q = queries[k];
    var s = sample_rng(q.key.x, q.key.y, q.key.z, q.key.w);
    s.dimension = q.dimension;
    var t = s;
    let bits = next_u32(&s);
    answers[k] = RngAnswer(bits, next_f32(&t));
}
