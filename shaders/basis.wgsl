// The shading basis (src/brdf/basis.rs): the branchless orthonormal basis of Duff et al.,
// "Building an Orthonormal Basis, Revisited", JCGT 6(1), 2017; normal = +Z locally. Also the
// unit-vector and dot-product helpers the kernels share, written out in the CPU's order of
// operations (glam's `normalize` is `v * (1 / |v|)`).

struct ShadingBasis {
    tangent: vec3<f32>,
    bitangent: vec3<f32>,
    normal: vec3<f32>,
}

fn dot_ordered(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

fn unit_vector(v: vec3<f32>) -> vec3<f32> {
    return v * (1.0 / sqrt(dot_ordered(v, v)));
}

fn shading_basis(n: vec3<f32>) -> ShadingBasis {
    let s = select(-1.0, 1.0, n.z > 0.0 || (n.z == 0.0 && bitcast<u32>(n.z) == 0u));
    let a = -1.0 / (s + n.z);
    let b = n.x * n.y * a;
    let t = vec3<f32>(1.0 + s * n.x * n.x * a, s * b, -s * n.x);
    let bt = vec3<f32>(b, s + n.y * n.y * a, -n.y);
    return ShadingBasis(t, bt, n);
}

fn to_local(f: ShadingBasis, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot_ordered(v, f.tangent), dot_ordered(v, f.bitangent), dot_ordered(v, f.normal));
}

fn to_world(f: ShadingBasis, v: vec3<f32>) -> vec3<f32> {
    return f.tangent * v.x + f.bitangent * v.y + f.normal * v.z;
}
