//! Reflectance models (BRDFs) for direct lighting: the [`Brdf`] trait, its sample type, and the
//! models dynibl shades with.
//!
//! * [`basis`]: [`ShadingBasis`], the orthonormal basis that takes world directions into the
//!   local coordinates where the normal is +Z.
//! * [`lambert`]: the Lambertian BRDF with cosine-weighted hemisphere sampling, and the disk and
//!   hemisphere warps it uses.
//! * [`ggx`]: the Trowbridge-Reitz (GGX) microfacet distribution with Smith masking-shadowing,
//!   visible-normal sampling and the [`Ggx`] specular BRDF with Schlick's Fresnel.
//! * [`material`]: the glTF 2.0 metallic-roughness [`Material`] (with `KHR_materials_specular`),
//!   a diffuse plus specular mixture sampled one lobe at a time.
//!
//! ## Conventions
//! Every function here works in the local shading coordinates: the normal is +Z, so `cos θ = w.z`.
//! Both directions point away from the surface: `wo` towards the viewer, `wi` towards the light.
//! Both are unit vectors. A direction below the horizon (`w.z ≤ 0`) on either side makes
//! [`Brdf::eval`] and [`Brdf::pdf`] return 0, and [`Brdf::sample`] never returns one. Densities
//! are per unit solid angle. `eval` returns `f_r` itself, without the cosine factor.
//!
//! This module does no I/O and allocates nothing: every call runs per shadow ray.

pub mod basis;
pub mod ggx;
pub mod lambert;
pub mod material;

pub use basis::ShadingBasis;
pub use ggx::{Ggx, GgxDistribution, SmithForm};
pub use lambert::Lambert;
pub use material::Material;

use glam::{Vec2, Vec3};

/// One direction drawn by [`Brdf::sample`], with the values the caller needs for the estimator
/// `f · cos θi · L / pdf`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BrdfSample {
    /// The sampled direction towards the light, in the local frame, above the horizon.
    pub wi: Vec3,
    /// The density of `wi` per unit solid angle, equal to `pdf(wo, wi)`; always > 0.
    pub pdf: f32,
    /// The BRDF value `f_r(wo, wi)` (RGB, without the cosine), equal to `eval(wo, wi)`.
    pub f: Vec3,
}

/// A reflectance model in the local shading frame (normal = +Z).
///
/// Implementations keep `eval`, `pdf` and `sample` consistent: a sample's `pdf` and `f` are the
/// values `pdf` and `eval` return for its direction, and the directions `sample` draws are
/// distributed with density `pdf` (the density may integrate to less than 1 over the
/// hemisphere: the missing mass is the probability that `sample` returns `None`).
pub trait Brdf: Send + Sync {
    /// The BRDF `f_r(wo, wi)` per colour channel, without the cosine factor; 0 when either
    /// direction is below the horizon.
    fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3;

    /// The density per unit solid angle with which [`Brdf::sample`] draws `wi` given `wo`;
    /// 0 when either direction is below the horizon.
    fn pdf(&self, wo: Vec3, wi: Vec3) -> f32;

    /// Draws a direction `wi` given `wo` from two uniform numbers `u` (the direction) and one
    /// more, `u_lobe`, that picks the lobe in multi-lobe models (ignored by single-lobe ones).
    /// Returns `None` when `wo` is below the horizon or the drawn direction falls below it (or
    /// has zero density).
    fn sample(&self, wo: Vec3, u: Vec2, u_lobe: f32) -> Option<BrdfSample>;
}
