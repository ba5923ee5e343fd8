// sin and cos to about one ulp, for directions that agree with the CPU's libm. Vulkan lets an
// implementation's built-in sin/cos be off by 2^-11 in absolute terms (lavapipe is, by ~1e-4),
// which would move sampled directions by that much. Cody-Waite reduction by π/2 in three parts,
// then the minimax polynomials of Cephes' sinf/cosf on [-π/4, π/4] (S. L. Moshier, "Methods and
// Programs for Mathematical Functions", 1989).

struct SinCos {
    s: f32,
    c: f32,
}

fn sin_cos(x: f32) -> SinCos {
    // k = round(x · 2/π); r = x − k·π/2 with π/2 split into three floats.
    let k = round(x * 0.636619772367581);
    var r = fma(-k, 1.5703125, x);
    r = fma(-k, 4.83751296997070312e-4, r);
    r = fma(-k, 7.54978995489188216e-8, r);
    let z = r * r;
    let s = r + r * z * (-1.6666654611e-1 + z * (8.3321608736e-3 + z * -1.9515295891e-4));
    let c = 1.0 - 0.5 * z + z * z * (4.166664568298827e-2 + z * (-1.388731625493765e-3 + z * 2.443315711809948e-5));
    let q = i32(k) & 3;
    switch q {
        case 0: { return SinCos(s, c); }
        case 1: { return SinCos(c, -s); }
        case 2: { return SinCos(-s, -c); }
        default: { return SinCos(-c, s); }
    }
}
