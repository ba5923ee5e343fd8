//! The structs shared between host and GPU, `#[repr(C)]` and `Pod`, each with its size and field
//! offsets asserted at compile time to match its WGSL twin (WGSL's storage layout: `vec3<f32>`
//! is 16-byte aligned, so every `[f32; 3]` here is followed by a 4-byte field).

use bytemuck::{Pod, Zeroable};
use core::mem::{offset_of, size_of};

/// One query of the random-number known-answer kernel (`shaders/rng_test.wgsl`, `RngQuery`):
/// draw `dimension` of the stream keyed by `key = (seed, frame, point, sample)`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct RngQuery {
    /// `(seed, frame, point, sample)`.
    pub key: [u32; 4],
    /// The draw to return.
    pub dimension: u32,
    /// Padding to the 16-byte alignment of the struct.
    pub _pad: [u32; 3],
}
const _: () = assert!(size_of::<RngQuery>() == 32);
const _: () = assert!(offset_of!(RngQuery, key) == 0);
const _: () = assert!(offset_of!(RngQuery, dimension) == 16);

/// The answer to an [`RngQuery`] (`RngAnswer` in WGSL): the 32 bits and the unit float.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct RngAnswer {
    /// `next_u32` at the query's dimension.
    pub bits: u32,
    /// `next_f32` at the query's dimension.
    pub unit: f32,
}
const _: () = assert!(size_of::<RngAnswer>() == 8);
const _: () = assert!(offset_of!(RngAnswer, bits) == 0);
const _: () = assert!(offset_of!(RngAnswer, unit) == 4);

/// Marks an empty child slot of a [`BvhChild`] (its `index`).
pub const EMPTY_CHILD: u32 = u32::MAX;

/// One child of a [`BvhNode`] (`BvhChild` in `shaders/bvh.wgsl`): its box, decoded from the
/// CWBVH's quantised planes, and either an inner node or a run of leaf triangles.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct BvhChild {
    /// The box's low corner.
    pub lo: [f32; 3],
    /// 0 for an inner node (or an empty slot), else the number of leaf triangles.
    pub count: u32,
    /// The box's high corner.
    pub hi: [f32; 3],
    /// The inner node's index, the first leaf triangle's, or [`EMPTY_CHILD`].
    pub index: u32,
}
const _: () = assert!(size_of::<BvhChild>() == 32);
const _: () = assert!(offset_of!(BvhChild, lo) == 0);
const _: () = assert!(offset_of!(BvhChild, count) == 12);
const _: () = assert!(offset_of!(BvhChild, hi) == 16);
const _: () = assert!(offset_of!(BvhChild, index) == 28);

/// An 8-wide BVH node (`BvhNode` in WGSL).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct BvhNode {
    /// The children; empty slots have `index == EMPTY_CHILD`.
    pub children: [BvhChild; 8],
}
const _: () = assert!(size_of::<BvhNode>() == 256);
const _: () = assert!(offset_of!(BvhNode, children) == 0);

/// A triangle in BVH leaf order (`LeafTriangle` in WGSL).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct LeafTriangle {
    /// Vertex 0.
    pub v0: [f32; 3],
    /// The triangle's index in the mesh.
    pub mesh_index: u32,
    /// Vertex 1.
    pub v1: [f32; 3],
    /// Padding.
    pub _pad1: u32,
    /// Vertex 2.
    pub v2: [f32; 3],
    /// Padding.
    pub _pad2: u32,
}
const _: () = assert!(size_of::<LeafTriangle>() == 48);
const _: () = assert!(offset_of!(LeafTriangle, v0) == 0);
const _: () = assert!(offset_of!(LeafTriangle, mesh_index) == 12);
const _: () = assert!(offset_of!(LeafTriangle, v1) == 16);
const _: () = assert!(offset_of!(LeafTriangle, v2) == 32);

/// What a hit record needs of a triangle, in mesh order (`TriangleAttributes` in
/// `shaders/primary.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct TriangleAttributes {
    /// Vertex 0.
    pub p0: [f32; 3],
    /// The material index.
    pub material: u32,
    /// Vertex 1.
    pub p1: [f32; 3],
    /// Padding.
    pub _pad1: u32,
    /// Vertex 2.
    pub p2: [f32; 3],
    /// Padding.
    pub _pad2: u32,
    /// The unit geometric normal (`TriangleMesh::geometric_normal`).
    pub geometric_normal: [f32; 3],
    /// Padding.
    pub _pad3: u32,
    /// Shading normal at vertex 0.
    pub n0: [f32; 3],
    /// Padding.
    pub _pad4: u32,
    /// Shading normal at vertex 1.
    pub n1: [f32; 3],
    /// Padding.
    pub _pad5: u32,
    /// Shading normal at vertex 2.
    pub n2: [f32; 3],
    /// Padding.
    pub _pad6: u32,
    /// Texture coordinates at vertex 0.
    pub uv0: [f32; 2],
    /// Texture coordinates at vertex 1.
    pub uv1: [f32; 2],
    /// Texture coordinates at vertex 2.
    pub uv2: [f32; 2],
    /// Padding to the struct's 16-byte alignment.
    pub _pad7: [u32; 2],
}
const _: () = assert!(size_of::<TriangleAttributes>() == 144);
const _: () = assert!(offset_of!(TriangleAttributes, material) == 12);
const _: () = assert!(offset_of!(TriangleAttributes, p1) == 16);
const _: () = assert!(offset_of!(TriangleAttributes, p2) == 32);
const _: () = assert!(offset_of!(TriangleAttributes, geometric_normal) == 48);
const _: () = assert!(offset_of!(TriangleAttributes, n0) == 64);
const _: () = assert!(offset_of!(TriangleAttributes, n1) == 80);
const _: () = assert!(offset_of!(TriangleAttributes, n2) == 96);
const _: () = assert!(offset_of!(TriangleAttributes, uv0) == 112);
const _: () = assert!(offset_of!(TriangleAttributes, uv1) == 120);
const _: () = assert!(offset_of!(TriangleAttributes, uv2) == 128);

/// A scene material (`Material` in `shaders/primary.wgsl`), its texture as a run of texels.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuMaterial {
    /// The base-colour factor.
    pub base_color: [f32; 3],
    /// glTF metallic factor.
    pub metallic: f32,
    /// `KHR_materials_specular` colour.
    pub specular_color: [f32; 3],
    /// glTF roughness factor.
    pub roughness: f32,
    /// `KHR_materials_specular` factor.
    pub specular_factor: f32,
    /// The first texel of the base-colour texture.
    pub texture_offset: u32,
    /// The texture's width, 0 for no texture.
    pub texture_width: u32,
    /// The texture's height.
    pub texture_height: u32,
}
const _: () = assert!(size_of::<GpuMaterial>() == 48);
const _: () = assert!(offset_of!(GpuMaterial, metallic) == 12);
const _: () = assert!(offset_of!(GpuMaterial, specular_color) == 16);
const _: () = assert!(offset_of!(GpuMaterial, roughness) == 28);
const _: () = assert!(offset_of!(GpuMaterial, specular_factor) == 32);
const _: () = assert!(offset_of!(GpuMaterial, texture_offset) == 36);
const _: () = assert!(offset_of!(GpuMaterial, texture_width) == 40);
const _: () = assert!(offset_of!(GpuMaterial, texture_height) == 44);

/// A camera ray (`CameraRay` in WGSL), generated on the host by `Camera::ray` so the GPU traces
/// exactly the CPU's rays.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct CameraRay {
    /// The ray's origin.
    pub origin: [f32; 3],
    /// Padding.
    pub _pad0: u32,
    /// The unit direction.
    pub dir: [f32; 3],
    /// Padding.
    pub _pad1: u32,
}
const _: () = assert!(size_of::<CameraRay>() == 32);
const _: () = assert!(offset_of!(CameraRay, dir) == 16);

/// A count and padding: the parameters of the primary-hit kernel (`PrimaryParams`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct CountParams {
    /// How many threads do work.
    pub count: u32,
    /// Padding to 16 bytes (uniform buffers).
    pub _pad: [u32; 3],
}
const _: () = assert!(size_of::<CountParams>() == 16);
const _: () = assert!(offset_of!(CountParams, count) == 0);

/// [`GpuPoint::kind`] of a camera ray that escaped.
pub const POINT_BACKGROUND: u32 = 0;
/// [`GpuPoint::kind`] of a surface point.
pub const POINT_SURFACE: u32 = 1;

/// A shading point (`GpuPoint` in `shaders/points.wgsl`): what `ShadingPoint` holds on the CPU.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuPoint {
    /// Surfaces: the shadow-ray origin; background: the camera ray's direction.
    pub origin: [f32; 3],
    /// [`POINT_BACKGROUND`] or [`POINT_SURFACE`].
    pub kind: u32,
    /// The geometric normal, facing the viewer.
    pub geometric_normal: [f32; 3],
    /// The material index of the triangle hit.
    pub material: u32,
    /// The shading frame's tangent.
    pub tangent: [f32; 3],
    /// Padding.
    pub _pad0: u32,
    /// The shading frame's bitangent.
    pub bitangent: [f32; 3],
    /// Padding.
    pub _pad1: u32,
    /// The shading normal.
    pub normal: [f32; 3],
    /// Padding.
    pub _pad2: u32,
    /// Towards the viewer, in the shading frame.
    pub wo: [f32; 3],
    /// Padding.
    pub _pad3: u32,
    /// The base colour, texture applied.
    pub base_color: [f32; 3],
    /// Metallic factor.
    pub metallic: f32,
    /// Specular colour.
    pub specular_color: [f32; 3],
    /// Roughness.
    pub roughness: f32,
    /// Specular factor.
    pub specular_factor: f32,
    /// Padding to the struct's 16-byte alignment.
    pub _pad4: [u32; 3],
}
const _: () = assert!(size_of::<GpuPoint>() == 144);
const _: () = assert!(offset_of!(GpuPoint, kind) == 12);
const _: () = assert!(offset_of!(GpuPoint, geometric_normal) == 16);
const _: () = assert!(offset_of!(GpuPoint, material) == 28);
const _: () = assert!(offset_of!(GpuPoint, tangent) == 32);
const _: () = assert!(offset_of!(GpuPoint, bitangent) == 48);
const _: () = assert!(offset_of!(GpuPoint, normal) == 64);
const _: () = assert!(offset_of!(GpuPoint, wo) == 80);
const _: () = assert!(offset_of!(GpuPoint, base_color) == 96);
const _: () = assert!(offset_of!(GpuPoint, metallic) == 108);
const _: () = assert!(offset_of!(GpuPoint, specular_color) == 112);
const _: () = assert!(offset_of!(GpuPoint, roughness) == 124);
const _: () = assert!(offset_of!(GpuPoint, specular_factor) == 128);

/// An environment distribution's parameters (`EnvParams` in `shaders/env.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct EnvParams {
    /// The distribution's width.
    pub width: u32,
    /// The distribution's height.
    pub height: u32,
    /// The rendered environment's width.
    pub env_width: u32,
    /// The rendered environment's height.
    pub env_height: u32,
    /// Where the conditional CDFs start in the tables (the marginal CDF is first).
    pub conditional_offset: u32,
    /// Where the `cos θ` bounds start in the tables.
    pub cos_offset: u32,
    /// 1 when the pdf is the constant `inv_weight_sum`.
    pub uniform_weights: u32,
    /// 1 when distribution and environment have the same resolution.
    pub same_resolution: u32,
    /// Subtracted from luminance before normalising (MIS compensation), else 0.
    pub luminance_offset: f32,
    /// The reciprocal of the weights' sum.
    pub inv_weight_sum: f32,
    /// See `SamplingTables::margin_frac_u`.
    pub margin_frac_u: f32,
    /// See `SamplingTables::edge_margin_cos`.
    pub edge_margin_cos: f32,
}
const _: () = assert!(size_of::<EnvParams>() == 48);
const _: () = assert!(offset_of!(EnvParams, conditional_offset) == 16);
const _: () = assert!(offset_of!(EnvParams, same_resolution) == 28);
const _: () = assert!(offset_of!(EnvParams, luminance_offset) == 32);
const _: () = assert!(offset_of!(EnvParams, edge_margin_cos) == 44);

/// [`MisParams::bir_source`]: candidates from the environment distribution.
pub const BIR_FROM_ENV: u32 = 0;
/// [`MisParams::bir_source`]: candidates from the BRDF.
pub const BIR_FROM_BRDF: u32 = 1;
/// [`MisParams::bir_source`]: candidates from the mixture ½ p_env + ½ p_brdf.
pub const BIR_FROM_BOTH: u32 = 2;

/// [`MisParams::sampler`]: every sample its own random numbers.
pub const SAMPLER_INDEPENDENT: u32 = 0;
/// [`MisParams::sampler`]: the pixel's Owen-scrambled Sobol' nets.
pub const SAMPLER_SOBOL: u32 = 1;

/// The parameters of the per-frame estimator kernel (`MisParams` in `shaders/mis.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct MisParams {
    /// Shading points.
    pub point_count: u32,
    /// The seed of the random numbers.
    pub seed: u32,
    /// The frame's position in the sequence.
    pub position: u32,
    /// Samples from the environment per point.
    pub n_env: u32,
    /// Samples from the BRDF per point.
    pub n_brdf: u32,
    /// BIR: candidates per point (`M`; the `N` resampled are `n_env + n_brdf`).
    pub candidates: u32,
    /// BIR: where candidates come from: [`BIR_FROM_ENV`], [`BIR_FROM_BRDF`] or [`BIR_FROM_BOTH`].
    pub bir_source: u32,
    /// The index among all the image's points of the tile's first point (`point_count` is the
    /// tile's): the random numbers are keyed by the image's index, so tiles change nothing.
    pub first_point: u32,
    /// The environment distribution.
    pub env: EnvParams,
    /// Where the per-frame methods' uniforms come from: [`SAMPLER_INDEPENDENT`] or
    /// [`SAMPLER_SOBOL`] (each technique's samples at a pixel's points one scrambled net).
    pub sampler: u32,
    /// Shading points per pixel (the nets are the pixels').
    pub per_pixel: u32,
    /// Padding to the struct's 16-byte alignment.
    pub _pad0: u32,
    /// Padding to the struct's 16-byte alignment.
    pub _pad1: u32,
}
const _: () = assert!(size_of::<MisParams>() == 96);
const _: () = assert!(offset_of!(MisParams, sampler) == 80);
const _: () = assert!(offset_of!(MisParams, n_env) == 12);
const _: () = assert!(offset_of!(MisParams, n_brdf) == 16);
const _: () = assert!(offset_of!(MisParams, candidates) == 20);
const _: () = assert!(offset_of!(MisParams, bir_source) == 24);
const _: () = assert!(offset_of!(MisParams, first_point) == 28);
const _: () = assert!(offset_of!(MisParams, env) == 32);

/// One shading point's estimate (`PointResult` in WGSL).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct PointResult {
    /// The estimate of reflected radiance.
    pub radiance: [f32; 3],
    /// Shadow rays traced.
    pub shadow_rays: u32,
    /// Integrand evaluations.
    pub shading_samples: u32,
    /// Padding.
    pub _pad: [u32; 3],
}
const _: () = assert!(size_of::<PointResult>() == 32);
const _: () = assert!(offset_of!(PointResult, shadow_rays) == 12);
const _: () = assert!(offset_of!(PointResult, shading_samples) == 16);

/// [`SampleRecord::status`]: the technique gave no direction.
pub const SAMPLE_NONE: u32 = 0;
/// [`SampleRecord::status`]: a direction whose shadow ray reaches the environment.
pub const SAMPLE_VISIBLE: u32 = 2;
/// [`SampleRecord::status`]: a direction whose shadow ray is blocked (or below the geometric
/// horizon).
pub const SAMPLE_BLOCKED: u32 = 3;

/// One sample as the estimator kernel draws it (`SampleRecord` in WGSL), for parity tests.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct SampleRecord {
    /// The world direction.
    pub wi: [f32; 3],
    /// [`SAMPLE_NONE`], [`SAMPLE_VISIBLE`] or [`SAMPLE_BLOCKED`].
    pub status: u32,
    /// The BRDF value (no cosine); 0 below the shading horizon.
    pub f: [f32; 3],
    /// The environment distribution's solid-angle pdf.
    pub pdf_env: f32,
    /// The environment's radiance.
    pub radiance: [f32; 3],
    /// The BRDF's solid-angle pdf (0 when the estimator has no BRDF samples and the sample
    /// came from the environment).
    pub pdf_brdf: f32,
}
const _: () = assert!(size_of::<SampleRecord>() == 48);
const _: () = assert!(offset_of!(SampleRecord, status) == 12);
const _: () = assert!(offset_of!(SampleRecord, f) == 16);
const _: () = assert!(offset_of!(SampleRecord, pdf_env) == 28);
const _: () = assert!(offset_of!(SampleRecord, radiance) == 32);
const _: () = assert!(offset_of!(SampleRecord, pdf_brdf) == 44);

/// The parameters of the particle filter's kernel (`PfParams` in `shaders/pf.wgsl`): the
/// frame's distribution, the filter's options, and where the frame's shared tables sit in the
/// kernel's `tables` and `words` buffers.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct PfParams {
    /// The frame's environment distribution.
    pub env: EnvParams,
    /// Shading points.
    pub point_count: u32,
    /// The seed.
    pub seed: u32,
    /// The frame's position in the sequence.
    pub position: u32,
    /// Particles per point, `N`.
    pub n: u32,
    /// BIR candidates at initialisation, `M`.
    pub candidates: u32,
    /// 1 when every point initialises (no previous frame).
    pub initialise: u32,
    /// 1 when the bright texels are apart.
    pub split: u32,
    /// 1 when the previous frame had this frame's size.
    pub same_size: u32,
    /// Rounds of moves, `K`.
    pub moves: u32,
    /// The resampling scheme: 0 systematic, 1 stratified, 2 residual.
    pub resampling: u32,
    /// Shadow rays towards the bright texels.
    pub bright_rays: u32,
    /// The normaliser's residual samples.
    pub residual_samples: u32,
    /// The `frame` key of the residual samples.
    pub residual_frame: u32,
    /// 1 when the distribution is MIS-compensated.
    pub compensated: u32,
    /// The normaliser's shared directions in each lattice set, bright texels' first.
    pub shared_count: u32,
    /// The bright texels.
    pub bright_count: u32,
    /// 1 when the rest of the map carries no light.
    pub rest_empty: u32,
    /// Offset of the rest distribution's marginal CDF in `tables`.
    pub rest_marginal: u32,
    /// Offset of its conditional CDFs.
    pub rest_conditional: u32,
    /// Offset of its density per texel.
    pub rest_pdf: u32,
    /// Offset of the per-row `1 / (W H Ω_j)`.
    pub pdf_scale: u32,
    /// Offset of the bright texels' masses.
    pub bright_masses: u32,
    /// Offset of the previous frame's bright mask in `words` (the current one is at 0).
    pub previous_mask: u32,
    /// Offset of the bright texels' indices in `words`.
    pub bright_texels: u32,
    /// The previous frame's width.
    pub previous_width: u32,
    /// The previous frame's height.
    pub previous_height: u32,
    /// 1 when the previous frame took its bright texels apart.
    pub previous_split: u32,
    /// 1 when the last frame's residual is carried over.
    pub carry: u32,
    /// The share of the particles that move in a round.
    pub move_fraction: f32,
    /// The random walk's probability among the kernels.
    pub p_walk: f32,
    /// The environment kernel's probability.
    pub p_env: f32,
    /// The BRDF kernel's probability.
    pub p_brdf: f32,
    /// The random walk's target acceptance rate.
    pub target_acceptance: f32,
    /// Resample when `ESS < τ N`.
    pub ess_threshold: f32,
    /// Births per particle.
    pub birth_fraction: f32,
    /// `α_t` of the carried residual.
    pub carry_alpha: f32,
    /// The bright texels' luminance mass.
    pub bright_mass: f32,
    /// The tile's first point's index in the image (the random numbers' point key).
    pub first_point: u32,
    /// The tile's first point's index in its buffer of shading points.
    pub point_offset: u32,
    /// The shared directions that stand for the bright texels (the first of the shared
    /// directions; `bright_count` or fewer).
    pub bright_directions: u32,
    /// The side in texels of the rest distribution's blocks
    /// ([`crate::estimator::particle_filter::normaliser::rest_block`]).
    pub rest_block: u32,
    /// 1: births are drawn also from where the map gained light
    /// ([`crate::estimator::particle_filter::normaliser::Appearing`]).
    pub appearing: u32,
    /// Offset in `tables` of that distribution's marginal CDF (over the rest's block rows).
    pub appearing_marginal: u32,
    /// Offset in `tables` of its conditional CDFs (one per block row).
    pub appearing_conditional: u32,
    /// Offset in `tables` of its density in solid angle per block.
    pub appearing_density: u32,
    /// The normaliser's lattice sets `S` (each of `shared_count` directions).
    pub lattice_sets: u32,
    /// The seed, which picks a point's lattice set
    /// ([`crate::estimator::particle_filter::normaliser::lattice_set`]).
    pub lattice_seed: u32,
    /// Padding to WGSL's 16-byte struct alignment.
    pub _pad: u32,
}
const _: () = assert!(size_of::<PfParams>() == 240);
const _: () = assert!(offset_of!(PfParams, point_count) == 48);
const _: () = assert!(offset_of!(PfParams, carry) == 156);
const _: () = assert!(offset_of!(PfParams, move_fraction) == 160);
const _: () = assert!(offset_of!(PfParams, bright_mass) == 192);
const _: () = assert!(offset_of!(PfParams, bright_directions) == 204);
const _: () = assert!(offset_of!(PfParams, rest_block) == 208);
const _: () = assert!(offset_of!(PfParams, appearing_density) == 224);

/// [`GpuParticle::texel_visibility`]'s top two bits: visibility not traced yet.
pub const VISIBILITY_UNKNOWN: u32 = 0;
/// The environment is visible along the particle.
pub const VISIBILITY_VISIBLE: u32 = 1;
/// The particle's direction is blocked.
pub const VISIBILITY_BLOCKED: u32 = 2;

/// One direction particle on the device (`Particle` in `shaders/pf.wgsl`, the twin of
/// `particle_filter::Particle`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuParticle {
    /// The direction.
    pub wi: [f32; 3],
    /// The log-weight (a large negative number for none).
    pub log_weight: f32,
    /// `f_r cos θ`.
    pub f_cos: [f32; 3],
    /// `γ_t` at the particle.
    pub target: f32,
    /// `f_r cos θ · L_t`.
    pub unshadowed: [f32; 3],
    /// The texel in the low 30 bits, the visibility (`VISIBILITY_*`) in the top two.
    pub texel_visibility: u32,
}
const _: () = assert!(size_of::<GpuParticle>() == 48);
const _: () = assert!(offset_of!(GpuParticle, log_weight) == 12);
const _: () = assert!(offset_of!(GpuParticle, target) == 28);
const _: () = assert!(offset_of!(GpuParticle, texel_visibility) == 44);

/// A shading point's filter state besides its particles (`PointState` in `shaders/pf.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuPointState {
    /// The normaliser's carried residual `R̂_{t−1}`.
    pub residual: [f32; 3],
    /// `lum(Ẑ)` of the last frame.
    pub z: f32,
    /// The random walk's half-angle, radians.
    pub walk_angle: f32,
    /// The share of the last frame's mass that had appeared.
    pub appearing_share: f32,
    /// Padding.
    pub _pad: [u32; 2],
}
const _: () = assert!(size_of::<GpuPointState>() == 32);
const _: () = assert!(offset_of!(GpuPointState, z) == 12);
const _: () = assert!(offset_of!(GpuPointState, walk_angle) == 16);
