//! The Trowbridge-Reitz (GGX) microfacet model: the isotropic normal distribution, Smith
//! masking-shadowing (separable or height-correlated), sampling of the distribution of visible
//! normals with its exact density, Schlick's Fresnel, and the [`Ggx`] specular BRDF built from
//! them.
//!
//! All formulas are written with `s(w) = sqrt(w.z² + α² (w.x² + w.y²))`, which for a unit `w`
//! above the horizon equals `w.z sqrt(1 + α² tan² θ)`; this keeps them finite and accurate at
//! grazing angles, where `tan θ` is not.

use super::{Brdf, BrdfSample};
use glam::{Vec2, Vec3};
use std::f32::consts::{FRAC_1_PI, PI};

/// The smallest GGX `α` used. `α = roughness²` is clamped to at least this so that the normal
/// distribution `D`, whose peak is `1 / (π α²)`, stays finite in `f32` (peak ≈ 3.2·10⁵) and a
/// "perfect mirror" still has a density that `pdf` can report. Roughness below
/// `sqrt(MIN_ALPHA) ≈ 0.032` therefore all behave alike.
pub const MIN_ALPHA: f32 = 1e-3;

/// Which Smith masking-shadowing function `G₂(wo, wi)` the BRDF uses. Both share the masking
/// term `G₁(w) = 1 / (1 + Λ(w))` with `Λ(w) = (sqrt(1 + α² tan² θ) − 1) / 2`.
///
/// ## References
/// E. Heitz, "Understanding the Masking-Shadowing Function in Microfacet-Based BRDFs", JCGT 3(2),
/// 2014.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SmithForm {
    /// `G₂ = G₁(wo) G₁(wi)`: masking and shadowing independent, as in Mitsuba 3. Loses more
    /// energy at high roughness than the height-correlated form.
    #[default]
    Separable,
    /// `G₂ = 1 / (1 + Λ(wo) + Λ(wi))`: masking and shadowing correlated through microfacet
    /// height, the form the glTF 2.0 specification and most real-time renderers use.
    HeightCorrelated,
}

/// The isotropic Trowbridge-Reitz (GGX) distribution of microfacet normals with roughness `α`,
/// together with its Smith masking-shadowing and its visible-normal sampler.
///
/// `D(h) = α² / (π ((h.x² + h.y²) + α² h.z²)²)` for unit `h` with `h.z > 0` (the usual
/// `α² / (π cos⁴θ (α² + tan²θ)²)`, rewritten without tangents), normalised so that
/// `∫ D(h) cos θh dωh = 1`.
///
/// ## References
/// * T. S. Trowbridge, K. P. Reitz, "Average irregularity representation of a rough surface for
///   ray reflection", JOSA 65(5), 1975.
/// * B. Walter, S. Marschner, H. Li, K. Torrance, "Microfacet Models for Refraction through
///   Rough Surfaces", EGSR 2007.
/// * E. Heitz, "Sampling the GGX Distribution of Visible Normals", JCGT 7(4), 2018.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GgxDistribution {
    alpha: f32,
    smith: SmithForm,
}

/// Everything the microfacet BRDF needs for one pair `(wo, wi)`, computed once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MicrofacetEval {
    /// The half vector `h = (wo + wi) / |wo + wi|`.
    pub h: Vec3,
    /// `wi·h` (equal to `wo·h`; their mean, so that the value is exactly symmetric), in `[0, 1]`,
    /// the cosine Schlick's Fresnel is evaluated at.
    pub cos_theta_h: f32,
    /// The BRDF with unit Fresnel, `D(h) G₂(wo, wi) / (4 cos θo cos θi)`.
    pub f_unit_fresnel: f32,
    /// The density per unit solid angle of `wi` under visible-normal sampling,
    /// `D_wo(h) / (4 |wo·h|)`.
    pub pdf_wi: f32,
}

impl GgxDistribution {
    /// The distribution with `α = max(roughness², MIN_ALPHA)` (perceptual roughness as in glTF;
    /// a NaN roughness gives `MIN_ALPHA`).
    #[inline]
    pub fn from_roughness(roughness: f32, smith: SmithForm) -> Self {
        Self::from_alpha(roughness * roughness, smith)
    }

    /// The distribution with `α = max(alpha, MIN_ALPHA)` (a NaN alpha gives `MIN_ALPHA`).
    #[inline]
    pub fn from_alpha(alpha: f32, smith: SmithForm) -> Self {
        GgxDistribution {
            alpha: alpha.max(MIN_ALPHA),
            smith,
        }
    }

    /// The roughness `α` in use (after clamping).
    #[inline]
    pub fn alpha(&self) -> f32 {
        self.alpha
    }

    /// The masking-shadowing form in use.
    #[inline]
    pub fn smith(&self) -> SmithForm {
        self.smith
    }

    /// `s(w) = sqrt(w.z² + α² (w.x² + w.y²)) = w.z sqrt(1 + α² tan² θ)` for unit `w`.
    #[inline]
    fn s(&self, w: Vec3) -> f32 {
        let a2 = self.alpha * self.alpha;
        (w.z * w.z + a2 * (w.x * w.x + w.y * w.y)).sqrt()
    }

    /// The normal distribution `D(h) = α² / (π ((h.x² + h.y²) + α² h.z²)²)` per unit solid
    /// angle of microfacet normals, for a unit `h`; 0 when `h.z ≤ 0`.
    #[inline]
    pub fn d(&self, h: Vec3) -> f32 {
        if h.z <= 0.0 {
            return 0.0;
        }
        let a2 = self.alpha * self.alpha;
        let t = h.x * h.x + h.y * h.y + a2 * h.z * h.z;
        a2 * FRAC_1_PI / (t * t)
    }

    /// Smith's `Λ(w) = (sqrt(1 + α² tan² θ) − 1) / 2 = (s(w) / w.z − 1) / 2` for a unit `w`
    /// above the horizon; infinite at or below it.
    #[inline]
    pub fn lambda(&self, w: Vec3) -> f32 {
        if w.z <= 0.0 {
            return f32::INFINITY;
        }
        0.5 * (self.s(w) / w.z - 1.0)
    }

    /// The masking function `G₁(w) = 1 / (1 + Λ(w)) = 2 w.z / (w.z + s(w))`; 0 below the
    /// horizon.
    #[inline]
    pub fn g1(&self, w: Vec3) -> f32 {
        if w.z <= 0.0 {
            return 0.0;
        }
        2.0 * w.z / (w.z + self.s(w))
    }

    /// The masking-shadowing function `G₂(wo, wi)` of [`Self::smith`]: separable
    /// `G₁(wo) G₁(wi)`, or height-correlated
    /// `1 / (1 + Λ(wo) + Λ(wi)) = 2 zo zi / (s(wo) zi + s(wi) zo)`; 0 if either is below the
    /// horizon.
    #[inline]
    pub fn g2(&self, wo: Vec3, wi: Vec3) -> f32 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return 0.0;
        }
        match self.smith {
            SmithForm::Separable => self.g1(wo) * self.g1(wi),
            SmithForm::HeightCorrelated => {
                2.0 * wo.z * wi.z / (self.s(wo) * wi.z + self.s(wi) * wo.z)
            }
        }
    }

    /// The density of visible normals seen from `wo`,
    /// `D_wo(h) = G₁(wo) max(0, wo·h) D(h) / wo.z`, per unit solid angle of `h`.
    #[inline]
    pub fn visible_normal_pdf(&self, wo: Vec3, h: Vec3) -> f32 {
        if wo.z <= 0.0 {
            return 0.0;
        }
        self.g1(wo) * wo.dot(h).max(0.0) * self.d(h) / wo.z
    }

    /// Draws a microfacet normal `h` with density [`Self::visible_normal_pdf`] from two uniform
    /// numbers (Heitz 2018): stretch `wo` to the configuration `α = 1`, sample the projected
    /// hemisphere as seen from it (a uniform disk point whose second coordinate is blended
    /// towards the visible half-disk by `(1 + Vh.z)/2`), lift it to the hemisphere and unstretch.
    /// `wo` must be above the horizon.
    ///
    /// ## References
    /// E. Heitz, "Sampling the GGX Distribution of Visible Normals", JCGT 7(4), 2018.
    #[inline]
    pub fn sample_visible_normal(&self, wo: Vec3, u: Vec2) -> Vec3 {
        let a = self.alpha;
        // The view direction in the hemisphere configuration (α = 1).
        let vh = Vec3::new(a * wo.x, a * wo.y, wo.z).normalize();
        // An orthonormal basis (t1, t2, vh); t1 is horizontal.
        let len_sq = vh.x * vh.x + vh.y * vh.y;
        let t1 = if len_sq > 0.0 {
            Vec3::new(-vh.y, vh.x, 0.0) / len_sq.sqrt()
        } else {
            Vec3::X
        };
        let t2 = vh.cross(t1);
        // A uniform point of the unit disk in polar form, its second coordinate warped so that
        // the disk becomes the projection of the visible hemisphere.
        let r = u.x.sqrt();
        let (sin_phi, cos_phi) = (2.0 * PI * u.y).sin_cos();
        let p1 = r * cos_phi;
        let p2 = r * sin_phi;
        let blend = 0.5 * (1.0 + vh.z);
        let p2 = (1.0 - blend) * (1.0 - p1 * p1).max(0.0).sqrt() + blend * p2;
        // Lift onto the hemisphere around vh.
        let nh = t1 * p1 + t2 * p2 + vh * (1.0 - p1 * p1 - p2 * p2).max(0.0).sqrt();
        // Back to the ellipsoid configuration: normals transform with the inverse stretch.
        Vec3::new(a * nh.x, a * nh.y, nh.z.max(0.0)).normalize()
    }

    /// The BRDF with unit Fresnel and the visible-normal sampling density of `wi`, for unit
    /// `wo` and `wi`; `None` when either is below the horizon or they are opposite.
    ///
    /// With `zo = wo.z`, `zi = wi.z`, `so = s(wo)`, `si = s(wi)`:
    /// `f = D G₂ / (4 zo zi)`, which is `D / ((zo + so)(zi + si))` for the separable form and
    /// `D / (2 (so zi + si zo))` for the height-correlated one; and
    /// `pdf = D_wo(h) / (4 |wo·h|) = G₁(wo) D(h) / (4 zo) = D / (2 (zo + so))`.
    /// Both are exactly symmetric in floating point under `wo ↔ wi` (for `f`).
    #[inline]
    pub fn eval_reflection(&self, wo: Vec3, wi: Vec3) -> Option<MicrofacetEval> {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return None;
        }
        let sum = wo + wi;
        let len_sq = sum.length_squared();
        if len_sq <= 0.0 {
            return None;
        }
        let h = sum / len_sq.sqrt();
        let d = self.d(h);
        let (so, si) = (self.s(wo), self.s(wi));
        let f_unit_fresnel = match self.smith {
            SmithForm::Separable => d / ((wo.z + so) * (wi.z + si)),
            SmithForm::HeightCorrelated => d / (2.0 * (so * wi.z + si * wo.z)),
        };
        let pdf_wi = d / (2.0 * (wo.z + so));
        let cos_theta_h = (0.5 * (wo.dot(h) + wi.dot(h))).clamp(0.0, 1.0);
        Some(MicrofacetEval {
            h,
            cos_theta_h,
            f_unit_fresnel,
            pdf_wi,
        })
    }

    /// Draws `wi` by reflecting `wo` about a visible normal: `wi = 2 (wo·h) h − wo`. `None` when
    /// `wo` or the reflected direction is below the horizon.
    #[inline]
    pub fn sample_reflection(&self, wo: Vec3, u: Vec2) -> Option<Vec3> {
        if wo.z <= 0.0 {
            return None;
        }
        let h = self.sample_visible_normal(wo, u);
        let wi = 2.0 * wo.dot(h) * h - wo;
        (wi.z > 0.0).then_some(wi)
    }
}

/// Schlick's approximation of Fresnel reflectance, `F = F0 + (1 − F0)(1 − cos θ)⁵` per channel,
/// with `cos θ` clamped to `[0, 1]`.
///
/// ## References
/// C. Schlick, "An Inexpensive BRDF Model for Physically-based Rendering", Computer Graphics
/// Forum 13(3), 1994.
#[inline]
pub fn fresnel_schlick(f0: Vec3, cos_theta: f32) -> Vec3 {
    let m = 1.0 - cos_theta.clamp(0.0, 1.0);
    let m2 = m * m;
    let m5 = m2 * m2 * m;
    f0 + (Vec3::ONE - f0) * m5
}

/// The GGX specular BRDF with Schlick's Fresnel,
/// `f = F(F0, wi·h) D(h) G₂(wo, wi) / (4 cos θo cos θi)`, sampled by visible normals.
///
/// ## References
/// * B. Walter, S. Marschner, H. Li, K. Torrance, "Microfacet Models for Refraction through
///   Rough Surfaces", EGSR 2007.
/// * E. Heitz, "Sampling the GGX Distribution of Visible Normals", JCGT 7(4), 2018.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ggx {
    /// The microfacet distribution and masking-shadowing.
    pub distribution: GgxDistribution,
    /// Reflectance at normal incidence per channel.
    pub f0: Vec3,
}

impl Ggx {
    /// The GGX BRDF with `α = max(roughness², MIN_ALPHA)`, reflectance `f0` at normal incidence
    /// and separable Smith masking-shadowing.
    #[inline]
    pub fn new(roughness: f32, f0: Vec3) -> Self {
        Ggx {
            distribution: GgxDistribution::from_roughness(roughness, SmithForm::Separable),
            f0,
        }
    }

    /// The same BRDF with masking-shadowing form `smith`.
    #[inline]
    #[must_use]
    pub fn with_smith(mut self, smith: SmithForm) -> Self {
        self.distribution.smith = smith;
        self
    }

    #[inline]
    fn eval_pdf(&self, wo: Vec3, wi: Vec3) -> Option<(Vec3, f32)> {
        let m = self.distribution.eval_reflection(wo, wi)?;
        Some((
            fresnel_schlick(self.f0, m.cos_theta_h) * m.f_unit_fresnel,
            m.pdf_wi,
        ))
    }
}

impl Brdf for Ggx {
    #[inline]
    fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        self.eval_pdf(wo, wi).map_or(Vec3::ZERO, |(f, _)| f)
    }

    #[inline]
    fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        self.distribution
            .eval_reflection(wo, wi)
            .map_or(0.0, |m| m.pdf_wi)
    }

    #[inline]
    fn sample(&self, wo: Vec3, u: Vec2, _u_lobe: f32) -> Option<BrdfSample> {
        let wi = self.distribution.sample_reflection(wo, u)?;
        let (f, pdf) = self.eval_pdf(wo, wi)?;
        (pdf > 0.0).then_some(BrdfSample { wi, pdf, f })
    }
}
