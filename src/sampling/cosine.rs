//! Environment sampling weighted by a bound on the cosine at the shading normal: the
//! `--env-cosine` tables of an [`super::env::EnvDistribution`].
//!
//! The luminance distribution `p(ω) ∝ L̄(ω)` ignores the cosine `max(0, n·ω)` of the point
//! it lights: a diffuse point spends the samples that land below its horizon for nothing, and
//! the cosine's variation over the rest stays in the estimate. Exact product sampling
//! `p ∝ L̄(ω) max(0, n·ω)` needs a distribution per normal. These tables build one per *cell*
//! of normals instead, with the cosine replaced by a bound that holds over the whole cell.
//!
//! ## The density
//! The map's texels are grouped into `B` blocks (a grid of up to 64 × 32 rectangles in lat-long
//! coordinates), and the sphere of normals into the `K × K` cells of an octahedral grid around
//! +Y ([`NORMAL_GRID`]; odd, so that the normal +Y of a level floor lies at a cell's centre).
//! Each block `b` and each cell `k` has a bounding cone, an axis and a half-angle (`β_b`, `α_k`)
//! taken from points along its boundary with a margin for the gaps between them. For every
//! normal `n` of cell `k` and every direction `ω` of block `b`, the angle between them is at
//! least `γ_kb = ∠(axis_k, axis_b) − α_k − β_b`, so
//!
//! ```text
//! max(0, n·ω) ≤ c_kb = 1 if γ_kb ≤ 0, cos γ_kb if 0 < γ_kb < π/2, 0 otherwise.
//! ```
//!
//! A point whose shading normal lies in cell `k` draws a block with probability
//! `c_kb S_b / Σ_b' c_kb' S_b'` (`S_b = Σ_{texels t of b} L̄_t ΔΩ_t`), then a texel of the block
//! with probability `L̄_t ΔΩ_t / S_b` and a direction uniform in solid angle inside the texel, as
//! the plain distribution does. The density in solid angle is therefore
//!
//! ```text
//! pdf_k(ω) = c_kb L̄(texel(ω)) / Σ_b' c_kb' S_b'       (b the block of ω's texel),
//! ```
//!
//! the plain distribution's density times the block's bound, renormalised. It is positive
//! wherever the integrand `f L cos V` can be (`c_kb > 0` wherever a normal of the cell sees
//! the block above its horizon, and `L̄ > 0` wherever the radiance is not zero, up to the
//! subnormal luminance the plain distribution also counts as zero), so the
//! estimators that use it stay unbiased; and the ratio `cos / c_kb ≤ 1` keeps the weights of a
//! diffuse point bounded by the normaliser. A block that no normal of the cell can see is never
//! drawn. An all-zero map gives weights `ΔΩ_t` (uniform in solid angle within the bound).
//!
//! ## Level cells
//! A normal along `±Y` (a level floor or ceiling: no x or z component) needs no bound. The
//! cosine `max(0, ±cos θ)` is then a function of the map's row alone, so the exact product
//! factors by rows: such a point, in the level cell [`NormalCell::level_or_grid`] gives it
//! (the per-frame estimators use it under environment sampling alone), draws a texel row with probability `S_j C̄_j / Σ_j' S_j' C̄_j'`
//! (`S_j` the row's sum of `L̄ ΔΩ`, `C̄_j` the mean of `max(0, ±cos θ)` over the row), a block of
//! the row and a texel of the block by luminance, and a direction uniform in the texel:
//! `pdf = C̄_j L̄ / Σ_j' S_j' C̄_j'`. Nothing lands below the horizon, and the weight
//! `cos θ / C̄_j` is within a row's width of 1. The same sums give the level surface's
//! unshadowed integral `∫ L max(0, ±ω_y) dω = Σ_j (Σ_i L_ij) ΔΩ_j C̄_j` exactly (the map is
//! constant over a texel), which the per-frame estimators use as a control variate at a
//! Lambertian point (see [`crate::estimator::per_frame`]).
//!
//! The four nested choices (block row, block column, row, column) invert the two uniforms
//! monotonically, level by level, each rescaling what is left of its uniform for the next, so
//! a stratified set of uniforms ([`super::sobol`]) stays stratified over the blocks and within
//! them. The bounds are geometry (the map's size alone) and are computed once; a frame costs
//! one pass over its texels and `K² B` products.
//!
//! ## References
//! - P. Clarberg, W. Jarosz, T. Akenine-Möller, H. W. Jensen, "Wavelet Importance Sampling:
//!   Efficiently Evaluating Products of Complex Functions", ACM TOG 24(3), 2005 (product
//!   sampling of environment × BRDF × cosine).
//! - Z. H. Cigolle, S. Donow, D. Evangelakos, M. Mara, M. McGuire, Q. Meyer, "A Survey of
//!   Efficient Representations for Independent Unit Vectors", JCGT 3(2), 2014 (the octahedral
//!   map of the normals).

use super::distribution::{BATCH, ONE_MINUS_EPSILON, sanitise};
use super::latlong::{direction_at, row_edge_cosines};
use crate::frame::{EnvFrame, luminance};
use glam::{Vec2, Vec3};
use rayon::prelude::*;
use std::f32::consts::{FRAC_PI_2, PI, TAU};

/// Cells per side of the octahedral grid of normals: `NORMAL_GRID²` cells, each about 5.5° across.
pub const NORMAL_GRID: u32 = 33;
/// The most block columns and block rows of a map.
const BLOCK_COLUMNS: u32 = 64;
const BLOCK_ROWS: u32 = 32;
/// Points per edge of a cell's or a block's boundary when its bounding cone is measured.
const BOUNDARY_POINTS: u32 = 24;

/// The cells of the octahedral grid.
const GRID_CELLS: u32 = NORMAL_GRID * NORMAL_GRID;

/// The cell that a shading normal falls in: one of the octahedral grid's, or one of the two
/// *level* cells that hold the normals along `+Y` and `−Y` exactly (a level floor or ceiling),
/// which draw from the cosine-weighted distribution.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct NormalCell(u32);

impl NormalCell {
    /// The octahedral grid cell of unit normal `n` (shading normals are finite unit vectors; a
    /// non-finite one still gets a cell, not a panic).
    #[inline]
    pub fn of(n: Vec3) -> Self {
        let p = oct_encode(n);
        let k = NORMAL_GRID as f32;
        let cell = |x: f32| (((x + 1.0) * 0.5 * k) as u32).min(NORMAL_GRID - 1);
        NormalCell(cell(p.y) * NORMAL_GRID + cell(p.x))
    }

    /// A level cell for a normal along `±Y` (no x or z component: an interpolated normal's
    /// length may round away from 1, which does not move its horizon), else [`Self::of`].
    /// The per-frame estimators use it for environment sampling alone, where the level cell's
    /// exact cosine comes with the exact unshadowed integral.
    #[inline]
    pub fn level_or_grid(n: Vec3) -> Self {
        if n.x == 0.0 && n.z == 0.0 && n.y != 0.0 {
            NormalCell(if n.y > 0.0 {
                GRID_CELLS
            } else {
                GRID_CELLS + 1
            })
        } else {
            Self::of(n)
        }
    }

    /// The cell's index: `0..NORMAL_GRID²` for the grid, then `+Y` and `−Y`.
    pub fn index(self) -> usize {
        self.0 as usize
    }

    /// `Some(0)` for the `+Y` level cell, `Some(1)` for `−Y`, `None` for a grid cell.
    #[inline]
    fn level(self) -> Option<usize> {
        self.0.checked_sub(GRID_CELLS).map(|s| s as usize)
    }
}

/// `±1` with the sign of `x` (`+1` for `±0`).
#[inline]
fn sign(x: f32) -> f32 {
    if x < 0.0 { -1.0 } else { 1.0 }
}

/// The octahedral coordinates in `[-1, 1]²` of unit vector `n`, around +Y: the upper
/// hemisphere fills the diamond `|x| + |z| ≤ 1`, the lower one is folded into the corners.
#[inline]
fn oct_encode(n: Vec3) -> Vec2 {
    let s = n.x.abs() + n.y.abs() + n.z.abs();
    let (x, z) = (n.x / s, n.z / s);
    if n.y >= 0.0 {
        Vec2::new(x, z)
    } else {
        Vec2::new((1.0 - z.abs()) * sign(x), (1.0 - x.abs()) * sign(z))
    }
}

/// The unit vector at octahedral coordinates `p` (the inverse of [`oct_encode`]).
fn oct_decode(p: Vec2) -> Vec3 {
    let y = 1.0 - p.x.abs() - p.y.abs();
    let (x, z) = if y >= 0.0 {
        (p.x, p.y)
    } else {
        ((1.0 - p.y.abs()) * sign(p.x), (1.0 - p.x.abs()) * sign(p.y))
    };
    Vec3::new(x, y, z).normalize()
}

/// The angle between unit vectors, robust near 0 and π.
fn angle(a: Vec3, b: Vec3) -> f32 {
    2.0 * ((a - b).length() * 0.5).clamp(0.0, 1.0).asin()
}

/// The half-angle of a cone around `axis` that holds the region bounded by the closed curve
/// `boundary`, sampled densely: the farthest sample plus the largest gap between neighbours
/// (a point of the curve between two samples is closer than that to one of them) and a
/// rounding margin. The farthest point of a region that does not hold `−axis` lies on its
/// boundary; a region that does (a block a full band wide) has `−axis` on its sampled seam, so
/// the half-angle reaches π and the bound is 1.
fn cone_half_angle(axis: Vec3, boundary: &[Vec3]) -> f32 {
    let far = boundary.iter().map(|&d| angle(axis, d)).fold(0.0, f32::max);
    let gap = boundary
        .iter()
        .zip(boundary.iter().cycle().skip(1))
        .map(|(&a, &b)| angle(a, b))
        .fold(0.0, f32::max);
    far + gap + 1.0e-3
}

/// Points along the boundary of the rectangle `[x0, x1] × [y0, y1]`, counter-clockwise, mapped
/// by `f`.
fn rectangle_boundary(x: (f32, f32), y: (f32, f32), f: impl Fn(f32, f32) -> Vec3) -> Vec<Vec3> {
    let n = BOUNDARY_POINTS;
    let lerp = |a: f32, b: f32, t: u32| a + (b - a) * (t as f32 / n as f32);
    let mut out = Vec::with_capacity(4 * n as usize);
    for t in 0..n {
        out.push(f(lerp(x.0, x.1, t), y.0));
    }
    for t in 0..n {
        out.push(f(x.1, lerp(y.0, y.1, t)));
    }
    for t in 0..n {
        out.push(f(lerp(x.1, x.0, t), y.1));
    }
    for t in 0..n {
        out.push(f(x.0, lerp(y.1, y.0, t)));
    }
    out
}

/// The bound `c` of the cosine between a normal of one cone and a direction of another.
fn cosine_bound(a: (Vec3, f32), b: (Vec3, f32)) -> f32 {
    let gap = angle(a.0, b.0) - a.1 - b.1;
    if gap <= 0.0 {
        1.0
    } else if gap >= FRAC_PI_2 {
        0.0
    } else {
        gap.cos()
    }
}

/// Where the blocks of a `width × height` map lie, and the bounds `c_kb`: everything that
/// depends on the map's size alone.
#[derive(Clone, Debug, Default)]
struct Geometry {
    width: u32,
    height: u32,
    /// Block columns and rows.
    bx: u32,
    by: u32,
    /// The first texel column of each block column, then `width`.
    col_edges: Vec<u32>,
    /// The first texel row of each block row, then `height`.
    row_edges: Vec<u32>,
    /// The block column of each texel column and the block row of each texel row.
    col_block: Vec<u16>,
    row_block: Vec<u16>,
    /// `c_kb`, cell-major: `bounds[k · bx · by + br · bx + bc]`.
    bounds: Vec<f32>,
    /// Per texel row `j`, the mean of `max(0, ±cos θ)` over its solid angle (`[0]`: `+Y`,
    /// `[1]`: `−Y`): the level cells' exact cosine weight of the row.
    row_cosine: [Vec<f32>; 2],
}

/// The mean of `max(0, z)` over `z ∈ [a, b]` (uniform in `z = cos θ`, which is uniform in
/// solid angle over a ring of the map).
fn mean_positive(a: f64, b: f64) -> f64 {
    if a >= 0.0 {
        0.5 * (a + b)
    } else if b <= 0.0 {
        0.0
    } else {
        0.5 * b * b / (b - a)
    }
}

impl Geometry {
    fn new(width: u32, height: u32) -> Self {
        let (bx, by) = (width.min(BLOCK_COLUMNS), height.min(BLOCK_ROWS));
        let edges = |n: u32, b: u32| -> Vec<u32> {
            (0..=b)
                .map(|k| (u64::from(k) * u64::from(n) / u64::from(b)) as u32)
                .collect()
        };
        let (col_edges, row_edges) = (edges(width, bx), edges(height, by));
        let owner = |edges: &[u32]| -> Vec<u16> {
            edges
                .windows(2)
                .enumerate()
                .flat_map(|(b, e)| std::iter::repeat_n(b as u16, (e[1] - e[0]) as usize))
                .collect()
        };
        let (col_block, row_block) = (owner(&col_edges), owner(&row_edges));
        // Bounding cones of the blocks, in (φ, θ).
        let blocks: Vec<(Vec3, f32)> = (0..by)
            .flat_map(|br| (0..bx).map(move |bc| (bc, br)))
            .map(|(bc, br)| {
                let phi = (
                    TAU * col_edges[bc as usize] as f32 / width as f32,
                    TAU * col_edges[bc as usize + 1] as f32 / width as f32,
                );
                let theta = (
                    PI * row_edges[br as usize] as f32 / height as f32,
                    PI * row_edges[br as usize + 1] as f32 / height as f32,
                );
                let at = |p: f32, t: f32| direction_at(t.cos(), p);
                let axis = at(0.5 * (phi.0 + phi.1), 0.5 * (theta.0 + theta.1));
                (
                    axis,
                    cone_half_angle(axis, &rectangle_boundary(phi, theta, at)),
                )
            })
            .collect();
        // Bounding cones of the cells of normals, in octahedral coordinates.
        let side = 2.0 / NORMAL_GRID as f32;
        let cells: Vec<(Vec3, f32)> = (0..NORMAL_GRID * NORMAL_GRID)
            .map(|k| {
                let (ci, cj) = (k % NORMAL_GRID, k / NORMAL_GRID);
                let x = (-1.0 + side * ci as f32, -1.0 + side * (ci + 1) as f32);
                let y = (-1.0 + side * cj as f32, -1.0 + side * (cj + 1) as f32);
                let axis = oct_decode(Vec2::new(0.5 * (x.0 + x.1), 0.5 * (y.0 + y.1)));
                let boundary = rectangle_boundary(x, y, |a, b| oct_decode(Vec2::new(a, b)));
                (axis, cone_half_angle(axis, &boundary))
            })
            .collect();
        let bounds = cells
            .par_iter()
            .flat_map_iter(|&cell| blocks.iter().map(move |&block| cosine_bound(cell, block)))
            .collect();
        let edges = row_edge_cosines(height);
        let row_cosine = [1.0, -1.0].map(|sign: f64| {
            edges
                .windows(2)
                .map(|e| {
                    let (top, bottom) = (sign * f64::from(e[0]), sign * f64::from(e[1]));
                    mean_positive(top.min(bottom), top.max(bottom)) as f32
                })
                .collect()
        });
        Geometry {
            width,
            height,
            bx,
            by,
            col_edges,
            row_edges,
            col_block,
            row_block,
            bounds,
            row_cosine,
        }
    }

    #[inline]
    fn blocks(&self) -> usize {
        (self.bx * self.by) as usize
    }

    /// The block that texel `(i, j)` belongs to.
    #[inline]
    fn block_of(&self, i: u32, j: u32) -> usize {
        self.row_block[j as usize] as usize * self.bx as usize + self.col_block[i as usize] as usize
    }
}

/// The index `i` with `cdf[i-1] ≤ x < cdf[i]` (`cdf` inclusive, increasing, ending at 1) and
/// where `x` lies between those two values, in `[0, 1)`.
#[inline]
fn search(cdf: &[f32], x: f32) -> (usize, f32) {
    let i = cdf.partition_point(|&c| c <= x).min(cdf.len() - 1);
    let lo = if i == 0 { 0.0 } else { cdf[i - 1] };
    let span = cdf[i] - lo;
    let frac = if span > 0.0 { (x - lo) / span } else { 0.5 };
    (i, frac.clamp(0.0, ONE_MINUS_EPSILON))
}

/// Writes the inclusive running sum of `weights` divided by its total into `cdf` and returns
/// the total (`f64`); an all-zero run gets an even CDF (never drawn: its mass is zero).
fn normalised_cdf(weights: impl Iterator<Item = f64> + Clone, cdf: &mut [f32]) -> f64 {
    let total: f64 = weights.clone().sum();
    let n = cdf.len();
    if total > 0.0 {
        let mut acc = 0.0;
        for (c, w) in cdf.iter_mut().zip(weights) {
            acc += w;
            *c = (acc / total) as f32;
        }
    } else {
        for (k, c) in cdf.iter_mut().enumerate() {
            *c = (k + 1) as f32 / n as f32;
        }
    }
    if let Some(last) = cdf.last_mut() {
        *last = 1.0;
    }
    total
}

/// The cosine-bounded tables of one environment frame (see the module documentation), built
/// by an [`super::env::EnvDistribution`] whose options ask for them.
#[derive(Clone, Debug)]
pub struct CosineTables {
    geometry: Geometry,
    /// All-zero map: every texel weighs its solid angle alone.
    uniform: bool,
    /// Per texel row, the inclusive CDF over each block's columns (restarting at every block).
    texel_cdf: Vec<f32>,
    /// Per block column `bc`, at `bc · height + j`: the inclusive CDF over the rows of each
    /// block (restarting at every block row).
    row_cdf: Vec<f32>,
    /// `S_b`, block-major.
    block_mass: Vec<f64>,
    /// Per cell, the inclusive CDF over block rows (`by` entries).
    cell_rows: Vec<f32>,
    /// Per cell and block row, the inclusive CDF over block columns (`bx` entries).
    cell_columns: Vec<f32>,
    /// Per cell, `1 / Σ_b c_kb S_b` (0 when the cell sees nothing).
    inv_sum: Vec<f32>,
    /// Per texel row, the inclusive CDF over its blocks' sums `S_jb = Σ_i L̄_ij ΔΩ_j`.
    row_blocks: Vec<f32>,
    /// The level cells (`+Y`, `−Y`): the inclusive CDF over texel rows of `S_j C̄_j` (`S_j`
    /// the row's sum, `C̄_j` its mean cosine), and `1 / Σ_j S_j C̄_j`.
    level_rows: [Vec<f32>; 2],
    level_inv_sum: [f32; 2],
    /// The level cells' unshadowed integrals `∫ L(ω) max(0, ±ω_y) dω`, exactly:
    /// [`Self::level_integral`].
    level_integral: [Vec3; 2],
}

impl CosineTables {
    /// Tables not built yet, for [`Self::rebuild`].
    pub(crate) fn empty() -> Self {
        CosineTables {
            geometry: Geometry::default(),
            uniform: false,
            texel_cdf: Vec::new(),
            row_cdf: Vec::new(),
            block_mass: Vec::new(),
            cell_rows: Vec::new(),
            cell_columns: Vec::new(),
            inv_sum: Vec::new(),
            row_blocks: Vec::new(),
            level_rows: [Vec::new(), Vec::new()],
            level_inv_sum: [0.0; 2],
            level_integral: [Vec3::ZERO; 2],
        }
    }

    /// An upper bound of the bytes the tables of a map of `texels` texels hold: a CDF entry
    /// per texel; per row, two CDFs over its blocks (the blocks' rows and the level cells'
    /// columns) and the level cells' row CDFs, each at most an entry per texel; and the cells'
    /// bounds and CDFs over at most 64 × 32 blocks.
    pub fn bytes(texels: u64) -> u64 {
        let cells = u64::from(NORMAL_GRID * NORMAL_GRID);
        let blocks = u64::from(BLOCK_COLUMNS * BLOCK_ROWS);
        let f32_size = size_of::<f32>() as u64;
        3 * texels * f32_size + 2 * cells * blocks * f32_size + blocks * (f32_size + 16)
    }

    /// Rebuilds the tables for `frame`, whose rows have texel solid angles
    /// `texel_solid_angle` (`ΔΩ_j`, one per row), reusing their memory.
    pub(crate) fn rebuild(&mut self, frame: &EnvFrame, texel_solid_angle: &[f64]) {
        let (w, h) = (frame.width(), frame.height());
        if (self.geometry.width, self.geometry.height) != (w, h) || self.geometry.bounds.is_empty()
        {
            self.geometry = Geometry::new(w, h);
        }
        let g = &self.geometry;
        let (bx, by) = (g.bx as usize, g.by as usize);
        self.texel_cdf.resize(w as usize * h as usize, 0.0);
        // Per row, each block's luminance sum, from one pass over the texels.
        let mut segments = vec![0.0f64; h as usize * bx];
        let build_rows = |texel_cdf: &mut [f32], segments: &mut [f64], uniform: bool| {
            texel_cdf
                .par_chunks_mut(w as usize)
                .zip(segments.par_chunks_mut(bx))
                .enumerate()
                .for_each(|(j, (cdf, seg))| {
                    let row = frame.row(j as u32);
                    for (bc, s) in seg.iter_mut().enumerate() {
                        let (c0, c1) = (g.col_edges[bc] as usize, g.col_edges[bc + 1] as usize);
                        let weights = row[c0..c1].iter().map(|&t| {
                            if uniform {
                                1.0
                            } else {
                                f64::from(sanitise(luminance(t)))
                            }
                        });
                        *s = normalised_cdf(weights, &mut cdf[c0..c1]) * texel_solid_angle[j];
                    }
                });
        };
        build_rows(&mut self.texel_cdf, &mut segments, false);
        self.uniform = segments.iter().all(|&s| s <= 0.0);
        if self.uniform {
            build_rows(&mut self.texel_cdf, &mut segments, true);
        }
        // The level cells: per row, its blocks; over the rows, their sums times the cosine.
        self.row_blocks.resize(h as usize * bx, 0.0);
        let row_mass: Vec<f64> = self
            .row_blocks
            .par_chunks_mut(bx)
            .zip(segments.par_chunks(bx))
            .map(|(cdf, seg)| normalised_cdf(seg.iter().copied(), cdf))
            .collect();
        for (side, (rows, inv)) in self
            .level_rows
            .iter_mut()
            .zip(&mut self.level_inv_sum)
            .enumerate()
        {
            rows.resize(h as usize, 0.0);
            let cosine = &g.row_cosine[side];
            let weights = row_mass.iter().zip(cosine).map(|(&m, &c)| m * f64::from(c));
            let total = normalised_cdf(weights, rows);
            *inv = if total > 0.0 {
                (1.0 / total) as f32
            } else {
                0.0
            };
        }
        // The level cells' integrals: the map is constant over a texel, so a row contributes
        // its radiance sum times `ΔΩ_j C̄_j`, the exact integral of `max(0, ±cos θ)` over a
        // texel of the row.
        let row_sums: Vec<[f64; 3]> = (0..h)
            .into_par_iter()
            .map(|j| {
                frame.row(j).iter().fold([0.0f64; 3], |[r, g, b], t| {
                    [r + f64::from(t.x), g + f64::from(t.y), b + f64::from(t.z)]
                })
            })
            .collect();
        self.level_integral = [0, 1].map(|side| {
            let mut sum = [0.0f64; 3];
            for ((row, &omega), &c) in row_sums
                .iter()
                .zip(texel_solid_angle)
                .zip(&g.row_cosine[side])
            {
                for (s, r) in sum.iter_mut().zip(row) {
                    *s += r * omega * f64::from(c);
                }
            }
            Vec3::new(sum[0] as f32, sum[1] as f32, sum[2] as f32)
        });
        // Per block column, the rows of each block.
        self.row_cdf.resize(h as usize * bx, 0.0);
        self.block_mass.resize(bx * by, 0.0);
        let mut masses = vec![0.0f64; bx * by];
        self.row_cdf
            .par_chunks_mut(h as usize)
            .zip(masses.par_chunks_mut(by))
            .enumerate()
            .for_each(|(bc, (cdf, mass))| {
                for (br, m) in mass.iter_mut().enumerate() {
                    let (r0, r1) = (g.row_edges[br] as usize, g.row_edges[br + 1] as usize);
                    let weights = (r0..r1).map(|j| segments[j * bx + bc]);
                    *m = normalised_cdf(weights, &mut cdf[r0..r1]);
                }
            });
        for bc in 0..bx {
            for br in 0..by {
                self.block_mass[br * bx + bc] = masses[bc * by + br];
            }
        }
        // Per cell, the blocks weighted by their bounds.
        let cells = (NORMAL_GRID * NORMAL_GRID) as usize;
        self.cell_rows.resize(cells * by, 0.0);
        self.cell_columns.resize(cells * by * bx, 0.0);
        self.inv_sum.resize(cells, 0.0);
        let block_mass = &self.block_mass;
        self.cell_rows
            .par_chunks_mut(by)
            .zip(self.cell_columns.par_chunks_mut(by * bx))
            .zip(self.inv_sum.par_iter_mut())
            .enumerate()
            .for_each(|(k, ((rows, columns), inv))| {
                let bounds = &g.bounds[k * bx * by..(k + 1) * bx * by];
                let mut row_mass = [0.0f64; BLOCK_ROWS as usize];
                for br in 0..by {
                    let weights = (0..bx)
                        .map(|bc| f64::from(bounds[br * bx + bc]) * block_mass[br * bx + bc]);
                    row_mass[br] = normalised_cdf(weights, &mut columns[br * bx..(br + 1) * bx]);
                }
                let total = normalised_cdf(row_mass[..by].iter().copied(), rows);
                *inv = if total > 0.0 {
                    (1.0 / total) as f32
                } else {
                    0.0
                };
            });
    }

    /// Draws a texel for a normal of `cell` from `u ∈ [0, 1)²`: its column, its row and the
    /// position inside it; `None` when no direction the cell can see has radiance.
    #[inline]
    pub fn sample_texel(&self, cell: NormalCell, u: Vec2) -> Option<(usize, usize, Vec2)> {
        self.block_and_row(cell, u).map(|drawn| self.column(drawn))
    }

    /// [`Self::sample_texel`] for each of `us` (at most [`BATCH`]) with the cell of the same
    /// index in `cells`, written to `out`: the same texels, drawn level by level across the
    /// batch so that the loads of its texel CDFs overlap.
    pub fn sample_texels(
        &self,
        cells: &[NormalCell],
        us: &[Vec2],
        out: &mut [Option<(usize, usize, Vec2)>],
    ) {
        // The block and the row, from tables small enough to stay in cache.
        let mut drawn = [None; BATCH];
        for ((d, &u), &cell) in drawn.iter_mut().zip(us).zip(cells) {
            *d = self.block_and_row(cell, u);
        }
        // The column, from the map-sized table: one cache line per block row, loaded together.
        for (o, d) in out.iter_mut().zip(&drawn[..us.len()]) {
            *o = d.map(|d| self.column(d));
        }
    }

    /// The first three levels of a draw: the block (its row, then its column) and the texel
    /// row inside it, as `(block column, texel row, what is left of u.x, position in the row)`.
    #[inline]
    fn block_and_row(&self, cell: NormalCell, u: Vec2) -> Option<(usize, usize, f32, f32)> {
        let g = &self.geometry;
        if let Some(side) = cell.level() {
            // The texel row, then the block in it.
            if self.level_inv_sum[side] <= 0.0 {
                return None;
            }
            let bx = g.bx as usize;
            let (j, fy) = search(&self.level_rows[side], u.y);
            let (bc, ux) = search(&self.row_blocks[j * bx..(j + 1) * bx], u.x);
            return Some((bc, j, ux, fy));
        }
        let (bx, by, k) = (g.bx as usize, g.by as usize, cell.index());
        if self.inv_sum[k] <= 0.0 {
            return None;
        }
        let (br, uy) = search(&self.cell_rows[k * by..(k + 1) * by], u.y);
        let columns = (k * by + br) * bx;
        let (bc, ux) = search(&self.cell_columns[columns..columns + bx], u.x);
        let (r0, r1) = (g.row_edges[br] as usize, g.row_edges[br + 1] as usize);
        let rows = bc * g.height as usize;
        let (dj, fy) = search(&self.row_cdf[rows + r0..rows + r1], uy);
        Some((bc, r0 + dj, ux, fy))
    }

    /// The last level: the texel column inside the block's row, and the texel.
    #[inline]
    fn column(&self, (bc, j, ux, fy): (usize, usize, f32, f32)) -> (usize, usize, Vec2) {
        let g = &self.geometry;
        let (c0, c1) = (g.col_edges[bc] as usize, g.col_edges[bc + 1] as usize);
        let texels = j * g.width as usize;
        let (di, fx) = search(&self.texel_cdf[texels + c0..texels + c1], ux);
        (c0 + di, j, Vec2::new(fx, fy))
    }

    /// The density in solid angle, for a normal of `cell`, inside texel `(i, j)` of radiance
    /// `radiance`: `c_kb L̄ / Σ_b' c_kb' S_b'`.
    /// For a level cell, `C̄_j L̄ / Σ_j' S_j' C̄_j'`.
    #[inline]
    pub fn texel_pdf(&self, cell: NormalCell, (i, j): (u32, u32), radiance: Vec3) -> f32 {
        let weight = if self.uniform {
            1.0
        } else {
            sanitise(luminance(radiance))
        };
        let g = &self.geometry;
        if let Some(side) = cell.level() {
            return weight * g.row_cosine[side][j as usize] * self.level_inv_sum[side];
        }
        let k = cell.index();
        let bound = g.bounds[k * g.blocks() + g.block_of(i, j)];
        weight * bound * self.inv_sum[k]
    }

    /// For a level cell (a normal along `±Y`), the integral `∫ L(ω) max(0, ±ω_y) dω` per
    /// channel over the whole map, exactly (to the `f32` rounding of an `f64` sum): the
    /// unshadowed irradiance of a level surface, up to the factor `|n_y|` of a normal whose
    /// length rounds away from 1. `None` for a grid cell.
    #[inline]
    pub fn level_integral(&self, cell: NormalCell) -> Option<Vec3> {
        cell.level().map(|side| self.level_integral[side])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::latlong::direction_to_texel;
    use crate::sampling::rng::SampleRng;

    #[test]
    fn octahedral_map_round_trips_and_puts_up_at_a_cell_centre() {
        let mut rng = SampleRng::new(1, 0, 0, 0);
        for _ in 0..10_000 {
            let u = rng.next_vec2();
            let d = direction_at(1.0 - 2.0 * u.y, TAU * u.x);
            let back = oct_decode(oct_encode(d));
            assert!(angle(d, back) < 1e-5, "{d} {back}");
        }
        let up = NormalCell::of(Vec3::Y);
        let centre = NORMAL_GRID / 2;
        assert_eq!(up.index() as u32, centre * NORMAL_GRID + centre);
        assert_eq!(NormalCell::of(Vec3::Y).level(), None);
        assert_eq!(NormalCell::level_or_grid(Vec3::Y).level(), Some(0));
        assert_eq!(NormalCell::level_or_grid(Vec3::NEG_Y).level(), Some(1));
        assert_eq!(
            NormalCell::level_or_grid(Vec3::new(0.0, 0.99999994, 0.0)).level(),
            Some(0)
        );
        assert_eq!(
            NormalCell::level_or_grid(Vec3::new(1e-7, 1.0, 0.0)).level(),
            None
        );
        assert_eq!(
            NormalCell::level_or_grid(Vec3::new(0.0, 1.0, -1e-9)).level(),
            None
        );
    }

    /// The claim the unbiasedness rests on: every normal of a cell and every direction of a
    /// block have a cosine no larger than the block's bound for that cell.
    #[test]
    fn bounds_hold_for_every_normal_of_a_cell_and_direction_of_a_block() {
        for (w, h) in [(1024u32, 512u32), (100, 37), (16, 8)] {
            let g = Geometry::new(w, h);
            let mut rng = SampleRng::new(2, 0, w, h);
            let mut tight = 0;
            for _ in 0..400_000 {
                let (a, b) = (rng.next_vec2(), rng.next_vec2());
                let n = direction_at(1.0 - 2.0 * a.y, TAU * a.x);
                let d = direction_at(1.0 - 2.0 * b.y, TAU * b.x);
                let (i, j) = direction_to_texel(d, w, h);
                let c = g.bounds[NormalCell::of(n).index() * g.blocks() + g.block_of(i, j)];
                let cos = n.dot(d).max(0.0);
                assert!(
                    cos <= c + 1e-6,
                    "{w}x{h}: n {n} d {d}: cos {cos} > bound {c}"
                );
                tight += usize::from(c - cos < 0.3);
            }
            // And, with a full grid of blocks, tight enough to matter.
            assert!(
                g.bx < BLOCK_COLUMNS || tight > 300_000,
                "{w}x{h}: only {tight} of 400000 within 0.3"
            );
        }
    }

    #[test]
    fn a_batch_draws_the_texels_drawn_one_by_one() {
        let (w, h) = (96u32, 40u32);
        let texels = (0..w * h)
            .map(|k| Vec3::new(1.0 + (k % 13) as f32, (k % 5) as f32, 0.5))
            .collect();
        let frame = EnvFrame::new(0, 0.0, w, h, texels);
        let solid: Vec<f64> = (0..h)
            .map(|j| crate::sampling::latlong::row_solid_angle(j, h) as f64)
            .collect();
        let mut tables = CosineTables::empty();
        tables.rebuild(&frame, &solid);
        let mut rng = SampleRng::new(3, 0, 0, 0);
        for _ in 0..500 {
            let a = rng.next_vec2();
            let us: Vec<Vec2> = (0..BATCH).map(|_| rng.next_vec2()).collect();
            // Half the batches share one cell, as a point's samples do; the rest mix them.
            let cell_at = |d: Vec2| NormalCell::of(direction_at(1.0 - 2.0 * d.y, TAU * d.x));
            let cells: Vec<NormalCell> = (0..BATCH)
                .map(|_| {
                    if a.x < 0.5 {
                        cell_at(a)
                    } else {
                        cell_at(rng.next_vec2())
                    }
                })
                .collect();
            let mut out = [None; BATCH];
            tables.sample_texels(&cells, &us, &mut out);
            for ((u, o), cell) in us.iter().zip(out).zip(&cells) {
                assert_eq!(o, tables.sample_texel(*cell, *u));
            }
        }
    }

    /// The bounds at the extremes the random test rarely reaches: normals along every cell's
    /// boundary and corners against directions at every block's corners and edge midpoints.
    #[test]
    fn bounds_hold_at_the_edges_of_cells_and_blocks() {
        let (w, h) = (256u32, 128u32);
        let g = Geometry::new(w, h);
        let side = 2.0 / NORMAL_GRID as f32;
        let mut normals = Vec::new();
        for k in 0..NORMAL_GRID * NORMAL_GRID {
            let (ci, cj) = (k % NORMAL_GRID, k / NORMAL_GRID);
            let x = (-1.0 + side * ci as f32, -1.0 + side * (ci + 1) as f32);
            let y = (-1.0 + side * cj as f32, -1.0 + side * (cj + 1) as f32);
            // Just inside the cell, so that the normal falls in it.
            let e = 1e-4;
            for p in rectangle_boundary((x.0 + e, x.1 - e), (y.0 + e, y.1 - e), |a, b| {
                oct_decode(Vec2::new(a, b))
            }) {
                assert_eq!(NormalCell::of(p).index() as u32, k, "{p}");
                normals.push(p);
            }
        }
        let mut checked = 0u64;
        for br in 0..g.by as usize {
            for bc in 0..g.bx as usize {
                let (c0, c1) = (g.col_edges[bc] as f32, g.col_edges[bc + 1] as f32);
                let (r0, r1) = (g.row_edges[br] as f32, g.row_edges[br + 1] as f32);
                let e = 1e-3;
                for (u, v) in [
                    (c0 + e, r0 + e),
                    (c1 - e, r0 + e),
                    (c0 + e, r1 - e),
                    (c1 - e, r1 - e),
                    (0.5 * (c0 + c1), r0 + e),
                    (0.5 * (c0 + c1), r1 - e),
                ] {
                    let d = direction_at((PI * v / h as f32).cos(), TAU * u / w as f32);
                    let (i, j) = direction_to_texel(d, w, h);
                    let block = g.block_of(i, j);
                    for &n in &normals {
                        let c = g.bounds[NormalCell::of(n).index() * g.blocks() + block];
                        assert!(n.dot(d) <= c + 1e-5, "n {n} d {d}: cos {} > {c}", n.dot(d));
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 1_000_000);
    }

    #[test]
    fn rebuilt_tables_equal_fresh_ones() {
        let (w, h) = (96u32, 40u32);
        let frame = |s: u32| {
            let texels = (0..w * h)
                .map(|k| Vec3::new(1.0 + ((k + s) % 13) as f32, ((k * s) % 5) as f32, 0.5))
                .collect();
            EnvFrame::new(0, 0.0, w, h, texels)
        };
        let solid: Vec<f64> = (0..h)
            .map(|j| crate::sampling::latlong::row_solid_angle(j, h) as f64)
            .collect();
        let (mut reused, mut fresh) = (CosineTables::empty(), CosineTables::empty());
        reused.rebuild(&frame(1), &solid);
        reused.rebuild(&frame(2), &solid);
        fresh.rebuild(&frame(2), &solid);
        let mut rng = SampleRng::new(4, 0, 0, 0);
        for _ in 0..2000 {
            let (a, u) = (rng.next_vec2(), rng.next_vec2());
            let cell = NormalCell::of(direction_at(1.0 - 2.0 * a.y, TAU * a.x));
            let t = fresh.sample_texel(cell, u);
            assert_eq!(reused.sample_texel(cell, u), t);
            if let Some((i, j, _)) = t {
                let r = frame(2).texel(i as u32, j as u32);
                let texel = (i as u32, j as u32);
                assert_eq!(
                    reused.texel_pdf(cell, texel, r),
                    fresh.texel_pdf(cell, texel, r)
                );
            }
        }
    }

    #[test]
    fn search_finds_the_bin_and_the_position_in_it() {
        let cdf = [0.25f32, 0.25, 0.75, 1.0];
        assert_eq!(search(&cdf, 0.0), (0, 0.0));
        assert_eq!(search(&cdf, 0.125), (0, 0.5));
        assert_eq!(search(&cdf, 0.25), (2, 0.0));
        assert_eq!(search(&cdf, 0.5), (2, 0.5));
        assert_eq!(search(&cdf, 0.875), (3, 0.5));
    }
}
