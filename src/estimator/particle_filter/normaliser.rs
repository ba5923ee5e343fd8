//! The particle filter's normaliser: an unbiased, per-channel estimate of the *unshadowed*
//! integral at a shading point,
//!
//! ```text
//! Z_c = ∫ f_c(ω → wo) cos θ · L_c(ω) dω        (c = R, G, B; over both horizons, no visibility)
//! ```
//!
//! that needs no shadow rays. The filter's estimate of each channel is `Ẑ_c` less the blocked
//! light that the particles find (see the parent module).
//!
//! ## Two parts
//! The BRDF is split into a Lambertian control variate and a residual,
//! `f = k_d + (f − k_d)` with `k_d` = [`crate::brdf::Material::lambertian_part`] (exactly `f` for a Lambertian
//! material, whose residual is 0):
//!
//! * **Shared part** `k_d,c · E_c(n_s, n_g)`, `E_c = ∫ L_c(ω) max(0, n_s·ω) [n_g·ω > 0] dω`, from
//!   directions per frame shared by the shading points (one of `S` lattices each, below), `Ê_c = Σ_j c_j w_j,c` with
//!   `c_j = max(0, n_s·ω_j) [n_g·ω_j > 0]`:
//!   * the *bright texels* — those holding at least `1/(2 K_e b²)` of the map's luminance mass
//!     `lum(L) Ω` (a sun; `b` the side of the rest distribution's blocks below, 1 up to 1024
//!     texels across, so that the same radiance is bright at every resolution), at most
//!     [`SharedDirections::MAX_BRIGHT`]` · b²` — one direction uniform in each texel, weight
//!     `L Ω` (or, past [`SharedDirections::MAX_BRIGHT_DIRECTIONS`], that many picked among
//!     them): the texel's integral to within the variation of the cosine across it, where a
//!     lattice would resolve a sun only to about one point in `K_e`;
//!   * the rest of the map by `K = K_e + K_u` directions: `K_e` from the distribution `p'_e` of
//!     the map without its bright texels (texel probability ∝ `lum(L) Ω`, a direction uniform in
//!     solid angle inside its texel; on maps over [`REST_MAX_WIDTH`] texels across, over blocks
//!     of `b × b` texels, [`rest_block`], so that a 4K map's tables cost what a 1K map's do,
//!     while the radiance is still looked up per texel), and `K_u` uniform on the sphere (`p_u = 1/4π`), each a
//!     randomly shifted rank-1 lattice (stratified in the sampler's `[0,1)²`), combined by the
//!     balance heuristic, `w_j = L'(ω_j) / (K_e p'_e(ω_j) + K_u p_u)` with `L'` the radiance
//!     without the bright texels.
//!
//!   Every point's `Ê` is unbiased (each direction is uniform in its texel or under its
//!   lattice's random shift), the uniform share keeps the weights bounded where `p'_e` is
//!   small, and the weights are computed once per frame, so a point costs one multiply-add per
//!   direction and channel — and one cache hit for a run of points with the same normals (a
//!   plane).
//! * **Residual** `∫ (f − k_d) cos L dω` (glossy materials only): on the bright texels, from
//!   their shared directions as above (one BRDF evaluation each, so a sun's highlight is nearly
//!   exact); on the rest of the map from `n` samples of the point itself, `⌊n/2⌋` from the
//!   frame's environment distribution and the rest from the BRDF, with the balance heuristic (a
//!   sample in a bright texel counts 0 there, since that texel is already counted). It is small where the diffuse layer
//!   dominates, so few samples suffice.
//!
//! ## Common random numbers, and one lattice of `S` per point
//! The lattice shifts and the bright texels' jitter depend on the seed but not on the frame.
//! There are `S` lattices ([`NormaliserOptions::lattice_sets`], default 16), each with its own
//! random shifts and the same bright texels' directions, and each point sums over the one a
//! hash of the point and the seed picks ([`lattice_set`]), in every frame the same. One
//! lattice for every point made the lattice's error the same across the whole image, which an
//! image's mean and a viewer see as a whole-frame offset (on `sun-slow` at 96², 4 seeds, the
//! spread of the image mean over seeds halves with 16 sets: 1.1e-3 against 2.1e-3 at 1
//! particle); with 16, two neighbouring points share their lattice one time in 16. Each set
//! costs the frame 256 directions and a point nothing more.
//! Each frame's estimate is still unbiased on its own, while consecutive frames of a slowly
//! changing environment make nearly the same error: the shared part adds little flicker. The
//! environment lattice is mapped through the inverse CDFs (monotone), so a lattice point moves
//! continuously with the map.
//!
//! ## Carried residual
//! The residual over the rest of the map is the noisy part at a glossy point (a small light's
//! highlight), and a point's BRDF does not change between frames. So each frame carries the
//! last frame's estimate `R̂_{t−1}` over as a control variate:
//!
//! ```text
//! R̂_t = F_t(u_t) + α_t (R̂_{t−1} − F_{t−1}(u_t))
//! ```
//!
//! with `F_t(u_t)` the balance-heuristic estimate above from this frame's fresh samples `u_t`,
//! and `F_{t−1}(u_t)` the same directions, weights and densities applied to the *last* frame's
//! rest radiance `L'_{t−1}` (the BRDF half covers every direction the BRDF reflects into, so it
//! is an unbiased estimate of `R_{t−1}` too). By induction `E[R̂_t] = R_t`: `E[F_t] = R_t`,
//! `E[F_{t−1}(u_t)] = R_{t−1} = E[R̂_{t−1}]`, and `u_t` is independent of `R̂_{t−1}`.
//! `α_t = α · max(0, 1 − c_t / c₀)` depends on the two maps only (`c_t` the rest's relative
//! L1 change, [`SharedDirections::rest_change`]), never on the samples, so it leaves that
//! argument intact. Where the map barely changes, `F_t` and `F_{t−1}` make nearly the same error
//! and the variance settles near `(1 − α)/(1 + α)` of a fresh estimate's (α = 0.9: about a
//! twentieth, as if with 19× the samples) for the cost of one extra radiance lookup per sample.
//! A frame that carries nothing over (the first, or a light switched on or off) draws
//! [`FRESH_RESIDUAL_FACTOR`]× the samples instead. The residual's samples are fresh in every
//! frame here (common random numbers would make `F_t` and `R̂_{t−1}` share their errors); with
//! memory 0 they are common to all frames, as the shared part's.
//!
//! ## References
//! - E. Veach, L. Guibas, "Optimally Combining Sampling Techniques for Monte Carlo Rendering",
//!   SIGGRAPH 1995 (the balance heuristic).
//! - R. Cranley, T. Patterson, "Randomization of number theoretic methods for multiple
//!   integration", SIAM J. Numer. Anal. 13, 1976 (randomly shifted lattices).

use super::kernel::Texels;
use crate::brdf::Brdf;
use crate::estimator::{FrameInput, SurfacePoint};
use crate::frame::EnvFrame;
use crate::sampling::alias::AliasTable2D;
use crate::sampling::distribution::Distribution2D;
use crate::sampling::env::SamplerKind;
use crate::sampling::latlong;
use crate::sampling::rng::SampleRng;
use glam::{Vec2, Vec3};
use rayon::prelude::*;

/// The sample counts of the normaliser.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormaliserOptions {
    /// `K_e`: shared directions per frame from the environment distribution (default 192).
    pub shared_env: u32,
    /// `K_u`: shared directions per frame uniform on the sphere (default 64).
    pub shared_uniform: u32,
    /// Residual samples per glossy point and frame, half from the environment and half from the
    /// BRDF (default 8; unused at Lambertian points).
    pub residual: u32,
    /// `α`: how much of the last frame's residual estimate each frame carries over, in
    /// `[0, 0.99]` ("Carried residual" in the module documentation; default 0.9, 0 gives a
    /// fresh estimate with common random numbers in every frame).
    pub memory: f32,
    /// `S`: lattice shifts per frame (default 16). Each shading point sums over one of `S`
    /// lattices, all with the same bright texels' directions, picked by a hash of the point
    /// ([`lattice_set`]) and kept from frame to frame: the lattice's error is then
    /// independent between most neighbouring points instead of shared by the whole image.
    /// 1 gives every point the same lattice.
    pub lattice_sets: u32,
}

impl Default for NormaliserOptions {
    fn default() -> Self {
        NormaliserOptions {
            shared_env: 192,
            shared_uniform: 64,
            residual: 8,
            memory: 0.9,
            lattice_sets: 16,
        }
    }
}

impl NormaliserOptions {
    /// The most shared directions of either kind.
    pub const MAX_SHARED: u32 = 1 << 16;
    /// The most residual samples.
    pub const MAX_RESIDUAL: u32 = 1024;
    /// The largest residual memory `α`.
    pub const MAX_MEMORY: f32 = 0.99;
    /// The most lattice shifts per frame.
    pub const MAX_LATTICE_SETS: u32 = 256;

    /// The residual samples per glossy point of a frame that carries the last frame's residual
    /// over (`carried`) or not: a frame that carries nothing over, while the others do, draws
    /// [`FRESH_RESIDUAL_FACTOR`] times as many, so that its estimate starts near their accuracy.
    pub fn residual_samples(&self, carried: bool) -> u32 {
        if carried || self.memory <= 0.0 {
            self.residual
        } else {
            self.residual.saturating_mul(FRESH_RESIDUAL_FACTOR)
        }
    }

    /// The `frame` key of the residual's random numbers in the frame with position
    /// `position`: fresh numbers per frame when the residual is carried over, common
    /// random numbers otherwise.
    pub fn residual_frame(&self, position: u32) -> u32 {
        if self.memory > 0.0 {
            position
        } else {
            CRN_FRAME
        }
    }

    /// The counts clamped into their ranges (at least one shared direction in all).
    pub fn sanitised(self) -> Self {
        let shared_env = self.shared_env.min(Self::MAX_SHARED);
        let shared_uniform = self.shared_uniform.min(Self::MAX_SHARED);
        NormaliserOptions {
            shared_env,
            shared_uniform: if shared_env + shared_uniform == 0 {
                1
            } else {
                shared_uniform
            },
            residual: self.residual.min(Self::MAX_RESIDUAL),
            memory: if self.memory.is_finite() {
                self.memory.clamp(0.0, Self::MAX_MEMORY)
            } else {
                0.0
            },
            lattice_sets: self.lattice_sets.clamp(1, Self::MAX_LATTICE_SETS),
        }
    }
}

/// The change of the rest of the map ([`SharedDirections::rest_change`]) at which the
/// residual stops being carried over: the carry's weight falls linearly from the residual
/// memory at no change to 0 here. A switched light changes a map by 0.2–0.4, a sun moving at
/// 3°/s by under 0.01, a real HDRI spinning at 10°/s by about 0.03.
pub const RESIDUAL_CHANGE_SCALE: f32 = 0.1;
/// How many times the residual samples a frame draws when it carries no residual over.
pub const FRESH_RESIDUAL_FACTOR: u32 = 4;

/// The `frame` key of the normaliser's random streams: outside any frame position, so the
/// numbers are the same in every frame (common random numbers).
const CRN_FRAME: u32 = u32::MAX;
/// The first `sample` key of the residual's samples: apart from the particle filter's own
/// streams of the same frame and point (`0..M` for candidates, `2³⁰ + i` for move rounds,
/// `2³¹ + j` for fresh draws, and a few single-use streams at the top of the range).
const RESIDUAL_SAMPLE: u32 = 3 << 30;
/// The `point` key of the lattice shifts.
const LATTICE_POINT: u32 = u32::MAX;
/// The `point` key of the bright texels' jitter (the texel index is the sample).
const BRIGHT_POINT: u32 = u32::MAX - 1;

/// The fractional part of the golden ratio: the generator of the rank-1 lattices.
const GOLDEN: f64 = 0.618_033_988_749_894_9;

/// The `i`-th of `n` points of a rank-1 (Fibonacci) lattice in `[0,1)²`, shifted by `shift`
/// modulo 1: `(frac(i φ + s.x), frac((i + ½)/n + s.y))`.
#[inline]
fn lattice(i: u32, n: u32, shift: Vec2) -> Vec2 {
    let a = (i as f64 * GOLDEN + shift.x as f64).fract();
    let b = ((i as f64 + 0.5) / n as f64 + shift.y as f64).fract();
    Vec2::new(a as f32, b as f32).min(Vec2::splat(1.0 - f32::EPSILON / 2.0))
}

/// The lattice (of `sets`) that shading point `point` sums over under `seed`: an integer hash
/// of the two (Wellons' `lowbias32` finaliser), the same in every frame and on the GPU
/// (`lattice_set` in `shaders/pf.wgsl`).
#[inline]
pub fn lattice_set(seed: u32, point: u32, sets: u32) -> u32 {
    if sets <= 1 {
        return 0;
    }
    let mut x = point ^ seed.wrapping_mul(0x9e37_79b9);
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x % sets
}

/// One frame's shared directions and their weights, structure-of-arrays so that a point's sum
/// vectorises: `S` sets of directions one after the other, each the bright texels' directions
/// (the same in every set) then its own lattice.
#[derive(Clone, Debug, Default)]
pub struct SharedDirections {
    dirs: Directions,
    /// The number of sets `S` in `dirs`, and the directions in each.
    sets: u32,
    set_len: usize,
    /// The bright texels of the frame (linear indices, ascending) and their masses.
    bright: Vec<(u32, f32)>,
    /// The texel of each shared direction that stands for the bright texels (the first
    /// directions of `dirs`), ascending.
    bright_dir_texels: Vec<u32>,
    /// The running sums of the bright texels' masses, in texel order (`Σ_{k' ≤ k} m_k'`).
    bright_cumulative: Vec<f32>,
    /// The luminance mass of each cell of [`CELL`]² texels (row-major): where to look for bright
    /// texels.
    cell_mass: Vec<f32>,
    /// The side in texels of the blocks the rest distribution is built over
    /// ([`rest_block`]): 1 up to [`REST_MAX_WIDTH`] texels across, so that a 4K map costs
    /// about what a 1K one does.
    block: u32,
    /// The luminance mass `Σ lum(L) Ω` of the rest of the map (bright texels left out) in each
    /// block, row-major over the `W/b × H/b` blocks.
    block_mass: Vec<f32>,
    /// The rest distribution's density in solid angle in each block, row-major.
    rest_density: Vec<f32>,
    /// The distribution of the map without its bright texels over the blocks, block
    /// probability ∝ their `lum(L) Ω` (a direction uniform in solid angle inside its block).
    rest: Option<Distribution2D>,
    /// The same distribution as alias tables, for O(1) independent draws, when the frame's
    /// own distribution samples by alias tables (the lattice always inverts `rest`'s CDFs).
    rest_alias: Option<AliasTable2D>,
    /// The bright texels as a bit per texel (`j W + i`), for O(1) lookups.
    mask: Vec<u64>,
    /// The map's size.
    width: u32,
    height: u32,
    /// Per row, `1 / (W H Ω_j)`: the rest distribution's density in `[0,1)²` to solid angle.
    pdf_scale: Vec<f32>,
    /// Whether the rest of the map carries no light.
    rest_empty: bool,
    /// The bright texels' share of the map's luminance mass.
    bright_share: f32,
    /// Their luminance mass `Σ_B lum(L) Ω`.
    bright_mass: f32,
}

/// The side of the cells, in texels, over which the bright texels are searched.
const CELL: u32 = 4;
const _: () = assert!(CELL.is_power_of_two());

/// The widest grid the rest distribution is built over: wider maps are summarised by blocks.
pub const REST_MAX_WIDTH: u32 = 1024;

/// The side `b` of the blocks of a `w × h` map's rest distribution: the least power of two
/// with `w / b ≤` [`REST_MAX_WIDTH`], halved until it divides both sides (1 for maps up to
/// 1024 texels across, 4 for 4096×2048 and 3840×1920, 8 for 8192×4096). A block of `b × b`
/// texels spans whole rows of the map, so the blocks are the texels of a `w/b × h/b` map.
pub fn rest_block(w: u32, h: u32) -> u32 {
    let mut b = 1u32;
    while w / b > REST_MAX_WIDTH && b < 1 << 16 {
        b *= 2;
    }
    while b > 1 && !(w.is_multiple_of(b) && h.is_multiple_of(b)) {
        b /= 2;
    }
    b
}

/// Directions and their weights, structure-of-arrays.
#[derive(Clone, Debug, Default)]
struct Directions {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// The weight `w_j,c` of each direction per channel: `L_c Ω` for a bright texel's
    /// direction, `L_c / (K_e p_e + K_u p_u)` for a lattice direction.
    r: Vec<f32>,
    g: Vec<f32>,
    b: Vec<f32>,
}

impl Directions {
    fn clear(&mut self) {
        for v in [
            &mut self.x,
            &mut self.y,
            &mut self.z,
            &mut self.r,
            &mut self.g,
            &mut self.b,
        ] {
            v.clear();
        }
    }

    fn push(&mut self, d: Vec3, weight: Vec3) {
        self.x.push(d.x);
        self.y.push(d.y);
        self.z.push(d.z);
        self.r.push(weight.x);
        self.g.push(weight.y);
        self.b.push(weight.z);
    }
}

impl SharedDirections {
    /// The most bright texels taken apart on maps up to [`REST_MAX_WIDTH`] across (`b²` times
    /// as many on maps of rest blocks of side `b`).
    pub const MAX_BRIGHT: usize = 256;
    /// The most shared directions that stand for the bright texels (see
    /// [`Self::bright_direction_count`]): what a point's bright terms cost, whatever the map's
    /// resolution.
    pub const MAX_BRIGHT_DIRECTIONS: usize = 16;

    /// Rebuilds the set for `env`, keyed by `seed` (module documentation). Independent draws
    /// from the rest of the map ([`Self::sample_rest`]) go through alias tables when `sampler`
    /// is [`SamplerKind::Alias`] (O(1)) and through the CDFs otherwise (the GPU's tables): the
    /// same distribution either way.
    pub fn rebuild(
        &mut self,
        env: &EnvFrame,
        seed: u32,
        options: &NormaliserOptions,
        sampler: SamplerKind,
    ) {
        let (w, h) = (env.width(), env.height());
        let (ke, ku) = (options.shared_env, options.shared_uniform);
        let (cw, ch) = (w.div_ceil(CELL), h.div_ceil(CELL));
        let texel_solid_angle = |j: u32| latlong::row_solid_angle(j, h) / w as f32;
        // The luminance mass lum(L) Ω of a texel of row j with radiance c.
        let mass = |c: Vec3, omega: f32| crate::frame::luminance(c).max(0.0) * omega;
        let in_texel = |i: u32, j: u32, frac: Vec2| in_texel(i, j, frac, w, h);

        // The rest distribution's blocks (texels of a `w/b × h/b` map).
        let b = rest_block(w, h);
        let (bw, bh) = (w / b, h / b);
        // One pass: the cells' and the blocks' masses and the total (bands of whole cells and
        // whole blocks); then the bright texels, found among the cells heavy enough to hold
        // one, taken out of their cells and blocks.
        let band_rows = CELL.max(b);
        self.cell_mass.clear();
        self.cell_mass.resize((cw * ch) as usize, 0.0);
        self.block_mass.clear();
        self.block_mass.resize((bw * bh) as usize, 0.0);
        let total: f64 = self
            .cell_mass
            .par_chunks_mut((cw * (band_rows / CELL)) as usize)
            .zip(
                self.block_mass
                    .par_chunks_mut((bw * (band_rows / b)) as usize),
            )
            .enumerate()
            .map(|(band, (cells, blocks))| {
                let mut sum = 0.0f64;
                let first = band as u32 * band_rows;
                for j in first..(first + band_rows).min(h) {
                    let omega = texel_solid_angle(j);
                    let row = &env.texels()[(j * w) as usize..((j + 1) * w) as usize];
                    let cell_row = &mut cells[(((j - first) / CELL) * cw) as usize..];
                    let block_row = &mut blocks[(((j - first) / b) * bw) as usize..];
                    let mut row_total = 0.0f64;
                    // Both sides are powers of two: shifts, not divisions, per texel.
                    let (cell_shift, block_shift) = (CELL.trailing_zeros(), b.trailing_zeros());
                    for (i, &c) in row.iter().enumerate() {
                        let m = mass(c, omega);
                        cell_row[i >> cell_shift] += m;
                        block_row[i >> block_shift] += m;
                        row_total += m as f64;
                    }
                    sum += row_total;
                }
                sum
            })
            .collect::<Vec<f64>>()
            .iter()
            .sum();
        self.bright.clear();
        if ke > 0 && total > 0.0 && total.is_finite() {
            // A texel is bright when a block of b × b such texels would hold 1/(2 K_e) of the
            // mass: the same radiance whatever the map's resolution (a sun upsampled 4× keeps
            // its bright texels, 16× as many, each of 1/16 the mass), as is the cap.
            let threshold = (total / (2.0 * ke as f64 * (b * b) as f64)) as f32;
            let max_bright = Self::MAX_BRIGHT * (b * b) as usize;
            for (k, &cell) in self.cell_mass.iter().enumerate() {
                if cell < threshold {
                    continue;
                }
                let (ci, cj) = (k as u32 % cw, k as u32 / cw);
                for j in cj * CELL..((cj + 1) * CELL).min(h) {
                    let omega = texel_solid_angle(j);
                    for i in ci * CELL..((ci + 1) * CELL).min(w) {
                        let m = mass(env.texel(i, j), omega);
                        if m >= threshold {
                            self.bright.push((j * w + i, m));
                        }
                    }
                }
            }
            if self.bright.len() > max_bright {
                self.bright
                    .select_nth_unstable_by(max_bright, |a, b| b.1.total_cmp(&a.1));
                self.bright.truncate(max_bright);
            }
            // A fixed order (by texel), so that the sums do not depend on the selection's order.
            self.bright.sort_unstable_by_key(|&(t, _)| t);
            for &(t, m) in &self.bright {
                let cell = ((t / w / CELL) * cw + (t % w) / CELL) as usize;
                self.cell_mass[cell] = (self.cell_mass[cell] - m).max(0.0);
            }
        }
        self.width = w;
        self.height = h;
        self.block = b;
        let bright_mass: f64 = self.bright.iter().map(|&(_, m)| m as f64).sum();
        self.bright_cumulative.clear();
        let mut running = 0.0f32;
        self.bright_cumulative
            .extend(self.bright.iter().map(|&(_, m)| {
                running += m;
                running
            }));
        self.bright_mass = bright_mass as f32;
        self.bright_share = if total > 0.0 && total.is_finite() {
            (bright_mass / total) as f32
        } else {
            0.0
        };
        self.mask.clear();
        self.mask
            .resize(((w as usize) * (h as usize)).div_ceil(64), 0);
        for &(t, _) in &self.bright {
            self.mask[(t / 64) as usize] |= 1 << (t % 64);
        }
        // The blocks that hold a bright texel: their rest mass summed again without them (a
        // sun's mass taken off a block's sum would leave its rounding error behind).
        let mut last_block = None;
        for &(t, _) in &self.bright {
            let (bi, bj) = ((t % w) / b, (t / w) / b);
            let block = (bj * bw + bi) as usize;
            if last_block == Some(block) {
                continue;
            }
            last_block = Some(block);
            let mut m = 0.0f32;
            for j in bj * b..(bj + 1) * b {
                let omega = texel_solid_angle(j);
                for i in bi * b..(bi + 1) * b {
                    if !self.is_bright(j * w + i) {
                        m += mass(env.texel(i, j), omega);
                    }
                }
            }
            self.block_mass[block] = m;
        }
        self.pdf_scale.clear();
        self.pdf_scale
            .extend((0..h).map(|j| 1.0 / ((w * h) as f32 * texel_solid_angle(j))));
        // The rest of the map over the blocks, block weights their lum(L) Ω.
        let block_mass = &self.block_mass;
        let fill = |j: u32, row: &mut [f32]| {
            row.copy_from_slice(&block_mass[(j * bw) as usize..((j + 1) * bw) as usize]);
        };
        match &mut self.rest {
            Some(d) => d.rebuild_from_row_fn(bw, bh, fill),
            None => self.rest = Some(Distribution2D::from_row_fn(bw, bh, fill)),
        }
        match (sampler, &mut self.rest_alias) {
            (SamplerKind::Alias, Some(a)) => a.rebuild_from_row_fn(bw, bh, fill),
            (SamplerKind::Alias, None) => {
                self.rest_alias = Some(AliasTable2D::from_row_fn(bw, bh, fill));
            }
            (SamplerKind::BinarySearch, _) => self.rest_alias = None,
        }
        let rest = self.rest.as_ref().expect("built above");
        let rest_empty = rest.integral().is_nan() || rest.integral() <= 0.0;
        self.rest_empty = rest_empty;
        // p'_e in solid angle per block: the block's probability over its solid angle
        // `Ω_block = Ω_row(j; h/b) / (w/b)`.
        block_densities(
            (!rest_empty).then_some(rest),
            bw,
            bh,
            &mut self.rest_density,
        );
        let rest_density = &self.rest_density;
        // p'_e of a direction in texel (i, j): its block's density.
        let pdf_rest = |i: u32, j: u32| rest_density[((j / b) * bw + i / b) as usize];
        let bright = &self.bright;
        let rest_radiance = |i: u32, j: u32| {
            if contains_texel(bright, j * w + i) {
                Vec3::ZERO
            } else {
                env.texel(i, j)
            }
        };

        let dirs = &mut self.dirs;
        dirs.clear();
        let bright_dir_texels = &mut self.bright_dir_texels;
        bright_dir_texels.clear();
        // A direction uniform in solid angle inside bright texel t (its jitter common to all
        // frames), standing for `weight`.
        let mut push_bright = |t: u32, weight: Vec3| {
            let (i, j) = (t % w, t / w);
            let u = SampleRng::new(seed, CRN_FRAME, BRIGHT_POINT, t).next_vec2();
            dirs.push(in_texel(i, j, u), weight);
            bright_dir_texels.push(t);
        };
        if bright.len() <= Self::MAX_BRIGHT_DIRECTIONS {
            // One direction per bright texel, weight L Ω (an unbiased one-sample estimate of the
            // texel's own integral).
            for &(t, _) in bright {
                push_bright(t, env.texel(t % w, t / w) * texel_solid_angle(t / w));
            }
        } else {
            // More bright texels than directions (a sun at 4K covers hundreds): the directions
            // are picked among them by systematic sampling in proportion to their masses
            // `m = lum(L) Ω`, with an offset common to all frames. A texel picked `c` times
            // stands for `c · (Σ_B m / D) · L / lum(L)`, whose expectation over the offset is its
            // own `L Ω`, so the sums stay unbiased; their cost no longer grows with the map.
            let picks = Self::MAX_BRIGHT_DIRECTIONS as u32;
            let offset = SampleRng::new(seed, CRN_FRAME, BRIGHT_POINT, u32::MAX).next_f32();
            let mut counts: Vec<(usize, u32)> = Vec::with_capacity(picks as usize);
            super::systematic(
                bright.len(),
                |k| bright[k].1,
                self.bright_mass,
                picks,
                offset,
                |k, _| match counts.last_mut() {
                    Some((last, c)) if *last == k => *c += 1,
                    _ => counts.push((k, 1)),
                },
            );
            let step = self.bright_mass / picks as f32;
            for (k, c) in counts {
                let t = bright[k].0;
                let l = env.texel(t % w, t / w);
                push_bright(t, l * (c as f32 * step / crate::frame::luminance(l)));
            }
        }

        // The rest of the map: the lattice over its distribution and the lattice on the sphere,
        // one per set, each after its own copy of the bright texels' directions (set 0's shifts
        // are those of a single set).
        let sets = options
            .lattice_sets
            .clamp(1, NormaliserOptions::MAX_LATTICE_SETS);
        let nb = dirs.x.len();
        let uniform_pdf = 1.0 / (4.0 * std::f32::consts::PI);
        for set in 0..sets {
            if set > 0 {
                for j in 0..nb {
                    let d = Vec3::new(dirs.x[j], dirs.y[j], dirs.z[j]);
                    let weight = Vec3::new(dirs.r[j], dirs.g[j], dirs.b[j]);
                    dirs.push(d, weight);
                }
            }
            let mut shifts = SampleRng::new(seed, CRN_FRAME, LATTICE_POINT, set);
            let (shift_e, shift_u) = (shifts.next_vec2(), shifts.next_vec2());
            let mut push_rest = |d: Vec3| {
                let (i, j) = latlong::direction_to_texel(d, w, h);
                let denom = ke as f32 * pdf_rest(i, j) + ku as f32 * uniform_pdf;
                let weight = if denom > 0.0 {
                    rest_radiance(i, j) / denom
                } else {
                    Vec3::ZERO
                };
                dirs.push(d, weight);
            };
            for n in 0..ke {
                // The texel from the lattice point (rows from u.y, its regular coordinate), the
                // direction uniform in solid angle inside it.
                let t = rest.sample(lattice(n, ke, shift_e));
                push_rest(self::in_texel(t.texel.0, t.texel.1, t.frac, bw, bh));
            }
            for n in 0..ku {
                let u = lattice(n, ku, shift_u);
                push_rest(latlong::direction_at(
                    1.0 - 2.0 * u.y,
                    std::f32::consts::TAU * u.x,
                ));
            }
        }
        self.sets = sets;
        self.set_len = dirs.x.len() / sets as usize;
    }

    /// How much the rest of the map (without the bright texels) changed since the last
    /// frame: `Σ |m_t − m_{t−1}| / max(Σ m_t, Σ m_{t−1})` over the rest distribution's blocks,
    /// `m` a block's luminance mass `Σ lum(L') Ω` without the bright texels, with `previous`
    /// built from the last frame's map (1 when the sizes differ). A function of the two maps
    /// alone, so that a weight chosen from it keeps an estimate unbiased; at 1 texel a block,
    /// the texels' L1 change.
    pub fn rest_change(&self, previous: &SharedDirections) -> f32 {
        if previous.size() != self.size()
            || previous.block != self.block
            || previous.block_mass.len() != self.block_mass.len()
        {
            return 1.0;
        }
        let (change, now, before) = self
            .block_mass
            .par_chunks(1 << 12)
            .zip(previous.block_mass.par_chunks(1 << 12))
            .map(|(a, b)| {
                let (mut d, mut sa, mut sb) = (0.0f64, 0.0f64, 0.0f64);
                for (&ma, &mb) in a.iter().zip(b) {
                    let (ma, mb) = (ma as f64, mb as f64);
                    d += (ma - mb).abs();
                    sa += ma;
                    sb += mb;
                }
                (d, sa, sb)
            })
            .reduce(|| (0.0, 0.0, 0.0), |x, y| (x.0 + y.0, x.1 + y.1, x.2 + y.2));
        let mass = now.max(before);
        if mass > 0.0 && mass.is_finite() {
            (change / mass) as f32
        } else if change == 0.0 {
            0.0
        } else {
            1.0
        }
    }

    /// The side in texels of the blocks the rest distribution is built over ([`rest_block`]).
    pub fn rest_block(&self) -> u32 {
        self.block
    }

    /// The rest distribution's density in solid angle per block (row-major over the
    /// `W/b × H/b` blocks; 0 where the rest carries no light).
    pub fn rest_densities(&self) -> &[f32] {
        &self.rest_density
    }

    /// Every shared direction with its weight `w_j,c`, set after set ([`Self::set_len`] each),
    /// in each the bright texels' first (one each), in the order the cosine sums add them.
    pub fn directions(&self) -> impl Iterator<Item = (Vec3, Vec3)> + '_ {
        let d = &self.dirs;
        (0..d.x.len()).map(move |j| {
            (
                Vec3::new(d.x[j], d.y[j], d.z[j]),
                Vec3::new(d.r[j], d.g[j], d.b[j]),
            )
        })
    }

    /// The bright texels (linear index, ascending) with their luminance masses `lum(L) Ω`.
    pub fn bright_texels(&self) -> &[(u32, f32)] {
        &self.bright
    }

    /// The bright texels as a bit per linear texel `t` (bit `t % 64` of word `t / 64`).
    pub fn bright_mask(&self) -> &[u64] {
        &self.mask
    }

    /// The bright texels' luminance mass `Σ_B lum(L) Ω`.
    pub fn bright_mass(&self) -> f32 {
        self.bright_mass
    }

    /// Per row `j`, `1 / (W H Ω_j)`: the rest distribution's density in `[0,1)²` to solid angle.
    pub fn pdf_scale(&self) -> &[f32] {
        &self.pdf_scale
    }

    /// The distribution `p'_e` of the map without its bright texels; `None` when that rest
    /// carries no light.
    pub fn rest_distribution(&self) -> Option<&Distribution2D> {
        self.rest.as_ref().filter(|_| !self.rest_empty)
    }

    /// The bright texels' share of the map's luminance mass `Σ lum(L) Ω`.
    pub fn bright_share(&self) -> f32 {
        self.bright_share
    }

    /// The number of bright texels taken apart in the current frame.
    pub fn bright_count(&self) -> usize {
        self.bright.len()
    }

    /// The shared directions that stand for the bright texels: one per bright texel while
    /// there are at most [`Self::MAX_BRIGHT_DIRECTIONS`], else that many picked among them.
    pub fn bright_direction_count(&self) -> usize {
        self.bright_dir_texels.len()
    }

    /// The bright texels' directions with their weights (`L Ω` with one direction per texel).
    fn bright_directions(&self) -> impl Iterator<Item = (Vec3, Vec3)> + '_ {
        let d = &self.dirs;
        (0..self.bright_dir_texels.len()).map(move |j| {
            (
                Vec3::new(d.x[j], d.y[j], d.z[j]),
                Vec3::new(d.r[j], d.g[j], d.b[j]),
            )
        })
    }

    /// Whether linear texel `t` is one of the bright texels.
    #[inline]
    pub fn is_bright(&self, t: u32) -> bool {
        self.mask
            .get((t / 64) as usize)
            .is_some_and(|bits| bits & (1 << (t % 64)) != 0)
    }

    /// The size of the map the set was built from.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The density in solid angle of the rest distribution `p'_e` (the map without its bright
    /// texels, block probability ∝ `lum(L) Ω`, uniform in solid angle inside a block) at a
    /// direction in linear texel `t`; 0 on a bright texel or where the rest carries no light.
    #[inline]
    pub fn rest_pdf(&self, t: u32) -> f32 {
        if self.rest.is_none() || self.rest_empty || self.is_bright(t) {
            return 0.0;
        }
        let (i, j) = (t % self.width, t / self.width);
        let b = self.block;
        self.rest_density[((j / b) * (self.width / b) + i / b) as usize]
    }

    /// A direction from `p'_e` for `u ∈ [0,1)²`, with its linear texel and density in solid
    /// angle; `None` when the rest of the map carries no light.
    #[inline]
    pub fn sample_rest(&self, u: Vec2) -> Option<(Vec3, u32, f32)> {
        let rest = self.rest.as_ref()?;
        if self.rest_empty {
            return None;
        }
        let s = match &self.rest_alias {
            Some(alias) => alias.sample(u),
            None => rest.sample(u),
        };
        let (i, j) = s.texel;
        let (w, h) = (self.width, self.height);
        let d = in_texel(i, j, s.frac, w / self.block, h / self.block);
        // The texel the direction maps back to (rounding can move a direction on a texel's
        // edge into its neighbour; the density is that texel's, so the pair stays consistent).
        let (ti, tj) = latlong::direction_to_texel(d, w, h);
        let t = tj * w + ti;
        let pdf = self.rest_pdf(t);
        if pdf > 0.0 { Some((d, t, pdf)) } else { None }
    }

    /// A direction from the bright texels alone, texel `k` with probability `m_k / Σ_B m`
    /// (`m = lum(L) Ω`) and uniform in solid angle inside it, with its linear texel; `None`
    /// without bright texels.
    pub fn sample_bright(&self, u: Vec2) -> Option<(Vec3, u32)> {
        if self.bright.is_empty() || self.bright_mass.is_nan() || self.bright_mass <= 0.0 {
            return None;
        }
        let target = u.x * self.bright_mass;
        // The first texel whose running sum of masses passes the target (a binary search over
        // the running sums, which are added in texel order as a scan would add them).
        let ends = &self.bright_cumulative;
        let (pick, cumulative) = match ends.partition_point(|&c| c <= target) {
            k if k == ends.len() => (k - 1, ends[k - 1]),
            0 => (0, 0.0),
            k => (k, ends[k - 1]),
        };
        let (t, m) = self.bright[pick];
        let frac_x = ((target - cumulative) / m).clamp(0.0, 1.0 - f32::EPSILON / 2.0);
        let (w, h) = (self.width, self.height);
        let d = in_texel(t % w, t / w, Vec2::new(frac_x, u.y), w, h);
        let (ti, tj) = latlong::direction_to_texel(d, w, h);
        Some((d, tj * w + ti))
    }

    /// The density in solid angle of [`Self::sample_bright`] at a direction in linear texel `t`:
    /// `lum(L_t) / Σ_B m` on a bright texel, else 0.
    pub fn bright_pdf(&self, t: u32) -> f32 {
        if !self.is_bright(t) {
            return 0.0;
        }
        match self.bright.binary_search_by_key(&t, |&(texel, _)| texel) {
            Ok(k) => {
                let j = t / self.width;
                // m / Ω with Ω = 1 / (W H pdf_scale_j).
                let omega = 1.0 / ((self.width * self.height) as f32 * self.pdf_scale[j as usize]);
                self.bright[k].1 / omega / self.bright_mass
            }
            Err(_) => 0.0,
        }
    }

    /// The bright texels' terms at `p`, `g_k = f_r cos θ · L_k Ω_k` (RGB, one direction each,
    /// 0 below either horizon), into `out` (cleared first), with their directions; returns
    /// their sum `G`.
    pub fn bright_terms(&self, p: &SurfacePoint, out: &mut Vec<(Vec3, Vec3)>) -> Vec3 {
        out.clear();
        let mut sum = Vec3::ZERO;
        for (_, wi, g) in self.bright_term_iter(p) {
            sum += g;
            out.push((wi, g));
        }
        sum
    }

    /// [`Self::bright_terms`] with each term's texel: `(texel, direction, g_k)` for the bright
    /// texels whose term is not 0, in ascending texel order; returns `G`.
    pub fn bright_terms_by_texel(
        &self,
        p: &SurfacePoint,
        out: &mut Vec<(u32, Vec3, Vec3)>,
    ) -> Vec3 {
        out.clear();
        let mut sum = Vec3::ZERO;
        for term in self.bright_term_iter(p) {
            sum += term.2;
            out.push(term);
        }
        sum
    }

    /// The bright texels' nonzero terms at `p`, `(texel, direction, g_k)`, in texel order.
    fn bright_term_iter<'a>(
        &'a self,
        p: &'a SurfacePoint,
    ) -> impl Iterator<Item = (u32, Vec3, Vec3)> + 'a {
        self.bright_dir_texels
            .iter()
            .zip(self.bright_directions())
            .map(|(&t, (wi, weight))| (t, wi, super::kernel::f_cos(p, wi) * weight))
            .filter(|&(_, _, g)| g != Vec3::ZERO)
    }

    /// The number of shared directions, over all sets.
    pub fn len(&self) -> usize {
        self.dirs.x.len()
    }

    /// The lattice sets `S` of the frame.
    pub fn sets(&self) -> u32 {
        self.sets.max(1)
    }

    /// The directions in each set: the bright texels' then the set's lattice.
    pub fn set_len(&self) -> usize {
        self.set_len
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.dirs.x.is_empty()
    }

    /// `Ê_c(n_s, n_g) = Σ_j max(0, n_s·ω_j) [n_g·ω_j > 0] w_j,c` over the directions of set
    /// `set` (module documentation).
    pub fn cosine_sum(&self, set: u32, shading_normal: Vec3, geometric_normal: Vec3) -> Vec3 {
        self.cosine_sum_from(set, 0, shading_normal, geometric_normal)
    }

    /// `Ê_c` without the bright texels' directions: the rest of the map alone.
    pub fn cosine_sum_rest(&self, set: u32, shading_normal: Vec3, geometric_normal: Vec3) -> Vec3 {
        self.cosine_sum_from(
            set,
            self.bright_dir_texels.len(),
            shading_normal,
            geometric_normal,
        )
    }

    /// The cosine-weighted sum over the directions of set `set` from its index `start` on.
    fn cosine_sum_from(
        &self,
        set: u32,
        start: usize,
        shading_normal: Vec3,
        geometric_normal: Vec3,
    ) -> Vec3 {
        // LANES independent partial sums, so that the loop vectorises (a single running sum
        // would fix the order of the additions); the lanes are added in a fixed order.
        const LANES: usize = 8;
        let (n, m) = (shading_normal, geometric_normal);
        let d = &self.dirs;
        let first = (set.min(self.sets() - 1) as usize) * self.set_len;
        let len = self.set_len.saturating_sub(start);
        let start = first + start;
        let (mut r, mut g, mut b) = ([0.0f32; LANES], [0.0f32; LANES], [0.0f32; LANES]);
        let term = |j: usize| {
            let (x, y, z) = (d.x[j], d.y[j], d.z[j]);
            let cos_s = n.x * x + n.y * y + n.z * z;
            let cos_g = m.x * x + m.y * y + m.z * z;
            if cos_s > 0.0 && cos_g > 0.0 {
                cos_s
            } else {
                0.0
            }
        };
        let whole = len - len % LANES;
        for base in (start..start + whole).step_by(LANES) {
            for k in 0..LANES {
                let j = base + k;
                let c = term(j);
                r[k] += c * d.r[j];
                g[k] += c * d.g[j];
                b[k] += c * d.b[j];
            }
        }
        for j in start + whole..start + len {
            let c = term(j);
            r[0] += c * d.r[j];
            g[0] += c * d.g[j];
            b[0] += c * d.b[j];
        }
        let sum = |a: [f32; LANES]| a.iter().sum::<f32>();
        Vec3::new(sum(r), sum(g), sum(b))
    }
}

/// The direction at position `frac ∈ [0,1)²` inside texel `(i, j)` of a `w × h` map, uniform in
/// solid angle: `φ = 2π (i + frac.x) / w`, `cos θ` linear in `frac.y` between the row's bounds.
#[inline]
fn in_texel(i: u32, j: u32, frac: Vec2, w: u32, h: u32) -> Vec3 {
    let cos_row = |j: u32| (std::f32::consts::PI * j as f32 / h as f32).cos();
    let cos_theta = cos_row(j) + (cos_row(j + 1) - cos_row(j)) * frac.y;
    latlong::direction_at(
        cos_theta,
        std::f32::consts::TAU * (i as f32 + frac.x) / w as f32,
    )
}

/// The density in solid angle of `dist` (over the `bw × bh` blocks of a lat-long map, a
/// direction uniform in solid angle inside its block) per block, row-major, into `out`: the
/// block's probability over its solid angle `Ω_row(j; bh) / bw`. All 0 without `dist`.
fn block_densities(dist: Option<&Distribution2D>, bw: u32, bh: u32, out: &mut Vec<f32>) {
    out.clear();
    out.resize((bw * bh) as usize, 0.0);
    let Some(dist) = dist else {
        return;
    };
    let count = (bw * bh) as f32;
    out.par_chunks_mut(bw as usize)
        .enumerate()
        .for_each(|(j, row)| {
            let j = j as u32;
            let scale = 1.0 / (count * (latlong::row_solid_angle(j, bh) / bw as f32));
            for (i, d) in row.iter_mut().enumerate() {
                *d = dist.cell_pdf(i as u32, j) * scale;
            }
        });
}

/// Whether linear texel `t` is among `bright` (sorted by texel).
fn contains_texel(bright: &[(u32, f32)], t: u32) -> bool {
    bright.binary_search_by_key(&t, |&(texel, _)| texel).is_ok()
}

/// A per-worker cache of the shared part for the last normals seen in each lattice set: points
/// of one flat surface share it exactly.
#[derive(Clone, Debug, Default)]
pub struct CosineCache {
    /// Per lattice set, the normals and the sum last computed.
    entries: Vec<Option<(CosineKey, Vec3)>>,
}

/// What a cached sum was computed for: the shading and geometric normals, and whether the
/// bright texels were included.
type CosineKey = (Vec3, Vec3, bool);

impl CosineCache {
    /// `shared.cosine_sum(set, n_s, n_g)` (`include_bright`) or
    /// `shared.cosine_sum_rest(set, n_s, n_g)`, from the cache when the normals are bit-for-bit
    /// the last ones of the same set.
    #[inline]
    pub fn get(
        &mut self,
        shared: &SharedDirections,
        set: u32,
        n_s: Vec3,
        n_g: Vec3,
        include_bright: bool,
    ) -> Vec3 {
        let key = (n_s, n_g, include_bright);
        let k = set as usize;
        if self.entries.len() <= k {
            self.entries.resize(k + 1, None);
        }
        match self.entries[k] {
            Some((cached, value)) if cached == key => value,
            _ => {
                let value = if include_bright {
                    shared.cosine_sum(set, n_s, n_g)
                } else {
                    shared.cosine_sum_rest(set, n_s, n_g)
                };
                self.entries[k] = Some((key, value));
                value
            }
        }
    }

    /// Forgets the cached values (a new frame).
    pub fn clear(&mut self) {
        self.entries.clear();
    }
}

/// Where the rest of the map gained light since the last frame: a distribution over the rest
/// distribution's blocks with probability `∝ (m_t − m_{t−1})⁺` (`m` a block's luminance mass
/// without the bright texels), a direction uniform in solid angle inside its block. The
/// particle filter draws some of its births from it, so that a light switching on is found in
/// the frame it appears instead of by the few births the whole map's distribution sends its
/// way (whose noisy share of the appearing mass biased the new light's shadow, +0.5% to +1.2%
/// at 2–16 particles as an area light switched on). It is one more technique of the births'
/// balance heuristic, never the only one: the whole map's distribution covers every direction
/// lit now, so the births stay unbiased whatever this one misses.
#[derive(Clone, Debug, Default)]
pub struct Appearing {
    distribution: Option<Distribution2D>,
    /// Density in solid angle per block, row-major.
    density: Vec<f32>,
    gained: Vec<f32>,
    block: u32,
    width: u32,
    height: u32,
    active: bool,
}

impl Appearing {
    /// The least share of this frame's rest mass that must have appeared for the distribution
    /// to be used: below it the whole map's distribution finds the new light well enough.
    pub const MIN_SHARE: f64 = 0.01;

    /// Rebuilds the distribution from this frame's and the last frame's shared directions
    /// (their blocks' masses); inactive when the sizes or blocks differ or too little appeared.
    /// A function of the two maps alone.
    pub fn rebuild(&mut self, now: &SharedDirections, previous: &SharedDirections) {
        self.active = false;
        if now.size() != previous.size()
            || now.block != previous.block
            || now.block_mass.len() != previous.block_mass.len()
            || now.block == 0
        {
            return;
        }
        let (w, h, b) = (now.width, now.height, now.block);
        let (bw, bh) = (w / b, h / b);
        self.gained.clear();
        self.gained.extend(
            now.block_mass
                .iter()
                .zip(&previous.block_mass)
                .map(|(&a, &p)| (a - p).max(0.0)),
        );
        let gained: f64 = self.gained.iter().map(|&g| g as f64).sum();
        let mass: f64 = now.block_mass.iter().map(|&m| m as f64).sum();
        if !(gained > 0.0 && gained.is_finite() && gained >= Self::MIN_SHARE * mass) {
            return;
        }
        let g = &self.gained;
        let fill = |j: u32, row: &mut [f32]| {
            row.copy_from_slice(&g[(j * bw) as usize..((j + 1) * bw) as usize]);
        };
        match &mut self.distribution {
            Some(d) => d.rebuild_from_row_fn(bw, bh, fill),
            None => self.distribution = Some(Distribution2D::from_row_fn(bw, bh, fill)),
        }
        let dist = self.distribution.as_ref().expect("built above");
        if dist.integral().is_nan() || dist.integral() <= 0.0 {
            return;
        }
        block_densities(Some(dist), bw, bh, &mut self.density);
        (self.block, self.width, self.height) = (b, w, h);
        self.active = true;
    }

    /// Marks the distribution unused for this frame.
    pub fn clear(&mut self) {
        self.active = false;
    }

    /// Whether this frame uses the distribution.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// The density in solid angle at a direction in linear texel `t` (0 when inactive).
    #[inline]
    pub fn pdf(&self, t: u32) -> f32 {
        if !self.active {
            return 0.0;
        }
        let (i, j, b) = (t % self.width, t / self.width, self.block);
        self.density[((j / b) * (self.width / b) + i / b) as usize]
    }

    /// A direction for `u ∈ [0,1)²` with its linear texel; `None` when inactive.
    pub fn sample(&self, u: Vec2) -> Option<(Vec3, u32)> {
        if !self.active {
            return None;
        }
        let dist = self.distribution.as_ref()?;
        let s = dist.sample(u);
        let (w, h, b) = (self.width, self.height, self.block);
        let d = in_texel(s.texel.0, s.texel.1, s.frac, w / b, h / b);
        let (ti, tj) = latlong::direction_to_texel(d, w, h);
        Some((d, tj * w + ti))
    }

    /// The distribution over the blocks (for the GPU's tables), when active.
    pub fn distribution(&self) -> Option<&Distribution2D> {
        self.distribution.as_ref().filter(|_| self.active)
    }

    /// The density in solid angle per block (for the GPU's tables).
    pub fn densities(&self) -> &[f32] {
        &self.density
    }
}

/// The last frame's part in this frame's residual ("Carried residual" in the module
/// documentation).
#[derive(Clone, Copy)]
pub struct Carry<'a> {
    /// The rest of the last frame's map (without its bright texels), of this frame's size.
    pub previous: Texels<'a>,
    /// `α_t`: the weight of the last frame's estimate.
    pub alpha: f32,
}

impl<'a> Carry<'a> {
    /// The carry into the frame of `env` (with shared directions `shared`) from the last frame
    /// `previous_env` (with `previous`): weight `α_t = memory · max(0, 1 − c / c₀)` from the
    /// rest's change `c` ([`SharedDirections::rest_change`], `c₀` =
    /// [`RESIDUAL_CHANGE_SCALE`]). `None` when that weight is 0 or the sizes differ.
    pub fn between(
        shared: &SharedDirections,
        previous: &'a SharedDirections,
        previous_env: &'a EnvFrame,
        memory: f32,
    ) -> Option<Carry<'a>> {
        if memory.is_nan() || memory <= 0.0 {
            return None;
        }
        let change = shared.rest_change(previous);
        let alpha = memory.min(NormaliserOptions::MAX_MEMORY)
            * (1.0 - change / RESIDUAL_CHANGE_SCALE).max(0.0);
        (alpha > 0.0).then(|| Carry {
            previous: Texels::rest(previous_env, previous),
            alpha,
        })
    }
}

/// What the normaliser reads in one frame.
#[derive(Clone, Copy)]
pub struct FrameNormaliser<'a> {
    /// The frame.
    pub input: &'a FrameInput<'a>,
    /// Its shared directions.
    pub shared: &'a SharedDirections,
    /// The seed of the residual's samples.
    pub seed: u32,
    /// The `frame` key of the residual's samples: [`FrameNormaliser::CRN_FRAME`] for common
    /// random numbers across frames, else the frame's position (fresh numbers, for a carried
    /// residual); [`NormaliserOptions::residual_frame`] picks it.
    pub frame_key: u32,
    /// Residual samples per glossy point.
    pub residual: u32,
    /// Whether `Ẑ_c` includes the bright texels (the whole map); without, it is the integral
    /// over the rest of the map alone.
    pub include_bright: bool,
    /// The last frame's residual, when it is carried over.
    pub carry: Option<Carry<'a>>,
}

/// The normaliser's estimate at one point.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Normalised {
    /// `Ẑ_c`.
    pub z: Vec3,
    /// Integrand evaluations beyond the shared set.
    pub evaluations: u32,
    /// The estimate of the residual over the rest of the map, `R̂_t`, for the next frame's
    /// carry.
    pub rest_residual: Vec3,
}

impl FrameNormaliser<'_> {
    /// The `frame` key of residual samples under common random numbers.
    pub const CRN_FRAME: u32 = CRN_FRAME;

    /// `Ẑ_c` at surface point `p` with index `point` (module documentation); `carried` is the
    /// point's `R̂_{t−1}` (read only with a [`Carry`]).
    pub fn estimate(
        &self,
        p: &SurfacePoint,
        point: u32,
        cache: &mut CosineCache,
        carried: Vec3,
    ) -> Normalised {
        if p.wo.z <= 0.0 {
            return Normalised::default();
        }
        let kd = p.material.lambertian_part();
        let base = if kd == Vec3::ZERO {
            Vec3::ZERO
        } else {
            kd * cache.get(
                self.shared,
                lattice_set(self.seed, point, self.shared.sets()),
                p.basis.normal,
                p.geometric_normal,
                self.include_bright,
            )
        };
        if p.material.is_lambertian() || self.residual == 0 {
            return Normalised {
                z: base,
                ..Normalised::default()
            };
        }
        let (bright, rest) = self.residual(p, kd, point, carried);
        Normalised {
            z: base + bright + rest,
            evaluations: self.residual,
            rest_residual: rest,
        }
    }

    /// The estimate of `∫ (f − k_d) cos θ L dω`, as its two parts: per direction on the bright
    /// texels (0 unless they are included), and by the balance heuristic over the rest from `n`
    /// samples, `⌊n/2⌋` from the frame's rest distribution and the rest from the BRDF (which
    /// covers every direction the BRDF reflects into, so one sample suffices), carrying
    /// `carried` over when the frame has a [`Carry`].
    fn residual(&self, p: &SurfacePoint, kd: Vec3, point: u32, carried: Vec3) -> (Vec3, Vec3) {
        let (seed, n) = (self.seed, self.residual);
        let material = &p.material;
        // (f − k_d) cos θ at a world direction, 0 below either horizon.
        let residual_at = |wi: Vec3, f_pdf: Option<(Vec3, f32)>| {
            let local = p.basis.to_local(wi);
            if local.z <= 0.0 || wi.dot(p.geometric_normal) <= 0.0 {
                return None;
            }
            let (f, pdf) = f_pdf.unwrap_or_else(|| material.eval_pdf(p.wo, local));
            Some(((f - kd) * local.z, pdf))
        };
        // The bright texels, one direction each (as in the shared part).
        let mut bright = Vec3::ZERO;
        if self.include_bright {
            for (wi, weight) in self.shared.bright_directions() {
                if let Some((r, _)) = residual_at(wi, None) {
                    bright += r * weight;
                }
            }
        }
        // The rest by the balance heuristic over the rest distribution p'_e and the BRDF; a
        // direction in a bright texel counts 0 here (it is counted above). With a carry, the
        // same directions also estimate the last frame's rest residual F_{t−1}.
        let shared = self.shared;
        let texels = Texels::rest(self.input.env, shared);
        let n_env = n / 2;
        let n_brdf = n - n_env;
        let (ne, nb) = (n_env as f32, n_brdf as f32);
        let (mut now, mut before) = (Vec3::ZERO, Vec3::ZERO);
        for s in 0..n {
            let mut rng = SampleRng::new(seed, self.frame_key, point, RESIDUAL_SAMPLE + s);
            let (u, v) = (rng.next_vec2(), rng.next_vec2());
            let (wi, texel, f_pdf, pdf_env) = if s < n_env {
                let Some(e) = texels.sample(u) else {
                    continue;
                };
                (e.direction, e.texel, None, e.pdf)
            } else {
                let Some(b) = material.sample(p.wo, u, v.x) else {
                    continue;
                };
                let wi = p.basis.to_world(b.wi);
                let texel = texels.index(wi);
                (wi, texel, Some((b.f, b.pdf)), texels.pdf(texel, wi))
            };
            let radiance = texels.radiance(texel);
            let previous = self
                .carry
                .map_or(Vec3::ZERO, |c| c.previous.radiance(texel));
            if radiance == Vec3::ZERO && previous == Vec3::ZERO {
                continue;
            }
            let Some((term, pdf_brdf)) = residual_at(wi, f_pdf) else {
                continue;
            };
            let denom = ne * pdf_env + nb * pdf_brdf;
            if denom > 0.0 {
                now += term * radiance / denom;
                before += term * previous / denom;
            }
        }
        let rest = match self.carry {
            Some(c) if c.alpha > 0.0 => now + c.alpha * (carried - before),
            _ => now,
        };
        (bright, rest)
    }
}

#[cfg(test)]
mod tests {
    use super::rest_block;

    #[test]
    fn rest_blocks_keep_the_rest_distribution_at_most_1024_across() {
        for (w, h, b) in [
            (1024, 512, 1),
            (512, 256, 1),
            (2048, 1024, 2),
            (4096, 2048, 4),
            (3840, 1920, 4),
            (8192, 4096, 8),
            // Sides the power of two does not divide: the largest one that does.
            (4098, 2049, 1),
            (4100, 2050, 2),
            (1025, 512, 1),
        ] {
            assert_eq!(rest_block(w, h), b, "{w}x{h}");
            assert!(w.is_multiple_of(b) && h.is_multiple_of(b));
        }
    }
}
