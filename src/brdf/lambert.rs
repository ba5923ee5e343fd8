//! The Lambertian BRDF `f = albedo / π`, and the warps that sample it: Shirley-Chiu's concentric
//! mapping of the square onto the disk and Malley's cosine-weighted hemisphere, each as a pbrt
//! triad (sample, pdf, invert).

use super::{Brdf, BrdfSample};
use glam::{Vec2, Vec3};
use std::f32::consts::{FRAC_1_PI, FRAC_PI_2, FRAC_PI_4};

/// Maps the unit square onto the unit disk with the concentric mapping, which keeps adjacent
/// regions adjacent and distorts areas little. With `(a, b) = 2u − 1`: if `|a| > |b|`,
/// `r = a, φ = (π/4)(b/a)`, else `r = b, φ = π/2 − (π/4)(a/b)`; the point is `r (cos φ, sin φ)`.
/// The map preserves area up to the factor π (uniform in, uniform out).
///
/// ## References
/// P. Shirley, K. Chiu, "A Low Distortion Map Between Disk and Square", Journal of Graphics
/// Tools 2(3), 1997.
#[inline]
pub fn sample_concentric_disk(u: Vec2) -> Vec2 {
    let a = 2.0 * u.x - 1.0;
    let b = 2.0 * u.y - 1.0;
    if a == 0.0 && b == 0.0 {
        return Vec2::ZERO;
    }
    let (r, phi) = if a.abs() > b.abs() {
        (a, FRAC_PI_4 * (b / a))
    } else {
        (b, FRAC_PI_2 - FRAC_PI_4 * (a / b))
    };
    let (sin_phi, cos_phi) = phi.sin_cos();
    Vec2::new(r * cos_phi, r * sin_phi)
}

/// The inverse of [`sample_concentric_disk`]: the point of the unit square that maps to the
/// disk point `p`. In the region `|x| ≥ |y|`, `a = sign(x)|p|` and `b = a (4/π) atan(y/x)`;
/// otherwise `b = sign(y)|p|` and `a = b (4/π) atan(x/y)`; then `u = (a, b)/2 + 1/2`.
#[inline]
pub fn invert_concentric_disk(p: Vec2) -> Vec2 {
    let r = p.length();
    if r == 0.0 {
        return Vec2::splat(0.5);
    }
    let (a, b) = if p.x.abs() >= p.y.abs() {
        let a = r.copysign(p.x);
        (a, a * (p.y / p.x).atan() / FRAC_PI_4)
    } else {
        let b = r.copysign(p.y);
        (b * (p.x / p.y).atan() / FRAC_PI_4, b)
    };
    Vec2::new(0.5 * (a + 1.0), 0.5 * (b + 1.0))
}

/// Draws a direction of the upper hemisphere with density `cos θ / π` by Malley's method: a
/// uniform point of the disk (concentric mapping) lifted onto the hemisphere,
/// `z = sqrt(1 − x² − y²)`.
#[inline]
pub fn sample_cosine_hemisphere(u: Vec2) -> Vec3 {
    let d = sample_concentric_disk(u);
    let z = (1.0 - d.length_squared()).max(0.0).sqrt();
    Vec3::new(d.x, d.y, z)
}

/// The density per unit solid angle of [`sample_cosine_hemisphere`]: `max(0, cos θ) / π`.
#[inline]
pub fn cosine_hemisphere_pdf(cos_theta: f32) -> f32 {
    cos_theta.max(0.0) * FRAC_1_PI
}

/// The inverse of [`sample_cosine_hemisphere`]: the point of the unit square that maps to the
/// upper-hemisphere direction `w` (its projection onto the disk, inverted).
#[inline]
pub fn invert_cosine_hemisphere(w: Vec3) -> Vec2 {
    invert_concentric_disk(Vec2::new(w.x, w.y))
}

/// The Lambertian (perfectly diffuse) BRDF `f = albedo / π`, sampled with the cosine-weighted
/// hemisphere so that `f cos θ / pdf = albedo` exactly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lambert {
    /// The directional-hemispherical reflectance per channel, in `[0, 1]` for an
    /// energy-conserving surface.
    pub albedo: Vec3,
}

impl Lambert {
    /// The Lambertian BRDF with reflectance `albedo`.
    #[inline]
    pub fn new(albedo: Vec3) -> Self {
        Lambert { albedo }
    }
}

impl Brdf for Lambert {
    #[inline]
    fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        if wo.z > 0.0 && wi.z > 0.0 {
            self.albedo * FRAC_1_PI
        } else {
            Vec3::ZERO
        }
    }

    #[inline]
    fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        if wo.z > 0.0 && wi.z > 0.0 {
            cosine_hemisphere_pdf(wi.z)
        } else {
            0.0
        }
    }

    #[inline]
    fn sample(&self, wo: Vec3, u: Vec2, _u_lobe: f32) -> Option<BrdfSample> {
        if wo.z <= 0.0 {
            return None;
        }
        let wi = sample_cosine_hemisphere(u);
        if wi.z <= 0.0 {
            return None;
        }
        Some(BrdfSample {
            wi,
            pdf: cosine_hemisphere_pdf(wi.z),
            f: self.albedo * FRAC_1_PI,
        })
    }
}
