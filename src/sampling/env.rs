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
//! 1024-row map). The pdf is evaluated from the radiance the distribution keeps (no weight
//! table is stored), so a sample's pdf costs no memory access beyond its radiance.
//!
//! An all-zero (or all non-finite) map gives the uniform density `1/4π` over the sphere.
//!
//! ## References
//! - Pharr, Jakob, Humphreys, *Physically Based Rendering*, 4th ed., MIT Press 2023, §12.5
//!   (image infinite lights, piecewise-constant 2-D sampling, compensated distribution).
//! - Karlík, Šik, Vévoda, Skřivan, Křivánek, "MIS compensation: optimizing sampling techniques
//!   in multiple importance sampling", ACM TOG 38(6), 2019 (SIGGRAPH Asia).

use super::alias::AliasCore2D;
use super::cosine::{CosineTables, NormalCell};
pub use super::distribution::BATCH;
use super::distribution::{CdfTable2D, ONE_MINUS_EPSILON, sanitise};
use super::latlong::{
    direction_at, direction_to_texel, direction_to_uv, row_edge_cosines, uv_to_texel,
};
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
    /// Also build the tables that weight the luminance by a bound on the cosine at each cell
    /// of shading normals ([`super::cosine`]; `--env-cosine`). They always use the plain
    /// luminance, whatever `compensated` says.
    pub cosine: bool,
}

/// One direction sampled from an [`EnvDistribution`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EnvSample {
    /// The unit direction `wi` towards the environment.
    pub direction: Vec3,
    /// The density of `direction` in solid angle: [`EnvDistribution::pdf`] of it, or, for a
    /// sample of the cosine-bounded tables, [`EnvDistribution::cosine_pdf`].
    pub pdf: f32,
    /// The radiance of the texel `direction` falls in (equal to [`EnvFrame::radiance`] of it).
    pub radiance: Vec3,
    /// That texel `(column, row)`.
    pub texel: (u32, u32),
}

/// The tabulated sampler of the texel weights.
#[derive(Clone, Debug)]
enum Sampler {
    BinarySearch(CdfTable2D),
    Alias(AliasCore2D),
}

impl Sampler {
    fn empty(kind: SamplerKind) -> Self {
        match kind {
            SamplerKind::BinarySearch => Sampler::BinarySearch(CdfTable2D::empty()),
            SamplerKind::Alias => Sampler::Alias(AliasCore2D::empty()),
        }
    }

    /// Rebuilds with row function `fill(j, weights_row, extra_row)`.
    fn rebuild<T, F>(&mut self, w: u32, h: u32, extra: &mut [T], fill: F)
    where
        T: Send,
        F: Fn(u32, &mut [f32], &mut [T]) + Sync,
    {
        match self {
            Sampler::BinarySearch(t) => t.rebuild_rows(w, h, extra, fill),
            Sampler::Alias(a) => a.rebuild_rows(w, h, extra, fill),
        }
    }

    /// Σ of the texel weights (the mean over the grid times its size); 0 if all are zero.
    fn weight_sum(&self, w: u32, h: u32) -> f64 {
        let (mean, uniform) = match self {
            Sampler::BinarySearch(t) => (t.integral(), t.is_uniform()),
            Sampler::Alias(a) => (a.integral(), a.is_uniform()),
        };
        if uniform {
            0.0
        } else {
            mean as f64 * w as f64 * h as f64
        }
    }

    #[inline]
    fn sample_texel(&self, u: Vec2) -> (usize, usize, Vec2) {
        match self {
            Sampler::BinarySearch(t) => t.sample_texel(u),
            Sampler::Alias(a) => a.sample_texel(u),
        }
    }
}

/// What a texel's weight is, as a function of its luminance.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Weights {
    /// `max(0, L̄ − offset)`: `offset = 0` for the plain distribution, the mean luminance over
    /// the sphere for the compensated one.
    Luminance { offset: f32 },
    /// 1 everywhere (all-zero map): uniform in solid angle.
    Uniform,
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
}

impl RowGeometry {
    fn new(w: u32, h: u32) -> Self {
        // Σ_j W ΔΩ_j = 2π (c_0 − c_H) = 4π exactly.
        let cos_theta = row_edge_cosines(h);
        let texel_solid_angle: Vec<f64> = cos_theta
            .windows(2)
            .map(|c| 2.0 * PI_F64 * (c[0] as f64 - c[1] as f64) / w as f64)
            .collect();
        RowGeometry {
            weight_scale: texel_solid_angle.iter().map(|&a| a as f32).collect(),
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
    for (o, t) in out
        .into_remainder()
        .iter_mut()
        .zip(texels.remainder().chunks_exact(3))
    {
        *o = f(luminance(Vec3::new(t[0], t[1], t[2])));
    }
}

/// `Σ sanitise(L̄)` over a row, with eight independent accumulators (the vectoriser cannot
/// reorder a single floating-point sum).
fn luminance_sum(row: &[Vec3]) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = row.chunks_exact(8);
    let rest: f32 = chunks
        .remainder()
        .iter()
        .map(|&c| sanitise(luminance(c)))
        .sum();
    for chunk in chunks {
        for (a, &c) in acc.iter_mut().zip(chunk) {
            *a += sanitise(luminance(c));
        }
    }
    acc.iter().sum::<f32>() + rest
}

/// Largest error, in `u`, of the round trip `u → φ → direction → atan2 → u` in `f32` (a few
/// ulps of each step, with a safety factor); samples closer than this to a column edge are
/// checked against [`direction_to_texel`].
const EDGE_MARGIN_U: f32 = 1.0e-6;
/// Largest error, in `cos θ`, between the row a direction is sampled in and the row
/// `acos(y)/π · H` assigns it to; samples closer than this to a row edge are checked.
const EDGE_MARGIN_COS: f32 = 3.0e-6;

/// The luminance-weighted distribution of directions of one environment frame (see the module
/// documentation for the density). It owns the frame it was built from (see [`Self::frame`]),
/// whose radiance samples carry and whose luminance gives the pdf: [`Self::from_frame`] and
/// [`Self::replace_frame`] take it without a copy, [`Self::new`], [`Self::with_options`] and
/// [`Self::rebuild`] copy it.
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
    sampler: Sampler,
    /// The frame the tables were built from.
    frame: EnvFrame,
    rows: RowGeometry,
    weights: Weights,
    /// `1 / Σ_k w_k ΔΩ_k`: `pdf_ω = w(L̄) / Σ_k w_k ΔΩ_k` inside a texel of weight `w(L̄)`.
    inv_weight_sum: f32,
    /// `∫ L̄(ω) dω` of the frame (sanitised luminance).
    luminance_integral: f32,
    /// [`EDGE_MARGIN_U`] as a fraction of a texel's width.
    margin_frac_u: f32,
    /// The cosine-bounded tables, when the options ask for them.
    cosine: Option<Box<CosineTables>>,
}

impl EnvDistribution {
    /// The plain luminance distribution of `frame`, sampled by binary search.
    pub fn new(frame: &EnvFrame) -> Self {
        Self::with_options(frame, EnvDistributionOptions::default())
    }

    /// The distribution of `frame` (copied) with the given sampler and compensation. Rows are
    /// built in parallel (rayon). Negative and non-finite luminance counts as zero.
    pub fn with_options(frame: &EnvFrame, options: EnvDistributionOptions) -> Self {
        Self::from_frame(frame.clone(), options)
    }

    /// The distribution of `frame`, which it keeps without a copy (get it back with
    /// [`Self::frame`] or [`Self::into_frame`]).
    pub fn from_frame(frame: EnvFrame, options: EnvDistributionOptions) -> Self {
        let mut dist = EnvDistribution {
            width: 0,
            height: 0,
            options,
            sampler: Sampler::empty(options.sampler),
            frame: EnvFrame::constant(1, 1, Vec3::ZERO),
            rows: RowGeometry::default(),
            weights: Weights::Uniform,
            inv_weight_sum: 0.0,
            luminance_integral: 0.0,
            margin_frac_u: 0.0,
            cosine: None,
        };
        dist.replace_frame(frame);
        dist
    }

    /// Rebuilds the distribution for `frame` (copied) with the same options, reusing the memory
    /// of its tables and of its frame when the size is unchanged: the per-frame path of a
    /// stream, which saves allocating and first touching the frame-sized buffers. The copy is
    /// made row by row in the same parallel pass that builds the tables.
    pub fn rebuild(&mut self, frame: &EnvFrame) {
        if (frame.width(), frame.height()) != (self.frame.width(), self.frame.height()) {
            self.replace_frame(frame.clone());
            return;
        }
        self.frame.number = frame.number;
        self.frame.time = frame.time;
        self.set_geometry(frame.width(), frame.height());
        let texels = self.frame.texels_mut();
        let built = Self::build_sampler(
            &mut self.sampler,
            texels,
            frame,
            self.options,
            &self.rows,
            |src, dst| dst.copy_from_slice(src),
        );
        self.finish(built);
        self.rebuild_cosine();
    }

    /// Rebuilds the distribution for `frame`, taken without a copy, and returns the frame it
    /// was built from before (whose buffer a stream can reuse for a later frame).
    pub fn replace_frame(&mut self, frame: EnvFrame) -> EnvFrame {
        let old = std::mem::replace(&mut self.frame, frame);
        self.set_geometry(self.frame.width(), self.frame.height());
        let mut none = vec![(); self.frame.texels().len()];
        let built = Self::build_sampler(
            &mut self.sampler,
            &mut none,
            &self.frame,
            self.options,
            &self.rows,
            |_, _| {},
        );
        self.finish(built);
        self.rebuild_cosine();
        old
    }

    /// Rebuilds the cosine-bounded tables for the current frame, if the options ask for them.
    fn rebuild_cosine(&mut self) {
        if !self.options.cosine {
            self.cosine = None;
            return;
        }
        let tables = self
            .cosine
            .get_or_insert_with(|| Box::new(CosineTables::empty()));
        tables.rebuild(&self.frame, &self.rows.texel_solid_angle);
    }

    /// The frame the distribution was built from: its radiance is what samples carry.
    pub fn frame(&self) -> &EnvFrame {
        &self.frame
    }

    /// Consumes the distribution, returning its frame.
    pub fn into_frame(self) -> EnvFrame {
        self.frame
    }

    /// Updates the per-row constants for a `w × h` map.
    fn set_geometry(&mut self, w: u32, h: u32) {
        if (w, h) != (self.width, self.height) {
            self.rows = RowGeometry::new(w, h);
            self.width = w;
            self.height = h;
            self.margin_frac_u = (EDGE_MARGIN_U * w as f32).min(0.25);
        }
    }

    /// Stores what [`Self::build_sampler`] returned.
    fn finish(&mut self, (weights, weight_sum, integral): (Weights, f64, f32)) {
        self.weights = weights;
        self.inv_weight_sum = (1.0 / weight_sum) as f32;
        self.luminance_integral = integral;
    }

    /// Rebuilds the texel sampler from the rows of `frame`, handing each row with row `j` of
    /// `extra` to `copy` in the same pass, and falls back from compensated to plain to uniform
    /// on the sphere; returns the weights in use, `Σ_k w_k ΔΩ_k` and `∫L̄ dω`.
    fn build_sampler<T: Send>(
        sampler: &mut Sampler,
        extra: &mut [T],
        frame: &EnvFrame,
        options: EnvDistributionOptions,
        rows: &RowGeometry,
        copy: impl Fn(&[Vec3], &mut [T]) + Sync,
    ) -> (Weights, f64, f32) {
        use rayon::prelude::*;
        let (w, h) = (frame.width(), frame.height());
        // Weights max(0, L̄_ij − offset) ΔΩ_j.
        let build = |sampler: &mut Sampler, extra: &mut [T], offset: f32| {
            sampler.rebuild(w, h, extra, |j, row, x| {
                let s = rows.weight_scale[j as usize];
                let src = frame.row(j);
                copy(src, x);
                luminance_map(src, row, |l| (sanitise(l) - offset).max(0.0) * s);
            });
            sampler.weight_sum(w, h)
        };
        if options.compensated {
            // ∫L̄ dω = Σ_j ΔΩ_j Σ_i L̄_ij, and the mean over the sphere L̄_mean = ∫L̄ dω / 4π.
            let integral: f64 = (0..h)
                .into_par_iter()
                .map(|j| {
                    let row = luminance_sum(frame.row(j));
                    row as f64 * rows.texel_solid_angle[j as usize]
                })
                .sum();
            if integral > 0.0 {
                let mean = (integral / (4.0 * PI_F64)) as f32;
                let sum = build(sampler, extra, mean);
                // Rounding noise of a (near-)constant map is not a distribution: require the
                // compensated weights to keep a meaningful share of the total.
                if sum > 1e-6 * integral {
                    return (Weights::Luminance { offset: mean }, sum, integral as f32);
                }
            }
        }
        let sum = build(sampler, extra, 0.0);
        if sum > 0.0 {
            return (Weights::Luminance { offset: 0.0 }, sum, sum as f32);
        }
        // All-zero map: weights ΔΩ_j, i.e. uniform in solid angle, pdf_ω = 1/4π.
        sampler.rebuild(w, h, extra, |j, row, _| {
            row.fill(rows.weight_scale[j as usize])
        });
        (Weights::Uniform, 4.0 * PI_F64, 0.0)
    }

    /// The density in solid angle inside a texel of radiance `radiance`.
    #[inline]
    fn pdf_of_radiance(&self, radiance: Vec3) -> f32 {
        match self.weights {
            Weights::Luminance { offset } => {
                (sanitise(luminance(radiance)) - offset).max(0.0) * self.inv_weight_sum
            }
            Weights::Uniform => self.inv_weight_sum,
        }
    }

    /// Samples a direction from `u ∈ [0, 1)²`. The texel is drawn with `u.y` (row) and `u.x`
    /// (column); the leftover randomness places the direction uniformly in solid angle inside
    /// it. The returned pdf and radiance are those of the texel the direction maps to, so they
    /// equal [`Self::pdf`] and [`EnvFrame::radiance`] of `direction` exactly.
    #[inline]
    pub fn sample(&self, u: Vec2) -> EnvSample {
        let (i, j, frac) = self.sampler.sample_texel(u);
        self.sample_in_texel((i, j, frac), self.frame.texel(i as u32, j as u32))
    }

    /// The sample at position `frac` inside the drawn texel `(i, j)`, whose radiance is
    /// `radiance` (a position on the texel's edge is placed by [`Self::sample_near_edge`]).
    #[inline]
    fn sample_in_texel(&self, (i, j, frac): (usize, usize, Vec2), radiance: Vec3) -> EnvSample {
        let (direction, safe) = self.direction_in_texel(i, j, frac);
        if !safe {
            return self.sample_near_edge(i, j, frac);
        }
        EnvSample {
            direction,
            pdf: self.pdf_of_radiance(radiance),
            radiance,
            texel: (i as u32, j as u32),
        }
    }

    /// [`Self::sample`] for each of `us` (at most [`BATCH`]), written to `out`: the same samples
    /// bit for bit, with the table lookups and radiance loads of the batch issued together so
    /// that their cache misses overlap.
    pub fn sample_batch(&self, us: &[Vec2], out: &mut [EnvSample]) {
        assert!(
            us.len() <= BATCH && out.len() >= us.len(),
            "a batch of at most {BATCH}"
        );
        let mut texels = [(0usize, 0usize, Vec2::ZERO); BATCH];
        match &self.sampler {
            Sampler::BinarySearch(t) => t.sample_texels(us, &mut texels),
            Sampler::Alias(a) => {
                for (t, &u) in texels.iter_mut().zip(us) {
                    *t = a.sample_texel(u);
                }
            }
        }
        // The radiance loads first, together (a sample on a texel's edge, rare, loads its own).
        let mut radiance = [Vec3::ZERO; BATCH];
        for (r, &(i, j, _)) in radiance.iter_mut().zip(&texels[..us.len()]) {
            *r = self.frame.texel(i as u32, j as u32);
        }
        for ((o, &texel), &radiance) in out.iter_mut().zip(&texels[..us.len()]).zip(&radiance) {
            *o = self.sample_in_texel(texel, radiance);
        }
    }

    /// Whether the cosine-bounded tables are built ([`EnvDistributionOptions::cosine`]).
    pub fn has_cosine(&self) -> bool {
        self.cosine.is_some()
    }

    /// A direction drawn for a shading normal of `cell` from the cosine-bounded tables, with
    /// their pdf ([`Self::cosine_texel_pdf`]) in place of the plain one; `None` when the cell
    /// sees no radiance.
    ///
    /// # Panics
    /// If the tables were not built ([`Self::has_cosine`]).
    #[inline]
    pub fn sample_cosine(&self, cell: NormalCell, u: Vec2) -> Option<EnvSample> {
        let tables = self.cosine.as_deref().expect("cosine tables built");
        let (i, j, frac) = tables.sample_texel(cell, u)?;
        let mut s = self.sample_in_texel((i, j, frac), self.frame.texel(i as u32, j as u32));
        s.pdf = tables.texel_pdf(cell, s.texel, s.radiance);
        Some(s)
    }

    /// [`Self::sample_cosine`] for each of `us` (at most [`BATCH`]) with the cell of the same
    /// index in `cells`, written to `out`: the same samples, with the table lookups and
    /// radiance loads of the batch issued together.
    ///
    /// # Panics
    /// If the tables were not built, or the batch is too long.
    pub fn sample_cosine_batch(
        &self,
        cells: &[NormalCell],
        us: &[Vec2],
        out: &mut [Option<EnvSample>],
    ) {
        assert!(
            us.len() <= BATCH && cells.len() >= us.len() && out.len() >= us.len(),
            "a batch of at most {BATCH}"
        );
        let tables = self.cosine.as_deref().expect("cosine tables built");
        let mut texels = [None; BATCH];
        tables.sample_texels(cells, us, &mut texels);
        let mut radiance = [Vec3::ZERO; BATCH];
        for (r, t) in radiance.iter_mut().zip(&texels[..us.len()]) {
            if let Some((i, j, _)) = *t {
                *r = self.frame.texel(i as u32, j as u32);
            }
        }
        for (((o, &texel), &radiance), &cell) in out
            .iter_mut()
            .zip(&texels[..us.len()])
            .zip(&radiance)
            .zip(cells)
        {
            *o = texel.map(|texel| {
                let mut s = self.sample_in_texel(texel, radiance);
                s.pdf = tables.texel_pdf(cell, s.texel, s.radiance);
                s
            });
        }
    }

    /// The cosine-bounded tables' density in solid angle for a normal of `cell` inside texel
    /// `(i, j)`.
    ///
    /// # Panics
    /// If the tables were not built, or the texel is outside the map.
    #[inline]
    pub fn cosine_texel_pdf(&self, cell: NormalCell, i: u32, j: u32) -> f32 {
        let tables = self.cosine.as_deref().expect("cosine tables built");
        tables.texel_pdf(cell, (i, j), self.frame.texel(i, j))
    }

    /// For a level cell (a normal along `±Y`), `∫ L(ω) max(0, ±ω_y) dω` per channel, exactly
    /// ([`CosineTables::level_integral`]); `None` for other cells or without the tables.
    #[inline]
    pub fn cosine_level_integral(&self, cell: NormalCell) -> Option<Vec3> {
        self.cosine.as_deref()?.level_integral(cell)
    }

    /// [`Self::cosine_texel_pdf`] of the texel that unit direction `wi` falls in.
    #[inline]
    pub fn cosine_pdf(&self, cell: NormalCell, wi: Vec3) -> f32 {
        let (i, j) = direction_to_texel(wi, self.width, self.height);
        self.cosine_texel_pdf(cell, i, j)
    }

    /// The direction at position `frac` inside texel `(i, j)`, uniform in solid angle:
    /// `φ = 2π (i + frac.x) / W`, `cos θ = c_j + (c_{j+1} − c_j) frac.y`; and whether it lies far
    /// enough from the texel's edges that [`direction_to_texel`] surely maps it back to `(i, j)`.
    #[inline]
    fn direction_in_texel(&self, i: usize, j: usize, frac: Vec2) -> (Vec3, bool) {
        let (c0, c1) = (self.rows.cos_theta[j], self.rows.cos_theta[j + 1]);
        let cos_theta = c0 + (c1 - c0) * frac.y;
        let phi = std::f32::consts::TAU * ((i as f32 + frac.x) / self.width as f32);
        let d = direction_at(cos_theta, phi);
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
        let radiance = self.frame.texel(texel.0, texel.1);
        EnvSample {
            direction,
            pdf: self.pdf_of_radiance(radiance),
            radiance,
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
        self.pdf_of_radiance(self.frame.texel(i, j))
    }

    /// The `u` that [`Self::sample`] maps to unit direction `wi`, for the binary-search sampler
    /// (`sample(invert(wi)).direction ≈ wi`, and `invert(sample(u).direction) ≈ u`); `None`
    /// for the alias sampler, whose map from `u` is not monotone and has no inverse.
    pub fn invert(&self, wi: Vec3) -> Option<Vec2> {
        let Sampler::BinarySearch(table) = &self.sampler else {
            return None;
        };
        let uv = direction_to_uv(wi);
        let (i, j) = uv_to_texel(uv, self.width, self.height);
        let frac_u = (uv.x * self.width as f32 - i as f32).clamp(0.0, ONE_MINUS_EPSILON);
        // Position in cos θ between the row's bounds, the inverse of `direction_in_texel`.
        let (c0, c1) = (
            self.rows.cos_theta[j as usize],
            self.rows.cos_theta[j as usize + 1],
        );
        let frac_v = ((c0 - wi.y.clamp(-1.0, 1.0)) / (c0 - c1)).clamp(0.0, ONE_MINUS_EPSILON);
        Some(table.invert_texel(i as usize, j as usize, Vec2::new(frac_u, frac_v)))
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
        matches!(self.weights, Weights::Luminance { offset } if offset > 0.0)
    }

    /// The `cos θ` bounds `c_j = cos(πj/H)` of the rows, `j = 0..=H`, as the sampler uses them.
    pub fn cos_theta_bounds(&self) -> &[f32] {
        &self.rows.cos_theta
    }

    /// Everything [`Self::sample`] and [`Self::texel_pdf`] read, for a backend that draws the
    /// same samples elsewhere (the GPU); `None` for the alias sampler, whose tables are not
    /// exposed.
    pub fn sampling_tables(&self) -> Option<SamplingTables<'_>> {
        let Sampler::BinarySearch(table) = &self.sampler else {
            return None;
        };
        Some(SamplingTables {
            marginal_cdf: table.marginal_cdf(),
            conditional_cdf: table.conditional_cdf(),
            cos_theta: &self.rows.cos_theta,
            luminance_offset: match self.weights {
                Weights::Luminance { offset } => Some(offset),
                Weights::Uniform => None,
            },
            inv_weight_sum: self.inv_weight_sum,
            margin_frac_u: self.margin_frac_u,
            edge_margin_cos: EDGE_MARGIN_COS,
        })
    }
}

/// The tables of an [`EnvDistribution`] with the binary-search sampler, as
/// [`EnvDistribution::sampling_tables`] lends them.
#[derive(Clone, Copy, Debug)]
pub struct SamplingTables<'a> {
    /// The CDF over rows, `height + 1` entries.
    pub marginal_cdf: &'a [f32],
    /// The CDF over the texels of each row, `width + 1` entries per row.
    pub conditional_cdf: &'a [f32],
    /// `cos θ` at the `height + 1` row boundaries.
    pub cos_theta: &'a [f32],
    /// The solid-angle pdf is `max(luminance − offset, 0) · inv_weight_sum` with this offset,
    /// or the constant `inv_weight_sum` for `None` (uniform sampling).
    pub luminance_offset: Option<f32>,
    /// The reciprocal of the weights' sum (see `luminance_offset`).
    pub inv_weight_sum: f32,
    /// Positions closer than this fraction of a texel's width to its left or right edge are
    /// re-checked against the texel their direction maps to.
    pub margin_frac_u: f32,
    /// The same margin in `cos θ` at the top and bottom edges.
    pub edge_margin_cos: f32,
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
                    cosine: false,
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
