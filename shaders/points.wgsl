// A shading point as the estimator kernels read it (`layout::GpuPoint`): what
// `estimator::shading::ShadingPoint` holds on the CPU, textures already applied.

struct GpuPoint {
    // Surfaces: the shadow-ray origin. Background: the camera ray's direction.
    origin: vec3<f32>,
    // 0 background, 1 surface.
    kind: u32,
    geometric_normal: vec3<f32>,
    material: u32,
    tangent: vec3<f32>,
    _pad0: u32,
    bitangent: vec3<f32>,
    _pad1: u32,
    normal: vec3<f32>,
    _pad2: u32,
    wo: vec3<f32>,
    _pad3: u32,
    base_color: vec3<f32>,
    metallic: f32,
    specular_color: vec3<f32>,
    roughness: f32,
    specular_factor: f32,
    _pad4: u32,
    _pad5: u32,
    _pad6: u32,
}

const POINT_BACKGROUND: u32 = 0u;
const POINT_SURFACE: u32 = 1u;
