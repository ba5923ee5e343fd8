//! Owen-scrambled Sobol' points: the stratified alternative to independent random numbers for
//! the light samples of a pixel.
//!
//! The first two dimensions of the Sobol' sequence form a (0, 2)-sequence in base 2: every
//! aligned block of `2^m` consecutive points is a (0, m, 2)-net, one point in each of the `2^m`
//! dyadic boxes of any shape `2^-a × 2^-(m-a)`. Dimension 0 is the bit-reversed index (van der
//! Corput), dimension 1 applies the Pascal matrix mod 2 (direction numbers `v_0 = 2^31`,
//! `v_k = v_{k-1} ⊕ (v_{k-1} >> 1)`).
//!
//! A *nested uniform* (Owen) scramble permutes each coordinate's binary digits: digit `k` is
//! flipped by a random function of digits `1..k-1`. It keeps every net a net, and makes each
//! point uniform on `[0, 1)²` on its own, so an estimator that uses the points in place of
//! independent uniforms stays unbiased while its error falls faster than `1/√n` wherever the
//! integrand is smooth. The scramble is hashed (Burley 2020): with the bits reversed, so the most
//! significant digit is bit 0, any map under which bit `i` depends only on bits below it is such a
//! permutation; a seeded add and four multiply-xor rounds by even constants (Laine & Karras'
//! permutation) give one. The index is scrambled the same way first ("shuffling"): the first
//! `2^m` indices then map onto one aligned block of `2^m` Sobol' indices, still a net, in an
//! order of their own for each seed.
//!
//! The seeds are hashes of `(seed, frame, pixel, technique)` ([`super::rng::SampleRng`]), so
//! results stay independent of thread scheduling, and every pixel gets a net of its own.
//!
//! ## References
//! - I. M. Sobol', "On the distribution of points in a cube and the approximate evaluation of
//!   integrals", USSR Comput. Math. Math. Phys. 7(4), 1967.
//! - A. B. Owen, "Randomly permuted (t, m, s)-nets and (t, s)-sequences", 1995.
//! - S. Laine, T. Karras, "Stratified sampling for stochastic transparency", EGSR 2011.
//! - B. Burley, "Practical Hash-based Owen Scrambling", JCGT 9(4), 2020.

use super::rng::{SampleRng, u32_to_unit_f32};
use glam::Vec2;

/// Dimension 1's direction numbers: `v_0 = 2^31`, `v_k = v_{k-1} ⊕ (v_{k-1} >> 1)`.
const fn direction_numbers() -> [u32; 32] {
    let mut v = [0u32; 32];
    v[0] = 1 << 31;
    let mut k = 1;
    while k < 32 {
        v[k] = v[k - 1] ^ (v[k - 1] >> 1);
        k += 1;
    }
    v
}

/// Dimension 1 of the indices `byte << 8b`, per byte `b` of the index: the XOR of the direction
/// numbers of the byte's set bits, so that a point costs four lookups.
const fn byte_tables() -> [[u32; 256]; 4] {
    let v = direction_numbers();
    let mut t = [[0u32; 256]; 4];
    let mut b = 0;
    while b < 4 {
        let mut byte = 0;
        while byte < 256 {
            let mut y = 0u32;
            let mut bit = 0;
            while bit < 8 {
                if byte & (1 << bit) != 0 {
                    y ^= v[8 * b + bit];
                }
                bit += 1;
            }
            t[b][byte] = y;
            byte += 1;
        }
        b += 1;
    }
    t
}

static DIMENSION_1: [[u32; 256]; 4] = byte_tables();

/// The first two Sobol' dimensions of point `index`, as 32-bit fixed-point fractions.
#[inline]
pub fn sobol_pair(index: u32) -> (u32, u32) {
    let t = &DIMENSION_1;
    let [b0, b1, b2, b3] = index.to_le_bytes();
    let y = t[0][b0 as usize] ^ t[1][b1 as usize] ^ t[2][b2 as usize] ^ t[3][b3 as usize];
    (index.reverse_bits(), y)
}

/// A nested uniform scramble of the binary digits of the fraction `x` (its most significant bit
/// first) keyed by `seed`: digit `k` flips by a hashed function of `seed` and digits `1..k-1`.
#[inline]
pub fn owen_scramble(x: u32, seed: u32) -> u32 {
    let mut v = x.reverse_bits();
    v = v.wrapping_add(seed);
    v ^= v.wrapping_mul(0x6c50_b47c);
    v ^= v.wrapping_mul(0xb82f_1e52);
    v ^= v.wrapping_mul(0xc7af_e638);
    v ^= v.wrapping_mul(0x8d22_f6e6);
    v.reverse_bits()
}

/// The scrambled Sobol' net of one pixel and technique: point `s` of it for `s = 0, 1, …`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScrambledSobol {
    index_seed: u32,
    x_seed: u32,
    y_seed: u32,
}

impl ScrambledSobol {
    /// The net keyed by `(seed, frame, pixel, technique)`.
    #[inline]
    pub fn new(seed: u32, frame: u32, pixel: u32, technique: u32) -> Self {
        let mut rng = SampleRng::new(seed, frame, pixel, technique);
        ScrambledSobol {
            index_seed: rng.next_u32(),
            x_seed: rng.next_u32(),
            y_seed: rng.next_u32(),
        }
    }

    /// Point `s` in `[0, 1)²`.
    #[inline]
    pub fn point(&self, s: u32) -> Vec2 {
        let (x, y) = sobol_pair(owen_scramble(s, self.index_seed));
        Vec2::new(
            u32_to_unit_f32(owen_scramble(x, self.x_seed)),
            u32_to_unit_f32(owen_scramble(y, self.y_seed)),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whether `points` hold exactly one point in each dyadic box of `2^-a × 2^-(m-a)`, for
    /// every `a = 0..=m` (`points.len() = 2^m`).
    fn is_net(points: &[Vec2]) -> bool {
        let m = points.len().trailing_zeros();
        (0..=m).all(|a| {
            let (nx, ny) = (1usize << a, 1usize << (m - a));
            let mut seen = vec![false; points.len()];
            points.iter().all(|p| {
                let cell = (p.y * ny as f32) as usize * nx + (p.x * nx as f32) as usize;
                !std::mem::replace(&mut seen[cell], true)
            })
        })
    }

    #[test]
    fn the_tables_are_the_direction_numbers() {
        let v = direction_numbers();
        for index in [0u32, 1, 5, 255, 256, 0x1234_5678, u32::MAX] {
            let y = (0..32)
                .filter(|&k| index & (1 << k) != 0)
                .fold(0u32, |y, k| y ^ v[k]);
            assert_eq!(sobol_pair(index).1, y, "{index:#x}");
        }
    }

    #[test]
    fn the_unscrambled_pair_starts_as_sobol_does() {
        let firsts: Vec<(u32, u32)> = (0..4).map(sobol_pair).collect();
        let half = 1u32 << 31;
        assert_eq!(
            firsts,
            [
                (0, 0),
                (half, half),
                (half >> 1, 3 << 30),
                (3 << 30, half >> 1)
            ]
        );
    }

    #[test]
    fn scrambling_permutes_and_keeps_the_leading_digits_structure() {
        // A permutation of 16-bit prefixes: the top 16 bits of the scrambled value depend only
        // on the top 16 bits of the input.
        let seed = 0x1234_5678;
        let mut seen = vec![false; 1 << 16];
        for x in 0..(1u32 << 16) {
            let a = owen_scramble(x << 16, seed) >> 16;
            let b = owen_scramble((x << 16) | 0xffff, seed) >> 16;
            assert_eq!(a, b, "digit 16 or later changed an earlier one");
            assert!(!std::mem::replace(&mut seen[a as usize], true));
        }
    }

    #[test]
    fn every_power_of_two_prefix_of_a_scrambled_net_is_a_net() {
        for pixel in 0..64 {
            let net = ScrambledSobol::new(3, 1, pixel, 0);
            let points: Vec<Vec2> = (0..256).map(|s| net.point(s)).collect();
            for m in 0..=8 {
                assert!(is_net(&points[..1 << m]), "pixel {pixel}, 2^{m} points");
            }
        }
    }

    #[test]
    fn scrambled_points_are_uniform_over_seeds() {
        // Point 5 of the nets of 2^16 pixels: a chi-square over 16 × 16 cells, and the
        // correlation between the two coordinates.
        let n = 1 << 16;
        let mut cells = vec![0u32; 256];
        let mut sxy = 0.0f64;
        for pixel in 0..n {
            let p = ScrambledSobol::new(9, 0, pixel, 1).point(5);
            assert!((0.0..1.0).contains(&p.x) && (0.0..1.0).contains(&p.y));
            cells[(p.y * 16.0) as usize * 16 + (p.x * 16.0) as usize] += 1;
            sxy += (p.x as f64 - 0.5) * (p.y as f64 - 0.5);
        }
        let expected = n as f64 / 256.0;
        let chi2: f64 = cells
            .iter()
            .map(|&c| (c as f64 - expected).powi(2) / expected)
            .sum();
        // 255 degrees of freedom: the 99.9% quantile is about 330.5.
        assert!(chi2 < 330.5, "chi2 = {chi2}");
        // Covariance of independent uniforms: 0 with standard error 1/(12 √n) ≈ 3.3e-4.
        assert!((sxy / n as f64).abs() < 1.5e-3, "{}", sxy / n as f64);
    }

    #[test]
    fn a_net_integrates_a_smooth_function_far_better_than_independent_points() {
        // ∫∫ x y = 1/4 with 64 points: the mean squared error over 256 pixels' nets against
        // independent points keyed the same way (variance 7/144/64 ≈ 7.6e-4).
        let f = |p: Vec2| p.x * p.y;
        let (mut net_se, mut iid_se) = (0.0f64, 0.0f64);
        for pixel in 0..256 {
            let net = ScrambledSobol::new(5, 0, pixel, 2);
            let mut rng = SampleRng::new(5, 0, pixel, 2);
            let (a, b): (f64, f64) = (0..64)
                .map(|s| (f(net.point(s)) as f64, f(rng.next_vec2()) as f64))
                .fold((0.0, 0.0), |(x, y), (a, b)| (x + a, y + b));
            net_se += (a / 64.0 - 0.25).powi(2);
            iid_se += (b / 64.0 - 0.25).powi(2);
        }
        assert!(net_se < iid_se / 20.0, "net {net_se}, independent {iid_se}");
    }
}
