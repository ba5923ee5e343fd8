//! The spatial pass of [`Restir`] (see the module docs of `restir` for the mathematics): each
//! reservoir of a shading point is resampled together with the temporal results of `k`
//! neighbour points of the same frame, and the result is shaded and kept for the next frame.

use super::{At, Reservoir, Restir, reflectance};
use crate::estimator::{
    FrameInput, PointEstimate, RenderStats, ShadingPoint, ShadingPoints, SurfacePoint,
    render_points_with_state, sample_rng, visible,
};
use crate::frame::{RenderedFrame, luminance};
use crate::scene::bvh::Bvh;
use glam::Vec3;
use rayon::prelude::*;

/// The first sample index of the spatial pass's random streams: reservoir `k` of a point uses
/// sample `SPATIAL_STREAM + k`, far above the `spp · (M + 1)` samples of the temporal pass.
pub(super) const SPATIAL_STREAM: u32 = 0x8000_0000;

/// The most neighbours one reservoir combines with; larger `spatial_neighbours` are clamped.
pub const MAX_SPATIAL_NEIGHBOURS: usize = 32;

/// Inputs of one spatial resampling: the point itself and its neighbours.
const MAX_INPUTS: usize = MAX_SPATIAL_NEIGHBOURS + 1;

/// The geometric similarity a neighbour needs: shading normals within about 25°, ...
const MIN_NORMAL_COSINE: f32 = 0.9;
/// ... and roughness and metalness within this of the point's.
const MAX_MATERIAL_DIFFERENCE: f32 = 0.1;

/// Whether neighbour `q` may be reused at `p`. It depends on geometry and materials only, never
/// on the samples, so restricting the MIS to the accepted neighbours keeps the unbiased
/// variant unbiased.
fn similar(p: &SurfacePoint, q: &SurfacePoint) -> bool {
    p.basis.normal.dot(q.basis.normal) >= MIN_NORMAL_COSINE
        && (p.material.roughness - q.material.roughness).abs() <= MAX_MATERIAL_DIFFERENCE
        && (p.material.metallic - q.material.metallic).abs() <= MAX_MATERIAL_DIFFERENCE
}

/// What the spatial pass reads: the frame's points, the temporal results of all of them.
struct Grid<'a> {
    points: &'a ShadingPoints,
    bvh: &'a Bvh,
    input: &'a FrameInput<'a>,
    temporal: &'a [Reservoir],
    slots: usize,
}

impl Grid<'_> {
    fn surface(&self, index: usize) -> Option<&SurfacePoint> {
        match &self.points.points()[index] {
            ShadingPoint::Surface(p) => Some(p),
            ShadingPoint::Background(_) => None,
        }
    }
}

impl Restir {
    /// Renders one frame with the temporal pass and then the spatial pass; `state` holds the
    /// previous frame's reservoirs on entry and this frame's spatiotemporal ones on return.
    pub(super) fn render_spatiotemporal(
        &self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
        state: &mut [Reservoir],
    ) -> (RenderedFrame, RenderStats) {
        let (w, per_pixel) = (points.width() as usize, points.per_pixel() as usize);
        let slots = self.slots_per_point();
        let row_slots = w * per_pixel * slots;

        // Temporal pass: the previous reservoirs (read only) → this frame's temporal results.
        let mut temporal = vec![Reservoir::default(); state.len()];
        let temporal_samples: u64 = temporal
            .par_chunks_mut(row_slots)
            .zip(state.par_chunks(row_slots))
            .enumerate()
            .map(|(y, (out, previous))| {
                let mut samples = 0u64;
                for local in 0..w * per_pixel {
                    let index = y * w * per_pixel + local;
                    let ShadingPoint::Surface(p) = &points.points()[index] else {
                        continue;
                    };
                    let at = At {
                        p,
                        bvh,
                        input,
                        point: points.key(index),
                    };
                    let mut e = PointEstimate::default();
                    for k in 0..slots {
                        let slot = local * slots + k;
                        out[slot] = self
                            .temporal(&at, k as u32, &previous[slot], &mut e)
                            .reservoir();
                    }
                    samples += e.shading_samples as u64;
                }
                samples
            })
            .sum();

        // Spatial pass: the temporal results (read only) → the shaded, stored reservoirs.
        let grid = Grid {
            points,
            bvh,
            input,
            temporal: &temporal,
            slots,
        };
        let (frame, mut stats) =
            render_points_with_state::<_, ()>(points, input, state, |p, key, kept, _| {
                let index = points
                    .index_of_key(key)
                    .expect("the points of the region have keys in it");
                let pixel = index / per_pixel;
                let (x, y) = (pixel % w, pixel / w);
                let mut e = PointEstimate::default();
                let mut radiance = Vec3::ZERO;
                for (k, r) in kept.iter_mut().enumerate() {
                    radiance += self.spatial_reservoir(&grid, p, (x, y, index, key), k, r, &mut e);
                }
                e.radiance = radiance / slots as f32;
                e
            });
        stats.shading_samples += temporal_samples;
        (frame, stats)
    }

    /// The spatial resampling of reservoir `k` of point `index` (at pixel `(x, y)` of the
    /// rendered region; its key `key`), its shading and the reservoir kept for the next frame
    /// (written to `kept`). Returns `f̃_t(y) V(y) W` of this reservoir.
    ///
    /// Neighbours are drawn on the rendered region's grid: a region rendered on its own (a tile)
    /// draws the whole image's neighbours for its points, and skips those beyond its edge as the
    /// whole image skips those beyond the image's. Reuse stops at the tile's edge, so a point
    /// within `spatial_radius` pixels of it — and, as reservoirs carry reuse forward, within
    /// `(t + 1)` radii at frame `t` — differs from the whole image's render in its random
    /// outcome, not in expectation: the neighbour choice still depends on geometry only.
    fn spatial_reservoir(
        &self,
        grid: &Grid<'_>,
        p: &SurfacePoint,
        (x, y, index, key): (usize, usize, usize, u32),
        k: usize,
        kept: &mut Reservoir,
        est: &mut PointEstimate,
    ) -> Vec3 {
        let (w, h) = (grid.points.width() as i64, grid.points.height() as i64);
        let per_pixel = grid.points.per_pixel() as usize;
        let m = self.config.candidates.max(1);
        let cap = self.options.history_cap.saturating_mul(m);
        let unbiased = self.unbiased;

        // Neighbours: uniform in a disk of `spatial_radius` pixels, a random point of that
        // pixel; off-image, background, duplicate or dissimilar ones are skipped.
        let mut rng = sample_rng(
            &self.config,
            grid.input,
            key,
            SPATIAL_STREAM.wrapping_add(k as u32),
        );
        let mut inputs = [0usize; MAX_INPUTS];
        inputs[0] = index;
        let mut n = 1;
        let wanted = (self.options.spatial_neighbours as usize).min(MAX_SPATIAL_NEIGHBOURS);
        let radius = self.options.spatial_radius.max(0.0);
        for _ in 0..wanted {
            let u = rng.next_vec2();
            let sub = rng.next_f32();
            let r = radius * u.x.sqrt();
            let phi = std::f32::consts::TAU * u.y;
            let px = x as i64 + (r * phi.cos()).round() as i64;
            let py = y as i64 + (r * phi.sin()).round() as i64;
            if !(0..w).contains(&px) || !(0..h).contains(&py) {
                continue;
            }
            let s = ((sub * per_pixel as f32) as usize).min(per_pixel - 1);
            let q = (py * w + px) as usize * per_pixel + s;
            if inputs[..n].contains(&q) {
                continue;
            }
            if grid.surface(q).is_some_and(|pq| similar(p, pq)) {
                inputs[n] = q;
                n += 1;
            }
        }
        let reservoir = |l: usize| grid.temporal[inputs[l] * grid.slots + k];
        let point = |l: usize| -> &SurfacePoint {
            if l == 0 {
                p
            } else {
                grid.surface(inputs[l]).expect("neighbours are surfaces")
            }
        };
        let mut confidence = [0f32; MAX_INPUTS];
        let mut confidence_sum = 0u32;
        for (l, c) in confidence.iter_mut().enumerate().take(n) {
            let r = reservoir(l);
            *c = r.confidence as f32;
            confidence_sum = confidence_sum.saturating_add(r.confidence);
        }
        let c_total: f32 = confidence[..n].iter().sum();

        // Resampling weights. targets[l][q] = p̂_q(y_l) (q = 0 is the point itself).
        let mut weights = [0f32; MAX_INPUTS];
        let mut shaded = [Vec3::ZERO; MAX_INPUTS];
        let mut targets = [[0f32; MAX_INPUTS]; MAX_INPUTS];
        let mut total = 0f32;
        for l in 0..n {
            let r = reservoir(l);
            if !(r.contribution_weight > 0.0 && r.contribution_weight.is_finite()) {
                continue;
            }
            let radiance = grid.input.env.radiance(r.wi_world);
            est.shading_samples += 1;
            let Some(refl) = reflectance(p, r.wi_world) else {
                continue;
            };
            let unshadowed = refl * radiance;
            let target_here = luminance(unshadowed);
            if target_here.is_nan() || target_here <= 0.0 {
                continue;
            }
            shaded[l] = unshadowed;
            let mis = if unbiased {
                // Generalised balance heuristic, unshadowed targets:
                // m̃_l(y_l) = c_l p̂_l(y_l) / Σ_q c_q p̂_q(y_l).
                let row = &mut targets[l];
                row[0] = target_here;
                for (q, t) in row.iter_mut().enumerate().take(n).skip(1) {
                    *t = if q == l {
                        r.target
                    } else {
                        est.shading_samples += 1;
                        reflectance(point(q), r.wi_world)
                            .map_or(0.0, |refl_q| luminance(refl_q * radiance).max(0.0))
                    };
                }
                let denominator: f32 = (0..n).map(|q| confidence[q] * row[q]).sum();
                confidence[l] * row[l] / denominator
            } else {
                // Constant weights c_l / Σ_q c_q (the 1/M normalisation).
                confidence[l] / c_total
            };
            let wl = mis * target_here * r.contribution_weight;
            if wl > 0.0 && wl.is_finite() {
                weights[l] = wl;
                total += wl;
            }
        }

        let empty = Reservoir {
            confidence: confidence_sum.min(cap),
            ..Reservoir::default()
        };
        if !(total > 0.0 && total.is_finite()) {
            *kept = empty;
            return Vec3::ZERO;
        }
        let threshold = rng.next_f32() * total;
        let mut chosen = None;
        let mut acc = 0f32;
        for (l, &wl) in weights.iter().enumerate().take(n) {
            if wl > 0.0 {
                acc += wl;
                chosen = Some(l);
                if threshold < acc {
                    break;
                }
            }
        }
        let Some(s) = chosen else {
            *kept = empty;
            return Vec3::ZERO;
        };
        let r_s = reservoir(s);
        let direction = r_s.wi_world;
        let target = luminance(shaded[s]);
        let mut weight = total / target;

        // Shading ray from the point itself.
        est.shadow_rays += 1;
        let lit = visible(p, grid.bvh, direction);
        if lit && unbiased && self.options.visibility_reuse && n > 1 {
            // The neighbours' inputs only cover directions they see (visibility reuse), so the
            // contribution MIS weight is m_s(y) = c_s p̂_s V_s / Σ_q c_q p̂_q V_q: W is rescaled
            // by V_s(y) · Σ_q c_q p̂_q(y) / Σ_q c_q p̂_q(y) V_q(y), one shadow ray per neighbour
            // that could have produced y.
            let row = &targets[s];
            let mut with_visibility = confidence[0] * row[0];
            let mut seen_by_source = s == 0;
            for q in 1..n {
                let c_t = confidence[q] * row[q];
                if c_t > 0.0 {
                    est.shadow_rays += 1;
                    if visible(point(q), grid.bvh, direction) {
                        with_visibility += c_t;
                        seen_by_source |= q == s;
                    }
                }
            }
            let without: f32 = (0..n).map(|q| confidence[q] * row[q]).sum();
            weight = if seen_by_source {
                weight * (without / with_visibility)
            } else {
                0.0
            };
        }
        *kept = Reservoir {
            wi_world: direction,
            contribution_weight: if !lit && self.options.visibility_reuse {
                0.0
            } else {
                weight
            },
            target,
            confidence: confidence_sum.min(cap),
        };
        if lit { shaded[s] * weight } else { Vec3::ZERO }
    }
}
