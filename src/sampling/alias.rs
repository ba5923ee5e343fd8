//! Alias tables: O(1) sampling of discrete distributions (Walker's alias method, built with
//! Vose's linear-time algorithm), and a 2-D alias sampler over the same piecewise-constant
//! functions as [`Distribution2D`](super::distribution::Distribution2D), with the same
//! [`Sample2D`] contract.
//!
//! An alias table over `n` outcomes splits `[0, 1)` into `n` equal buckets; bucket `k` holds
//! outcome `k` with probability `threshold_k` and its alias `a_k` otherwise, chosen so that
//! `P(i) = (threshold_i + Σ_{k: a_k = i} (1 − threshold_k)) / n = w_i / Σw`. One uniform number
//! picks the bucket and, remapped, decides between the pair; what is left of it is uniform in
//! `[0, 1)` and independent of the outcome, so it can place the sample inside its cell.
//! Unlike the CDF inversion, the map from `u` to the outcome is not monotone, so an alias
//! sampler has no `invert`.
//!
//! ## References
//! - Walker, "An efficient method for generating discrete random variables with general
//!   distributions", ACM TOMS 3(3), 1977.
//! - Vose, "A linear algorithm for generating random numbers with a given distribution",
//!   IEEE TSE 17(9), 1991.

use super::distribution::{
    ONE_MINUS_EPSILON, Sample2D, cell_to_coord, coord_to_cell, in_unit_square, sanitise,
    sanitised_row,
};
use glam::Vec2;
use rayon::prelude::*;

/// One bucket of an alias table: its own outcome with probability `threshold`, else `alias`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct AliasBin {
    threshold: f32,
    alias: u32,
}

/// Scratch memory for [`build_bins`], reused across the rows of a 2-D table.
#[derive(Default)]
struct Scratch {
    /// Scaled probabilities `q_i = n w_i / Σw`.
    q: Vec<f64>,
    /// Outcomes with `q < 1`, in index order, then a sentinel `n`.
    small: Vec<u32>,
    /// Outcomes with `q ≥ 1`, in index order, then a sentinel `n`.
    large: Vec<u32>,
}

/// `Σ w` in `f64`, with four independent accumulators.
fn sum_f64(weights: &[f32]) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks = weights.chunks_exact(4);
    let rest: f64 = chunks.remainder().iter().map(|&w| w as f64).sum();
    for c in chunks {
        for (a, &w) in acc.iter_mut().zip(c) {
            *a += w as f64;
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + rest
}

/// Builds the buckets of an alias table over sanitised `weights` with Vose's algorithm and
/// returns `Σw` (in `f64`). An all-zero table becomes the uniform one (every bucket its own).
///
/// With `q_i = n w_i / Σw`, each small outcome `s` (`q_s < 1`) is paired with the current large
/// one `l`: bucket `s` keeps `s` with probability `q_s` and gives the rest, `1 − q_s`, to `l`,
/// whose mass becomes `q_l − (1 − q_s)`. When that drops below 1, `l` is small and is paired
/// next (the top of Vose's small stack), else the next small outcome of the list is. Outcomes
/// never paired have `q = 1` up to rounding and keep their whole bucket. The mass of the current
/// pair lives in registers; the lists are written without branches.
fn build_bins(weights: &[f32], bins: &mut [AliasBin], scratch: &mut Scratch) -> f64 {
    let n = weights.len();
    for (k, b) in bins.iter_mut().enumerate() {
        *b = AliasBin {
            threshold: 1.0,
            alias: k as u32,
        };
    }
    let sum = sum_f64(weights);
    if sum <= 0.0 {
        return 0.0;
    }
    let scale = n as f64 / sum;
    let Scratch { q, small, large } = scratch;
    q.clear();
    q.extend(weights.iter().map(|&w| w as f64 * scale));
    small.clear();
    small.resize(n + 1, n as u32);
    large.clear();
    large.resize(n + 1, n as u32);
    let (mut n_small, mut n_large) = (0usize, 0usize);
    for (i, &x) in q.iter().enumerate() {
        let is_small = x < 1.0;
        small[n_small] = i as u32;
        large[n_large] = i as u32;
        n_small += is_small as usize;
        n_large += !is_small as usize;
    }
    small[n_small] = n as u32;
    large[n_large] = n as u32;
    if n_small == 0 || n_large == 0 {
        return sum;
    }
    let (mut next_small, mut next_large) = (1usize, 1usize);
    let mut s = small[0] as usize;
    let mut q_s = q[s];
    let mut l = large[0] as usize;
    let mut q_l = q[l];
    loop {
        bins[s] = AliasBin {
            threshold: q_s.clamp(0.0, 1.0) as f32,
            alias: l as u32,
        };
        q_l = (q_l + q_s) - 1.0;
        if q_l < 1.0 {
            // l turned small: pair it next, with the next large outcome.
            s = l;
            q_s = q_l;
            l = large[next_large] as usize;
            next_large += 1;
            if l == n {
                break;
            }
            q_l = q[l];
        } else {
            s = small[next_small] as usize;
            next_small += 1;
            if s == n {
                break;
            }
            q_s = q[s];
        }
    }
    sum
}

/// Samples a bucket table with `u ∈ [0, 1)`: the outcome and `u` remapped to `[0, 1)`.
#[inline]
fn sample_bins(bins: &[AliasBin], u: f32) -> (usize, f32) {
    let n = bins.len();
    let x = u * n as f32;
    let k = (x as usize).min(n - 1);
    let f = (x - k as f32).clamp(0.0, ONE_MINUS_EPSILON);
    let b = bins[k];
    let (outcome, remapped) = if f < b.threshold {
        (k, f / b.threshold)
    } else {
        (b.alias as usize, (f - b.threshold) / (1.0 - b.threshold))
    };
    (outcome, remapped.clamp(0.0, ONE_MINUS_EPSILON))
}

/// An alias table over `n` discrete outcomes with probabilities `w_i / Σw`: O(1) sampling.
///
/// ## References
/// Walker 1977; Vose 1991 (see the module documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct AliasTable {
    bins: Vec<AliasBin>,
    pmf: Vec<f32>,
    sum: f64,
}

impl AliasTable {
    /// The table for `weights`. Negative and non-finite weights count as zero; all-zero gives
    /// the uniform distribution.
    ///
    /// # Panics
    /// If `weights` is empty.
    pub fn new(weights: &[f32]) -> Self {
        assert!(!weights.is_empty(), "AliasTable needs at least one outcome");
        let w: Vec<f32> = weights.iter().map(|&x| sanitise(x)).collect();
        Self::from_sanitised(&w)
    }

    fn from_sanitised(weights: &[f32]) -> Self {
        let mut t = AliasTable {
            bins: Vec::new(),
            pmf: Vec::new(),
            sum: 0.0,
        };
        t.rebuild_sanitised(weights, &mut Scratch::default());
        t
    }

    /// Rebuilds the table for sanitised `weights`, reusing its memory.
    fn rebuild_sanitised(&mut self, weights: &[f32], scratch: &mut Scratch) {
        self.bins.resize(weights.len(), AliasBin::default());
        self.sum = build_bins(weights, &mut self.bins, scratch);
        self.pmf.clear();
        if self.sum > 0.0 {
            let inv = 1.0 / self.sum;
            self.pmf
                .extend(weights.iter().map(|&w| (w as f64 * inv) as f32));
        } else {
            self.pmf.resize(weights.len(), 1.0 / weights.len() as f32);
        }
    }

    /// Samples an outcome from `u ∈ [0, 1)`: `(index, pmf(index), u remapped to [0, 1))`, the
    /// remapped `u` uniform and independent of the outcome.
    #[inline]
    pub fn sample(&self, u: f32) -> (usize, f32, f32) {
        let (i, remapped) = sample_bins(&self.bins, u);
        (i, self.pmf[i], remapped)
    }

    /// The probability of outcome `index` (0 past the end).
    #[inline]
    pub fn pmf(&self, index: usize) -> f32 {
        self.pmf.get(index).copied().unwrap_or(0.0)
    }

    /// The number of outcomes.
    pub fn len(&self) -> usize {
        self.bins.len()
    }

    /// Always false: a table has at least one outcome.
    pub fn is_empty(&self) -> bool {
        self.bins.is_empty()
    }

    /// `Σ w_i` of the sanitised weights (0 for the uniform fallback of all-zero weights).
    pub fn sum(&self) -> f64 {
        self.sum
    }
}

/// The alias tables of a 2-D step function without the function itself: the O(1) sampling
/// core shared by [`AliasTable2D`] and the environment distribution.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct AliasCore2D {
    width: u32,
    height: u32,
    /// One row of `width` buckets per row of the grid.
    bins: Vec<AliasBin>,
    /// The mean of each row, the marginal's weights.
    row_mean: Vec<f32>,
    marginal: AliasTable,
    integral: f32,
    /// `1 / integral`, or `None` for the uniform fallback of an all-zero function.
    inv_integral: Option<f32>,
}

impl AliasCore2D {
    /// A 0×0 placeholder holding no memory, only to be rebuilt.
    pub(crate) fn empty() -> Self {
        AliasCore2D {
            width: 0,
            height: 0,
            bins: Vec::new(),
            row_mean: Vec::new(),
            marginal: AliasTable {
                bins: Vec::new(),
                pmf: Vec::new(),
                sum: 0.0,
            },
            integral: 0.0,
            inv_integral: None,
        }
    }

    /// Rebuilds the tables, rows in parallel (rayon): `fill(j, func_row, extra_row)` writes row
    /// `j` of the function (finite, non-negative; not sanitised here) into a per-thread
    /// scratch row, and may write row `j` of `extra` (`width · height` items, row-major).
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
            "a 2-D alias table needs a non-empty grid"
        );
        let (w, h) = (width as usize, height as usize);
        assert_eq!(
            extra.len(),
            w * h,
            "extra table must hold width·height items"
        );
        self.width = width;
        self.height = height;
        self.bins.resize(w * h, AliasBin::default());
        self.row_mean.resize(h, 0.0);
        self.bins
            .par_chunks_mut(w)
            .zip(self.row_mean.par_iter_mut())
            .zip(extra.par_chunks_mut(w))
            .enumerate()
            .with_min_len(4)
            .for_each_init(
                || (vec![0.0f32; w], Scratch::default()),
                |(row, scratch), (j, ((b, mean), x))| {
                    fill(j as u32, row, x);
                    *mean = sanitise((build_bins(row, b, scratch) / w as f64) as f32);
                },
            );
        self.marginal
            .rebuild_sanitised(&self.row_mean, &mut Scratch::default());
        let integral = self.marginal.sum / h as f64;
        let inv_integral = (1.0 / integral) as f32;
        self.inv_integral = (integral > 0.0 && inv_integral.is_finite()).then_some(inv_integral);
        if self.inv_integral.is_none() {
            // Uniform fallback: every row table must be uniform as well.
            let zeros = vec![0.0f32; w];
            self.bins
                .par_chunks_mut(w)
                .for_each_init(Scratch::default, |s, b| {
                    build_bins(&zeros, b, s);
                });
        }
        self.integral = if self.inv_integral.is_some() {
            integral as f32
        } else {
            0.0
        };
    }

    /// Whether the function was zero everywhere (the tables are then uniform).
    #[inline]
    pub(crate) fn is_uniform(&self) -> bool {
        self.inv_integral.is_none()
    }

    /// `∫∫ f` over `[0, 1)²`, the mean of the function (0 if it is zero everywhere).
    pub(crate) fn integral(&self) -> f32 {
        self.integral
    }

    /// The cell `(i, j)` drawn with `u` (`u.y` picks the row, `u.x` the column) and the
    /// position inside it, from the leftover randomness of each draw.
    #[inline]
    pub(crate) fn sample_texel(&self, u: Vec2) -> (usize, usize, Vec2) {
        let w = self.width as usize;
        let (j, fy) = sample_bins(&self.marginal.bins, u.y);
        let (i, fx) = sample_bins(&self.bins[j * w..(j + 1) * w], u.x);
        (i, j, Vec2::new(fx, fy))
    }
}

/// A piecewise-constant density over `[0, 1)²` on a `width × height` grid, sampled in O(1):
/// an alias table over rows (weights: row means) picks the row with `u.y`, one alias table per
/// row picks the column with `u.x`, and the two remapped numbers place the sample uniformly
/// inside the cell. Same function, `pdf` and [`Sample2D`] contract as
/// [`Distribution2D`](super::distribution::Distribution2D), but a different map from `u`.
///
/// ## References
/// Walker 1977; Vose 1991 (see the module documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct AliasTable2D {
    core: AliasCore2D,
    /// The sanitised function, row-major.
    func: Vec<f32>,
}

impl AliasTable2D {
    /// The sampler proportional to `func` (row-major, `width × height`, rows along `v`).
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

    /// Builds the sampler from a function that fills row `j` (`width` values) in place; rows
    /// are filled and their tables built in parallel (rayon). Values are sanitised afterwards.
    ///
    /// # Panics
    /// If `width` or `height` is 0.
    pub fn from_row_fn<F>(width: u32, height: u32, fill: F) -> Self
    where
        F: Fn(u32, &mut [f32]) + Sync,
    {
        let mut t = AliasTable2D {
            core: AliasCore2D::empty(),
            func: Vec::new(),
        };
        t.rebuild_from_row_fn(width, height, fill);
        t
    }

    /// Rebuilds the sampler in place, like [`Self::from_row_fn`], reusing its memory.
    ///
    /// # Panics
    /// If `width` or `height` is 0.
    pub fn rebuild_from_row_fn<F>(&mut self, width: u32, height: u32, fill: F)
    where
        F: Fn(u32, &mut [f32]) + Sync,
    {
        let mut func = std::mem::take(&mut self.func);
        func.resize(width as usize * height as usize, 0.0);
        self.core
            .rebuild_rows(width, height, &mut func, sanitised_row(&fill));
        self.func = func;
    }

    /// Samples a position from `u ∈ [0, 1)²` (`u.y` picks the row, `u.x` the column; the
    /// leftover randomness of each places the sample inside the cell).
    #[inline]
    pub fn sample(&self, u: Vec2) -> Sample2D {
        let (i, j, frac) = self.core.sample_texel(u);
        let (w, h) = (self.core.width as usize, self.core.height as usize);
        Sample2D {
            uv: Vec2::new(cell_to_coord(i, frac.x, w), cell_to_coord(j, frac.y, h)),
            pdf_uv: self.texel_pdf_uv(j * w + i),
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
        let i = coord_to_cell(uv.x, self.core.width as usize).0;
        let j = coord_to_cell(uv.y, self.core.height as usize).0;
        self.texel_pdf_uv(j * self.core.width as usize + i)
    }

    /// `∫∫ f(u, v) du dv` over `[0, 1)²`, the mean of the sanitised function.
    pub fn integral(&self) -> f32 {
        self.core.integral
    }

    /// Grid width (columns, along `u`).
    pub fn width(&self) -> u32 {
        self.core.width
    }

    /// Grid height (rows, along `v`).
    pub fn height(&self) -> u32 {
        self.core.height
    }

    /// The sanitised function, row-major.
    pub fn func(&self) -> &[f32] {
        &self.func
    }

    /// The alias table over rows.
    pub fn marginal(&self) -> &AliasTable {
        &self.core.marginal
    }

    /// The density over `[0, 1)²` inside the cell with linear index `k`.
    #[inline]
    fn texel_pdf_uv(&self, k: usize) -> f32 {
        match self.core.inv_integral {
            Some(inv) => self.func[k] * inv,
            None => 1.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The exact outcome probabilities a bucket table encodes.
    fn encoded_pmf(bins: &[AliasBin]) -> Vec<f64> {
        let n = bins.len() as f64;
        let mut p = vec![0.0; bins.len()];
        for (k, b) in bins.iter().enumerate() {
            p[k] += b.threshold as f64 / n;
            p[b.alias as usize] += (1.0 - b.threshold as f64) / n;
        }
        p
    }

    #[test]
    fn buckets_encode_the_weights() {
        let w: Vec<f32> = (0..257)
            .map(|i| ((i * 37) % 11) as f32 * if i == 100 { 1e5 } else { 1.0 })
            .collect();
        let t = AliasTable::new(&w);
        let sum: f64 = w.iter().map(|&x| x as f64).sum();
        for (i, p) in encoded_pmf(&t.bins).iter().enumerate() {
            assert!((p - w[i] as f64 / sum).abs() < 1e-7, "outcome {i}: {p}");
            assert!((t.pmf(i) as f64 - w[i] as f64 / sum).abs() < 1e-7);
        }
        // Zero-weight outcomes are never drawn.
        for k in 0..10_000 {
            let (i, pmf, r) = t.sample(k as f32 / 10_000.0);
            assert!(pmf > 0.0 && w[i] > 0.0 && (0.0..1.0).contains(&r));
        }
    }

    #[test]
    fn exact_small_case() {
        // w = [1, 3]: q = [0.5, 1.5]; bucket 0 keeps 0 below 0.5, else gives 1.
        let t = AliasTable::new(&[1.0, 3.0]);
        assert_eq!(t.sample(0.1), (0, 0.25, 0.4));
        let (i, pmf, r) = t.sample(0.35);
        assert_eq!((i, pmf), (1, 0.75));
        assert!((r - 0.4).abs() < 1e-6);
        assert_eq!(t.sample(0.75).0, 1);
    }

    #[test]
    fn all_zero_is_uniform() {
        let t = AliasTable::new(&[0.0, -1.0, f32::NAN]);
        assert_eq!(t.pmf(2), 1.0 / 3.0);
        assert_eq!(t.sample(0.5).0, 1);
        let t2 = AliasTable2D::new(&[0.0; 6], 3, 2);
        assert_eq!(t2.sample(Vec2::new(0.2, 0.7)).pdf_uv, 1.0);
    }

    #[test]
    fn random_tables_encode_their_weights() {
        let mut seed = 0x9e37_79b9u32;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed as f32 / u32::MAX as f32
        };
        for n in [1usize, 2, 3, 5, 16, 100, 999, 2048] {
            for pattern in 0..4 {
                let w: Vec<f32> = (0..n)
                    .map(|i| match pattern {
                        0 => next(),
                        1 => {
                            if next() < 0.5 {
                                0.0
                            } else {
                                next() * 10.0
                            }
                        }
                        2 => {
                            if i == n / 3 {
                                1e6
                            } else {
                                next()
                            }
                        }
                        _ => 1.0,
                    })
                    .collect();
                let t = AliasTable::new(&w);
                let sum: f64 = w.iter().map(|&x| x as f64).sum();
                if sum == 0.0 {
                    // All zero: the uniform table.
                    assert!(
                        encoded_pmf(&t.bins)
                            .iter()
                            .all(|&p| (p - 1.0 / n as f64).abs() < 1e-12)
                    );
                    continue;
                }
                for (i, p) in encoded_pmf(&t.bins).iter().enumerate() {
                    let expected = w[i] as f64 / sum;
                    assert!(
                        (p - expected).abs() < 1e-6 * expected.max(1.0 / n as f64),
                        "n {n} pattern {pattern} outcome {i}: {p} vs {expected}"
                    );
                    if w[i] == 0.0 {
                        assert_eq!(*p, 0.0, "zero-weight outcome {i} can be drawn");
                    }
                }
            }
        }
    }
}
