//! The glTF 2.0 metallic-roughness material (with `KHR_materials_specular`) as a BRDF: a GGX
//! specular lobe and a Lambertian diffuse lobe mixed as the glTF specification's Appendix B
//! prescribes, sampled one lobe at a time with a one-sample MIS mixture density.

use super::ggx::{GgxDistribution, MicrofacetEval, SmithForm, fresnel_schlick};
use super::lambert::{cosine_hemisphere_pdf, sample_cosine_hemisphere};
use super::{Brdf, BrdfSample};
use crate::frame::luminance;
use glam::{Vec2, Vec3};
use std::f32::consts::FRAC_1_PI;

/// Reflectance at normal incidence of the glTF dielectric, `((1 − ior)/(1 + ior))²` with the
/// default `ior = 1.5`.
pub const DIELECTRIC_F0: f32 = 0.04;

/// The least probability with which either lobe is sampled when both can reflect light. The
/// albedo estimate that picks the lobe uses Fresnel at `cos θo`, which can vanish for a lobe
/// that is still non-zero elsewhere (the diffuse weight at grazing `wo`, say); the floor keeps
/// the mixture density positive wherever the BRDF is.
pub const MIN_LOBE_PROBABILITY: f32 = 0.1;

/// A glTF 2.0 `pbrMetallicRoughness` material with the `KHR_materials_specular` extension
/// (and the default `ior = 1.5`), evaluated as the specification's reference BRDF with
/// `V = wo`, `L = wi`, `H = (wo + wi)/|wo + wi|`, `c = wi·H`:
///
/// ```text
/// α            = max(roughness², MIN_ALPHA)
/// S            = D(H) G₂(wo, wi) / (4 cos θo cos θi)                 (GGX, unit Fresnel)
/// f0_d         = min(0.04 · specular_color, 1)
/// F_d          = f0_d + (1 − f0_d)(1 − c)⁵                            (Schlick)
/// dielectric   = (1 − specular_factor · max_rgb(F_d)) · base_color / π
///                + specular_factor · F_d · S                          (glTF fresnel_mix)
/// metal        = (base_color + (1 − base_color)(1 − c)⁵) · S          (glTF conductor_fresnel)
/// f            = (1 − metallic) · dielectric + metallic · metal
/// ```
///
/// This is the `fresnel_mix(f0_color, ior, weight, base, layer)` of the `KHR_materials_specular`
/// specification with `weight = specular_factor`, i.e. its `dielectric_f0 =
/// min(0.04 · specularColor, 1) · specular`, `dielectric_f90 = specular`, and the diffuse layer
/// weighted by `1 − max_rgb(dielectric_fresnel)`. The factor scales the whole Fresnel term, not
/// only `F0`, so at normal incidence the dielectric's specular reflectance is
/// `0.04 · specular_color · specular_factor`, and `specular_factor = 0` leaves exactly the
/// Lambertian `base_color / π` (with no grazing Fresnel peak). The specular lobes of the
/// dielectric and the metal share one GGX distribution (separable Smith masking-shadowing), so
/// they form one sampled lobe.
///
/// The mix is the specification's approximation, not an energy-conserving layering: the
/// diffuse layer is attenuated by `1 − F` at each pair's half vector rather than by the specular
/// lobe's directional albedo, so a white dielectric's albedo is not bounded by 1 (measured
/// 1.025 at roughness 0.3, `θo = 60°`), while the GGX lobe alone loses energy at high roughness
/// (single scattering only).
///
/// Inputs outside the glTF ranges are clamped on every evaluation: `base_color`, `metallic`,
/// `roughness` and `specular_factor` to `[0, 1]`, `specular_color` to `≥ 0` (NaN counts as 0,
/// and NaN roughness as the minimum).
///
/// Sampling picks the specular lobe with probability `p_s`, the share of an albedo estimate:
/// `A_s = lum((1 − m) F_d(cos θo) · specular_factor + m · F_m(cos θo))` against
/// `A_d = (1 − m)(1 − specular_factor · max_rgb F_d(cos θo)) · lum(base_color)`, clamped to
/// `[MIN_LOBE_PROBABILITY, 1 − MIN_LOBE_PROBABILITY]` when both lobes can reflect (0 or 1 when
/// one cannot); [`Brdf::pdf`] is the mixture `p_s · pdf_ggx + (1 − p_s) cos θi / π`.
///
/// ## References
/// * Khronos, "glTF 2.0 Specification", Appendix B: BRDF Implementation.
/// * Khronos, "KHR_materials_specular" extension specification.
/// * E. Veach, L. Guibas, "Optimally Combining Sampling Techniques for Monte Carlo Rendering",
///   SIGGRAPH 1995 (one-sample model).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// `baseColorFactor` (linear RGB): the diffuse albedo of the dielectric and `F0` of the metal.
    pub base_color: Vec3,
    /// `metallicFactor`: 0 dielectric, 1 metal, linear mix between.
    pub metallic: f32,
    /// `roughnessFactor` (perceptual roughness; GGX `α = roughness²`).
    pub roughness: f32,
    /// `KHR_materials_specular.specularFactor` (default 1): the weight of the dielectric's
    /// specular layer.
    pub specular_factor: f32,
    /// `KHR_materials_specular.specularColorFactor` (default 1): tints the dielectric's `F0`.
    pub specular_color: Vec3,
}

impl Default for Material {
    /// The glTF defaults: white base colour, fully metallic, fully rough, specular factor and
    /// colour 1.
    fn default() -> Self {
        Material {
            base_color: Vec3::ONE,
            metallic: 1.0,
            roughness: 1.0,
            specular_factor: 1.0,
            specular_color: Vec3::ONE,
        }
    }
}

/// A value clamped into `[0, 1]`, NaN mapped to 0.
#[inline]
fn unit(x: f32) -> f32 {
    if x > 0.0 { x.min(1.0) } else { 0.0 }
}

/// The material's parameters after clamping, as the BRDF uses them.
#[derive(Clone, Copy)]
struct Params {
    base_color: Vec3,
    metallic: f32,
    specular_factor: f32,
    f0_dielectric: Vec3,
    distribution: GgxDistribution,
    has_specular: bool,
    has_diffuse: bool,
}

impl Material {
    /// A pure Lambertian material: a dielectric with `specular_factor = 0`, whose BRDF is exactly
    /// `albedo / π`.
    #[inline]
    pub fn lambert(albedo: Vec3) -> Self {
        Material {
            base_color: albedo,
            metallic: 0.0,
            roughness: 1.0,
            specular_factor: 0.0,
            specular_color: Vec3::ONE,
        }
    }

    /// A metal with reflectance `color` at normal incidence and the given roughness.
    #[inline]
    pub fn metal(color: Vec3, roughness: f32) -> Self {
        Material {
            base_color: color,
            metallic: 1.0,
            roughness,
            ..Material::default()
        }
    }

    /// A glTF dielectric (plastic-like: `F0 = 0.04` specular over a diffuse `base_color`).
    #[inline]
    pub fn dielectric(base_color: Vec3, roughness: f32) -> Self {
        Material {
            base_color,
            metallic: 0.0,
            roughness,
            ..Material::default()
        }
    }

    #[inline]
    fn params(&self) -> Params {
        let base_color = self.base_color.max(Vec3::ZERO).min(Vec3::ONE);
        let metallic = unit(self.metallic);
        let specular_factor = unit(self.specular_factor);
        let f0_dielectric = (self.specular_color.max(Vec3::ZERO) * DIELECTRIC_F0).min(Vec3::ONE);
        Params {
            base_color,
            metallic,
            specular_factor,
            f0_dielectric,
            distribution: GgxDistribution::from_roughness(
                unit(self.roughness),
                SmithForm::Separable,
            ),
            has_specular: metallic > 0.0 || specular_factor > 0.0,
            has_diffuse: metallic < 1.0 && base_color.max_element() > 0.0,
        }
    }

    /// The probability that [`Brdf::sample`] picks the specular lobe for this `wo` (see the
    /// type's documentation for the estimate).
    #[inline]
    pub fn specular_probability(&self, wo: Vec3) -> f32 {
        self.params().specular_probability(wo)
    }

    /// `(eval(wo, wi), pdf(wo, wi))` of [`Brdf`] in one evaluation of the microfacet terms;
    /// `(0, 0)` when either direction is below the horizon.
    #[inline]
    pub fn eval_pdf(&self, wo: Vec3, wi: Vec3) -> (Vec3, f32) {
        let p = self.params();
        p.eval_pdf(p.specular_probability(wo), wo, wi)
            .unwrap_or((Vec3::ZERO, 0.0))
    }

    /// Whether the BRDF is exactly Lambertian, `base_color / π` (no specular layer).
    #[inline]
    pub fn is_lambertian(&self) -> bool {
        !self.params().has_specular
    }

    /// The constant `k_d` of a Lambertian lobe `k_d` (per unit solid angle) that approximates
    /// the material's diffuse layer: its value with the half vector along the normal,
    /// `base_color (1 − metallic)(1 − max F0 · specular_factor) / π`. It equals the BRDF
    /// exactly for a Lambertian material; for others it is the control variate whose integral
    /// the particle filter's normaliser computes in closed form, leaving `f − k_d` to sampling.
    #[inline]
    pub fn lambertian_part(&self) -> Vec3 {
        let p = self.params();
        if !p.has_specular {
            return p.base_color * FRAC_1_PI;
        }
        let f0 = p.f0_dielectric.max_element() * p.specular_factor;
        p.base_color * (FRAC_1_PI * (1.0 - p.metallic) * (1.0 - f0))
    }
}

impl Params {
    /// The BRDF from precomputed microfacet terms (see [`Material`] for the formula).
    #[inline]
    fn eval_with(&self, m: &MicrofacetEval) -> Vec3 {
        let one_minus_metallic = 1.0 - self.metallic;
        let fresnel_dielectric =
            fresnel_schlick(self.f0_dielectric, m.cos_theta_h) * self.specular_factor;
        let fresnel_metal = fresnel_schlick(self.base_color, m.cos_theta_h);
        let specular = (fresnel_dielectric * one_minus_metallic + fresnel_metal * self.metallic)
            * m.f_unit_fresnel;
        let diffuse_weight =
            FRAC_1_PI * one_minus_metallic * (1.0 - fresnel_dielectric.max_element());
        specular + self.base_color * diffuse_weight
    }

    /// The BRDF value and the mixture density for specular probability `p_spec`, sharing the
    /// microfacet terms; `None` when either direction is below the horizon.
    #[inline]
    fn eval_pdf(&self, p_spec: f32, wo: Vec3, wi: Vec3) -> Option<(Vec3, f32)> {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return None;
        }
        // (1 − p_s) cos θi / π, the diffuse share of the mixture.
        let pdf_diffuse = (1.0 - p_spec) * cosine_hemisphere_pdf(wi.z);
        if !self.has_specular {
            // metallic = 0 and specular_factor = 0: exactly Lambertian.
            return Some((self.base_color * FRAC_1_PI, pdf_diffuse));
        }
        let m = self.distribution.eval_reflection(wo, wi)?;
        let pdf = if p_spec > 0.0 {
            pdf_diffuse + p_spec * m.pdf_wi
        } else {
            pdf_diffuse
        };
        Some((self.eval_with(&m), pdf))
    }

    /// `p_s` of the lobe choice: albedo estimates with Fresnel at `cos θo`, clamped.
    #[inline]
    fn specular_probability(&self, wo: Vec3) -> f32 {
        match (self.has_specular, self.has_diffuse) {
            (false, _) => 0.0,
            (true, false) => 1.0,
            (true, true) => {
                let cos_o = wo.z;
                let one_minus_metallic = 1.0 - self.metallic;
                let fresnel_dielectric =
                    fresnel_schlick(self.f0_dielectric, cos_o) * self.specular_factor;
                let fresnel_metal = fresnel_schlick(self.base_color, cos_o);
                let albedo_specular = luminance(
                    fresnel_dielectric * one_minus_metallic + fresnel_metal * self.metallic,
                );
                let albedo_diffuse = one_minus_metallic
                    * (1.0 - fresnel_dielectric.max_element())
                    * luminance(self.base_color);
                let total = albedo_specular + albedo_diffuse;
                let share = if total > 0.0 {
                    albedo_specular / total
                } else {
                    0.5
                };
                share.clamp(MIN_LOBE_PROBABILITY, 1.0 - MIN_LOBE_PROBABILITY)
            }
        }
    }
}

impl Brdf for Material {
    #[inline]
    fn eval(&self, wo: Vec3, wi: Vec3) -> Vec3 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return Vec3::ZERO;
        }
        let p = self.params();
        if !p.has_specular {
            return p.base_color * FRAC_1_PI;
        }
        p.distribution
            .eval_reflection(wo, wi)
            .map_or(Vec3::ZERO, |m| p.eval_with(&m))
    }

    #[inline]
    fn pdf(&self, wo: Vec3, wi: Vec3) -> f32 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return 0.0;
        }
        let p = self.params();
        let p_spec = p.specular_probability(wo);
        // The same sum, in the same order, as `Params::eval_pdf`.
        let pdf_diffuse = (1.0 - p_spec) * cosine_hemisphere_pdf(wi.z);
        if p.has_specular && p_spec > 0.0 {
            let pdf_spec = p
                .distribution
                .eval_reflection(wo, wi)
                .map_or(0.0, |m| m.pdf_wi);
            pdf_diffuse + p_spec * pdf_spec
        } else {
            pdf_diffuse
        }
    }

    #[inline]
    fn sample(&self, wo: Vec3, u: Vec2, u_lobe: f32) -> Option<BrdfSample> {
        if wo.z <= 0.0 {
            return None;
        }
        let p = self.params();
        let p_spec = p.specular_probability(wo);
        let wi = if u_lobe < p_spec {
            p.distribution.sample_reflection(wo, u)?
        } else {
            sample_cosine_hemisphere(u)
        };
        let (f, pdf) = p.eval_pdf(p_spec, wo, wi)?;
        (pdf > 0.0).then_some(BrdfSample { wi, pdf, f })
    }
}
