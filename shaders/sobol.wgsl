// Owen-scrambled Sobol' nets, bit for bit the CPU's `src/sampling/sobol.rs` (see its
// documentation): the first two Sobol' dimensions (bit reversal; the Pascal matrix mod 2), with
// the index and each coordinate put through a hashed nested uniform scramble (B. Burley,
// "Practical Hash-based Owen Scrambling", JCGT 9(4), 2020). Needs rng.wgsl.

// Dimension 1 of Sobol' point `index`: the XOR of the direction numbers of its set bits,
// v_0 = 2^31, v_k = v_{k-1} ^ (v_{k-1} >> 1).
fn sobol_dimension_1(index: u32) -> u32 {
    var y = 0u;
    var v = 0x80000000u;
    var i = index;
    loop {
        if i == 0u {
            break;
        }
        if (i & 1u) != 0u {
            y ^= v;
        }
        i >>= 1u;
        v ^= v >> 1u;
    }
    return y;
}

// A nested uniform scramble of the binary digits of the fraction `x`, keyed by `seed`.
fn owen_scramble(x: u32, seed: u32) -> u32 {
    var v = reverseBits(x);
    v += seed;
    v ^= v * 0x6c50b47cu;
    v ^= v * 0xb82f1e52u;
    v ^= v * 0xc7afe638u;
    v ^= v * 0x8d22f6e6u;
    return reverseBits(v);
}

// The net of one (seed, frame, pixel, technique) key: the seeds of its index and coordinates.
struct ScrambledSobol {
    index_seed: u32,
    x_seed: u32,
    y_seed: u32,
}

fn scrambled_sobol(seed: u32, frame: u32, pixel: u32, technique: u32) -> ScrambledSobol {
    var rng = sample_rng(seed, frame, pixel, technique);
    let a = next_u32(&rng);
    let b = next_u32(&rng);
    let c = next_u32(&rng);
    return ScrambledSobol(a, b, c);
}

// Point `s` of the net, in [0, 1)^2.
fn sobol_point(net: ScrambledSobol, s: u32) -> vec2<f32> {
    let i = owen_scramble(s, net.index_seed);
    return vec2<f32>(
        u32_to_unit_f32(owen_scramble(reverseBits(i), net.x_seed)),
        u32_to_unit_f32(owen_scramble(sobol_dimension_1(i), net.y_seed)),
    );
}
