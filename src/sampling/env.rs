//! The luminance-weighted environment distribution over the sphere of directions, built from one
//! [`EnvFrame`], with its pdf in solid angle, and the MIS-compensated variant.
//!
//! ## The density
//! Texel `(i, j)` of a `W × H` lat-long map covers `φ ∈ [2πi/W, 2π(i+1)/W)` and
//! `cos θ ∈ (c_{j+1}, c_j]` with `c_j = cos(πj/H)`, a solid angle `ΔΩ_j = 2π (c_j − c_{j+1}) / W`.
//! The texel is chosen with probability `P_ij = L̄_ij ΔΩ_j / Σ_kl L̄_kl ΔΩ_l` (`L̄` = Rec. 709
//! luminance, [`luminance`]), and inside the texel the direction is uniform in solid angle: `φ`
//! uniform across the texel's columns and `cos θ` uniform between the row's bounds. The pdf in
//! solid angle is therefore exactly piecewise constant,
//!
//! ```text
//! pdf_ω(d) = P_ij / ΔΩ_j = L̄(texel(d)) / Σ_k L̄_k ΔΩ_k,
//! ```
//!
//! proportional to the radiance of the very texel that [`EnvFrame::radiance`] looks up for `d`,
//! so an estimator `L(d) f(d) / pdf_ω(d)` sees a constant ratio `L̄ / pdf_ω` on the whole sphere.
//! This differs from pbrt-v3's `sin θ`-weighted image sampled uniformly in `(u, v)`: here the
//! density over lat-long coordinates, `pdf_uv = pdf_ω · 2π² sin θ`, is *not* constant in `v`
//! within a row (it follows `sin θ`), which is what makes `pdf_ω` constant over a texel. The
//! conversion `pdf_ω = pdf_uv / (2π² sin θ)` of [`super::latlong`] holds as always.
//!
//! The row solid angles are computed in `f64` from the `f32` row bounds `c_j` that the sampler
//! uses, so they telescope to exactly `4π` and are exact for the set the sampler draws from
//! (`latlong::row_solid_angle` in `f32` loses up to ~1 % to cancellation at the poles of a
//! 1024-row map).
//!
//! An all-zero (or all non-finite) map gives the uniform density `1/4π` over the sphere.
//!
//! ## References
//! - Pharr, Jakob, Humphreys, *Physically Based Rendering*, 4th ed., MIT Press 2023, §12.5
//!   (image infinite lights, piecewise-constant 2-D sampling, compensated distribution).
//! - Karlík, Šik, Vévoda, Skřivan, Křivánek, "MIS compensation: optimizing sampling techniques
//!   in multiple importance sampling", ACM TOG 38(6), 2019 (SIGGRAPH Asia).

use super::alias::AliasTable2D;
use super::distribution::{Distribution2D, ONE_MINUS_EPSILON, sanitize};
use super::latlong::{direction_to_texel, direction_to_uv};
use crate::frame::{EnvFrame, luminance};
use glam::{Vec2, Vec3};
use std::f64::consts::PI as PI_F64;

/// How the texel is drawn from the tabulated distribution.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum SamplerKind {
    /// Marginal and conditional CDFs inverted by binary search (O(log W + log H)); monotone in
    /// `u`, so [`EnvDistribution::invert`] exists.
    #[default]
    BinarySearch,
    /// Alias tables over rows and within each row (O(1)); no inverse.
    Alias,
}

/// Options of an [`EnvDistribution`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct EnvDistributionOptions {
    /// Binary search (default) or alias tables.
    pub sampler: SamplerKind,
    /// Build the MIS-compensated distribution (Karlík et al. 2019): weights
    /// `max(0, L̄ − mean L̄)`. Its pdf is only valid inside MIS with a BRDF technique.
    pub compensated: bool,
}

/// One direction sampled from an [`EnvDistribution`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvSample {
    /// The unit direction `wi` towards the environment.
    pub direction: Vec3,
    /// The density of `direction` in solid angle (equal to [`EnvDistribution::pdf`] of it).
    pub pdf: f32,
    /// The radiance of the texel `direction` falls in (equal to [`EnvFrame::radiance`] of it).
    pub radiance: Vec3,
    /// That texel `(column, row)`.
    pub texel: (u32, u32),
}

/// The tabulated sampler of the texel weights.
#[derive(Clone, Debug)]
enum Sampler {
    BinarySearch(Distribution2D),
    Alias(AliasTable2D),
}

impl Sampler {
    fn empty(kind: SamplerKind) -> Self {
        match kind {
            SamplerKind::BinarySearch => Sampler::BinarySearch(Distribution2D::empty()),
            SamplerKind::Alias => Sampler::Alias(AliasTable2D::empty()),
        }
    }

    /// Rebuilds with row function `fill(j, weights_row, radiance_row)`.
    fn rebuild<F>(&mut self, w: u32, h: u32, radiance: &mut [Vec3], fill: F)
    where
        F: Fn(u32, &mut [f32], &mut [Vec3]) + Sync,
    {
        match self {
            Sampler::BinarySearch(d) => d.rebuild_rows(w, h, radiance, fill),
            Sampler::Alias(a) => a.rebuild_rows(w, h, radiance, fill),
        }
    }

    /// Σ of the texel weights (the mean over the grid times its size).
    fn weight_sum(&self, w: u32, h: u32) -> f64 {
        let mean = match self {
            Sampler::BinarySearch(d) => d.integral(),
            Sampler::Alias(a) => a.integral(),
        };
        mean as f64 * w as f64 * h as f64
    }

    #[inline]
    fn texel_pdf_uv(&self, k: usize) -> f32 {
        match self {
            Sampler::BinarySearch(d) => d.texel_pdf_uv(k),
            Sampler::Alias(a) => a.texel_pdf_uv(k),
        }
    }
}

/// Per-row constants of a map's height and width.
#[derive(Clone, Debug, Default)]
struct RowGeometry {
    /// `c_j = cos(πj/H)` for `j = 0..=H`, the `cos θ` bounds of the rows.
    cos_theta: Vec<f32>,
    /// One texel's solid angle `ΔΩ_j = 2π (c_j − c_{j+1}) / W`, in `f64` from the `f32` bounds.
    texel_solid_angle: Vec<f64>,
    /// `ΔΩ_j` as the `f32` factor of the texel weights.
    weight_scale: Vec<f32>,
    /// `pdf_ω / pdf_uv` inside row `j`: `1 / (W H ΔΩ_j)`.
    row_pdf_scale: Vec<f32>,
}

impl RowGeometry {
    fn new(w: u32, h: u32) -> Self {
        // Σ_j W ΔΩ_j = 2π (c_0 − c_H) = 4π exactly.
        let cos_theta: Vec<f32> = (0..=h)
            .map(|j| (PI_F64 * j as f64 / h as f64).cos() as f32)
            .collect();
        let texel_solid_angle: Vec<f64> = cos_theta
            .windows(2)
            .map(|c| 2.0 * PI_F64 * (c[0] as f64 - c[1] as f64) / w as f64)
            .collect();
        let cells = w as f64 * h as f64;
        RowGeometry {
            weight_scale: texel_solid_angle.iter().map(|&a| a as f32).collect(),
            row_pdf_scale: texel_solid_angle
                .iter()
                .map(|&a| (1.0 / (cells * a)) as f32)
                .collect(),
            cos_theta,
            texel_solid_angle,
        }
    }
}

/// `dst[i] = f(L̄(src[i]))`, the luminance computed four texels at a time from the flat
/// `f32` view of the row (a layout the vectoriser handles better than `Vec3` by `Vec3`).
#[inline]
fn luminance_map(src: &[Vec3], dst: &mut [f32], f: impl Fn(f32) -> f32) {
    let flat: &[f32] = bytemuck::cast_slice(src);
    let mut out = dst.chunks_exact_mut(4);
    let mut texels = flat.chunks_exact(12);
    for (o, t) in (&mut out).zip(&mut texels) {
        for k in 0..4 {
            o[k] = f(luminance(Vec3::new(t[3 * k], t[3 * k + 1], t[3 * k + 2])));
        }
    }
    for (o, t) in out.into_remainder().iter_mut().zip(texels.remainder().chunks_exact(3)) {
        *o = f(luminance(Vec3::new(t[0], t[1], t[2])));
    }
}

/// Largest error, in `u`, of the round trip `u → φ → direction → atan2 → u` in `f32` (a few
/// ulps of each step, with a safety factor); samples closer than this to a column edge are
/// checked against [`direction_to_texel`].
const EDGE_MARGIN_U: f32 = 1.0e-6;
/// Largest error, in `cos θ`, between the row a direction is sampled in and the row
/// `acos(y)/π · H` assigns it to; samples closer than this to a row edge are checked.
const EDGE_MARGIN_COS: f32 = 3.0e-6;

/// The luminance-weighted distribution of directions of one environment frame (see the module
/// documentation for the density). Holds a copy of the frame's radiance so that samples carry
/// it.
///
/// The MIS-compensated variant ([`EnvDistributionOptions::compensated`]) draws texels with
/// weights `max(0, L̄ − L̄_mean) ΔΩ`, `L̄_mean = ∫L̄ dω / 4π`, as pbrt-v4 does after Karlík et al.
/// 2019: it leaves the parts of the sphere that the BRDF technique samples well to that
/// technique. **Its pdf is zero where the radiance is not**, so it is only for use inside
/// multiple importance sampling together with a BRDF technique, never alone. Where compensation
/// leaves nothing (a constant map), the plain distribution is used
/// ([`EnvDistribution::is_compensated`] says which).
#[derive(Clone, Debug)]
pub struct EnvDistribution {
    width: u32,
    height: u32,
    options: EnvDistributionOptions,
    compensated: bool,
    sampler: Sampler,
    radiance: Vec<Vec3>,
    rows: RowGeometry,
    /// `∫ L̄(ω) dω` of the frame (sanitised luminance).
    luminance_integral: f32,
    /// [`EDGE_MARGIN_U`] as a fraction of a texel's width.
    margin_frac_u: f32,
}

impl EnvDistribution {
    /// The plain luminance distribution of `frame`, sampled by binary search.
    pub fn new(frame: &EnvFrame) -> Self {
        Self::with_options(frame, EnvDistributionOptions::default())
    }

    /// The distribution of `frame` with the given sampler and compensation. Rows are built in
    /// parallel (rayon). Negative and non-finite luminance counts as zero.
    pub fn with_options(frame: &EnvFrame, options: EnvDistributionOptions) -> Self {
        let mut dist = EnvDistribution {
            width: 0,
            height: 0,
            options,
            compensated: false,
            sampler: Sampler::empty(options.sampler),
            radiance: Vec::new(),
            rows: RowGeometry::default(),
            luminance_integral: 0.0,
            margin_frac_u: 0.0,
        };
        dist.rebuild(frame);
        dist
    }

    /// Rebuilds the distribution for a new frame with the same options, reusing the memory of
    /// its tables (the frame may have another size). This is the per-frame path of a stream:
    /// it saves allocating, and first touching, several frame-sized buffers.
    pub fn rebuild(&mut self, frame: &EnvFrame) {
        let (w, h) = (frame.width(), frame.height());
        if (w, h) != (self.width, self.height) {
            self.rows = RowGeometry::new(w, h);
            self.width = w;
            self.height = h;
            self.margin_frac_u = (EDGE_MARGIN_U * w as f32).min(0.25);
        }
        self.radiance.resize(frame.texels().len(), Vec3::ZERO);
        let (compensated, integral) = Self::build_sampler(
            &mut self.sampler,
            &mut self.radiance,
            frame,
            self.options,
            &self.rows,
        );
        self.compensated = compensated;
        self.luminance_integral = integral;
    }

    /// Rebuilds the texel sampler, copying the frame's radiance row by row in the same pass,
    /// and falls back from compensated to plain to uniform on the sphere; returns whether
    /// compensation is in effect and `∫L̄ dω`.
    fn build_sampler(
        sampler: &mut Sampler,
        radiance: &mut [Vec3],
        frame: &EnvFrame,
        options: EnvDistributionOptions,
        rows: &RowGeometry,
    ) -> (bool, f32) {
        use rayon::prelude::*;
        let (w, h) = (frame.width(), frame.height());
        if options.compensated {
            // ∫L̄ dω = Σ_j ΔΩ_j Σ_i L̄_ij, and the mean over the sphere L̄_mean = ∫L̄ dω / 4π.
            let integral: f64 = (0..h)
                .into_par_iter()
                .map(|j| {
                    let row: f32 = frame.row(j).iter().map(|&c| sanitize(luminance(c))).sum();
                    row as f64 * rows.texel_solid_angle[j as usize]
                })
                .sum();
            if integral > 0.0 {
                let mean = (integral / (4.0 * PI_F64)) as f32;
                // Compensated weights: max(0, L̄_ij − L̄_mean) ΔΩ_j.
                sampler.rebuild(w, h, radiance, |j, row, rad| {
                    let s = rows.weight_scale[j as usize];
                    let src = frame.row(j);
                    rad.copy_from_slice(src);
                    luminance_map(src, row, |l| (sanitize(l) - mean).max(0.0) * s);
                });
                // Rounding noise of a (near-)constant map is not a distribution: require the
                // compensated weights to keep a meaningful share of the total.
                if sampler.weight_sum(w, h) > 1e-6 * integral {
                    return (true, integral as f32);
                }
            }
        }
        // Plain weights: L̄_ij ΔΩ_j.
        sampler.rebuild(w, h, radiance, |j, row, rad| {
            let s = rows.weight_scale[j as usize];
            let src = frame.row(j);
            rad.copy_from_slice(src);
            luminance_map(src, row, |l| sanitize(l) * s);
        });
        let sum = sampler.weight_sum(w, h);
        if sum > 0.0 {
            return (false, sum as f32);
        }
        // All-zero map: weights ΔΩ_j, i.e. uniform in solid angle, pdf_ω = 1/4π.
        sampler.rebuild(w, h, radiance, |j, row, _| {
            row.fill(rows.weight_scale[j as usize])
        });
        (false, 0.0)
    }

    /// Samples a direction from `u ∈ [0, 1)²`. The texel is drawn with `u.y` (row) and `u.x`
    /// (column); the leftover randomness places the direction uniformly in solid angle inside
    /// it. The returned pdf and radiance are those of the texel the direction maps to, so they
    /// equal [`Self::pdf`] and [`EnvFrame::radiance`] of `direction` exactly.
    #[inline]
    pub fn sample(&self, u: Vec2) -> EnvSample {
        let (i, j, frac, pdf_uv) = match &self.sampler {
            Sampler::BinarySearch(d) => d.sample_texel(u),
            Sampler::Alias(a) => a.sample_texel(u),
        };
        let (direction, safe) = self.direction_in_texel(i, j, frac);
        if !safe {
            return self.sample_near_edge(i, j, frac);
        }
        let k = j * self.width as usize + i;
        EnvSample {
            direction,
            pdf: pdf_uv * self.rows.row_pdf_scale[j],
            radiance: self.radiance[k],
            texel: (i as u32, j as u32),
        }
    }

    /// The direction at position `frac` inside texel `(i, j)`, uniform in solid angle:
    /// `φ = 2π (i + frac.x) / W`, `cos θ = c_j + (c_{j+1} − c_j) frac.y`; and whether it lies far
    /// enough from the texel's edges that [`direction_to_texel`] surely maps it back to `(i, j)`.
    #[inline]
    fn direction_in_texel(&self, i: usize, j: usize, frac: Vec2) -> (Vec3, bool) {
        let (c0, c1) = (self.rows.cos_theta[j], self.rows.cos_theta[j + 1]);
        let cos_theta = c0 + (c1 - c0) * frac.y;
        // sin²θ = (1 − cos θ)(1 + cos θ), free of cancellation near the poles.
        let sin_theta = ((1.0 - cos_theta) * (1.0 + cos_theta)).max(0.0).sqrt();
        let phi = std::f32::consts::TAU * ((i as f32 + frac.x) / self.width as f32);
        let (sin_phi, cos_phi) = phi.sin_cos();
        let d = Vec3::new(sin_phi * sin_theta, cos_theta, -cos_phi * sin_theta);
        let m = self.margin_frac_u;
        let safe = frac.x > m
            && frac.x < 1.0 - m
            && cos_theta < c0 - EDGE_MARGIN_COS
            && cos_theta > c1 + EDGE_MARGIN_COS;
        (d, safe)
    }

    /// A sample whose position lies within rounding distance of its texel's edge: if the
    /// direction does not map back to the texel, the position is clamped away from the texel's
    /// edges by a margin that starts at a tenth of the rounding bound and doubles until it
    /// does (a change confined to a sliver a few ulps wide).
    #[cold]
    #[inline(never)]
    fn sample_near_edge(&self, i: usize, j: usize, mut frac: Vec2) -> EnvSample {
        let (w, h) = (self.width, self.height);
        let target = (i as u32, j as u32);
        let span_cos = self.rows.cos_theta[j] - self.rows.cos_theta[j + 1];
        let mut margin = Vec2::new(0.1 * self.margin_frac_u, 0.1 * EDGE_MARGIN_COS / span_cos)
            .min(Vec2::splat(0.5));
        let mut direction = self.direction_in_texel(i, j, frac).0;
        let mut texel = direction_to_texel(direction, w, h);
        for _ in 0..40 {
            if texel == target {
                break;
            }
            frac = frac.clamp(margin, Vec2::ONE - margin);
            margin = (margin * 2.0).min(Vec2::splat(0.5));
            direction = self.direction_in_texel(i, j, frac).0;
            texel = direction_to_texel(direction, w, h);
        }
        EnvSample {
            direction,
            pdf: self.texel_pdf(texel.0, texel.1),
            radiance: self.radiance[texel.1 as usize * w as usize + texel.0 as usize],
            texel,
        }
    }

    /// The density in solid angle of sampling unit direction `wi`: piecewise constant,
    /// `L̄(texel) / ∫L̄ dω` for the plain distribution.
    #[inline]
    pub fn pdf(&self, wi: Vec3) -> f32 {
        let (i, j) = direction_to_texel(wi, self.width, self.height);
        self.texel_pdf(i, j)
    }

    /// The density in solid angle inside texel `(i, j)`.
    ///
    /// # Panics
    /// If the texel is outside the map.
    #[inline]
    pub fn texel_pdf(&self, i: u32, j: u32) -> f32 {
        let k = j as usize * self.width as usize + i as usize;
        self.sampler.texel_pdf_uv(k) * self.rows.row_pdf_scale[j as usize]
    }

    /// The `u` that [`Self::sample`] maps to unit direction `wi`, for the binary-search sampler
    /// (`sample(invert(wi)).direction ≈ wi`, and `invert(sample(u).direction) ≈ u`); `None`
    /// for the alias sampler, whose map from `u` is not monotone and has no inverse.
    pub fn invert(&self, wi: Vec3) -> Option<Vec2> {
        let Sampler::BinarySearch(dist) = &self.sampler else {
            return None;
        };
        let uv = direction_to_uv(wi);
        let (i, j) = super::latlong::uv_to_texel(uv, self.width, self.height);
        let frac_u = (uv.x * self.width as f32 - i as f32).clamp(0.0, ONE_MINUS_EPSILON);
        // Position in cos θ between the row's bounds, the inverse of `direction_in_texel`.
        let (c0, c1) = (
            self.rows.cos_theta[j as usize],
            self.rows.cos_theta[j as usize + 1],
        );
        let frac_v = ((c0 - wi.y.clamp(-1.0, 1.0)) / (c0 - c1)).clamp(0.0, ONE_MINUS_EPSILON);
        Some(dist.invert_texel(i as usize, j as usize, Vec2::new(frac_u, frac_v)))
    }

    /// `∫ L̄(ω) dω` over the sphere: the frame's luminance integral (negative and non-finite
    /// texels as zero), whether or not the sampler is compensated; 0 for an all-zero map.
    pub fn integral(&self) -> f32 {
        self.luminance_integral
    }

    /// Map width in texels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Map height in texels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The options the distribution was built with.
    pub fn options(&self) -> EnvDistributionOptions {
        self.options
    }

    /// Whether the compensated weights are in use (false when they were not asked for, or
    /// when compensation left nothing and the plain distribution was used instead).
    pub fn is_compensated(&self) -> bool {
        self.compensated
    }

    /// The binary-search texel distribution (weights `L̄ ΔΩ` per texel), if that is the sampler.
    pub fn distribution_2d(&self) -> Option<&Distribution2D> {
        match &self.sampler {
            Sampler::BinarySearch(d) => Some(d),
            Sampler::Alias(_) => None,
        }
    }

    /// The alias-table texel sampler, if that is the sampler.
    pub fn alias_table_2d(&self) -> Option<&AliasTable2D> {
        match &self.sampler {
            Sampler::Alias(a) => Some(a),
            Sampler::BinarySearch(_) => None,
        }
    }

    /// The `cos θ` bounds `c_j = cos(πj/H)` of the rows, `j = 0..=H`, as the sampler uses them.
    pub fn cos_theta_bounds(&self) -> &[f32] {
        &self.rows.cos_theta
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fast path's claim: a position inside the margins maps back to its own texel.
    #[test]
    fn safe_positions_map_back_to_their_texel() {
        for (w, h) in [
            (64u32, 32u32),
            (100, 37),
            (1024, 512),
            (2048, 1024),
            (4096, 2048),
        ] {
            let frame = EnvFrame::constant(w, h, Vec3::ONE);
            let dist = EnvDistribution::new(&frame);
            let m = dist.margin_frac_u * 1.0001;
            let fx_edges = [m, 1.0 - m, 0.5];
            let mut checked = 0;
            let mut check = |i: u32, j: u32| {
                let (c0, c1) = (
                    dist.rows.cos_theta[j as usize],
                    dist.rows.cos_theta[j as usize + 1],
                );
                let span = c0 - c1;
                let g = (EDGE_MARGIN_COS * 1.0001 / span).min(0.5);
                for fy in [g, 1.0 - g, 0.5, g * 1.5, 1.0 - 1.5 * g] {
                    for &fx in &fx_edges {
                        let (d, safe) =
                            dist.direction_in_texel(i as usize, j as usize, Vec2::new(fx, fy));
                        if safe {
                            checked += 1;
                            assert_eq!(
                                direction_to_texel(d, w, h),
                                (i, j),
                                "{w}x{h} fx {fx} fy {fy}"
                            );
                        }
                    }
                }
            };
            for j in 0..h {
                for i in [0, 1, w / 3, w / 2, w - 1] {
                    check(i, j);
                }
            }
            for i in 0..w {
                for j in [1, h / 4, h / 2, h - 2] {
                    check(i, j);
                }
            }
            assert!(checked > 0);
        }
    }

    #[test]
    fn sampled_texel_is_the_looked_up_one_at_edges() {
        let frame = EnvFrame::new(
            0,
            0.0,
            16,
            8,
            (0..128)
                .map(|k| Vec3::splat(1.0 + (k % 7) as f32))
                .collect(),
        );
        for kind in [SamplerKind::BinarySearch, SamplerKind::Alias] {
            let dist = EnvDistribution::with_options(
                &frame,
                EnvDistributionOptions {
                    sampler: kind,
                    compensated: false,
                },
            );
            for a in 0..=64 {
                for b in 0..=64 {
                    let u = Vec2::new(a as f32 / 64.0, b as f32 / 64.0)
                        .min(Vec2::splat(ONE_MINUS_EPSILON));
                    let s = dist.sample(u);
                    assert_eq!(direction_to_texel(s.direction, 16, 8), s.texel);
                    assert_eq!(dist.pdf(s.direction), s.pdf);
                    assert_eq!(frame.radiance(s.direction), s.radiance);
                }
            }
        }
    }
}
