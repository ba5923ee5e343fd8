//! Piecewise-constant 1-D and 2-D distributions sampled by inverting their tabulated CDF with a
//! binary search, in pbrt's triad form: `sample`, `pdf`, `invert`, plus `integral`.
//!
//! A [`Distribution1D`] is the density `p(x) = f(x) / ∫₀¹ f` of a non-negative step function `f`
//! with `n` equal bins over `[0, 1)`. A [`Distribution2D`] is the density over `[0, 1)²` of a
//! step function on a `width × height` grid (row-major, rows along `v`), sampled as the marginal
//! over rows followed by the conditional over the columns of the chosen row. Negative and
//! non-finite function values count as zero; a function that is zero everywhere falls back to the
//! uniform density instead of producing NaN.
//!
//! ## References
//! Pharr, Jakob, Humphreys, *Physically Based Rendering: From Theory to Implementation*, 4th ed.,
//! MIT Press 2023, §A.4.2 (piecewise-constant 1-D distributions) and §A.5.2 (2-D distributions);
//! pbrt-v4's `PiecewiseConstant1D` / `PiecewiseConstant2D` are the model of this interface.

use glam::Vec2;
use rayon::prelude::*;

/// The largest `f32` below 1, the upper end of every sampled coordinate in `[0, 1)`.
pub const ONE_MINUS_EPSILON: f32 = 1.0 - f32::EPSILON / 2.0;

/// Adapts a row-filling function for the 2-D tables' `rebuild_rows`: fills the stored row,
/// sanitises it (see [`sanitise`]) and copies it into the row the table is built from.
pub(crate) fn sanitised_row<F>(fill: &F) -> impl Fn(u32, &mut [f32], &mut [f32]) + Sync + '_
where
    F: Fn(u32, &mut [f32]) + Sync,
{
    move |j, row, stored| {
        fill(j, stored);
        for (r, s) in row.iter_mut().zip(stored.iter_mut()) {
            *s = sanitise(*s);
            *r = *s;
        }
    }
}

/// The importance of one function value: the value itself when it is a positive normal float,
/// else 0 (negative, NaN, infinite and subnormal values carry no importance).
#[inline]
pub(crate) fn sanitise(x: f32) -> f32 {
    if x.is_finite() && x >= f32::MIN_POSITIVE {
        x
    } else {
        0.0
    }
}

/// Fills `cdf` (length `n + 1`) with the normalised running sum of the sanitised function in
/// `row` (length `n`, overwritten: it is the scratch space of the running sums) and returns
/// `∫₀¹ f = Σ fᵢ / n`; a zero function gets the uniform CDF `i / n`.
///
/// The row is split into four lanes whose running sums are independent chains
/// (instruction-level parallelism), computed in place in `row` (cache-resident); lane `s` is
/// then offset by the total of the lanes before it, `o_s = o_{s−1} + t_{s−1}`, while
/// normalising into `cdf` in one sequential pass. The last sum of lane `s` plus `o_s` is the
/// same `f32` operation as `o_{s+1}`, so the CDF stays monotone across lane boundaries.
///
/// The sums are `f32`, as is the stored CDF: each bin's width `cdf[i+1] − cdf[i]` then carries
/// one rounding of the running sum, the same error as rounding an exact CDF to `f32`.
fn build_cdf(row: &mut [f32], cdf: &mut [f32]) -> f64 {
    let n = row.len();
    debug_assert_eq!(cdf.len(), n + 1);
    let seg = n / 4;
    let mut totals = [0.0f32; 4];
    {
        // Lanes 0..3 hold `seg` values each, the last lane the rest.
        let (head, tail) = row.split_at_mut(3 * seg);
        if seg > 0 {
            let (r0, r12) = head.split_at_mut(seg);
            let (r1, r2) = r12.split_at_mut(seg);
            let [a0, a1, a2, a3] = &mut totals;
            for (((x0, x1), x2), x3) in r0
                .iter_mut()
                .zip(r1.iter_mut())
                .zip(r2.iter_mut())
                .zip(tail.iter_mut())
            {
                *a0 += *x0;
                *x0 = *a0;
                *a1 += *x1;
                *x1 = *a1;
                *a2 += *x2;
                *x2 = *a2;
                *a3 += *x3;
                *x3 = *a3;
            }
        }
        let a3 = &mut totals[3];
        for x in &mut tail[seg..] {
            *a3 += *x;
            *x = *a3;
        }
    }
    let mut offsets = [0.0f32; 4];
    for l in 1..4 {
        offsets[l] = offsets[l - 1] + totals[l - 1];
    }
    let sum = offsets[3] + totals[3];
    cdf[0] = 0.0;
    if sum > 0.0 && sum.is_finite() {
        // cdf[i+1] = (Σ_{k≤i} f_k) / Σ_k f_k, clamped so that rounding never passes cdf[n] = 1.
        let inv = 1.0 / sum;
        for (l, &o) in offsets.iter().enumerate() {
            let start = l * seg;
            let end = if l == 3 { n } else { start + seg };
            for (c, &x) in cdf[start + 1..end + 1].iter_mut().zip(&row[start..end]) {
                *c = ((x + o) * inv).min(1.0);
            }
        }
    } else {
        fill_uniform_cdf(cdf);
    }
    cdf[n] = 1.0;
    if sum.is_finite() {
        sum as f64 / n as f64
    } else {
        0.0
    }
}

/// `cdf[i] = i / n`, the CDF of the uniform density.
fn fill_uniform_cdf(cdf: &mut [f32]) {
    let n = (cdf.len() - 1) as f32;
    for (i, c) in cdf.iter_mut().enumerate() {
        *c = i as f32 / n;
    }
}

/// Inverts a tabulated CDF: the bin `o` with `cdf[o] ≤ u < cdf[o + 1]` (the largest such `o`, so
/// zero-width bins are never chosen) and the position `(u − cdf[o]) / (cdf[o+1] − cdf[o])` of `u`
/// inside it, in `[0, 1)`. Branch-free binary search over `cdf[0..n]`.
#[inline]
pub(crate) fn sample_cdf(cdf: &[f32], u: f32) -> (usize, f32) {
    // cdf[0] = 0 <= u; the answer lies in 0..n.
    search_cdf(cdf, u, 0, cdf.len() - 1)
}

/// The bin of `u` among `lo..lo + len`, given `cdf[lo] <= u`, and the position of `u` in it.
#[inline]
fn search_cdf(cdf: &[f32], u: f32, mut lo: usize, mut len: usize) -> (usize, f32) {
    while len > 1 {
        let half = len / 2;
        let mid = lo + half;
        lo = if cdf[mid] <= u { mid } else { lo };
        len -= half;
    }
    (lo, position_in_bin(cdf, lo, u))
}

/// The position `(u − cdf[o]) / (cdf[o+1] − cdf[o])` of `u` inside bin `o`, in `[0, 1)` (0 for a
/// zero-width bin).
#[inline]
fn position_in_bin(cdf: &[f32], o: usize, u: f32) -> f32 {
    let c0 = cdf[o];
    let width = cdf[o + 1] - c0;
    let du = if width > 0.0 { (u - c0) / width } else { 0.0 };
    du.clamp(0.0, ONE_MINUS_EPSILON)
}

/// The most samples one batch draws ([`crate::sampling::env::EnvDistribution::sample_batch`]).
pub const BATCH: usize = 8;

/// Buckets of `u` per row's guide table ([`build_guide`]): a power of two, so `u · G` and
/// `k / G` are exact in `f32`.
pub(crate) const GUIDE_BUCKETS: usize = 32;

/// Buckets of the marginal's guide table: one per row up to this many (a power of two).
const MARGINAL_GUIDE_MAX: usize = 1024;

/// The guide table of a CDF (Chen & Asau's index table) with `G = guide.len() − 1` buckets (a
/// power of two): `guide[k]` is the bin [`sample_cdf`] returns for `u = k / G` (`k = 0..=G`,
/// clamped to the last bin), so the bin of any `u ∈ [k/G, (k+1)/G)` lies in
/// `guide[k] ..= guide[k + 1]`.
pub(crate) fn build_guide(cdf: &[f32], guide: &mut [u32]) {
    let buckets = guide.len() - 1;
    debug_assert!(buckets.is_power_of_two());
    let last = cdf.len() - 2;
    let mut o = 0usize;
    for (k, g) in guide.iter_mut().enumerate() {
        let u = k as f32 / buckets as f32;
        // The largest bin ≤ `last` whose lower edge is ≤ u (cdf is non-decreasing).
        while o < last && cdf[o + 1] <= u {
            o += 1;
        }
        *g = o as u32;
    }
}

/// [`sample_cdf`] with the search narrowed by the CDF's guide table ([`build_guide`]): the
/// same bin and position bit for bit, in about three cache lines instead of one per halving.
#[inline]
pub(crate) fn sample_cdf_guided(cdf: &[f32], guide: &[u32], u: f32) -> (usize, f32) {
    let (lo, len) = guide_range(guide, u);
    search_cdf(cdf, u, lo, len)
}

/// The bins `lo..lo + len` the guide table narrows the search for `u` to: with `u` in bucket
/// `k`, `cdf[guide[k]] <= k / G <= u`, and the answer lies in `guide[k] ..= guide[k + 1]`.
#[inline]
fn guide_range(guide: &[u32], u: f32) -> (usize, usize) {
    let buckets = guide.len() - 1;
    let k = ((u * buckets as f32) as usize).min(buckets - 1);
    let lo = guide[k] as usize;
    (lo, guide[k + 1] as usize + 1 - lo)
}

/// The `u` that [`sample_cdf`] maps to bin `o`, position `frac`: `cdf[o] + frac·(cdf[o+1] − cdf[o])`.
#[inline]
fn invert_cdf(cdf: &[f32], o: usize, frac: f32) -> f32 {
    let c0 = cdf[o];
    (c0 + frac * (cdf[o + 1] - c0)).clamp(0.0, ONE_MINUS_EPSILON)
}

/// The continuous coordinate `(i + frac) / n` of position `frac` inside cell `i` of `n`, nudged by
/// an ulp where rounding would carry it into a neighbouring cell, so that `⌊x·n⌋ = i` (the rule
/// every `pdf(x)` lookup uses) holds for the returned `x`.
#[inline]
pub(crate) fn cell_to_coord(i: usize, frac: f32, n: usize) -> f32 {
    let n_f = n as f32;
    let mut x = ((i as f32 + frac) / n_f).min(ONE_MINUS_EPSILON);
    for _ in 0..8 {
        let cell = (x * n_f) as usize;
        if cell > i {
            x = x.next_down();
        } else if cell < i {
            x = x.next_up();
        } else {
            break;
        }
    }
    x
}

/// The cell `⌊x·n⌋` (clamped to `n − 1`) holding coordinate `x ∈ [0, 1]` and the position
/// `x·n − cell ∈ [0, 1)` inside it.
#[inline]
pub(crate) fn coord_to_cell(x: f32, n: usize) -> (usize, f32) {
    let xn = x * n as f32;
    let cell = (xn as usize).min(n - 1);
    (cell, (xn - cell as f32).clamp(0.0, ONE_MINUS_EPSILON))
}

/// Whether `uv` lies in the closed unit square (false for NaN).
#[inline]
pub(crate) fn in_unit_square(uv: Vec2) -> bool {
    (0.0..=1.0).contains(&uv.x) && (0.0..=1.0).contains(&uv.y)
}

/// `1 / integral` as an `f32`, or `None` when the integral is zero or so small that its inverse
/// overflows (such a function is treated as zero everywhere).
fn checked_inverse(integral: f64) -> Option<f32> {
    let inv = (1.0 / integral) as f32;
    (integral > 0.0 && inv.is_finite()).then_some(inv)
}

/// A piecewise-constant density over `[0, 1)` with `n` equal bins,
/// `p(x) = f(⌊x n⌋) / ∫₀¹ f`, sampled by binary search in its CDF.
#[derive(Clone, Debug, PartialEq)]
pub struct Distribution1D {
    func: Vec<f32>,
    cdf: Vec<f32>,
    integral: f32,
    /// `1 / integral`, or `None` for the uniform fallback of an all-zero function.
    inv_integral: Option<f32>,
}

impl Distribution1D {
    /// The distribution proportional to `func` (one value per bin). Negative and non-finite values
    /// count as zero; an all-zero `func` gives the uniform density.
    ///
    /// # Panics
    /// If `func` is empty.
    pub fn new(func: &[f32]) -> Self {
        assert!(!func.is_empty(), "Distribution1D needs at least one bin");
        Self::from_sanitised(func.iter().map(|&f| sanitise(f)).collect())
    }

    /// Builds from values already passed through [`sanitise`].
    pub(crate) fn from_sanitised(func: Vec<f32>) -> Self {
        let mut d = Distribution1D {
            func,
            cdf: Vec::new(),
            integral: 0.0,
            inv_integral: None,
        };
        d.rebuild();
        d
    }

    /// Recomputes the CDF and integral from `self.func` (already sanitised).
    fn rebuild(&mut self) {
        self.cdf.resize(self.func.len() + 1, 0.0);
        let integral = build_cdf(&mut self.func.clone(), &mut self.cdf);
        self.inv_integral = checked_inverse(integral);
        if self.inv_integral.is_none() {
            fill_uniform_cdf(&mut self.cdf);
        }
        self.integral = if self.inv_integral.is_some() {
            integral as f32
        } else {
            0.0
        };
    }

    /// Samples `x ∈ [0, 1)` from `u ∈ [0, 1)`: returns `(x, pdf(x), bin index)`. The map from `u`
    /// to `x` is monotone and piecewise linear (the inverse CDF).
    #[inline]
    pub fn sample(&self, u: f32) -> (f32, f32, usize) {
        let (o, du) = sample_cdf(&self.cdf, u);
        let x = cell_to_coord(o, du, self.func.len());
        (x, self.bin_pdf(o), o)
    }

    /// Samples a bin: returns `(index, probability of that bin, u remapped to [0, 1))`, the
    /// remapped `u` being uniform and independent of the chosen bin.
    #[inline]
    pub fn sample_discrete(&self, u: f32) -> (usize, f32, f32) {
        let (o, du) = sample_cdf(&self.cdf, u);
        (o, self.bin_pdf(o) / self.func.len() as f32, du)
    }

    /// The density at `x` (0 outside `[0, 1]`).
    #[inline]
    pub fn pdf(&self, x: f32) -> f32 {
        if !(0.0..=1.0).contains(&x) {
            return 0.0;
        }
        self.bin_pdf(coord_to_cell(x, self.func.len()).0)
    }

    /// The `u` that [`Self::sample`] maps to `x`: the CDF at `x`.
    #[inline]
    pub fn invert(&self, x: f32) -> f32 {
        let (o, frac) = coord_to_cell(x.clamp(0.0, 1.0), self.func.len());
        invert_cdf(&self.cdf, o, frac)
    }

    /// `∫₀¹ f(x) dx`, the mean of the (sanitised) function; 0 for an all-zero function.
    pub fn integral(&self) -> f32 {
        self.integral
    }

    /// The number of bins.
    pub fn len(&self) -> usize {
        self.func.len()
    }

    /// Always false: a distribution has at least one bin.
    pub fn is_empty(&self) -> bool {
        self.func.is_empty()
    }

    /// The sanitised function values, one per bin.
    pub fn func(&self) -> &[f32] {
        &self.func
    }

    /// The CDF at the `n + 1` bin edges: `cdf[0] = 0`, `cdf[n] = 1`.
    pub fn cdf(&self) -> &[f32] {
        &self.cdf
    }

    /// The density over bin `o`: `f_o / ∫f`, or 1 for the uniform fallback.
    #[inline]
    fn bin_pdf(&self, o: usize) -> f32 {
        match self.inv_integral {
            Some(inv) => self.func[o] * inv,
            None => 1.0,
        }
    }
}

/// One sample of a 2-D distribution over `[0, 1)²`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample2D {
    /// The continuous sample position in `[0, 1)²`.
    pub uv: Vec2,
    /// The density over `[0, 1)²` at `uv`.
    pub pdf_uv: f32,
    /// The grid cell `(column, row)` that holds `uv`.
    pub texel: (u32, u32),
    /// The position inside that cell, in `[0, 1)²`, uniform within the cell.
    pub frac: Vec2,
}

/// The marginal and conditional CDFs of a 2-D step function, without the function itself: the
/// sampling core shared by [`Distribution2D`] and the environment distribution (which evaluates
/// its pdf from the radiance it keeps instead of a stored weight table).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct CdfTable2D {
    width: u32,
    height: u32,
    /// One CDF of `width + 1` entries per row, rows concatenated.
    conditional_cdf: Vec<f32>,
    /// The guide table of each row's CDF ([`build_guide`]), `GUIDE_BUCKETS + 1` entries per
    /// row, rows concatenated.
    conditional_guide: Vec<u32>,
    /// The distribution over rows, whose function is the mean of each row.
    marginal: Distribution1D,
    /// The guide table of the marginal CDF.
    marginal_guide: Vec<u32>,
}

impl CdfTable2D {
    /// A 0×0 placeholder holding no memory, only to be rebuilt.
    pub(crate) fn empty() -> Self {
        CdfTable2D {
            width: 0,
            height: 0,
            conditional_cdf: Vec::new(),
            conditional_guide: Vec::new(),
            marginal: Distribution1D {
                func: Vec::new(),
                cdf: Vec::new(),
                integral: 0.0,
                inv_integral: None,
            },
            marginal_guide: Vec::new(),
        }
    }

    /// Rebuilds the tables, rows in parallel (rayon): `fill(j, func_row, extra_row)` writes row
    /// `j` of the function (finite, non-negative; not sanitised here) into a per-thread
    /// scratch row, and may write row `j` of `extra` (`width · height` items, row-major), a
    /// table of the caller's own filled in the same pass over memory.
    ///
    /// # Panics
    /// If `width` or `height` is 0 or `extra.len() != width·height`.
    pub(crate) fn rebuild_rows<T, F>(&mut self, width: u32, height: u32, extra: &mut [T], fill: F)
    where
        T: Send,
        F: Fn(u32, &mut [f32], &mut [T]) + Sync,
    {
        assert!(
            width > 0 && height > 0,
            "a 2-D distribution needs a non-empty grid"
        );
        let (w, h) = (width as usize, height as usize);
        assert_eq!(
            extra.len(),
            w * h,
            "extra table must hold width·height items"
        );
        self.width = width;
        self.height = height;
        self.conditional_cdf.resize(h * (w + 1), 0.0);
        self.marginal.func.resize(h, 0.0);
        self.conditional_cdf
            .par_chunks_mut(w + 1)
            .zip(self.marginal.func.par_iter_mut())
            .zip(extra.par_chunks_mut(w))
            .enumerate()
            .with_min_len(4)
            .for_each_init(
                || vec![0.0f32; w],
                |row, (j, ((cdf, integral), x))| {
                    fill(j as u32, row, x);
                    // ∫f(u, v_j) du = mean of row j; the marginal's function.
                    *integral = sanitise(build_cdf(row, cdf) as f32);
                },
            );
        self.marginal.rebuild();
        if self.marginal.inv_integral.is_none() {
            // Uniform fallback: every conditional must be uniform too (rows whose tiny integral
            // the marginal could not normalise included).
            self.conditional_cdf
                .par_chunks_mut(w + 1)
                .for_each(fill_uniform_cdf);
        }
        let g = GUIDE_BUCKETS + 1;
        self.conditional_guide.resize(h * g, 0);
        self.conditional_guide
            .par_chunks_mut(g)
            .zip(self.conditional_cdf.par_chunks(w + 1))
            .with_min_len(16)
            .for_each(|(guide, cdf)| build_guide(cdf, guide));
        let marginal_buckets = h
            .next_power_of_two()
            .clamp(GUIDE_BUCKETS, MARGINAL_GUIDE_MAX);
        self.marginal_guide.resize(marginal_buckets + 1, 0);
        build_guide(&self.marginal.cdf, &mut self.marginal_guide);
    }

    /// Whether the function was zero everywhere (the tables are then uniform).
    #[inline]
    pub(crate) fn is_uniform(&self) -> bool {
        self.marginal.inv_integral.is_none()
    }

    /// `∫∫ f` over `[0, 1)²`, the mean of the function (0 if it is zero everywhere).
    pub(crate) fn integral(&self) -> f32 {
        self.marginal.integral
    }

    /// `1 / ∫∫ f`, or `None` for the uniform fallback.
    #[inline]
    pub(crate) fn inv_integral(&self) -> Option<f32> {
        self.marginal.inv_integral
    }

    /// The conditional CDF of row `j` (`width + 1` entries).
    #[inline]
    /// The marginal CDF over rows (`height + 1` entries).
    pub(crate) fn marginal_cdf(&self) -> &[f32] {
        &self.marginal.cdf
    }

    /// The conditional CDFs, `width + 1` entries per row, rows concatenated.
    pub(crate) fn conditional_cdf(&self) -> &[f32] {
        &self.conditional_cdf
    }

    fn row_cdf(&self, j: usize) -> &[f32] {
        let w = self.width as usize + 1;
        &self.conditional_cdf[j * w..(j + 1) * w]
    }

    /// The cell `(i, j)` drawn with `u` (`u.y` picks the row, `u.x` the column) and the
    /// position inside it, uniform in `[0, 1)²`.
    #[inline]
    pub(crate) fn sample_texel(&self, u: Vec2) -> (usize, usize, Vec2) {
        let g = GUIDE_BUCKETS + 1;
        let (j, fy) = sample_cdf_guided(&self.marginal.cdf, &self.marginal_guide, u.y);
        let guide = &self.conditional_guide[j * g..(j + 1) * g];
        let (i, fx) = sample_cdf_guided(self.row_cdf(j), guide, u.x);
        (i, j, Vec2::new(fx, fy))
    }

    /// [`Self::sample_texel`] for each of `us` (at most [`BATCH`]), written to `out`: the same
    /// cells and positions bit for bit, with the rows' searches interleaved step by step so
    /// that their cache misses overlap instead of queueing one after the other.
    #[inline]
    pub(crate) fn sample_texels(&self, us: &[Vec2], out: &mut [(usize, usize, Vec2)]) {
        debug_assert!(us.len() <= BATCH && out.len() >= us.len());
        let g = GUIDE_BUCKETS + 1;
        let w = self.width as usize + 1;
        let mut lo = [0usize; BATCH];
        let mut len = [0usize; BATCH];
        let mut row = [0usize; BATCH];
        let mut fy = [0f32; BATCH];
        for (s, u) in us.iter().enumerate() {
            let (j, f) = sample_cdf_guided(&self.marginal.cdf, &self.marginal_guide, u.y);
            row[s] = j;
            fy[s] = f;
            (lo[s], len[s]) = guide_range(&self.conditional_guide[j * g..(j + 1) * g], u.x);
        }
        let n = us.len();
        loop {
            let mut more = false;
            for s in 0..n {
                if len[s] > 1 {
                    let cdf = &self.conditional_cdf[row[s] * w..(row[s] + 1) * w];
                    let half = len[s] / 2;
                    let mid = lo[s] + half;
                    lo[s] = if cdf[mid] <= us[s].x { mid } else { lo[s] };
                    len[s] -= half;
                    more |= len[s] > 1;
                }
            }
            if !more {
                break;
            }
        }
        for s in 0..n {
            let cdf = &self.conditional_cdf[row[s] * w..(row[s] + 1) * w];
            let fx = position_in_bin(cdf, lo[s], us[s].x);
            out[s] = (lo[s], row[s], Vec2::new(fx, fy[s]));
        }
    }

    /// The `u` that samples cell `(i, j)` at position `frac` inside it.
    #[inline]
    pub(crate) fn invert_texel(&self, i: usize, j: usize, frac: Vec2) -> Vec2 {
        Vec2::new(
            invert_cdf(self.row_cdf(j), i, frac.x),
            invert_cdf(&self.marginal.cdf, j, frac.y),
        )
    }
}

/// A piecewise-constant density over `[0, 1)²` on a `width × height` grid (row-major, row `j`
/// covers `v ∈ [j/H, (j+1)/H)`): `p(u, v) = f(i, j) / ∫∫f`. Sampling draws the row from the
/// marginal `p(v) = ∫f(u, v) du / ∫∫f` with `u.y`, then the column from the conditional
/// `p(u | v) = f(u, v) / ∫f(u, v) du` with `u.x`, each by binary search.
///
/// ## References
/// Pharr, Jakob, Humphreys, *Physically Based Rendering*, 4th ed., §A.5.2 (`PiecewiseConstant2D`).
#[derive(Clone, Debug, PartialEq)]
pub struct Distribution2D {
    table: CdfTable2D,
    /// The sanitised function, row-major.
    func: Vec<f32>,
}

impl Distribution2D {
    /// The distribution proportional to `func` (row-major, `width × height`, rows along `v`).
    /// Negative and non-finite values count as zero; all-zero gives the uniform density.
    ///
    /// # Panics
    /// If `width` or `height` is 0 or `func.len() != width·height`.
    pub fn new(func: &[f32], width: u32, height: u32) -> Self {
        assert_eq!(
            func.len(),
            width as usize * height as usize,
            "func must hold width·height values"
        );
        let w = width as usize;
        Self::from_row_fn(width, height, |j, row| {
            row.copy_from_slice(&func[j as usize * w..(j as usize + 1) * w]);
        })
    }

    /// Builds the distribution from a function that fills row `j` (`width` values) in place;
    /// rows are filled and their conditional CDFs built in parallel (rayon), so the function
    /// is computed and tabulated in one pass over memory. Values are sanitised afterwards.
    ///
    /// # Panics
    /// If `width` or `height` is 0.
    pub fn from_row_fn<F>(width: u32, height: u32, fill: F) -> Self
    where
        F: Fn(u32, &mut [f32]) + Sync,
    {
        let mut d = Distribution2D {
            table: CdfTable2D::empty(),
            func: Vec::new(),
        };
        d.rebuild_from_row_fn(width, height, fill);
        d
    }

    /// Rebuilds the distribution in place, like [`Self::from_row_fn`], reusing its memory: the
    /// per-frame path of a stream, which saves the allocation and first-touch page faults of
    /// the frame-sized tables.
    ///
    /// # Panics
    /// If `width` or `height` is 0.
    pub fn rebuild_from_row_fn<F>(&mut self, width: u32, height: u32, fill: F)
    where
        F: Fn(u32, &mut [f32]) + Sync,
    {
        let mut func = std::mem::take(&mut self.func);
        func.resize(width as usize * height as usize, 0.0);
        self.table
            .rebuild_rows(width, height, &mut func, sanitised_row(&fill));
        self.func = func;
    }

    /// Samples a position from `u ∈ [0, 1)²` (`u.y` picks the row, `u.x` the column).
    #[inline]
    pub fn sample(&self, u: Vec2) -> Sample2D {
        let (i, j, frac) = self.table.sample_texel(u);
        Sample2D {
            uv: Vec2::new(
                cell_to_coord(i, frac.x, self.table.width as usize),
                cell_to_coord(j, frac.y, self.table.height as usize),
            ),
            pdf_uv: self.texel_pdf_uv(j * self.table.width as usize + i),
            texel: (i as u32, j as u32),
            frac,
        }
    }

    /// The density at `uv` (0 outside `[0, 1]²`).
    #[inline]
    pub fn pdf(&self, uv: Vec2) -> f32 {
        if !in_unit_square(uv) {
            return 0.0;
        }
        let i = coord_to_cell(uv.x, self.table.width as usize).0;
        let j = coord_to_cell(uv.y, self.table.height as usize).0;
        self.texel_pdf_uv(j * self.table.width as usize + i)
    }

    /// The density of cell `(i, j)` (the value [`Self::pdf`] has inside it), without the
    /// coordinate arithmetic; `i < width`, `j < height`.
    #[inline]
    pub fn cell_pdf(&self, i: u32, j: u32) -> f32 {
        self.texel_pdf_uv(j as usize * self.table.width as usize + i as usize)
    }

    /// The `u` that [`Self::sample`] maps to `uv`.
    #[inline]
    pub fn invert(&self, uv: Vec2) -> Vec2 {
        let uv = uv.clamp(Vec2::ZERO, Vec2::ONE);
        let (i, fx) = coord_to_cell(uv.x, self.table.width as usize);
        let (j, fy) = coord_to_cell(uv.y, self.table.height as usize);
        self.table.invert_texel(i, j, Vec2::new(fx, fy))
    }

    /// `∫∫ f(u, v) du dv` over `[0, 1)²`, the mean of the sanitised function.
    pub fn integral(&self) -> f32 {
        self.table.integral()
    }

    /// Grid width (columns, along `u`).
    pub fn width(&self) -> u32 {
        self.table.width
    }

    /// Grid height (rows, along `v`).
    pub fn height(&self) -> u32 {
        self.table.height
    }

    /// The sanitised function, row-major.
    pub fn func(&self) -> &[f32] {
        &self.func
    }

    /// The marginal distribution over rows.
    pub fn marginal(&self) -> &Distribution1D {
        &self.table.marginal
    }

    /// The conditional CDF of row `j` (`width + 1` entries).
    ///
    /// # Panics
    /// If `j >= height`.
    pub fn conditional_cdf(&self, j: u32) -> &[f32] {
        self.table.row_cdf(j as usize)
    }

    /// The density over `[0, 1)²` inside the cell with linear index `k`: `f_k / ∫∫f`
    /// (1 for the uniform fallback).
    #[inline]
    fn texel_pdf_uv(&self, k: usize) -> f32 {
        match self.table.inv_integral() {
            Some(inv) => self.func[k] * inv,
            None => 1.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_of_texels_is_the_texels_one_by_one() {
        use crate::sampling::rng::SampleRng;
        let (w, h) = (200u32, 60u32);
        let func: Vec<f32> = (0..w * h)
            .map(|t| {
                if t == 3 * w + 17 {
                    1e5
                } else {
                    ((t % 7) as f32).powi(2)
                }
            })
            .collect();
        let d = Distribution2D::new(&func, w, h);
        let mut rng = SampleRng::new(2, 0, 0, 0);
        for n in 1..=BATCH {
            for _ in 0..200 {
                let us: Vec<Vec2> = (0..n).map(|_| rng.next_vec2()).collect();
                let mut out = [(0, 0, Vec2::ZERO); BATCH];
                d.table.sample_texels(&us, &mut out);
                for (o, &u) in out.iter().zip(&us) {
                    assert_eq!(*o, d.table.sample_texel(u), "u = {u}");
                }
            }
        }
    }

    #[test]
    fn the_guided_search_finds_the_binary_searchs_bin_bit_for_bit() {
        use crate::sampling::rng::SampleRng;
        // Functions with a spike, zero runs (zero-width bins), one bin, and a constant: every
        // u drawn, every bucket edge and the values next to them give the same bin and
        // position.
        let mut spike = vec![1e-3f32; 1000];
        spike[417] = 5e4;
        spike[10..300].fill(0.0);
        let functions = [
            spike,
            vec![2.0; 7],
            vec![3.0],
            (0..64).map(|i| ((i % 5) as f32).powi(3)).collect(),
        ];
        for func in &functions {
            let d = Distribution1D::new(func);
            let mut guide = vec![0u32; GUIDE_BUCKETS + 1];
            build_guide(d.cdf(), &mut guide);
            let mut fine = vec![0u32; 1025];
            build_guide(d.cdf(), &mut fine);
            let mut rng = SampleRng::new(4, 0, func.len() as u32, 0);
            let edges = (0..=1024).flat_map(|k| {
                let e = k as f32 / 1024.0;
                [e.next_down(), e, e.next_up()]
            });
            let cdf_values = d.cdf().to_vec();
            for u in (0..20_000)
                .map(|_| rng.next_f32())
                .chain(edges)
                .chain(cdf_values)
                .filter(|u| (0.0..1.0).contains(u))
            {
                assert_eq!(
                    sample_cdf_guided(d.cdf(), &guide, u),
                    sample_cdf(d.cdf(), u),
                    "u = {u}, {} bins",
                    func.len()
                );
                assert_eq!(
                    sample_cdf_guided(d.cdf(), &fine, u),
                    sample_cdf(d.cdf(), u),
                    "u = {u}, {} bins, 1024 buckets",
                    func.len()
                );
            }
        }
    }

    #[test]
    fn one_d_exact_case() {
        // f = [1, 3]: ∫f = 2, p = [0.5, 1.5], cdf = [0, 0.25, 1].
        let d = Distribution1D::new(&[1.0, 3.0]);
        assert_eq!(d.cdf(), &[0.0, 0.25, 1.0]);
        assert_eq!(d.integral(), 2.0);
        let (x, pdf, o) = d.sample(0.125);
        assert!((x - 0.25).abs() < 1e-6 && pdf == 0.5 && o == 0);
        let (x, pdf, o) = d.sample(0.625);
        assert!((x - 0.75).abs() < 1e-6 && pdf == 1.5 && o == 1);
        assert_eq!(d.sample_discrete(0.625), (1, 0.75, 0.5));
        assert!((d.invert(0.75) - 0.625).abs() < 1e-6);
        assert_eq!(d.pdf(0.3), 0.5);
        assert_eq!(d.pdf(1.5), 0.0);
    }

    #[test]
    fn zero_width_bins_are_skipped() {
        let d = Distribution1D::new(&[0.0, 2.0, 0.0, 0.0, 2.0, 0.0]);
        for k in 0..1000 {
            let u = k as f32 / 1000.0;
            let (x, pdf, o) = d.sample(u);
            assert!(o == 1 || o == 4, "u {u} gave bin {o}");
            assert_eq!(pdf, 3.0);
            assert_eq!(d.pdf(x), pdf);
        }
    }

    #[test]
    fn cell_coordinates_stay_in_their_cell() {
        for n in [1usize, 3, 7, 1000, 2048, 4095] {
            for i in [0, n / 3, n / 2, n - 1] {
                for f in [0.0, 1e-7, 0.5, 1.0 - 1e-6, ONE_MINUS_EPSILON] {
                    let x = cell_to_coord(i, f, n);
                    assert!((0.0..1.0).contains(&x));
                    assert_eq!(coord_to_cell(x, n).0, i, "n {n} i {i} f {f}");
                }
            }
        }
    }

    #[test]
    fn two_d_uniform_fallback_on_zero() {
        let d = Distribution2D::new(&[0.0; 12], 4, 3);
        let s = d.sample(Vec2::new(0.3, 0.8));
        assert_eq!(s.pdf_uv, 1.0);
        assert!((s.uv - Vec2::new(0.3, 0.8)).abs().max_element() < 1e-6);
        assert_eq!(d.integral(), 0.0);
    }

    #[test]
    fn cdf_is_monotone_and_matches_a_f64_reference() {
        // Lengths around the four-lane split, a spike and zeros included.
        let mut seed = 0x2545_f491u32;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed as f32 / u32::MAX as f32
        };
        for n in [1usize, 2, 3, 4, 5, 7, 8, 9, 63, 64, 65, 1000, 1027] {
            let mut func: Vec<f32> = (0..n)
                .map(|_| if next() < 0.2 { 0.0 } else { next() })
                .collect();
            func[n / 2] += 1e4;
            let mut cdf = vec![0.0; n + 1];
            let integral = build_cdf(&mut func.clone(), &mut cdf);
            let total: f64 = func.iter().map(|&f| f as f64).sum();
            assert!(
                (integral - total / n as f64).abs() <= 1e-6 * integral,
                "n {n}"
            );
            assert_eq!((cdf[0], cdf[n]), (0.0, 1.0));
            let mut running = 0.0f64;
            for i in 0..n {
                running += func[i] as f64;
                assert!(cdf[i + 1] >= cdf[i], "n {n}: not monotone at {i}");
                assert!(
                    (cdf[i + 1] as f64 - running / total).abs() < 1e-6,
                    "n {n} at {i}"
                );
                if func[i] == 0.0 {
                    assert_eq!(cdf[i + 1], cdf[i], "n {n}: zero bin {i} has width");
                }
            }
        }
    }
}
